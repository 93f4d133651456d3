"""A classical sky detector that needs no network weights.

How it works: on a small copy of the grayscale frame, sky candidates are pixels that are
bright (above `min_luma`) and smooth (gradient magnitude below `max_gradient`); a morphological
closing bridges soft cloud edges; the sky is the union of candidate regions that touch the
top border of the frame. The result is the fraction of the frame covered by sky and the mask.

Where it fails (documented, and why a per-view vote over many frames is used later):
- night and late dusk: the sky is dark, so it is not found (such frames fail the darkness
  filter anyway);
- fog and haze: the whole frame is smooth and bright, so most of it counts as sky (a foggy
  frame is indeed "empty" for descriptor training);
- bright, untextured walls or snow fields that reach the top border count as sky;
- strongly textured cloud edges may split the sky, so some clouds are missed.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.imageio import shrink


@dataclass(frozen=True)
class SkyConfig:
    """Parameters of the per-frame sky rule."""

    long_side: int = 100        # the detector runs on a copy with this long side
    min_luma: float = 95.0      # sky is brighter than this (0..255)
    max_gradient: float = 9.0   # and smoother than this (gray levels per pixel at long_side)
    close_px: int = 3           # closing kernel that bridges cloud edges


def sky_mask(gray: np.ndarray, cfg: SkyConfig = SkyConfig()) -> np.ndarray:
    """Boolean sky mask of `gray` (uint8, any size) at the detector's small resolution."""
    small = cv2.GaussianBlur(shrink(gray, cfg.long_side), (3, 3), 0)
    gx = cv2.Sobel(small, cv2.CV_16S, 1, 0, ksize=3)
    gy = cv2.Sobel(small, cv2.CV_16S, 0, 1, ksize=3)
    grad = (np.abs(gx) + np.abs(gy)).astype(np.float32) / 8.0  # Sobel gain is 4 per axis
    cand = ((small > cfg.min_luma) & (grad < cfg.max_gradient)).astype(np.uint8)
    if cfg.close_px > 1:
        cand = cv2.morphologyEx(cand, cv2.MORPH_CLOSE, np.ones((cfg.close_px, cfg.close_px),
                                                               np.uint8))
    n, labels = cv2.connectedComponents(cand, connectivity=4)
    if n <= 1:
        return np.zeros(cand.shape, bool)
    top = np.unique(labels[0][cand[0] > 0])
    return np.isin(labels, top[top > 0])


def sky_fraction(gray: np.ndarray, cfg: SkyConfig = SkyConfig()) -> tuple[float, np.ndarray]:
    """(share of the frame that is sky, the mask) for one grayscale frame."""
    mask = sky_mask(gray, cfg)
    return float(mask.mean()), mask
