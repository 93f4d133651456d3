"""Warping a view member into the reference frame and the review previews built on it:
difference, checkerboard, blend and mask overlay (all BGR uint8)."""

from __future__ import annotations

import cv2
import numpy as np


def warp_to_reference(
    img: np.ndarray, H: np.ndarray, ref_size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """(image resampled in the reference frame, boolean map of covered reference pixels).

    `H` maps reference pixels to image pixels, so each reference pixel x reads img(H x).
    """
    w, h = ref_size
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    warped = cv2.warpPerspective(img, H, (w, h), flags=flags, borderMode=cv2.BORDER_CONSTANT)
    cover = cv2.warpPerspective(
        np.full(img.shape[:2], 255, np.uint8),
        H,
        (w, h),
        flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
    )
    return warped, cover > 0


def _gray(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img


def _bgr(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img


def difference(ref: np.ndarray, warped: np.ndarray) -> np.ndarray:
    """|ref - warped| after matching mean and contrast, as a heat map (misalignment glows)."""
    a, b = _gray(ref).astype(np.float32), _gray(warped).astype(np.float32)
    a = (a - a.mean()) / (a.std() + 1e-3)
    b = (b - b.mean()) / (b.std() + 1e-3)
    d = np.clip(np.abs(a - b) * 64, 0, 255).astype(np.uint8)
    return cv2.applyColorMap(d, cv2.COLORMAP_INFERNO)


def checkerboard(ref: np.ndarray, warped: np.ndarray, tile: int = 64) -> np.ndarray:
    """Alternating tiles of the reference and the warped image (edges must continue)."""
    a, b = _bgr(ref), _bgr(warped)
    ys, xs = np.indices(a.shape[:2])
    pick = ((ys // tile + xs // tile) % 2).astype(bool)
    return np.where(pick[..., None], b, a)


def blend(ref: np.ndarray, warped: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """alpha * warped + (1 - alpha) * reference (ghosting shows misalignment)."""
    return cv2.addWeighted(_bgr(warped), alpha, _bgr(ref), 1 - alpha, 0)


def mask_overlay(ref: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The reference with unusable pixels (mask == 0) tinted red and darkened."""
    out = _bgr(ref).copy()
    bad = mask == 0
    out[bad] = (0.45 * out[bad] + 0.55 * np.array([40, 40, 220])).astype(np.uint8)
    return out
