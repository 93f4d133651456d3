"""The per-view mask (`Masks/<camID>.png` of AMOS views): pixels usable for patches.

Usable = seen in every registered image, not sky, not dynamic. Both come from votes over the
view's registered frames at a small size, which is far more stable than any single frame:
sky = detected by the per-frame sky rule in at least `sky_vote` of the daylight frames;
dynamic = moving (temporal residual, `pipeline.dynamic`) in at least `dyn_vote` of the frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.config import section, setting
from pipeline.dynamic import DynamicConfig, moving_pixels
from pipeline.imageio import shrink
from pipeline.sky import SkyConfig, sky_mask


@dataclass(frozen=True)
class MaskConfig:
    """Settings of the per-view usable-pixel mask."""

    long_side: int = setting(100, about="votes are taken on copies with this long side")
    sky_vote: float = setting(0.5, about="sky in at least this share of daylight frames")
    daylight_luma: float = setting(60.0, about="frames brighter than this vote on sky")
    dyn_vote: float = setting(0.2, about="moving in at least this share of the frames")
    margin_px: int = setting(8, about="unusable regions grow by this much at full resolution")
    sky: SkyConfig = section(SkyConfig)
    dynamic: DynamicConfig = section(DynamicConfig)


def view_mask(
    warped: list[np.ndarray], valid: list[np.ndarray], cfg: MaskConfig = MaskConfig()
) -> np.ndarray:
    """uint8 mask (255 usable, 0 not) at the reference's full resolution.

    `warped`: the view's grayscale images warped into the reference frame (reference first);
    `valid`: per image, a boolean map of reference pixels that the image actually covers.
    """
    h, w = warped[0].shape
    scale = cfg.long_side / max(h, w)
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    small = [cv2.resize(g, size, interpolation=cv2.INTER_AREA) for g in warped]
    day = [g for g, s in zip(warped, small) if s.mean() > cfg.daylight_luma]
    sky = np.zeros(size[::-1], bool)
    if day:  # the detector sees each frame at its texture resolution, votes at ours
        votes = [
            cv2.resize(
                sky_mask(shrink(g, cfg.sky.texture_long_side), cfg.sky).astype(np.uint8),
                size,
                interpolation=cv2.INTER_NEAREST,
            )
            for g in day
        ]
        sky = np.mean(votes, axis=0) >= cfg.sky_vote
    moving = [m for m in moving_pixels(small, cfg.dynamic) if m is not None]
    dynamic = np.mean(moving, axis=0) >= cfg.dyn_vote if moving else np.zeros_like(sky)
    bad = cv2.resize((sky | dynamic).astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST)
    bad |= ~np.logical_and.reduce(valid).astype(bool)
    if cfg.margin_px:
        k = 2 * cfg.margin_px + 1
        bad = cv2.dilate(bad.astype(np.uint8), np.ones((k, k), np.uint8))
    return np.where(bad > 0, 0, 255).astype(np.uint8)
