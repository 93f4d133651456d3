"""The `views` stage: SIFT features (cached) of each camera's representatives and the greedy
viewpoint clustering; the largest view is kept (status `auto`), the others are stored as
`dropped` with the reason, so the split of a switching camera stays visible."""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass

import cv2
import numpy as np

from curator.stages.base import Stage, StageContext, StageResult, run_units
from curator.store import Store
from curator.store.results import VIEWS_STAGE, NewMember, NewView, Overlays
from curator.workspace import load_features, save_features
from pipeline.conditions import STATS_SIDE, light_stats
from pipeline.config import fingerprint, section
from pipeline.imageio import FULL, ImageError, read_gray
from pipeline.overlay import OverlayConfig, boxes_mask, overlay_mask
from pipeline.register import FeatureConfig, sift_features
from pipeline.register_robust import RobustConfig
from pipeline.viewpoints import (
    ViewpointConfig,
    greedy_viewpoints,
    join_by_prior,
    reanchor,
    reduce_view,
    structure_medoid,
    typicality,
)

VERSION = 15  # bump when a code change alters this stage's results


@dataclass(frozen=True)
class ViewsConfig:
    """Settings of the views stage."""

    features: FeatureConfig = section(FeatureConfig)
    viewpoints: ViewpointConfig = section(ViewpointConfig)
    robust: RobustConfig = section(
        RobustConfig,
        about="frames SIFT cannot match (night, fog) join the largest view from a "
        "static-camera prior",
    )
    overlay: OverlayConfig = section(OverlayConfig, about="burnt-in clocks and logos: masked")


def _light(paths: list[str], members) -> tuple[np.ndarray, np.ndarray]:
    """Mean grey and detail of each member (index into `paths`; NaN elsewhere) from a small
    decode: the reduction keeps every illumination level of the view (night, dim, day), the
    export and the app say which light each image shows."""
    means, details = np.full(len(paths), np.nan), np.full(len(paths), np.nan)
    for i in members:
        with contextlib.suppress(ImageError):  # the register stage will report it
            means[i], details[i] = light_stats(read_gray(paths[i], STATS_SIDE))
    return means, details


def _fill(means: np.ndarray, members) -> np.ndarray:
    """Brightness for the reduction: an unreadable member counts as the view's median, so it
    forms no light level of its own (the register stage reports it)."""
    known = [means[i] for i in members if np.isfinite(means[i])]
    return np.where(np.isfinite(means), means, np.median(known) if known else 0.0)


def _num(values: np.ndarray | None, i: int) -> float | None:
    return None if values is None or not np.isfinite(values[i]) else float(values[i])


def _overlay(root: str, images: list[tuple[int, str]], descriptors, cfg: OverlayConfig) -> dict:
    """The camera's burnt-in overlays, from the `cfg.frames` representatives that look
    least alike (farthest-point order on the global descriptors: day, dusk, night, fog)."""
    picks: list[int] = []
    if images:
        d = np.array(descriptors, np.float32)
        far = np.full(len(d), np.inf)
        picks = [0]
        while len(picks) < min(cfg.frames, len(d)):
            far = np.minimum(far, np.linalg.norm(d - d[picks[-1]], axis=1))
            if not far.max() > 0:
                break  # the rest look the same
            picks.append(int(np.argmax(far)))
    frames = []
    for k in picks:
        try:
            frames.append(read_gray(os.path.join(root, images[k][1]), FULL))
        except ImageError:
            continue
    _, boxes, note = overlay_mask(frames, cfg)
    return {
        "boxes": boxes,
        "note": note,
        "size": [frames[0].shape[1], frames[0].shape[0]] if frames else None,
    }


def _medoid_reference(cl, chosen, load, feats, cfg: ViewsConfig, exclude):
    """The kept view's `chosen` members re-anchored on their structure medoid
    (`pipeline.viewpoints.structure_medoid`: the frame whose edges are most typical)."""
    anchor = structure_medoid(cl, chosen, load, feats[cl.reference].size, cfg.robust, exclude)
    return reanchor(cl, chosen, anchor, feats, cfg.viewpoints)


