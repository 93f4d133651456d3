"""Training runs end to end on the export of the small synthetic archive: the run-directory
contract, learning, determinism, resume after cancel, bad input, the CLI, evaluation and
dataset reduction."""

import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from pipeline.config import ConfigError
from pipeline.patchsets.file import load_patches, save_brown, to_brown
from trainer.cli import load_run_model, load_untrained
from trainer.cli import main as trainer_main
from trainer.config import DatasetSpec, TrainConfig
from trainer.evaluate import (
    amos_test,
    brown_fpr95,
    hpatches,
    model_describer,
    pixels_describe,
    sift_describe,
)
from trainer.models import build_model
from trainer.reduce import choose_sets
from trainer.rundir import read_metrics
from trainer.train import NonFiniteLoss, train

from .conftest import REPO
from .test_trainer_data import amos_file


@pytest.fixture(scope="module")
def files(exported):
    out = exported[2].summary["path"]
    return os.path.join(out, "train_patches.pt"), os.path.join(out, "test_patches.pt")


def small(files, **kw):
    train_file, test_file = files
    base = dict(
        datasets=(DatasetSpec(train_file),),
        test=(test_file,),
        batch_size=32,
        pairs_per_epoch=32 * 4,
        epochs=2,
        optimizer="adamw",
        lr=1e-3,
        weight_decay=0.01,
        augment=False,
        log_every=1,
        threads=2,
        eval_max_sets=300,
        sampler="uniform",
    )
    base.update(kw)
    return TrainConfig(**base)


def losses(run):
    return [r["loss"] for r in read_metrics(run) if "loss" in r]


def evals(run, descriptor="model"):
    return [r["eval"] for r in read_metrics(run) if r.get("descriptor") == descriptor]


@pytest.fixture(scope="module")
def finished(files, tmp_path_factory):
    run = str(tmp_path_factory.mktemp("runs") / "r1")
    cfg = small(files, epochs=3, pairs_per_epoch=32 * 6)
    status = train(cfg, run)
    return run, cfg, status


def test_run_directory_contract(finished, files):
    run, cfg, status = finished
    assert status["state"] == "done" and status["progress"] == 1.0
    assert json.load(open(os.path.join(run, "status.json")))["state"] == "done"
    assert TrainConfig.from_dict(json.load(open(os.path.join(run, "config.json")))) == cfg
    for name in (
        "model.pt",
        "model.ts",
        "set_losses.npz",
        "train.log",
        "untrained.pt",
        "checkpoints/last.pt",
        "checkpoints/epoch_3.pt",
    ):
        assert os.path.exists(os.path.join(run, name)), name
    rows = read_metrics(run)
    steps = [r for r in rows if "loss" in r]
    assert [r["step"] for r in steps] == list(range(1, 19))
    assert all(r["lr"] > 0 and r["pairs_per_s"] > 0 for r in steps)
    assert [r["epoch"] for r in rows if r.get("descriptor") == "model"] == [0, 1, 2, 3]
    assert len(evals(run, "sift")) == 1 and len(evals(run, "untrained_fresh")) == 1
    # the two untrained baselines: the same weights, BatchNorm statistics fresh / measured
    fresh, calibrated = (m.state_dict() for m in load_untrained(run).values())
    stats = ("running_mean", "running_var", "num_batches_tracked")
    assert all(
        torch.equal(fresh[k], calibrated[k]) for k in fresh if k.rsplit(".", 1)[-1] not in stats
    )
    assert fresh["features.1.running_var"].eq(1).all()
    assert not torch.equal(fresh["features.1.running_var"], calibrated["features.1.running_var"])
    # the TorchScript file and the state dict give the same descriptors
    x = torch.rand(5, 1, 32, 32) * 255
    ts, sd = torch.jit.load(os.path.join(run, "model.ts")), load_run_model(run)
    assert torch.allclose(ts(x), sd(x), atol=1e-5)
    sl = np.load(os.path.join(run, "set_losses.npz"))
    n_sets = len(load_patches(files[0])["cam_idxs"])
    assert sl["mean_edge_0"].shape == (n_sets,) and sl["count_0"].sum() == 6 * 32
    seen = sl["count_0"] > 0
    assert np.isfinite(sl["mean_edge_0"][seen]).all() and np.isnan(sl["mean_edge_0"][~seen]).all()


