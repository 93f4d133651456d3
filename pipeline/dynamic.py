"""Dynamic-content score from temporal residuals (replaces the thesis' car/boat detector).

The sampled frames of a camera are compared with each other, not with a detector: each frame
is high-passed (frame minus its local mean, so illumination and shading changes mostly cancel)
and normalised by its own robust contrast. Frames showing the same viewpoint are grouped by
correlation (a switching camera has several groups); within a group the per-pixel median is
the static scene, and a pixel "moves" in a frame when its residual to that median exceeds
`k` robust standard deviations of the group plus a share of the local structure |median|
(light changes the contrast of an edge, it does not create or remove it). The score of a
frame is the share of its non-sky pixels that move, after an opening that removes isolated
noise pixels.
Traffic, water, crowds and swaying vegetation score high; a static scene under changing light
scores near zero. Frames in groups too small for a median (fog, an odd viewpoint) and frames
too dark to compare get NaN.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class DynamicConfig:
    """Parameters of the temporal-residual score."""

    box_px: int = 5              # local-mean window of the high-pass, pixels at the small size
    k: float = 2.5               # residual threshold in robust standard deviations
    structure_frac: float = 1.0  # plus |median|: light may remove an edge, not create one
    min_luma: float = 30.0       # darker frames are not compared (night lighting differs)
    group_min_corr: float = 0.6  # frames with at least this correlation share a viewpoint
    min_group: int = 3           # a median needs at least this many frames


def median_of_frames(stack: np.ndarray) -> np.ndarray:
    """Per-pixel median over axis 0 (partition-based: ~5x faster than np.median here)."""
    n = len(stack)
    flat = np.ascontiguousarray(stack.reshape(n, -1).T)
    k = n // 2
    if n % 2:
        med = np.partition(flat, k, axis=1)[:, k]
    else:
        part = np.partition(flat, (k - 1, k), axis=1)
        med = 0.5 * (part[:, k - 1] + part[:, k])
    return med.reshape(stack.shape[1:])


def highpass(frame: np.ndarray, box_px: int) -> np.ndarray:
    """Frame minus its local mean, divided by its robust contrast (float32, unit scale)."""
    f = frame.astype(np.float32)
    hp = f - cv2.blur(f, (box_px, box_px))
    scale = 1.4826 * float(np.median(np.abs(hp))) + 1e-3
    return hp / scale


def group_frames(hps: np.ndarray, min_corr: float) -> list[list[int]]:
    """Greedy grouping of frames by the correlation of their high-passed images."""
    flat = hps.reshape(len(hps), -1)
    flat = flat - flat.mean(axis=1, keepdims=True)
    flat /= np.linalg.norm(flat, axis=1, keepdims=True) + 1e-6
    corr = flat @ flat.T
    left = list(range(len(hps)))
    groups = []
    while left:
        seed = left[0]
        members = [i for i in left if corr[seed, i] >= min_corr]
        groups.append(members)
        left = [i for i in left if i not in members]
    return groups


def moving_pixels(frames: list[np.ndarray], cfg: DynamicConfig = DynamicConfig()
                  ) -> list[np.ndarray | None]:
    """Per frame, a boolean map of pixels that move (None where no judgement is possible).

    `frames`: grayscale uint8 images of one camera or view, all the same shape (small).
    """
    out: list[np.ndarray | None] = [None] * len(frames)
    if not frames:
        return out
    shape = frames[0].shape
    if any(f.shape != shape for f in frames):
        raise ValueError("moving_pixels needs frames of one shape; group them by size first")
    lit = [i for i, f in enumerate(frames) if f.mean() > cfg.min_luma]
    if not lit:
        return out
    hps = np.stack([highpass(frames[i], cfg.box_px) for i in lit])
    kernel = np.ones((2, 2), np.uint8)
    for members in group_frames(hps, cfg.group_min_corr):
        if len(members) < cfg.min_group:
            continue
        stack = hps[members]
        median = median_of_frames(stack)
        resid = np.abs(stack - median)
        # A quarter of the residuals estimates the robust spread as well as all of them.
        sigma = 1.4826 * float(np.median(resid[:, ::2, ::2])) + 1e-3
        limit = cfg.k * sigma + cfg.structure_frac * np.abs(median)
        for j, member in enumerate(members):
            out[lit[member]] = cv2.morphologyEx((resid[j] > limit).astype(np.uint8),
                                                cv2.MORPH_OPEN, kernel).astype(bool)
    return out


def dynamic_scores(frames: list[np.ndarray], exclude: list[np.ndarray] | None = None,
                   cfg: DynamicConfig = DynamicConfig()) -> np.ndarray:
    """Share of moving pixels per frame, (n,) float, NaN where no score can be given.

    `frames`: grayscale uint8 images of one camera, all the same shape (small, e.g. 100 px).
    `exclude`: per frame, a boolean mask of pixels to ignore (sky), same shape.
    """
    scores = np.full(len(frames), np.nan)
    for i, moving in enumerate(moving_pixels(frames, cfg)):
        if moving is None:
            continue
        valid = ~exclude[i] if exclude is not None else np.ones(moving.shape, bool)
        scores[i] = float(moving[valid].mean()) if valid.any() else 0.0
    return scores
