"""What `amos-curator report --truth` adds: every accuracy section against a synthetic
archive's `truth.json`, as data (`accuracy`) and as text (`format_accuracy`)."""

from __future__ import annotations

from curator.report.conditions import (
    condition_funnel,
    format_condition_funnel,
    format_light_table,
    light_table,
)
from curator.report.sky import format_sky_report, sky_report
from curator.report.truth import (
    format_overlay_report,
    format_places_report,
    format_report,
    format_views_report,
    overlay_report,
    places_report,
    selection_report,
    views_report,
)
from curator.store import Store


def accuracy(store: Store, truth: dict) -> dict:
    """Camera selection, views, the per-condition funnel, light, overlays, places and sky
    against the truth (the view sections are None before the views stage ran)."""
    has_views = bool(store.views())
    out = selection_report(store, truth)
    out["views"] = views_report(store, truth) if has_views else None
    out["conditions"] = condition_funnel(store, truth) if has_views else None
    out["light"] = light_table(store, truth) if has_views else None
    out["overlays"] = overlay_report(store, truth)
    out["places"] = places_report(store, truth)
    out["sky"] = sky_report(store, truth)
    return out


def format_accuracy(acc: dict) -> str:
    """The accuracy sections as the report prints them."""
    parts = [format_report(acc)]
    if acc["views"]:
        parts += [
            format_views_report(acc["views"]),
            format_condition_funnel(acc["conditions"]),
            format_light_table(acc["light"]),
        ]
    parts += [
        format_overlay_report(acc["overlays"]),
        format_places_report(acc["places"]),
        format_sky_report(acc["sky"]),
    ]
    return "\n".join(parts)