def _camera_views(camera_id, root, images, descriptors, cfg: ViewsConfig, feature_dir):
    """Overlays, features (from the cache when present), greedy clusters, the kept view
    (a worker)."""
    overlay = _overlay(root, images, descriptors, cfg.overlay)
    exclude = boxes_mask(overlay["boxes"], overlay["size"]) if overlay["boxes"] else None
    # features depend on what was excluded: an overlay camera's files carry its boxes' key
    tag = f"-{fingerprint(overlay['boxes'])}" if overlay["boxes"] else ""
    ids, feats, desc, paths = [], [], [], []
    for (image_id, rel), d in zip(images, descriptors):
        path = os.path.join(feature_dir, f"{image_id}{tag}.npz")
        f = load_features(path)
        if f is None:
            try:
                f = sift_features(read_gray(os.path.join(root, rel), FULL), cfg.features, exclude)
            except (ImageError, cv2.error):
                continue
            f = save_features(path, f)  # as a rerun will read them
        ids.append(image_id)
        feats.append(f)
        desc.append(d)
        paths.append(os.path.join(root, rel))
    clusters = greedy_viewpoints(
        feats, typicality(np.array(desc)) if desc else None, cfg.viewpoints
    )

    def load(i):
        try:
            return read_gray(paths[i], FULL)
        except ImageError:
            return None

    clusters, joined = join_by_prior(clusters, load, cfg.robust, exclude)
    min_size, size = cfg.viewpoints.sizes(len(images))
    views = []
    for rank, cl in enumerate(clusters):
        if len(cl.members) == 1:
            continue  # singletons (fog, rain, night) are counted, not stored
        keep = rank == 0 and len(cl.members) > min_size
        found = len(cl.members)
        means, details = _light(paths, cl.members) if keep else (None, None)
        chosen = (
            reduce_view(
                cl, size, camera_id, cfg.viewpoints.seed, np.array(desc), _fill(means, cl.members)
            )
            if keep
            else sorted(cl.members)
        )
        if keep and cfg.viewpoints.medoid_reference:
            cl = _medoid_reference(cl, chosen, load, feats, cfg, exclude)
        reason = (
            None
            if keep
            else (
                f"not the largest view of its camera ({found} images)"
                if rank
                else f"only {found} images (needs more than {min_size})"
            )
        )
        views.append(
            NewView(
                ids[cl.reference],
                "auto" if keep else "dropped",
                reason,
                found,
                tuple(
                    NewMember(
                        ids[i],
                        cl.members[i].H,
                        cl.members[i].inliers,
                        cl.members[i].sad,
                        cl.members[i].corner_px,
                        _num(means, i),
                        _num(details, i),
                    )
                    for i in chosen
                ),
            )
        )
    singletons = sum(1 for cl in clusters if len(cl.members) == 1)
    return (
        views,
        {
            "images": len(ids),
            "clusters": len(clusters),
            "singletons": singletons,
            "kept": sum(v.status == "auto" for v in views),
            "joined": joined,
            "overlays": len(overlay["boxes"]),
        },
        Overlays(tuple(tuple(int(x) for x in b) for b in overlay["boxes"]), overlay["note"]),
    )


def run_views(store: Store, cfg: ViewsConfig, ctx: StageContext) -> StageResult:
    """Cluster the representatives of every clustered camera into viewpoints."""
    settings = fingerprint(cfg.features)
    cams = {c.id: c for c in store.cameras("kept")}
    reviewed, _ = store.reviewed()  # a person's decisions are never recomputed away
    units = []
    for camera_id in store.clustered_cameras():
        if camera_id in reviewed or camera_id not in cams:
            continue
        rows = store.representatives(camera_id)
        reps = [(r.image.id, r.image.path) for r in rows]
        desc = [r.descriptor for r in rows]
        folder = ctx.workspace.feature_dir(settings, camera_id)
        units.append(
            (
                camera_id,
                fingerprint(reps),
                (camera_id, cams[camera_id].root, reps, desc, cfg, folder),
            )
        )

    def save(camera_id, result, version):
        views, summary, overlay = result
        store.save_views(camera_id, views, version, summary, overlay)

    def summarize():
        s = store.stage_summaries(VIEWS_STAGE)
        return {
            "cameras": len(s),
            "clusters": sum(x.values["clusters"] for x in s),
            "joined_by_prior": sum(x.values.get("joined", 0) for x in s),
            "singletons": sum(x.values["singletons"] for x in s),
            "views_kept": sum(x.values["kept"] for x in s),
            "cameras_with_overlays": sum(bool(x.values.get("overlays")) for x in s),
        }

    return run_units(store, STAGE, VERSION, cfg, units, _camera_views, save, ctx, summarize)


STAGE = Stage(
    VIEWS_STAGE,
    ViewsConfig,
    run_views,
    "viewpoint clustering (SIFT + MAGSAC, greedy) of each camera's representatives",
)
