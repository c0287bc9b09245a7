"""Run independent tasks in parallel: in this process, a local process pool or Dask.

    results = map_tasks(fn, items, workers=2)                    # local pool
    results = map_tasks(fn, items, scheduler="tcp://host:8786")  # Dask distributed

The one executor of the package: multistart (:mod:`optimize.multistart`),
sweeps (:mod:`optimize.sweep`) and the perturbation battery
(:mod:`crutchenv.battery`) run on it.  The contract:

- ``fn`` is a module-level function (it is pickled to the workers) that takes
  one item and returns a picklable result.  The results come back in item
  order; ``on_result(i, result)`` runs in the calling process as each result
  arrives (to write it, or print progress).
- A task that raises: with ``on_error``, ``on_error(i, exception)`` runs in
  the calling process, the task's result stays None and the others go on;
  without it the map stops (a pool's workers are terminated) and the exception
  propagates.  ``fn`` should catch the errors it expects, so one bad item does
  not end the others.
- A local worker process that dies (killed, crashed) ends the map with
  :class:`WorkerDied`, after ``on_result`` has seen every result that arrived;
  the tasks in flight are lost.
- ``initializer(*initargs)`` prepares a worker for the tasks: once in each
  pool worker, once in this process when the map runs serially, before every
  task on Dask.  It is the way to give every task the same large data once
  (the battery's gaits and controllers) instead of with each item.
- A task may call :func:`emit` to report progress before it returns (a
  sweep's chain reports each case as it finishes): ``on_message(message)``
  runs in the calling process as each message arrives, a task's messages in
  the order it emitted them and before its ``on_result``.  Messages must be
  picklable; on a pool a large one (over the pipe's 64 KiB) holds its worker
  until the parent reads it (every ``POLL_S``).  A worker that dies while
  sending one may lose it, so a task's result should repeat what matters.
- :func:`parent_alive`, in a pool worker: False once the process that started
  the pool is gone (a long task should stop instead of working for nobody).
- Local workers are *spawned*, not forked (CasADi and MuJoCo hold state a fork
  would share), and ignore Ctrl-C: a KeyboardInterrupt in the calling process
  (Ctrl-C, or SIGTERM while a pool runs in the main thread) terminates the
  workers and propagates.  A script that maps on a pool must guard its top
  level with ``if __name__ == "__main__":`` (spawned workers import it).
"""

from __future__ import annotations

import contextlib
import os
import pickle
import signal
import threading
import time
import uuid
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable, Sequence

POLL_S = 0.2      # how often the parent looks for messages and finished tasks


class WorkerDied(BrokenProcessPool):
    """A local worker process ended abruptly (killed, out of memory, crashed); the
    pool is gone with the tasks in flight."""


def default_workers() -> int:
    """One worker per core."""
    return max(1, os.cpu_count() or 1)


def map_tasks(fn: Callable[[Any], Any], items: Sequence, workers: int | None = None,
              scheduler: str | None = None,
              on_result: Callable[[int, Any], None] | None = None, *,
              on_error: Callable[[int, BaseException], None] | None = None,
              on_message: Callable[[Any], None] | None = None,
              initializer: Callable[..., None] | None = None, initargs: tuple = ()) -> list:
    """``[fn(item) for item in items]``, in parallel; see the module docstring.

    Args:
        fn, items: the tasks.
        workers: local pool size (default :func:`default_workers`, at most one per
            item); 1 (or a single item) runs the tasks in this process.  Ignored
            with `scheduler`.
        scheduler: a Dask scheduler address (``tcp://host:8786``; needs
            ``dask.distributed`` and this package on its workers).
        on_result, on_error, on_message, initializer, initargs: see the module
            docstring.
    """
    items = list(items)
    kw = dict(on_result=on_result, on_error=on_error, on_message=on_message,
              initializer=initializer, initargs=tuple(initargs))
    if scheduler is not None:
        return _map_dask(fn, items, scheduler, **kw)
    workers = min(workers or default_workers(), len(items))
    if workers <= 1:
        return _map_serial(fn, items, **kw)
    return _map_pool(fn, items, workers, **kw)


# ----------------------------------------------------------------- the task side
_LOCAL = threading.local()        # .sink: where emit() sends, in this thread
_PROCESS: dict = {"queue": None, "parent": None}     # set in a pool worker


def emit(message: Any) -> None:
    """From inside a task: send `message` to the map's ``on_message`` (nothing
    happens when the map has none, or outside a map)."""
    sink = getattr(_LOCAL, "sink", None)
    if sink is not None:
        sink(message)
    elif _PROCESS["queue"] is not None:
        _PROCESS["queue"].put(message)      # synchronous: in the pipe before the result


def parent_alive() -> bool:
    """False in a pool worker whose parent (the mapping process) is gone; else True."""
    parent = _PROCESS["parent"]
    return parent is None or os.getppid() == parent


def _discard(message: Any) -> None:
    pass


@contextlib.contextmanager
def _sink(sink: Callable[[Any], None]):
    """emit() calls `sink` in this thread for the duration."""
    old = getattr(_LOCAL, "sink", None)
    _LOCAL.sink = sink
    try:
        yield
    finally:
        _LOCAL.sink = old


