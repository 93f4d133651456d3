"""Registration that does not depend on daylight features (night, dusk, fog).

SIFT matching of a night frame against a daylight reference fails (lit windows turn dark
structure into bright blobs, the rest drowns in noise), and ECC on intensities does not
converge: their signed contrast is inverted. What both images share is *where the edges are*.
So both are turned into structure images — median-filtered (sensor noise), smoothed, gradient
magnitude normalised by its local mean (so a frame 10x darker has the same edges) — and ECC
aligns those, from a prior: the cameras are static, so identity or the homography of a
time-near member of the view. Measured on the demo archive: correct night alignments reach a
structure correlation of 0.38 and more within 0.6 px of the truth; wrong ones (other
viewpoints of a switching camera, diverged runs) stay below 0.13 and move tens of pixels from
the prior. A variant without the median filter let one other viewpoint converge at 0.94,
104 px away, so the acceptance is a correlation floor *and* a small movement from the prior.

Edges are not all that day and night share, though: relief lit by the sun and by street lamps
shades differently, and those differences drag the alignment. On the relief renderer a lamp-lit
night frame aligned to a noon reference lands 1–6 px off (the correlation surface is flat over
several pixels: the truth scores within 0.015 of the optimum), while against a registered dusk
frame — lamps already on, sun low — it lands within 0.55 px, and dusk against noon within
0.4 px. So `register_by_bridges` climbs a ladder: a frame is aligned to the already registered
members whose structure is most like its own at the prior, and the result is composed with
that member's homography.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.config import setting
from pipeline.register import (
    Refinement,
    corner_displacement,
    judge,
    resize_by,
    scale_homography,
)


@dataclass(frozen=True)
class RobustConfig:
    """Settings of the illumination-robust registration (structure-image ECC from a prior)."""

    enabled: bool = setting(True, about="try it for frames the daylight path refuses")
    min_rho: float = setting(
        0.35,
        lo=0,
        hi=1,
        about=(
            "accept with a structure correlation of at least this (wrong "
            "alignments measured below 0.16)"
        ),
    )
    max_move_px: float = setting(
        8.0,
        lo=0,
        about=(
            "and corners moving at most this far from the prior (another "
            "viewpoint is tens of pixels away)"
        ),
    )
    smooth_sigma: float = setting(1.5, lo=0.3, hi=8, about="Gaussian before the gradient")
    iterations: int = setting(50, lo=1, about="ECC iterations per level at most")
    det_range: tuple[float, float] = setting((0.8, 1.25), about="a sane scale change")
    min_overlap: float = setting(0.8, lo=0, hi=1, about="share of the reference inside the image")


# Pyramids tried in turn: a dark frame's coarse level sometimes diverges where a finer start
# (or a coarser one) converges.
_PYRAMIDS = ((0.25, 0.5, 1.0), (0.5, 1.0), (0.125, 0.25, 0.5, 1.0))


def structure_image(
    gray: np.ndarray, cfg: RobustConfig = RobustConfig(), exclude: np.ndarray | None = None
) -> np.ndarray:
    """Edges without their polarity or brightness: gradient magnitude of the denoised image,
    divided by its local mean (float32, same size). `exclude` (non-zero: a burnt-in overlay)
    is set to the image's mean, so it adds nothing to a correlation at any alignment (a
    hole of zeros would still correlate with itself at H = I)."""
    f = cv2.medianBlur(gray, 5).astype(np.float32)
    f = cv2.GaussianBlur(f, (0, 0), cfg.smooth_sigma)
    gx, gy = cv2.Sobel(f, cv2.CV_32F, 1, 0), cv2.Sobel(f, cv2.CV_32F, 0, 1)
    # numpy, not cv2.magnitude: OpenCV's SIMD path rounds differently when its output
    # buffer happens to be 64-byte aligned, so runs would differ in the 7th digit
    m = gx * gx
    m += gy * gy
    np.sqrt(m, out=m)  # the same roundings as np.sqrt(gx * gx + gy * gy), fewer temporaries
    # the median term keeps flat dark areas (night sky) from turning noise into edges
    s = m / (cv2.blur(m, (41, 41)) + 0.2 * float(np.median(m)) + 0.1)
    if exclude is not None and exclude.shape == s.shape and exclude.any():
        # grown by the smoothing's and the box filter's reach: the overlay's edges spread
        near = cv2.dilate(exclude.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
        s[near] = float(s[~near].mean()) if (~near).any() else 0.0
    return s


def _ecc(ref_s: np.ndarray, img_s: np.ndarray, H0: np.ndarray, scales, cfg, finest=1.0):
    # no mask: on structure images the sky is flat anyway, and a view mask's holes made a
    # demo night pair diverge (41 px off) that converges without it
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, cfg.iterations, 1e-5)
    H, rho = H0 / H0[2, 2], None
    for s in [s for s in scales if s <= finest] or [min(scales)]:
        W = scale_homography(H, s).astype(np.float32)
        rho, W = cv2.findTransformECC(
            resize_by(ref_s, s), resize_by(img_s, s), W, cv2.MOTION_HOMOGRAPHY, crit, None, 3
        )
        H = scale_homography(W.astype(float), 1 / s)
        H /= H[2, 2]
    return float(rho), H


def register_by_prior(
    ref_s: np.ndarray,
    img: np.ndarray,
    priors: list[np.ndarray],
    cfg: RobustConfig = RobustConfig(),
    img_s: np.ndarray | None = None,
    finest: float = 1.0,
) -> Refinement:
    """Align `img` (full-resolution grayscale) to a reference given as its structure image
    `ref_s`, starting from each prior homography in turn (reference -> image); the first
    accepted alignment wins, else the refusal of the best-correlated try. `img_s`: the
    image's structure image when already computed; `finest`: the finest pyramid level
    (a share of full resolution: 0.5 for a membership decision, 4x cheaper than 1.0)."""
    img_s = structure_image(img, cfg) if img_s is None else img_s
    size = (ref_s.shape[1], ref_s.shape[0])
    best = Refinement(False, None, None, None, "structure ECC did not converge")
    tried = []
    for H0 in priors:
        H0 = H0 / H0[2, 2]
        if any(corner_displacement(H0, T, size) < 1.0 for T in tried):
            continue  # a static camera's priors are often the same start: try it once
        tried.append(H0)
        for scales in _PYRAMIDS:  # the next pyramid when one fails or diverges
            try:
                rho, H = _ecc(ref_s, img_s, H0, scales, cfg, finest)
            except cv2.error:
                continue
            result = judge(
                H,
                rho,
                H0,
                size,
                img.shape,
                min_rho=cfg.min_rho,
                max_move=cfg.max_move_px,
                det_range=cfg.det_range,
                min_overlap=cfg.min_overlap,
                what="structure correlation",
                start="the prior",
            )
            if result.ok:
                return result
            if best.rho is None or rho > best.rho:
                best = result
    return best


def structure_similarity(
    a_s: np.ndarray, b_s: np.ndarray, H: np.ndarray, scale: float = 0.25
) -> float:
    """Correlation of structure image `a_s` with `b_s` seen through H (a's pixels -> b's),
    on a `scale` copy: how alike two frames' edges are where the prior puts them."""
    a = resize_by(a_s, scale)
    Hs = scale_homography(H, scale)
    b = cv2.warpPerspective(
        resize_by(b_s, scale),
        Hs,
        (a.shape[1], a.shape[0]),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
    )
    x, y = a - a.mean(), b - b.mean()
    den = float(np.sqrt((x * x).sum() * (y * y).sum()))
    return float((x * y).sum() / den) if den > 0 else 0.0


