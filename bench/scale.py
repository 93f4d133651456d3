"""How the store and the store-bound parts of the stages grow with the archive.

Builds stores of growing size with rows only (pixels do not matter here: the per-image
compute is measured by `bench.filters` and `bench.register`), through the store's own
methods, as the stages write them: 100 images per camera (10^2 -> 10^5 cameras for 10^4 ->
10^7 images), a filter verdict on 20 sampled images per camera, two views of 50 members on a
third of the cameras (which also get the cluster stage's rows: a global descriptor per
image, the largest part of a kept camera's rows). Per size it measures:

  - ingest: image rows written per second (one transaction per camera, as `ingest` does);
  - filter: cameras per second of the filter stage's writes, and a full `rethreshold`
    (judging every stored statistic again, what moving a slider does);
  - views: the Views grid's first page and a page deep in the key order (ms);
  - report: `amos-curator report`'s summary (s);
  - the store's size per million images.

and prints how each grows per x10 of the archive (1.0: constant per row; 10: linear in the
archive for a per-query figure). These are the single writer's limits: what the driver of a
cluster can take.

Then it measures the compute of one unit of every stage on one core (one generated camera
of 60 images through ingest -> register), and extrapolates both to the whole AMOS archive
(`AMOS`: 10^9 images; the thesis' 9 % of cameras large enough; stated assumptions below):
wall time per stage on 1, 64 and 1024 workers, where the single writer bounds it, the
store's size, and the report and grid times at that size.

Usage: python -m bench.scale [--quick] [--max-images N]  (default sizes 10^4 .. 10^7;
--quick: 10^3 and 10^4)
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
import time

import numpy as np

from bench.core import Figure, bench_main
from curator.report.summary import summary
from curator.stages.filter import rethreshold
from curator.store import Store
from curator.store.results import (
    CameraSelection,
    ClusteredImage,
    ImageVerdict,
    MemberRefinement,
    NewMember,
    NewView,
    ViewOutcome,
)
from curator.store.types import INTENSITY
from pipeline.appearance import describe_image
from pipeline.archive import ImageRecord
from pipeline.filters import CameraVerdict, FilterConfig, ImageStats

NAME = "scale"
PER_CAMERA = 100  # images per camera
SAMPLED = 20  # the filter stage's sample per camera (thesis)
VIEW_MEMBERS = 50  # members of each of the two views of a camera with views
WITH_VIEWS = 3  # every third camera has views
SIZES = (10**4, 10**5, 10**6, 10**7)
QUICK_SIZES = (10**3, 10**4)
# The whole archive, and what the extrapolation assumes (each figure says where it is from).
AMOS = {
    "images": 1e9,  # "over one billion (or 20 TB) images" (thesis)
    "cameras": 3e4,  # assumed: AMOS's order of magnitude of cameras
    "large_share": 0.09,  # the size rule removes 91 % of the cameras (thesis)
    "representatives": 120,  # K-means K per camera (thesis)
    "views_per_kept": 1.5,
}  # assumed (the demo: 13 usable views of 16 kept cameras)
WORKERS = (1, 64, 1024)


def _records(cam: int, n: int) -> list[ImageRecord]:
    return [
        ImageRecord(
            f"2020.{1 + i % 12:02d}/2020{1 + i % 12:02d}{1 + i % 28:02d}_"
            f"{i % 24:02d}{i % 60:02d}00.jpg",
            f"2020-01-01T00:00:{i % 60:02d}Z",
            800,
            720,
            "jpeg",
            120_000 + i,
            1_600_000_000_000_000_000 + i,
            f"{cam:08x}{i:032x}",
            None,
        )
        for i in range(n)
    ]


def _size(store: Store) -> int:
    """Bytes of the store's file, the write-ahead log moved into it first."""
    store.checkpoint()
    return os.path.getsize(store.path)


