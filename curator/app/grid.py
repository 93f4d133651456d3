"""Handlers of the Views grid (triage): one page of views as one HTML payload with status
badges, reasons and selection boxes, and bulk decisions on the selection. Plain functions of
`Services`, testable without a browser."""

from __future__ import annotations

import base64
import html
import json
import os

from curator.app import review
from curator.app.services import Services
from curator.workspace.thumbnails import thumbnail

PAGE = 200  # views per grid page
GRID_THUMB = 160  # long side of the grid's inlined thumbnails


def _key(row: dict, order: str):
    return (row["sort_key"], row["id"]) if order.startswith("quality") else (row["id"],)


def _rows(sv: Services, status: str, split: str, order: str, after, size: int) -> list[dict]:
    rows = sv.store.view_page(
        status, None if split == "any" else split, order, tuple(after) if after else None, PAGE
    )
    for r in rows:
        r["thumb"] = thumbnail(
            sv.workspace, os.path.join(r["root"], r["ref_path"]), r["ref_sha1"], size
        )
        q = "—" if r["quality"] is None else f"{r['quality']:.2f}"
        split_ = {"train": " · train", "test": " · test"}.get(r["split"], "")
        r["caption"] = f"#{r['id']} · {r['n_images']} img · ρ {q}{split_}"
    return rows


def grid_page(
    sv: Services, status: str, split: str, order: str, after=None, size: int = GRID_THUMB
):
    """(gallery items, view ids, key of the last row) of one page, fetched by key."""
    rows = _rows(sv, status, split, order, after, size)
    items = [
        (r["thumb"], f"{review.STATUS_LABELS.get(r['status'], r['status'])} {r['caption']}")
        for r in rows
    ]
    return items, [r["id"] for r in rows], (list(_key(rows[-1], order)) if rows else None)


def _tile(r: dict) -> str:
    src = ""
    if r["thumb"]:
        with open(r["thumb"], "rb") as f:
            src = "data:image/jpeg;base64," + base64.b64encode(f.read()).decode()
    label = review.STATUS_LABELS.get(r["status"], r["status"])
    why = html.escape(r["reason"] or "")
    return (
        f'<div class="amos-tile st-{r["status"]}" tabindex="0" data-view="{r["id"]}" '
        f'data-version="{r["version"] or 0}" title="{html.escape(r["caption"])} {why}">'
        f'<label class="amos-pick" title="select (shift: a range)"><input type="checkbox" '
        f'aria-label="select view {r["id"]}"></label>'
        f'<img src="{src}" alt="view {r["id"]}" loading="lazy">'
        f'<span class="amos-badge">{label}</span>'
        f'<span class="amos-cap">{html.escape(r["caption"])}</span>'
        + (f'<span class="amos-why">{why}</span>' if why else "")
        + "</div>"
    )


def grid_html(sv: Services, status: str, split: str, order: str, after=None):
    """One grid page as a single HTML payload with the thumbnails inlined (data URIs), so a
    page of 200 views is one response instead of 200 file requests (~2.4 ms each from Python
    here): a status badge and the drop / reject reason on every tile, a checkbox to select
    it. Returns (html, view ids, key of the last row)."""
    rows = _rows(sv, status, split, order, after, GRID_THUMB)
    body = "".join(map(_tile, rows)) or '<p class="amos-empty">No views with this filter.</p>'
    last = list(_key(rows[-1], order)) if rows else None
    return f'<div class="amos-grid">{body}</div>', [r["id"] for r in rows], last


def bulk(
    sv: Services,
    selection: str,
    action: str,
    value: str | None = None,
    note: str | None = None,
    client: str | None = None,
) -> str:
    """One decision on every selected view (`selection`: JSON [[view id, version], ...] as
    the grid showed them); views that changed since are refused and named."""
    try:
        chosen = [(int(v), int(ver)) for v, ver in json.loads(selection or "[]")]
    except (ValueError, TypeError):
        return "⚠ the selection could not be read; select the views again"
    if not chosen:
        return "Select views first (the box on each tile; shift-click for a range)."
    done, refused = 0, []
    for vid, ver in chosen:
        msg = review.act(sv, vid, action, value, note, None, client, ver)
        if msg.startswith("⚠"):
            refused.append(f"view {vid}: {msg[2:]}")
        else:
            done += 1
    verb = {"accept": "accepted", "reject": "rejected", "split": f"put in the {value} split"}
    text = f"{done} view(s) {verb.get(action, action)}"
    return text + (f"; {len(refused)} refused — " + "; ".join(refused[:3]) if refused else ".")
