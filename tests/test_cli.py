"""The command line: configs, overrides, errors, reports, and the executor behind --workers."""

import json

import cv2
import numpy as np
import pytest

from curator.executors.local import ProcessExecutor, SerialExecutor
from pipeline.config import describe, from_dict, override, to_dict
from pipeline.filters import FilterConfig
from tests.conftest import copy_store, run_cli


def test_config_round_trip_and_overrides():
    cfg = FilterConfig()
    assert from_dict(FilterConfig, to_dict(cfg)) == cfg
    new = override(cfg, ["thresholds.min_lap_var=150", "stats.sky.min_luma=80"])
    assert new.thresholds.min_lap_var == 150.0 and new.stats.sky.min_luma == 80.0
    assert new.stats.fingerprint() != cfg.stats.fingerprint()
    assert (
        override(cfg, ["thresholds.min_lap_var=1"]).stats.fingerprint() == cfg.stats.fingerprint()
    )  # thresholds do not invalidate statistics
    with pytest.raises(ValueError, match="unknown setting"):
        override(cfg, ["thresholds.nope=1"])
    with pytest.raises(ValueError, match="name=value"):
        override(cfg, ["thresholds.min_lap_var"])


def _leaf_settings():
    from curator.stages.registry import STAGES
    from pipeline.config import fields_of
    from pipeline.synth.archive import SynthConfig
    from trainer.config import TrainConfig

    classes = {"synth": SynthConfig, "train": TrainConfig}
    classes.update({n: s.config for n, s in STAGES.items()})
    return {n: fields_of(c) for n, c in classes.items()}


def test_every_setting_declares_its_own_description():
    """Descriptions are declared with the setting (`setting(..., about=...)`), not parsed
    from comments: a comment's continuation line once described `views.overlay` with
    `views.robust`'s text in `amos-curator config` and the Jobs tab."""
    for stage, infos in _leaf_settings().items():
        missing = [i.path for i in infos if not i.about.strip()]
        assert not missing, (stage, missing)
        seen: dict[tuple[str, str], str] = {}
        for i in infos:  # one text, one setting of a section
            key = (i.path.rpartition(".")[0], i.about)
            assert key not in seen, (stage, i.path, seen.get(key))
            seen[key] = i.path
    views = {i.path: i.about for i in _leaf_settings()["views"]}
    assert "largest view" not in views["overlay.enabled"]
    assert "thresholds.min_lap_var = 180.0  # f3 sharp" in "\n".join(describe(FilterConfig()))


def test_cli_config_json_and_bad_override():
    r = run_cli("config", "filter", "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["filter"]["thresholds"]["min_passed"] == 14
    r = run_cli("config", "filter", "--set", "thresholds.bogus=3")
    assert r.returncode == 2 and "unknown setting" in r.stderr and "Traceback" not in r.stderr


def test_cli_run_all_and_report(small_archive, pipeline_runs, tmp_path):
    """run-all on a store the session already ran every stage on (the stages themselves run
    through the CLI in test_resume): it resumes, computes nothing, and reports."""
    archive, _ = small_archive
    db = tmp_path / "s.db"
    copy_store(pipeline_runs[0], str(db))
    sheet = tmp_path / "sheet.png"
    r = run_cli(
        "run-all",
        archive,
        "--db",
        db,
        "--truth",
        f"{archive}/truth.json",
        "--workers",
        "2",
        "--sheet",
        sheet,
    )
    assert r.returncode == 0, r.stderr
    assert "precision" in r.stdout and "kept" in r.stdout
    lines: dict[str, str] = {}  # each stage's own line comes first (then the report's)
    for ln in r.stdout.splitlines():
        if ": " in ln:
            lines.setdefault(ln.split(":")[0], ln)
    assert all("0 computed now" in lines[s] for s in ("cluster", "views", "register"))
    img = cv2.imread(str(sheet))
    assert img.shape[1] == 8 * 232 and img.shape[0] > 2 * 200  # 16 cameras, 8 per row
    green = np.all(img == (60, 170, 60), axis=2).sum()
    red = np.all(img == (50, 50, 210), axis=2).sum()
    assert green > 0 and red > 0  # kept and rejected cameras are both drawn
    r = run_cli(
        "filter",
        "--db",
        db,
        "--rethreshold",
        "--set",
        "thresholds.min_width=100",
        "--set",
        "thresholds.min_height=100",
    )
    assert r.returncode == 0 and "0 measured now" in r.stdout
    rep = json.loads(
        run_cli("report", "--db", db, "--truth", f"{archive}/truth.json", "--json").stdout
    )["accuracy"]
    assert rep["wrongly_kept"] and all(e["kind"] == "lowres" for e in rep["wrongly_kept"])


def test_report_of_a_missing_store_is_a_clear_error(tmp_path):
    r = run_cli("report", "--db", tmp_path / "s.db")
    assert r.returncode == 2 and "s.db" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "s.db").exists()


def test_synth_refuses_a_non_empty_folder(tmp_path):
    (tmp_path / "x").write_text("keep me")
    r = run_cli("synth", tmp_path, "--cameras", "1", "--images-per-camera", "2")
    assert r.returncode == 2 and "not empty" in r.stderr
    assert (tmp_path / "x").read_text() == "keep me"
    r = run_cli("synth", tmp_path / "new", "--extra-kinds", "logo,nonsense")
    assert r.returncode == 2 and "nonsense" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "new").exists()


def test_a_bad_executor_is_refused_before_anything_is_written(tmp_path):
    (tmp_path / "a" / "00000001").mkdir(parents=True)
    for spec in ("local:0", "dask://no host:8786", "ray://x:1"):
        r = run_cli("ingest", tmp_path / "a", "--db", tmp_path / "s.db", "--executor", spec)
        assert r.returncode == 2 and "executor" in r.stderr and "Traceback" not in r.stderr
        assert not (tmp_path / "s.db").exists()


def _square(x):
    return x * x


def test_process_executor_keeps_input_order():
    items = list(range(20))
    with ProcessExecutor(2) as ex:
        assert list(ex.map(_square, items)) == list(SerialExecutor().map(_square, items))


def test_auth_option(tmp_path):
    from curator.cli.commands import parse_auth
    from pipeline.config import ConfigError

    assert parse_auth("ana:s3cret:x") == ("ana", "s3cret:x")
    f = tmp_path / "pw"
    f.write_text("bo:pw\n")
    assert parse_auth(f"@{f}") == ("bo", "pw")
    assert parse_auth(None) is None
    for bad in ("nopassword", ":x", "x:"):
        with pytest.raises(ConfigError):
            parse_auth(bad)
