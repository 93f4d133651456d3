"""The sky detector against a synthetic archive's true per-image sky fractions (part of
`amos-curator report --truth`)."""

from __future__ import annotations

import numpy as np

from curator.store import Store
from pipeline.filters import FilterConfig


def sky_report(store: Store, truth: dict) -> dict:
    """The sky detector (f1) against the truth's sky fraction of every sampled image: the
    absolute error (target: median <= 0.05) per camera kind, and the cameras whose thesis
    rule (>= min_passed of the sample pass) would decide otherwise with the true fractions
    (target: none)."""
    th = (store.verdict_config() or FilterConfig()).thresholds
    limit, need = th.max_sky_frac, th.min_passed
    errors, by_kind, flipped = [], {}, []
    for cam, t in sorted(truth["cameras"].items()):
        rows = [
            r
            for r in store.sampled_images(cam)
            if r.sky_frac is not None
            and t["images"].get(r.image.path, {}).get("sky_frac") is not None
        ]
        if not rows:
            continue
        passed = passed_true = 0
        for r in rows:
            true = t["images"][r.image.path]["sky_frac"]
            err = abs(r.sky_frac - true)
            errors.append(err)
            by_kind.setdefault(t["kind"], []).append(err)
            others = [f for f in r.fails if f != "sky"]
            passed += bool(r.passed)
            passed_true += not others and true < limit
        if (passed >= need) != (passed_true >= need):
            flipped.append(
                {
                    "camera": cam,
                    "kind": t["kind"],
                    "passing": passed,
                    "passing_with_true_sky": passed_true,
                }
            )
    med = lambda v: float(np.median(v)) if v else None  # noqa: E731
    return {
        "images": len(errors),
        "median_abs_error": med(errors),
        "p95_abs_error": float(np.percentile(errors, 95)) if errors else None,
        "by_kind": {
            k: {"images": len(v), "median_abs_error": med(v), "max": max(v)}
            for k, v in sorted(by_kind.items())
        },
        "flipped": flipped,
    }


def format_sky_report(rep: dict) -> str:
    """The sky report as text."""
    if not rep["images"]:
        return "sky fraction vs truth: no sampled image with a true sky fraction"
    lines = [
        f"sky fraction vs truth over {rep['images']} sampled images: median abs error "
        f"{rep['median_abs_error']:.3f} (target <= 0.05), p95 {rep['p95_abs_error']:.3f};"
        f" camera decisions flipped by it: "
        + (
            ", ".join(
                f"{f['camera']} ({f['kind']}: {f['passing']} pass, "
                f"{f['passing_with_true_sky']} with the true sky)"
                for f in rep["flipped"]
            )
            or "none"
        )
    ]
    lines += [
        f"  {k:<10} {v['images']:>4} images  median {v['median_abs_error']:.3f}  max {v['max']:.3f}"
        for k, v in rep["by_kind"].items()
    ]
    return "\n".join(lines)
