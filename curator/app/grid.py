"""Handlers of the Views grid (triage): one page of views as one HTML payload with status
badges, reasons and selection boxes, and bulk decisions on the selection. Plain functions of
`Services`, testable without a browser."""

from __future__ import annotations

import base64
import html
import json
import os
from dataclasses import dataclass

from curator.app import review
from curator.app.services import Services
from curator.store.types import ViewTile
from curator.workspace.thumbnails import thumbnail

PAGE = 200  # views per grid page
GRID_THUMB = 160  # long side of the grid's inlined thumbnails


@dataclass(frozen=True)
class _Tile:
    view: ViewTile
    thumb: str | None  # the reference image's thumbnail file
    caption: str


def _rows(sv: Services, status: str, split: str, order: str, after, size: int) -> list[_Tile]:
    rows = sv.store.view_page(
        status, None if split == "any" else split, order, tuple(after) if after else None, PAGE
    )
    tiles = []
    for v in rows:
        thumb = thumbnail(sv.workspace, os.path.join(v.root, v.ref_path), v.ref_sha1, size)
        q = "—" if v.quality is None else f"{v.quality:.2f}"
        split_ = {"train": " · train", "test": " · test"}.get(v.split, "")
        tiles.append(_Tile(v, thumb, f"#{v.id} · {v.n_images} img · ρ {q}{split_}"))
    return tiles


def grid_page(
    sv: Services, status: str, split: str, order: str, after=None, size: int = GRID_THUMB
):
    """(gallery items, view ids, key of the last row) of one page, fetched by key."""
    rows = _rows(sv, status, split, order, after, size)
    items = [
        (t.thumb, f"{review.STATUS_LABELS.get(t.view.status, t.view.status)} {t.caption}")
        for t in rows
    ]
    return items, [t.view.id for t in rows], (list(rows[-1].view.key(order)) if rows else None)


def _tile(t: _Tile) -> str:
    v = t.view
    src = ""
    if t.thumb:
        with open(t.thumb, "rb") as f:
            src = "data:image/jpeg;base64," + base64.b64encode(f.read()).decode()
    label = review.STATUS_LABELS.get(v.status, v.status)
    why = html.escape(v.reason or "")
    return (
        f'<div class="amos-tile st-{v.status}" tabindex="0" data-view="{v.id}" '
        f'data-version="{v.version or 0}" title="{html.escape(t.caption)} {why}">'
        f'<label class="amos-pick" title="select (shift: a range)"><input type="checkbox" '
        f'aria-label="select view {v.id}"></label>'
        f'<img src="{src}" alt="view {v.id}" loading="lazy">'
        f'<span class="amos-badge">{label}</span>'
        f'<span class="amos-cap">{html.escape(t.caption)}</span>'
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
    last = list(rows[-1].view.key(order)) if rows else None
    return f'<div class="amos-grid">{body}</div>', [t.view.id for t in rows], last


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
