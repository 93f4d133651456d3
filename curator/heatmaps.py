"""Loss heatmaps of a training run per view (thesis: "Distribution of Loss Values"): the
per-set losses the trainer left (mirrored into the store) drawn over each training view's
reference image, on a scale centred on the run's triplet margin."""

from __future__ import annotations

import os

import numpy as np

from curator.stages.export.stage import read_manifest
from curator.store import Store
from curator.store.types import Run
from pipeline.contact_sheet import write_png
from pipeline.heatmap import draw_heatmap, loss_scale
from pipeline.imageio import FULL, read_gray
from pipeline.patchsets.file import load_patches
from trainer.config import TrainConfig
from trainer.rundir import RunDir


def _train_sets(cfg: dict) -> dict:
    """LAFs, cam_idxs and view_names of a run's first training file or folder
    (memory-mapped: the patches themselves are not read), and its export's view ids by
    name."""
    path = TrainConfig.from_dict(cfg).datasets[0].path
    data = load_patches(path)
    manifest = read_manifest(os.path.dirname(path)) or {}
    ids = {name: v.get("view_id") for name, v in manifest.get("views", {}).items()}
    return {
        "lafs": data["LAFs"].numpy(),
        "cams": data["cam_idxs"].numpy(),
        "names": list(data["view_names"]),
        "view_ids": ids,
    }


def _margin(run: Run) -> float:
    return float(run.config.get("loss_margin", 1.0))


def view_losses(store: Store, run_id: int) -> list[dict]:
    """Per training view of a run: sets, mean loss, share of high-loss sets (loss above the
    margin: a negative closer than the positive), highest share first; with the view id."""
    run = store.run(run_id)
    rows = store.run_losses(run_id) if run else []
    if not rows:
        return []
    margin, sets = _margin(run), _train_sets(run.config)
    idx = np.array([r.set_index for r in rows])
    loss = np.array([r.mean_edge for r in rows]) + margin
    out = []
    for v, name in enumerate(sets["names"]):
        sel = sets["cams"][idx] == v
        if not sel.any():
            continue
        out.append(
            {
                "view": name,
                "view_id": sets["view_ids"].get(name),
                "sets": int(sel.sum()),
                "mean_loss": float(loss[sel].mean()),
                "high_share": float((loss[sel] > margin).mean()),
                "margin": margin,
            }
        )
    return sorted(out, key=lambda r: -r["high_share"])


def heatmap(store: Store, run_id: int, view_name: str) -> np.ndarray | None:
    """The loss heatmap (BGR) of one training view of a run, or None without data."""
    run = store.run(run_id)
    if run is None:
        return None
    margin, sets = _margin(run), _train_sets(run.config)
    if view_name not in sets["names"]:
        return None
    losses = np.full(len(sets["cams"]), np.nan)
    for r in store.run_losses(run_id):
        losses[r.set_index] = r.mean_edge + margin
    sel = np.nonzero(sets["cams"] == sets["names"].index(view_name))[0]
    view_id = sets["view_ids"].get(view_name)
    members = store.view_members(view_id) if view_id else []
    if not members:
        return None
    lafs = sets["lafs"][sel]
    return draw_heatmap(
        read_gray(members[0].file, FULL), lafs[:, :, 2], lafs[:, 0, 0], losses[sel], margin
    )


def scale_text(margin: float) -> str:
    """The colour scale of a run's heatmaps in words, e.g. "0.8 blue · 1.0 white · 1.2 red"."""
    low, mid, high = loss_scale(margin)
    return f"{low:.1f} blue · {mid:.1f} white · {high:.1f} red"


def write_heatmaps(store: Store, run_id: int) -> list[str]:
    """Write `heatmaps/<view>.png` in the run directory for every training view."""
    run = store.run(run_id)
    rundir, out = RunDir(run.run_dir, create=False), []
    for row in view_losses(store, run_id):
        img = heatmap(store, run_id, row["view"])
        if img is not None:
            write_png(rundir.heatmap_file(row["view"]), img)
            out.append(rundir.heatmap_file(row["view"]))
    return out
