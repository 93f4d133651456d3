"""Handlers of the view-review screens: plain functions of `Services` and widget values,
testable without a browser. No SQL and no image algorithm here."""

from __future__ import annotations

import json
import secrets
import time
from collections import Counter

from curator.app.services import Services
from curator.app.text import md_text
from curator.decisions import (
    REASONS,
    DecisionError,
    decide,
    live,
    restorable,
    undo,
    version,
    why_unrestorable,
)
from curator.store import StoreError
from curator.store.types import DUPLICATE, STRUCTURE, ViewMember
from curator.workspace.previews import place_pair, preview, timelapse
from curator.workspace.thumbnails import original, strip_index, strip_sheet
from pipeline.conditions import CLASSES, of_members
from pipeline.imageio import ImageError

STRIP_THUMB = 120  # long side of the review strip's thumbnails
STATUS_LABELS = {
    "auto": "to review",
    "accepted": "accepted",
    "rejected": "rejected",
    "dropped": "dropped",
}
OVERLAYS = ("slider", "difference", "checkerboard", "blend", "flicker")


def _fmt(v, spec=".2f"):
    return "—" if v is None else format(v, spec)


def view_header(sv: Services, view_id: int, members: list[ViewMember] | None = None) -> str:
    """Markdown summary of a view: identity, state, quality, reason, decisions so far
    (`members`: the view's, when the caller has them)."""
    v = sv.store.view(view_id)
    n_dec = len(live(sv.store.decisions(view_id)))
    reason = f" — *{md_text(v.reason)}*" if v.reason else ""
    members = sv.store.view_members(view_id) if members is None else members
    # the worst intensity correlation of all members, failed ones included: the figure that
    # decided (members registered on edges have a correlation of another kind)
    rhos = [m.ecc_rho for m in members if m.ecc_rho is not None and _bar(m) != "structure"]
    worst = min(rhos) if rhos else None
    hard = sum(_bar(m) == "structure" for m in members)
    on_edges = f"; {hard} registered on edges: night, dusk, fog" if hard else ""
    n = Counter(of_members(members))
    mix = (
        " · light: " + ", ".join(f"{n[c]} {c}" for c in CLASSES if n[c])
        if any(n[c] for c in CLASSES)
        else ""
    )
    return (
        f"### View {v.id} · camera {md_text(v.camera_id)}\n"
        f"**{STATUS_LABELS.get(v.status, v.status)}**{reason} · split **{v.split}** · "
        f"{v.n_images} images "
        f"(of {v.n_found} found{on_edges})"
        f" · worst ρ {_fmt(worst, '.3f')}{mix} · "
        f"{n_dec} decision(s) in effect"
        + "".join(f"  \n{line}" for line in same_place(sv, v.camera_id)[0])
    )


def same_place(sv: Services, camera_id: str) -> tuple[list[str], str | None]:
    """(one markdown line per `places` link of the camera: the other camera, the evidence
    and a link to its view; the side-by-side of the strongest link, or None)."""
    lines, picture = [], None
    for link in sv.store.places(camera_id):
        side = "b" if link.end(camera_id) == "a" else "a"
        other, view = link.camera(side), link.view(side)
        why = (
            f"duplicate stream: {link.shared_frames} identical frames"
            if link.kind == DUPLICATE
            else f"same scene: {link.inliers} of {link.matches} matches agree"
        )
        lines.append(
            f"⚠ **Same place as camera {md_text(other)}** ({why})"
            + (f" · [open its view {view}](?view={view})" if view else "")
            + " — reject one (`same place`) or keep both in one split"
        )
        if picture is None:
            try:
                picture = place_pair(sv.store, sv.workspace, link)
            except ImageError:
                picture = None
    return lines, picture


def dropped_note(sv: Services, view_id: int) -> tuple[str, bool]:
    """For a view the pipeline dropped: why, what would bring it back (there is nothing to
    accept or reject on it), and whether a reviewer may restore it; ("", False) for any
    other view."""
    v = sv.store.view(view_id)
    if v is None or v.status != "dropped":
        return "", False
    n = restorable(sv.store, v)
    if n:
        fix = (
            f"**Restore view** keeps its {n} registered images (the failed ones stay out) "
            "and puts it back in the queue to review"
        )
    else:
        fix = why_unrestorable(v)
    why = md_text(v.reason) if v.reason else "no reason recorded"
    return f"**Dropped by the pipeline** — {why}. {fix}.", n > 0


