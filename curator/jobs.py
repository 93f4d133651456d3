"""The durable job queue's worker: every stage of the registry (and training) as a job.

Jobs live in the store (`jobs` table). A worker is its own process (`amos-curator worker`,
started by `serve` unless `--no-worker`) that claims one queued job at a time in one atomic
statement of the store, runs it through the same stage functions as the CLI, and reports
progress and a heartbeat. Cancelling sets a flag the worker sees within seconds: stage jobs
stop between units (stages are resumable, so a rerun continues), training jobs are asked to
stop through their run directory. On start-up, and while polling, a worker settles running
jobs whose worker died: failed, or queued again (`on_orphan="requeue"`).
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import traceback
from collections.abc import Callable, Iterable

from curator.executors.base import ExecutorSpec, parse_executor
from curator.executors.local import make_executor
from curator.roots import DataRoots
from curator.stages.base import Cancelled, StageContext
from curator.stages.registry import STAGES, stage
from curator.store import Fenced, Store
from curator.store.types import Job
from curator.workspace import Workspace
from pipeline.config import ConfigError, from_dict, to_dict

log = logging.getLogger(__name__)
HEARTBEAT_S = 2.0  # a running job's heartbeat period
STALE_S = 30.0  # a heartbeat older than this means the worker is gone


class JobContext:
    """What a running job reports through; a background thread keeps the heartbeat fresh
    (long units included) and notices the cancel flag."""

    def __init__(self, store: Store, job: Job):
        self.store, self.job = store, job
        self.fraction, self.message = 0.0, "started"
        self.cancelled = self.fenced = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, daemon=True)
        self._thread.start()

    def _beat(self) -> None:
        while not self._stop.wait(HEARTBEAT_S):
            try:
                if self.store.heartbeat_job(self.job.id, self.fraction, self.message):
                    self.cancelled = True
            except Fenced:  # another worker took the job over: stop at once
                self.fenced = self.cancelled = True
                return
            except Exception:  # a busy store must not kill the job; the next beat retries
                pass

    def update(self, fraction: float, message: str | None = None) -> None:
        """Record progress (0..1)."""
        self.fraction = max(0.0, min(1.0, float(fraction)))
        if message:
            self.message = message

    def progress(self, iterable: Iterable, n: int) -> Iterable:
        """The stages' progress hook: yields the items, reporting after each one, and stops
        the stage (between units) once cancelling was requested."""
        self.update(0.0, f"0/{n}")
        for i, item in enumerate(iterable):
            yield item
            self.update((i + 1) / max(n, 1), f"{i + 1}/{n}")
            if self.fenced:
                raise Fenced(f"job {self.job.id} was taken over by another worker")
            if self.cancelled:
                raise Cancelled()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


def default_config(kind: str) -> dict:
    """The config of a job kind with its defaults, as the UI's editable form shows it."""
    return to_dict(stage(kind).config())


def check_job(
    kind: str, config: dict | None, inputs: dict, roots: DataRoots
) -> tuple[object, dict]:
    """(typed config, checked inputs) of a job, or a ConfigError naming what is wrong: every
    setting by type and range, every input by the stage's declaration, every path it reads or
    writes against `roots`."""
    st = stage(kind)
    inputs = dict(inputs)
    workers = inputs.pop("workers", 1)
    executor = job_executor(inputs.pop("executor", ""), workers)
    if executor and not st.parallel:
        raise ConfigError(f"{kind} runs in the worker itself: it takes no executor")
    cfg = from_dict(st.config, config or {})
    checked = st.check_inputs(inputs)
    for i in st.inputs:
        if i.name in checked and i.kind == "dir":
            roots.check_read(i.name, checked[i.name])
        elif i.name in checked and i.kind == "path":
            roots.check_write(i.name, checked[i.name])
    for name, path in st.reads(cfg):
        roots.check_read(name, path)
    return cfg, {**checked, "workers": workers, "executor": executor}


def job_executor(text, workers) -> str:
    """A job's `executor` input checked: "" (the worker's own, see `resolve_executor`),
    "cluster" (the Dask cluster the worker was started with) or `local[:N]`. A job never
    names a scheduler or starts a cluster itself: a page that can queue jobs must not make
    the worker connect anywhere or open ports."""
    parse_executor(None, workers)  # workers checked by the same rule
    if not isinstance(text, str):
        raise ConfigError(f"executor must be a string, got {text!r}")
    text = text.strip()
    if text in ("", "cluster"):
        return text
    spec = parse_executor(text, workers)
    if spec.kind != "local":
        raise ConfigError(
            f"a job cannot choose {text!r}: start the worker with --executor "
            "dask://HOST:PORT (or dask-local:N) and give the job executor "
            "'cluster'"
        )
    return str(spec)