def _measure(n_images: int, folder: str) -> dict:
    path = os.path.join(folder, f"scale-{n_images}.db")
    store = Store(path)
    n_cams = max(1, n_images // PER_CAMERA)
    cams = [f"{c:08d}" for c in range(n_cams)]
    store.add_cameras([(c, f"/archive/{c}") for c in cams])
    t0 = time.perf_counter()
    for k, cam in enumerate(cams):
        store.add_images(cam, _records(k, PER_CAMERA))
    t_ingest = time.perf_counter() - t0
    version, rng, ids = FilterConfig().stats.fingerprint(), np.random.default_rng(0), {}
    t0 = time.perf_counter()
    for cam in cams:
        ids[cam] = [im.id for im in store.camera_images(cam)]  # as the stage plans
        sample = ids[cam][:SAMPLED]
        lap = rng.uniform(50, 900, len(sample))
        stats = [ImageStats(i, float(v), 120.0, 0.2, 0.01) for i, v in zip(sample, lap)]
        verdicts = tuple(
            ImageVerdict(i, () if v >= 180 else ("blur",)) for i, v in zip(sample, lap)
        )
        passed = sum(v.passed for v in verdicts)
        kept = passed >= 14
        verdict = CameraVerdict(
            kept, f"{passed} of {len(sample)} pass", () if kept else ("blur",), len(sample), passed
        )
        selection = CameraSelection(
            cam, version, PER_CAMERA, 0, 0, verdict, FilterConfig(), verdicts
        )
        store.save_camera_selection(selection, stats)
    t_filter = time.perf_counter() - t0
    t0 = time.perf_counter()
    rethreshold(store, FilterConfig())
    t_rethreshold = time.perf_counter() - t0
    base = _size(store)  # images, statistics and verdicts: what every camera has
    eye = np.eye(3)
    desc = describe_image(np.zeros((64, 64, 3), np.uint8)).astype(np.float32)
    t0 = time.perf_counter()
    for k, cam in enumerate(cams):  # the cluster stage's writes on the kept cameras
        if k % WITH_VIEWS == 0:
            store.save_appearance(
                cam,
                [ClusteredImage(i, j % 120, j < 60, desc) for j, i in enumerate(ids[cam])],
                "bench",
                {"images": PER_CAMERA, "representatives": 60},
            )
    t_cluster = time.perf_counter() - t0
    t0 = time.perf_counter()
    n_views = 0
    for k, cam in enumerate(cams):
        if k % WITH_VIEWS:
            continue
        members = ids[cam]
        views = [
            NewView(
                m[0],
                "auto",
                None,
                VIEW_MEMBERS,
                tuple(NewMember(i, eye, 200, 3.0, 1.0, None, None) for i in m),
            )
            for m in (members[:VIEW_MEMBERS], members[VIEW_MEMBERS : 2 * VIEW_MEMBERS])
        ]
        store.save_views(cam, views, "bench", {"clusters": 2, "singletons": 0, "kept": 2})
        n_views += 2
    t_views = time.perf_counter() - t0
    t0 = time.perf_counter()
    for k, view in enumerate(store.views()):  # the register stage's writes
        members = [
            MemberRefinement(m.image_id, eye, 0.95, 0.3, "ok", None, INTENSITY)
            for m in store.view_members(view.id)
        ]
        outcome = ViewOutcome("auto", None, True, None, VIEW_MEMBERS, 0.9 + 0.001 * (k % 97))
        store.save_registration(view.id, members, outcome, "bench")
    t_register = time.perf_counter() - t0
    t0 = time.perf_counter()
    first = store.view_page("to review", None, "quality", None, 200)
    t_page = time.perf_counter() - t0
    mid = store.view_page("all", None, "quality", None, 1)[0]
    t0 = time.perf_counter()
    store.view_page("to review", None, "quality", (mid.sort_key + 0.05, mid.id), 200)
    t_deep = time.perf_counter() - t0
    t0 = time.perf_counter()
    s = summary(store)
    t_report = time.perf_counter() - t0
    # (views of cameras the filter rejected are not in the queue)
    assert s["files"]["images"] == n_cams * PER_CAMERA
    assert len(first) == min(200, store.view_count("to review"))
    n_kept = len(range(0, n_cams, WITH_VIEWS)) * PER_CAMERA
    out = {
        "images": n_cams * PER_CAMERA,
        "cameras": n_cams,
        "views": n_views,
        "ingest_rows_s": n_cams * PER_CAMERA / t_ingest,
        "filter_cameras_s": n_cams / t_filter,
        "rethreshold_s": t_rethreshold,
        "cluster_rows_s": len(range(0, n_cams, WITH_VIEWS)) * PER_CAMERA / t_cluster,
        "views_rows_s": n_views * VIEW_MEMBERS / max(t_views, 1e-9),
        "register_rows_s": n_views * VIEW_MEMBERS / max(t_register, 1e-9),
        "grid_first_ms": t_page * 1e3,
        "grid_deep_ms": t_deep * 1e3,
        "report_s": t_report,
        "bytes_per_million": base / (n_cams * PER_CAMERA) * 1e6,
        "kept_bytes_per_million": (_size(store) - base) / n_kept * 1e6,
    }
    del store
    for x in ("", "-wal", "-shm"):
        if os.path.exists(path + x):
            os.remove(path + x)
    return out


ROWS = (
    ("ingest_rows_s", "ingest into the store", "image rows/s", False),
    ("filter_cameras_s", "filter stage's writes", "cameras/s", False),
    ("rethreshold_s", "rethreshold (all verdicts again)", "s", True),
    ("cluster_rows_s", "cluster stage's writes (descriptors)", "image rows/s", False),
    ("views_rows_s", "views stage's writes", "member rows/s", False),
    ("register_rows_s", "register stage's writes (reads the members too)", "member rows/s", False),
    ("grid_first_ms", "Views grid, first page", "ms", True),
    ("grid_deep_ms", "Views grid, a page deep in the order", "ms", True),
    ("report_s", "report summary", "s", True),
    ("bytes_per_million", "store size per million images", "bytes", True),
    ("kept_bytes_per_million", "more per million images of kept cameras", "bytes", True),
)


def growth(a: dict, b: dict, key: str) -> float:
    """How `key` grows per x10 of the archive between two sizes."""
    return (b[key] / a[key]) ** (1 / math.log10(b["images"] / a["images"]))


def unit_costs(folder: str) -> dict:
    """Seconds of one core per unit of each stage, on one generated 60-image camera run
    serially through the real stages (their store writes included)."""
    import cv2

    from curator.stages.registry import run_stage
    from pipeline.synth.archive import SynthConfig, generate_archive

    cv2.setNumThreads(1)
    archive = os.path.join(folder, "camera")
    cfg = SynthConfig(cameras=1, images_per_camera=60, seed=7, corrupt_rate=0, kinds=("static",))
    generate_archive(archive, cfg)
    store, t = Store(os.path.join(folder, "unit.db")), {}
    for name in ("ingest", "filter", "cluster", "views", "register"):
        t0 = time.perf_counter()
        run_stage(store, name, **({"archive": archive} if name == "ingest" else {}))
        t[name] = time.perf_counter() - t0
    n_views = max(1, len(store.usable_views()))
    return {
        "ingest_per_image": t["ingest"] / cfg.images_per_camera,
        "filter_per_camera": t["filter"],
        "cluster_per_image": t["cluster"] / cfg.images_per_camera,
        # views matches the representatives (60 here, K = 120 on AMOS): per one
        "views_per_rep": t["views"] / cfg.images_per_camera,
        "register_per_view": t["register"] / n_views,
    }


def capacity(rates: dict, costs: dict) -> list[tuple[str, float, float]]:
    """(stage, one-core seconds of compute, seconds the single writer needs) for AMOS."""
    cams, large = AMOS["cameras"], AMOS["cameras"] * AMOS["large_share"]
    per_cam = AMOS["images"] / cams
    kept_images = large * per_cam
    return [
        (
            "ingest (every image's header)",
            AMOS["images"] * costs["ingest_per_image"],
            AMOS["images"] / rates["ingest_rows_s"],
        ),
        (
            "filter (20 decodes per camera)",
            cams * costs["filter_per_camera"],
            cams / rates["filter_cameras_s"],
        ),
        (
            "cluster (every image of large cameras)",
            kept_images * costs["cluster_per_image"],
            kept_images / rates["cluster_rows_s"],
        ),
        (
            "views (120 representatives per camera)",
            large * AMOS["representatives"] * costs["views_per_rep"],
            large * AMOS["representatives"] / rates["views_rows_s"],
        ),
        (
            "register (50 members per view)",
            large * AMOS["views_per_kept"] * costs["register_per_view"],
            large * AMOS["views_per_kept"] * VIEW_MEMBERS / rates["register_rows_s"],
        ),
    ]


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:.3g} h" if seconds >= 360 else f"{seconds:.3g} s"


