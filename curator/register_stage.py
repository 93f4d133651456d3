"""The `register` stage: ECC refinement of every (reference, image) pair of each kept view,
the acceptance tests, and the view's usable-pixel mask. As in the thesis a view with any
failed image is dropped; `on_failure="image"` drops only the failed images instead."""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from curator.cache import cache_path, cache_root
from curator.executor import Executor
from curator.stage import Progress, StageResult, run_units
from curator.store import Store
from curator.views_stage import h_json
from pipeline.contact_sheet import write_png
from pipeline.imageio import FULL, ImageError, read_gray
from pipeline.register import EccConfig, prepare_reference, refine_pair
from pipeline.view_mask import MaskConfig, view_mask
from pipeline.warp import warp_to_reference


VERSION = 3  # bump when a code change alters this stage's results


@dataclass(frozen=True)
class RegisterConfig:
    """Settings of the register stage."""

    ecc: EccConfig = field(default_factory=EccConfig)
    mask: MaskConfig = field(default_factory=MaskConfig)
    on_failure: str = "view"  # "view": drop the whole view (thesis); "image": drop the image
    min_images: int = 10      # with on_failure="image", a view keeps at least this many

    def __post_init__(self):
        if self.on_failure not in ("view", "image"):
            raise ValueError(f"on_failure must be 'view' or 'image', not {self.on_failure!r}")


def _register_view(view_id, members, cfg: RegisterConfig, mask_file):
    """Mask from the feature warps, then ECC on every pair inside that mask (a worker)."""
    grays, Hs = [], []
    for m in members:
        try:
            grays.append(read_gray(os.path.join(m["root"], m["path"]), FULL))
        except ImageError as exc:
            return None, f"image {m['image_id']} unreadable: {exc}", mask_file
        Hs.append(np.array(json.loads(m["h_initial"])).reshape(3, 3))
    ref = grays[0]
    size = (ref.shape[1], ref.shape[0])
    warped = [warp_to_reference(g, H, size) for g, H in zip(grays, Hs)]
    mask = view_mask([w for w, _ in warped], [c for _, c in warped], cfg.mask)
    results = [{"image_id": members[0]["image_id"], "h_refined": h_json(np.eye(3)),
                "ecc_rho": 1.0, "corner_err": 0.0, "status": "ok", "reason": None}]
    target = prepare_reference(ref, mask, cfg.ecc)
    for m, g, H0 in zip(members[1:], grays[1:], Hs[1:]):
        r = refine_pair(target, g, H0, cfg=cfg.ecc)
        results.append({"image_id": m["image_id"], "h_refined": h_json(r.H) if r.H is not None
                        else None, "ecc_rho": r.rho, "corner_err": r.shift_px,
                        "status": "ok" if r.ok else "failed", "reason": r.reason or None})
    write_png(mask_file, mask)
    return results, None, mask_file


def _outcome(results, error, mask_file, cfg: RegisterConfig):
    if results is None:
        return [], {"status": "dropped", "registered": 0, "reason": error}
    failed = [r for r in results if r["status"] == "failed"]
    rhos = [r["ecc_rho"] for r in results if r["status"] == "ok"]
    view = {"status": "auto", "reason": None, "registered": 1, "mask_path": mask_file,
            "n_images": len(results) - len(failed), "quality": min(rhos) if rhos else None}
    if failed and cfg.on_failure == "view":
        view.update(status="dropped", registered=0, n_images=len(results),
                    reason=f"registration failed for {len(failed)} of {len(results)} images "
                           f"({failed[0]['reason']})")
    elif failed:
        for r in failed:
            r["status"] = "dropped"
        if view["n_images"] < cfg.min_images:
            view.update(status="dropped", registered=0,
                        reason=f"only {view['n_images']} images registered")
    return results, view


def run_register(store: Store, cfg: RegisterConfig = RegisterConfig(),
                 executor: Executor | None = None,
                 progress: Progress = lambda it, n: it) -> StageResult:
    """Refine and check every kept view's registration, and compute its mask."""
    root = cache_root(store.path)
    _, reviewed = store.reviewed()  # a person's decisions are never recomputed away
    units = []
    for v in store.views_to_register():
        if v["id"] in reviewed:
            continue
        members = store.view_members(v["id"])
        tag = ",".join(str(m["image_id"]) for m in members)
        mask_file = cache_path(root, "masks", f"{v['id']}.png")
        units.append((str(v["id"]), tag, (v["id"], members, cfg, mask_file)))

    def save(key, result, version):
        results, error, mask_file = result
        # The store keeps paths relative to its cache, so a store can be moved with it.
        rows, view = _outcome(results, error, os.path.relpath(mask_file, root), cfg)
        store.save_registration(int(key), rows, view, version)

    def summarize():
        views = store.views()
        return {"registered": sum(1 for v in views if v["registered"] == 1 and
                                  v["status"] != "dropped"),
                "dropped": sum(1 for v in views if v["status"] == "dropped" and
                               v["registered"] == 0)}

    return run_units(store, "register", VERSION, cfg, units, _register_view, save, executor, progress,
                     summarize)
