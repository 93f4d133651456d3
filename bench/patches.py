"""Patch-centre detection per view and patch cutting per core, on the demo's views.

Prints the deterministic Hessian detector's time per view (mean image included), the SIFT
test-set detector's, and patches cut per second on one core (target >= 50 000), beside a
peer measured in the same run: the bare cv2.warpAffine calls on the same pyramid levels
without our geometry (the floor of this way of cutting).

Usage: python -m bench.patches [STORE] [--quick]   (default demo/store.db, after `make demo`;
--quick: 3 synthetic 800x600 views of 8 images built in memory, no store, best of 2 runs)
"""

from __future__ import annotations

import argparse
import os
import time

import cv2
import numpy as np

from bench.core import Figure, bench_main
from pipeline.detect import hessian_points, representative_image, sift_points
from pipeline.patches import PATCH, cut_view, patch_affines, pyramid
from pipeline.synth.scene import value_noise

NAME = "patches"
DEFAULT = "demo/store.db"
REPEATS = 3


def store_views(db: str, n: int = 6) -> list[tuple[list, list, np.ndarray | None]]:
    """(grays, Hs, mask) of the first `n` usable registered views of a store, loaded as the
    export stage loads them."""
    from curator.stages.export.stage import load_view
    from curator.store import Store
    from curator.workspace import Workspace

    if not os.path.exists(db):
        raise SystemExit(f"{db} not found: run `make demo` first (or pass a store, or --quick)")
    store = Store(db)
    views = [v for v in store.views(status="auto") if v.usable][:n]
    return [load_view(store, Workspace(db), v, None)[1:] for v in views]


def synthetic_views(
    n_views: int = 3, n_images: int = 8, seed: int = 0
) -> list[tuple[list, list, None]]:
    """(grays, Hs, None) of `n_views` made-up registered views: a texture seen through known
    homographies of a few pixels and a fraction of a degree (the reference first, H = I),
    the way a jittering webcam sees its scene."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_views):
        # structure at several scales: the synthetic archive's own multi-octave noise
        ref = (15 + 220 * value_noise(rng, (600, 800), 64, 5)).astype(np.uint8)
        h, w = ref.shape
        grays, Hs = [ref], [np.eye(3)]
        for _ in range(n_images - 1):
            a = np.deg2rad(rng.uniform(-0.5, 0.5))
            H = np.array(
                [
                    [np.cos(a), -np.sin(a), rng.uniform(-4, 4)],
                    [np.sin(a), np.cos(a), rng.uniform(-4, 4)],
                    [rng.normal(0, 1e-6), rng.normal(0, 1e-6), 1.0],
                ]
            )
            grays.append(
                cv2.warpPerspective(
                    ref, H, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT
                )
            )
            Hs.append(H)
        out.append((grays, Hs, None))
    return out


def run(quick: bool = False, db: str | None = None) -> list[Figure]:
    """Measure on the views of store `db` (default demo/store.db; with `quick` and no store,
    synthetic views in memory); prints the lines and returns the figures."""
    if quick and db is None:
        views, source = synthetic_views(), "synthetic views (in memory)"
    else:
        views, source = store_views(db or DEFAULT), db or DEFAULT
    return _measure(views, source, 1 if quick else REPEATS)


def _measure(views, source: str, repeats: int) -> list[Figure]:
    cv2.setNumThreads(1)
    rng = np.random.default_rng(0)
    t_det = t_sift = t_cut = 0.0
    n_patches = 0
    jobs = []
    for grays, Hs, mask in views:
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
                lvl = min(
                    len(pyr) - 1,
                    max(0, int(np.floor(np.log2(max(np.sqrt(abs(np.linalg.det(M[:, :2]))), 1.0))))),
                )
                prepared.append((pyr[lvl], M / 2**lvl))
    t_peer = float("inf")
    for _ in range(repeats):  # best of `repeats`, interleaved with ours: the VM is noisy
        t0 = time.perf_counter()
        for img, M in prepared:
            cv2.warpAffine(
                img,
                M,
                (PATCH, PATCH),
                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                borderMode=cv2.BORDER_REPLICATE,
            )
        t_peer = min(t_peer, time.perf_counter() - t0)
        t0 = time.perf_counter()
        for grays, Hs, pts, angles in jobs:
            cut_view(grays, Hs, pts, angles)
        t_cut = min(t_cut, time.perf_counter() - t0)
    n = len(views)
    if not n_patches:
        raise SystemExit(f"{source}: no patches cut from {n} views")
    rate, peer = n_patches / t_cut, len(prepared) / t_peer
    print(
        f"views: {n} of {source}, {n_patches} patches in {sum(len(j[2]) for j in jobs)} sets; "
        f"one core, best of {repeats + 1} runs"
    )
    print(f"Hessian detector per view (mean image incl.)  {t_det / n * 1e3:7.1f} ms")
    print(f"SIFT test-set detector per view              {t_sift / n * 1e3:7.1f} ms")
    print(
        f"cutting (geometry, pyramids, warps)  {rate:9.0f} patches/s  (target >= 50 000; "
        f"{rate / 50000:.2f}x of it)"
    )
    print(
        f"  peer: bare warpAffine calls        {peer:9.0f} patches/s  (ours: "
        f"{peer / rate:.2f}x slower)"
    )
    size = "x".join(map(str, views[0][0][0].shape[::-1]))
    return [
        Figure(
            NAME,
            "Hessian detector per view (mean image incl.)",
            t_det / n * 1e3,
            "ms",
            f"{n} views of {len(views[0][0])}+ images, {size}",
        ),
        Figure(NAME, "SIFT test-set detector per view", t_sift / n * 1e3, "ms", f"{n} views"),
        Figure(
            NAME,
            "cutting (geometry, pyramids, warps)",
            rate,
            "patches/s",
            f"bare warpAffine calls {peer:.0f} patches/s",
            peer / rate,
            "value >= 50000",
        ),
    ]


def main(argv: list[str] | None = None) -> None:
    """`python -m bench.patches [STORE] [--quick] [--json OUT]`."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "db",
        nargs="?",
        default=None,
        metavar="STORE",
        help=f"store whose views to cut (default {DEFAULT})",
    )
    bench_main(NAME, run, p, ("db",), argv)


if __name__ == "__main__":
    main()