def view_version(sv: Services, view_id: int | None) -> int | None:
    """The version of a view as shown now (its latest decision id; 0 before any)."""
    return None if view_id is None else version(sv.store.decisions(view_id))


def strip(
    sv: Services,
    view_id: int,
    size: int = STRIP_THUMB,
    members: list[ViewMember] | None = None,
    current: int | None = None,
) -> str:
    """Every image of the view in one sheet (reference first), each with a bar coloured by
    its status and its correlation and a badge for its light, the member `current` (the
    image on screen) framed (a click on it: `strip_member`)."""
    ref_id = sv.store.view(view_id).reference_image_id
    cells = []
    members = sv.store.view_members(view_id) if members is None else members
    for m, light in zip(members, of_members(members)):
        bar = "ref" if m.image_id == ref_id else _bar(m)
        label = (
            "ref"
            if bar == "ref"
            else f"{'edges' if bar == 'structure' else m.status} {_fmt(m.ecc_rho)}"
        )
        cells.append((m.file, m.sha1, bar, label, light))
    return strip_sheet(sv.workspace, view_id, cells, size, current)


def _bar(m) -> str:
    """A member's strip colour: its status, or "structure" for one registered on edges
    (the illumination-robust path: night, dusk, fog), so a view's condition mix shows."""
    return "structure" if m.status == "ok" and m.method == STRUCTURE else m.status


def strip_member(sv: Services, view_id: int, click_xy, size: int = STRIP_THUMB) -> int:
    """The member index a click on the strip sheet at pixel `click_xy` points at."""
    return strip_index(click_xy, size, len(sv.store.view_members(view_id)))


def member_figures(
    sv: Services, view_id: int, index: int, members: list[ViewMember] | None = None
) -> tuple[int, str]:
    """(image id, markdown table of its registration figures, headed by its place in the
    strip: "image 3 of 25")."""
    members = sv.store.view_members(view_id) if members is None else members
    index = max(0, min(index, len(members) - 1))
    m = members[index]
    rows = [
        ("image", f"{index + 1} of {len(members)}: id {m.image_id} ({md_text(m.path)})"),
        ("taken", m.taken_at or "—"),
        ("inliers", m.inliers),
        ("SAD(H, I)", _fmt(m.sad, ".4f")),
        ("corner displacement", f"{_fmt(m.corner_px)} px"),
        ("ECC ρ", _fmt(m.ecc_rho, ".3f")),
        ("ECC moved corners", f"{_fmt(m.corner_err)} px"),
        ("status", m.status + (f" — {md_text(m.reason)}" if m.reason else "")),
    ]
    table = "| registration | |\n|---|---|\n" + "\n".join(f"| {k} | {v} |" for k, v in rows)
    return m.image_id, table


def overlay(
    sv: Services, view_id: int, image_id: int, mode: str, members: list[ViewMember] | None = None
):
    """What the comparison area shows: ("slider", (ref, warped)) or ("image", path)."""
    members = sv.store.view_members(view_id) if members is None else members
    ref = members[0]
    if mode == "slider":
        return "slider", (
            original(sv.workspace, ref.file, ref.sha1),
            preview(sv.store, sv.workspace, view_id, image_id, "warped", members),
        )
    return "image", preview(sv.store, sv.workspace, view_id, image_id, mode, members)


def mask_and_timelapse(
    sv: Services,
    view_id: int,
    with_timelapse: bool = False,
    members: list[ViewMember] | None = None,
):
    """(mask overlay path, time-lapse GIF path or None)."""
    ref_id = sv.store.view(view_id).reference_image_id
    gif = timelapse(sv.store, sv.workspace, view_id) if with_timelapse else None
    return preview(sv.store, sv.workspace, view_id, ref_id, "mask", members), gif


