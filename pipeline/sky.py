"""A classical sky detector that needs no network weights.

How it works: on a small copy of the grayscale frame, sky candidates are pixels that are
bright (above `min_luma`), smooth (gradient magnitude below `max_gradient`) and free of
pixel-scale texture (the mean gradient of the same area at `texture_long_side`, below
`max_texture`); a morphological closing bridges soft cloud edges; the sky is the union of
candidate regions that touch the top border of the frame, grown by `grow_cells` into bright
neighbours (the stencils miss the cells along the skyline). The result is the fraction of the
frame covered by sky and the mask.

Why two scales: at 100 px a bright paved walkway, a light concrete plaza seen from above or a
sunlit facade is as smooth as an overcast sky (the detector once called 76 % of an overhead
view "sky"); at 400 px their aggregate, joints and plaster still show, while a sky has only
sensor noise (measured: real sky in scikit-image's `camera` 0.4, synthetic sky 0.7-1.5, light
concrete 3.5-4.6, the bundled gravel and grass photographs at a sixth of their contrast 3.2).

Where it fails (documented, and why a per-view vote over many frames is used later):
- night and late dusk: the sky is dark, so it is not found (such frames fail the darkness
  filter anyway);
- fog and haze: the whole frame is smooth and bright, so most of it counts as sky (a foggy
  frame is indeed "empty" for descriptor training);
- truly untextured bright surfaces that reach the top border (fresh snow, white walls in
  haze, frames smaller than `texture_long_side`, whose texture is not resolved) count as sky;
- strongly textured cloud edges may split the sky, so some clouds are missed.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.config import setting
from pipeline.imageio import shrink


@dataclass(frozen=True)
class SkyConfig:
    """Parameters of the per-frame sky rule."""

    long_side: int = setting(100, lo=16, hi=1024, about="the detector runs on a copy this long")
    min_luma: float = setting(95.0, lo=0, hi=255, about="sky is brighter than this (0..255)")
    max_gradient: float = setting(
        9.0, lo=0, hi=255, about="and smoother than this (gray levels per pixel at long_side)"
    )
    close_px: int = setting(3, lo=0, hi=15, about="closing kernel that bridges cloud edges")
    texture_long_side: int = setting(
        400, lo=32, hi=4096, about="pixel-scale texture is measured on a copy this large"
    )
    max_texture: float = setting(
        2.5,
        lo=0,
        hi=255,
        about=(
            "and sky has less of it (mean gradient, gray levels per pixel "
            "at texture_long_side, 3x3 cells)"
        ),
    )
    grow_cells: int = setting(
        2, lo=0, hi=10, about="the found sky grows back this many cells into bright ones"
    )


def sky_mask(gray: np.ndarray, cfg: SkyConfig = SkyConfig()) -> np.ndarray:
    """Boolean sky mask of `gray` (uint8, any size) at the detector's small resolution."""
    return sky_masks(gray, cfg)[0]


def sky_masks(gray: np.ndarray, cfg: SkyConfig = SkyConfig()) -> tuple[np.ndarray, np.ndarray]:
    """(sky, calm) at the detector's small resolution: `sky` as `sky_mask`; `calm`, the same
    rule without the texture cue, is where motion is no dynamic content (clouds drifting:
    their textured edges are not sky for f1, but their movement is no traffic for f2)."""
    fine = shrink(gray, cfg.texture_long_side)
    small = cv2.GaussianBlur(shrink(fine, cfg.long_side), (3, 3), 0)
    size = (small.shape[1], small.shape[0])
    smooth = (small > cfg.min_luma) & (_gradient(small) < cfg.max_gradient)
    texture = cv2.resize(_gradient(fine), size, interpolation=cv2.INTER_AREA)
    plain = cv2.blur(texture, (3, 3)) < cfg.max_texture
    bright = (small > cfg.min_luma).astype(np.uint8)
    return _top_regions(smooth & plain, bright, cfg), _top_regions(smooth, bright, cfg)


def _top_regions(cand: np.ndarray, bright: np.ndarray, cfg: SkyConfig) -> np.ndarray:
    """The candidate regions touching the top border, after a closing, grown back into
    bright cells."""
    cand = cand.astype(np.uint8)
    if cfg.close_px > 1:
        cand = cv2.morphologyEx(
            cand, cv2.MORPH_CLOSE, np.ones((cfg.close_px, cfg.close_px), np.uint8)
        )
    n, labels = cv2.connectedComponents(cand, connectivity=4)
    if n <= 1:
        return np.zeros(cand.shape, bool)
    top = np.unique(labels[0][cand[0] > 0])
    sky = np.isin(labels, top[top > 0]).astype(np.uint8)
    # The gradient stencils and the blur miss the cells along the skyline (the detector
    # found 0.045 less sky than the truth per frame, median): grow back into bright cells.
    for _ in range(cfg.grow_cells):
        sky = cv2.dilate(sky, np.ones((3, 3), np.uint8)) & bright
    return sky.astype(bool)


def _gradient(img: np.ndarray) -> np.ndarray:
    """|d/dx| + |d/dy| in gray levels per pixel (Sobel's gain is 4 per axis)."""
    gx = cv2.Sobel(img, cv2.CV_16S, 1, 0, ksize=3)
    gy = cv2.Sobel(img, cv2.CV_16S, 0, 1, ksize=3)
    return (np.abs(gx) + np.abs(gy)).astype(np.float32) / 8.0


def sky_fraction(gray: np.ndarray, cfg: SkyConfig = SkyConfig()) -> tuple[float, np.ndarray]:
    """(share of the frame that is sky, the mask) for one grayscale frame."""
    mask = sky_mask(gray, cfg)
    return float(mask.mean()), mask
