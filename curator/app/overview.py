"""Handlers of the overview screen: the pipeline funnel, counts, and what ran when."""
from __future__ import annotations

import json

import pandas as pd

from curator.app.services import Services
from curator.report import views_report

FUNNEL = ("cameras", "kept cameras", "views found", "registered", "accepted")


def funnel(sv: Services) -> pd.DataFrame:
    """The thesis' pipeline figure as numbers: cameras -> kept -> views -> registered ->
    accepted (one row per stage, for a bar plot)."""
    f = views_report(sv.store)["funnel"]
    counts = sv.store.status_counts()
    values = (f["cameras"], f["kept_cameras"], f["views_kept"], f["views_registered"],
              counts["views"].get("accepted", 0))
    return pd.DataFrame({"stage": list(FUNNEL), "count": list(values)})


def counts_markdown(sv: Services) -> str:
    """Counts per status of cameras and views."""
    c = sv.store.status_counts()
    cams = " · ".join(f"{k} **{v}**" for k, v in sorted(c["cameras"].items()))
    views = " · ".join(f"{k} **{v}**" for k, v in sorted(c["views"].items()))
    return f"**Cameras:** {cams or 'none'}  \n**Views:** {views or 'none'}"


def runs_table(sv: Services) -> pd.DataFrame:
    """The latest stage runs with when, what they did, and the settings they used."""
    rows = []
    for r in sv.store.stage_runs():
        summary = json.loads(r["summary_json"] or "{}")
        rows.append({"stage": r["stage"], "finished": r["finished_at"],
                     "result": ", ".join(f"{k} {v}" for k, v in summary.items()),
                     "config": _short(r["config_json"])})
    return pd.DataFrame(rows, columns=["stage", "finished", "result", "config"])


def _short(text: str, n: int = 90) -> str:
    return text if len(text) <= n else text[: n - 1] + "…"
