"""Loss heatmaps (thesis: "Distribution of Loss Values"): per-set loss drawn at the set
centres over a view's image, 0.8 blue -> 1.0 white -> 1.2 red (above 1 a negative is closer
than the positive, with margin 1), with a colour bar."""
from __future__ import annotations

import cv2
import numpy as np

LOW, MID, HIGH = 0.8, 1.0, 1.2


def loss_colour(value: float) -> tuple[int, int, int]:
    """BGR of a loss value on the blue-white-red scale (clipped to [0.8, 1.2])."""
    t = float(np.clip((value - LOW) / (HIGH - LOW), 0, 1))
    if t < 0.5:  # blue -> white
        k = t / 0.5
        return (255, int(255 * k), int(255 * k))
    k = (t - 0.5) / 0.5  # white -> red
    return (int(255 * (1 - k)), int(255 * (1 - k)), 255)


def colour_bar(height: int, width: int = 60) -> np.ndarray:
    """A vertical BGR colour bar, 1.2 at the top, 0.8 at the bottom, with tick labels."""
    bar = np.full((height, width, 3), 255, np.uint8)
    for y in range(height):
        v = HIGH - (HIGH - LOW) * y / max(1, height - 1)
        bar[y, 4:20] = loss_colour(v)
    for v in (LOW, MID, HIGH):
        y = int((HIGH - v) / (HIGH - LOW) * (height - 1))
        y = min(max(y, 10), height - 4)
        cv2.putText(bar, f"{v:.1f}", (24, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1,
                    cv2.LINE_AA)
    return bar


def draw_heatmap(image: np.ndarray, centres: np.ndarray, scales: np.ndarray,
                 losses: np.ndarray, max_side: int = 900) -> np.ndarray:
    """The view image (gray or BGR, dimmed) with a disc per set coloured by its loss (radius
    a sixth of the set's scale, 80 % opaque so the scene shows through); sets with NaN loss
    (never drawn) are skipped. The colour bar is appended on the right. Returns BGR uint8."""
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
        cv2.circle(discs, (int(x), int(y)), r, loss_colour(losses[i]), -1, cv2.LINE_AA)
        cv2.circle(discs, (int(x), int(y)), r, (40, 40, 40), 1, cv2.LINE_AA)
    img = cv2.addWeighted(discs, 0.8, img, 0.2, 0)
    return np.hstack([img, colour_bar(img.shape[0])])
