"""Our stages beside the tools people would otherwise use, on the same files in one run.

  - the filter stage's per-image work (f1-f4 on one core) vs CleanVision's
    `Imagelab.find_issues` (blurry, dark, low_information, odd_size; one job) on the same
    demo JPEGs: images/s, ours / theirs;
  - patch cutting (`pipeline.patches.cut_view`) vs kornia's `extract_patches_from_pyramid`
    on the same local affine frames of the same images (one thread): patches/s;
  - two-view matching + homography (RootSIFT at the feature resolution, FLANN, MAGSAC; and
    with the ECC refinement the register stage adds) vs the plain OpenCV recipe (SIFT at full
    resolution, `BFMatcher` kNN ratio test, `findHomography(RANSAC)`) on the same daylight
    pairs, with the error against the synthetic truth beside the time.

A peer that is not installed (`pip install -r requirements-peers.txt`) is skipped, and the
output says so. Usage: python -m bench.peers [ARCHIVE] [--quick]  (default demo/archive, as
`make demo` makes it; --quick: a small archive generated in a temporary folder)
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import tempfile
import time

import cv2
import numpy as np

from bench.core import Figure, bench_main
from pipeline.filters import StatsConfig, camera_statistics
from pipeline.patches import COVER, PATCH, cut_view, patch_affines
from pipeline.register import match_pair, prepare_reference, refine_pair, sift_features
from pipeline.synth.archive import SynthConfig, generate_archive

NAME = "peers"
DEFAULT = "demo/archive"
QUICK = SynthConfig(
    cameras=2, images_per_camera=16, seed=3, corrupt_rate=0, kinds=("static", "jitter")
)
CLEANVISION_ISSUES = {"blurry": {}, "dark": {}, "low_information": {}, "odd_size": {}}


def _clean_frames(archive: str) -> dict[str, list[tuple[str, np.ndarray]]]:
    """Per static/jitter camera, its readable daylight frames without weather: (relative
    path, true reference -> image homography)."""
    with open(os.path.join(archive, "truth.json")) as f:
        truth = json.load(f)
    out = {}
    for cam, t in sorted(truth["cameras"].items()):
        if t["kind"] not in ("static", "jitter"):
            continue
        out[cam] = [
            (p, np.array(im["H"], float))
            for p, im in sorted(t["images"].items())
            if not set(im["flags"]) & {"night", "fog", "rain", "snow", "frozen"}
            and not any(f.startswith("corrupt") for f in im["flags"])
        ]
    return out


def _all_images(archive: str, limit: int) -> list[str]:
    """Up to `limit` readable image files of the archive (the truth's corrupt ones left
    out: both tools would only time their error paths), spread over its cameras."""
    with open(os.path.join(archive, "truth.json")) as f:
        truth = json.load(f)["cameras"]
    per_cam = [
        [
            os.path.join(archive, c, p)
            for p, im in sorted(t["images"].items())
            if not any(f.startswith("corrupt") for f in im["flags"])
        ]
        for c, t in sorted(truth.items())
    ]
    out, i = [], 0
    while len(out) < limit and any(i < len(p) for p in per_cam):
        out += [p[i] for p in per_cam if i < len(p)]
        i += 1
    return out[:limit]


def filters_vs_cleanvision(archive: str, n: int) -> list[Figure]:
    """The filter stage's unit work against CleanVision on the same files."""
    files = _all_images(archive, n)
    cfg = StatsConfig()
    t0 = time.perf_counter()
    by_dir = {}
    for f in files:
        by_dir.setdefault(os.path.dirname(os.path.dirname(f)), []).append(f)
    for root, fs in by_dir.items():
        camera_statistics(root, [(i, os.path.relpath(f, root)) for i, f in enumerate(fs)], cfg)
    ours = len(files) / (time.perf_counter() - t0)
    print(
        f"filter stage, f1-f4 per image, one core  {ours:8.1f} images/s  ({len(files)} demo JPEGs)"
    )
    if importlib.util.find_spec("cleanvision") is None:
        print("  peer CleanVision: not installed, skipped (pip install -r requirements-peers.txt)")
        return [
            Figure(
                NAME, "filter stage f1-f4, one core", ours, "images/s", "CleanVision not installed"
            )
        ]
    from cleanvision import Imagelab

    t0 = time.perf_counter()
    lab = Imagelab(filepaths=files)
    lab.find_issues(CLEANVISION_ISSUES, n_jobs=1, verbose=False)
    theirs = len(files) / (time.perf_counter() - t0)
    print(
        f"  peer CleanVision find_issues, 1 job    {theirs:8.1f} images/s  (ours "
        f"{ours / theirs:.1f}x faster)"
    )
    return [
        Figure(
            NAME,
            "filter stage f1-f4, one core",
            ours,
            "images/s",
            f"CleanVision find_issues {theirs:.1f} images/s",
            ours / theirs,
            "ratio >= 1",
        )
    ]


