"""Review decisions: every path, undo, persistence, and two writers deciding at once."""

import threading
import time

import pytest

from curator.decisions import DecisionError, decide, replay, restorable, undo
from curator.stages.registry import run_stage
from curator.store import Store
from tests.conftest import register_strictly


@pytest.fixture
def store(views_copy):
    return Store(views_copy)


def reviewable(store):
    return [v.id for v in store.view_page("to review")]


def test_accept_reject_split_and_undo(store):
    v = reviewable(store)[0]
    assert decide(store, v, "accept").status == "accepted"
    s = decide(store, v, "reject", "sky", note="clouds everywhere")
    assert (s.status, s.reason) == ("rejected", "sky: clouds everywhere")
    assert decide(store, v, "split", "test").split == "test"
    assert undo(store, v).split == "none"  # undoes the split
    assert undo(store, v).status == "accepted"  # then the reject
    assert undo(store, v).status == "auto"  # then the accept
    assert undo(store, v) is None  # nothing left to undo
    row = store.view(v)
    assert (row.status, row.split) == ("auto", "none")
    actions = [d.action for d in store.decisions(v)]
    assert actions == ["accept", "reject", "split", "undo", "undo", "undo"]  # append-only


def test_drop_and_restore_images(store):
    v = reviewable(store)[0]
    members = store.view_members(v)
    n = store.view(v).n_images
    img = members[2].image_id
    assert img in decide(store, v, "drop_image", image_id=img).excluded
    assert store.view(v).n_images == n - 1
    assert {m.image_id: m.status for m in store.view_members(v)}[img] == "excluded"
    decide(store, v, "restore_image", image_id=img)
    assert store.view(v).n_images == n
    decide(store, v, "drop_image", image_id=img)
    undo(store, v)
    assert {m.image_id: m.status for m in store.view_members(v)}[img] == "ok"


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"action": "reject"}, "needs a reason"),
        ({"action": "reject", "value": "other"}, "needs a note"),
        ({"action": "split", "value": "validation"}, "split must be"),
        ({"action": "drop_image", "image_id": -5}, "not in view"),
        ({"action": "teleport"}, "unknown action"),
    ],
)
def test_bad_decisions_are_refused_and_leave_no_row(store, kw, message):
    v = reviewable(store)[0]
    with pytest.raises(DecisionError, match=message):
        decide(store, v, **kw)
    assert store.decisions(v) == []


def test_dropped_and_missing_views_cannot_be_decided(store):
    dropped = store.view_page("dropped")[0].id
    with pytest.raises(DecisionError, match="dropped by the pipeline"):
        decide(store, dropped, "accept")
    with pytest.raises(DecisionError, match="no view"):
        decide(store, 10**9, "accept")


def test_a_view_dropped_by_registration_is_restored_without_its_failed_images(store):
    register_strictly(store)
    failed = [
        v for v in store.views(status="dropped") if v.registered == 0 and restorable(store, v)
    ]
    assert failed, "a strict correlation test drops views for a failed image"
    v = failed[0]
    ok = [m.image_id for m in store.view_members(v.id) if m.status == "ok"]
    assert restorable(store, v) == len(ok) < len(store.view_members(v.id))
    assert decide(store, v.id, "restore_view", client="ann").status == "auto"
    back = store.view(v.id)
    assert back.usable and back.n_images == len(ok) and back.reason is None
    assert v.id in reviewable(store)  # back in the queue, failed images left out
    assert decide(store, v.id, "accept", client="ann").status == "accepted"
    register_strictly(store)  # a person's restore is never recomputed away
    assert store.view(v.id).status == "accepted"
    assert undo(store, v.id, "ann").status == "auto"  # the accept
    assert undo(store, v.id, "ann").status == "dropped"  # the restore: dropped again
    again = store.view(v.id)
    assert (again.reason, again.usable) == (v.reason, False)
    with pytest.raises(DecisionError, match="restore it first"):
        decide(store, v.id, "accept")


