"""The light a frame was taken in, measured without truth (`pipeline.conditions`)."""

import cv2
import numpy as np
import pytest

from pipeline.conditions import classify, light_stats

from .test_register import scene


def test_night_fog_and_dim_frames_of_a_static_view():
    day = scene(3, (120, 160)).astype(np.float32)
    frames = {
        "day": [day * g for g in (0.95, 1.0, 1.05, 1.0, 0.98, 1.02)],
        "night": [day * 0.15],
        "dim": [day * 0.65],
        # fog: airlight over a blurred, faded scene; as bright as daylight or brighter
        "fog": [0.35 * cv2.GaussianBlur(day, (0, 0), 2.5) + 0.65 * 200],
    }
    names, stats = [], []
    for name, imgs in frames.items():
        for img in imgs:
            names.append(name)
            stats.append(light_stats(np.clip(img, 0, 255).astype(np.uint8)))
    means, details = np.array(stats).T
    assert classify(means, details) == names


def test_missing_numbers_and_an_all_dark_view():
    assert classify([None, 100.0, 110.0], [None, 8.0, 9.0]) == [None, "day", "day"]
    assert classify([], []) == [] and classify([None], [None]) == [None]
    # a view of night frames only: judged against itself, nothing is "night" by accident
    assert classify([20.0, 21.0, 19.0], [3.0, 3.1, 2.9]) == ["day"] * 3


def test_median_ncc_of_corresponding_patches():
    """1 for patches that differ by a gain and an offset; ~0 for unrelated ones; padding
    (masked images) is left out."""
    from pipeline.patches import median_ncc

    rng = np.random.default_rng(0)
    base = rng.integers(0, 200, (50, 1, 96, 96)).astype(np.float32)
    sets = np.concatenate([base, 0.5 * base + 20, rng.integers(0, 200, (50, 1, 96, 96))], 1)
    mask = np.ones((50, 3), bool)
    assert median_ncc(sets[:, :2].astype(np.uint8), mask[:, :2]) == pytest.approx(1, abs=1e-3)
    assert abs(median_ncc(sets[:, [0, 2]].astype(np.uint8), mask[:, :2])) < 0.05
    mask[:, 2] = False  # the unrelated image is padding
    assert median_ncc(sets.astype(np.uint8), mask) == pytest.approx(1, abs=1e-3)
    assert median_ncc(sets[:, :1].astype(np.uint8), mask[:, :1]) is None