def run(quick: bool = False, max_images: int | None = None) -> list[Figure]:
    """Every size up to `max_images`; prints a table and the growth per x10, then the unit
    costs and the AMOS extrapolation."""
    sizes = [n for n in (QUICK_SIZES if quick else SIZES) if n <= (max_images or 10**12)]
    if not sizes:
        raise SystemExit(
            f"--max-images {max_images}: the smallest size is "
            f"{(QUICK_SIZES if quick else SIZES)[0]}"
        )
    results = []
    with tempfile.TemporaryDirectory(dir=os.environ.get("AMOS_BENCH_TMP")) as tmp:
        for n in sizes:
            t0 = time.perf_counter()
            results.append(_measure(n, tmp))
            print(
                f"{n:>10} images built and measured in {time.perf_counter() - t0:.0f} s", flush=True
            )
        costs = unit_costs(tmp)
    head = f"{'':40s}" + "".join(f"{r['images']:>14,}" for r in results) + "   per x10"
    print(head.replace(",", " "))
    figs = []
    for key, label, unit, _ in ROWS:
        g = growth(results[0], results[-1], key) if len(results) > 1 else None
        vals = "".join(f"{r[key]:>14.4g}" for r in results)
        print(f"{label + ' (' + unit + ')':40s}{vals}   " + (f"{g:.2f}x" if g else ""))
        last = results[-1]
        figs.append(
            Figure(
                NAME,
                f"{label} at {last['images']:.0e} images",
                last[key],
                unit,
                f"growth per x10 of the archive from {results[0]['images']:.0e}",
                g,
            )
        )
    last, first = results[-1], results[0]
    print(
        "\nOne core per unit (a generated 60-image camera, the real stages): "
        + ", ".join(f"{k.replace('_', ' ')} {v * 1e3:.1f} ms" for k, v in costs.items())
    )
    print(
        f"The whole AMOS archive ({AMOS['images']:.0e} images, {AMOS['cameras']:.0e} cameras "
        f"assumed, {AMOS['large_share']:.0%} large enough):"
    )
    print(
        f"{'stage':42s}"
        + "".join(f"{f'{n} workers':>13s}" for n in WORKERS)
        + f"{'writer floor':>14s}"
    )
    total = {n: 0.0 for n in WORKERS}
    plan = capacity(last, costs)
    for stage, compute, writer in plan:
        walls = {n: max(compute / n, writer) for n in WORKERS}
        for n in WORKERS:
            total[n] += walls[n]
        print(
            f"{stage:42s}"
            + "".join(f"{_hours(walls[n]):>13s}" for n in WORKERS)
            + f"{_hours(writer):>14s}"
        )
    print(f"{'all stages':42s}" + "".join(f"{_hours(total[n]):>13s}" for n in WORKERS))
    grow = {k: growth(first, last, k) if len(results) > 1 else 1.0 for k, *_ in ROWS}
    per_x10 = math.log10(AMOS["images"] / last["images"])
    size_tb = (
        (last["bytes_per_million"] + AMOS["large_share"] * last["kept_bytes_per_million"])
        * AMOS["images"]
        / 1e6
        / 1e12
    )
    # the grid pages through views, not images: read it where the stores had AMOS's views
    views = AMOS["cameras"] * AMOS["large_share"] * AMOS["views_per_kept"]
    grid = float(
        np.exp(
            np.interp(
                np.log(views),
                [np.log(max(r["views"], 1)) for r in results],
                [np.log(r["grid_deep_ms"]) for r in results],
            )
        )
    )
    print(
        f"store at {AMOS['images']:.0e} images: {size_tb:.2f} TB; report "
        f"{_hours(last['report_s'] * grow['report_s'] ** per_x10)} (from "
        f"{last['images']:.0e} images at the measured growth per x10); Views grid page "
        f"{grid:.0f} ms at AMOS's ~{views:.0f} views (interpolated between the stores' "
        "view counts; clamped at the ends)"
    )
    dominant = max(plan, key=lambda p: p[1])
    bound = [p[0] for p in plan if p[2] > p[1] / WORKERS[-1]]
    print(
        f"dominant stage: {dominant[0]}; writer-bound on {WORKERS[-1]} workers: "
        + (", ".join(bound) or "none")
    )
    day = 86400 * last["ingest_rows_s"]
    print(
        f"one store's writer ingests {day:.2g} image rows a day: past ~{day:.0e} images an "
        "ingest takes more than a day (writer-bound whatever the cluster), the point to "
        "split the archive into stores (e.g. one per camera range) and merge their reports"
    )
    figs += [
        Figure(
            NAME,
            f"AMOS, all stages on {n} workers",
            total[n] / 3600,
            "h",
            f"extrapolated from {last['images']:.0e}-image stores and one camera",
        )
        for n in WORKERS
    ]
    figs.append(
        Figure(
            NAME,
            "AMOS store size",
            size_tb,
            "TB",
            f"{last['bytes_per_million'] / 1e6:.0f} bytes per image, "
            f"{last['kept_bytes_per_million'] / 1e6:.0f} more per kept image",
        )
    )
    return figs


def main(argv: list[str] | None = None) -> None:
    """`python -m bench.scale [--quick] [--max-images N] [--json OUT]`."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--max-images", type=int, default=None)
    bench_main(NAME, run, p, ("max_images",), argv)


if __name__ == "__main__":
    main()
