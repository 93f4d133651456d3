"""Loss heatmaps (thesis: "Distribution of Loss Values"): per-set loss drawn at the set
centres over a view's image on a blue -> white -> red scale centred on the triplet margin M
(a loss above M means a negative is closer than the positive), with a colour bar. With the
thesis' M = 1 the scale is 0.8 blue, 1.0 white, 1.2 red."""

from __future__ import annotations

import cv2
import numpy as np

SPREAD = 0.2  # the scale runs from M - SPREAD (blue) to M + SPREAD (red)


def loss_scale(margin: float = 1.0) -> tuple[float, float, float]:
    """(blue, white, red) loss values of the scale for triplet margin `margin`."""
    return (margin - SPREAD, margin, margin + SPREAD)


def loss_colour(
    value: float, scale: tuple[float, float, float] = loss_scale()
) -> tuple[int, int, int]:
    """BGR of a loss value on the blue-white-red scale (clipped to its ends)."""
    low, _, high = scale
    t = float(np.clip((value - low) / (high - low), 0, 1))
    if t < 0.5:  # blue -> white
        k = t / 0.5
        return (255, int(255 * k), int(255 * k))
    k = (t - 0.5) / 0.5  # white -> red
    return (int(255 * (1 - k)), int(255 * (1 - k)), 255)


def colour_bar(
    height: int, scale: tuple[float, float, float] = loss_scale(), width: int = 60
) -> np.ndarray:
    """A vertical BGR colour bar, the red end at the top, with tick labels."""
    low, _, high = scale
    bar = np.full((height, width, 3), 255, np.uint8)
    for y in range(height):
        v = high - (high - low) * y / max(1, height - 1)
        bar[y, 4:20] = loss_colour(v, scale)
    for v in scale:
        y = int((high - v) / (high - low) * (height - 1))
        y = min(max(y, 10), height - 4)
        cv2.putText(
            bar, f"{v:.1f}", (24, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA
        )
    return bar


def draw_heatmap(
    image: np.ndarray,
    centres: np.ndarray,
    scales: np.ndarray,
    losses: np.ndarray,
    margin: float = 1.0,
    max_side: int = 900,
) -> np.ndarray:
    """The view image (gray or BGR, dimmed) with a disc per set coloured by its loss (radius
    a sixth of the set's scale, 80 % opaque so the scene shows through); sets with NaN loss
    (never drawn) are skipped. The colour bar is appended on the right. Returns BGR uint8."""
    scale = loss_scale(margin)
    img = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    f = min(1.0, max_side / max(img.shape[:2]))
    if f < 1:
        img = cv2.resize(img, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
    img = (img * 0.6).astype(np.uint8)
    discs = img.copy()
    order = np.argsort(np.nan_to_num(losses, nan=-np.inf))  # high losses drawn last, on top
    for i in order:
        if not np.isfinite(losses[i]):
            continue
        x, y = centres[i] * f
        r = max(3, int(scales[i] * f / 6))
        cv2.circle(discs, (int(x), int(y)), r, loss_colour(losses[i], scale), -1, cv2.LINE_AA)
        cv2.circle(discs, (int(x), int(y)), r, (40, 40, 40), 1, cv2.LINE_AA)
    img = cv2.addWeighted(discs, 0.8, img, 0.2, 0)
    return np.hstack([img, colour_bar(img.shape[0], scale)])
