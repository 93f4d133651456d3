"""The sky detector against the synthetic truth: per-image sky fractions and decisions."""
from curator.report import format_sky_report, sky_report
from curator.stages.registry import run_stage
from curator.store import Store
from pipeline.synth import SynthConfig, generate_archive


def test_sky_error_is_measured_per_image_and_per_kind(tmp_path):
    truth = generate_archive(str(tmp_path / "a"), SynthConfig(
        cameras=3, images_per_camera=20, seed=6, corrupt_rate=0,
        kinds=("static", "plaza", "snowfield")))
    fracs = {t["kind"]: [im["sky_frac"] for im in t["images"].values()]
             for t in truth["cameras"].values()}
    assert all(0 < f < 0.5 for v in fracs.values() for f in v)  # sky, never most of it
    store = Store(str(tmp_path / "s.db"))
    run_stage(store, "ingest", archive=str(tmp_path / "a"))
    run_stage(store, "filter")
    rep = sky_report(store, truth)
    assert rep["images"] == 60 and set(rep["by_kind"]) == {"static", "plaza", "snowfield"}
    # a bright paved square and a snow field in front are not sky (the classical detector's
    # known failure is the overhead view without sky: README, "Sky that is not sky")
    assert rep["median_abs_error"] <= 0.06 and rep["flipped"] == []
    assert "median abs error" in format_sky_report(rep)