def _views(archive: str, n_views: int, n_images: int):
    """(grays, true Hs from the first frame) of a few cameras' daylight frames."""
    out = []
    for cam, frames in list(_clean_frames(archive).items())[:n_views]:
        frames = frames[:n_images]
        grays = [cv2.imread(os.path.join(archive, cam, p), cv2.IMREAD_GRAYSCALE) for p, _ in frames]
        H0inv = np.linalg.inv(frames[0][1])
        out.append((grays, [H @ H0inv for _, H in frames]))
    return out


def patches_vs_kornia(archive: str, n_views: int, n_images: int) -> list[Figure]:
    """`cut_view` against kornia on the same frames: a grid of points at several scales."""
    cv2.setNumThreads(1)
    rng = np.random.default_rng(0)
    views = _views(archive, n_views, n_images)
    jobs = []
    for grays, Hs in views:
        h, w = grays[0].shape
        xs, ys = np.meshgrid(np.linspace(80, w - 80, 16), np.linspace(80, h - 80, 16))
        pts = np.stack([xs.ravel(), ys.ravel(), rng.uniform(6, 40, xs.size)], 1)
        jobs.append((grays, Hs, pts, rng.uniform(-180, 180, len(pts))))
    t0 = time.perf_counter()
    n_ours = 0
    for grays, Hs, pts, angles in jobs:
        sets, kept = cut_view(grays, Hs, pts, angles)
        n_ours += sets.shape[0] * sets.shape[1]
    ours = n_ours / (time.perf_counter() - t0)
    print(f"patch cutting (cut_view), one core       {ours:8.0f} patches/s  ({n_ours} patches)")
    if importlib.util.find_spec("kornia") is None:
        print("  peer kornia: not installed, skipped (pip install -r requirements-peers.txt)")
        return [Figure(NAME, "patch cutting", ours, "patches/s", "kornia not installed")]
    import torch
    from kornia.feature import extract_patches_from_pyramid

    torch.set_num_threads(1)
    lafs = []
    for _grays, Hs, pts, angles in jobs:  # the same frames: kornia's [-1, 1] square = ours
        per_image = []
        for H in Hs:
            M = patch_affines(H, pts, angles)
            A = M[:, :, :2] * (PATCH / 2)
            centre = M[:, :, 2] + M[:, :, :2] @ np.full(2, (PATCH - 1) / 2)
            per_image.append(np.concatenate([A, centre[:, :, None]], 2))
        lafs.append(per_image)
    t0, n_theirs = time.perf_counter(), 0
    with torch.no_grad():
        for (grays, _, _, _), per_image in zip(jobs, lafs):
            for g, laf in zip(grays, per_image):
                img = torch.from_numpy(g).float()[None, None] / 255
                out = extract_patches_from_pyramid(
                    img, torch.from_numpy(laf).float()[None], PS=PATCH
                )
                n_theirs += out.shape[1]
    theirs = n_theirs / (time.perf_counter() - t0)
    print(
        f"  peer kornia extract_patches_from_pyramid {theirs:6.0f} patches/s  (ours "
        f"{ours / theirs:.1f}x faster; {COVER} s px per patch side)"
    )
    return [
        Figure(
            NAME,
            "patch cutting",
            ours,
            "patches/s",
            f"kornia extract_patches_from_pyramid {theirs:.0f} patches/s",
            ours / theirs,
            "ratio >= 1",
        )
    ]


def _corner_error(H: np.ndarray | None, H_true: np.ndarray, w: int, h: int) -> float:
    if H is None:
        return float("inf")
    c = np.float32([[0, 0], [w, 0], [w, h], [0, h]]).reshape(-1, 1, 2)
    return float(
        np.linalg.norm(
            cv2.perspectiveTransform(c, H) - cv2.perspectiveTransform(c, H_true), axis=2
        ).mean()
    )


