"""The durable job queue's worker: every stage (and training) as a job.

Jobs live in the store (`jobs` table). A worker is its own process (`amos-curator worker`,
started by `serve` unless `--no-worker`) that claims one queued job at a time with a single
`UPDATE ... RETURNING`, runs it through the same stage functions as the CLI, and reports
progress and a heartbeat. Cancelling sets a flag the worker sees within seconds: stage jobs
stop between units (stages are resumable, so a rerun continues), training jobs are asked to
stop through their run directory's cancel file. On start-up, and while polling, a worker
settles running jobs whose worker died: failed, or queued again (`on_orphan="requeue"`).
"""
from __future__ import annotations

import os
import socket
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable, Iterable

from curator.appearance_stage import ClusterConfig, run_cluster
from curator.camera_selection import run_filter
from curator.config import from_dict, to_dict
from curator.executor import make_executor
from curator.export import ExportConfig, run_export
from curator.ingest import IngestConfig, run_ingest
from curator.register_stage import RegisterConfig, run_register
from curator.store import Store
from curator.views_stage import ViewsConfig, run_views
from pipeline.filters import FilterConfig
from trainer.config import TrainConfig

HEARTBEAT_S = 2.0      # a running job's heartbeat period
STALE_S = 30.0         # a heartbeat older than this means the worker is gone


class JobCancelled(Exception):
    """Raised inside a job when its cancel flag was seen."""


class JobContext:
    """What a running job uses to report progress; a background thread keeps the heartbeat
    fresh (long units included) and notices the cancel flag."""

    def __init__(self, store: Store, job: dict):
        self.store, self.job = store, job
        self.fraction, self.message = 0.0, "started"
        self.cancelled = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, daemon=True)
        self._thread.start()

    def _beat(self) -> None:
        while not self._stop.wait(HEARTBEAT_S):
            try:
                if self.store.heartbeat_job(self.job["id"], self.fraction, self.message):
                    self.cancelled = True
            except Exception:  # a busy store must not kill the job; the next beat retries
                pass

    def update(self, fraction: float, message: str | None = None) -> None:
        """Record progress (0..1); raises JobCancelled once cancelling was requested."""
        self.fraction = max(0.0, min(1.0, float(fraction)))
        if message:
            self.message = message
        if self.cancelled:
            raise JobCancelled()

    def progress(self, iterable: Iterable, n: int) -> Iterable:
        """The stages' progress hook: yields the items, reporting after each one."""
        self.update(0.0, f"0/{n}")
        for i, item in enumerate(iterable):
            yield item
            self.update((i + 1) / max(n, 1), f"{i + 1}/{n}")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


@dataclass(frozen=True)
class JobKind:
    config: type                       # the config dataclass: the UI's form, the job's params
    run: Callable[[Store, Any, dict, JobContext], dict]
    inputs: tuple[str, ...] = ()       # params beside the config (archive, out, ...)
    about: str = ""


def _stage(runner):
    def run(store, cfg, params, ctx):
        with make_executor(int(params.get("workers", 1))) as ex:
            r = runner(store, cfg, ex, ctx.progress)
        return {"units": r.n_units, "computed": r.n_computed, **r.summary}
    return run


def _ingest(store, cfg, params, ctx):
    with make_executor(int(params.get("workers", 1))) as ex:
        r = run_ingest(store, params["archive"], cfg, ex, ctx.progress)
    return {"cameras": r.n_cameras, "new": r.n_new, "errors": r.n_errors}


def _filter(store, cfg, params, ctx):
    with make_executor(int(params.get("workers", 1))) as ex:
        r = run_filter(store, cfg, ex, ctx.progress)
    return {"cameras": r.n_cameras, "kept": r.n_kept, "rejected": r.n_rejected}


def _export(store, cfg, params, ctx):
    r = run_export(store, params["out"], cfg, bool(params.get("overwrite")), ctx.progress)
    return {"path": r.path, **r.counts, "note": r.note}


