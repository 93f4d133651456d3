"""How the store and the store-bound parts of the stages grow with the archive.

Builds stores of growing size with rows only (pixels do not matter here: the per-image
compute is measured by `bench.filters` and `bench.register`), through the store's own
methods, as the stages write them: 100 images per camera (10^2 -> 10^5 cameras for 10^4 ->
10^7 images), a filter verdict on 20 sampled images per camera, two views of 50 members on a
third of the cameras. Per size it measures:

  - ingest: image rows written per second (one transaction per camera, as `ingest` does);
  - filter: cameras per second of the filter stage's writes, and a full `rethreshold`
    (judging every stored statistic again, what moving a slider does);
  - views: the Views grid's first page and a page deep in the key order (ms);
  - report: `amos-curator report`'s summary (s);
  - the store's size per million images.

and prints how each grows per x10 of the archive (1.0: constant per row; 10: linear in the
archive for a per-query figure). These are the single writer's limits: what the driver of a
cluster can take.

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
from curator.report_summary import summary
from curator.stages.filter import FilterConfig, rethreshold
from curator.store import Store
from pipeline.archive import ImageRecord

NAME = "scale"
PER_CAMERA = 100      # images per camera
SAMPLED = 20          # the filter stage's sample per camera (thesis)
VIEW_MEMBERS = 50     # members of each of the two views of a camera with views
WITH_VIEWS = 3        # every third camera has views
SIZES = (10**4, 10**5, 10**6, 10**7)
QUICK_SIZES = (10**3, 10**4)


def _records(cam: int, n: int) -> list[ImageRecord]:
    return [ImageRecord(f"2020.{1 + i % 12:02d}/2020{1 + i % 12:02d}{1 + i % 28:02d}_"
                        f"{i % 24:02d}{i % 60:02d}00.jpg", f"2020-01-01T00:00:{i % 60:02d}Z",
                        800, 720, "jpeg", 120_000 + i, 1_600_000_000_000_000_000 + i,
                        f"{cam:08x}{i:032x}", None) for i in range(n)]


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
    for k, cam in enumerate(cams):
        ids[cam] = [im["id"] for im in store.camera_images(cam)]  # as the stage plans
        sample = ids[cam][:SAMPLED]
        lap = rng.uniform(50, 900, len(sample))
        stats = [{"image_id": i, "stats_version": version, "lap_var": float(v),
                  "mean_luma": 120.0, "sky_frac": 0.2, "dyn_score": 0.01, "error": None}
                 for i, v in zip(sample, lap)]
        verdicts = [{"image_id": i, "passed": int(v >= 180), "fails": "" if v >= 180 else
                     "blur"} for i, v in zip(sample, lap)]
        passed = sum(v["passed"] for v in verdicts)
        store.save_camera_selection(cam, stats, verdicts, {
            "stats_version": version, "config_json": "{}", "n_images": PER_CAMERA,
            "n_unreadable": 0, "n_repeated": 0, "n_sampled": len(sample), "n_passed": passed,
            "kept": passed >= 14, "reason": f"{passed} of {len(sample)} pass",
            "codes": () if passed >= 14 else ("blur",)})
    t_filter = time.perf_counter() - t0
    t0 = time.perf_counter()
    rethreshold(store, FilterConfig())
    t_rethreshold = time.perf_counter() - t0
    eye = np.eye(3)
    t0 = time.perf_counter()
    n_views = 0
    for k, cam in enumerate(cams):
        if k % WITH_VIEWS:
            continue
        members = ids[cam]
        views = [{"reference_image_id": m[0], "status": "auto", "n_found": VIEW_MEMBERS,
                  "n_images": VIEW_MEMBERS, "registered": 1, "quality": 0.9 + 0.001 * (k % 97),
                  "members": [{"image_id": i, "H_initial": eye, "inliers": 200, "sad": 3.0,
                               "corner_px": 1.0, "status": "ok", "ecc_rho": 0.95,
                               "corner_err": 0.3} for i in m]}
                 for m in (members[:VIEW_MEMBERS], members[VIEW_MEMBERS:2 * VIEW_MEMBERS])]
        store.save_views(cam, views, "bench", {"clusters": 2, "singletons": 0, "kept": 2})
        n_views += 2
    t_views = time.perf_counter() - t0
    t0 = time.perf_counter()
    first = store.view_page("to review", None, "quality", None, 200)
    t_page = time.perf_counter() - t0
    mid = store.view_page("all", None, "quality", None, 1)[0]
    t0 = time.perf_counter()
    store.view_page("to review", None, "quality", (mid["sort_key"] + 0.05, mid["id"]), 200)
    t_deep = time.perf_counter() - t0
    t0 = time.perf_counter()
    s = summary(store)
    t_report = time.perf_counter() - t0
    assert s["files"]["images"] == n_cams * PER_CAMERA and len(first) == min(200, n_views)
    size = sum(os.path.getsize(path + x) for x in ("", "-wal") if os.path.exists(path + x))
    out = {"images": n_cams * PER_CAMERA, "cameras": n_cams, "views": n_views,
           "ingest_rows_s": n_cams * PER_CAMERA / t_ingest,
           "filter_cameras_s": n_cams / t_filter, "rethreshold_s": t_rethreshold,
           "views_rows_s": n_views * VIEW_MEMBERS / max(t_views, 1e-9),
           "grid_first_ms": t_page * 1e3, "grid_deep_ms": t_deep * 1e3, "report_s": t_report,
           "bytes_per_million": size / (n_cams * PER_CAMERA) * 1e6}
    del store
    for x in ("", "-wal", "-shm"):
        if os.path.exists(path + x):
            os.remove(path + x)
    return out


ROWS = (("ingest_rows_s", "ingest into the store", "image rows/s", False),
        ("filter_cameras_s", "filter stage's writes", "cameras/s", False),
        ("rethreshold_s", "rethreshold (all verdicts again)", "s", True),
        ("views_rows_s", "views stage's writes", "member rows/s", False),
        ("grid_first_ms", "Views grid, first page", "ms", True),
        ("grid_deep_ms", "Views grid, a page deep in the order", "ms", True),
        ("report_s", "report summary", "s", True),
        ("bytes_per_million", "store size per million images", "bytes", True))


def growth(a: dict, b: dict, key: str) -> float:
    """How `key` grows per x10 of the archive between two sizes."""
    return (b[key] / a[key]) ** (1 / math.log10(b["images"] / a["images"]))


def run(quick: bool = False, max_images: int | None = None) -> list[Figure]:
    """Every size up to `max_images`; prints a table and the growth per x10."""
    sizes = [n for n in (QUICK_SIZES if quick else SIZES) if n <= (max_images or 10**12)]
    results = []
    with tempfile.TemporaryDirectory(dir=os.environ.get("AMOS_BENCH_TMP")) as tmp:
        for n in sizes:
            t0 = time.perf_counter()
            results.append(_measure(n, tmp))
            print(f"{n:>10} images built and measured in {time.perf_counter() - t0:.0f} s",
                  flush=True)
    head = f"{'':40s}" + "".join(f"{r['images']:>14,}" for r in results) + "   per x10"
    print(head.replace(",", " "))
    figs = []
    for key, label, unit, _ in ROWS:
        g = growth(results[0], results[-1], key) if len(results) > 1 else None
        vals = "".join(f"{r[key]:>14.4g}" for r in results)
        print(f"{label + ' (' + unit + ')':40s}{vals}   " + (f"{g:.2f}x" if g else ""))
        last = results[-1]
        figs.append(Figure(NAME, f"{label} at {last['images']:.0e} images", last[key], unit,
                           f"growth per x10 of the archive from {results[0]['images']:.0e}",
                           g))
    return figs


def main(argv: list[str] | None = None) -> None:
    """`python -m bench.scale [--quick] [--max-images N] [--json OUT]`."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--max-images", type=int, default=None)
    bench_main(NAME, run, p, ("max_images",), argv)


if __name__ == "__main__":
    main()
