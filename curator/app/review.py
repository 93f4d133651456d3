"""Handlers of the view-review screens: plain functions of `Services` and widget values,
testable without a browser. No SQL and no image algorithm here."""
from __future__ import annotations

import base64
import html
import json
import os
import secrets
from concurrent.futures import ThreadPoolExecutor

from curator.app.services import Services
from curator.decisions import REASONS, DecisionError, decide, live, undo, version
from curator.previews import preview, timelapse
from curator.store import StoreError
from curator.thumbnails import missing, thumbnail
from pipeline.imageio import ImageError

PAGE = 200  # views per grid page
GRID_THUMB = 160  # long side of the grid's inlined thumbnails
OVERLAYS = ("slider", "difference", "checkerboard", "blend", "flicker")


STATUS_LABELS = {"auto": "to review", "accepted": "accepted", "rejected": "rejected",
                 "dropped": "dropped"}


def _key(row: dict, order: str):
    return (row["sort_key"], row["id"]) if order.startswith("quality") else (row["id"],)


def _rows(sv: Services, status: str, split: str, order: str, after, size: int) -> list[dict]:
    rows = sv.store.view_page(status, None if split == "any" else split, order,
                              tuple(after) if after else None, PAGE)
    for r in rows:
        r["thumb"] = thumbnail(sv.workspace, os.path.join(r["root"], r["ref_path"]),
                               r["ref_sha1"], size)
        q = "—" if r["quality"] is None else f"{r['quality']:.2f}"
        split_ = {"train": " · train", "test": " · test"}.get(r["split"], "")
        r["caption"] = f"#{r['id']} · {r['n_images']} img · ρ {q}{split_}"
    return rows


def grid_page(sv: Services, status: str, split: str, order: str, after=None,
              size: int = GRID_THUMB):
    """(gallery items, view ids, key of the last row) of one page, fetched by key."""
    rows = _rows(sv, status, split, order, after, size)
    items = [(r["thumb"], f"{STATUS_LABELS.get(r['status'], r['status'])} {r['caption']}")
             for r in rows]
    return items, [r["id"] for r in rows], (list(_key(rows[-1], order)) if rows else None)


def _tile(r: dict) -> str:
    src = ""
    if r["thumb"]:
        with open(r["thumb"], "rb") as f:
            src = "data:image/jpeg;base64," + base64.b64encode(f.read()).decode()
    label = STATUS_LABELS.get(r["status"], r["status"])
    why = html.escape(r["reason"] or "")
    return (f'<div class="amos-tile st-{r["status"]}" tabindex="0" data-view="{r["id"]}" '
            f'data-version="{r["version"] or 0}" title="{html.escape(r["caption"])} {why}">'
            f'<label class="amos-pick" title="select (shift: a range)"><input type="checkbox" '
            f'aria-label="select view {r["id"]}"></label>'
            f'<img src="{src}" alt="view {r["id"]}" loading="lazy">'
            f'<span class="amos-badge">{label}</span>'
            f'<span class="amos-cap">{html.escape(r["caption"])}</span>'
            + (f'<span class="amos-why">{why}</span>' if why else "") + "</div>")


def grid_html(sv: Services, status: str, split: str, order: str, after=None):
    """One grid page as a single HTML payload with the thumbnails inlined (data URIs), so a
    page of 200 views is one response instead of 200 file requests (~2.4 ms each from Python
    here): a status badge and the drop / reject reason on every tile, a checkbox to select
    it. Returns (html, view ids, key of the last row)."""
    rows = _rows(sv, status, split, order, after, GRID_THUMB)
    body = "".join(map(_tile, rows)) or '<p class="amos-empty">No views with this filter.</p>'
    last = list(_key(rows[-1], order)) if rows else None
    return f'<div class="amos-grid">{body}</div>', [r["id"] for r in rows], last


def bulk(sv: Services, selection: str, action: str, value: str | None = None,
         note: str | None = None, client: str | None = None) -> str:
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
        msg = act(sv, vid, action, value, note, None, client, ver)
        if msg.startswith("⚠"):
            refused.append(f"view {vid}: {msg[2:]}")
        else:
            done += 1
    verb = {"accept": "accepted", "reject": "rejected", "split": f"put in the {value} split"}
    text = f"{done} view(s) {verb.get(action, action)}"
    return text + (f"; {len(refused)} refused — " + "; ".join(refused[:3]) if refused else ".")


