"""The thesis' final recipes and their parts: the two presets run on the CPU at tiny size
through the same code path, the images sampler (few source images per batch) on Brown data
with image ids, and the PCA fitted on one dataset."""

import json
import os

import numpy as np
import pytest
import torch

from pipeline.config import ConfigError
from pipeline.patchsets.file import PatchFileError, brown_images, save_brown
from trainer.config import TrainConfig
from trainer.data import load_brown
from trainer.rundir import read_metrics
from trainer.samplers import make_sampler
from trainer.train import train

from .test_trainer_data import amos_file


def brown_file(path, n_points=30, per_point=3, images=8, seed=0, with_ids=True):
    """A Brown tuple of textured 64-px patches: `per_point` noisy views of each point, each
    from its own random source image (ids 0..images-1)."""
    rng = np.random.default_rng(seed)
    base = rng.uniform(0, 255, (n_points, 1, 64, 64))
    patches = np.clip(base + rng.normal(0, 8, (n_points, per_point, 64, 64)), 0, 255)
    labels = np.repeat(np.arange(n_points), per_point)
    ids = np.stack([rng.choice(images, per_point, replace=False) for _ in range(n_points)])
    save_brown(
        str(path),
        patches.reshape(-1, 64, 64).astype(np.uint8),
        labels,
        np.zeros((0, 3)),
        ids.ravel() if with_ids else None,
    )
    return str(path), ids.ravel()


def test_images_sampler_fills_a_batch_from_as_few_images_as_possible(tmp_path):
    path, ids = brown_file(tmp_path / "b.pt", n_points=60, per_point=3, images=6)
    data = load_brown(path)
    assert np.array_equal(data.images, ids)
    per_image = np.bincount(ids)  # ~30 points seen in each of the 6 images
    s = make_sampler("images", data, 12, 2)
    for k in range(5):
        rng = np.random.default_rng(k)
        sets, cols = s.next(rng)
        assert len(set(sets.tolist())) == 12 and (cols[:, 0] != cols[:, 1]).all()
        patch = data.index.at(sets, cols)
        assert (patch >= 0).all()
        first = data.images[patch[:, 0]]
        assert len(set(first.tolist())) == 1 and per_image[first[0]] >= 12  # one image
    uniform = make_sampler("uniform", data, 12, 2)  # Brown's default: any image
    sets, cols = uniform.next(np.random.default_rng(0))
    assert len(set(data.images[data.index.at(sets, cols[:, :1])[:, 0]].tolist())) > 1
    plain, _ = brown_file(tmp_path / "plain.pt", with_ids=False)
    with pytest.raises(ConfigError, match="no source image ids"):
        make_sampler("images", load_brown(plain), 8, 2)
    # a point with two patches of one image (UBC's ids name reference images): its positive
    # comes from another image whenever it has one
    path, ids = brown_file(tmp_path / "dup.pt", n_points=20, per_point=3, images=4, seed=3)
    data = load_brown(path)
    every = data.index.rows(np.arange(data.n_sets))  # 3 patches per point
    data.images[every[:, 1]] = data.images[every[:, 0]]
    s = make_sampler("images", data, 8, 2)
    for k in range(10):
        sets, cols = s.next(np.random.default_rng(k))
        imgs = data.images[data.index.at(sets, cols)]
        assert (imgs[:, 0] != imgs[:, 1]).all()


def test_image_ids_from_a_text_file_and_bad_ones(tmp_path):
    plain, ids = brown_file(tmp_path / "plain.pt", n_points=10, with_ids=False)
    txt = tmp_path / "interest.txt"
    txt.write_text("".join(f"{i} 10.5 20.25 0.3 4.0\n" for i in ids))  # UBC's columns
    assert np.array_equal(load_brown(plain, images=str(txt)).images, ids)
    (tmp_path / "short.txt").write_text("1 0 0 0 0\n")
    with pytest.raises(PatchFileError, match="1 image ids for 30 patches"):
        load_brown(plain, images=str(tmp_path / "short.txt"))
    (tmp_path / "words.txt").write_text("a b\n" * 30)
    with pytest.raises(PatchFileError, match="not one integer image id"):
        load_brown(plain, images=str(tmp_path / "words.txt"))
    with pytest.raises(PatchFileError, match="no such file"):
        load_brown(plain, images=str(tmp_path / "missing.txt"))
    # ids given for a file win over a broken file of ids beside it
    with_beside, _ = brown_file(tmp_path / "beside.pt", n_points=10)
    np.save(with_beside.replace(".pt", ".images.npy"), np.zeros(3, np.int64))
    assert np.array_equal(load_brown(with_beside, images=str(txt)).images, ids)
    with pytest.raises(ConfigError, match="brown data only"):
        TrainConfig.from_dict({"datasets": [{"path": "a.pt", "images": str(txt)}]})
    with pytest.raises(ConfigError, match="pca_dim 128 is more than HardNet8-local4's 64"):
        TrainConfig.from_dict({"model": "HardNet8-local4", "pca_dim": 128})
    # a file rewritten without ids loses the old file's ids
    with_ids, _ = brown_file(tmp_path / "again.pt", n_points=10)
    assert load_brown(with_ids).images is not None
    brown_file(tmp_path / "again.pt", n_points=10, with_ids=False)
    assert load_brown(with_ids).images is None
    # an AMOS view's images as Brown ids: view x images per set + column
    mask = np.array([[1, 1, 0], [1, 1, 1]], bool)
    assert brown_images(mask, np.array([0, 2])).tolist() == [0, 1, 6, 7, 8]


