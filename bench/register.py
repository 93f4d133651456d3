"""Registration costs against the targets, and the views + register stages per camera.

Prints, in one run, on one core (cv2.setNumThreads(1)):
  - SIFT (RootSIFT) per image at the feature resolution;
  - matching + USAC_MAGSAC per pair with cached features (target <= 25 ms);
  - ECC refinement per pair (target <= 120 ms);
  - a night frame registered on structure images from a prior, against the daylight ECC;
and the wall time of `views` + `register` per camera of 120 images for 1 and 2 workers; then
the recall of dusk, night and fog frames into registered kept views on the demo store (target
>= 0.8 each: a change that loses the rare conditions shows).

Usage: python -m bench.register [ARCHIVE] [--quick]  (default: demo/archive; a 2 x 120-image
bench archive is generated in a temporary folder for the per-camera figure; --quick: a
20-image camera generated for both parts, 4 frames per camera, 1 worker)
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

import cv2
import numpy as np

from bench.core import Figure, bench_main, engine_overhead
from curator.executors.local import make_executor
from curator.stages.registry import run_stage
from curator.store import Store
from curator.store.results import VIEWS_STAGE
from pipeline.register import match_pair, prepare_reference, refine_pair, sift_features
from pipeline.register_robust import register_by_prior, structure_image
from pipeline.synth.archive import SynthConfig, generate_archive

NAME = "register"
DEFAULT = "demo/archive"
STAGES = SynthConfig(images_per_camera=120, seed=1, corrupt_rate=0, kinds=("static", "jitter"))
# One camera of 20 images (the filter stage samples 20 per camera); seed 2 gives it a night
# frame, so the night path is measured too.
QUICK = SynthConfig(cameras=1, images_per_camera=20, seed=2, corrupt_rate=0, kinds=("static",))


def pairs_of(
    archive: str, n_cameras: int = 4, per_camera: int = 12, size=(700, 700), night: bool = False
):
    """Grayscale daylight frames (or, with `night`, a daylight reference followed by the
    night frames) of a few good cameras, resized to the targets' 700x700."""
    with open(os.path.join(archive, "truth.json")) as f:
        truth = json.load(f)
    out = []
    for cam, t in sorted(truth["cameras"].items()):
        if t["kind"] not in ("static", "jitter") or len(out) >= n_cameras:
            continue

        def wanted(im, at_night):
            return (
                ("night" in im["flags"]) == at_night
                and not set(im["flags"]) & {"fog", "rain", "snow", "frozen"}
                and not any(f.startswith("corrupt") for f in im["flags"])
            )

        paths = [p for p, im in sorted(t["images"].items()) if wanted(im, False)]
        if night:
            paths = paths[:1] + [p for p, im in sorted(t["images"].items()) if wanted(im, True)]
        imgs = [
            cv2.resize(
                cv2.imread(os.path.join(archive, cam, p), cv2.IMREAD_GRAYSCALE),
                size,
                interpolation=cv2.INTER_AREA,
            )
            for p in paths
        ][:per_camera]
        out.append(imgs)
    return out


def run(quick: bool = False, archive: str | None = None) -> list[Figure]:
    """Measure on `archive` (default demo/archive; with `quick` and no archive, a tiny one
    generated in a temporary folder, which the stage part uses too); prints the lines and
    returns the figures."""
    with tempfile.TemporaryDirectory() as tmp:
        small = os.path.join(tmp, "archive")
        if quick:
            generate_archive(small, QUICK)
        figs = _pairs(archive or (small if quick else DEFAULT), per_camera=4 if quick else 12)
        if not quick:
            generate_archive(small, STAGES)
        per_camera = (QUICK if quick else STAGES).images_per_camera
        figs += _stages(small, tmp, per_camera, (1,) if quick else (1, 2))
        if not quick:
            figs += condition_recall(DEMO_STORE, os.path.join(archive or DEFAULT, "truth.json"))
        return figs


DEMO_STORE = "demo/store.db"  # `make bench` runs the demo's stages first where it is missing
RARE_CONDITIONS = ("dusk", "night", "fog")  # the light and weather AMOS Patches exist for
MIN_RECALL = 0.8


def condition_recall(db: str, truth_path: str) -> list[Figure]:
    """Recall of the rare conditions into registered kept views on the demo store (`report
    --truth`'s funnel: registered / frames of the kept viewpoint), each with its target: a
    change to the views stage or the archive that loses dusk, night or fog frames shows."""
    from curator.report.conditions import condition_funnel

    if not (os.path.exists(db) and os.path.exists(truth_path)):
        print(f"condition recall: no demo store at {db} (make demo); skipped")
        return []
    with open(truth_path) as f:
        rows = condition_funnel(Store(db), json.load(f))
    figs = []
    for c in RARE_CONDITIONS:
        r = rows[c]
        n = r["frames"] - r["no_view"] - r["other_viewpoint"]
        print(
            f"recall into registered kept views, {c}: {r['recall'] or 0:.3f} "
            f"({r['registered']} of {n})"
        )
        figs.append(
            Figure(
                NAME,
                f"recall into registered kept views, {c}",
                r["recall"] or 0.0,
                "",
                f"{r['registered']} of {n} {c} frames of the kept viewpoints (demo)",
                target=f"value >= {MIN_RECALL}",
            )
        )
    return figs


