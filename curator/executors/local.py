"""Local executors: `SerialExecutor` runs in-process (tests, one worker);
`ProcessExecutor` uses a pool of spawned processes (never forked, so it is safe to start from
a threaded server). `make_executor` builds the executor of any spec, the Dask one
(`curator.executors.dask_cluster`) only when the spec asks for it.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Executor as _Futures
from concurrent.futures import ProcessPoolExecutor

from curator.executors.base import Closing, Executor, ExecutorSpec, one_thread, parse_executor


class SerialExecutor(Closing):
    """Runs tasks one after the other in this process."""

    workers = 1

    def map(self, fn: Callable, items: Iterable) -> Iterator:
        return map(fn, items)

    def close(self) -> None:
        pass


class ProcessExecutor(Closing):
    """Runs tasks on `workers` spawned processes (or on a given futures executor)."""

    def __init__(self, workers: int, pool: _Futures | None = None):
        self.workers = workers
        self._pool = pool or ProcessPoolExecutor(
            workers, mp_context=mp.get_context("spawn"), initializer=one_thread
        )

    def map(self, fn: Callable, items: Iterable) -> Iterator:
        return self._pool.map(fn, items)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def make_executor(workers: int | None = None, spec: str | ExecutorSpec | None = None) -> Executor:
    """The executor of a spec (`parse_executor`); without one, `workers` <= 1: serial,
    None: one process per core, otherwise a process pool of that size."""
    sp = spec if isinstance(spec, ExecutorSpec) else parse_executor(spec, workers)
    if sp.kind != "local":
        from curator.executors.dask_cluster import DaskExecutor  # dask only when asked for

        return DaskExecutor(sp)
    n = sp.workers if sp.workers is not None else os.cpu_count() or 1
    return SerialExecutor() if n <= 1 else ProcessExecutor(n)
