"""Automatic per-image filters f1..f5 of the thesis and the camera-selection rule.

Pixels are looked at once (`camera_statistics`, raw numbers); pass/fail comes from comparing
those numbers with `Thresholds` (`image_verdict`, `camera_verdict`), so a new threshold never
needs a new decode.
"""

from __future__ import annotations

import math
import os
import zlib
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from pipeline.config import fingerprint, section, setting
from pipeline.dynamic import DynamicConfig, dynamic_scores
from pipeline.imageio import DEFAULT_MAX_PIXELS, ImageError, read_gray, shrink
from pipeline.sky import SkyConfig, sky_masks

STATS_VERSION = 3  # bump when a statistic changes meaning; stored with every row


@dataclass(frozen=True)
class StatsConfig:
    """What is measured, and how (changing it means recomputing pixels)."""

    sample_size: int = setting(20, lo=1, hi=1000, about="images sampled per camera (thesis: 20)")
    seed: int = setting(0, lo=0, about="seed of the per-camera random sample")
    work_long_side: int = setting(400, lo=32, hi=4096, about="working resolution of f3 and f4")
    sky: SkyConfig = section(SkyConfig, about="f1 detector")
    dynamic: DynamicConfig = section(DynamicConfig, about="f2 score")
    max_pixels: int = setting(DEFAULT_MAX_PIXELS, lo=1, about="decompression-bomb guard")

    def fingerprint(self) -> str:
        """Short hash identifying these settings (and the statistics' code version)."""
        return fingerprint({"v": STATS_VERSION, **asdict(self)})


@dataclass(frozen=True)
class Thresholds:
    """Pass/fail rules (changing them only re-thresholds the stored statistics)."""

    # Each comment is also the label of the setting's slider on the app's Cameras screen.
    max_sky_frac: float = setting(
        0.5,
        lo=0,
        hi=1,
        slider=(0, 1, 0.01),
        about="f1 not empty: sky fraction below this (thesis: 50 %)",
    )
    max_dyn_score: float = setting(
        0.05,
        lo=0,
        hi=1,
        slider=(0, 0.3, 0.005),
        about=(
            "f2 not dynamic: moving non-sky pixels at most this share "
            "(static scenes under moving sun shadows, lamps and wet "
            "reflections stay under it on 13+ of 20 frames, most on 16+; "
            "traffic and water exceed it on 8+)"
        ),
    )
    min_lap_var: float = setting(
        180.0,
        lo=0,
        slider=(0, 2000, 10),
        about=("f3 sharp: Var(Laplacian) at least this (at the working resolution)"),
    )
    min_mean_luma: float = setting(
        30.0, lo=0, hi=255, slider=(0, 255, 1), about="f4 not black: mean intensity above this"
    )
    min_width: int = setting(700, lo=0, about="f5 large: width above this")
    min_height: int = setting(700, lo=0, about="f5 large: height above this")
    min_passed: int = setting(
        14,
        lo=1,
        slider=(1, 20, 1),
        about=("camera kept with at least this many passing sampled images (thesis: 14 of 20)"),
    )
    max_corrupt_frac: float = setting(0.2, lo=0, hi=1, about="more unreadable files: rejected")
    max_frozen_frac: float = setting(
        0.5, lo=0, hi=1, about="more repeated frames: frozen, rejected"
    )


@dataclass(frozen=True)
class FilterConfig:
    """The resolved configuration of the filter stage."""

    stats: StatsConfig = section(StatsConfig)
    thresholds: Thresholds = section(Thresholds)

    def __post_init__(self):
        if not 0 < self.thresholds.min_passed <= self.stats.sample_size:
            raise ValueError(
                f"min_passed ({self.thresholds.min_passed}) must be between 1 and "
                f"sample_size ({self.stats.sample_size})"
            )


@dataclass(frozen=True)
class ImageStats:
    """Raw statistics of one sampled image; `error` set when it could not be decoded."""

    image_id: int
    lap_var: float | None = None
    mean_luma: float | None = None
    sky_frac: float | None = None
    dyn_score: float | None = None
    error: str | None = None


@dataclass(frozen=True)
class CameraVerdict:
    """Whether a camera is kept, and why not."""

    kept: bool
    reason: str
    codes: tuple[str, ...]  # machine-readable reasons: sky, dynamic, blur, dark, size, ...
    n_sampled: int
    n_passed: int


def laplacian_variance(gray: np.ndarray) -> float:
    """Var of the 3x3 Laplacian (CV_16S + meanStdDev: 3-8x faster than CV_64F + var())."""
    _, std = cv2.meanStdDev(cv2.Laplacian(gray, cv2.CV_16S))
    return float(std[0, 0]) ** 2


