"""Registration costs against the targets, and the views + register stages per camera.

Prints, in one run, on one core (cv2.setNumThreads(1)):
  - SIFT (RootSIFT) per image at the feature resolution;
  - matching + USAC_MAGSAC per pair with cached features (target <= 25 ms);
  - ECC refinement per pair (target <= 120 ms);
and the wall time of `views` + `register` per camera of 120 images for 1 and 2 workers.

Usage: python bench/register.py [ARCHIVE]  (default: demo/archive; a 2 x 120-image bench
archive is generated in a temporary folder for the per-camera figure)
"""
from __future__ import annotations

import json
import os
import sys
import tempfile
import time

import cv2
import numpy as np

from curator.executor import make_executor
from curator.stages.registry import run_stage
from curator.store import Store
from pipeline.register import match_pair, prepare_reference, refine_pair, sift_features
from pipeline.register_robust import register_by_prior, structure_image
from pipeline.synth import SynthConfig, generate_archive


def pairs_of(archive: str, n_cameras: int = 4, per_camera: int = 12, size=(700, 700),
             night: bool = False):
    """Grayscale daylight frames (or, with `night`, a daylight reference followed by the
    night frames) of a few good cameras, resized to the targets' 700x700."""
    truth = json.load(open(os.path.join(archive, "truth.json")))
    out = []
    for cam, t in sorted(truth["cameras"].items()):
        if t["kind"] not in ("static", "jitter") or len(out) >= n_cameras:
            continue
        def wanted(im, at_night):
            return ("night" in im["flags"]) == at_night and not set(im["flags"]) & {
                "fog", "rain", "snow", "frozen"} and not any(f.startswith("corrupt")
                                                             for f in im["flags"])
        paths = [p for p, im in sorted(t["images"].items()) if wanted(im, False)]
        if night:
            paths = paths[:1] + [p for p, im in sorted(t["images"].items()) if wanted(im, True)]
        imgs = [cv2.resize(cv2.imread(os.path.join(archive, cam, p), cv2.IMREAD_GRAYSCALE),
                           size, interpolation=cv2.INTER_AREA) for p in paths][:per_camera]
        out.append(imgs)
    return out


def main(archive: str) -> None:
    cv2.setNumThreads(1)
    cams = pairs_of(archive)
    h, w = cams[0][0].shape
    t0 = time.perf_counter()
    feats = [[sift_features(g) for g in imgs] for imgs in cams]
    n_img = sum(len(f) for f in feats)
    t_sift = (time.perf_counter() - t0) / n_img
    t0, matches = time.perf_counter(), []
    for f in feats:
        matches += [(f[0], f[i], match_pair(f[0], f[i])) for i in range(1, len(f))]
    t_match = (time.perf_counter() - t0) / len(matches)
    t0, n_ecc = time.perf_counter(), 0
    for imgs, f, k in zip(cams, feats, range(len(cams))):
        target = prepare_reference(imgs[0])  # once per view, as the register stage does
        for i in range(1, len(imgs)):
            refine_pair(target, imgs[i], matches[k * (len(imgs) - 1) + i - 1][2].H)
            n_ecc += 1
    t_ecc = (time.perf_counter() - t0) / n_ecc
    inl = np.median([m.inliers for _, _, m in matches])
    # the night path: a frame SIFT cannot match, registered on structure images from a prior
    t0, n_night, n_ok = time.perf_counter(), 0, 0
    for imgs in pairs_of(archive, night=True):
        ref_s = structure_image(imgs[0])  # once per view, as the stages do
        for g in imgs[1:]:
            n_ok += register_by_prior(ref_s, g, [np.eye(3)]).ok
            n_night += 1
    t_night = (time.perf_counter() - t0) / max(n_night, 1)
    print(f"frames: {w}x{h} from {len(cams)} cameras of {archive}; one core")
    print(f"SIFT per image                 {t_sift * 1e3:7.1f} ms  ({n_img} images)")
    print(f"matching + MAGSAC per pair     {t_match * 1e3:7.1f} ms  (target <= 25; "
          f"{t_match / 0.025:.2f}x of it; median {inl:.0f} inliers)")
    print(f"ECC refinement per pair        {t_ecc * 1e3:7.1f} ms  (target <= 120; "
          f"{t_ecc / 0.120:.2f}x of it; reference prepared once per view)")
    print(f"night frame, structure ECC     {t_night * 1e3:7.1f} ms  ({t_night / t_ecc:.2f}x "
          f"the daylight ECC per pair; {n_ok} of {n_night} night frames accepted)")

    with tempfile.TemporaryDirectory() as tmp:
        arch = os.path.join(tmp, "archive")
        generate_archive(arch, SynthConfig(images_per_camera=120, seed=1, corrupt_rate=0,
                                           kinds=("static", "jitter")))
        base = Store(os.path.join(tmp, "base.db"))
        run_stage(base, "ingest", archive=arch)
        run_stage(base, "filter")
        run_stage(base, "cluster")
        n_cams = len(base.clustered_cameras())
        for workers in (1, 2):
            path = os.path.join(tmp, f"w{workers}.db")
            base.backup(path)
            store = Store(path)
            t0 = time.perf_counter()
            with make_executor(workers) as ex:
                run_stage(store, "views", executor=ex)
                t_views = time.perf_counter() - t0
                run_stage(store, "register", executor=ex)
            total = time.perf_counter() - t0
            n_views = len(store.views(status="auto"))
            print(f"views + register, {workers} worker(s): {total / n_cams:6.1f} s per camera "
                  f"of 120 images ({n_cams} cameras: views {t_views:.1f} s, register "
                  f"{total - t_views:.1f} s, {n_views} views registered)")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "demo/archive")
