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
- a worker that dies mid-unit has its units run again elsewhere (Dask's
  `distributed.scheduler.allowed-failures`, 3 by default: a unit is a pure function of its
  inputs, so a rerun gives the same record); a unit that kills every worker it runs on, and
  a scheduler that goes away, stop the stage with `ClusterLost`; every stage resumes, so the
  rerun continues where it stopped (a unit that raises is reported as it would be locally);
- workers read the archive and write the store's cache (features, masks): both must be on
  storage every worker mounts at the same path, checked before a stage starts
  (`check_sees`).

Needs the optional extra: `pip install amos-curator[cluster]`.
"""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import os
import secrets
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator

from curator.executors.base import Closing, ClusterLost, ExecutorSpec, one_thread
from pipeline.config import ConfigError

try:  # the optional extra
    import distributed
    from distributed.diagnostics.plugin import WorkerPlugin
except ImportError:
    distributed, WorkerPlugin = None, object

CONNECT_TIMEOUT_S = 10  # a scheduler that does not answer in this time is an error
WORKERS_TIMEOUT_S = 60  # a cluster with no worker after this long is an error
WINDOW_PER_WORKER = 4  # units in flight per worker
POLL_S = 5.0  # how often a wait for a unit looks at the cluster


def _dask():
    if distributed is None:
        raise ConfigError(
            "a Dask executor needs the cluster extra: pip install 'amos-curator[cluster]'"
        )
    return distributed


class _OneThread(WorkerPlugin):
    """A Dask worker plugin: one OpenCV / torch thread in every worker process, restarted
    ones included (the cluster's parallelism is its processes, as on the local pool)."""

    name = "amos-curator-one-thread"

    def setup(self, worker) -> None:
        """Called by Dask on every worker that joins."""
        one_thread()


def _sees(probe: str, token: str, reads: list[str]) -> list[str]:
    """On a worker: what it cannot reach - the cache (read the driver's token, write and
    remove a file of its own) and the archive folders (looked at, never written)."""
    missing = [p for p in reads if not os.path.exists(p)]
    cache = os.path.dirname(probe)
    try:
        with open(probe) as f:
            ok = f.read() == token
        mine = f"{probe}-{os.getpid()}"
        with open(mine, "w") as f:
            f.write(token)
        os.remove(mine)
    except OSError:
        ok = False
    return missing if ok else [f"{cache} (read and write)", *missing]


class DaskExecutor(Closing):
    """Maps unit functions over a Dask cluster (see the module's notes)."""

    def __init__(self, spec: ExecutorSpec, window: int | None = None):
        distributed = _dask()
        self.spec, self._cluster, self.client, self._window = spec, None, None, window
        try:
            if spec.kind == "dask-local":
                # this machine only: the scheduler and dashboard listen on loopback
                self._cluster = distributed.LocalCluster(
                    n_workers=spec.workers or os.cpu_count() or 1,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    dashboard_address="127.0.0.1:0",
                    silence_logs=logging.ERROR,
                    env={"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"},
                )
            address = self._cluster.scheduler_address if self._cluster else spec.address
            try:
                self.client = distributed.Client(
                    address, timeout=CONNECT_TIMEOUT_S, set_as_default=False
                )
            except (OSError, TimeoutError) as exc:
                raise ConfigError(f"cannot reach the Dask scheduler at {spec}: {exc}") from exc
            self.client.register_plugin(_OneThread())
            try:  # an adaptive cluster may start empty: wait for its first worker
                self.client.wait_for_workers(
                    spec.workers if self._cluster else 1, timeout=WORKERS_TIMEOUT_S
                )
            except TimeoutError as exc:
                raise ConfigError(
                    f"no Dask worker joined the scheduler at {spec} in {WORKERS_TIMEOUT_S} s"
                ) from exc
            self._sized = 0.0
            self._size()
            self.dashboard = self._dashboard()
        except BaseException:
            self.close()  # nothing left running on a failed start
            raise

    def _size(self) -> None:
        """Workers and the window from the cluster as it is now (it may grow or shrink)."""
        self.workers = max(1, sum(self.client.nthreads().values()))
        self.window = self._window or WINDOW_PER_WORKER * self.workers
        self._sized = time.monotonic()

    def _dashboard(self) -> str | None:
        if self._cluster is not None and importlib.util.find_spec("bokeh") is None:
            return None  # a LocalCluster serves its dashboard only with bokeh installed
        try:
            return self.client.dashboard_link
        except (KeyError, AttributeError):  # a scheduler without a dashboard
            return None

    def map(self, fn: Callable, items: Iterable) -> Iterator:
        """`fn` over `items` on the cluster; results lazily, in input order."""
        from distributed import KilledWorker  # noqa: I001 (the extra's)
        from distributed.client import FutureCancelledError

        todo, running = iter(items), deque()

        def fill() -> None:
            if time.monotonic() - self._sized > POLL_S:
                self._size()
            for item in todo:
                running.append(self.client.submit(fn, item, pure=False))
                if len(running) >= self.window:
                    return

        fill()
        try:
            while running:
                future = running.popleft()
                while True:  # look at the cluster now and then while a long unit runs
                    try:
                        result = future.result(timeout=POLL_S)
                        break
                    except TimeoutError:
                        if self.client.status != "running":
                            raise ClusterLost(self._lost("no answer")) from None
                    except KilledWorker as exc:
                        raise ClusterLost(
                            "a unit killed every Dask worker it ran on (out of "
                            f"memory? {exc}); the stage stopped, a rerun "
                            "continues where it stopped"
                        ) from exc
                    except (FutureCancelledError, OSError) as exc:
                        if self.client.status == "running" and not isinstance(
                            exc, FutureCancelledError
                        ):
                            raise
                        raise ClusterLost(self._lost(type(exc).__name__)) from exc
                future.release()
                fill()
                yield result
        finally:
            if running and self.client.status in ("running", "connecting"):
                # a stopped stage leaves nothing queued on the cluster (which may be gone)
                with contextlib.suppress(Exception):
                    self.client.cancel(list(running))

    def _lost(self, why: str) -> str:
        return (
            f"the Dask scheduler at {self.spec} went away mid-stage ({why}); rerun the "
            "stage to continue where it stopped"
        )

    def check_sees(self, cache: str, reads: list[str]) -> None:
        """ConfigError unless every worker reads, at the same path, a token written here
        into `cache` (the store's cache, where workers write) and finds every path of
        `reads` (the archives: only looked at, never written) that this machine sees."""
        reads = [p for p in reads if os.path.exists(p)]  # a moved archive is not theirs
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
            raise ConfigError(
                "Dask workers cannot see the store's files: "
                + "; ".join(f"{w} misses {', '.join(m)}" for w, m in sorted(blind.items()))
                + ". The archive and the store's cache must be on storage every worker "
                "mounts at the same path."
            )

    def close(self) -> None:
        """Disconnect, and stop the cluster this executor started (a `dask-local` one)."""
        try:
            if self.client is not None:
                self.client.close()
        finally:
            if self._cluster is not None:
                self._cluster.close()
                self._cluster = None
