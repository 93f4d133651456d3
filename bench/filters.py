"""Filter-pass cost against the decode limit, and throughput for 1 and 2 workers.

Prints, on the same files in one run:
  - bare grayscale JPEG decode (read + cv2.imdecode IMREAD_GRAYSCALE) per image: the limit;
  - the reduced decode the filters use (IMREAD_REDUCED_GRAYSCALE_2) per image;
  - the full filter pass (read, decode at the working resolution, f1-f4, dynamic score) per
    image, and its ratio to the bare decode (target <= 1.5x);
  - images/s of the whole `filter` stage (store writes included) with 1 and 2 workers.

Usage: python bench/filters.py [ARCHIVE]   (default: demo/archive, generated if missing)
"""
from __future__ import annotations

import os
import sys
import tempfile
import time

import cv2
import numpy as np

from curator.executor import make_executor
from curator.stages.filter import _camera_task
from curator.stages.registry import run_stage
from curator.store import Store
from pipeline.archive import list_camera_dirs, scan_camera
from pipeline.filters import StatsConfig, camera_statistics
from pipeline.synth import SynthConfig, generate_archive


def best_of(fn, repeats=3):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(archive: str) -> None:
    if not os.path.isdir(archive):
        print(f"generating {archive} ...", file=sys.stderr)
        generate_archive(archive, SynthConfig())
    cfg = StatsConfig()
    groups = []  # (root, [(id, path)]) of 20 large, readable images per camera
    for cam, root in list_camera_dirs(archive):
        recs = [r for r in scan_camera(cam, root).records
                if not r.error and r.width > 700 and r.height > 700]
        if len(recs) >= cfg.sample_size:
            groups.append((root, [(i, r.path) for i, r in enumerate(recs[:cfg.sample_size])]))
    files = [os.path.join(root, p) for root, imgs in groups for _, p in imgs]
    n = len(files)
    megapixels = sum(np.prod(cv2.imread(f, cv2.IMREAD_GRAYSCALE).shape) for f in files[:20]) \
        / 20 / 1e6

    def decode(flag):
        for f in files:
            with open(f, "rb") as fh:
                cv2.imdecode(np.frombuffer(fh.read(), np.uint8), flag)

    cv2.setNumThreads(1)  # one core, like one worker
    t_full = best_of(lambda: decode(cv2.IMREAD_GRAYSCALE)) / n
    t_red = best_of(lambda: decode(cv2.IMREAD_REDUCED_GRAYSCALE_2)) / n
    t_filter = best_of(lambda: [camera_statistics(root, imgs, cfg) for root, imgs in groups]) / n
    print(f"files: {n} JPEGs of {megapixels:.2f} MP from {len(groups)} cameras of {archive}")
    print(f"bare grayscale decode      {t_full * 1e3:7.2f} ms/image "
          f"({megapixels / t_full:6.0f} MP/s)   <- the limit")
    print(f"reduced (1/2) decode       {t_red * 1e3:7.2f} ms/image")
    print(f"full filter pass           {t_filter * 1e3:7.2f} ms/image")
    print(f"ratio filter / bare decode {t_filter / t_full:7.2f}x   (target <= 1.5x)")
    print(f"ratio filter / 1/2 decode  {t_filter / t_red:7.2f}x")

    with tempfile.TemporaryDirectory() as tmp:
        base = Store(os.path.join(tmp, "base.db"))
        run_stage(base, "ingest", archive=archive)
        for workers in (1, 2):
            # Pool start-up (spawn + imports in each worker) is paid once per stage run.
            t0 = time.perf_counter()
            with make_executor(workers) as ex:
                list(ex.map(_camera_task, [("warm-up", archive, [], cfg)] * workers))
            startup = time.perf_counter() - t0
            path = os.path.join(tmp, f"w{workers}.db")
            base.backup(path)
            store = Store(path)
            t0 = time.perf_counter()
            with make_executor(workers) as ex:
                run_stage(store, "filter", executor=ex)
            dt = time.perf_counter() - t0
            n_sampled = store.db["image_stats"].count
            print(f"filter stage, {workers} worker(s): {n_sampled / dt:7.1f} images/s "
                  f"({n_sampled} images in {dt:.2f} s, store writes included); "
                  f"{n_sampled / (dt - startup):6.1f} images/s after the {startup:.2f} s "
                  "pool start")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "demo/archive")
