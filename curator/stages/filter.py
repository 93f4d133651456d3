"""The `filter` stage: per-camera sample statistics (f1..f5) and the camera-selection verdict.

Statistics are computed once per camera and settings fingerprint; `rethreshold` re-derives
every verdict from the stored numbers without touching a pixel.
"""

from __future__ import annotations

from curator.stages.base import Input, Stage, StageContext, StageResult
from curator.store import Store, now
from curator.store.results import FILTER_STAGE, CameraSelection, ImageVerdict
from curator.store.types import Camera, CameraSample
from pipeline.config import to_dict
from pipeline.filters import (
    FilterConfig,
    ImageStats,
    camera_statistics,
    camera_verdict,
    image_verdict,
    repeated_frames,
    sample_images,
)


def measure_camera(args):
    """(camera id, statistics of its sampled images): one unit of the filter stage."""
    camera_id, root, sample, stats_cfg = args
    return camera_id, camera_statistics(root, sample, stats_cfg)


def _plan(store: Store, camera: Camera, cfg: FilterConfig):
    """Which images a camera samples, and the counts its verdict needs."""
    images = store.camera_images(camera.id)
    repeated = repeated_frames([im.sha1 for im in images])
    usable = [im for im, rep in zip(images, repeated) if not rep and not im.error]
    ids = sample_images([im.id for im in usable], camera.id, cfg.stats.sample_size, cfg.stats.seed)
    chosen = set(ids)
    counts = {
        "n_images": len(images),
        "n_unreadable": sum(1 for im in images if im.error),
        "n_repeated": sum(repeated),
    }
    return (
        [(im.id, im.path) for im in usable if im.id in chosen],
        counts,
        {im.id: im for im in images},
    )


def _judge(
    camera_id: str,
    stats_version: str,
    stats: list[ImageStats],
    sizes: dict,
    counts: dict,
    cfg: FilterConfig,
) -> CameraSelection:
    """The verdicts on a camera's sampled images and on the camera, under `cfg.thresholds`."""
    th = cfg.thresholds
    images = []
    for s in stats:
        w, h = sizes[s.image_id]
        images.append(ImageVerdict(s.image_id, tuple(image_verdict(s, w, h, th))))
    verdict = camera_verdict(
        [list(v.fails) for v in images],
        counts["n_images"],
        counts["n_unreadable"],
        counts["n_repeated"],
        th,
        cfg.stats.sample_size,
    )
    return CameraSelection(
        camera_id,
        stats_version,
        counts["n_images"],
        counts["n_unreadable"],
        counts["n_repeated"],
        verdict,
        cfg,
        tuple(images),
    )


def run_filter(store: Store, cfg: FilterConfig, ctx: StageContext) -> StageResult:
    """Measure every camera not yet measured with these settings, then decide all of them
    (with the `rethreshold` input: only decide again, from the stored numbers)."""
    if ctx.inputs.get("rethreshold"):
        return rethreshold(store, cfg)
    started = now()
    version = cfg.stats.fingerprint()
    cameras = store.cameras()
    plans, jobs = {}, []
    for cam in cameras:
        sample, counts, by_id = _plan(store, cam, cfg)
        if store.filter_is_current(cam.id, version, counts["n_images"]):
            continue
        plans[cam.id] = (counts, by_id)
        jobs.append((cam.id, cam.root, sample, cfg.stats))
    for camera_id, stats in ctx.progress(ctx.executor.map(measure_camera, jobs), len(jobs)):
        counts, by_id = plans[camera_id]
        sizes = {i: (by_id[i].width, by_id[i].height) for i in by_id}
        store.save_camera_selection(_judge(camera_id, version, stats, sizes, counts, cfg), stats)
        ctx.check_cancel()
    rethreshold(store, cfg)  # cameras measured earlier may have been judged by other thresholds
    result = _summary(store, len(cameras), len(jobs))
    store.record_stage_run(FILTER_STAGE, to_dict(cfg), started, result.summary)
    return result


def judge(inputs: list[CameraSample], cfg: FilterConfig) -> list[CameraSelection]:
    """Verdicts for stored statistics (`Store.selection_inputs()`) under `cfg.thresholds`,
    one per camera - pure, nothing is written."""
    return [_judge(c.camera_id, c.stats_version, c.stats, c.sizes, c.counts, cfg) for c in inputs]


def rethreshold(store: Store, cfg: FilterConfig) -> StageResult:
    """Re-derive all verdicts from stored statistics with `cfg.thresholds` (no decoding)."""
    store.save_rethreshold(judge(store.selection_inputs(), cfg))
    return _summary(store, len(store.cameras()), 0)


def _summary(store: Store, n_cameras: int, n_computed: int) -> StageResult:
    kept, rejected = len(store.cameras("kept")), len(store.cameras("rejected"))
    return StageResult(
        n_cameras,
        n_computed,
        {"cameras": n_cameras, "kept": kept, "rejected": rejected},
        f"{n_cameras} cameras, {n_computed} measured now; kept {kept}, rejected {rejected}",
    )


STAGE = Stage(
    FILTER_STAGE,
    FilterConfig,
    run_filter,
    "automatic filters f1..f5 and camera selection",
    inputs=(
        Input("rethreshold", "flag", "only re-apply thresholds to stored statistics (no decoding)"),
    ),
)