def test_training_reduces_the_loss_and_beats_the_untrained_model(finished):
    run, _, _ = finished
    ls = losses(run)
    assert np.mean(ls[-4:]) < np.mean(ls[:4]) - 0.05
    maps = [e["amos_map/test_patches.pt"] for e in evals(run)]
    assert maps[-1] > maps[0], maps


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_same_seed_same_losses_and_resume_after_cancel(files, tmp_path, precision):
    cfg = small(
        files,
        epochs=2,
        batch_size=16,
        pairs_per_epoch=16 * 3,
        test=(),
        dropout=0.3,
        augment=True,
        precision=precision,
        sift_baseline=False,
    )
    a, b = str(tmp_path / "a"), str(tmp_path / "b")
    train(cfg, a)
    os.makedirs(b)
    open(os.path.join(b, "cancel"), "w").close()  # stops after the first step
    assert train(cfg, b)["state"] == "cancelled"
    assert len(losses(b)) == 1
    with pytest.raises(ConfigError, match="already holds a run"):
        train(cfg, b)
    os.remove(os.path.join(b, "cancel"))
    assert train(None, b, resume=True)["state"] == "done"
    assert losses(a) == losses(b)  # identical, step for step, across the interruption
    sa = torch.load(os.path.join(a, "model.pt"))
    sb = torch.load(os.path.join(b, "model.pt"))
    assert all(torch.equal(sa[k], sb[k]) for k in sa)


def test_mixed_precision_computes_the_same_loss(files):
    """bf16 autocast is a faster way to the same function: from the same weights and batch
    the loss and the per-pair edges stay within bf16 rounding of fp32, in fp32 dtype."""
    from trainer.session import Session, native_bf16, resolve_precision

    cfg = small(files, dropout=0.0)
    a, b = Session(cfg), Session(dataclasses.replace(cfg, precision="bf16"))
    b.model.load_state_dict(a.model.state_dict())
    rng = a.rng(0)
    a.mixture.start_epoch(rng)
    x = a.batch(rng, 0, 0).x
    with torch.no_grad():
        (la, ea), (lb, eb) = a.loss(x), b.loss(x)
    assert lb.dtype == eb.dtype == torch.float32
    assert (ea - eb).abs().max().item() > 0  # the bf16 path did run
    assert abs(la.item() - lb.item()) < 0.02 and (ea - eb).abs().max().item() < 0.05
    assert resolve_precision("fp32", a.device) is None
    assert resolve_precision("bf16", a.device) is torch.bfloat16
    assert resolve_precision("auto", a.device) is (
        torch.bfloat16 if native_bf16(a.device) else None
    )
    with pytest.raises(ConfigError, match="precision must be one of"):
        TrainConfig.from_dict({"precision": "fp16"})


def test_non_finite_loss_fails_clearly(files, tmp_path, monkeypatch):
    from trainer import session as session_mod

    monkeypatch.setattr(
        session_mod.Session,
        "loss",
        lambda self, x: (torch.tensor(float("nan"), requires_grad=True), None),
    )
    run = str(tmp_path / "nan")
    with pytest.raises(NonFiniteLoss, match="5 consecutive non-finite losses"):
        train(small(files, test=()), run)
    st = json.load(open(os.path.join(run, "status.json")))
    assert st["state"] == "failed" and "non-finite" in st["message"]


def test_bad_input_errors(files, tmp_path):
    with pytest.raises(ConfigError, match="batch size 100000 is larger"):
        train(small(files, batch_size=100000, test=()), str(tmp_path / "big"))
    wrong = tmp_path / "wrong.pt"
    torch.save({"format": "amos-patches/2031", "patch_sets": torch.zeros(1)}, wrong)
    code = trainer_main(
        ["train", "--config", str(_cfg_file(tmp_path, str(wrong))), "--out", str(tmp_path / "w")]
    )
    assert code == 2
    st = json.load(open(tmp_path / "w" / "status.json"))
    assert st["state"] == "failed" and "wrong.pt" in st["message"]


def _cfg_file(tmp_path, data):
    p = tmp_path / "cfg.json"
    p.write_text(
        json.dumps({"datasets": [data], "batch_size": 8, "pairs_per_epoch": 16, "epochs": 1})
    )
    return p