def sample_images(image_ids: list[int], camera_id: str, k: int, seed: int) -> list[int]:
    """A reproducible random sample of `k` ids (all if fewer), returned in their input order."""
    if len(image_ids) <= k:
        return list(image_ids)
    rng = np.random.default_rng([seed, zlib.crc32(camera_id.encode())])
    pick = np.sort(rng.choice(len(image_ids), size=k, replace=False))
    return [image_ids[i] for i in pick]


def repeated_frames(hashes: list[str | None]) -> list[bool]:
    """True where a frame is byte-identical to the previous one (a frozen stream)."""
    return [i > 0 and h is not None and h == hashes[i - 1] for i, h in enumerate(hashes)]


def camera_statistics(
    root: str, images: list[tuple[int, str]], cfg: StatsConfig
) -> list[ImageStats]:
    """Decode each (image_id, relative path) once and measure f1-f4; f2 needs all frames."""
    out: dict[int, dict] = {}
    small_frames: dict[tuple, list] = {}
    for image_id, rel in images:
        try:
            gray = read_gray(os.path.join(root, rel), cfg.work_long_side, cfg.max_pixels)
            sky, calm = sky_masks(gray, cfg.sky)  # at the sky's resolution
            moving = shrink(gray, cfg.dynamic.long_side)  # dynamic content's
            sky_there = (
                cv2.resize(
                    calm.astype(np.uint8),
                    (moving.shape[1], moving.shape[0]),
                    interpolation=cv2.INTER_NEAREST,
                )
                > 0
            )
            stats = {
                "lap_var": laplacian_variance(gray),
                "mean_luma": cv2.mean(gray)[0],
                "sky_frac": float(sky.mean()),
            }
        except (ImageError, cv2.error, ValueError) as exc:  # an error row, never a crash
            out[image_id] = {
                "error": str(exc)
                if isinstance(exc, ImageError)
                else f"cannot measure the image: {exc}"
            }
            continue
        out[image_id] = stats
        small_frames.setdefault(moving.shape, []).append((image_id, moving, sky_there))
    for group in small_frames.values():
        scores = dynamic_scores([g[1] for g in group], [g[2] for g in group], cfg.dynamic)
        for (image_id, _, _), s in zip(group, scores):
            out[image_id]["dyn_score"] = None if math.isnan(s) else float(s)
    return [ImageStats(image_id, **out[image_id]) for image_id, _ in images]


def image_verdict(
    s: ImageStats, width: int | None, height: int | None, th: Thresholds
) -> list[str]:
    """The filters an image fails (empty list: it passes)."""
    if s.error:
        return ["unreadable"]
    fails = []
    if s.sky_frac >= th.max_sky_frac:
        fails.append("sky")
    if s.dyn_score is not None and s.dyn_score > th.max_dyn_score:
        fails.append("dynamic")
    # Var(Laplacian) scales with gain squared, so a dark frame is "dark", not "blurry".
    if s.mean_luma <= th.min_mean_luma:
        fails.append("dark")
    elif s.lap_var < th.min_lap_var:
        fails.append("blur")
    if not (width and height and width > th.min_width and height > th.min_height):
        fails.append("size")
    return fails


def camera_verdict(
    fails: list[list[str]],
    n_images: int,
    n_unreadable: int,
    n_repeated: int,
    th: Thresholds,
    sample_size: int,
) -> CameraVerdict:
    """Apply the thesis rule (>= min_passed of the sample pass) plus archive-health rules."""
    n_sampled = len(fails)
    n_passed = sum(1 for f in fails if not f)
    reject = lambda reason, *codes: CameraVerdict(False, reason, codes, n_sampled, n_passed)  # noqa: E731
    if n_images == 0:
        return reject("no images in the camera folder", "empty")
    if n_unreadable > th.max_corrupt_frac * n_images:
        return reject(f"{n_unreadable} of {n_images} files are unreadable", "corrupt")
    if n_repeated > th.max_frozen_frac * n_images:
        return reject(
            f"frozen stream: {n_repeated} of {n_images} frames repeat the previous frame", "frozen"
        )
    if n_sampled < sample_size:
        return reject(f"too few usable images ({n_sampled} < {sample_size})", "too_few")
    if n_passed >= th.min_passed:
        return CameraVerdict(
            True, f"{n_passed} of {n_sampled} sampled images pass", (), n_sampled, n_passed
        )
    counts: dict[str, int] = {}
    for f in fails:
        for code in f:
            counts[code] = counts.get(code, 0) + 1
    # A filter is a cause when it alone fails more images than the rule can tolerate.
    tolerance = n_sampled - th.min_passed
    causes = (
        sorted((c for c, k in counts.items() if k > tolerance), key=lambda c: -counts[c])
        or sorted(counts, key=lambda c: -counts[c])[:2]
    )
    detail = ", ".join(f"{c}: {counts[c]}" for c in sorted(counts, key=lambda c: -counts[c]))
    return reject(f"only {n_passed} of {n_sampled} sampled images pass ({detail})", *causes)
