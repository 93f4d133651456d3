"""Camera selection end to end on a small seeded synthetic archive, against its truth."""

import pytest

import pipeline.filters
from curator.report.truth import format_report, selection_report
from curator.stages.filter import rethreshold
from curator.stages.registry import run_stage
from curator.store import Store
from pipeline.config import override
from pipeline.filters import FilterConfig
from tests.conftest import query


@pytest.fixture(scope="module")
def selected(small_archive, tmp_path_factory):
    archive, truth = small_archive
    store = Store(str(tmp_path_factory.mktemp("sel") / "store.db"))
    run_stage(store, "ingest", archive=archive)
    result = run_stage(store, "filter")
    return store, truth, result


def test_selection_precision_and_recall(selected):
    store, truth, result = selected
    rep = selection_report(store, truth)
    assert rep["cameras"] == len(truth["cameras"]) and not rep["pending"]
    assert rep["precision"] >= 0.95, format_report(rep)
    assert rep["recall"] >= 0.9, format_report(rep)
    assert result.summary["kept"] + result.summary["rejected"] == rep["cameras"]


def test_rejected_cameras_are_rejected_for_their_true_reason(selected):
    store, truth, _ = selected
    cams = {c.id: c for c in store.cameras()}
    verdicts = {v["camera_id"]: v for v in query(store, "SELECT * FROM camera_verdicts")}
    expected = {
        "sky": "sky",
        "blurry": "blur",
        "dark": "dark",
        "lowres": "size",
        "traffic": "dynamic",
        "water": "dynamic",
        "frozen": "frozen",
        "broken": "corrupt",
    }
    for cam, t in truth["cameras"].items():
        if t["kind"] in expected:
            assert cams[cam].status == "rejected"
            assert expected[t["kind"]] in verdicts[cam]["codes"].split(","), (
                t["kind"],
                cams[cam].reason,
            )


def test_every_broken_file_is_recorded(selected):
    store, truth, _ = selected
    b = selection_report(store, truth)["broken_files"]
    assert b["in_truth"] > 0 and b["recorded"] == b["in_truth"] and b["other_errors"] == 0


def test_rerun_measures_nothing_again(selected):
    store, _, _ = selected
    before = query(store, "SELECT * FROM image_stats ORDER BY image_id")
    assert run_stage(store, "filter").n_computed == 0
    assert query(store, "SELECT * FROM image_stats ORDER BY image_id") == before


def test_rethreshold_uses_stored_statistics_only(selected, monkeypatch):
    store, _, _ = selected

    def no_decoding(*a, **k):
        raise AssertionError("rethreshold must not decode images")

    monkeypatch.setattr(pipeline.filters, "read_gray", no_decoding)
    loose = override(FilterConfig(), ["thresholds.min_width=100", "thresholds.min_height=100"])
    kept_loose = rethreshold(store, loose).summary["kept"]
    strict = override(FilterConfig(), ["thresholds.min_lap_var=100000"])
    assert rethreshold(store, strict).summary["kept"] == 0
    # low-res cameras come back
    assert kept_loose > rethreshold(store, FilterConfig()).summary["kept"]
    reasons = {v["fails"] for v in query(store, "SELECT fails FROM image_verdicts")}
    assert "size" in reasons


def test_apply_in_the_cameras_tab_changes_only_what_was_moved(selected, tmp_path):
    """The Cameras tab's Apply once rebuilt the filter config from the thresholds alone:
    pressed without moving a slider on a store filtered with 10 sampled images, it rejected
    kept cameras ("too few usable images (10 < 20)") and recorded sample_size 20."""
    import json

    from curator.app import cameras
    from curator.app.services import open_services

    path = str(tmp_path / "s.db")
    selected[0].backup(path)
    store = Store(path)
    cfg = override(FilterConfig(), ["stats.sample_size=10", "thresholds.min_passed=5"])
    run_stage(store, "filter", cfg)

    def state():
        return (
            query(
                store,
                "SELECT camera_id, kept, reason, config_json FROM camera_verdicts "
                "ORDER BY camera_id",
            ),
            query(store, "SELECT image_id, fails FROM image_verdicts ORDER BY image_id"),
        )

    before = state()
    assert any(r["kept"] for r in before[0])
    sv = open_services(path)
    values = {n: getattr(cameras.current_thresholds(sv), n) for n in cameras.SLIDERS}
    assert values["min_passed"] == 5
    cameras.apply_thresholds(sv, values)  # nothing moved
    assert state() == before
    cameras.apply_thresholds(sv, {**values, "max_sky_frac": 1.0})  # one slider moved
    cams, images = state()
    for old, new in zip(before[1], images):  # only the sky test's verdicts changed
        assert set(old["fails"].split(",")) - {"sky", ""} == set(new["fails"].split(",")) - {
            "sky",
            "",
        }
    old_cfg, new_cfg = json.loads(before[0][0]["config_json"]), json.loads(cams[0]["config_json"])
    assert new_cfg["thresholds"].pop("max_sky_frac") == 1.0
    old_cfg["thresholds"].pop("max_sky_frac")
    assert new_cfg == old_cfg
