"""Which views to train on (`trainer.subsets`, the `subsets` job): the subsets a curator
compares, the runs trained on exactly their views, and the study's table and plot."""

import json
import os

import cv2
import numpy as np
import pytest

from curator.app import study as app_study
from curator.app.services import open_services
from curator.jobs import run_worker, submit
from curator.store import Store
from pipeline.config import ConfigError
from pipeline.patchsets.file import PatchFileError
from trainer.data import load_dataset
from trainer.rundir import RunDir
from trainer.subsets import (
    ExportView,
    StudyConfig,
    diverse_order,
    export_views,
    markdown,
    plot,
    run_study,
    subsets,
)

from .test_matching import write_hpatches
from .test_trainer_data import amos_file

DAY, NIGHT, HALF = (1, 0, 0, 0), (0, 0, 0, 1), (0.5, 0, 0, 0.5)


def _view(name, place, light, accepted=False):
    return ExportView(name, place, tuple(float(x) for x in light), accepted)


def test_diverse_order_takes_new_places_and_new_light_first():
    # b films a's place (a duplicate stream): it adds the least, so it comes last
    views = [_view("a", "1", HALF), _view("b", "1", HALF), _view("c", "2", DAY)]
    views.append(_view("d", "3", NIGHT))
    assert diverse_order(views) == ["a", "c", "d", "b"]
    chosen = subsets(views, [2, 3], ["diverse", "random"], seed=0)
    by = {(s.rule, len(s.views)): s.views for s in chosen}
    assert by[("diverse", 2)] == ("a", "c") and by[("diverse", 3)] == ("a", "c", "d")
    assert by[("random", 3)][:2] == by[("random", 2)]  # nested, in one seeded order
    assert ("all", 4) not in by  # not asked for
    again = subsets(views, [2], ["random"], seed=0)
    assert again[0].views == by[("random", 2)]
    with pytest.raises(ConfigError, match="subsets of 4, 9 views: the export has 4"):
        subsets(views, [2, 4, 9], ["diverse"])


def test_accepted_needs_both_kinds_of_view_and_unknown_rules_are_refused():
    views = [_view("a", "1", DAY, True), _view("b", "2", NIGHT)]
    (acc, everything) = subsets(views, [1], ["accepted", "all"])
    assert acc.views == ("a",) and everything.views == ("a", "b")
    with pytest.raises(ConfigError, match="train_views=all"):
        subsets([_view("a", "1", DAY)], [1], ["accepted"])
    with pytest.raises(ConfigError, match="unknown rule best"):
        subsets(views, [1], ["best"])
    with pytest.raises(ConfigError, match="unknown rule best"):
        StudyConfig.from_dict({"rules": ["best"]})


def _export(folder, n_views=3):
    """An export folder as `amos-curator export` writes one: the train file and a manifest
    (views v0..v3: v0 and v1 duplicate streams of one place, v3 a second view of v2's
    camera; one test view, which the study never trains on)."""
    os.makedirs(folder)
    amos_file(os.path.join(folder, "train_patches.pt"), n_views=n_views, sets_per_view=24)
    light = [{"day": 5}, {"day": 5}, {"night": 3, "day": 2}, {"night": 5}]
    cams = ["c0", "c1", "c2", "c2"]
    views = {
        f"v{i}": {
            "view_id": 10 + i,
            "camera": cams[i],
            "split": "train",
            "status": "auto",
            "light": light[i],
        }
        for i in range(n_views)
    }
    views["t0"] = {"view_id": 99, "camera": "c9", "split": "test", "light": {"day": 1}}
    places = [{"camera_a": "c0", "camera_b": "c1", "view_a": 10, "view_b": 11}]
    with open(os.path.join(folder, "manifest.json"), "w") as f:
        json.dump({"views": views, "places": places}, f)
    return str(folder)


def test_export_views_reads_the_manifest(tmp_path):
    train, views = export_views(_export(tmp_path / "e", n_views=4))
    assert train.endswith("train_patches.pt") and [v.name for v in views] == [
        "v0",
        "v1",
        "v2",
        "v3",
    ]
    assert views[0].place == views[1].place != views[2].place  # linked by `places`
    assert views[2].place == views[3].place  # one camera is one place
    assert views[2].light == pytest.approx((0.4, 0, 0, 0.6))
    with pytest.raises(ConfigError, match="not an export folder"):
        export_views(str(tmp_path))
    with pytest.raises(PatchFileError, match="has no view nope"):
        load_dataset(train, "amos", views=["v1", "nope"])
    one = load_dataset(train, "amos", views=["v1"])
    assert one.n_sets == 96 and len(one.usable(2)) == 24  # the others keep their place