def test_only_dropped_registered_views_can_be_restored(store):
    never = [v for v in store.views(status="dropped") if v.registered is None]
    assert never, "the seeded archive has views the views stage dropped"
    with pytest.raises(DecisionError, match="cannot be restored"):
        decide(store, never[0].id, "restore_view")
    with pytest.raises(DecisionError, match="nothing can be decided on it"):  # no dead end
        decide(store, never[0].id, "drop_image", image_id=never[0].reference_image_id)
    with pytest.raises(DecisionError, match="not dropped"):
        decide(store, reviewable(store)[0], "restore_view")


def test_decisions_persist_across_connections(store):
    v = reviewable(store)[0]
    decide(store, v, "reject", "dynamic")
    again = Store(store.path)
    assert again.view(v).status == "rejected"
    assert replay(again.decisions(v)).reason == "dynamic"


def test_two_threads_deciding_at_once_lose_nothing(store):
    views = reviewable(store)[:2]
    errors = []

    def tab(view_id):
        try:
            for k in range(20):
                decide(store, view_id, "split", ("train", "test")[k % 2])
                decide(store, views[0], "accept")  # both tabs also hit the same view
        except Exception as exc:  # pragma: no cover
            errors.append(exc)

    threads = [threading.Thread(target=tab, args=(v,)) for v in views]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    total = sum(len(store.decisions(v)) for v in views)
    assert total == 80  # 2 tabs x 20 x (split + accept)
    assert [d.id for d in store.decisions(views[0])] == sorted(
        d.id for d in store.decisions(views[0])
    )


def test_pipeline_reruns_never_undo_a_review(store):
    v = reviewable(store)[0]
    decide(store, v, "accept")
    run_stage(store, "cluster")
    run_stage(store, "views")
    run_stage(store, "register")
    assert store.view(v).status == "accepted"


def test_a_decision_on_a_stale_view_is_refused_with_who_decided(store):
    from curator.decisions import StaleDecision, version

    v = reviewable(store)[0]
    seen = version(store.decisions(v))  # what tab A shows
    decide(store, v, "reject", "sky", client="bo", expected=seen)  # tab B decides first
    with pytest.raises(StaleDecision, match="bo reject sky at"):
        decide(store, v, "accept", client="ana", expected=seen)
    assert store.view(v).status == "rejected"  # B's decision stands
    assert [d.client for d in store.decisions(v)] == ["bo"]


def test_undo_is_mine_only_and_refuses_to_undo_under_someone_else(store):
    v = reviewable(store)[0]
    decide(store, v, "accept", client="ana")
    decide(store, v, "split", "test", client="bo")
    with pytest.raises(DecisionError, match="not undone: bo split test at"):
        undo(store, v, client="ana")  # bo decided after ana's accept
    assert undo(store, v, client="carl") is None  # carl decided nothing here
    assert undo(store, v, client="bo").split == "none"  # bo undoes bo's own
    assert undo(store, v, client="ana").status == "auto"  # now ana's is the latest
    assert [d.client for d in store.decisions(v)] == ["ana", "bo", "bo", "ana"]


def test_leases_hand_two_reviewers_different_views(views_copy):
    from curator.app import review
    from curator.app.services import open_services

    sv = open_services(views_copy)
    sv.lease_s = 120
    queue = [v.id for v in sv.store.view_page("to review")]
    ann = review.neighbour(sv, None, 1, "to review", "ann")
    bob = review.neighbour(sv, None, 1, "to review", "bob")
    assert (ann, bob) == (queue[0], queue[1])  # bob skips the view ann holds
    assert review.neighbour(sv, ann, 1, "to review", "ann") == queue[2]  # ann's next: not bob's
    assert review.neighbour(sv, None, 1, "to review", "cid") == queue[0]  # ann moved on
    later = time.time() + 500  # every lease has run out by then
    assert sv.store.claim_view(0, 1, "to review", "dan", later, 120) == queue[0]
    sv.lease_s = 0  # off: everyone walks the same queue
    assert review.neighbour(sv, None, 1, "to review", "bob") == queue[0]
