"""The sky detector against the synthetic truth: per-image sky fractions and decisions."""

from curator.report.sky import format_sky_report, sky_report
from curator.stages.registry import run_stage
from curator.store import Store
from pipeline.synth.archive import SynthConfig, generate_archive


def test_sky_error_is_measured_per_image_and_per_kind(tmp_path):
    truth = generate_archive(
        str(tmp_path / "a"),
        SynthConfig(
            cameras=4,
            images_per_camera=20,
            seed=6,
            corrupt_rate=0,
            kinds=("static", "plaza", "overhead", "snowfield"),
        ),
    )
    fracs = {
        t["kind"]: [im["sky_frac"] for im in t["images"].values()]
        for t in truth["cameras"].values()
    }
    assert all(0 < f < 0.5 for k, v in fracs.items() if k != "overhead" for f in v)
    assert fracs["overhead"] == [0.0] * 20  # looking down: no sky at all
    store = Store(str(tmp_path / "s.db"))
    run_stage(store, "ingest", archive=str(tmp_path / "a"))
    run_stage(store, "filter")
    rep = sky_report(store, truth)
    assert rep["images"] == 80
    assert set(rep["by_kind"]) == {"static", "plaza", "overhead", "snowfield"}
    # a bright paved square in front, the same square from above and a snow field are not
    # sky (the one-scale detector called 76 % of the overhead view sky)
    assert rep["median_abs_error"] <= 0.05 and rep["flipped"] == []
    overhead = rep["by_kind"]["overhead"]
    assert (
        overhead["median_abs_error"] < 0.02
    )  # fresh snow on it is still "sky" (docs/stages/filter.md)
    assert overhead["max"] < 0.3
    assert "median abs error" in format_sky_report(rep)
