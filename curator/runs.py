"""Training runs seen from the curator: start `python -m trainer train` as a child process
of a job, and mirror its run directory (status, metrics, per-set losses) into the store's
`runs` / `run_metrics` / `set_losses`.

The trainer never touches the store; this module reads what it writes, through `RunDir`.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

from curator.heatmaps import write_heatmaps
from curator.stages.base import Cancelled, StageContext, StageResult
from curator.stages.export.stage import FILES
from curator.store import Store
from curator.store.types import Export
from pipeline.patchsets.folder import is_patch_folder
from trainer.config import TrainConfig
from trainer.rundir import RunDir, read_metrics

GRACE_S = 30.0  # after a cancel request, SIGTERM the trainer if it has not stopped by then


def child_setup() -> None:
    """In the trainer child: a lower CPU priority (the app stays responsive while training
    saturates the cores), and SIGTERM when the worker dies (Linux), so a worker killed
    mid-job never leaves a trainer running beside the job's next attempt. SIGTERM makes the
    trainer stop after its current step and checkpoint."""
    os.nice(10)
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def metric_rows(rows: list[dict]) -> list[tuple[int, str, float]]:
    """metrics.jsonl lines as (step, key, value): loss, lr, pairs_per_s, and
    `eval/<descriptor>/<benchmark>` for evaluations."""
    out = []
    for r in rows:
        step = int(r.get("step", 0))
        for key in ("loss", "lr", "pairs_per_s"):
            if key in r:
                out.append((step, key, float(r[key])))
        for name, value in (r.get("eval") or {}).items():
            out.append((step, f"eval/{r.get('descriptor', 'model')}/{name}", float(value)))
    return out


def summary_of(rows: list[dict]) -> dict:
    """Last evaluation per descriptor ({descriptor: {benchmark: value}}), last loss, and the
    image-matching results when the run has them ({source: {group: {descriptor: figures}}})."""
    out: dict = {"eval": {}}
    for r in rows:
        if "eval" in r:
            out["eval"][r.get("descriptor", "model")] = r["eval"]
        if isinstance(r.get("matching"), dict):
            out["matching"] = r["matching"]
        if "loss" in r:
            out["loss"], out["step"] = r["loss"], r["step"]
    return out


def _patches(folder: str, split: str) -> str | None:
    """The patch file, or patch folder, an export wrote for `split`, if it still exists."""
    p = os.path.join(folder, FILES[split])
    if os.path.isfile(p):
        return p
    p = os.path.join(folder, FILES[f"{split}_folder"])
    return p if is_patch_folder(p) else None


def train_files(store: Store) -> list[str]:
    """Train files (or patch folders) of the recorded exports (newest first) that still
    exist."""
    out = []
    for e in store.exports():
        p = _patches(e.path, "train")
        if p and p not in out:
            out.append(p)
    return out


def test_file_of(train_file: str) -> str | None:
    """The test file (or folder) written beside a train file by the same export, if any."""
    return _patches(os.path.dirname(os.path.abspath(train_file)), "test")


def export_of(store: Store, train_file: str) -> Export | None:
    """The recorded export that wrote `train_file`, if any."""
    folder = os.path.abspath(os.path.dirname(train_file))
    return next((e for e in store.exports() if os.path.abspath(e.path) == folder), None)


def mirror_run(store: Store, run_dir: str, job_id: int | None = None) -> int | None:
    """Copy a run directory's state into the store (idempotent); returns the run id, or None
    while the directory holds no config yet."""
    run = RunDir(run_dir, create=False)
    cfg = run.read_config()
    if cfg is None:
        return None
    status = run.read_status() or {"state": "starting"}
    rows = read_metrics(run_dir)
    summary = {**summary_of(rows), "status": status}
    run_id = store.upsert_run(os.path.abspath(run_dir), job_id, cfg, status["state"], summary)
    store.add_run_metrics(run_id, metric_rows(rows))
    losses = run.read_losses() if status["state"] == "done" else None
    if losses is not None:
        edge, count = losses["mean_edge_0"], losses["count_0"]
        exp = export_of(store, TrainConfig.from_dict(cfg).datasets[0].path)
        store.set_run_losses(
            run_id,
            exp.id if exp else None,
            [(i, float(edge[i]), int(count[i])) for i in range(len(edge)) if count[i] > 0],
        )
    return run_id


def train_in_child(
    store: Store,
    run: RunDir,
    cfg: TrainConfig,
    ctx: StageContext,
    job_id: int | None,
    span: tuple[float, float] = (0.0, 1.0),
    label: str = "",
) -> int | None:
    """Train `cfg` into `run` in a child process (continuing the run there, if any),
    mirrored into the store every second until it ends; the job's progress moves through
    `span` and its messages start with `label`. Returns the run id; Cancelled or a
    RuntimeError when the run did not finish."""
    resume = run.has_run()  # a requeued job continues where it stopped
    with open(run.file(RunDir.JOB_CONFIG), "w") as f:
        f.write(cfg.to_json())
    log_path = run.file(RunDir.STDOUT)
    if job_id is not None:
        store.set_job_log(job_id, log_path)
    cmd = [sys.executable, "-m", "trainer", "train", "--out", run.path]
    cmd += ["--resume"] if resume else ["--config", run.file(RunDir.JOB_CONFIG)]
    with open(log_path, "a") as log:
        proc = subprocess.Popen(
            cmd, stdout=log, stderr=subprocess.STDOUT, cwd=os.getcwd(), preexec_fn=child_setup
        )
    asked = None
    while proc.poll() is None:
        time.sleep(1.0)
        mirror_run(store, run.path, job_id)
        st = run.read_status() or {}
        done = span[0] + (span[1] - span[0]) * st.get("progress", 0.0)
        ctx.report(done, label + (st.get("message") or st.get("state") or ""))
        if ctx.cancelled():
            if asked is None:
                run.request_cancel()
                asked = time.time()
            elif time.time() - asked > GRACE_S:
                proc.terminate()
    run_id = mirror_run(store, run.path, job_id)
    st = run.read_status() or {}
    if st.get("state") == "cancelled" or asked is not None:
        raise Cancelled()
    if proc.returncode != 0 or st.get("state") != "done":
        raise RuntimeError(
            st.get("message") or f"trainer exited with {proc.returncode}; see {log_path}"
        )
    return run_id


def run_training(store: Store, cfg: TrainConfig, ctx: StageContext) -> StageResult:
    """The train job: the trainer in a child process, mirrored until it ends."""
    job_id = ctx.inputs.get("job_id")
    run = RunDir(ctx.inputs.get("run_dir") or ctx.workspace.run_dir(job_id))
    run_id = train_in_child(store, run, cfg, ctx, job_id)
    written = write_heatmaps(store, run_id)
    summary = {"run_id": run_id, "run_dir": run.path, "heatmaps": len(written)}
    return StageResult(1, 1, summary, f"run #{run_id} in {run.path}")
