"""Moving content of the synthetic archive, which the camera filter must reject as
dynamic: cars on the road and water."""

from __future__ import annotations

import cv2
import numpy as np


def draw_car(img: np.ndarray, road: np.ndarray, rng: np.random.Generator, level: float) -> None:
    """Draw a car somewhere on the road (`road`: 1 on road pixels) into `img` (float BGR,
    lit at `level`): a shaded body (lit roof, darker skirt), windows split by pillars,
    lights, wheels with rims, and its shadow on the asphalt."""
    rows = np.nonzero(road.max(axis=1) > 0)[0]
    if not len(rows):
        return
    w = img.shape[1]
    cw, ch = int(rng.integers(60, 110)), int(rng.integers(28, 45))
    x = int(rng.integers(-cw // 2, w))
    y = int(rng.integers(rows.min(), max(rows.min() + 1, rows.max() - ch)))
    paint = rng.random(3) * 0.9
    cv2.ellipse(
        img,
        (x + cw // 2, y + ch + 2),
        (cw // 2 + 4, 5),
        0,
        0,
        360,
        tuple(0.02 * level for _ in range(3)),
        -1,
    )  # the shadow under it
    for k, shade in enumerate((1.25, 1.0, 0.8, 0.55)):  # roof lit, sides, skirt
        y0, y1 = y + k * ch // 4, y + (k + 1) * ch // 4
        cv2.rectangle(
            img, (x, y0), (x + cw, y1), tuple(float(v) * level * shade for v in paint), -1
        )
    glass = tuple(0.12 * level for _ in range(3))
    for a, b in ((cw // 6, cw // 2 - 2), (cw // 2 + 2, cw * 5 // 6)):  # two windows
        cv2.rectangle(img, (x + a, y + 3), (x + b, y + ch // 2 - 2), glass, -1)
    lamp = (0.3, 0.3, 0.9) if rng.random() < 0.5 else (0.8, 0.9, 0.95)
    cv2.rectangle(
        img,
        (x + 1, y + ch // 2),
        (x + 6, y + ch // 2 + 4),
        tuple(v * max(level, 0.5) for v in lamp),
        -1,
    )
    for cx in (x + cw // 5, x + cw * 4 // 5):
        cv2.circle(img, (cx, y + ch), ch // 4, (0.05, 0.05, 0.05), -1)
        cv2.circle(img, (cx, y + ch), ch // 9, tuple(0.5 * level for _ in range(3)), -1)


def draw_water(
    img: np.ndarray, water: np.ndarray, swell: np.ndarray, ripple: np.ndarray, level: float
) -> np.ndarray:
    """Water on the pixels where `water` is True: a swell, ripples on it, and glints of the
    sky on the ripples' crests (`swell`, `ripple`: noise of the frame's size), lit at
    `level`."""
    glint = np.clip((ripple - 0.7) / 0.15, 0, 1) * 0.5
    out = (
        np.float32([0.24, 0.20, 0.10])
        + 0.55 * (swell[..., None] - 0.3)
        + 0.3 * (ripple[..., None] - 0.5)
        + glint[..., None]
    ) * level
    img[water] = np.clip(out[water], 0, 1)
    return img
