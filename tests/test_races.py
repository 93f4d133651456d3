"""Stages racing with reviewers: a `views` or `register` run reads the reviewed views when it
starts, and a decision may land while it computes. Whatever the interleaving, every view's
state stays the replay of its decision log, and the stage finishes."""

import threading
import time

import pytest

from curator.decisions import decide, replay
from curator.executors.local import ProcessExecutor
from curator.stages.register import RegisterConfig
from curator.stages.registry import run_stage
from curator.stages.views import ViewsConfig
from curator.store import Store
from pipeline.viewpoints import ViewpointConfig
from tests.conftest import copy_store


@pytest.fixture
def store(views_store, tmp_path):
    return copy_store(views_store[0], str(tmp_path / "s.db"))


def decide_all_but(store: Store, keep: list[int]) -> None:
    """Accept every view but `keep` before the stage starts: the stage skips them, so only
    the views (cameras) the race is about are computed again."""
    for v in store.views():
        if v.id not in keep and v.status == "auto":
            decide(store, v.id, "accept", client="earlier")


def assert_states_are_replays(store: Store) -> None:
    for v in store.views():
        history = store.decisions(v.id)
        if history:
            s = replay(history)
            assert (v.status, v.split) == (s.status, s.split), f"view {v.id}"


def decide_during_first_save(store: Store, method: str, decisions):
    """Make `decisions(reviewer_store)` land, from another connection, just before the stage
    writes its first unit: the reviewer decided while the stage was computing."""
    original = getattr(store, method)
    fired = []

    def wrapped(*args, **kw):
        if not fired:
            fired.append(decisions(Store(store.path)))
        return original(*args, **kw)

    setattr(store, method, wrapped)
    return fired


def test_a_register_run_never_undoes_a_decision_made_while_it_ran(store):
    usable = [v.id for v in store.usable_views()][:6]
    decide_all_but(store, usable)
    accepted, rejected = usable[::3], usable[1::3]

    def review(other):
        for v in accepted:
            decide(other, v, "accept", client="r1")
        for v in rejected:
            decide(other, v, "reject", "sky", client="r1")
        return True

    fired = decide_during_first_save(store, "save_registration", review)
    with ProcessExecutor(2) as ex:  # another fingerprint: every view is registered again
        run_stage(store, "register", RegisterConfig(min_images=9), executor=ex)
    assert fired
    assert {store.view(v).status for v in accepted} == {"accepted"}  # was "auto" for some
    assert {store.view(v).status for v in rejected} == {"rejected"}
    assert_states_are_replays(store)
    assert set(accepted) <= {v.id for v in store.views("accepted")}
    assert usable[2] in {v.id for v in store.views("auto")}  # undecided: registered again


def test_a_views_run_keeps_cameras_decided_on_while_it_ran(store):
    before = {v.id: v.camera_id for v in store.views()}
    one_per_camera = {}
    for vid, cam in before.items():
        one_per_camera.setdefault(cam, vid)
    racing = sorted(one_per_camera)[:2]  # the other cameras are reviewed before it starts
    decide_all_but(store, [v for v, c in before.items() if c in racing])
    one_per_camera = {c: one_per_camera[c] for c in racing}

    def review(other):
        for v in one_per_camera.values():
            decide(other, v, "accept", client="r1")
        return True

    fired = decide_during_first_save(store, "save_views", review)
    changed = ViewsConfig(viewpoints=ViewpointConfig(min_inliers=ViewpointConfig().min_inliers + 1))
    with ProcessExecutor(2) as ex:  # used to fail: FOREIGN KEY constraint failed
        run_stage(store, "views", changed, executor=ex)
    assert fired
    assert {v.id: v.camera_id for v in store.views()} == before  # every decided camera kept
    assert set(one_per_camera.values()) <= {v.id for v in store.views("accepted")}
    assert_states_are_replays(store)


def test_decisions_in_a_loop_beside_a_register_run(store):
    """Real concurrency: one thread decides as fast as it can while the stage runs."""
    usable = [v.id for v in store.usable_views()][:4]
    decide_all_but(store, usable)
    stop, errors = threading.Event(), []

    def reviewer():
        other = Store(store.path)
        k = 0
        while not stop.is_set() and k < 5000:
            try:
                decide(
                    other,
                    usable[k % len(usable)],
                    ("accept", "reject")[k % 2],
                    "sky" if k % 2 else None,
                    client="loop",
                )
            except Exception as exc:  # noqa: BLE001 - the test reports any failure
                errors.append(exc)
            k += 1
            time.sleep(0.005)

    t = threading.Thread(target=reviewer)
    t.start()
    try:
        run_stage(store, "register", RegisterConfig(min_images=8))
    finally:
        stop.set()
        t.join()
    assert not errors
    assert_states_are_replays(store)