def _fmt(v, spec=".2f"):
    return "—" if v is None else format(v, spec)


def view_header(sv: Services, view_id: int) -> str:
    """Markdown summary of a view: identity, state, quality, reason, decisions so far."""
    v = sv.store.view(view_id)
    n_dec = len(live(sv.store.decisions(view_id)))
    reason = f" — *{v.reason}*" if v.reason else ""
    # the worst correlation of all members, failed ones included: the figure that decided
    rhos = [m.ecc_rho for m in sv.store.view_members(view_id) if m.ecc_rho is not None]
    worst = min(rhos) if rhos else None
    return (f"### View {v.id} · camera {v.camera_id}\n"
            f"**{STATUS_LABELS.get(v.status, v.status)}**{reason} · split **{v.split}** · "
            f"{v.n_images} images "
            f"(of {v.n_found} found) · worst ρ {_fmt(worst, '.3f')} · "
            f"{n_dec} decision(s) in effect")


def dropped_note(sv: Services, view_id: int) -> str:
    """For a view the pipeline dropped: why, and what would bring it back (there is nothing
    to accept or reject on it); "" for any other view."""
    v = sv.store.view(view_id)
    if v is None or v.status != "dropped":
        return ""
    fix = ("rerun `register` with `--set on_failure=image` to keep its registered images"
           if v.registered == 0 else "it is not the largest view of its camera, or too small")
    return (f"**Dropped by the pipeline** — {v.reason or 'no reason recorded'}. Nothing to "
            f"decide here; {fix}.")


def view_version(sv: Services, view_id: int | None) -> int | None:
    """The version of a view as shown now (its latest decision id; 0 before any)."""
    return None if view_id is None else version(sv.store.decisions(view_id))


def strip(sv: Services, view_id: int):
    """Thumbnails of every image of the view with its registration figures."""
    items = []
    ref_id = sv.store.view(view_id).reference_image_id
    for m in sv.store.view_members(view_id):
        thumb = thumbnail(sv.workspace, m.file, m.sha1) or missing(sv.workspace)
        tag = "ref" if m.image_id == ref_id else f"ρ {_fmt(m.ecc_rho)}"
        items.append((thumb, f"{(m.taken_at or '')[:16]} · {tag} · {m.status}"))
    return items


def member_figures(sv: Services, view_id: int, index: int) -> tuple[int, str]:
    """(image id, markdown table of its registration figures)."""
    members = sv.store.view_members(view_id)
    m = members[max(0, min(index, len(members) - 1))]
    rows = [("image", f"{m.image_id} ({m.path})"), ("taken", m.taken_at or "—"),
            ("inliers", m.inliers), ("SAD(H, I)", _fmt(m.sad, ".4f")),
            ("corner displacement", f"{_fmt(m.corner_px)} px"),
            ("ECC ρ", _fmt(m.ecc_rho, ".3f")),
            ("ECC moved corners", f"{_fmt(m.corner_err)} px"),
            ("status", m.status + (f" — {m.reason}" if m.reason else ""))]
    table = "| registration | |\n|---|---|\n" + "\n".join(f"| {k} | {v} |" for k, v in rows)
    return m.image_id, table


def overlay(sv: Services, view_id: int, image_id: int, mode: str):
    """What the comparison area shows: ("slider", (ref, warped)) or ("image", path)."""
    members = sv.store.view_members(view_id)
    ref = members[0]
    if mode == "slider":
        return "slider", (ref.file, preview(sv.store, sv.workspace, view_id, image_id, "warped"))
    return "image", preview(sv.store, sv.workspace, view_id, image_id, mode)


def mask_and_timelapse(sv: Services, view_id: int, with_timelapse: bool = False):
    """(mask overlay path, time-lapse GIF path or None)."""
    ref_id = sv.store.view(view_id).reference_image_id
    gif = timelapse(sv.store, sv.workspace, view_id) if with_timelapse else None
    return preview(sv.store, sv.workspace, view_id, ref_id, "mask"), gif


def view_page(sv: Services, view_id: int, index: int, mode: str) -> dict:
    """Everything the view page shows for one view, image and overlay mode."""
    n = len(sv.store.view_members(view_id))
    index = max(0, min(index, n - 1))
    image_id, table = member_figures(sv, view_id, index)
    try:
        kind, value = overlay(sv, view_id, image_id, mode)
        mask_path, _ = mask_and_timelapse(sv, view_id)
    except ImageError as exc:  # a file gone or broken since it was registered
        kind, value, mask_path = "image", None, None
        table = f"⚠ cannot draw this image: {exc}\n\n" + table
    return {"header": view_header(sv, view_id), "strip": strip(sv, view_id), "figures": table,
            "slider": value if kind == "slider" else None,
            "image": value if kind == "image" else None, "mask": mask_path,
            "log": decision_log(sv, view_id), "index": index}


