"""Manual review decisions (thesis: "Manual Pruning"): accept, reject with a reason, choose the
train/test split, drop or restore single images, undo. Every action is appended to the
`decisions` table at once; a view's reviewed state is always the replay of that log, so an
undo is just another row and nothing is ever overwritten."""
from __future__ import annotations

from dataclasses import dataclass

from curator.store import Store, View, now

REASONS = ("dynamic", "sky", "duplicate", "same place", "misregistered", "other")
SPLITS = ("train", "test", "none")


class DecisionError(ValueError):
    """A decision that cannot be taken (unknown view, bad reason, dropped view ...)."""


@dataclass(frozen=True)
class ViewState:
    """What the decisions of a view add up to."""

    status: str        # auto / accepted / rejected
    reason: str | None
    split: str
    excluded: frozenset[int]


def replay(history: list[dict]) -> ViewState:
    """Fold a view's decisions (oldest first) into its state; undone rows are skipped."""
    undone = {d["undoes"] for d in history if d["action"] == "undo"}
    status, reason, split, excluded = "auto", None, "none", set()
    for d in history:
        if d["id"] in undone or d["action"] == "undo":
            continue
        if d["action"] == "accept":
            status, reason = "accepted", None
        elif d["action"] == "reject":
            status, reason = "rejected", d["value"] + (f": {d['note']}" if d["note"] else "")
        elif d["action"] == "split":
            split = d["value"]
        elif d["action"] == "drop_image":
            excluded.add(d["image_id"])
        elif d["action"] == "restore_image":
            excluded.discard(d["image_id"])
    return ViewState(status, reason, split, frozenset(excluded))


def _fold(history):
    s = replay(history)
    return {"status": s.status, "reason": s.reason, "split": s.split, "excluded": s.excluded}


def _check_view(store: Store, view_id: int) -> View:
    view = store.view(view_id)
    if view is None:
        raise DecisionError(f"no view {view_id}")
    if view.status == "dropped":
        raise DecisionError(f"view {view_id} was dropped by the pipeline "
                            f"({view.reason}); it cannot be reviewed")
    return view


def decide(store: Store, view_id: int, action: str, value: str | None = None,
           note: str | None = None, image_id: int | None = None,
           client: str | None = None) -> ViewState:
    """Record one decision and return the view's new state."""
    _check_view(store, view_id)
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
    if action not in ("accept", "reject", "split", "drop_image", "restore_image"):
        raise DecisionError(f"unknown action {action!r}")
    row = {"action": action, "value": value, "note": (note or "").strip() or None,
           "image_id": image_id, "at": now(), "client": client}
    store.record_decision(view_id, lambda history: row, _fold)
    return replay(store.decisions(view_id))


def undo(store: Store, view_id: int, client: str | None = None) -> ViewState | None:
    """Undo the view's latest decision that is still in effect; None if there is none."""
    _check_view(store, view_id)

    def make_row(history):
        undone = {d["undoes"] for d in history if d["action"] == "undo"}
        live = [d for d in history if d["action"] != "undo" and d["id"] not in undone]
        if not live:
            return None
        return {"action": "undo", "undoes": live[-1]["id"], "at": now(), "client": client}

    if store.record_decision(view_id, make_row, _fold) is None:
        return None
    return replay(store.decisions(view_id))
