"""Burnt-in overlays (clocks, dates, station names, logos) found from a camera's frames.

Webcam firmware stamps them after capture, so they are fixed in image coordinates and do not
follow the scene's light: across frames taken under different light (a camera's appearance
clusters: day, dusk, night, fog) an overlay's pixels keep their values and its text keeps
its edges, while every scene pixel changes. Unmasked, they vote for H = I in matching and
ECC (a camera that moved can look registered) and give trivially matching "corresponding"
patches.

How: on copies with a long side of `long_side` px, pixels whose value barely changes over
the frames (`max_std`) are candidates where they are dense; a closing joins a clock's bar
across the digits that do change; a candidate region is an overlay when it holds constant
strong edges (text: the gradient is high in every frame, `min_edge`) and is not a large part
of the frame; the mask is the union of those regions' boxes, fitted at full resolution and
padded.

Where it fails: with frames all under one light (a camera sampled only at noon) a static,
sunlit, textured scene part can look constant (hence `min_light_spread`: no decision
below it); semi-transparent overlays change with the scene behind them and are found only
where their text is opaque; an overlay that moves (scrolling text) is not found.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.config import setting
from pipeline.imageio import shrink


@dataclass(frozen=True)
class OverlayConfig:
    """Settings of the overlay detector."""

    enabled: bool = setting(True, about="look for burnt-in overlays (clocks, logos) per camera")
    long_side: int = setting(400, lo=64, about="detection resolution (px)")
    frames: int = setting(
        12,
        lo=3,
        about=(
            "looked at per camera: the representatives that look least "
            "alike (day, dusk, night, fog)"
        ),
    )
    min_frames: int = setting(6, lo=3, about="fewer readable frames: no decision")
    max_std: float = setting(
        4.0,
        lo=0,
        about=(
            "a pixel whose value moves less than this over the frames (grey levels) is overlay-like"
        ),
    )
    min_edge: float = setting(60.0, lo=0, about="text: gradient above this in every frame")
    min_edge_px: int = setting(6, lo=1, about="constant edge pixels a region needs")
    min_light_spread: float = setting(
        12.0,
        lo=0,
        about=(
            "the frames' median brightness must spread this much (grey levels, max - min) to decide"
        ),
    )
    max_area: float = setting(0.15, lo=0, hi=1, about="larger constant regions are no overlay")
    pad_px: int = setting(1, lo=0, about="the boxes grow by this (at full resolution)")


def overlay_mask(
    frames: list[np.ndarray], cfg: OverlayConfig = OverlayConfig()
) -> tuple[np.ndarray | None, list[list[int]], str]:
    """(mask, boxes, note) of the overlays in one camera's grayscale frames (full
    resolution, one size): `mask` uint8 255 on overlay pixels at full resolution (None when
    there is none or no decision), `boxes` [x0, y0, x1, y1] in full-resolution pixels (end
    exclusive), `note` why not where there is none."""
    shapes = [f.shape for f in frames if f is not None]
    common = max(set(shapes), key=shapes.count) if shapes else None
    sized = [f for f in frames if f is not None and f.shape == common]
    if not cfg.enabled or len(sized) < cfg.min_frames:
        return None, [], f"not enough frames ({len(sized)} of {cfg.min_frames})"
    h, w = sized[0].shape
    small = np.stack([shrink(f, cfg.long_side) for f in sized]).astype(np.float32)
    medians = np.median(small.reshape(len(small), -1), axis=1)
    if medians.max() - medians.min() < cfg.min_light_spread:
        return None, [], "the frames' light is too alike to tell an overlay from the scene"
    const = (small.std(axis=0) < cfg.max_std).astype(np.uint8)
    joined = _joined(const, 9)
    grads = (
        np.stack(
            [
                np.abs(cv2.Sobel(f, cv2.CV_32F, 1, 0)) + np.abs(cv2.Sobel(f, cv2.CV_32F, 0, 1))
                for f in small
            ]
        )
        / 4.0
    )  # grey levels per pixel
    edges = (grads.min(axis=0) > cfg.min_edge) & (const > 0)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(joined, connectivity=8)
    sh, sw = small.shape[1:]
    fx, fy = w / sw, h / sh
    boxes = []
    for k in range(1, n):
        x, y, bw, bh, area = stats[k]
        if area > cfg.max_area * sh * sw or int(edges[labels == k].sum()) < cfg.min_edge_px:
            continue
        box = _tighten(
            sized,
            [int(x * fx), int(y * fy), int(np.ceil((x + bw) * fx)), int(np.ceil((y + bh) * fy))],
            int(np.ceil(max(fx, fy))),
            cfg,
        )
        boxes.append(
            [
                max(0, box[0] - cfg.pad_px),
                max(0, box[1] - cfg.pad_px),
                min(w, box[2] + cfg.pad_px),
                min(h, box[3] + cfg.pad_px),
            ]
        )
    if not boxes:
        return None, [], "no overlay"
    mask = np.zeros((h, w), np.uint8)
    for x0, y0, x1, y1 in boxes:
        mask[y0:y1, x0:x1] = 255
    return mask, boxes, ""


def _joined(const: np.ndarray, width: int, density: float = 0.3) -> np.ndarray:
    """Dense constant areas (a bar, a plate, the strokes of a text: at least `density` of
    the 5 x 5 pixels around) closed across gaps up to `width` px wide. Scattered constant
    pixels (black at every hour, clipped) are scene."""
    dense = const * (cv2.blur(const.astype(np.float32), (5, 5)) >= density).astype(np.uint8)
    return cv2.morphologyEx(dense, cv2.MORPH_CLOSE, np.ones((5, width), np.uint8))


def _tighten(
    frames: list[np.ndarray], box: list[int], margin: int, cfg: OverlayConfig
) -> list[int]:
    """`box` (found at the detection resolution) fitted at full resolution: the bounding
    box of the largest constant region around it (one pixel of the small copy is several
    here)."""
    h, w = frames[0].shape
    x0, y0 = max(0, box[0] - 2 * margin), max(0, box[1] - 2 * margin)
    x1, y1 = min(w, box[2] + 2 * margin), min(h, box[3] + 2 * margin)
    crop = np.stack([f[y0:y1, x0:x1] for f in frames]).astype(np.float32)
    # denser than at the coarse level: scene pixels that happen to be constant beside the
    # box must not widen it (a box edge keeps 3 of 5 rows inside)
    const = _joined((crop.std(axis=0) < cfg.max_std).astype(np.uint8), 2 * margin + 9, 0.5)
    n, _, stats, _ = cv2.connectedComponentsWithStats(const, connectivity=8)
    if n <= 1:
        return box
    x, y, bw, bh, _ = stats[1 + int(np.argmax(stats[1:, 4]))]
    return [x0 + int(x), y0 + int(y), x0 + int(x + bw), y0 + int(y + bh)]


def boxes_mask(boxes: list[list[int]], size: tuple[int, int]) -> np.ndarray:
    """Boolean mask of `size` (w, h) covering `boxes` ([x0, y0, x1, y1], end exclusive)."""
    w, h = size
    mask = np.zeros((h, w), bool)
    for x0, y0, x1, y1 in boxes:
        mask[max(0, y0) : max(0, y1), max(0, x0) : max(0, x1)] = True
    return mask


def iou(a: np.ndarray, b: np.ndarray) -> float | None:
    """Intersection over union of two boolean masks (None when both are empty)."""
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else None
