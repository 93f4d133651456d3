"""Dynamic-content score from temporal residuals (replaces the thesis' car/boat detector).

The sampled frames of a camera are compared with each other, not with a detector: each frame
is high-passed (frame minus its local mean, so illumination and shading changes mostly cancel)
and normalised by its own robust contrast. Frames showing the same viewpoint are grouped by
correlation (a switching camera has several groups); within a group the per-pixel median is
the static scene. A pixel "moves" in a frame when three tests agree:
- its residual to that median exceeds `k` robust standard deviations of the group plus a
  share of the local structure |median| (light changes the contrast of an edge);
- it differs as much from the `twins` frames most like this one: a frame lit by a sun no
  other frame shares shades relief, windows and tree crowns its own way, but a frame taken
  under a similar sun shades them alike, while a car or a wave is in no other frame;
- the blob of such pixels has texture in the log ratio of the frame to the median: a moving
  shadow or a lamp's pool of light creates edges, but it scales what lies under it, so the
  log ratio is smooth or a clean step, which a 5 x 5 median filter keeps.
The score of a frame is the share of its non-sky pixels that move (blobs under `min_blob`
pixels are noise). Measured on 48 synthetic cameras with cast shadows, street lamps and wet
reflections: static scenes stay under 0.05 on 13 to 20 of 20 sampled frames (most 16+),
traffic and water exceed it on 8 to 16 (`bench` has no peer for this; see the tests).
Traffic, water, crowds and swaying vegetation score high; a static scene under changing light
scores near zero. Frames in groups too small for a median (fog, an odd viewpoint) and frames
too dark to compare get NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.config import setting


@dataclass(frozen=True)
class DynamicConfig:
    """Parameters of the temporal-residual score."""

    long_side: int = setting(
        200,
        about=(
            "frames are compared at this long side (a car is 20-30 px, "
            "enough for the ratio test to see its parts)"
        ),
    )
    box_px: int = setting(9, about="local-mean window of the high-pass, pixels at that size")
    k: float = setting(2.5, about="residual threshold in robust standard deviations")
    structure_frac: float = setting(
        1.0, about="plus |median|: light may remove an edge, not create one"
    )
    min_luma: float = setting(30.0, about="darker frames are not compared (night lighting differs)")
    group_min_corr: float = setting(
        0.45, about="frames with at least this correlation share a viewpoint"
    )
    min_group: int = setting(3, about="a median needs at least this many frames")
    twins: int = setting(2, about="a pixel must also differ from the frame's most similar ones")
    min_blob: int = setting(4, about="changed blobs of fewer pixels are noise")
    seed_share: float = setting(
        0.4, about="a changed blob counts when this share of it has texture"
    )
    ratio_size: int = setting(5, about="the median window of that test (odd), pixels")
    ratio_texture: float = setting(
        0.08,
        about=(
            "and the frame / median ratio has texture there (log units): "
            "a shadow or a light scales what is under it, smoothly"
        ),
    )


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


def log_luma(frame: np.ndarray) -> np.ndarray:
    """log of the grey level (offset against noise in the dark), minus its median: a change
    of gain becomes an offset, a shadow a step."""
    f = np.log(frame.astype(np.float32) + 8.0)
    return f - float(np.median(f))


def ratio_texture(log_ratio: np.ndarray, size: int = 5) -> np.ndarray:
    """How far the log ratio of a frame to the static scene departs from its `size` x `size`
    median: near zero where light changed (a shadow, a lamp, the sun scale what lies under
    them, so the ratio is smooth or steps — which a median filter keeps), large where
    something else is there (its texture and parts are not the scene's)."""
    if size <= 5:
        return np.abs(log_ratio - cv2.medianBlur(log_ratio, size))
    # larger medians work on 8 bits only: 1/40 of a log unit per level (2.5 %)
    q = np.clip(log_ratio * 40.0 + 128.0, 0, 255).astype(np.uint8)
    return np.abs(log_ratio - (cv2.medianBlur(q, size).astype(np.float32) - 128.0) / 40.0)


def _textured_blobs(
    changed: np.ndarray, seeds: np.ndarray, share: float, min_area: int
) -> np.ndarray:
    """The connected blobs of `changed` (uint8) of at least `min_area` pixels (smaller ones
    are noise), at least `share` of whose pixels are `seeds`: an object counts whole, a
    shadow's edge (few seeds along it) not at all."""
    n, labels = cv2.connectedComponents(changed, connectivity=8)
    if n <= 1:
        return changed.astype(bool)
    area = np.bincount(labels.ravel(), minlength=n)
    hits = np.bincount(labels.ravel(), weights=seeds.ravel().astype(np.float64), minlength=n)
    keep = (hits >= share * np.maximum(area, 1)) & (area >= min_area)
    keep[0] = False
    return keep[labels]


def group_frames(hps: np.ndarray, min_corr: float) -> list[list[int]]:
    """Greedy grouping of frames by the correlation of their high-passed images.

    Every frame lands in exactly one group. The seed of a group is a member of it whatever
    its correlation with itself: a solid-colour frame (a camera's "offline" card) has no
    high-pass energy, so its self-correlation is 0 (or NaN), and it becomes a group of one
    instead of never leaving the queue.
    """
    flat = hps.reshape(len(hps), -1)
    flat = flat - flat.mean(axis=1, keepdims=True)
    flat /= np.linalg.norm(flat, axis=1, keepdims=True) + 1e-6
    corr = np.nan_to_num(flat @ flat.T, nan=0.0)
    left = list(range(len(hps)))
    groups = []
    while left:
        seed, rest = left[0], left[1:]
        members = [seed] + [i for i in rest if corr[seed, i] >= min_corr]
        groups.append(members)
        taken = set(members)
        left = [i for i in rest if i not in taken]
    return groups


def moving_pixels(
    frames: list[np.ndarray], cfg: DynamicConfig = DynamicConfig()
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
    logs = np.stack([log_luma(frames[i]) for i in lit])
    for members in group_frames(hps, cfg.group_min_corr):
        if len(members) < cfg.min_group:
            continue
        stack = hps[members]
        median = median_of_frames(stack)
        resid = np.abs(stack - median)
        # A quarter of the residuals estimates the robust spread as well as all of them.
        sigma = 1.4826 * float(np.median(resid[:, ::2, ::2])) + 1e-3
        limit = cfg.k * sigma + cfg.structure_frac * np.abs(median)
        log_median = median_of_frames(logs[members])
        flat = stack.reshape(len(members), -1)
        flat = flat - flat.mean(axis=1, keepdims=True)
        flat = flat / (np.linalg.norm(flat, axis=1, keepdims=True) + 1e-6)
        corr = flat @ flat.T
        np.fill_diagonal(corr, -np.inf)
        for j, member in enumerate(members):
            changed = resid[j] > limit
            # and unlike the frames most like it (the same sun, the same shadows: a car
            # there is in none of them)
            for t in np.argsort(corr[j])[::-1][: cfg.twins]:
                twin = stack[int(t)]
                changed &= np.abs(stack[j] - twin) > cfg.k * sigma + cfg.structure_frac * np.abs(
                    twin
                )
            seeds = ratio_texture(logs[members[j]] - log_median, cfg.ratio_size) > cfg.ratio_texture
            out[lit[member]] = _textured_blobs(
                changed.astype(np.uint8), seeds, cfg.seed_share, cfg.min_blob
            )
    return out


def dynamic_scores(
    frames: list[np.ndarray],
    exclude: list[np.ndarray] | None = None,
    cfg: DynamicConfig = DynamicConfig(),
) -> np.ndarray:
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