def resolve_executor(text: str, workers: int, default: ExecutorSpec | None) -> ExecutorSpec:
    """The executor a checked job runs on, given the worker's own (`worker --executor`)."""
    if text == "cluster":
        if default is None or default.kind == "local":
            raise ConfigError(
                "the job asks for the cluster, but this worker was started "
                "without --executor dask://HOST:PORT (or dask-local:N)"
            )
        return default
    if text:
        return parse_executor(text, workers)
    return default if default is not None else parse_executor(None, workers)


def submit(
    store: Store,
    kind: str,
    config: dict | None = None,
    on_orphan: str = "fail",
    roots: DataRoots | None = None,
    **inputs,
) -> int:
    """Validate and queue a job (paths against `roots`, default: the store's recorded data
    folders); returns its id."""
    cfg, inputs = check_job(kind, config, inputs, roots or DataRoots.of(store))
    return store.enqueue_job(kind, {"config": to_dict(cfg), **inputs}, on_orphan)


def execute(
    store: Store, job: Job, roots: DataRoots | None = None, executor: ExecutorSpec | None = None
) -> None:
    """Run one claimed job to its end state (done / failed / cancelled). Everything the job
    writes goes through a store fenced with its claim token: if another worker took the job
    over meanwhile (this one was frozen), nothing more is written and the job is left to it.
    `executor`: the worker's own (`worker --executor`), for jobs that do not choose one."""
    own = Store(store.path)
    own.fence = (job.id, job.claim_token)
    jc = JobContext(own, job)
    try:
        params = dict(job.params)
        cfg, inputs = check_job(
            job.kind, params.pop("config", {}), params, roots or DataRoots.of(own)
        )
        st = stage(job.kind)
        chosen, workers = inputs.pop("executor"), inputs.pop("workers")
        spec = (
            resolve_executor(chosen, workers, executor)
            if st.parallel
            else parse_executor("local:1")
        )  # export and training run in the worker itself
        ws = Workspace(own.path)
        with make_executor(spec=spec) as ex:
            if st.parallel:
                ex.check_sees(ws.cache, own.archive_roots(inputs.get("archive")))
                own.job_runs_on(job.id, str(spec), ex.dashboard)
            ctx = StageContext(
                ws,
                ex,
                jc.progress,
                {**inputs, "job_id": job.id},
                lambda: jc.cancelled,
                jc.update,
            )
            result = st.run(own, cfg, ctx).record()
        state, message = "done", "done"
    except Fenced:
        log.warning("job %s: taken over by another worker; this worker stops it", job.id)
        return
    except Cancelled:
        state, message, result = "cancelled", "cancelled", None
    except Exception as exc:  # a failed job is a row with the reason, not a dead worker
        state, message = "failed", f"{type(exc).__name__}: {exc}"
        result = {"traceback": traceback.format_exc(limit=8)}
    finally:
        jc.close()
    try:
        own.finish_job(job.id, state, message, result)
    except Fenced:
        log.warning("job %s: taken over before it could finish here", job.id)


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


def orphan_test(host: str, stale_s: float = STALE_S) -> Callable[[Job], bool]:
    """A job's worker is dead when its process is gone (same host) or it stopped beating."""

    def is_dead(job: Job) -> bool:
        worker = job.worker or ""
        if worker.startswith(host + ":") and not _pid_alive(job.pid):
            return True
        return time.time() - (job.heartbeat_at or 0) > stale_s

    return is_dead


def run_worker(
    db: str,
    once: bool = False,
    poll_s: float = 0.5,
    stale_s: float = STALE_S,
    stop: threading.Event | None = None,
    data_roots: tuple[str, ...] = (),
    executor: str | None = None,
) -> int:
    """Claim and run jobs until stopped (or, with `once`, until the queue is empty); every
    job's paths are checked again here against the store's data folders plus `data_roots`.
    `executor`: a spec for the jobs that do not choose one (and the cluster of those that
    ask for "cluster"). Returns the number of jobs run."""
    default = parse_executor(executor) if executor else None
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
        execute(store, job, DataRoots.of(store, data_roots), default)
        n += 1
    return n


KINDS = tuple(STAGES)  # the job kinds: one per stage of the registry