def _pairs(archive: str, per_camera: int) -> list[Figure]:
    cv2.setNumThreads(1)
    cams = [c for c in pairs_of(archive, per_camera=per_camera) if len(c) >= 2]
    if not cams:
        raise SystemExit(f"{archive}: no static or jitter camera with two daylight frames")
    h, w = cams[0][0].shape
    t0 = time.perf_counter()
    feats = [[sift_features(g) for g in imgs] for imgs in cams]
    n_img = sum(len(f) for f in feats)
    t_sift = (time.perf_counter() - t0) / n_img
    t0, matches = time.perf_counter(), []
    for f in feats:
        matches.append([match_pair(f[0], f[i]) for i in range(1, len(f))])
    t_match = (time.perf_counter() - t0) / sum(map(len, matches))
    t0, n_ecc = time.perf_counter(), 0
    for imgs, m in zip(cams, matches):
        target = prepare_reference(imgs[0])  # once per view, as the register stage does
        for i in range(1, len(imgs)):
            refine_pair(target, imgs[i], m[i - 1].H)
            n_ecc += 1
    t_ecc = (time.perf_counter() - t0) / n_ecc
    inl = np.median([x.inliers for m in matches for x in m])
    # the night path: a frame SIFT cannot match, registered on structure images from a prior
    t0, n_night, n_ok = time.perf_counter(), 0, 0
    for imgs in pairs_of(archive, per_camera=per_camera, night=True):
        ref_s = structure_image(imgs[0])  # once per view, as the stages do
        for g in imgs[1:]:
            n_ok += register_by_prior(ref_s, g, [np.eye(3)]).ok
            n_night += 1
    t_night = (time.perf_counter() - t0) / max(n_night, 1)
    print(f"frames: {w}x{h} from {len(cams)} cameras of {archive}; one core")
    print(f"SIFT per image                 {t_sift * 1e3:7.1f} ms  ({n_img} images)")
    print(
        f"matching + MAGSAC per pair     {t_match * 1e3:7.1f} ms  (target <= 25; "
        f"{t_match / 0.025:.2f}x of it; median {inl:.0f} inliers)"
    )
    print(
        f"ECC refinement per pair        {t_ecc * 1e3:7.1f} ms  (target <= 120; "
        f"{t_ecc / 0.120:.2f}x of it; reference prepared once per view)"
    )
    figs = [
        Figure(NAME, "SIFT per image", t_sift * 1e3, "ms", f"{w}x{h}, {n_img} images"),
        Figure(
            NAME,
            "matching + MAGSAC per pair",
            t_match * 1e3,
            "ms",
            f"limit 25 ms; median {inl:.0f} inliers",
            t_match / 0.025,
            "value <= 25",
        ),
        Figure(
            NAME,
            "ECC refinement per pair",
            t_ecc * 1e3,
            "ms",
            "limit 120 ms",
            t_ecc / 0.120,
            "value <= 120",
        ),
    ]
    if n_night:
        print(
            f"night frame, structure ECC     {t_night * 1e3:7.1f} ms  ({t_night / t_ecc:.2f}x "
            f"the daylight ECC per pair; {n_ok} of {n_night} night frames accepted)"
        )
        figs.append(
            Figure(
                NAME,
                "night frame, structure ECC",
                t_night * 1e3,
                "ms",
                f"daylight ECC {t_ecc * 1e3:.1f} ms; {n_ok} of {n_night} accepted",
                t_night / t_ecc,
            )
        )
    else:
        print("night frame, structure ECC     not measured: no night frames in these cameras")
    return figs


def _stages(arch: str, tmp: str, per_camera: int, worker_counts) -> list[Figure]:
    base = Store(os.path.join(tmp, "base.db"))
    run_stage(base, "ingest", archive=arch)
    run_stage(base, "filter")
    run_stage(base, "cluster")
    n_cams = len(base.clustered_cameras())
    if not n_cams:
        raise SystemExit(f"{arch}: no camera passed the filter and cluster stages")
    figs, one = [], None
    for workers in worker_counts:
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
        print(
            f"views + register, {workers} worker(s): {total / n_cams:6.1f} s per camera "
            f"of {per_camera} images ({n_cams} cameras: views {t_views:.1f} s, register "
            f"{total - t_views:.1f} s, {n_views} views registered)"
        )
        figs.append(
            Figure(
                NAME,
                f"views + register, {workers} worker(s)",
                total / n_cams,
                "s/camera",
                f"1 worker {one:.1f} s" if one else f"{per_camera} images per camera",
                total / n_cams / one if one else None,
            )
        )
        one = one or total / n_cams
    if len(worker_counts) > 1:
        figs += engine_overhead(
            base, "views", "cameras", lambda st: len(st.stage_summaries(VIEWS_STAGE)), tmp, NAME
        )
    return figs


def main(argv: list[str] | None = None) -> None:
    """`python -m bench.register [ARCHIVE] [--quick] [--json OUT]`."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "archive", nargs="?", default=None, help=f"archive of the pair figures (default {DEFAULT})"
    )
    bench_main(NAME, run, p, ("archive",), argv)


if __name__ == "__main__":
    main()