@dataclass
class Bridge:
    """A registered member a frame may be aligned through: its structure image, its
    homography from the reference, and how it was registered (for the row's reason)."""

    structure: np.ndarray
    H: np.ndarray
    label: str


def register_by_bridges(
    img: np.ndarray,
    H0: np.ndarray,
    bridges: list[Bridge],
    ref_size: tuple[int, int],
    cfg: RobustConfig = RobustConfig(),
    tries: int = 2,
    img_s: np.ndarray | None = None,
    finest: float = 1.0,
) -> tuple[Refinement, Bridge | None]:
    """Align `img` to the view's reference through the `tries` registered members whose
    edges are most like its own at the prior `H0` (reference -> image): structure ECC
    against each (from H0 composed with the inverse of its homography), the accepted result
    of highest correlation composed back to the reference (each also tried from the bridge's
    own position, which a static camera's frames share). Returns the refinement (its H
    reference -> image, shift_px from H0) and the bridge used (None when refused). `img_s`:
    the image's structure image when already computed; `finest`: as for
    `register_by_prior`."""
    img_s = structure_image(img, cfg) if img_s is None else img_s
    H0 = H0 / H0[2, 2]
    prior = [H0 @ np.linalg.inv(b.H) for b in bridges]
    sims = [structure_similarity(b.structure, img_s, P) for b, P in zip(bridges, prior)]
    best, used, refused = None, None, None
    for i in np.argsort(sims)[::-1][:tries]:
        # from the prior, else from where the bridge is (a static camera's frames are)
        r = register_by_prior(
            bridges[i].structure, img, [prior[i], np.eye(3)], cfg, img_s=img_s, finest=finest
        )
        if r.ok and (best is None or r.rho > best.rho):
            best, used = r, bridges[i]
        elif not r.ok and (refused is None or (r.rho or -1) > (refused.rho or -1)):
            refused = r
    if best is None:
        return refused, None
    H = best.H @ used.H
    H = H / H[2, 2]
    return Refinement(True, H, best.rho, corner_displacement(H, H0, ref_size), ""), used
