"""Jobs and training from the UI: handlers, then the real thing in Chromium with a real
worker process."""

import json
import os
import subprocess
import sys
import time

import pytest

from curator.app import jobs as h
from curator.app.services import open_services
from trainer.config import TrainConfig

from .conftest import REPO, copy_store
from .test_app import free_port, launch_browser, require_browser


@pytest.fixture
def sv(views_store, tmp_path):
    return open_services(copy_store(views_store[0], str(tmp_path / "store.db")).path)


def test_forms_and_tables(sv):
    config, inputs, about = h.stage_form(sv, "export")
    assert json.loads(config)["test_views"] == -1 and "test_views" in about
    assert json.loads(inputs)["out"].endswith("export")
    assert "Not started" in h.start_job(sv, "export", '{"no_such": 1}', inputs)
    assert "Not started" in h.start_job(sv, "export", "{not json", inputs)
    said = h.start_job(sv, "export", config, inputs)
    assert "Queued export job **#1**" in said
    t = h.jobs_table(sv)
    assert t.iloc[0]["state"] == "queued" and t.iloc[0]["kind"] == "export"
    assert "cancelled" in h.cancel(sv, 1)
    with pytest.raises(ValueError, match="positives must be at least 2"):
        h.compose_train(
            "demo-cpu", [], combine="batch", model="HardNet", sampler="uniform", positives=1
        )
    composed = json.loads(
        h.compose_train(
            "demo-cpu",
            ["/x/train_patches.pt"],
            combine="epoch",
            model="HardNet8",
            sampler="pairs",
            positives=3,
        )
    )
    assert composed["datasets"][0]["path"] == "/x/train_patches.pt"
    assert (composed["model"], composed["sampler"], composed["positives"]) == (
        "HardNet8",
        "pairs",
        3,
    )


@pytest.mark.parametrize("preset", ["hardnet8-univ", "hardnet8-pt", "thesis-sgd", "demo-cpu"])
def test_a_preset_composed_from_the_train_tab_is_the_preset(preset):
    """The widgets show the preset's values when it is chosen; composing then gives exactly
    the preset, and a changed widget changes only its own setting."""
    want = json.loads(TrainConfig.load(preset).to_json())
    shown = h.preset_values(preset)
    assert json.loads(h.compose_train(preset, [], **shown)) == want
    other = next(m for m in h.train_choices()["model"] if m != shown["model"])
    changed = json.loads(h.compose_train(preset, [], **{**shown, "model": other}))
    assert changed == {**want, "model": other}
    assert h.preset_values("hardnet8-pt")["model"] == "HardNet8-512"
    assert h.preset_values("thesis-sgd")["sampler"] == "views"


def test_exports_chosen_in_the_train_tab_keep_a_presets_other_data_and_its_pca():
    """hardnet8-pt fits its PCA on Liberty (dataset 0): with an export added, it still does;
    hardnet8-univ's Liberty stays beside the chosen exports."""
    pt = TrainConfig.from_dict(json.loads(h.compose_train("hardnet8-pt", ["x/train.pt"])))
    assert pt.datasets[pt.pca_dataset].path == "data/liberty.pt"
    assert [d.path for d in pt.datasets][:1] == ["x/train.pt"]
    univ = json.loads(h.compose_train("hardnet8-univ", ["a/train.pt", "b/train.pt"]))
    assert [(d["path"], d["kind"]) for d in univ["datasets"]] == [
        ("a/train.pt", "amos"),
        ("b/train.pt", "amos"),
        ("data/liberty.pt", "brown"),
    ]
    assert univ["pca_dataset"] == -1


def test_stage_forms_come_from_the_registry(sv):
    assert h.STAGE_KINDS[0] == "ingest"  # the first stage in pipeline order, not export
    _, inputs, about = h.stage_form(sv, "export")
    assert json.loads(inputs)["overwrite"] is False  # nothing destructive by default
    assert "| `detector.base_scale` |" in about and "hessian, sampling" in about
    _, inputs, _ = h.stage_form(sv, "filter")
    assert json.loads(inputs) == {"workers": 1, "executor": "", "rethreshold": False}