def view_page(sv: Services, view_id: int, index: int, mode: str) -> dict:
    """Everything the view page shows for one view, image and overlay mode."""
    members = sv.store.view_members(view_id)  # read once: every part below shows them
    index = max(0, min(index, len(members) - 1))
    image_id, table = member_figures(sv, view_id, index, members)
    try:
        kind, value = overlay(sv, view_id, image_id, mode, members)
        mask_path, _ = mask_and_timelapse(sv, view_id, members=members)
    except ImageError as exc:  # a file gone or broken since it was registered
        kind, value, mask_path = "image", None, None
        table = f"⚠ cannot draw this image: {exc}\n\n" + table
    return {
        "header": view_header(sv, view_id, members),
        "strip": strip(sv, view_id, members=members, current=index),
        "figures": table,
        "slider": value if kind == "slider" else None,
        "image": value if kind == "image" else None,
        "mask": mask_path,
        "place": same_place(sv, sv.store.view(view_id).camera_id)[1],
        "log": decision_log(sv, view_id),
        "index": index,
    }


def act(
    sv: Services,
    view_id: int | None,
    action: str,
    value: str | None = None,
    note: str | None = None,
    image_id: int | None = None,
    client: str | None = None,
    expected: int | None = None,
) -> str:
    """Apply one decision as `client`, on the version `expected` of the view the reviewer
    saw (None: whatever it is now); returns a one-line message for the user."""
    if view_id is None:
        return "Open a view first."
    try:
        if action == "undo":
            state = undo(sv.store, view_id, client)
            return (
                f"Nothing of yours to undo on view {view_id}."
                if state is None
                else f"Undone: view {view_id} is "
                f"{STATUS_LABELS.get(state.status, state.status)}, split {state.split}."
            )
        state = decide(sv.store, view_id, action, value, note, image_id, client, expected)
    except (DecisionError, StoreError) as exc:  # StoreError: a read-only store
        return f"⚠ {md_text(exc)}"  # it may quote a reason or another reviewer's name
    return {
        "accept": f"View {view_id} accepted.",
        "reject": f"View {view_id} rejected ({md_text(state.reason)}).",
        "split": f"View {view_id} is in the {state.split} split.",
        "drop_image": f"Image {image_id} dropped from view {view_id}.",
        "restore_image": f"Image {image_id} restored to view {view_id}.",
        "restore_view": f"View {view_id} restored; it is back in the queue to review.",
    }[action]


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
        vid = int(str(query.get("view", ""))[:20])
    except ValueError:
        return None
    if not 0 < vid < 2**63 or sv.store.view(vid) is None:  # SQLite's integers are 64-bit
        return None
    try:
        image = min(max(0, int(str(query.get("image", "1"))[:20])), 10**6)
    except ValueError:
        image = 1
    overlay = query.get("overlay")
    return {"view": vid, "image": image, "overlay": overlay if overlay in OVERLAYS else "slider"}


def my_last_view(sv: Services, client: str) -> int | None:
    """The view of `client`'s latest decision still in effect (what `u` undoes), or None;
    read from the store, so it survives a reload."""
    for vid in sv.store.decided_views(client):
        if any(d.client == client for d in live(sv.store.decisions(vid))):
            return vid
    return None


def neighbour(
    sv: Services, view_id: int | None, step: int, status: str, client: str | None = None
) -> int | None:
    """The next/previous view within the current filter (or the first one). With leases on
    (`serve --lease`) and a `client`, views handed to another reviewer are skipped and the
    one returned is leased to `client`."""
    if sv.lease_s > 0 and client and not sv.read_only:
        got = sv.store.claim_view(
            0 if view_id is None else view_id, step, status, client, time.time(), sv.lease_s
        )
        return got or view_id
    if view_id is None:
        page = sv.store.view_page(status, limit=1)
        return page[0].id if page else None
    return sv.store.view_neighbour(view_id, step, status) or view_id


def view_choices() -> list[str]:
    """Reasons offered when rejecting."""
    return list(REASONS)


def decision_log(sv: Services, view_id: int) -> str:
    """The view's decisions as JSON lines (newest first), for the audit panel."""
    return (
        "\n".join(
            json.dumps(
                {
                    k: getattr(d, k)
                    for k in ("id", "action", "value", "note", "image_id", "undoes", "at", "client")
                }
            )
            for d in reversed(sv.store.decisions(view_id))
        )
        or "no decisions yet"
    )
