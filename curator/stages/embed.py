"""The `embed` stage: a 2-D map of every image of each clustered camera by its global
descriptor (the one appearance clustering used), computed once and stored, so the app can
show what the K-means saw and where night, fog and the views lie (FiftyOne-style)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sklearn.decomposition import PCA

from curator.stages.base import Stage, StageContext, StageResult, run_units
from curator.store import Store
from curator.store.results import CLUSTER_STAGE, EMBED_STAGE
from pipeline.config import fingerprint, setting

VERSION = 1  # bump when a code change alters this stage's results


@dataclass(frozen=True)
class EmbedConfig:
    """Settings of the embed stage."""

    method: str = setting("pca", choices=("pca",), about="2-D projection of the descriptors")
    whiten: bool = setting(
        True, about=("scale both axes to unit variance (a round cloud, easier to read)")
    )


def project(ids: list[int], descriptors: list[bytes], cfg: EmbedConfig):
    """[(image id, x, y)] of a camera (runs in a worker); fewer than 3 images: on a line."""
    if not ids:
        return []
    X = np.stack([np.frombuffer(d, np.float32) for d in descriptors]).astype(np.float64)
    if len(ids) < 3:
        xy = np.c_[np.arange(len(ids), dtype=float), np.zeros(len(ids))]
    else:
        xy = PCA(2, whiten=cfg.whiten, random_state=0).fit_transform(X)
    return [(i, float(x), float(y)) for i, (x, y) in zip(ids, xy)]


def run_embed(store: Store, cfg: EmbedConfig, ctx: StageContext) -> StageResult:
    """Map every clustered camera whose descriptors changed since it was last mapped."""
    units = []
    for camera_id in store.clustered_cameras():
        rows = store.descriptors(camera_id)
        ids = [image_id for image_id, _ in rows]
        # redone whenever the camera's descriptors were recomputed (the cluster stage's mark)
        tag = fingerprint([store.stage_version(CLUSTER_STAGE, camera_id), ids])
        units.append((camera_id, tag, (ids, [d for _, d in rows], cfg)))

    def save(camera_id, points, version):
        store.save_embedding(camera_id, points, version, {"points": len(points)})

    def summarize():
        s = store.stage_summaries(EMBED_STAGE)
        return {"cameras": len(s), "points": sum(x.values["points"] for x in s)}

    return run_units(store, STAGE, VERSION, cfg, units, project, save, ctx, summarize)


STAGE = Stage(
    EMBED_STAGE,
    EmbedConfig,
    run_embed,
    "a 2-D map of every image by its global descriptor, per camera (for the app's map)",
)
