"""Review decisions: every path, undo, persistence, and two writers deciding at once."""
import threading

import pytest

from curator.decisions import DecisionError, decide, replay, undo
from curator.stages.registry import run_stage
from curator.store import Store


@pytest.fixture
def store(views_copy):
    return Store(views_copy)


def reviewable(store):
    return [v["id"] for v in store.view_page("to review")]


def test_accept_reject_split_and_undo(store):
    v = reviewable(store)[0]
    assert decide(store, v, "accept").status == "accepted"
    s = decide(store, v, "reject", "sky", note="clouds everywhere")
    assert (s.status, s.reason) == ("rejected", "sky: clouds everywhere")
    assert decide(store, v, "split", "test").split == "test"
    assert undo(store, v).split == "none"                 # undoes the split
    assert undo(store, v).status == "accepted"            # then the reject
    assert undo(store, v).status == "auto"                # then the accept
    assert undo(store, v) is None                         # nothing left to undo
    row = store.view(v)
    assert (row.status, row.split) == ("auto", "none")
    actions = [d["action"] for d in store.decisions(v)]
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


@pytest.mark.parametrize("kw, message", [
    ({"action": "reject"}, "needs a reason"),
    ({"action": "reject", "value": "other"}, "needs a note"),
    ({"action": "split", "value": "validation"}, "split must be"),
    ({"action": "drop_image", "image_id": -5}, "not in view"),
    ({"action": "teleport"}, "unknown action"),
])
def test_bad_decisions_are_refused_and_leave_no_row(store, kw, message):
    v = reviewable(store)[0]
    with pytest.raises(DecisionError, match=message):
        decide(store, v, **kw)
    assert store.decisions(v) == []


def test_dropped_and_missing_views_cannot_be_decided(store):
    dropped = store.view_page("dropped")[0]["id"]
    with pytest.raises(DecisionError, match="dropped by the pipeline"):
        decide(store, dropped, "accept")
    with pytest.raises(DecisionError, match="no view"):
        decide(store, 10**9, "accept")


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
    assert [d["id"] for d in store.decisions(views[0])] == sorted(
        d["id"] for d in store.decisions(views[0]))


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
    seen = version(store.decisions(v))                     # what tab A shows
    decide(store, v, "reject", "sky", client="bo", expected=seen)   # tab B decides first
    with pytest.raises(StaleDecision, match="bo reject sky at"):
        decide(store, v, "accept", client="ana", expected=seen)
    assert store.view(v).status == "rejected"              # B's decision stands
    assert [d["client"] for d in store.decisions(v)] == ["bo"]


def test_undo_is_mine_only_and_refuses_to_undo_under_someone_else(store):
    v = reviewable(store)[0]
    decide(store, v, "accept", client="ana")
    decide(store, v, "split", "test", client="bo")
    with pytest.raises(DecisionError, match="not undone: bo split test at"):
        undo(store, v, client="ana")                     # bo decided after ana's accept
    assert undo(store, v, client="carl") is None          # carl decided nothing here
    assert undo(store, v, client="bo").split == "none"     # bo undoes bo's own
    assert undo(store, v, client="ana").status == "auto"   # now ana's is the latest
    assert [d["client"] for d in store.decisions(v)] == ["ana", "bo", "bo", "ana"]