def _short_training(train_file: str) -> str:
    test = os.path.join(os.path.dirname(train_file), "test_patches.pt")
    return json.dumps(
        {
            "datasets": [train_file],
            "test": [test],
            "batch_size": 16,
            "pairs_per_epoch": 16 * 30,
            "epochs": 2,
            "lr": 0.1,
            "augment": False,
            "sampler": "uniform",
            "threads": 1,
            "eval_max_sets": 30,
            "log_every": 2,
        }
    )


@pytest.fixture
def live(sv, tmp_path):
    """The app on a private store plus a real worker process."""
    require_browser()
    from curator.app import serve

    worker = subprocess.Popen(
        [sys.executable, "-m", "curator", "worker", "--db", sv.store.path],
        cwd=str(tmp_path),
        env={**os.environ, "PYTHONPATH": REPO},
    )
    demo, url = serve(sv, port=free_port(), block=False)
    yield sv, url
    demo.close()
    worker.terminate()
    worker.wait(timeout=30)


def _fill_code(page, selector, text):
    editor = page.locator(f"{selector} .cm-content")
    editor.click()
    page.keyboard.press("Control+A")
    page.keyboard.press("Delete")
    editor.fill(text)


def test_jobs_and_training_in_the_browser(live, tmp_path):
    from playwright.sync_api import expect, sync_playwright

    sv, url = live
    with sync_playwright() as p:
        browser = launch_browser(p)
        page = browser.new_page(viewport={"width": 1400, "height": 1100})
        page.goto(url)
        # 1. an export, started from the Jobs tab with an edited setting
        page.get_by_role("tab", name="Jobs").click()
        expect(page.locator("#job-config")).to_contain_text("max_pixels")  # ingest comes first
        page.locator("#job-kind input").click()
        page.get_by_role("option", name="export").click()
        expect(page.locator("#job-config")).to_contain_text("test_views")
        config = json.loads(h.stage_form(sv, "export")[0])
        _fill_code(page, "#job-config", json.dumps({**config, "test_views": 1}))
        page.locator("#btn-start-job").click()
        expect(page.locator("#job-said")).to_contain_text("Queued export job #1")
        expect(page.locator("#jobs-table")).to_contain_text("done", timeout=120_000)
        page.screenshot(path=str(tmp_path / "jobs.png"))
        export = sv.store.job(1).result["path"]
        train_file = os.path.join(export, "train_patches.pt")
        # 2. a short training from the Train tab, watched, across a reload
        page.reload()
        page.get_by_role("tab", name="Train").click()
        expect(page.locator("#train-exports")).to_contain_text("train_patches.pt")
        page.get_by_text("Training config (from the preset").click()
        _fill_code(page, "#train-config", _short_training(train_file))
        page.locator("#btn-start-training").click()
        expect(page.locator("#train-said")).to_contain_text("Queued train job #2")
        # a second training job, cancelled while it waits
        page.locator("#btn-start-training").click()
        expect(page.locator("#train-said")).to_contain_text("Queued train job #3")
        page.get_by_role("tab", name="Jobs").click()
        page.locator("#cancel-id input").fill("3")
        page.locator("#btn-cancel-job").click()
        expect(page.locator("#job-said")).to_contain_text("Job #3: cancelled")
        # progress moves; a reload mid-run still shows the run
        page.get_by_role("tab", name="Train").click()
        expect(page.locator("#run-status")).to_contain_text("running", timeout=120_000)
        first = sv.store.runs()[0].summary["status"].get("step", 0)
        page.reload()
        page.get_by_role("tab", name="Train").click()
        expect(page.locator("#run-status")).to_contain_text("Run #1", timeout=30_000)
        expect(page.locator("#run-status")).to_contain_text("done", timeout=180_000)
        assert sv.store.runs()[0].summary["status"]["step"] > first
        # 3. the finished run: curves, evaluations with SIFT, a heatmap, the loss list
        page.reload()
        page.get_by_role("tab", name="Train").click()
        expect(page.locator("#runs-table")).to_contain_text("SIFT", timeout=30_000)
        expect(page.locator("#loss-plot")).to_be_visible()
        expect(page.locator("#loss-views")).to_contain_text("review", timeout=30_000)
        expect(page.locator("#heatmap img")).to_be_visible(timeout=30_000)
        page.screenshot(path=str(tmp_path / "train.png"), full_page=True)
        page.locator("#loss-views .amos-loss-row").first.click()
        expect(page.locator("#view-header")).to_contain_text("View", timeout=30_000)
        browser.close()
    # the run directory says done before the worker has mirrored the run and closed its job
    deadline = time.time() + 120
    while any(j.state == "running" for j in sv.store.jobs()) and time.time() < deadline:
        time.sleep(0.5)
    states = {j.id: j.state for j in sv.store.jobs()}
    assert states == {1: "done", 2: "done", 3: "cancelled"}
    run = sv.store.runs()[0]
    assert os.path.exists(os.path.join(run.run_dir, "heatmaps"))
    assert sv.store.run_metrics(run.id, "loss")