def test_a_study_job_trains_each_subset_on_its_views_and_draws_the_study(tmp_path):
    export = _export(tmp_path / "export")
    hp = str(tmp_path / "hp")
    write_hpatches(hp, names=("i_small",))
    study = {
        "export": export,
        "sizes": [1],
        "rules": ["diverse", "all"],
        "seeds": [0],
        "matching": [hp],
        "batch_size": 8,
        "pairs_per_epoch": 32,
        "epochs": 1,
        "augment": False,
        "threads": 1,
        "test": [],
    }
    db = str(tmp_path / "q.db")
    store = Store(db)
    out = str(tmp_path / "study")
    jid = submit(store, "subsets", study, run_dir=out)
    run_worker(db, once=True, poll_s=0.1)
    job = store.job(jid)
    assert job.state == "done", job.message
    assert job.result["runs"] == 2 and job.result["study_dir"] == out
    assert len(store.runs()) == 2 and {r.job_id for r in store.runs()} == {jid}
    result = json.load(open(os.path.join(out, "study.json")))
    first = result["subsets"][0]
    assert first["rule"] == "diverse" and first["runs"][0]["views"] == ["v2"]  # most even light
    losses = RunDir(first["runs"][0]["run"]).read_losses()["count_0"]
    cams = np.repeat(np.arange(3), 24)
    assert losses[cams == 2].sum() > 0 and losses[cams != 2].sum() == 0  # its view only
    assert result["subsets"][1]["runs"][0]["views"] == ["v0", "v1", "v2"]
    table = open(os.path.join(out, "study.md")).read()
    assert "| diverse | 1 | hpatches: hp | illum |" in table and "| all | 3 |" in table
    png = cv2.imread(os.path.join(out, "study.png"))
    assert png is not None and (png < 200).any()

    sv = open_services(db)
    line, image, rows = app_study.study_view(sv)
    assert f"Study job **#{jid}** (done): 2 runs" in line and image.shape[2] == 3
    assert list(rows["subset"]) == ["diverse (1 views)", "all (3 views)"]
    bad = app_study.start_study(sv, "{}", [os.path.join(export, "x.pt")], "4,x", [], "0")
    assert bad.startswith("**Not started:** views per subset")
    queued = app_study.start_study(
        sv, json.dumps(study), [os.path.join(export, "train_patches.pt")], "1", ["all"], "3"
    )
    new = store.jobs(1)[0]
    assert f"#{new.id}" in queued and new.params["config"]["export"] == os.path.abspath(export)
    assert new.params["config"]["seeds"] == [3] and new.params["config"]["rules"] == ["all"]

    def no_training(*args):
        raise AssertionError("a finished run is trained again")

    again = run_study(StudyConfig.from_dict(study), out, no_training, say=lambda s: None)
    assert again["subsets"] == result["subsets"]
    partial = os.path.join(first["runs"][0]["run"], "matching.json")
    with open(partial, "w") as f:
        json.dump({}, f)  # as a run cancelled during its matching leaves it
    rescored = run_study(StudyConfig.from_dict(study), out, say=lambda s: None)
    assert rescored["subsets"][0]["runs"][0]["matching"] == first["runs"][0]["matching"]
    other = StudyConfig.from_dict({**study, "epochs": 2})
    with pytest.raises(ConfigError, match="another recipe \\(epochs differ\\)"):
        run_study(other, out, no_training, say=lambda s: None)


def test_the_table_gives_each_seed_and_the_spread(monkeypatch):
    fig = {"mma@3": 0.5, "auc@3": 0.4}
    refs = {"sift": fig, "rootsift": {"mma@3": 0.6, "auc@3": 0.5}}

    def run(mma):
        return {"matching": {"real": {"all": {**refs, "model": {"mma@3": mma, "auc@3": 0.3}}}}}

    study = {
        "export": "e",
        "views": 5,
        "subsets": [
            {"rule": "diverse", "size": 2, "runs": [run(0.61), run(0.65)]},
            {"rule": "all", "size": 5, "runs": [run(0.55)]},
        ],
    }
    table = markdown(study)
    assert "| diverse | 2 | real | all | 61.0 / 65.0 | 63.0 | 4.0 | 60.0 |" in table
    assert "| all | 5 | real | all | 55.0 | 55.0 | - | 60.0 |" in table  # one seed: no spread
    import pipeline.plots

    drawn = []

    def chart(series, *args):
        drawn.append(series)
        return np.zeros((10, 10, 3), np.uint8)

    monkeypatch.setattr(pipeline.plots, "line_chart", chart)
    plot(study)  # a nested rule's line ends at all of the views
    assert [x for x, *_ in drawn[0]["diverse"]] == [2, 5] and "all" not in drawn[0]
    study["subsets"][0]["rule"] = "accepted"
    plot(study)  # accepted against all: both stay
    assert set(drawn[1]) == {"accepted", "all"}
