"""The light a frame was taken in, measured without truth: night, dim (dusk, dawn, storm),
fog (haze) or day — so an export can say how much hard light its patches hold, on a real
archive as on the synthetic one.

Two numbers per frame from a small grey decode (`light_stats`): its mean grey and its detail
(mean |Laplacian| after a 1-px blur). A static camera's view is its own yardstick: each frame
is compared with the view's daylight level (75th percentiles over its members), so a dark
street and a bright square are judged alike. Night is far below the daylight level; fog keeps
(or gains: airlight) its brightness but loses most of its detail; dim is darker than daylight
without being night.

Measured against the synthetic truth on the demo's registered views (rows truth, columns
this; dusk = truth daylight < 0.9, which often looks like day to any light meter): night 50
of 57 (6 dim, 1 day), fog 22 of 22, dusk 15 dim + 7 night of 46 (24 day), daylight 124 of
198 day and 74 dim (overcast and shaded days under a sun ~3x the sky; none night or fog).
Night frames sit at 0.27-0.56 of the daylight level (5th-90th percentile), daylight frames
above 0.67 (5th), hence night below 0.55.
"""

from __future__ import annotations

import cv2
import numpy as np

CLASSES = ("day", "dim", "fog", "night")
STATS_SIDE = 160  # px, long side of the decode the numbers are measured on
NIGHT_BELOW = 0.55  # mean grey / the view's daylight level
DIM_BELOW = 0.8
FOG_DETAIL_BELOW = 0.45  # detail / the view's daylight detail ...
FOG_BRIGHT_ABOVE = 0.6  # ... in a frame that is not dark


def light_stats(gray: np.ndarray) -> tuple[float, float]:
    """(mean grey, detail) of a grey frame decoded at about `STATS_SIDE` px."""
    g = gray.astype(np.float32)
    detail = np.abs(cv2.Laplacian(cv2.GaussianBlur(g, (0, 0), 1.0), cv2.CV_32F)).mean()
    return float(g.mean()), float(detail)


def classify(means: np.ndarray, details: np.ndarray) -> list[str | None]:
    """One class of `CLASSES` per frame of a view (None where its numbers are missing),
    each frame judged against the view's own daylight level."""
    means, details = np.asarray(means, float), np.asarray(details, float)
    ok = np.isfinite(means) & np.isfinite(details)
    if not ok.any():
        return [None] * len(means)
    level = max(np.percentile(means[ok], 75), 1.0)
    sharp = max(np.percentile(details[ok], 75), 1e-6)
    out: list[str | None] = []
    for m, d, good in zip(means / level, details / sharp, ok):
        out.append(
            None
            if not good
            else "night"
            if m < NIGHT_BELOW
            else "fog"
            if d < FOG_DETAIL_BELOW and m >= FOG_BRIGHT_ABOVE
            else "dim"
            if m < DIM_BELOW
            else "day"
        )
    return out


def of_members(members) -> list[str | None]:
    """`classify` for a view's members (objects with `mean_grey` and `detail`, e.g. the
    store's ViewMember), judged against the whole view."""
    return classify([m.mean_grey for m in members], [m.detail for m in members])
