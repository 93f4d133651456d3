"""Handlers of the overview screen: what to do next, the pipeline funnel with its numbers,
counts per status and per reviewer, and what ran when (stages, exports, training runs)."""

from __future__ import annotations

import datetime as dt
import html
import json

import pandas as pd

from curator.app.services import Services
from curator.app.text import md_text
from curator.report.conditions import COLUMNS, condition_funnel
from curator.report.summary import funnel

FUNNEL = ("cameras", "kept cameras", "views found", "registered", "accepted")


def funnel_values(sv: Services) -> list[tuple[str, int]]:
    """The thesis' pipeline figure as numbers: cameras -> kept -> views -> registered ->
    accepted."""
    f = funnel(sv.store)
    counts = sv.store.status_counts()
    values = (
        f["cameras"],
        f["kept_cameras"],
        f["views_kept"],
        f["views_registered"],
        counts["views"].get("accepted", 0),
    )
    return list(zip(FUNNEL, values))


def funnel_html(sv: Services) -> str:
    """The funnel as labelled bars: every bar carries its number, a zero bar stays visible."""
    rows = funnel_values(sv)
    top = max([n for _, n in rows] + [1])
    bars = "".join(
        f'<div class="amos-bar"><span class="amos-bar-label">{html.escape(name)}</span>'
        f'<span class="amos-bar-track"><span class="amos-bar-fill" '
        f'style="width:{max(0.5, 100 * n / top):.1f}%"></span></span>'
        f'<b class="amos-bar-n">{n}</b></div>'
        for name, n in rows
    )
    return f'<div class="amos-funnel">{bars}</div>'


def conditions_table(sv: Services) -> pd.DataFrame:
    """With `serve --truth`: the per-condition funnel of `report --truth`, one row per
    condition, the recall last (empty without truth or views)."""
    if not sv.truth or not sv.store.views():
        return pd.DataFrame()
    rows = condition_funnel(sv.store, sv.truth)
    return pd.DataFrame(
        [
            {
                "condition": c,
                **{k.replace("_", " "): r[k] for k in COLUMNS},
                "error px (median / p95)": "—"
                if r["err_median_px"] is None
                else f"{r['err_median_px']:.3f} / {r['err_p95_px']:.3f}",
                "recall": None if r["recall"] is None else round(r["recall"], 2),
            }
            for c, r in rows.items()
        ]
    )


def next_step(sv: Services) -> str:
    """One line saying what to do now, with a link to the screen where it is done."""
    counts = sv.store.status_counts()
    cams, views = counts["cameras"], counts["views"]
    to_review = sv.store.view_count("to review")
    if not cams:
        return (
            "**Start:** ingest an archive (`amos-curator run-all ARCHIVE --db DB`, or the "
            "[Jobs tab](?tab=jobs))."
        )
    if cams.get("pending"):
        return (
            f"**Next:** {cams['pending']} cameras are not filtered yet: run `filter` "
            "([Jobs tab](?tab=jobs))."
        )
    if not views:
        return (
            "**Next:** cluster and register the kept cameras (`cluster`, `views`, "
            "`register` in the [Jobs tab](?tab=jobs))."
        )
    if to_review:
        first = sv.store.view_page("to review", limit=1)[0].id
        return (
            f"**Next: {to_review} views to review** — [open the first one](?view={first})"
            " and press `a` to accept or `r` to reject (`?` lists every key)."
        )
    if not sv.store.exports():
        return (
            "**Next:** every view is decided: export AMOS Patches ([Jobs tab](?tab=jobs), "
            "`export`)."
        )
    return (
        "**Next:** every view is decided and exported: train a descriptor "
        "([Train tab](?tab=train))."
    )


def counts_markdown(sv: Services) -> str:
    """Counts per status of cameras and views, and decisions per reviewer."""
    c = sv.store.status_counts()
    cams = " · ".join(f"{k} **{v}**" for k, v in sorted(c["cameras"].items()))
    views = " · ".join(f"{k} **{v}**" for k, v in sorted(c["views"].items()))
    people = " · ".join(f"{md_text(k)} **{v}**" for k, v in sv.store.reviewer_counts().items())
    return (
        f"**Cameras:** {cams or 'none'}  \n**Views:** {views or 'none'}  \n"
        f"**Decisions by reviewer:** {people or 'none yet'}"
    )


def _seconds(start: str | None, end: str | None) -> str:
    try:
        s = (dt.datetime.fromisoformat(end) - dt.datetime.fromisoformat(start)).total_seconds()
    except (TypeError, ValueError):
        return ""
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.1f} min"


def runs_table(sv: Services) -> pd.DataFrame:
    """The latest stage runs with when, how long, what they did, and the settings used."""
    rows = []
    for r in sv.store.stage_runs():
        rows.append(
            {
                "stage": r.stage,
                "finished": r.finished_at,
                "took": _seconds(r.started_at, r.finished_at),
                "result": ", ".join(f"{k} {v}" for k, v in r.summary.items()),
                "config": _short(json.dumps(r.config)),
            }
        )
    return pd.DataFrame(rows, columns=["stage", "finished", "took", "result", "config"])


def outputs_table(sv: Services) -> pd.DataFrame:
    """Exports and training runs, newest first: where they are and what they hold."""
    rows = [
        {
            "what": "export",
            "when": e.created_at,
            "where": e.path,
            "result": ", ".join(f"{k} {v}" for k, v in e.counts.items()),
        }
        for e in sv.store.exports()
    ]
    for r in sv.store.runs():
        ev = ((r.summary or {}).get("eval") or {}).get("model") or {}
        rows.append(
            {
                "what": f"training run #{r.id} ({r.state})",
                "when": dt.datetime.fromtimestamp(r.updated_at or 0).isoformat(timespec="seconds"),
                "where": r.run_dir,
                "result": ", ".join(f"{k} {100 * v:.2f}" for k, v in ev.items()),
            }
        )
    return pd.DataFrame(rows, columns=["what", "when", "where", "result"])


def _short(text: str, n: int = 90) -> str:
    return text if len(text) <= n else text[: n - 1] + "…"
