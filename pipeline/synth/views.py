"""Where a synthetic camera looks and how it shakes: its views' homographies into the
scene canvas (one, a switching camera's presets, a moved camera's two, a neighbouring
camera's own), and the per-frame jitter of a shaking camera."""

from __future__ import annotations

import cv2
import numpy as np


def view_matrices(rng, kind, w, h, margin):
    """view -> canvas homographies: one view, or 2-3 presets for a switching camera."""
    centre = np.array([[1, 0, margin[0]], [0, 1, margin[1]], [0, 0, 1]], float)
    if kind == "neighbour":  # the partner's place seen from a little to one side
        return [nearby(rng, w, h, margin, 0.3, 0.5)]
    if kind not in ("switching", "moved"):
        return [centre]
    return [centre] + [
        nearby(rng, w, h, margin, 0.5, 0.95)
        for _ in range(1 if kind == "moved" else int(rng.integers(1, 3)))
    ]


def nearby(rng, w, h, margin, lo, hi):
    """A view -> canvas homography turned by up to 4 deg, zoomed by up to 10 % and shifted
    sideways by `lo`..`hi` of the margin."""
    ang = np.deg2rad(rng.uniform(-4, 4))
    zoom = rng.uniform(0.9, 1.1)
    dx = rng.choice([-1, 1]) * rng.uniform(lo, hi) * margin[0]
    dy = rng.uniform(-0.6, 0.6) * margin[1]
    c, s = np.cos(ang) * zoom, np.sin(ang) * zoom
    about = np.array([[1, 0, w / 2], [0, 1, h / 2], [0, 0, 1]])
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    back = np.array([[1, 0, -w / 2], [0, 1, -h / 2], [0, 0, 1]])
    shift = np.array([[1, 0, margin[0] + dx], [0, 1, margin[1] + dy], [0, 0, 1]])
    return shift @ about @ rot @ back


def jitter_frame(frame: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A shaking camera: `frame` (view frame) under a random homography of a few px.

    Returns the jittered image and the true H with `x_img ~ H @ x_view`.
    """
    h, w = frame.shape[:2]
    src = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
    shift = rng.normal(0, 1.2, 2)
    dst = src + np.clip(shift + rng.normal(0, 0.6, (4, 2)), -4, 4).astype(np.float32)
    to_view = cv2.getPerspectiveTransform(src, dst).astype(float)  # image -> view frame
    img = cv2.warpPerspective(
        frame,
        to_view,
        (w, h),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )
    H = np.linalg.inv(to_view)
    return img, H / H[2, 2]
