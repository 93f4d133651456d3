"""Small plots drawn with OpenCV (no plotting library needed): histograms with a threshold."""

from __future__ import annotations

import cv2
import numpy as np


def histogram(
    values: np.ndarray,
    threshold: float,
    title: str,
    log_x: bool = False,
    bins: int = 40,
    size: tuple[int, int] = (420, 200),
) -> np.ndarray:
    """RGB image of a histogram of `values` with a red line at `threshold`."""
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    cv2.putText(img, title, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (30, 30, 30), 1, cv2.LINE_AA)
    if not len(v):
        return img
    f = (lambda x: np.log10(np.maximum(x, 1e-3))) if log_x else (lambda x: x)
    lo, hi = min(f(v).min(), f(threshold)), max(f(v).max(), f(threshold))
    hi = hi if hi > lo else lo + 1
    counts, edges = np.histogram(f(v), bins=bins, range=(lo, hi))
    left, bottom, top = 10, h - 26, 28
    scale = (bottom - top) / max(counts.max(), 1)
    bw = (w - 2 * left) / bins
    for k, c in enumerate(counts):
        x0 = int(left + k * bw)
        cv2.rectangle(
            img, (x0, bottom - int(c * scale)), (int(x0 + bw) - 1, bottom), (90, 130, 200), -1
        )
    tx = int(left + (f(threshold) - lo) / (hi - lo) * (w - 2 * left))
    cv2.line(img, (tx, top - 6), (tx, bottom), (220, 40, 40), 2)
    for x, label in ((left, lo), (w - 60, hi)):
        text = f"{10**label:.3g}" if log_x else f"{label:.3g}"
        cv2.putText(
            img, text, (x, h - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (60, 60, 60), 1, cv2.LINE_AA
        )
    return img
