"""Training runs seen from the curator: start `python -m trainer train` as a child process
of a job, mirror its run directory (status.json, metrics.jsonl, set_losses.npz) into the
store's `runs` / `run_metrics` / `set_losses`, and draw loss heatmaps per view.

The trainer never touches the store; this module only reads what it writes.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np

from curator.store import Store
from pipeline.contact_sheet import write_png
from pipeline.heatmap import MID, draw_heatmap
from pipeline.imageio import FULL, read_gray
from trainer.config import TrainConfig
from trainer.rundir import read_metrics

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


def runs_root(store_path: str) -> str:
    """Run directories of jobs live beside the store: `<store dir>/runs/`."""
    return os.path.join(os.path.dirname(os.path.abspath(store_path)), "runs")


def _read_json(path: str) -> dict | None:
    try:
        with open(path) as f:
            return json.load(f)
    except (FileNotFoundError, json.JSONDecodeError):
        return None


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
    """Last evaluation per descriptor ({descriptor: {benchmark: value}}) and last loss."""
    out: dict = {"eval": {}}
    for r in rows:
        if "eval" in r:
            out["eval"][r.get("descriptor", "model")] = r["eval"]
        if "loss" in r:
            out["loss"], out["step"] = r["loss"], r["step"]
    return out


def train_files(store: Store) -> list[str]:
    """Train files of the recorded exports (newest first) that still exist."""
    out = []
    for e in store.rows("SELECT path FROM exports ORDER BY id DESC"):
        p = os.path.join(e["path"], "train_patches.pt")
        if os.path.exists(p) and p not in out:
            out.append(p)
    return out


def export_of(store: Store, train_file: str) -> dict | None:
    """The recorded export that wrote `train_file`, if any."""
    folder = os.path.abspath(os.path.dirname(train_file))
    for e in store.rows("SELECT * FROM exports ORDER BY id DESC"):
        if os.path.abspath(e["path"]) == folder:
            return e
    return None


def mirror_run(store: Store, run_dir: str, job_id: int | None = None) -> int | None:
    """Copy a run directory's state into the store (idempotent); returns the run id, or None
    while the directory holds no config yet."""
    cfg = _read_json(os.path.join(run_dir, "config.json"))
    if cfg is None:
        return None
    status = _read_json(os.path.join(run_dir, "status.json")) or {"state": "starting"}
    rows = read_metrics(run_dir)
    summary = {**summary_of(rows), "status": status}
    run_id = store.upsert_run(os.path.abspath(run_dir), job_id, cfg, status["state"], summary)
    store.add_run_metrics(run_id, metric_rows(rows))
    losses = os.path.join(run_dir, "set_losses.npz")
    if status["state"] == "done" and os.path.exists(losses):
        sl = np.load(losses)
        edge, count = sl["mean_edge_0"], sl["count_0"]
        exp = export_of(store, TrainConfig.from_dict(cfg).datasets[0].path)
        store.set_run_losses(run_id, exp["id"] if exp else None,
                             [(i, float(edge[i]), int(count[i])) for i in range(len(edge))
                              if count[i] > 0])
    return run_id


def run_training(store: Store, cfg: TrainConfig, params: dict, ctx) -> dict:
    """The train job: the trainer in a child process, mirrored until it ends."""
    from curator.jobs import JobCancelled
    run_dir = params.get("run_dir") or os.path.join(runs_root(store.path),
                                                    f"job-{ctx.job['id']}")
    os.makedirs(run_dir, exist_ok=True)
    resume = os.path.exists(os.path.join(run_dir, "config.json"))  # a requeued job
    cfg_path = os.path.join(run_dir, "job-config.json")
    with open(cfg_path, "w") as f:
        f.write(cfg.to_json())
    log_path = os.path.join(run_dir, "stdout.log")
    store.set_job_log(ctx.job["id"], log_path)
    cmd = [sys.executable, "-m", "trainer", "train", "--out", run_dir]
    cmd += ["--resume"] if resume else ["--config", cfg_path]
    with open(log_path, "a") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=os.getcwd(),
                                preexec_fn=child_setup)
    asked = None
    while proc.poll() is None:
        time.sleep(1.0)
        mirror_run(store, run_dir, ctx.job["id"])
        st = _read_json(os.path.join(run_dir, "status.json")) or {}
        try:
            ctx.update(st.get("progress", 0.0), st.get("message") or st.get("state"))
        except JobCancelled:
            if asked is None:
                open(os.path.join(run_dir, "cancel"), "w").close()
                asked = time.time()
            elif time.time() - asked > GRACE_S:
                proc.terminate()
    run_id = mirror_run(store, run_dir, ctx.job["id"])
    st = _read_json(os.path.join(run_dir, "status.json")) or {}
    if st.get("state") == "cancelled" or asked is not None:
        raise JobCancelled()
    if proc.returncode != 0 or st.get("state") != "done":
        raise RuntimeError(st.get("message") or f"trainer exited with {proc.returncode}; "
                           f"see {log_path}")
    written = write_heatmaps(store, run_id)
    return {"run_id": run_id, "run_dir": run_dir, "heatmaps": len(written)}


# -- loss heatmaps ---------------------------------------------------------------------------

def _train_sets(cfg: dict) -> dict:
    """LAFs, cam_idxs and view_names of a run's first training file (memory-mapped: the
    patches themselves are not read)."""
    import torch
    path = TrainConfig.from_dict(cfg).datasets[0].path
    data = torch.load(path, mmap=True, weights_only=True)
    return {"lafs": data["LAFs"].numpy(), "cams": data["cam_idxs"].numpy(),
            "names": list(data["view_names"]), "path": path}


def view_losses(store: Store, run_id: int) -> list[dict]:
    """Per training view of a run: sets, mean loss, share of high-loss sets (mean edge +
    margin > 1.0), sorted by that share (highest first); with the store's view id."""
    run = store.run(run_id)
    if run is None:
        return []
    margin = float(run["config"].get("loss_margin", 1.0))
    sets = _train_sets(run["config"])
    rows = store.run_losses(run_id)
    if not rows:
        return []
    idx = np.array([r["set_index"] for r in rows])
    loss = np.array([r["mean_edge"] for r in rows]) + margin
    manifest = _read_json(os.path.join(os.path.dirname(sets["path"]), "manifest.json")) or {}
    out = []
    for v, name in enumerate(sets["names"]):
        sel = sets["cams"][idx] == v
        if not sel.any():
            continue
        out.append({"view": name, "view_id": manifest.get("views", {}).get(name, {}).get(
                    "view_id"), "sets": int(sel.sum()), "mean_loss": float(loss[sel].mean()),
                    "high_share": float((loss[sel] > MID).mean())})
    return sorted(out, key=lambda r: -r["high_share"])


