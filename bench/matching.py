"""The matching evaluation's cost: one model beside SIFT and RootSIFT on every demo source
(scikit-image's photographs and the demo archive's conditions), as
`python -m trainer evaluate --model RUN --matching real --matching demo/archive` runs it.

Usage: python -m bench.matching [--model RUN] [--archive demo/archive] [--quick]
(default model: the newest run under demo/runs with a model.pt, else an untrained HardNet —
the cost does not depend on the weights; --quick: two generated pairs, 200 keypoints).
Target: the whole evaluation within 3 minutes on 2 cores (issue 30).
"""

from __future__ import annotations

import argparse
import glob
import os
import time

import cv2
import numpy as np

from bench.core import Figure, bench_main, stderr
from trainer.describe import at_keypoints, network_describer, rootsift_features, sift_features
from trainer.matching import Pair, evaluate_pairs
from trainer.models import build_model
from trainer.pairs import source_pairs

NAME = "matching"
LIMIT_S = 180.0


def _model(path: str | None):
    from trainer.cli import load_run_model

    if not path:
        runs = sorted(glob.glob("demo/runs/*/model.pt"), key=os.path.getmtime)
        path = os.path.dirname(runs[-1]) if runs else None
    if path:
        return os.path.basename(path), load_run_model(path)
    return "untrained HardNet", build_model("HardNet").eval()


def _quick_pairs() -> list[Pair]:
    import skimage.data

    a = skimage.data.camera()[:240, :320]
    H = np.array([[1, 0.02, 3.0], [0, 1, -2.0], [0, 0, 1]])
    b = cv2.warpPerspective(a, H, (320, 240))
    return [Pair("camera/1", "view", a, b, H), Pair("camera/2", "illum", a, b // 2 + 20, H)]


def run(quick: bool, model: str | None, archive: str) -> list[Figure]:
    name, net = _model(None if quick else model)
    describers = {
        "SIFT": sift_features,
        "RootSIFT": rootsift_features,
        "model": at_keypoints(network_describer(net)),
    }
    sources = [("quick", _quick_pairs())] if quick else [source_pairs("real")]
    if not quick:
        if os.path.isfile(os.path.join(archive, "truth.json")):
            sources.append(source_pairs(archive))
        else:
            stderr(f"matching: no archive at {archive} (make demo): the photographs only")
    figures, total, n_pairs = [], 0.0, 0
    for source, pairs in sources:
        t0 = time.perf_counter()
        evaluate_pairs(describers, pairs, max_keypoints=200 if quick else 2000)
        dt = time.perf_counter() - t0
        total, n_pairs = total + dt, n_pairs + len(pairs)
        stderr(f"matching: {source}: {len(pairs)} pairs in {dt:.1f} s")
        if pairs:
            figures.append(
                Figure(NAME, f"matching evaluation per pair ({source})", dt / len(pairs), "s")
            )
    figures.append(
        Figure(
            NAME,
            "matching evaluation, every demo source",
            total,
            "s",
            against=f"{name} + SIFT + RootSIFT on {n_pairs} pairs; limit {LIMIT_S:.0f} s",
            ratio=total / LIMIT_S,
            target="ratio <= 1",
        )
    )
    return figures


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m bench.matching", description=__doc__)
    p.add_argument("--model", help="run directory or TorchScript file")
    p.add_argument("--archive", default="demo/archive", help="the synthetic archive")
    bench_main(NAME, run, p, ("model", "archive"), argv)


if __name__ == "__main__":
    main()
