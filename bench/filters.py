"""Filter-pass cost against the decode limit, and throughput for 1 and 2 workers.

Prints, on the same files in one run:
  - bare grayscale JPEG decode (read + cv2.imdecode IMREAD_GRAYSCALE) per image: the limit;
  - the reduced decode the filters use (IMREAD_REDUCED_GRAYSCALE_2) per image;
  - the full filter pass (read, decode at the working resolution, f1-f4, dynamic score) per
    image, and its ratio to the bare decode (target <= 1.5x);
  - images/s of the whole `filter` stage (store writes included) with 1 and 2 workers;
  - ingest and filter throughput (1 worker) from the same archive packed as AMOS ships it
    (`<camera>/<YYYY.MM>.zip`) against the loose files.

Usage: python -m bench.filters [ARCHIVE] [--quick]   (default: demo/archive, generated if
missing; --quick: a 2-camera archive generated in a temporary folder, one pass, 1 worker)
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import cv2
import numpy as np

from bench.core import Figure, bench_main, engine_overhead, stderr
from curator.executors.local import make_executor
from curator.stages.filter import measure_camera
from curator.stages.registry import run_stage
from curator.store import Store
from pipeline.archive import list_camera_dirs, pack_like_amos, scan_camera
from pipeline.filters import StatsConfig, camera_statistics
from pipeline.synth.archive import SynthConfig, generate_archive

NAME = "filters"
DEFAULT = "demo/archive"
# two good cameras with exactly one filter sample (20 images) each
QUICK = SynthConfig(
    cameras=2, images_per_camera=20, seed=1, corrupt_rate=0, kinds=("static", "jitter")
)


def best_of(fn, repeats=3):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def run(quick: bool = False, archive: str | None = None) -> list[Figure]:
    """Measure on `archive` (default demo/archive, generated when missing; with `quick` and
    no archive, a tiny one in a temporary folder); prints the lines and returns the figures."""
    with tempfile.TemporaryDirectory() as tmp:
        if archive is None and quick:
            archive = os.path.join(tmp, "archive")
            generate_archive(archive, QUICK)
        archive = archive or DEFAULT
        if not os.path.isdir(archive):
            stderr(f"generating {archive} ...")
            generate_archive(archive, SynthConfig())
        return _measure(
            archive, tmp, repeats=1 if quick else 3, worker_counts=(1,) if quick else (1, 2)
        )


def _measure(archive: str, tmp: str, repeats: int, worker_counts) -> list[Figure]:
    cfg = StatsConfig()
    groups = []  # (root, [(id, path)]) of 20 large, readable images per camera
    for cam, root in list_camera_dirs(archive):
        recs = [
            r
            for r in scan_camera(cam, root).records
            if not r.error and r.width > 700 and r.height > 700
        ]
        if len(recs) >= cfg.sample_size:
            groups.append((root, [(i, r.path) for i, r in enumerate(recs[: cfg.sample_size])]))
    files = [os.path.join(root, p) for root, imgs in groups for _, p in imgs]
    n = len(files)
    if not n:
        raise SystemExit(f"{archive}: no camera with {cfg.sample_size} large readable images")
    megapixels = (
        sum(np.prod(cv2.imread(f, cv2.IMREAD_GRAYSCALE).shape) for f in files[:20])
        / min(n, 20)
        / 1e6
    )

    def decode(flag):
        for f in files:
            with open(f, "rb") as fh:
                cv2.imdecode(np.frombuffer(fh.read(), np.uint8), flag)

    cv2.setNumThreads(1)  # one core, like one worker
    t_full = best_of(lambda: decode(cv2.IMREAD_GRAYSCALE), repeats) / n
    t_red = best_of(lambda: decode(cv2.IMREAD_REDUCED_GRAYSCALE_2), repeats) / n
    t_filter = (
        best_of(lambda: [camera_statistics(root, imgs, cfg) for root, imgs in groups], repeats) / n
    )
    print(f"files: {n} JPEGs of {megapixels:.2f} MP from {len(groups)} cameras of {archive}")
    print(
        f"bare grayscale decode      {t_full * 1e3:7.2f} ms/image "
        f"({megapixels / t_full:6.0f} MP/s)   <- the limit"
    )
    print(f"reduced (1/2) decode       {t_red * 1e3:7.2f} ms/image")
    print(f"full filter pass           {t_filter * 1e3:7.2f} ms/image")
    print(f"ratio filter / bare decode {t_filter / t_full:7.2f}x   (target <= 1.5x)")
    print(f"ratio filter / 1/2 decode  {t_filter / t_red:7.2f}x")
    bare = f"bare grayscale decode {t_full * 1e3:.2f} ms"
    figs = [
        Figure(
            NAME,
            "bare grayscale decode (the limit)",
            t_full * 1e3,
            "ms/image",
            f"{megapixels:.2f} MP JPEGs, {megapixels / t_full:.0f} MP/s",
        ),
        Figure(NAME, "reduced (1/2) decode", t_red * 1e3, "ms/image", bare, t_red / t_full),
        Figure(
            NAME, "filter pass", t_filter * 1e3, "ms/image", bare, t_filter / t_full, "ratio <= 1.5"
        ),
        Figure(
            NAME,
            "filter pass vs reduced decode",
            t_filter * 1e3,
            "ms/image",
            f"reduced decode {t_red * 1e3:.2f} ms",
            t_filter / t_red,
        ),
    ]

    base = Store(os.path.join(tmp, "base.db"))
    run_stage(base, "ingest", archive=archive)
    rates = {}
    for workers in worker_counts:
        # Pool start-up (spawn + imports in each worker) is paid once per stage run.
        t0 = time.perf_counter()
        with make_executor(workers) as ex:
            list(ex.map(measure_camera, [("warm-up", archive, [], cfg)] * workers))
        startup = time.perf_counter() - t0
        path = os.path.join(tmp, f"w{workers}.db")
        base.backup(path)
        store = Store(path)
        t0 = time.perf_counter()
        with make_executor(workers) as ex:
            run_stage(store, "filter", executor=ex)
        dt = time.perf_counter() - t0
        n_sampled = store.counts()["image_stats"]
        print(
            f"filter stage, {workers} worker(s): {n_sampled / dt:7.1f} images/s "
            f"({n_sampled} images in {dt:.2f} s, store writes included); "
            f"{n_sampled / (dt - startup):6.1f} images/s after the {startup:.2f} s "
            "pool start"
        )
        rates[workers] = n_sampled / dt, n_sampled / (dt - startup)
        one = rates[1] if workers > 1 and 1 in rates else None
        figs += [
            Figure(
                NAME,
                f"filter stage, {workers} worker(s)",
                rates[workers][0],
                "images/s",
                f"1 worker {one[0]:.1f} images/s" if one else "store writes included",
                rates[workers][0] / one[0] if one else None,
            ),
            Figure(
                NAME,
                f"filter stage, {workers} worker(s), after the pool start",
                rates[workers][1],
                "images/s",
                f"1 worker {one[1]:.1f} images/s" if one else f"pool start {startup:.2f} s",
                rates[workers][1] / one[1] if one else None,
            ),
        ]
    return (
        figs
        + engine_overhead(
            base,
            "filter",
            "images",
            lambda st: st.counts()["image_stats"],
            tmp,
            NAME,
            repeats=repeats,  # quick: one round of each, only to show the path runs
        )
        + _zips(archive, tmp, cfg)
    )


def _zips(archive: str, tmp: str, cfg: StatsConfig) -> list[Figure]:
    """Ingest and the filter stage (1 worker, store writes included) on the archive's files
    loose and packed in month zips: what reading members in place costs."""
    zipped = os.path.join(tmp, "zipped")
    pack_like_amos(archive, zipped)
    rates = {}
    for kind, src in (("loose", archive), ("zips", zipped)):
        store = Store(os.path.join(tmp, f"{kind}.db"))
        t0 = time.perf_counter()
        n = run_stage(store, "ingest", archive=src).n_computed
        t_ingest = time.perf_counter() - t0
        t0 = time.perf_counter()
        with make_executor(1) as ex:
            run_stage(store, "filter", executor=ex)
        t_filter = time.perf_counter() - t0
        rates[kind] = n / t_ingest, store.counts()["image_stats"] / t_filter
    figs = []
    for i, what in enumerate(("ingest", "filter stage, 1 worker")):
        loose, zips = rates["loose"][i], rates["zips"][i]
        print(
            f"{what + ' from zips':<30} {zips:7.1f} images/s vs {loose:7.1f} loose "
            f"({zips / loose:.2f}x)"
        )
        figs.append(
            Figure(
                NAME,
                f"{what} from month zips",
                zips,
                "images/s",
                f"loose files {loose:.1f} images/s",
                zips / loose,
            )
        )
    return figs


def main(argv: list[str] | None = None) -> None:
    """`python -m bench.filters [ARCHIVE] [--quick] [--json OUT]`."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "archive",
        nargs="?",
        default=None,
        help=f"archive to measure (default {DEFAULT}; --quick: a tiny generated one)",
    )
    bench_main(NAME, run, p, ("archive",), argv)


if __name__ == "__main__":
    main()