def _init_worker(messages, initializer, initargs) -> None:
    """A pool worker's start: SIGINT left to the parent, the message queue, the
    parent's pid, then the map's own initializer."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _PROCESS.update(queue=messages, parent=os.getppid())
    if initializer is not None:
        initializer(*initargs)


def _dask_task(fn, item, queue_name, initializer, initargs):
    """One task on a Dask worker (a thread of it): initializer, message sink, fn."""
    if initializer is not None:
        initializer(*initargs)
    sink = _discard
    if queue_name is not None:
        from distributed import Queue
        q = Queue(queue_name)
        sink = lambda message: q.put(pickle.dumps(message))   # noqa: E731
    with _sink(sink):
        return fn(item)


# --------------------------------------------------------------- the parent side
def _map_serial(fn, items, on_result, on_error, on_message, initializer, initargs) -> list:
    if initializer is not None:
        initializer(*initargs)
    results: list = [None] * len(items)
    with _sink(on_message or _discard):
        for i, item in enumerate(items):
            _deliver(i, lambda: fn(item), results, on_result, on_error)
    return results


def _deliver(i, get, results, on_result, on_error) -> None:
    """``results[i] = get()`` and on_result; a failure goes to on_error (raised
    without one; a dead pool is always raised)."""
    try:
        results[i] = get()
    except BrokenProcessPool:
        raise
    except Exception as exc:
        if on_error is None:
            raise
        on_error(i, exc)
        return
    if on_result is not None:
        on_result(i, results[i])


@contextlib.contextmanager
def _deferred_interrupts():
    """While a pool runs in the main thread, SIGINT (Ctrl-C) and SIGTERM set the
    Event this yields instead of raising wherever the main thread happens to be;
    the pool's loop raises KeyboardInterrupt when it sees it (within ``POLL_S``),
    or the ``with`` block's end, if it came after the loop's last look.
    Raised asynchronously, the interrupt could land inside concurrent.futures'
    own locking (``wait`` takes every future's lock for a moment) and leave a
    lock held, so that the pool's shutdown waited for ever.  Outside the main
    thread no handler can be set: yields None."""
    if threading.current_thread() is not threading.main_thread():
        yield None
        return
    interrupted = threading.Event()

    def note(signum, frame):
        interrupted.set()

    old = {sig: signal.signal(sig, note) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield interrupted
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    if interrupted.is_set():        # after the loop's last look: not lost
        raise KeyboardInterrupt


def _drain(messages, on_message) -> None:
    """Every message in the pool's queue to on_message (only this process reads)."""
    while messages is not None and not messages.empty():
        on_message(messages.get())


def _map_pool(fn, items, workers, on_result, on_error, on_message, initializer,
              initargs) -> list:
    import concurrent.futures as cf
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    # A SimpleQueue has no feeder thread: a task's messages are in the pipe before
    # the pool sends its result, so the drain after a finished task has them all.
    messages = ctx.SimpleQueue() if on_message is not None else None
    pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                  initializer=_init_worker,
                                  initargs=(messages, initializer, initargs))
    results: list = [None] * len(items)
    try:
        with _deferred_interrupts() as interrupted:
            futures = {pool.submit(fn, item): i for i, item in enumerate(items)}
            pending = set(futures)
            while pending:
                finished, pending = cf.wait(pending, timeout=POLL_S,
                                            return_when=cf.FIRST_COMPLETED)
                if interrupted is not None and interrupted.is_set():
                    raise KeyboardInterrupt
                _drain(messages, on_message)
                for fut in sorted(finished, key=futures.get):
                    try:
                        _deliver(futures[fut], fut.result, results, on_result, on_error)
                    except BrokenProcessPool as exc:
                        _drain(messages, on_message)
                        raise WorkerDied("a worker process died; the tasks in flight "
                                         "are lost") from exc
            _drain(messages, on_message)
    except BaseException:
        terminate_pool(pool)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        if messages is not None:
            messages.close()
    return results


def terminate_pool(pool) -> None:
    """Stop a pool's worker processes at once (they ignore SIGINT)."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    for proc in procs:
        proc.join(timeout=2.0)
    pool.shutdown(wait=False, cancel_futures=True)


def _map_dask(fn, items, address, on_result, on_error, on_message, initializer,
              initargs) -> list:
    try:
        from distributed import Client, Queue
    except ImportError:
        raise RuntimeError("a Dask scheduler needs dask.distributed: pip install "
                           "'crutchgait[dask]'") from None
    client = Client(address)
    futures: list = []
    try:
        tag = uuid.uuid4().hex
        queue_name = f"crutchgait-{tag}" if on_message is not None else None
        messages = Queue(queue_name, client=client) if queue_name else None
        stem = getattr(fn, "__name__", "task")
        futures = [client.submit(_dask_task, fn, item, queue_name, initializer, initargs,
                                 pure=False, key=f"{stem}-{i}-{tag}")
                   for i, item in enumerate(items)]
        index = {f.key: i for i, f in enumerate(futures)}
        results: list = [None] * len(items)
        pending = set(futures)

        def drain():
            if messages is not None:
                for message in messages.get(batch=True):
                    on_message(pickle.loads(message))

        while pending:
            time.sleep(POLL_S)
            finished = sorted((f for f in pending if f.done()), key=lambda f: index[f.key])
            drain()         # after the look: a finished task's messages are all queued
            for fut in finished:
                pending.discard(fut)
                i = index[fut.key]
                if fut.status == "finished":
                    results[i] = fut.result()
                    if on_result is not None:
                        on_result(i, results[i])
                    continue
                if on_error is None:
                    fut.result()                     # raises the task's error
                try:
                    exc = fut.exception()
                except BaseException as err:         # noqa: BLE001 - cancelled
                    exc = err
                on_error(i, exc if exc is not None else RuntimeError(
                    f"task {i} {fut.status}"))
        drain()
        return results
    except BaseException:
        for f in futures:
            f.cancel()
        raise
    finally:
        client.close()