_WARM = ThreadPoolExecutor(1, thread_name_prefix="amos-prefetch")


def prefetch(sv: Services, view_id: int | None, index: int, mode: str) -> None:
    """Render the previews and thumbnails of the view a reviewer will most likely open next,
    in the background, so pressing `a` or `j` finds it ready (cold, a view costs 100-300 ms
    of decoding and warping)."""
    def warm():
        try:
            view_page(sv, view_id, index, mode)
        except Exception:  # a warm-up that fails costs nothing: the real request reports it
            pass
    if view_id is not None:
        _WARM.submit(warm)


def act(sv: Services, view_id: int | None, action: str, value: str | None = None,
        note: str | None = None, image_id: int | None = None,
        client: str | None = None, expected: int | None = None) -> str:
    """Apply one decision as `client`, on the version `expected` of the view the reviewer
    saw (None: whatever it is now); returns a one-line message for the user."""
    if view_id is None:
        return "Open a view first."
    try:
        if action == "undo":
            state = undo(sv.store, view_id, client)
            return f"Nothing of yours to undo on view {view_id}." if state is None else \
                f"Undone: view {view_id} is {state.status}, split {state.split}."
        state = decide(sv.store, view_id, action, value, note, image_id, client, expected)
    except (DecisionError, StoreError) as exc:  # StoreError: a read-only store
        return f"⚠ {exc}"
    return {"accept": f"View {view_id} accepted.",
            "reject": f"View {view_id} rejected ({state.reason}).",
            "split": f"View {view_id} is in the {state.split} split.",
            "drop_image": f"Image {image_id} dropped from view {view_id}.",
            "restore_image": f"Image {image_id} restored to view {view_id}."}[action]


def member_index(sv: Services, view_id: int, image: str | int | None) -> int:
    """Where image `image` (an image id) sits in a view (0 = the reference); 1 when it is
    not given or not a member."""
    try:
        image_id = int(image)
    except (TypeError, ValueError):
        return 1
    ids = [m.image_id for m in sv.store.view_members(view_id)]
    return ids.index(image_id) if image_id in ids else 1


def new_reviewer_name() -> str:
    """A name for a browser that has none yet (the person may change it)."""
    return f"reviewer-{secrets.token_hex(2)}"


def deep_link(sv: Services, query: dict) -> dict | None:
    """`?view=N&image=M&overlay=X` (M: the image's place in the view, 0 = the reference) as
    {view, image, overlay}, or None when the link names no existing view (bad values are
    ignored, never an error page)."""
    try:
        vid = int(query.get("view", ""))
    except ValueError:
        return None
    if sv.store.view(vid) is None:
        return None
    try:
        image = max(0, int(query.get("image", "1")))
    except ValueError:
        image = 1
    overlay = query.get("overlay")
    return {"view": vid, "image": image,
            "overlay": overlay if overlay in OVERLAYS else "slider"}


def my_last_view(sv: Services, client: str) -> int | None:
    """The view of `client`'s latest decision still in effect (what `u` undoes), or None;
    read from the store, so it survives a reload."""
    for vid in sv.store.decided_views(client):
        if any(d.get("client") == client for d in live(sv.store.decisions(vid))):
            return vid
    return None


def neighbour(sv: Services, view_id: int | None, step: int, status: str) -> int | None:
    """The next/previous view within the current filter (or the first one)."""
    if view_id is None:
        page = sv.store.view_page(status, limit=1)
        return page[0]["id"] if page else None
    return sv.store.view_neighbour(view_id, step, status) or view_id


def view_choices() -> list[str]:
    """Reasons offered when rejecting."""
    return list(REASONS)


def decision_log(sv: Services, view_id: int) -> str:
    """The view's decisions as JSON lines (newest first), for the audit panel."""
    return "\n".join(json.dumps({k: d[k] for k in ("id", "action", "value", "note", "image_id",
                                                   "undoes", "at", "client")})
                     for d in reversed(sv.store.decisions(view_id))) or "no decisions yet"
