"""Patch-centre detection per view and patch cutting per core, on the demo's views.

Prints the deterministic Hessian detector's time per view (mean image included), the SIFT
test-set detector's, and patches cut per second on one core (target >= 50 000), beside a
peer measured in the same run: the bare cv2.warpAffine calls on the same pyramid levels
without our geometry (the floor of this way of cutting).

Usage: python bench/patches.py [STORE]   (default demo/store.db, after `make demo`)
"""
from __future__ import annotations

import sys
import time

import cv2
import numpy as np

from curator.stages.export import _load
from curator.store import Store
from curator.workspace import Workspace
from pipeline.detect import hessian_points, representative_image, sift_points
from pipeline.patches import PATCH, cut_view, patch_affines, pyramid

REPEATS = 3


def main(db: str) -> None:
    cv2.setNumThreads(1)
    store = Store(db)
    views = [v for v in store.views(status="auto") if v.usable][:6]
    rng = np.random.default_rng(0)
    t_det = t_sift = t_cut = 0.0
    n_patches = 0
    jobs = []
    for v in views:
        _, grays, Hs, mask = _load(store, Workspace(db), v, None)
        t0 = time.perf_counter()
        pts = hessian_points(representative_image(grays, "mean", rng), mask)
        t_det += time.perf_counter() - t0
        t0 = time.perf_counter()
        sift_points(representative_image(grays[:10], "mean", rng), mask)
        t_sift += time.perf_counter() - t0
        angles = rng.uniform(-180, 180, len(pts))
        t0 = time.perf_counter()
        sets, kept = cut_view(grays, Hs, pts, angles)
        t_cut += time.perf_counter() - t0
        n_patches += sets.shape[0] * sets.shape[1]
        jobs.append((grays, Hs, pts[kept], angles[kept]))
    # peer: only the warps, matrices and pyramids prepared beforehand
    prepared = []
    for grays, Hs, pts, angles in jobs:
        for H, g in zip(Hs, grays):
            pyr = pyramid(g)
            for M in patch_affines(H, pts.astype(float), angles):
                lvl = min(len(pyr) - 1, max(0, int(np.floor(np.log2(max(
                    np.sqrt(abs(np.linalg.det(M[:, :2]))), 1.0))))))
                prepared.append((pyr[lvl], M / 2 ** lvl))
    t_peer = float("inf")
    for _ in range(REPEATS):  # best of REPEATS, interleaved with ours: the VM is noisy
        t0 = time.perf_counter()
        for img, M in prepared:
            cv2.warpAffine(img, M, (PATCH, PATCH),
                           flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                           borderMode=cv2.BORDER_REPLICATE)
        t_peer = min(t_peer, time.perf_counter() - t0)
        t0 = time.perf_counter()
        for grays, Hs, pts, angles in jobs:
            cut_view(grays, Hs, pts, angles)
        t_cut = min(t_cut, time.perf_counter() - t0)
    n = len(views)
    rate, peer = n_patches / t_cut, len(prepared) / t_peer
    print(f"views: {n} of {db}, {n_patches} patches in {sum(len(j[2]) for j in jobs)} sets; "
          f"one core, best of {REPEATS + 1} runs")
    print(f"Hessian detector per view (mean image incl.)  {t_det / n * 1e3:7.1f} ms")
    print(f"SIFT test-set detector per view              {t_sift / n * 1e3:7.1f} ms")
    print(f"cutting (geometry, pyramids, warps)  {rate:9.0f} patches/s  (target >= 50 000; "
          f"{rate / 50000:.2f}x of it)")
    print(f"  peer: bare warpAffine calls        {peer:9.0f} patches/s  (ours: "
          f"{peer / rate:.2f}x slower)")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "demo/store.db")