def _train(store, cfg, params, ctx):
    from curator.runs import run_training  # the subprocess + mirroring loop
    return run_training(store, cfg, params, ctx)


KINDS: dict[str, JobKind] = {
    "ingest": JobKind(IngestConfig, _ingest, ("archive",), "record every image file"),
    "filter": JobKind(FilterConfig, _filter, (), "image filters and camera selection"),
    "cluster": JobKind(ClusterConfig, _stage(run_cluster), (), "appearance clustering"),
    "views": JobKind(ViewsConfig, _stage(run_views), (), "viewpoint clustering"),
    "register": JobKind(RegisterConfig, _stage(run_register), (), "precise registration"),
    "export": JobKind(ExportConfig, _export, ("out", "overwrite"), "AMOS Patches export"),
    "train": JobKind(TrainConfig, _train, ("run_dir",), "train a descriptor"),
}


def default_config(kind: str) -> dict:
    """The config of a job kind with its defaults, as the UI's editable form shows it."""
    cls = KINDS[kind].config
    return cls().to_dict() if cls is TrainConfig else to_dict(cls())


def build_config(kind: str, data: dict):
    """A job's typed config from its params (unknown settings are an error)."""
    cls = KINDS[kind].config
    if cls is TrainConfig:
        return TrainConfig.from_dict(data)
    return from_dict(cls, data)


def submit(store: Store, kind: str, config: dict | None = None, on_orphan: str = "fail",
           **inputs) -> int:
    """Validate and queue a job; returns its id."""
    if kind not in KINDS:
        raise ValueError(f"unknown job kind {kind!r}; one of {', '.join(KINDS)}")
    spec = KINDS[kind]
    missing = [k for k in spec.inputs if k not in inputs and k not in ("overwrite", "run_dir")]
    if missing:
        raise ValueError(f"{kind} needs {', '.join(missing)}")
    cfg = build_config(kind, config or {})
    data = cfg.to_dict() if isinstance(cfg, TrainConfig) else to_dict(cfg)
    return store.enqueue_job(kind, {"config": data, **inputs}, on_orphan)


def execute(store: Store, job: dict) -> None:
    """Run one claimed job to its end state (done / failed / cancelled)."""
    ctx = JobContext(store, job)
    try:
        spec = KINDS[job["kind"]]
        cfg = build_config(job["kind"], job["params"].get("config", {}))
        result = spec.run(store, cfg, job["params"], ctx)
        state, message = "done", "done"
    except JobCancelled:
        state, message, result = "cancelled", "cancelled", None
    except Exception as exc:  # a failed job is a row with the reason, not a dead worker
        state, message = "failed", f"{type(exc).__name__}: {exc}"
        result = {"traceback": traceback.format_exc(limit=8)}
    finally:
        ctx.close()
    store.finish_job(job["id"], state, message, result)


def _pid_alive(pid: int | None) -> bool:
    if not pid:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def orphan_test(host: str, stale_s: float = STALE_S) -> Callable[[dict], bool]:
    """A job's worker is dead when its process is gone (same host) or it stopped beating."""
    def is_dead(job: dict) -> bool:
        worker = job.get("worker") or ""
        if worker.startswith(host + ":") and not _pid_alive(job.get("pid")):
            return True
        return time.time() - (job.get("heartbeat_at") or 0) > stale_s
    return is_dead


def run_worker(db: str, once: bool = False, poll_s: float = 0.5, stale_s: float = STALE_S,
               stop: threading.Event | None = None) -> int:
    """Claim and run jobs until stopped (or, with `once`, until the queue is empty).
    Returns the number of jobs run."""
    store = Store(db)
    host = socket.gethostname()
    name = f"{host}:{os.getpid()}"
    is_dead = orphan_test(host, stale_s)
    n = 0
    while not (stop and stop.is_set()):
        store.reap_orphans(is_dead)
        job = store.claim_job(name, os.getpid())
        if job is None:
            if once:
                break
            time.sleep(poll_s)
            continue
        execute(store, job)
        n += 1
    return n