@pytest.mark.parametrize("preset", ["hardnet8-univ", "hardnet8-pt"])
def test_final_presets_run_three_steps_on_the_cpu(tmp_path, preset):
    """The thesis' recipes as shipped, only made tiny: their own datasets replaced by small
    files of the same kinds, batches of 8, 3 steps."""
    amos = amos_file(tmp_path / "a.pt", n_views=3, sets_per_view=8, n_imgs=4)
    lib, ids = brown_file(tmp_path / "lib.pt", seed=1, with_ids=False)
    (tmp_path / "interest.txt").write_text("".join(f"{i} 1 2 0 3\n" for i in ids))
    other, _ = brown_file(tmp_path / "col.pt", seed=2)
    shipped = TrainConfig.load(preset)
    files = {"amos": [amos], "brown": [lib, other, other]}
    datasets = []
    for d in shipped.datasets:  # the same kinds, and UBC's ids from a text file as shipped
        spec = {"path": files[d.kind].pop(0), "kind": d.kind}
        if d.images:
            spec["images"] = str(tmp_path / "interest.txt")
        datasets.append(spec)
    cfg = TrainConfig.load(
        preset,
        [
            f"datasets={json.dumps(datasets)}",
            "test=[]",
            "batch_size=8",
            "pairs_per_epoch=24",
            "epochs=1",
            "threads=1",
            "log_every=1",
            "sift_baseline=false",
        ],
    )
    keep = ("model", "pca_dim", "pca_dataset", "sampler", "loss", "loss_margin", "combine")
    assert all(getattr(cfg, k) == getattr(shipped, k) for k in keep)
    run = str(tmp_path / "run")
    assert train(cfg, run)["state"] == "done"
    losses = [r["loss"] for r in read_metrics(run) if "loss" in r]
    assert len(losses) == 3 and np.isfinite(losses).all()
    model = torch.jit.load(os.path.join(run, "model.ts"))
    with torch.no_grad():
        assert model(torch.rand(2, 1, 32, 32) * 255).shape == (2, 128 if cfg.pca_dim else 256)


def test_the_recipes_are_the_thesis_numbers():
    univ, pt = TrainConfig.load("hardnet8-univ"), TrainConfig.load("hardnet8-pt")
    assert (univ.model, univ.epochs, univ.pairs_per_epoch, univ.batch_size) == (
        "HardNet8",
        20,
        5_000_000,
        3072,
    )
    assert univ.loss_kind() == "generalised" and univ.positives == 2
    assert [d.kind for d in univ.datasets] == ["amos", "brown"] and univ.combine == "batch"
    assert (pt.model, pt.pca_dim, pt.epochs, pt.batch_size, pt.loss_margin) == (
        "HardNet8-512",
        128,
        40,
        9000,
        0.5,
    )
    assert pt.sampler == "images" and "liberty" in pt.datasets[pt.pca_dataset].path
    for cfg in (univ, pt):
        assert (cfg.lr, cfg.schedule, cfg.optimizer) == (3.0, "onecycle", "sgd")


def test_pca_on_one_dataset(tmp_path):
    """HardNet8-PT's PCA is fitted on Liberty alone: the components follow that dataset."""
    amos = amos_file(tmp_path / "a.pt", n_views=2, sets_per_view=8, n_imgs=3)
    lib, _ = brown_file(tmp_path / "lib.pt")
    base = dict(
        datasets=[{"path": amos}, {"path": lib, "kind": "brown"}],
        model="HardNet",
        pca_dim=8,
        batch_size=8,
        pairs_per_epoch=8,
        epochs=1,
        threads=1,
        sampler="uniform",
        sift_baseline=False,
    )
    comps = []
    for which in (0, 1):
        run = str(tmp_path / f"r{which}")
        assert train(TrainConfig.from_dict({**base, "pca_dataset": which}), run)["state"] == "done"
        comps.append(torch.load(os.path.join(run, "model.pt"))["components"])
    assert not torch.allclose(comps[0], comps[1], atol=1e-3)
    with pytest.raises(ConfigError, match="pca_dataset 2: there are 2 datasets"):
        train(TrainConfig.from_dict({**base, "pca_dataset": 2}), str(tmp_path / "bad"))
