"""The ingest stage: register cameras and image files of an archive in the store.

Re-running is idempotent: files already known with the same size and modification time are
skipped, new files are added, changed files are re-probed. Each camera is written in one
transaction, so a killed run resumes without duplicates.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable

from curator.executor import Executor, SerialExecutor
from curator.store import Store, now
from curator.config import to_dict
from pipeline.archive import list_camera_dirs, scan_camera
from pipeline.imageio import DEFAULT_MAX_PIXELS


@dataclass(frozen=True)
class IngestConfig:
    """Settings of the ingest stage."""

    max_pixels: int = DEFAULT_MAX_PIXELS  # larger images are recorded as errors (bomb guard)


@dataclass(frozen=True)
class IngestResult:
    """What one ingest run did."""

    n_cameras: int
    n_new: int      # image rows added or refreshed
    n_errors: int   # of those, rows with an error
    n_ignored: int  # files with other extensions


def _scan(args):
    return scan_camera(*args)


def run_ingest(store: Store, archive: str, cfg: IngestConfig = IngestConfig(),
               executor: Executor | None = None,
               progress: Callable[[Iterable, int], Iterable] = lambda it, n: it) -> IngestResult:
    """Walk `archive` (AMOS or flat layout) and record every image file in `store`."""
    started = now()
    cameras = list_camera_dirs(archive)
    store.add_cameras(cameras)
    jobs = [(cam, root, store.image_index(cam), cfg.max_pixels) for cam, root in cameras]
    n_new = n_err = n_ign = 0
    for scan in progress((executor or SerialExecutor()).map(_scan, jobs), len(jobs)):
        store.add_images(scan.camera_id, scan.records)
        n_new += len(scan.records)
        n_err += sum(1 for r in scan.records if r.error)
        n_ign += scan.n_ignored
    result = IngestResult(len(cameras), n_new, n_err, n_ign)
    store.record_stage_run("ingest", {"archive": archive, **to_dict(cfg)}, started,
                           result.__dict__)
    return result