def heatmap(store: Store, run_id: int, view_name: str) -> np.ndarray | None:
    """The loss heatmap (BGR) of one training view of a run, or None without data."""
    run = store.run(run_id)
    if run is None:
        return None
    margin = float(run["config"].get("loss_margin", 1.0))
    sets = _train_sets(run["config"])
    if view_name not in sets["names"]:
        return None
    v = sets["names"].index(view_name)
    losses = np.full(len(sets["cams"]), np.nan)
    for r in store.run_losses(run_id):
        losses[r["set_index"]] = r["mean_edge"] + margin
    sel = np.nonzero(sets["cams"] == v)[0]
    manifest = _read_json(os.path.join(os.path.dirname(sets["path"]), "manifest.json")) or {}
    view_id = manifest.get("views", {}).get(view_name, {}).get("view_id")
    members = store.view_members(view_id) if view_id else []
    if not members:
        return None
    ref = read_gray(os.path.join(members[0]["root"], members[0]["path"]), FULL)
    lafs = sets["lafs"][sel]
    return draw_heatmap(ref, lafs[:, :, 2], lafs[:, 0, 0], losses[sel])


def write_heatmaps(store: Store, run_id: int) -> list[str]:
    """Write `heatmaps/<view>.png` in the run directory for every training view."""
    run = store.run(run_id)
    out = []
    for row in view_losses(store, run_id):
        img = heatmap(store, run_id, row["view"])
        if img is not None:
            path = os.path.join(run["run_dir"], "heatmaps", f"{row['view']}.png")
            write_png(path, img)
            out.append(path)
    return out
