"""Stages on a Dask cluster: the same stage code as on the local process pool.

A `DaskExecutor` connects to an existing scheduler (`dask://HOST:PORT`, e.g. one started by
dask-jobqueue on an HPC system or dask-kubernetes) or starts a `LocalCluster` of one-thread
worker processes (`dask-local:N`) and stops it on close. Workers run the stage's unit
function and return its small record (numbers, small arrays); this process stays the only
writer of the SQLite store, writing each record as it arrives.

What holds on a cluster (and why):
- at most `window` units are in flight (4 per worker), and results come back in input
  order: millions of units never sit in the scheduler at once, and the store's rows come out
  in the same order as on one machine (the stores are identical);
- a worker that dies mid-unit has its units run again elsewhere (`retries`; a unit is a
  pure function of its inputs, so a rerun gives the same record);
- a scheduler that goes away stops the stage with `ClusterLost`; every stage resumes, so the
  rerun continues where it stopped;
- workers read the archive and write the store's cache (features, masks): both must be on
  storage every worker mounts at the same path, checked before a stage starts
  (`check_sees`).

Needs the optional extra: `pip install amos-curator[cluster]`.
"""
from __future__ import annotations

import importlib.util
import logging
import os
import secrets
from collections import deque
from typing import Callable, Iterable, Iterator

from curator.executor import ExecutorSpec, _Closing, _one_thread
from pipeline.config import ConfigError

try:  # the optional extra
    import distributed
    from distributed.diagnostics.plugin import WorkerPlugin
except ImportError:
    distributed, WorkerPlugin = None, object

CONNECT_TIMEOUT_S = 10   # a scheduler that does not answer in this time is an error
WINDOW_PER_WORKER = 4    # units in flight per worker
RETRIES = 3              # runs of one unit on workers that died under it


class ClusterLost(RuntimeError):
    """The Dask scheduler went away mid-stage (rerun the stage: it resumes)."""


def _dask():
    if distributed is None:
        raise ConfigError("a Dask executor needs the cluster extra: "
                          "pip install 'amos-curator[cluster]'")
    return distributed


def _worker_setup() -> None:
    """Every worker process: one OpenCV / torch thread (the cluster's parallelism is its
    processes), as on the local pool."""
    _one_thread()


class _OneThread(WorkerPlugin):
    """A Dask worker plugin: `_worker_setup` on every worker, restarted ones included."""

    name = "amos-curator-one-thread"

    def setup(self, worker) -> None:
        _worker_setup()


def _sees(probe: str, token: str, reads: list[str]) -> list[str]:
    """On a worker: the folders it cannot see (the cache's probe, the archives)."""
    missing = [p for p in reads if not os.path.exists(p)]
    try:
        with open(probe) as f:
            if f.read() == token:
                return missing
    except OSError:
        pass
    return [os.path.dirname(probe), *missing]


class DaskExecutor(_Closing):
    """Maps unit functions over a Dask cluster (see the module's notes)."""

    def __init__(self, spec: ExecutorSpec, window: int | None = None):
        distributed = _dask()
        self.spec, self._cluster = spec, None
        if spec.kind == "dask-local":
            self._cluster = distributed.LocalCluster(
                n_workers=spec.workers or os.cpu_count() or 1, threads_per_worker=1,
                processes=True, dashboard_address=":0", silence_logs=logging.ERROR,
                env={"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"})
            address = self._cluster.scheduler_address
        else:
            address = spec.address
        try:
            self.client = distributed.Client(address, timeout=CONNECT_TIMEOUT_S,
                                             set_as_default=False)
        except (OSError, TimeoutError) as exc:
            self._close_cluster()
            raise ConfigError(f"cannot reach the Dask scheduler at {spec}: {exc}") from exc
        self.client.register_plugin(_OneThread())
        if self._cluster is not None:
            self.client.wait_for_workers(spec.workers or 1, timeout=60)
        self.workers = max(1, sum(self.client.nthreads().values()))
        self.window = window or WINDOW_PER_WORKER * self.workers
        has_dashboard = spec.kind == "dask" or importlib.util.find_spec("bokeh") is not None
        self.dashboard = self.client.dashboard_link if has_dashboard else None

    def map(self, fn: Callable, items: Iterable) -> Iterator:
        """`fn` over `items` on the cluster; results lazily, in input order."""
        from distributed.client import FutureCancelledError  # noqa: I001 (the extra's)
        todo, running = iter(items), deque()

        def fill() -> None:
            for item in todo:
                running.append(self.client.submit(fn, item, pure=False, retries=RETRIES))
                if len(running) >= self.window:
                    return

        fill()
        try:
            while running:
                future = running.popleft()
                try:
                    result = future.result()
                except (FutureCancelledError, OSError, TimeoutError) as exc:
                    if self.client.status in ("running", "connecting") and \
                            not isinstance(exc, FutureCancelledError):
                        raise
                    raise ClusterLost(f"the Dask scheduler at {self.spec} went away "
                                      f"mid-stage ({type(exc).__name__}); rerun the stage "
                                      "to continue where it stopped") from exc
                future.release()
                fill()
                yield result
        finally:
            for future in running:  # a stopped stage leaves nothing queued on the cluster
                future.cancel()

    def check_sees(self, cache: str, reads: list[str]) -> None:
        """ConfigError unless every worker reads, at the same path, a token written here
        into `cache` (the store's cache, where workers write) and finds every path of
        `reads` (the archives: only looked at, never written)."""
        os.makedirs(cache, exist_ok=True)
        probe = os.path.join(cache, f".probe-{secrets.token_hex(6)}")
        token = secrets.token_hex(16)
        with open(probe, "w") as f:
            f.write(token)
        try:
            seen = self.client.run(_sees, probe, token, reads)
        finally:
            os.remove(probe)
        blind = {w: missing for w, missing in seen.items() if missing}
        if blind:
            raise ConfigError("Dask workers cannot see the store's files: " + "; ".join(
                f"{w} misses {', '.join(m)}" for w, m in sorted(blind.items()))
                + ". The archive and the store's cache must be on storage every worker "
                "mounts at the same path.")

    def close(self) -> None:
        try:
            self.client.close()
        finally:
            self._close_cluster()

    def _close_cluster(self) -> None:
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None
