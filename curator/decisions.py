"""Manual review decisions (thesis: "Manual Pruning"): accept, reject with a reason, choose the
train/test split, drop or restore single images, restore a view the pipeline dropped, undo.
Every action is appended to the `decisions` table at once; a view's reviewed state is always
the replay of that log, so an undo is just another row and nothing is ever overwritten."""

from __future__ import annotations

from curator.store import Store, View, now
from curator.store.types import Decision, ViewState

REASONS = ("dynamic", "sky", "duplicate", "same place", "misregistered", "other")
SPLITS = ("train", "test", "none")


class DecisionError(ValueError):
    """A decision that cannot be taken (unknown view, bad reason, dropped view ...)."""


class StaleDecision(DecisionError):
    """The view changed since the reviewer saw it; the message says who did what."""


def version(history: list[Decision]) -> int:
    """A view's version: the id of its latest decision (0 before any). A decision made on
    what a reviewer saw carries the version they saw."""
    return history[-1].id if history else 0


def live(history: list[Decision]) -> list[Decision]:
    """The decisions still in effect (not undos, not undone), oldest first."""
    undone = {d.undoes for d in history if d.action == "undo"}
    return [d for d in history if d.action != "undo" and d.id not in undone]


def _describe(d: Decision) -> str:
    what = d.action + (f" {d.value}" if d.value else "")
    return f"{d.client or 'someone'} {what} at {d.at}"


def _check_version(history: list[Decision], expected: int | None) -> None:
    if expected is not None and version(history) != expected:
        raise StaleDecision(
            f"the view changed since you opened it: {_describe(history[-1])}; "
            "it now shows the new state"
        )


def replay(history: list[Decision]) -> ViewState:
    """Fold a view's decisions (oldest first) into its state; undone rows are skipped.

    A view the pipeline dropped starts from that drop (its reason is kept in the restore row),
    so undoing the restore drops it again."""
    restores = [d for d in history if d.action == "restore_view"]
    status, reason, split, excluded = "auto", None, "none", set()
    registered = None
    if restores:
        status, reason, registered = "dropped", restores[0].value, 0
    for d in live(history):
        if d.action == "restore_view":
            status, reason, registered = "auto", None, 1
        elif status == "dropped":
            continue  # nothing else counts on a dropped view
        elif d.action == "accept":
            status, reason = "accepted", None
        elif d.action == "reject":
            status, reason = "rejected", d.value + (f": {d.note}" if d.note else "")
        elif d.action == "split":
            split = d.value
        elif d.action == "drop_image":
            excluded.add(d.image_id)
        elif d.action == "restore_image":
            excluded.discard(d.image_id)
    return ViewState(status, reason, split, frozenset(excluded), registered)


def restorable(store: Store, view: View) -> int:
    """How many registered images a dropped view would keep if restored (0: it cannot be:
    it was never registered, or none of its images besides the reference passed ECC)."""
    if view.status != "dropped":
        return 0
    ok = [m for m in store.view_members(view.id) if m.status == "ok" and m.H_refined is not None]
    return len(ok) if len(ok) >= 2 else 0


def why_unrestorable(view: View) -> str:
    """Why a dropped view cannot be restored, and what would bring it back."""
    if view.registered == 0:
        return (
            "none of its images registered; rerun `register` with other settings "
            "(`--set on_failure=image`, `--set ecc.min_rho=...`)"
        )
    return "it was never registered: it is not the largest view of its camera, or too small"


def _check_view(store: Store, view_id: int, action: str = "") -> View:
    view = store.view(view_id)
    if view is None:
        raise DecisionError(f"no view {view_id}")
    if action == "restore_view":
        if view.status != "dropped":
            raise DecisionError(f"view {view_id} is not dropped; nothing to restore")
        if not restorable(store, view):
            raise DecisionError(
                f"view {view_id} cannot be restored: none of its images "
                f"was registered ({view.reason})"
            )
    elif view.status == "dropped":
        fix = (
            "restore it first"
            if restorable(store, view)
            else f"nothing can be decided on it: {why_unrestorable(view)}"
        )
        raise DecisionError(f"view {view_id} was dropped by the pipeline ({view.reason}); {fix}")
    return view


def decide(
    store: Store,
    view_id: int,
    action: str,
    value: str | None = None,
    note: str | None = None,
    image_id: int | None = None,
    client: str | None = None,
    expected: int | None = None,
) -> ViewState:
    """Record one decision and return the view's new state. With `expected` (the version
    the reviewer saw) a view that changed meanwhile is refused (`StaleDecision`)."""
    view = _check_view(store, view_id, action)
    if action == "restore_view":
        value = view.reason or "dropped by the pipeline"  # what undoing it brings back
    if action == "reject" and value not in REASONS:
        raise DecisionError(f"reject needs a reason, one of: {', '.join(REASONS)}")
    if action == "reject" and value == "other" and not (note or "").strip():
        raise DecisionError("reason 'other' needs a note saying why")
    if action == "split" and value not in SPLITS:
        raise DecisionError(f"split must be one of: {', '.join(SPLITS)}")
    if action in ("drop_image", "restore_image"):
        members = {m.image_id for m in store.view_members(view_id)}
        if image_id not in members:
            raise DecisionError(f"image {image_id} is not in view {view_id}")
    if action not in ("accept", "reject", "split", "drop_image", "restore_image", "restore_view"):
        raise DecisionError(f"unknown action {action!r}")
    row = Decision(
        None,
        view_id,
        action,
        value=value,
        note=(note or "").strip() or None,
        image_id=image_id,
        at=now(),
        client=client,
    )

    def make_row(history):
        _check_version(history, expected)  # under the write lock: no race
        return row

    store.record_decision(view_id, make_row, replay)
    return replay(store.decisions(view_id))


def undo(
    store: Store, view_id: int, client: str | None = None, expected: int | None = None
) -> ViewState | None:
    """Undo `client`'s latest decision on the view that is still in effect (None if there is
    none). Refused when someone else decided on the view after it: undoing would silently
    change what they decided on top of."""
    if store.view(view_id) is None:
        raise DecisionError(f"no view {view_id}")

    def make_row(history):
        _check_version(history, expected)
        effective = live(history)
        mine = [d for d in effective if d.client == client]
        if not mine:
            return None
        later = [d for d in effective if d.id > mine[-1].id]
        if later:
            raise DecisionError(
                f"not undone: {_describe(later[-1])} after your "
                f"{mine[-1].action}; undo theirs first or decide again"
            )
        return Decision(None, view_id, "undo", undoes=mine[-1].id, at=now(), client=client)

    if store.record_decision(view_id, make_row, replay) is None:
        return None
    return replay(store.decisions(view_id))
