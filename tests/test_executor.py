"""The shared task executor (crutchenv.executor): order, callbacks, errors, worker
initialisation, messages from running tasks, Ctrl-C; and that multistart, sweeps
and the perturbation battery all run on it (issue 15: one process pool).

Tiny module-level tasks (the pool's spawned workers import this module), no
IPOPT; a 2-worker pool starts in about a second.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from crutchenv import executor
from crutchenv.executor import WorkerDied, emit, map_tasks, parent_alive

ROOT = Path(__file__).resolve().parents[1]
_STATE: dict = {}


# ----------------------------------------------------------------- the tasks
def _square(x):
    return x * x


def _square_slowly(x):
    time.sleep(0.05)
    return x * x, os.getpid()


def _fail_on_3(x):
    if x == 3:
        raise ValueError(f"bad item {x}")
    return x


def _die_on_1(x):
    if x == 1:
        os._exit(3)             # a worker killed mid-task
    time.sleep(0.5)
    return x


def _remember(value):
    _STATE["value"] = value
    _STATE["inits"] = _STATE.get("inits", 0) + 1


def _initialised(x):
    time.sleep(0.05)
    return os.getpid(), _STATE.get("value"), _STATE.get("inits")


def _chatty(x):
    emit((x, "first"))
    emit((x, "second"))
    return x


def _worker_state(x):
    return (os.getpid(), signal.getsignal(signal.SIGINT) == signal.SIG_IGN, parent_alive())


def _announce_and_sleep(folder):
    """Write this worker's pid into `folder`, then sleep long (Ctrl-C test)."""
    Path(folder, str(os.getpid())).write_text("")
    time.sleep(60)


# ----------------------------------------------------------------- the tests
@pytest.mark.parametrize("workers", [1, 2])
def test_results_in_item_order_and_on_result_for_every_item(workers):
    seen = []
    results = map_tasks(_square_slowly, range(6), workers=workers,
                        on_result=lambda i, r: seen.append((i, r[0])))
    assert [r[0] for r in results] == [0, 1, 4, 9, 16, 25]
    assert sorted(seen) == [(i, i * i) for i in range(6)]
    pids = {r[1] for r in results}
    if workers == 1:
        assert pids == {os.getpid()} and [i for i, _ in seen] == list(range(6))
    else:                       # in worker processes, at most 2 of them
        assert os.getpid() not in pids and 1 <= len(pids) <= 2


def test_no_items_and_the_pool_size_is_capped():
    assert map_tasks(_square, [], workers=4) == []
    # one item needs no pool: it runs here, whatever `workers` says
    assert map_tasks(_worker_state, [0], workers=4)[0][0] == os.getpid()
    assert executor.default_workers() == max(1, os.cpu_count() or 1)


@pytest.mark.parametrize("workers", [1, 2])
def test_a_task_error_propagates_or_goes_to_on_error(workers):
    with pytest.raises(ValueError, match="bad item 3"):
        map_tasks(_fail_on_3, range(5), workers=workers)
    errors, seen = [], []
    results = map_tasks(_fail_on_3, range(5), workers=workers,
                        on_result=lambda i, r: seen.append(i),
                        on_error=lambda i, exc: errors.append((i, exc)))
    assert results == [0, 1, 2, None, 4]
    assert sorted(seen) == [0, 1, 2, 4]
    assert len(errors) == 1 and errors[0][0] == 3
    assert isinstance(errors[0][1], ValueError) and "bad item 3" in str(errors[0][1])


def test_a_dead_worker_ends_the_map_with_worker_died():
    from concurrent.futures.process import BrokenProcessPool
    with pytest.raises(WorkerDied) as err:
        map_tasks(_die_on_1, range(4), workers=2, on_error=lambda i, exc: None)
    assert isinstance(err.value, BrokenProcessPool)     # what callers caught before


@pytest.mark.parametrize("workers", [1, 2])
def test_the_initializer_prepares_each_worker_once(workers):
    _STATE.clear()
    results = map_tasks(_initialised, range(6), workers=workers, initializer=_remember,
                        initargs=({"gaits": [1, 2, 3]},))
    assert all(value == {"gaits": [1, 2, 3]} for _, value, _ in results)
    by_pid = {}
    for pid, _, inits in results:
        by_pid.setdefault(pid, set()).add(inits)
    assert all(inits == {1} for inits in by_pid.values()), by_pid
    assert (os.getpid() in by_pid) == (workers == 1)
    _STATE.clear()


