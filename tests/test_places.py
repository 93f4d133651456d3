"""One place on two cameras: duplicate streams and neighbouring cameras are linked, shown
on both views, and never split between train and test."""

import json
import os

import pytest

from curator.app import review
from curator.app.services import open_services
from curator.decisions import decide
from curator.report.truth import format_places_report, places_report
from curator.stages.export.split import held_out, place_of
from curator.stages.export.stage import ExportConfig, ExportError
from curator.stages.registry import run_stage
from tests.conftest import copy_store


def test_duplicate_streams_and_neighbours_are_linked_and_nothing_else(real_kinds):
    store, truth = real_kinds
    rep = places_report(store, truth)
    assert rep["true_pairs"] == 3 and rep["missed"] == [] and rep["false"] == []
    (dup,) = [c for c, t in truth["cameras"].items() if t["kind"] == "duplicate"]
    assert rep["duplicates_flagged"] == [
        "-".join(sorted((dup, truth["cameras"][dup]["duplicate_of"])))
    ]
    same = [r for r in store.places() if r.kind == "same place"]
    assert same and all(r.inliers >= 60 and r.image_a and r.image_b for r in same)
    assert "3 of 3 true camera pairs linked" in format_places_report(rep)
    # a rerun with nothing changed verifies nothing again
    assert run_stage(store, "places").n_computed == 0


def test_the_review_shows_the_other_camera(real_kinds, tmp_path):
    store, truth = real_kinds
    sv = open_services(copy_store(store, str(tmp_path / "s.db")).path)
    (nb,) = [c for c, t in truth["cameras"].items() if t["kind"] == "neighbour"]
    view = sv.store.views(camera_id=nb)[0]
    page = review.view_page(sv, view.id, 0, "slider")
    partner = truth["cameras"][nb]["same_place_as"]
    assert f"Same place as camera {partner}" in page["header"]
    assert page["place"] and os.path.getsize(page["place"]) > 0
    assert "?view=" in page["header"]


def test_a_place_never_straddles_the_split(real_kinds, tmp_path):
    store, truth = real_kinds
    place = place_of(store.places())
    views = store.usable_views()
    for seed in range(6):  # the default hold-out takes whole places
        held = held_out(views, -1, seed, 0.1, place)
        test_places = {place(v.camera_id) for v in views if v.id in held}
        train_places = {place(v.camera_id) for v in views if v.id not in held}
        assert held and not test_places & train_places
    s = copy_store(store, str(tmp_path / "r.db"))
    (nb,) = [c for c, t in truth["cameras"].items() if t["kind"] == "neighbour"]
    partner = truth["cameras"][nb]["same_place_as"]
    for v in s.usable_views():
        decide(s, v.id, "accept")
    decide(s, s.views(camera_id=nb)[0].id, "split", "test")  # its partner stays in train
    with pytest.raises(ExportError, match=f"camera {partner}|camera {nb}"):
        run_stage(s, "export", ExportConfig(), out=str(tmp_path / "e"))
    assert not os.path.exists(tmp_path / "e")
    r = run_stage(s, "export", ExportConfig(allow_leak=True), out=str(tmp_path / "e"))
    m = json.load(open(os.path.join(r.summary["path"], "manifest.json")))
    assert "leak" in m["note"] and len(m["places"]) == 3