def _plain_opencv(a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """The recipe of countless tutorials: SIFT, brute-force kNN, Lowe's ratio, RANSAC."""
    sift = cv2.SIFT_create()
    ka, da = sift.detectAndCompute(a, None)
    kb, db = sift.detectAndCompute(b, None)
    if da is None or db is None or len(da) < 8 or len(db) < 8:
        return None
    good = [
        m
        for m, n in (p for p in cv2.BFMatcher().knnMatch(da, db, k=2) if len(p) == 2)
        if m.distance < 0.8 * n.distance
    ]
    if len(good) < 4:
        return None
    src = np.float32([ka[m.queryIdx].pt for m in good]).reshape(-1, 1, 2)
    dst = np.float32([kb[m.trainIdx].pt for m in good]).reshape(-1, 1, 2)
    H, _ = cv2.findHomography(src, dst, cv2.RANSAC, 3.0)
    return H


def matching_vs_opencv(archive: str, n_views: int, n_images: int) -> list[Figure]:
    """Pairs (first frame, each other) of a few cameras: time and corner error vs truth."""
    cv2.setNumThreads(1)
    pairs = [
        (g[0], g[i], Hs[i])
        for g, Hs in _views(archive, n_views, n_images)
        for i in range(1, len(g))
    ]
    if not pairs:
        raise SystemExit(f"{archive}: no static or jitter camera with two daylight frames")
    res = {}
    t0 = time.perf_counter()
    res["ours"] = [match_pair(sift_features(a), sift_features(b)).H for a, b, _ in pairs]
    t_ours = (time.perf_counter() - t0) / len(pairs)
    t0 = time.perf_counter()
    res["ours + ECC"] = [
        refine_pair(prepare_reference(a), b, H).H if H is not None else None
        for (a, b, _), H in zip(pairs, res["ours"])
    ]
    t_ecc = t_ours + (time.perf_counter() - t0) / len(pairs)
    t0 = time.perf_counter()
    res["plain"] = [_plain_opencv(a, b) for a, b, _ in pairs]
    t_plain = (time.perf_counter() - t0) / len(pairs)
    err = {
        k: [_corner_error(H, Ht, a.shape[1], a.shape[0]) for H, (a, _, Ht) in zip(v, pairs)]
        for k, v in res.items()
    }
    h, w = pairs[0][0].shape
    med = {k: float(np.median(v)) for k, v in err.items()}
    ok = {k: sum(e < 3 for e in v) for k, v in err.items()}
    print(f"two-view matching, {len(pairs)} daylight pairs {w}x{h}, one core:")
    for k, t in (("ours", t_ours), ("ours + ECC", t_ecc), ("plain", t_plain)):
        label = {
            "ours": "RootSIFT + FLANN + MAGSAC",
            "ours + ECC": "  + ECC refinement",
            "plain": "peer: SIFT + BF kNN + RANSAC",
        }[k]
        print(
            f"  {label:30s} {t * 1e3:7.1f} ms/pair  corner error median {med[k]:6.3f} px, "
            f"{ok[k]}/{len(pairs)} under 3 px"
        )
    return [
        Figure(
            NAME,
            "matching + homography per pair",
            t_ours * 1e3,
            "ms",
            f"plain OpenCV SIFT+BF+RANSAC {t_plain * 1e3:.0f} ms; corner error "
            f"{med['ours']:.2f} vs {med['plain']:.2f} px",
            t_ours / t_plain,
            "ratio <= 1",
        ),
        Figure(
            NAME,
            "matching + ECC per pair",
            t_ecc * 1e3,
            "ms",
            f"corner error {med['ours + ECC']:.3f} px vs plain {med['plain']:.2f} px",
            med["ours + ECC"] / max(med["plain"], 1e-9),
        ),
    ]


def run(quick: bool = False, archive: str | None = None) -> list[Figure]:
    """Every peer comparison on `archive` (default demo/archive; with `quick` and no
    archive, a small generated one)."""
    with tempfile.TemporaryDirectory() as tmp:
        if quick and archive is None:
            archive = os.path.join(tmp, "archive")
            generate_archive(archive, QUICK)
        archive = archive or DEFAULT
        if not os.path.exists(os.path.join(archive, "truth.json")):
            raise SystemExit(f"{archive}/truth.json not found: run `make demo` first")
        n_img, n_views, per_view = (24, 2, 4) if quick else (300, 4, 8)
        return (
            filters_vs_cleanvision(archive, n_img)
            + patches_vs_kornia(archive, n_views, per_view)
            + matching_vs_opencv(archive, n_views, per_view)
        )


def main(argv: list[str] | None = None) -> None:
    """`python -m bench.peers [ARCHIVE] [--quick] [--json OUT]`."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("archive", nargs="?", default=None, help=f"default {DEFAULT}")
    bench_main(NAME, run, p, ("archive",), argv)


if __name__ == "__main__":
    main()
