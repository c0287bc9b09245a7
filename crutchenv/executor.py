"""Run independent tasks in parallel: in this process, a local process pool or Dask.

    results = map_tasks(fn, items, workers=2)                    # local pool
    results = map_tasks(fn, items, scheduler="tcp://host:8786")  # Dask distributed

`fn` must be a module-level function (it is pickled to the workers) that takes
one item and returns a picklable result; it should catch its own errors, so
one bad item does not end the others.  `on_result(i, result)` runs in the
calling process as each result arrives (to write it, or print progress); the
results come back in item order.  Local workers are *spawned* (not forked:
CasADi and MuJoCo hold state a fork would share) and ignore Ctrl-C, which
stops the pool in the parent instead.
"""

from __future__ import annotations

import os
import signal
from typing import Any, Callable, Sequence


def default_workers() -> int:
    """One worker per core."""
    return max(1, os.cpu_count() or 1)


def map_tasks(fn: Callable[[Any], Any], items: Sequence, workers: int | None = None,
              scheduler: str | None = None,
              on_result: Callable[[int, Any], None] | None = None) -> list:
    """``[fn(item) for item in items]``, in parallel; see the module docstring."""
    items = list(items)
    if scheduler is not None:
        return _map_dask(fn, items, scheduler, on_result)
    workers = min(workers or default_workers(), len(items))
    if workers <= 1:
        return _map_serial(fn, items, on_result)
    return _map_pool(fn, items, workers, on_result)


def _map_serial(fn, items, on_result) -> list:
    results = []
    for i, item in enumerate(items):
        results.append(fn(item))
        if on_result is not None:
            on_result(i, results[-1])
    return results


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _map_pool(fn, items, workers, on_result) -> list:
    import concurrent.futures as cf
    import multiprocessing as mp

    pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                  initializer=_ignore_sigint)
    results: list = [None] * len(items)
    try:
        futures = {pool.submit(fn, item): i for i, item in enumerate(items)}
        for fut in cf.as_completed(futures):
            i = futures[fut]
            results[i] = fut.result()
            if on_result is not None:
                on_result(i, results[i])
    except BaseException:
        terminate_pool(pool)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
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


def _map_dask(fn, items, address, on_result) -> list:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise RuntimeError("a Dask scheduler needs dask.distributed: pip install "
                           "'crutchgait[dask]'") from None
    client = Client(address)
    try:
        futures = client.map(fn, items, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        results: list = [None] * len(items)
        for fut in as_completed(futures):
            i = index[fut.key]
            results[i] = fut.result()
            if on_result is not None:
                on_result(i, results[i])
        return results
    finally:
        client.close()
