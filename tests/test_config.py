"""The one config dialect (pipeline/config.py) as every layer uses it: typed from-dict,
`--set` overrides, limits, presets, describe and the metadata UI controls read."""

import json
import math

import pytest

from curator.stages.export.stage import ExportConfig
from curator.stages.registry import STAGES, resolve_config
from pipeline.config import (
    ConfigError,
    describe,
    field_info,
    fields_of,
    fingerprint,
    from_dict,
    override,
    to_dict,
)
from pipeline.filters import FilterConfig, Thresholds
from tests.conftest import run_cli
from trainer.config import DatasetSpec, TrainConfig


@pytest.mark.parametrize(
    "data, message",
    [
        ({"thresholds": {"min_lap_var": math.nan}}, "thresholds.min_lap_var must be a finite"),
        ({"thresholds": {"min_lap_var": "high"}}, "thresholds.min_lap_var must be a number"),
        ({"thresholds": {"max_sky_frac": 1.5}}, "thresholds.max_sky_frac must be at most 1"),
        ({"thresholds": {"min_passed": 2.5}}, "thresholds.min_passed must be a whole number"),
        ({"thresholds": {"min_passed": True}}, "thresholds.min_passed must be a whole number"),
        ({"thresholds": "abc"}, "thresholds must be a section"),
        ({"thresholds": {"nope": 1}}, "unknown setting.*thresholds.nope"),
        ({"stats": {"sample_size": 10}, "thresholds": {"min_passed": 14}}, "min_passed .14."),
    ],
)
def test_bad_filter_settings_name_the_setting(data, message):
    with pytest.raises(ConfigError, match=message):
        from_dict(FilterConfig, data)


def test_every_stage_config_round_trips_and_every_setting_is_explained():
    for st in STAGES.values():
        cfg = st.config()
        assert from_dict(st.config, json.loads(json.dumps(to_dict(cfg)))) == cfg, st.name
        missing = [f.path for f in fields_of(st.config) if not f.about]
        assert not missing, (st.name, missing)


def test_overrides_are_typed_by_the_setting():
    cfg = override(
        ExportConfig(),
        ["detector.k_range=[0,2]", "method=sampling", "collisions=yes", "detector.threshold=1e-5"],
    )
    assert cfg.detector.k_range == (0, 2) and cfg.method == "sampling" and cfg.collisions
    with pytest.raises(ConfigError, match="method must be one of hessian, sampling"):
        override(ExportConfig(), ["method=random"])
    with pytest.raises(ConfigError, match="k_range must have 2 values"):
        override(ExportConfig(), ["detector.k_range=[0,1,2]"])
    with pytest.raises(ConfigError, match="not a section"):
        override(ExportConfig(), ["seed.x=1"])


def test_trainer_speaks_the_same_dialect():
    cfg = TrainConfig.from_dict(
        {
            "datasets": ["a.pt", {"path": "b.pt", "kind": "brown"}],
            "lr": 3,
            "_about": "comments are ignored",
        }
    )
    assert cfg.datasets == (DatasetSpec("a.pt"), DatasetSpec("b.pt", "brown")) and cfg.lr == 3.0
    assert override(cfg, ["model=HardNet8", "epochs=2"]).model == "HardNet8"
    with pytest.raises(ConfigError, match="datasets\\[0\\].kind must be one of amos, brown"):
        TrainConfig.from_dict({"datasets": [{"path": "a.pt", "kind": "hpatches"}]})
    with pytest.raises(ConfigError, match="lr must be a finite number"):
        TrainConfig.from_dict({"lr": math.inf})
    assert field_info(TrainConfig, "model").choices[0] == "HardNet"


def test_ui_metadata_comes_from_the_declaration():
    info = field_info(Thresholds, "min_lap_var")
    assert (info.lo, info.hi, info.slider) == (0, None, (0, 2000, 10))
    assert info.about.startswith("f3 sharp") and "working resolution" in info.about
    lines = "\n".join(describe(FilterConfig()))
    assert "thresholds.min_lap_var = 180.0  # f3 sharp" in lines


def test_stage_presets_are_configs_not_makefile_strings():
    export = STAGES["export"]
    assert "demo" in export.presets()
    cfg = resolve_config(export, "demo", ["seed=3"])
    assert (cfg.test_views, cfg.detector.base_scale, cfg.detector.k_range, cfg.seed) == (
        3,
        16.0,
        (0, 2),
        3,
    )
    assert fingerprint(cfg) != fingerprint(ExportConfig())
    with pytest.raises(ConfigError, match="no preset or file 'nope'; presets: demo"):
        resolve_config(export, "nope")


def test_a_folder_named_like_a_preset_does_not_shadow_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "demo").mkdir()  # `make demo` runs `export --preset demo` beside demo/
    assert resolve_config(STAGES["export"], "demo").test_views == 3
    (tmp_path / "settings").mkdir()
    with pytest.raises(ConfigError, match="is a folder"):
        resolve_config(STAGES["export"], "settings")


def test_cli_refuses_a_missing_store_and_lists_presets(tmp_path):
    r = run_cli("filter", "--db", tmp_path / "typo.db")
    assert r.returncode == 2 and "no store at" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "typo.db").exists()  # a typo never creates an empty store
    r = run_cli("config", "export")
    assert r.returncode == 0 and "presets: demo" in r.stdout
    r = run_cli("filter", "--db", tmp_path / "typo.db", "--set", "thresholds.min_lap_var=NaN")
    assert r.returncode == 2 and "finite" in r.stderr
