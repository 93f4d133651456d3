"""Handlers of the cameras screen: the camera grid, the filter statistics with thresholds
that can be tried live (re-thresholding stored numbers, never pixels), and one camera's
sampled images with why each passed or failed."""

from __future__ import annotations

import dataclasses
import os

from curator.app.services import Services
from curator.app.text import md_text
from curator.stages.filter import judge, rethreshold
from curator.store import StoreError
from curator.workspace.thumbnails import missing, thumbnail
from pipeline.config import FieldInfo, field_info, from_dict
from pipeline.filters import FilterConfig, Thresholds
from pipeline.plots import histogram

# statistic -> (threshold field, title, log scale)
STATS = {
    "lap_var": ("min_lap_var", "Var(Laplacian) - f3 sharp", True),
    "mean_luma": ("min_mean_luma", "mean intensity - f4 not black", False),
    "sky_frac": ("max_sky_frac", "sky fraction - f1 not empty", False),
    "dyn_score": ("max_dyn_score", "moving pixels - f2 not dynamic", False),
}
SLIDERS = ("min_lap_var", "min_mean_luma", "max_sky_frac", "max_dyn_score", "min_passed")
PAGE = 200


def slider_settings() -> list[FieldInfo]:
    """The thresholds offered as sliders, with their ranges and labels (from the config)."""
    return [field_info(Thresholds, name) for name in SLIDERS]


def current_thresholds(sv: Services) -> Thresholds:
    """The thresholds the stored verdicts were made with (defaults before any filter run)."""
    return stored_config(sv).thresholds


def stored_config(sv: Services) -> FilterConfig:
    """The whole filter config the stored verdicts were made with (defaults before any)."""
    return sv.store.verdict_config() or FilterConfig()


def _config(sv: Services, values: dict) -> FilterConfig:
    """The stored filter config with only the thresholds in `values` changed (checked): its
    statistics settings (sample size ...) stay what the verdicts were made with."""
    stored = stored_config(sv)
    thresholds = from_dict(Thresholds, {**dataclasses.asdict(stored.thresholds), **values})
    return dataclasses.replace(stored, thresholds=thresholds)


def try_thresholds(sv: Services, values: dict) -> tuple[list, str]:
    """(histogram images, what these thresholds would keep) without writing anything."""
    inputs = sv.store.selection_inputs()
    cfg = _config(sv, values)
    results = judge(inputs, cfg)
    kept_now = {c.id for c in sv.store.cameras("kept")}
    kept_new = {c.camera_id for c in results if c.verdict.kept}
    stats = [s for c in inputs for s in c.stats]
    plots = [
        histogram([getattr(s, k) for s in stats], getattr(cfg.thresholds, f), title, log)
        for k, (f, title, log) in STATS.items()
    ]
    text = (
        f"With these thresholds **{len(kept_new)}** of {len(results)} cameras are kept "
        f"(now {len(kept_now)}): **+{len(kept_new - kept_now)}** come back, "
        f"**−{len(kept_now - kept_new)}** would be rejected."
    )
    return plots, text


def apply_thresholds(sv: Services, values: dict) -> str:
    """Re-decide every camera with these thresholds (stored statistics only)."""
    try:
        r = rethreshold(sv.store, _config(sv, values))
    except (StoreError, ValueError) as exc:  # ValueError: e.g. min_passed > sample_size
        return f"⚠ {exc}"
    return f"Applied: {r.summary['kept']} cameras kept, {r.summary['rejected']} rejected."


def camera_grid(sv: Services, after: str | None = None):
    """(gallery items, camera ids, last id) of one page of cameras."""
    rows = sv.store.camera_page(after, PAGE)
    items, ids = [], []
    for r in rows:
        thumb = (
            thumbnail(sv.workspace, os.path.join(r.root, r.sample_path), None)
            if r.sample_path
            else None
        )
        if thumb is None:  # no readable sample: nothing to show (items and ids stay aligned)
            continue
        mark = {"kept": "✔", "rejected": "✖"}.get(r.status, "○")
        passed = f"{r.n_passed}/{r.n_sampled}" if r.n_sampled is not None else "—"
        items.append((thumb, f"{mark} {r.id} · {passed}"))
        ids.append(r.id)
    return items, ids, (rows[-1].id if len(rows) == PAGE else None)


def camera_detail(sv: Services, camera_id: str):
    """(markdown summary, gallery of the sampled images with their numbers and verdicts)."""
    cam = sv.store.camera(camera_id)
    text = (
        f"### Camera {md_text(camera_id)}: {cam.status}\n"
        f"{md_text(cam.reason or '')}  \n"
        f"{cam.n_images} images, {cam.n_unreadable} unreadable"
    )
    items = []
    for im in sv.store.sampled_images(camera_id):
        if im.stats_error:
            continue
        verdict = "✔ pass" if im.passed else f"✖ {','.join(im.fails)}"
        dyn = "—" if im.dyn_score is None else f"{im.dyn_score:.3f}"
        items.append(
            (
                thumbnail(sv.workspace, os.path.join(cam.root, im.image.path), im.image.sha1)
                or missing(sv.workspace),
                f"{verdict} · lap {im.lap_var:.0f} · luma {im.mean_luma:.0f} · "
                f"sky {im.sky_frac:.2f} · dyn {dyn}",
            )
        )
    return text, items
