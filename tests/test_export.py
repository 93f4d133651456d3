"""The export: correspondence against truth, the file formats, refusals, atomicity."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import pipeline.patchsets.file as patchfile
from curator.decisions import decide
from curator.stages.export.stage import ExportConfig, ExportError
from curator.stages.registry import run_stage
from curator.store import Store
from pipeline.patchsets.file import PatchFileError, load_patches, save_brown, save_patches, to_brown
from tests.conftest import query

from .conftest import copy_store

CFG = ExportConfig(test_views=1)


def test_files_and_manifest(exported):
    store, _, r = exported
    m = json.load(open(os.path.join(r.summary["path"], "manifest.json")))
    assert m["counts"]["train_sets"] > 0 and m["counts"]["test_sets"] > 0
    assert "nothing was reviewed" in m["note"]
    for rel, _digest in m["files"].items():
        assert os.path.exists(os.path.join(r.summary["path"], rel))
    assert "train_patches.pt" in m["files"] and "test_patches.pt" in m["files"]
    for name, v in m["views"].items():
        assert v["status"] == "auto"  # nothing was reviewed
        folder = os.path.join(r.summary["path"], "Train" if v["split"] == "train" else "Test", name)
        files = sorted(os.listdir(folder))
        images = [f for f in files if f.endswith(".jpg")]
        homs = [f for f in files if "." not in f]
        assert len(homs) == len(images) - 1  # every non-reference image has its H
        assert v["images"] == len(images) and 0 <= v["on_edges"] < len(images)
        H = np.loadtxt(os.path.join(folder, homs[0]))
        assert H.shape == (3, 3) and abs(H[2, 2] - 1) < 1e-9
        assert os.path.exists(os.path.join(r.summary["path"], "Masks", f"{name}.png"))
    n_sets = query(store, "SELECT COUNT(*) AS n FROM patch_sets")[0]["n"]
    assert n_sets == m["counts"]["train_sets"] + m["counts"]["test_sets"]
    # the light mix: images registered on edges (night, dusk, fog), per split and view
    assert (
        m["counts"]["train_images_on_edges"] + m["counts"]["test_images_on_edges"]
        == sum(v["on_edges"] for v in m["views"].values())
        > 0
    )
    # patches by the light of their image: every patch counted once, night among them
    sets = {
        r["view_id"]: r["n"]
        for r in query(store, "SELECT view_id, COUNT(*) AS n FROM patch_sets GROUP BY view_id")
    }
    for split in ("train", "test"):
        views = [v for v in m["views"].values() if v["split"] == split]
        assert all(sum(v["light"].values()) == v["images"] for v in views)
        assert sum(m["counts"][f"{split}_patches_by_light"].values()) == sum(
            sets[v["view_id"]] * v["images"] for v in views
        )
    assert (
        m["counts"]["train_patches_by_light"]["night"]
        + m["counts"]["test_patches_by_light"]["night"]
        > 0
    )
    assert "patches by light (day / dim / fog / night / unknown)" in r.line
    assert 0 < m["counts"]["train_median_ncc"] <= 1 and 0 < m["counts"]["test_median_ncc"] <= 1
    assert "median NCC of corresponding patches" in r.line


def test_sets_correspond_under_the_true_homographies(exported):
    store, truth, r = exported
    d = load_patches(os.path.join(r.summary["path"], "train_patches.pt"))
    m = json.load(open(os.path.join(r.summary["path"], "manifest.json")))
    worst = 0.0
    for k, name in enumerate(d["view_names"]):
        view_id = m["views"][name]["view_id"]
        cam = m["views"][name]["camera"]
        timgs = truth["cameras"][cam]["images"]
        members = [x for x in store.view_members(view_id) if x.status == "ok"]
        centres = d["LAFs"][d["cam_idxs"] == k][:, :, 2].numpy()
        pts = np.c_[centres, np.ones(len(centres))].T
        H_ref = np.array(timgs[members[0].path]["H"])
        for x in members[1:]:
            H_est = x.H_refined
            H_true = np.array(timgs[x.path]["H"]) @ np.linalg.inv(H_ref)
            a, b = H_est @ pts, H_true @ pts
            err = np.linalg.norm(a[:2] / a[2] - b[:2] / b[2], axis=0)
            worst = max(worst, float(err.max()))
    assert worst < 1.5  # the registration target's p95: relief and cast shadows move edges


def test_loads_in_a_fresh_python_with_documented_types(exported):
    _, _, r = exported
    code = (
        "import sys, torch\n"
        "d = torch.load(sys.argv[1], weights_only=True)\n"
        "p = d['patch_sets']\n"
        "assert p.dtype == torch.uint8 and p.ndim == 5 and tuple(p.shape[2:]) == (1, 96, 96)\n"
        "assert d['LAFs'].shape == (p.shape[0], 2, 3) and d['cam_idxs'].dtype == torch.int64\n"
        "assert d['patches_mask'].dtype == torch.bool\n"
        "assert d['patches_mask'].shape == p.shape[:2]\n"
        "assert isinstance(d['view_names'], list)\n"
        "print(p.shape[0])"
    )
    for f in ("train_patches.pt", "test_patches.pt"):
        out = subprocess.run(
            [sys.executable, "-c", code, os.path.join(r.summary["path"], f)],
            capture_output=True,
            text=True,
            cwd="/",
        )
        assert out.returncode == 0, out.stderr
        assert int(out.stdout) > 0


def test_round_trip_is_byte_identical(exported, tmp_path):
    _, _, r = exported
    src = os.path.join(r.summary["path"], "train_patches.pt")
    d = load_patches(src)
    again = str(tmp_path / "again.pt")
    save_patches(
        again,
        d["patch_sets"].numpy(),
        d["LAFs"].numpy(),
        d["cam_idxs"].numpy(),
        d["view_names"],
        d["patches_mask"].numpy(),
        d.get("collisions"),
    )
    assert open(again, "rb").read() == open(src, "rb").read()


def test_bad_patch_files_are_refused(tmp_path):
    import torch

    bad = tmp_path / "bad.pt"
    torch.save({"patch_sets": torch.zeros(2, 3, 96, 96, dtype=torch.uint8)}, bad)
    with pytest.raises(PatchFileError, match="missing"):
        load_patches(str(bad))
    with pytest.raises(PatchFileError, match="uint8"):
        save_patches(
            str(bad),
            np.zeros((2, 3, 1, 96, 96), np.float32),
            np.zeros((2, 2, 3)),
            np.zeros(2),
            ["a"],
            np.ones((2, 3), bool),
        )
    (tmp_path / "text.pt").write_text("hello")
    with pytest.raises(PatchFileError, match="cannot read"):
        load_patches(str(tmp_path / "text.pt"))
    old = tmp_path / "2019.pt"
    torch.save(
        (
            torch.zeros(4, 5, 1, 96, 96, dtype=torch.uint8),
            torch.zeros(4, 2, 3),
            torch.tensor([0, 0, 1, 1]),
        ),
        old,
    )
    d = load_patches(str(old))
    assert d["format"] == "amos-patches/2019" and d["patches_mask"].all()


def test_brown_export(tmp_path):
    rng = np.random.default_rng(0)
    sets = rng.integers(0, 255, (20, 4, 96, 96), dtype=np.uint8)
    mask = np.ones((20, 4), bool)
    patches, labels, matches = to_brown(sets, mask, 100, rng)
    assert patches.shape == (80, 64, 64) and labels.max() == 19
    assert matches.shape == (100, 3) and matches[:, 2].sum() == 50
    same = labels[matches[:, 0]] == labels[matches[:, 1]]
    assert (same == matches[:, 2].astype(bool)).all()
    save_brown(str(tmp_path / "b.pt"), patches, labels, matches)


def test_refusals_and_atomicity(exported, tmp_path, monkeypatch):
    store, _, r = exported
    with pytest.raises(ExportError, match="exists"):
        run_stage(store, "export", CFG, out=r.summary["path"])
    empty = Store(str(tmp_path / "empty.db"))
    with pytest.raises(ExportError, match="nothing to export"):
        run_stage(empty, "export", CFG, out=str(tmp_path / "x"))

    def killed(*a, **k):
        raise KeyboardInterrupt("killed halfway")

    monkeypatch.setattr(patchfile, "save_patches", killed)
    out = str(tmp_path / "half")
    with pytest.raises(KeyboardInterrupt):
        run_stage(store, "export", CFG, out=out)
    assert not os.path.exists(out)  # nothing that looks complete
    partial = [p for p in os.listdir(tmp_path) if p.startswith("half.partial-")]
    assert partial and not os.path.exists(os.path.join(tmp_path, partial[0], "manifest.json"))


def test_a_full_disk_is_a_clear_error_and_leaves_nothing(exported_store, tmp_path, monkeypatch):
    import builtins
    import errno

    class Full:
        """A file on a disk that fills after 1 MB (torch.save writes through it)."""

        def __init__(self, path, mode):
            self.f, self.n = builtins.open(path, mode), 0

        def write(self, b):
            self.n += len(b)
            if self.n > 1 << 20:
                raise OSError(errno.ENOSPC, "No space left on device")
            return self.f.write(b)

        def __getattr__(self, name):
            return getattr(self.f, name)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

    monkeypatch.setattr(patchfile, "open", Full, raising=False)  # the .pt file's writer
    out = str(tmp_path / "x")
    with pytest.raises(ExportError, match="out of disk space .* nothing was written"):
        run_stage(exported_store, "export", CFG, out=out)
    assert not [p for p in os.listdir(tmp_path) if p.startswith("x")]  # no partial folder


def test_reviewed_views_and_padding(views_store, tmp_path):
    store = copy_store(views_store[0], str(tmp_path / "r.db"))
    views = [v.id for v in store.view_page("to review")]
    for v in views:
        decide(store, v, "accept")
    decide(store, views[-1], "split", "test")
    short = views[0]
    decide(store, short, "drop_image", image_id=store.view_members(short)[3].image_id)
    r = run_stage(store, "export", ExportConfig(), out=str(tmp_path / "out"))
    assert r.summary["train_views"] == len(views) - 1 and r.summary["test_views"] == 1
    d = load_patches(os.path.join(r.summary["path"], "train_patches.pt"))
    mask = d["patches_mask"].numpy()
    assert not mask.all() and mask.any(axis=1).all()  # the short view is padded, marked False
    m = json.load(open(os.path.join(r.summary["path"], "manifest.json")))
    assert m["decisions_used"] and m["note"].startswith("reviewed")


def test_train_views_all_adds_the_views_nobody_reviewed(views_store, tmp_path):
    from curator.stages.export.split import select_views

    store = copy_store(views_store[0], str(tmp_path / "r.db"))
    views = [v.id for v in store.usable_views()]
    decide(store, views[0], "accept")
    decide(store, views[1], "reject", "sky")
    train, _, note = select_views(store, ExportConfig())
    assert [v.id for v in train] == [views[0]]  # reviewed: the accepted views only
    train, _, note = select_views(store, ExportConfig(train_views="all"))
    assert [v.id for v in train] == [v for v in views if v != views[1]]  # never the rejected
    assert "nobody reviewed (train_views=all)" in note


def test_an_export_that_rewrites_the_same_content_keeps_its_files_times(
    exported_store, exported, tmp_path
):
    """`train` reuses a finished run only on data older than the run: an export rewritten
    with the same content must not look new (and a changed one must)."""
    out = str(tmp_path / "out")
    run_stage(exported_store, "export", CFG, out=out)
    train = os.path.join(out, "train_patches.pt")
    os.utime(train, (1_000_000, 1_000_000))
    run_stage(exported_store, "export", CFG, out=out, overwrite=True)
    assert os.path.getmtime(train) == 1_000_000  # same sets, same bytes: the old time
    run_stage(exported_store, "export", ExportConfig(test_views=1, seed=5), out=out, overwrite=True)
    assert os.path.getmtime(train) > 1_000_000  # other sets: new data


def test_a_split_over_the_memory_budget_is_written_as_a_patch_folder(
    exported_store, exported, tmp_path
):
    """Sets that would not fit the budget go to a memory-mapped patch folder instead of the
    .pt file: the same sets, found by the trainer's and the app's readers."""
    from curator.runs import test_file_of, train_files
    from trainer.data import load_amos

    out = str(tmp_path / "out")
    cfg = ExportConfig(test_views=1, memory_budget_mb=1)  # the small archive's are ~20 MB
    r = run_stage(exported_store, "export", cfg, out=out)
    assert not os.path.exists(os.path.join(out, "train_patches.pt"))
    folder = os.path.join(out, "train_patches")
    want = load_patches(os.path.join(exported[2].summary["path"], "train_patches.pt"))
    got = load_patches(folder)
    for k in ("patch_sets", "LAFs", "cam_idxs", "patches_mask"):
        assert np.array_equal(want[k].numpy(), got[k].numpy()), k
    assert r.summary["train_sets"] == len(want["patch_sets"])
    assert train_files(exported_store)[0] == folder
    assert test_file_of(folder) == os.path.join(out, "test_patches")
    assert load_amos(folder).n_sets == len(want["patch_sets"])
    m = json.load(open(os.path.join(out, "manifest.json")))
    assert "train_patches/patch_sets.npy" in m["files"]  # checksummed like the files
    # and training on it goes exactly as on the .pt file, step for step, for the same seed
    from tests.test_patchsets import training_losses

    pt = os.path.join(exported[2].summary["path"], "train_patches.pt")
    losses = [training_losses(d, str(tmp_path / n), 16) for n, d in (("f", pt), ("d", folder))]
    assert len(losses[0]) == 2 and losses[0] == losses[1]


def test_default_holds_out_a_tenth_of_the_views_whole_cameras_at_a_time():
    from curator.stages.export.split import held_out
    from curator.store.types import View

    def view(i, cam):
        return View(i, cam, 0, "auto", "none", None, 10, 10, 1, None, 0.9)

    one_each = [view(i, f"c{i}") for i in range(25)]
    assert len(held_out(one_each, -1, 0)) == 2  # 10 % of 25, rounded
    assert held_out(one_each, -1, 0) == held_out(one_each, -1, 0) != held_out(one_each, -1, 1)
    assert len(held_out(one_each[:2], -1, 0)) == 1 and held_out(one_each[:1], -1, 0) == set()
    assert held_out(one_each, 0, 0) == set()
    # a camera with two views: both views go to test, or neither does
    paired = [view(0, "a"), view(1, "a"), view(2, "b"), view(3, "c")]
    for seed in range(8):
        held = held_out(paired, 1, seed)
        assert held and ({0, 1} <= held or not {0, 1} & held) and len(held) < 4
    only = [view(0, "a"), view(1, "a")]  # one camera: it cannot be both train and test
    assert held_out(only, -1, 0) == set()


def test_an_rgb_export_holds_the_grey_exports_sets_in_colour(exported_store, exported, tmp_path):
    """`modality rgb` (thesis "Data Modality"): the same sets as the grey export (points,
    angles, views, mask), three channels R, G, B whose luminance is the grey patch up to
    the decoders' rounding; the test file too, and the trainer reads it."""
    from pipeline.patchsets.file import luminance
    from trainer.data import load_amos

    out = str(tmp_path / "rgb")
    run_stage(exported_store, "export", ExportConfig(test_views=1, modality="rgb"), out=out)
    for name in ("train_patches.pt", "test_patches.pt"):
        grey = load_patches(os.path.join(exported[2].summary["path"], name))
        rgb = load_patches(os.path.join(out, name))
        for k in ("LAFs", "cam_idxs", "patches_mask"):
            assert np.array_equal(grey[k].numpy(), rgb[k].numpy()), (name, k)
        ps = rgb["patch_sets"].numpy()
        assert ps.shape == (*grey["patch_sets"].shape[:2], 3, 96, 96), name
        mask = rgb["patches_mask"].numpy()
        diff = np.abs(luminance(ps[mask]).astype(int) - grey["patch_sets"].numpy()[mask][:, 0])
        assert np.median(diff) <= 1 and np.percentile(diff, 99) <= 4, name
        # colour, not grey in three channels: the synthetic scenes have coloured surfaces
        assert np.abs(ps[mask][:, 0].astype(int) - ps[mask][:, 2]).mean() > 3, name
    assert load_amos(os.path.join(out, "train_patches.pt")).channels == 3
    import cv2

    sheets = sorted(f for f in os.listdir(os.path.join(out, "sheets")) if f.endswith("_sets.png"))
    sheet = cv2.imread(os.path.join(out, "sheets", sheets[0]))  # the sets drawn in colour
    assert np.abs(sheet[:, :, 0].astype(int) - sheet[:, :, 2]).mean() > 1
    m = json.load(open(os.path.join(out, "manifest.json")))
    assert m["config"]["modality"] == "rgb"