def test_the_export_form_starts_from_the_last_export(exported_store):
    sv = open_services(exported_store.path)
    config, inputs, _ = h.stage_form(sv, "export")
    assert json.loads(config)["test_views"] == 1  # the `exported` fixture's setting
    assert json.loads(inputs)["overwrite"] is False
    t = h.jobs_table(sv)
    assert list(t.columns) == h.JOB_COLUMNS


HOSTILE = '<img src=x onerror="window.__xss=1;alert(1)">'


def test_a_hostile_view_name_is_shown_as_text_in_the_train_tab(exported, exported_store, tmp_path):
    """A camera folder named like markup, exported and trained on, reaches the loss list as
    its name: shown literally, never run (it once executed in every reviewer's browser)."""
    require_browser()
    import shutil

    import torch
    from playwright.sync_api import expect, sync_playwright

    from curator.app import serve
    from curator.runs import mirror_run
    from trainer.config import DatasetSpec
    from trainer.train import train

    out = tmp_path / "export"
    shutil.copytree(exported[2].summary["path"], out)
    data = torch.load(out / "train_patches.pt", weights_only=True)
    old = data["view_names"][0]
    data["view_names"] = [HOSTILE, *data["view_names"][1:]]
    torch.save(data, out / "train_patches.pt")
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["views"][HOSTILE] = manifest["views"].pop(old)
    (out / "manifest.json").write_text(json.dumps(manifest))
    cfg = TrainConfig(
        datasets=(DatasetSpec(str(out / "train_patches.pt")),),
        test=(str(out / "test_patches.pt"),),
        batch_size=32,
        pairs_per_epoch=32 * 3,
        epochs=1,
        lr=1.0,
        augment=False,
        threads=2,
        sampler="uniform",
        eval_max_sets=20,
    )
    train(cfg, str(tmp_path / "run"))
    mirror_run(exported_store, str(tmp_path / "run"))
    assert HOSTILE in h.heatmap_views(open_services(exported_store.path), 1)[0]
    demo, url = serve(open_services(exported_store.path), port=free_port(), block=False)
    try:
        with sync_playwright() as p:
            browser = launch_browser(p)
            page = browser.new_page(viewport={"width": 1440, "height": 900})
            dialogs = []
            page.on("dialog", lambda d: (dialogs.append(d.message), d.dismiss()))
            page.goto(url)
            page.get_by_role("tab", name="Train").click()
            expect(page.locator("#loss-views")).to_contain_text(HOSTILE, timeout=30_000)
            page.wait_for_timeout(500)
            assert page.evaluate("window.__xss") is None and not dialogs
            assert page.locator("#loss-views img").count() == 0
            browser.close()
    finally:
        demo.close()
