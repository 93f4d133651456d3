"""The `cluster` stage: global descriptors and K-means per kept camera; the images nearest
to the centroids become the camera's representatives."""

from __future__ import annotations

import os
from dataclasses import dataclass

import cv2
import numpy as np

from curator.stages.base import Stage, StageContext, StageResult, run_units
from curator.store import Store
from curator.store.results import CLUSTER_STAGE, ClusteredImage
from pipeline.appearance import AppearanceConfig, cluster_representatives, describe_image
from pipeline.config import section, setting
from pipeline.filters import repeated_frames
from pipeline.imageio import ImageError, read_gray

VERSION = 1  # bump when a code change alters this stage's results


@dataclass(frozen=True)
class ClusterConfig:
    """Settings of the cluster stage."""

    appearance: AppearanceConfig = section(AppearanceConfig)
    model_path: str = setting("", about="optional TorchScript global-descriptor model (local file)")


def _describe_camera(root: str, images: list[tuple[int, str]], cfg: ClusterConfig):
    """Descriptors of every decodable image, then clusters (runs in a worker)."""
    model = None
    if cfg.model_path:
        from trainer.global_model import load_global_model  # torch only when asked for

        model = load_global_model(cfg.model_path)
    ids, frames, failed = [], [], 0
    for image_id, rel in images:
        try:
            frames.append(read_gray(os.path.join(root, rel), 2 * cfg.appearance.size, color=True))
            ids.append(image_id)
        except (ImageError, cv2.error):
            failed += 1
    if model is not None and frames:
        desc = model(frames)
    else:
        desc = (
            np.stack([describe_image(f, cfg.appearance) for f in frames])
            if frames
            else np.zeros((0, 1), np.float32)
        )
    labels, reps = cluster_representatives(desc, cfg.appearance)
    return ids, desc.astype(np.float32), labels, set(reps), failed


def run_cluster(store: Store, cfg: ClusterConfig, ctx: StageContext) -> StageResult:
    """Cluster every kept camera not yet clustered with these settings on these files."""
    kept = {c.id: c for c in store.cameras("kept")}
    reviewed, _ = store.reviewed()  # a person's decisions are never recomputed away
    for camera_id in store.clustered_cameras():
        if camera_id not in kept and camera_id not in reviewed:  # rejected since: stale
            store.forget_clusters(camera_id)
    units = []
    for cam in kept.values():
        if cam.id in reviewed:
            continue
        images = store.camera_images(cam.id)
        usable = [
            (im.id, im.path)
            for im, rep in zip(images, repeated_frames([im.sha1 for im in images]))
            if not rep and not im.error
        ]
        units.append((cam.id, str(len(usable)), (cam.root, usable, cfg)))

    def save(camera_id, result, version):
        ids, desc, labels, reps, failed = result
        images = [
            ClusteredImage(i, int(lab), k in reps, d)
            for k, (i, d, lab) in enumerate(zip(ids, desc, labels))
        ]
        store.save_appearance(
            camera_id,
            images,
            version,
            {"images": len(ids), "representatives": len(reps), "undecodable": failed},
        )

    def summarize():
        s = store.stage_summaries(CLUSTER_STAGE)
        return {"cameras": len(s), "representatives": sum(x.values["representatives"] for x in s)}

    return run_units(store, STAGE, VERSION, cfg, units, _describe_camera, save, ctx, summarize)


STAGE = Stage(
    CLUSTER_STAGE,
    ClusterConfig,
    run_cluster,
    "appearance clustering (global descriptor + K-means) of kept cameras",
    reads=lambda cfg: [("model_path", cfg.model_path)] if cfg.model_path else [],
)