def test_cli_train_and_evaluate_in_a_fresh_process(files, tmp_path):
    cfg = tmp_path / "c.json"
    cfg.write_text(
        json.dumps(
            {
                "datasets": [files[0]],
                "batch_size": 16,
                "pairs_per_epoch": 32,
                "epochs": 1,
                "threads": 1,
            }
        )
    )
    run = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": REPO}
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "trainer",
            "train",
            "--config",
            str(cfg),
            "--out",
            str(run),
            "--set",
            "augment=false",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert json.load(open(run / "config.json"))["augment"] is False
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "trainer",
            "evaluate",
            "--model",
            str(run),
            "--amos",
            files[1],
            "--max-sets",
            "30",
            "--pixels",
            "--untrained",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].split()[:2] == ["descriptor", "amos_map/test_patches.pt"]
    assert [ln.split()[0] for ln in lines[1:]] == [
        "SIFT",
        "pixels",
        "untrained_fresh",
        "untrained_calibrated",
        "run",
    ]
    r = subprocess.run(
        [sys.executable, "-m", "trainer", "train", "--config", str(tmp_path / "missing.json")],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert r.returncode == 2 and "no config file" in r.stderr


def test_sift_baseline_and_brown_fpr95(files, tmp_path):
    test = files[1]
    sift = amos_test(test, sift_describe, max_sets=30)
    assert 0.3 < sift <= 1.0
    data = load_patches(test)
    ps = data["patch_sets"][:60, :, 0].numpy()
    patches, labels, matches = to_brown(
        ps, data["patches_mask"][:60].numpy(), 200, np.random.default_rng(0)
    )
    save_brown(str(tmp_path / "b.pt"), patches, labels, matches)
    f_sift = brown_fpr95(str(tmp_path / "b.pt"), sift_describe)
    torch.manual_seed(0)
    f_rand = brown_fpr95(str(tmp_path / "b.pt"), model_describer(build_model("HardNet")))
    assert 0 <= f_sift < 0.5 and 0 <= f_rand <= 1


def test_pixel_baseline_ignores_gain_and_offset(files):
    """Normalised pixels are blind to a per-patch gain and offset (what the synthetic lighting
    mostly is) and see everything else."""
    ps = load_patches(files[1])["patch_sets"][:200, 0, 0]
    # patches with contrast: on a flat one the rounding to uint8 below is a change of its own
    ps = ps[ps[:, 16:80, 16:80].float().flatten(1).std(dim=1) > 20][:20]
    d = pixels_describe(ps, "amos")
    brighter = (ps.float() * 0.6 + 40).round().to(torch.uint8)
    assert d.shape == (20, 1024) and np.allclose(np.linalg.norm(d, axis=1), 1, atol=1e-5)
    dist = lambda a: np.linalg.norm(pixels_describe(a, "amos") - d, axis=1)  # noqa: E731
    assert dist(brighter).max() < 0.05  # rounding to uint8 only
    # a mirrored patch is another patch (median: a dark, nearly symmetric night patch can
    # be close to its own mirror image)
    assert np.median(dist(ps.flip(-1))) > 0.3
    assert 0.3 < amos_test(files[1], pixels_describe, max_sets=30) <= 1.0


def test_hpatches_protocol_on_a_tiny_release(tmp_path):
    from tests.test_hpatches import write_release

    write_release(tmp_path, np.random.default_rng(0))
    res = hpatches(str(tmp_path), sift_describe)
    assert res["hpatches_illum_e"] == pytest.approx(1.0)
    assert res["hpatches_view_t"] < 0.6 < res["hpatches_view_e"]
    assert res["hpatches_full"] == pytest.approx(
        np.mean([res[f"hpatches_full_{lv}"] for lv in "eht"])
    )
    with pytest.raises(FileNotFoundError):
        hpatches(str(tmp_path / "i_a"), sift_describe)


def test_reduction_orders_and_writes_a_valid_file(finished, files, tmp_path):
    edges = np.array([0.5, -0.2, 0.1, np.nan, 0.3])
    count = np.array([2, 1, 1, 0, 1])
    per = np.array([10, 10, 10, 10, 10])
    assert choose_sets(edges, count, per, "low", 20).tolist() == [1, 2]
    assert choose_sets(edges, count, per, "high", 20).tolist() == [0, 4]
    assert choose_sets(edges, count, per, "medium", 10).tolist() == [2]  # mean 0.175
    run, _, _ = finished
    out = tmp_path / "reduced.pt"
    assert (
        trainer_main(
            [
                "reduce",
                "--run",
                run,
                "--data",
                files[0],
                "--out",
                str(out),
                "--order",
                "high",
                "--patches",
                "500",
                "--batches",
                "3",
            ]
        )
        == 0
    )
    red, src = load_patches(str(out)), load_patches(files[0])
    assert 0 < int(red["patches_mask"].sum()) <= 500
    assert red["view_names"] == src["view_names"]


def test_in_batch_combination_with_brown_data(files, tmp_path):
    data = load_patches(files[0])
    patches, labels, matches = to_brown(
        data["patch_sets"][:, :, 0].numpy(),
        data["patches_mask"].numpy(),
        10,
        np.random.default_rng(0),
    )
    save_brown(str(tmp_path / "brown.pt"), patches, labels, matches)
    cfg = small(
        files,
        datasets=(
            DatasetSpec(files[0], frequency=3),
            DatasetSpec(str(tmp_path / "brown.pt"), "brown", 1),
        ),
        combine="in_batch",
        test=(),
        epochs=1,
        augment=True,
    )
    run = str(tmp_path / "mix")
    assert train(cfg, run)["state"] == "done"
    sl = np.load(os.path.join(run, "set_losses.npz"))
    assert sl["count_0"].sum() == 4 * 24 and sl["count_1"].sum() == 4 * 8


def test_amos_file_helper_trains_with_generalised_loss(tmp_path):
    path = amos_file(tmp_path / "g.pt", n_views=3, sets_per_view=10, n_imgs=4)
    cfg = TrainConfig(
        datasets=(DatasetSpec(path),),
        positives=3,
        batch_size=12,
        pairs_per_epoch=24,
        epochs=1,
        lr=1.0,
        sampler="uniform",
        threads=1,
        log_every=1,
    )
    run = str(tmp_path / "gen")
    assert train(cfg, run)["state"] == "done"
    losses = [r["loss"] for r in read_metrics(run) if "loss" in r]
    assert len(losses) == 2 and all(np.isfinite(losses))  # 24 sets / 12 per batch
    sl = np.load(os.path.join(run, "set_losses.npz"))
    assert sl["count_0"].sum() == 24  # every drawn set of 3 images has its loss


def test_matching_evaluation_of_a_run_and_its_torchscript_export(finished, tmp_path):
    """`evaluate --matching` puts the run beside SIFT, RootSIFT, pixels and its untrained
    network on image pairs; `export` writes TorchScript equal to the run's model."""
    from tests.test_matching import write_hpatches

    run = finished[0]
    write_hpatches(str(tmp_path / "hp"))
    env = {**os.environ, "PYTHONPATH": REPO}
    out = str(tmp_path / "m.json")
    r = subprocess.run(
        [sys.executable, "-m", "trainer", "evaluate", "--model", run, "--untrained", "--pixels"]
        + ["--matching", str(tmp_path / "hp"), "--max-keypoints", "300", "--json", out],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    res = json.load(open(out))["matching"]["hpatches: hp"]
    assert list(res) == ["illum", "view", "all"]
    names = ["SIFT", "RootSIFT", "pixels", "untrained_fresh", "untrained_calibrated", "r1"]
    assert list(res["all"]) == names
    for row in res["all"].values():
        assert row["pairs"] == 10 and 0 <= row["mma@3"] <= 1 and row["matches"] > 0
    assert res["all"]["SIFT"]["mma@3"] > 0.8  # small shifts of one photograph: easy
    assert "illum (5 pairs)" in r.stdout
    ts = str(tmp_path / "model.ts")
    r = subprocess.run(
        [sys.executable, "-m", "trainer", "export", "--model", run, "--torchscript", ts],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    x = torch.rand(16, 1, 32, 32) * 255
    with torch.no_grad():
        assert (torch.jit.load(ts)(x) - load_run_model(run)(x)).abs().max() <= 1e-5
