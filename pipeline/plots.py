"""Small plots drawn with OpenCV (no plotting library needed): histograms with a threshold,
line charts with error bars and reference lines."""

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


_SERIES_RGB = ((31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189), (140, 86, 75))


def _text(img, text, xy, scale=0.4, rgb=(60, 60, 60)):
    cv2.putText(img, text, xy, cv2.FONT_HERSHEY_SIMPLEX, scale, rgb, 1, cv2.LINE_AA)


def line_chart(
    series: dict[str, list[tuple[float, float, float, float]]],
    refs: dict[str, float],
    title: str,
    x_label: str,
    size: tuple[int, int] = (560, 260),
) -> np.ndarray:
    """RGB image: per named series its points (x, y, y_low, y_high) joined by a line, the
    range as a bar; each reference a dashed horizontal line with its name; a legend."""
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    _text(img, title, (8, 18), 0.5, (30, 30, 30))
    pts = [p for ps in series.values() for p in ps]
    if not pts:
        return img
    xs = [p[0] for p in pts]
    ys = [v for p in pts for v in p[1:]] + list(refs.values())
    x0, x1 = min(xs), max(xs)
    if x1 == x0:  # one x: in the middle
        x0, x1 = x0 - 1, x1 + 1
    margin = 0.06 * (x1 - x0)  # no point on the frame
    x0, x1 = x0 - margin, x1 + margin
    y0, y1 = min(ys), max(ys)
    pad = max(1.0, 0.08 * (y1 - y0))
    y0, y1 = y0 - pad, y1 + pad
    left, right, top, bottom = 46, w - 110, 44, h - 34

    def at(x, y):
        return (
            int(left + (x - x0) / (x1 - x0) * (right - left)),
            int(bottom - (y - y0) / (y1 - y0) * (bottom - top)),
        )

    cv2.rectangle(img, (left, top), (right, bottom), (200, 200, 200), 1)
    for y in (y0 + pad, y1 - pad):
        _text(img, f"{y:.1f}", (4, at(x0, y)[1] + 4))
    for x in sorted(set(xs)):
        _text(img, f"{x:g}", (at(x, y0)[0] - 6, bottom + 14))
    _text(img, x_label, ((left + right) // 2 - 40, h - 6))
    last = -99
    for name, y in sorted(refs.items(), key=lambda kv: -kv[1]):
        a, b = at(x0, y), at(x1, y)
        for sx in range(a[0], b[0], 10):
            cv2.line(img, (sx, a[1]), (min(sx + 5, b[0]), a[1]), (120, 120, 120), 1)
        ty = max(a[1] + 4, last + 13)  # labels of close lines one under the other
        _text(img, f"{name} {y:.1f}", (right + 6, ty), 0.38, (100, 100, 100))
        last = ty
    for k, (name, ps) in enumerate(series.items()):
        rgb = _SERIES_RGB[k % len(_SERIES_RGB)]
        ps = sorted(ps)
        for x, y, lo, hi in ps:
            cv2.line(img, at(x, lo), at(x, hi), rgb, 1)
            cv2.circle(img, at(x, y), 3, rgb, -1, cv2.LINE_AA)
        for a, b in zip(ps, ps[1:]):
            cv2.line(img, at(a[0], a[1]), at(b[0], b[1]), rgb, 2, cv2.LINE_AA)
        lx = left + 110 * k  # the legend: a row under the title
        cv2.circle(img, (lx + 4, 30), 4, rgb, -1, cv2.LINE_AA)
        _text(img, name, (lx + 12, 34), 0.42, rgb)
    return img
