"""One interface for parallel work: map a function over shards (one camera per task).

`SerialExecutor` runs in-process (tests, one worker); `ProcessExecutor` uses a pool of
spawned processes (never forked, so it is safe to start from a threaded server). Both yield
results lazily and in input order, so the caller writes them to the store as they arrive and
row order does not depend on scheduling. Any `concurrent.futures.Executor` (for example a Dask
`Client(...).get_executor()`) can be wrapped with `ProcessExecutor(pool=...)`.
"""
from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import Executor as _Futures
from concurrent.futures import ProcessPoolExecutor
from typing import Callable, Iterable, Iterator, Protocol


class Executor(Protocol):
    """What stage runners need from a parallel backend."""

    workers: int

    def map(self, fn: Callable, items: Iterable) -> Iterator: ...

    def close(self) -> None: ...


class _Closing:
    """`with make_executor(n) as ex:` closes the pool on the way out."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class SerialExecutor(_Closing):
    """Runs tasks one after the other in this process."""

    workers = 1

    def map(self, fn: Callable, items: Iterable) -> Iterator:
        return map(fn, items)

    def close(self) -> None:
        pass


class ProcessExecutor(_Closing):
    """Runs tasks on `workers` spawned processes (or on a given futures executor)."""

    def __init__(self, workers: int, pool: _Futures | None = None):
        self.workers = workers
        self._pool = pool or ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"),
                                                 initializer=_one_thread)

    def map(self, fn: Callable, items: Iterable) -> Iterator:
        return self._pool.map(fn, items)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def _one_thread() -> None:
    """Parallelism comes from processes; OpenCV's own threads would only oversubscribe."""
    import cv2
    cv2.setNumThreads(1)


def make_executor(workers: int | None) -> Executor:
    """`workers` <= 1: serial; None: one process per core; otherwise a pool of that size."""
    if workers is None:
        workers = os.cpu_count() or 1
    return SerialExecutor() if workers <= 1 else ProcessExecutor(workers)
