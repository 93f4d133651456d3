"""Which views an export puts in training and which in test: the reviewer's split, or
(nothing reviewed) a seeded hold-out of whole places; a place never straddles the split.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from curator.store import Store
from curator.store.types import Place, View
from pipeline.config import ConfigError


class LeakError(ConfigError):
    """A test view films a place that is also in training."""


def place_of(links: list[Place]) -> Callable[[str], str]:
    """camera id -> its place (a function): the smallest camera id it is linked to through
    `places` links, directly or not (a camera without links is its own place)."""
    parent: dict[str, str] = {}

    def find(c: str) -> str:
        while parent.get(c, c) != c:
            c = parent[c]
        return c

    for link in links:
        a, b = find(link.camera_a), find(link.camera_b)
        if a != b:
            parent[max(a, b)] = min(a, b)
    root = {c: find(c) for c in parent}
    return lambda camera_id: root.get(camera_id, camera_id)


def select_views(store: Store, cfg) -> tuple[list[View], list[View], str]:
    """(train views, test views, a note on how they were chosen). A test view whose place
    (camera, or cameras linked by `places`) also has a train view is a LeakError unless
    `allow_leak`."""
    views = store.usable_views()
    place = place_of(store.places())
    reviewed = [v for v in views if v.status in ("accepted", "rejected") or v.split != "none"]
    if reviewed:
        test = [v for v in views if v.split == "test" and v.status != "rejected"]
        train = [v for v in views if v.status == "accepted" and v.split != "test"]
        note = f"reviewed: {len(train)} accepted train views, {len(test)} test views"
        if cfg.train_views == "all":  # and every view nobody reviewed, as the queue has them
            rejected = {c.id for c in store.cameras("rejected")}
            more = [
                v
                for v in views
                if v.status not in ("accepted", "rejected")
                and v.split == "none"
                and v.camera_id not in rejected
            ]
            train = sorted(train + more, key=lambda v: v.id)
            note += f", and {len(more)} train views nobody reviewed (train_views=all)"
    else:
        # a camera rejected since its views were made (an Apply) is out, as in the queue
        rejected = {c.id for c in store.cameras("rejected")}
        views = [v for v in views if v.camera_id not in rejected]
        held = held_out(views, cfg.test_views, cfg.seed, cfg.test_share, place)
        train = [v for v in views if v.id not in held]
        test = [v for v in views if v.id in held]
        note = (
            f"nothing was reviewed: all {len(views)} registered views exported "
            f"({len(held)} held out as test by seed {cfg.seed})"
        )
    trained = {place(v.camera_id): v for v in train}
    leaks = [(v, trained[place(v.camera_id)]) for v in test if place(v.camera_id) in trained]
    if leaks and not cfg.allow_leak:
        t, v = leaks[0]
        raise LeakError(
            f"{len(leaks)} test view(s) film a place that is also in training: view {t.id} "
            f"(camera {t.camera_id}) and train view {v.id} (camera {v.camera_id}) "
            f"{'are one camera' if t.camera_id == v.camera_id else 'are linked by places'}; "
            "put both in one split or reject one in the app, or --set allow_leak=true"
        )
    return train, test, note + (f"; {len(leaks)} test views leak (allow_leak)" if leaks else "")


def held_out(
    views: list[View],
    n: int,
    seed: int,
    share: float = 0.1,
    place: Callable[[str], str] = lambda camera_id: camera_id,
) -> set[int]:
    """Ids of the views held out as test when nothing was reviewed: about `n` (-1: `share`
    of them, at least 1 of 2 or more) drawn by `seed`, each with every other view of its
    place (its camera, and cameras linked to it: `place` maps a camera to it; split
    between train and test they leak): places in the order their views were drawn, while
    they fit in `n` (the first always), never all views."""
    if n < 0:
        n = max(1, round(share * len(views))) if len(views) >= 2 else 0
    if not views or not n:
        return set()
    picked = (
        np.random.default_rng(seed)
        .choice([v.id for v in views], min(n, len(views)), replace=False)
        .tolist()
    )
    where = {v.id: place(v.camera_id) for v in views}
    groups: dict[str, set[int]] = {}
    for v in views:
        groups.setdefault(where[v.id], set()).add(v.id)
    held: set[int] = set()
    for vid in picked:
        group = groups[where[vid]]
        if held and len(held | group) > n:
            continue
        held |= group
    return held if len(held) < len(views) else set()
