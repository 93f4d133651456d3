"""Patch-centre selection on a registered view (thesis: "Sampling of Feature Points",
"Deterministic Selection of Feature Points", "AMOS Patches Test Set").

All points are (x, y, s) in reference-image pixels; s is the patch scale (the 96-px patch
covers 1.333 s pixels).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.config import setting


@dataclass(frozen=True)
class HessianConfig:
    """The deterministic multiscale Hessian detector (2020 default)."""

    base_scale: float = setting(30.0, lo=1, about="bs: patch scale s = bs * sigma")
    sigma_step: float = setting(1.8, lo=1.01, about="sigma = 1.8^k")
    k_range: tuple[int, int] = setting(
        (0, 4), about="k in [0, 4): s from 30 to 175 (thesis; public code: (0, 5))"
    )
    threshold: float = setting(
        0.00016, lo=0, about="keep maxima >= this, doubled while too many remain"
    )
    max_points: int = setting(2000, lo=1, about="per view at most")
    representative: str = setting(
        "mean", choices=("mean", "median", "random"), about="image the detector runs on"
    )


RESPONSES = ("uniform", "hessian", "sqrt_hessian", "nms_sqrt_hessian")


@dataclass(frozen=True)
class SamplingConfig:
    """Probability-map sampling (2019 variants)."""

    response: str = setting("sqrt_hessian", choices=RESPONSES, about="the sampling density")
    representative: str = setting(
        "mean",
        choices=("random", "mean", "median"),
        about="thesis best: sqrt Hessian on the mean image",
    )
    min_scale: float = setting(16.0, about="scales log-uniform in [16, min(h, w) / 4 - 10]")
    base_scale: float = setting(30.0, about="response level for a scale s: sigma = s / base_scale")


def representative_image(grays: list[np.ndarray], how: str, rng: np.random.Generator) -> np.ndarray:
    """The view's representative as float32 in [0, 1]: mean, median or one random image."""
    stack = np.stack([g.astype(np.float32) / 255.0 for g in grays])
    if how == "mean":
        return stack.mean(axis=0)
    if how == "median":
        return np.median(stack, axis=0)
    if how == "random":
        return stack[int(rng.integers(len(stack)))]
    raise ValueError(f"representative must be mean, median or random, not {how!r}")


def hessian_response(img: np.ndarray, sigma: float) -> np.ndarray:
    """|Dxx Dyy - Dxy^2| * sigma^4 of the image blurred at `sigma` (saddles count too)."""
    k = int(6 * sigma) | 1
    b = cv2.GaussianBlur(img, (k, k), sigma)
    dxx = cv2.Sobel(b, cv2.CV_32F, 2, 0, ksize=3) / 4.0
    dyy = cv2.Sobel(b, cv2.CV_32F, 0, 2, ksize=3) / 4.0
    dxy = cv2.Sobel(b, cv2.CV_32F, 1, 1, ksize=3) / 4.0
    return np.abs(dxx * dyy - dxy * dxy) * sigma**4


def hessian_points(
    img: np.ndarray, mask: np.ndarray | None = None, cfg: HessianConfig = HessianConfig()
) -> np.ndarray:
    """Deterministic multiscale Hessian maxima, (n, 3) rows (x, y, s), strongest first.

    The mask is applied before non-maximum suppression (the public code applied it after,
    so a masked-out maximum could suppress a valid neighbour).
    """
    cands = []
    for k in range(*cfg.k_range):
        sigma = cfg.sigma_step**k
        r = hessian_response(img, sigma)
        if mask is not None:
            r[mask == 0] = 0
        radius = int(round(sigma * cfg.base_scale))
        peak = r >= cv2.dilate(r, np.ones((2 * radius + 1, 2 * radius + 1), np.uint8))
        ys, xs = np.nonzero(peak & (r > 0))
        cands.append(np.stack([xs, ys, np.full(len(xs), sigma * cfg.base_scale), r[ys, xs]], 1))
    pts = np.concatenate(cands) if cands else np.zeros((0, 4))
    thr = cfg.threshold
    keep = pts[:, 3] >= thr
    while keep.sum() > cfg.max_points:
        thr *= 2
        keep = pts[:, 3] >= thr
    pts = pts[keep]
    return pts[np.argsort(-pts[:, 3], kind="stable"), :3].astype(np.float32)


def sample_points(
    grays: list[np.ndarray],
    mask: np.ndarray | None,
    n: int,
    rng: np.random.Generator,
    cfg: SamplingConfig = SamplingConfig(),
) -> np.ndarray:
    """n centres drawn with probability proportional to response x mask, scales log-uniform."""
    img = representative_image(grays, cfg.representative, rng)
    h, w = img.shape
    smax = max(cfg.min_scale + 1, min(h, w) / 4 - 10)
    scales = np.exp(rng.uniform(np.log(cfg.min_scale), np.log(smax), n))
    out, maps = [], {}
    for s in scales:
        level = round(float(np.log(s / cfg.base_scale) / np.log(1.8)), 0)
        if level not in maps:
            sigma = max(0.5, 1.8**level)
            if cfg.response == "uniform":
                r = np.ones_like(img)
            else:
                r = hessian_response(img, sigma)
                if cfg.response != "hessian":
                    r = np.sqrt(r)
                if cfg.response == "nms_sqrt_hessian":
                    rad = max(1, int(sigma * 3))
                    r = np.where(r >= cv2.dilate(r, np.ones((2 * rad + 1,) * 2, np.uint8)), r, 0)
            if mask is not None:
                r = r * (mask > 0)
            total = r.sum()
            maps[level] = (r.ravel() / total) if total > 0 else None
        p = maps[level]
        if p is None:
            continue
        idx = int(rng.choice(p.size, p=p))
        out.append((idx % w, idx // w, s))
    return np.array(out, np.float32).reshape(-1, 3)


def sift_points(
    img: np.ndarray,
    mask: np.ndarray | None = None,
    scale_factor: float = 1.5,
    max_points: int = 2000,
) -> tuple[np.ndarray, np.ndarray]:
    """SIFT keypoints of the representative (test set): ((n, 3) x, y, s; angles in degrees).

    OpenCV gives angles in degrees; the public code passed radians where degrees were expected.
    """
    u8 = np.clip(img * 255 if img.dtype != np.uint8 else img, 0, 255).astype(np.uint8)
    kps = cv2.SIFT_create(nfeatures=max_points).detect(u8, mask)
    pts = np.array(
        [(k.pt[0], k.pt[1], max(16.0, k.size * scale_factor)) for k in kps], np.float32
    ).reshape(-1, 3)
    return pts, np.array([k.angle for k in kps], np.float32)
