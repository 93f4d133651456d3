"""The `register` stage: ECC refinement of every (reference, image) pair of each kept view,
the acceptance tests, and the view's usable-pixel mask. As in the thesis a view with any
failed image is dropped; `on_failure="image"` drops only the failed images instead."""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from curator.stages.base import Stage, StageContext, StageResult, run_units
from curator.store import Store
from curator.store.results import REGISTER_STAGE, MemberRefinement, ViewOutcome
from curator.store.types import INTENSITY, REFERENCE, STRUCTURE
from pipeline.config import section, setting
from pipeline.contact_sheet import write_png
from pipeline.imageio import FULL, ImageError, read_gray
from pipeline.overlay import boxes_mask
from pipeline.register import EccConfig, prepare_reference, refine_pair
from pipeline.register_robust import (
    Bridge,
    RobustConfig,
    register_by_bridges,
    structure_image,
    structure_similarity,
)
from pipeline.view_mask import MaskConfig, view_mask
from pipeline.warp import warp_to_reference

VERSION = 9  # bump when a code change alters this stage's results
# the reason text of a member registered on edges (night, dusk, fog); its method is STRUCTURE
STRUCTURE_REASON = "structure ECC"


@dataclass(frozen=True)
class RegisterConfig:
    """Settings of the register stage."""

    ecc: EccConfig = section(EccConfig)
    mask: MaskConfig = section(MaskConfig)
    robust: RobustConfig = section(
        RobustConfig,
        about=(
            "a pair the intensity ECC refuses (night, fog) is tried on "
            "structure images from its feature warp"
        ),
    )
    on_failure: str = setting(
        "view",
        choices=("view", "image"),
        about=('"view": drop the whole view (thesis); "image": drop only the failed images'),
    )
    min_images: int = setting(10, lo=1, about='with on_failure="image", a view keeps at least this')


def _register_view(view_id, members, cfg: RegisterConfig, mask_file, overlays=()):
    """Mask from the feature warps less the camera's burnt-in `overlays` (boxes), then ECC
    on every pair inside that mask (a worker)."""
    grays, Hs = [], []
    for m in members:
        try:
            grays.append(read_gray(m.file, FULL))
        except ImageError as exc:
            return None, f"image {m.image_id} unreadable: {exc}", mask_file
        Hs.append(m.H_initial)
    ref = grays[0]
    size = (ref.shape[1], ref.shape[0])
    warped = [warp_to_reference(g, H, size) for g, H in zip(grays, Hs)]
    mask = view_mask([w for w, _ in warped], [c for _, c in warped], cfg.mask)
    exclude = boxes_mask(list(overlays), size) if overlays else None
    if exclude is not None:  # fixed in the image: it would pull every alignment to H = I,
        # so also the pixels it lands on in a frame moved by up to the ECC's allowed shift
        r = int(np.ceil(cfg.ecc.max_shift_px))
        mask[cv2.dilate(exclude.astype(np.uint8), np.ones((2 * r + 1,) * 2, np.uint8)) > 0] = 0
    results = [MemberRefinement(members[0].image_id, np.eye(3), 1.0, 0.0, "ok", None, REFERENCE)]
    target = prepare_reference(ref, mask, cfg.ecc)
    refined = [refine_pair(target, g, H0, cfg=cfg.ecc) for g, H0 in zip(grays[1:], Hs[1:])]
    how: dict[int, str] = {}
    failed = [i for i, r in enumerate(refined, 1) if not r.ok]
    if failed and cfg.robust.enabled:
        _climb_ladder(failed, refined, grays, Hs, members, size, cfg.robust, how, exclude)
    for i, (m, r) in enumerate(zip(members[1:], refined), 1):
        results.append(
            MemberRefinement(
                m.image_id,
                r.H,
                r.rho,
                r.shift_px,
                "ok" if r.ok else "failed",
                how.get(i) or r.reason or None,
                (STRUCTURE if i in how else INTENSITY) if r.ok else None,
            )
        )
    write_png(mask_file, mask)
    return results, None, mask_file


