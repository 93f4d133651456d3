"""The `ingest` stage: register the cameras and image files of an archive in the store:
loose files or the members of AMOS's `<camera>/<YYYY.MM>.zip` files, read in place.

Re-running is idempotent: files already known with the same size and modification time are
skipped, new files are added, changed files are re-probed. Each camera is written in one
transaction, so a killed run resumes without duplicates.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from curator.stages.base import Input, Stage, StageContext, StageResult
from curator.store import Store, now
from pipeline.archive import AMOS_TIMEZONE, camera_dirs, scan_camera, timezone
from pipeline.config import ConfigError, section, setting, to_dict
from pipeline.imageio import DEFAULT_FILE_SECONDS, DEFAULT_MAX_BYTES, DEFAULT_MAX_PIXELS


@dataclass(frozen=True)
class ArchiveConfig:
    """How the archive names its frames."""

    timezone: str = setting(
        AMOS_TIMEZONE,
        about=(
            "the clock of the file names' times (AMOS: the download "
            "server's US Central time, with daylight saving; UTC for "
            "others); stored as UTC, the raw name kept as the path"
        ),
    )


@dataclass(frozen=True)
class IngestConfig:
    """Settings of the ingest stage."""

    archive: ArchiveConfig = section(ArchiveConfig)

    max_pixels: int = setting(
        DEFAULT_MAX_PIXELS, lo=1, about="larger images are error rows (decompression-bomb guard)"
    )
    max_bytes: int = setting(DEFAULT_MAX_BYTES, lo=1, about="larger files are error rows, unread")
    file_seconds: float = setting(
        DEFAULT_FILE_SECONDS,
        lo=0.1,
        hi=3600,
        about="a file whose read takes longer is an error row",
    )


def _scan(args):
    return scan_camera(*args)


def run_ingest(store: Store, cfg: IngestConfig, ctx: StageContext) -> StageResult:
    """Walk the archive `ctx.inputs["archive"]` (AMOS or flat layout) and record every image
    file in `store`."""
    archive, started = ctx.inputs["archive"], now()
    try:
        timezone(cfg.archive.timezone)
    except ValueError as exc:
        raise ConfigError(f"archive.timezone: {exc}") from None
    cameras, skipped = camera_dirs(archive, {c.id: c.root for c in store.cameras()})
    # The archive becomes an allowed data folder (served, readable by jobs). A job may only
    # ingest inside a folder already allowed, so this never widens what jobs can reach.
    store.add_data_root(os.path.realpath(archive), "ingest")
    store.add_cameras(cameras)
    jobs = [
        (
            cam,
            root,
            store.image_index(cam),
            cfg.max_pixels,
            cfg.max_bytes,
            cfg.file_seconds,
            cfg.archive.timezone,
        )
        for cam, root in cameras
    ]
    n_new = n_err = n_ign = 0
    for scan in ctx.progress(ctx.executor.map(_scan, jobs), len(jobs)):
        store.add_images(scan.camera_id, scan.records)
        n_new += len(scan.records)
        n_err += sum(1 for r in scan.records if r.error)
        n_ign += scan.n_ignored
        ctx.check_cancel()
    summary = {
        "cameras": len(cameras),
        "new": n_new,
        "errors": n_err,
        "ignored": n_ign,
        "skipped_folders": dict(skipped),
    }
    store.record_stage_run(STAGE.name, {"archive": archive, **to_dict(cfg)}, started, summary)
    why = "".join(f"\n  skipped {name}: {reason}" for name, reason in skipped)
    return StageResult(
        len(cameras),
        n_new,
        summary,
        f"{len(cameras)} cameras, {n_new} new or changed files "
        f"({n_err} unreadable, {n_ign} other files ignored){why}",
    )


STAGE = Stage(
    "ingest",
    IngestConfig,
    run_ingest,
    "record the cameras and image files of an archive",
    inputs=(
        Input(
            "archive",
            "dir",
            "the archive folder (one folder per camera)",
            required=True,
            positional=True,
        ),
    ),
    creates_store=True,
)