@pytest.mark.parametrize("workers", [1, 2])
def test_emit_reaches_on_message_before_the_result(workers):
    events = []
    results = map_tasks(_chatty, range(4), workers=workers, on_message=events.append,
                        on_result=lambda i, r: events.append((i, "result")))
    assert results == [0, 1, 2, 3]
    assert sorted(events) == sorted((x, w) for x in range(4)
                                    for w in ("first", "second", "result"))
    for x in range(4):          # a task's messages in the order it sent them, then its result
        assert events.index((x, "first")) < events.index((x, "second")) < \
            events.index((x, "result")), events
    if workers == 1:
        assert events == [(x, w) for x in range(4) for w in ("first", "second", "result")]
    # without on_message, emit is a no-op (also outside any map)
    assert map_tasks(_chatty, range(2), workers=workers) == [0, 1]
    emit("nobody listens")


def test_pool_workers_ignore_sigint_and_know_their_parent():
    states = map_tasks(_worker_state, range(2), workers=2)
    assert all(ignores and alive for _, ignores, alive in states), states
    assert parent_alive()       # not a pool worker: always True


def _alive(pid: int) -> bool:
    """The process exists and is not a zombie (Linux /proc)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("how", ["SIGINT to the group (Ctrl-C)", "SIGTERM to the parent"])
def test_ctrl_c_or_sigterm_terminates_the_pool(tmp_path, how):
    """Workers ignore the terminal's SIGINT; the parent's KeyboardInterrupt (or a
    SIGTERM) terminates them at once, instead of waiting for their tasks."""
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from crutchenv.executor import map_tasks
        from test_executor import _announce_and_sleep
        try:
            map_tasks(_announce_and_sleep, [{str(tmp_path)!r}] * 2, workers=2)
        except KeyboardInterrupt:
            print("interrupted", flush=True)
        """)
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        t0 = time.monotonic()
        while len(list(tmp_path.iterdir())) < 2:
            if proc.poll() is not None or time.monotonic() - t0 > 60:
                raise AssertionError(f"the workers did not start: {proc.communicate()}")
            time.sleep(0.05)
        workers = [int(p.name) for p in tmp_path.iterdir()]
        t0 = time.monotonic()
        if how.startswith("SIGINT"):
            os.killpg(proc.pid, signal.SIGINT)
        else:
            os.kill(proc.pid, signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert "interrupted" in out, err
    assert elapsed < 20, elapsed            # the tasks sleep 60 s
    t0 = time.monotonic()
    while any(_alive(p) for p in workers) and time.monotonic() - t0 < 5:
        time.sleep(0.05)
    assert not any(_alive(p) for p in workers), workers


# ----------------------------------------------------------------- one executor
_POOL_WORDS = ("ProcessPoolExecutor", "multiprocessing", "get_context(", "mp_context",
               "os.fork", "def map_tasks", "def terminate_pool")


def test_battery_sweeps_and_multistart_share_this_executor():
    """One definition, imported where used: the three parallel users call
    crutchenv.executor.map_tasks, and no other file of the source tree builds a
    process pool (or keeps a copy of the executor)."""
    import crutchenv.battery
    import optimize.multistart
    import optimize.sweep
    for module in (crutchenv.battery, optimize.multistart, optimize.sweep):
        assert module.map_tasks is executor.map_tasks, module.__name__
    assert not (ROOT / "optimize" / "executor.py").exists()
    sources = [p for folder in ("crutchenv", "optimize", "benchmarks", "examples")
               for p in sorted((ROOT / folder).rglob("*.py"))]
    assert len(sources) > 30
    offenders = [f"{p.relative_to(ROOT)}: {w}" for p in sources
                 if p != ROOT / "crutchenv" / "executor.py"
                 for w in _POOL_WORDS if w in p.read_text(encoding="utf-8")]
    assert not offenders, offenders


def test_an_interrupt_while_a_pool_runs_is_raised_between_its_waits():
    """Ctrl-C (or SIGTERM) during a pool map sets a flag instead of raising where
    the main thread happens to be (it could be inside concurrent.futures' own
    locking and leave a lock held); the map raises it at a safe point, at the
    latest at the block's end, and the former handlers come back."""
    from crutchenv.executor import _deferred_interrupts
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    for sig in before:
        reached = False
        with pytest.raises(KeyboardInterrupt):
            with _deferred_interrupts() as interrupted:
                os.kill(os.getpid(), sig)
                time.sleep(0.05)                 # the handler runs: nothing raised here
                reached = interrupted.is_set()
        assert reached
        assert {s: signal.getsignal(s) for s in before} == before