def _climb_ladder(failed, refined, grays, Hs, members, size, cfg: RobustConfig, how, exclude=None):
    """Frames the intensity ECC refuses (night, fog), aligned on structure images through
    the registered members most like them (`register_by_bridges`), those most like a
    registered member first; each one registered becomes a bridge for the darker rest.
    Updates `refined` and `how` (index -> reason) in place. `exclude`: overlays."""
    bridges = [Bridge(structure_image(grays[0], cfg, exclude), np.eye(3), "the reference")]
    bridges += [
        Bridge(
            structure_image(grays[i], cfg, exclude),
            refined[i - 1].H,
            f"image {members[i].image_id}",
        )
        for i in range(1, len(grays))
        if refined[i - 1].ok
    ]
    img_s = {i: structure_image(grays[i], cfg, exclude) for i in failed}
    closeness = {
        i: max(
            structure_similarity(b.structure, img_s[i], Hs[i] @ np.linalg.inv(b.H)) for b in bridges
        )
        for i in failed
    }
    for i in sorted(failed, key=lambda i: -closeness[i]):
        r, bridge = register_by_bridges(grays[i], Hs[i], bridges, size, cfg, img_s=img_s[i])
        if r.ok:  # the figure kept says which test it passed, and through which member
            how[i] = (
                f"{STRUCTURE_REASON} ρ {r.rho:.3f} via {bridge.label} "
                f"(intensity: {refined[i - 1].reason})"
            )
            refined[i - 1] = r
            bridges.append(Bridge(img_s[i], r.H, f"image {members[i].image_id}"))


def _outcome(results, error, mask_file, cfg: RegisterConfig):
    """(member results, the view's outcome) under `cfg.on_failure`."""
    if results is None:
        return [], ViewOutcome("dropped", error, registered=False)
    failed = [r for r in results if r.status == "failed"]
    # quality: the worst intensity correlation (structure correlations are on another scale)
    rhos = [r.ecc_rho for r in results if r.status == "ok" and not r.reason]
    kept = len(results) - len(failed)
    quality = min(rhos) if rhos else None
    if failed and cfg.on_failure == "view":
        reason = (
            f"registration failed for {len(failed)} of {len(results)} images ({failed[0].reason})"
        )
        return results, ViewOutcome("dropped", reason, False, mask_file, len(results), quality)
    if failed:
        results = [replace(r, status="dropped") if r.status == "failed" else r for r in results]
        if kept < cfg.min_images:
            reason = f"only {kept} images registered"
            return results, ViewOutcome("dropped", reason, False, mask_file, kept, quality)
    return results, ViewOutcome("auto", None, True, mask_file, kept, quality)


def run_register(store: Store, cfg: RegisterConfig, ctx: StageContext) -> StageResult:
    """Refine and check every kept view's registration, and compute its mask."""
    ws = ctx.workspace
    _, reviewed = store.reviewed()  # a person's decisions are never recomputed away
    overlays = store.overlays()
    units = []
    for v in store.views_to_register():
        if v.id in reviewed:
            continue
        members = store.view_members(v.id)
        boxes = overlays.get(v.camera_id, [])
        tag = ",".join(str(m.image_id) for m in members) + (f"/{boxes}" if boxes else "")
        units.append((str(v.id), tag, (v.id, members, cfg, ws.ensure(ws.mask_file(v.id)), boxes)))

    def save(key, result, version):
        results, error, mask_file = result
        # The store keeps paths relative to its cache, so a store can be moved with it.
        rows, view = _outcome(results, error, ws.relative(mask_file), cfg)
        store.save_registration(int(key), rows, view, version)

    def summarize():
        views = store.views()
        return {
            "registered": sum(1 for v in views if v.usable),
            "dropped": sum(1 for v in views if v.status == "dropped" and v.registered == 0),
        }

    return run_units(store, STAGE, VERSION, cfg, units, _register_view, save, ctx, summarize)


STAGE = Stage(
    REGISTER_STAGE,
    RegisterConfig,
    run_register,
    "precise registration (ECC) of every kept view, and its mask",
    unit="view",
)
