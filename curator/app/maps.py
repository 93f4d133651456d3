"""The embedding map of a camera (the `embed` stage's 2-D projection of every image's global
descriptor) drawn as one SVG: a point per image, coloured by appearance cluster, view, filter
verdict or time of day; clicking a point opens that image in its view (app.js)."""

from __future__ import annotations

import html
import os

from curator.app.services import Services
from curator.store.types import MapPoint
from pipeline.archive import parse_timestamp

COLOUR_BY = ("view", "cluster", "verdict", "hour")
PALETTE = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#7f7f7f",
    "#bcbd22",
    "#17becf",
)
W, H, PAD = 640, 420, 14


def _colour(p: MapPoint, by: str) -> tuple[str, str]:
    """(colour, legend label) of one point."""
    if by == "cluster":
        c = p.cluster if p.cluster is not None else -1
        return (PALETTE[c % len(PALETTE)] if c >= 0 else "#cccccc"), f"cluster {c % 10}…"
    if by == "verdict":
        return {1: ("#15803d", "sampled, passed"), 0: ("#b91c1c", "sampled, failed")}.get(
            p.passed, ("#9ca3af", "not sampled")
        )
    if by == "hour":
        # the hour its file name shows (the clock that named it), not the stored UTC time:
        # for a camera that clock is its own, or at least a fixed offset from it
        stamp = parse_timestamp(os.path.basename(p.path or "")) or "T12"
        hour = int(stamp[11:13] or 12)
        night = hour < 6 or hour >= 20
        return ("#1e3a8a", "night (20–6 h)") if night else ("#f59e0b", "day (6–20 h)")
    if p.view_id is None:
        return "#cccccc", "in no view"
    if p.view_status == "dropped":
        return "#6b7280", "in a dropped view"
    return PALETTE[p.view_id % len(PALETTE)], f"view {p.view_id}"


def camera_map(sv: Services, camera_id: str, by: str = "view") -> str:
    """The camera's map as HTML (an SVG and its legend); a note when it has none yet."""
    points = sv.store.embedding(camera_id)
    if not points:
        return (
            '<p class="amos-empty">No map for this camera yet: run the <code>embed</code> '
            "stage (Jobs tab, or <code>amos-curator embed --db DB</code>).</p>"
        )
    by = by if by in COLOUR_BY else "view"
    xs, ys = [p.x for p in points], [p.y for p in points]
    x0, x1, y0, y1 = min(xs), max(xs), min(ys), max(ys)

    def sx(x):
        return PAD + (W - 2 * PAD) * (x - x0) / ((x1 - x0) or 1)

    def sy(y):
        return H - PAD - (H - 2 * PAD) * (y - y0) / ((y1 - y0) or 1)

    dots, legend = [], {}
    for p in points:
        colour, label = _colour(p, by)
        legend.setdefault(label, colour)
        title = html.escape(
            f"image {p.image_id} · {p.taken_at or p.path} · "
            f"cluster {p.cluster} · " + (f"view {p.view_id}" if p.view_id else "in no view")
        )
        link = f' data-view="{p.view_id}" data-image="{p.image_id}"' if p.view_id else ""
        dots.append(
            f'<circle class="amos-pt" cx="{sx(p.x):.1f}" cy="{sy(p.y):.1f}" '
            f'r="4.5" fill="{colour}"{link}><title>{title}</title></circle>'
        )
    keys = "".join(
        f'<span><i style="background:{c}"></i>{html.escape(k)}</span>'
        for k, c in list(legend.items())[:12]
    )
    return (
        f'<div class="amos-map"><svg viewBox="0 0 {W} {H}" width="100%" '
        f'preserveAspectRatio="xMidYMid meet">{"".join(dots)}</svg>'
        f'<div class="amos-legend">{keys} · {len(points)} images · click a point to open '
        f"it in its view</div></div>"
    )
