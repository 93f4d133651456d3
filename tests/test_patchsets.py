"""Patch sets larger than memory: the patch folder (`pipeline.patchsets.folder`) and the track
folder (`pipeline.patchsets.tracks`) read as their `.pt` files do, convert both ways, train to
the same losses, and refuse a broken or hostile folder with a clear error."""

import json
import os

import numpy as np
import pytest
import torch

from pipeline.patchsets.file import PatchFileError, load_patches, save_brown, to_file, to_folder
from pipeline.patchsets.folder import PatchFolderWriter, verify_folder
from pipeline.patchsets.tracks import (
    TrackFolderWriter,
    brown_to_tracks,
    load_tracks,
    tracks_to_brown,
    verify_tracks,
)
from trainer.config import DatasetSpec, TrainConfig
from trainer.data import load_amos, load_brown
from trainer.evaluate import amos_test, brown_fpr95, pixels_describe
from trainer.rundir import read_metrics
from trainer.samplers import make_sampler
from trainer.train import train

from .test_recipes import brown_file
from .test_trainer_data import amos_file, mapping_of


@pytest.fixture
def pair(tmp_path):
    """(a .pt file with collisions and a short view, the same sets as a folder)."""
    src = amos_file(tmp_path / "a.pt", short_view=3, collisions=True)
    return src, to_folder(src, str(tmp_path / "a.patches"), chunk=7)


def test_folder_reads_as_the_file_and_converts_back_byte_for_byte(pair, tmp_path):
    src, folder = pair
    a, b = load_patches(src), load_patches(folder)
    for k in ("patch_sets", "LAFs", "cam_idxs", "patches_mask"):
        assert torch.equal(a[k], b[k]), k
    assert a["view_names"] == b["view_names"] and a["collisions"] == b["collisions"]
    verify_folder(folder)
    back = to_file(folder, str(tmp_path / "back.pt"))
    with open(src, "rb") as f, open(back, "rb") as g:
        assert f.read() == g.read()  # the .pt `save_patches` writes for the same data
    # the trainer's view: mapped from the folder's file, the same batches, the same scores
    amos_f, amos_d = load_amos(src), load_amos(folder)
    assert mapping_of(amos_d.patches) == os.path.join(folder, "patch_sets.npy")
    sets, cols = np.array([0, 13, 40]), np.array([[0, 1], [2, 4], [1, 2]])
    assert torch.equal(amos_f.gather(sets, cols), amos_d.gather(sets, cols))
    score = [amos_test(p, pixels_describe, n_images=3) for p in (src, folder)]
    assert score[0] == score[1] and 0 < score[0] <= 1


def test_rgb_sets_convert_both_ways_and_other_channel_counts_are_refused(tmp_path):
    """The RGB form of the format (C = 3) goes file -> folder -> file unchanged; C = 2 is
    no AMOS Patches file."""
    from pipeline.patchsets.file import save_patches

    src = amos_file(tmp_path / "rgb.pt", n_views=2, sets_per_view=5, n_imgs=3, channels=3)
    folder = to_folder(src, str(tmp_path / "rgb.patches"), chunk=3)
    assert tuple(load_patches(folder)["patch_sets"].shape) == (10, 3, 3, 96, 96)
    back = to_file(folder, str(tmp_path / "back.pt"))
    with open(src, "rb") as f, open(back, "rb") as g:
        assert f.read() == g.read()
    d = load_patches(src)
    # the export's sink spills RGB sets over its budget into a folder, channels kept
    from pipeline.patchsets.file import PatchSink

    sink = PatchSink(
        str(tmp_path / "s.pt"), str(tmp_path / "s"), 3, 96, d["view_names"], budget=1, channels=3
    )
    blocks = [d[k].numpy() for k in ("patch_sets", "LAFs", "cam_idxs", "patches_mask")]
    sink.add(*(b[:4] for b in blocks))
    sink.add(*(b[4:] for b in blocks))
    spilled = load_patches(sink.close())
    assert torch.equal(spilled["patch_sets"], d["patch_sets"])
    # Brown pairs of RGB sets are cut from their luminance, a set at a time
    from pipeline.patchsets.file import luminance, to_brown

    ps, mask = d["patch_sets"].numpy(), d["patches_mask"].numpy()
    a = to_brown(ps, mask, 10, np.random.default_rng(0))
    b = to_brown(luminance(ps), mask, 10, np.random.default_rng(0))
    assert all(np.array_equal(x, y) for x, y in zip(a, b)) and a[0].shape == (30, 64, 64)
    two = d["patch_sets"].numpy()[:, :, :2]
    with pytest.raises(PatchFileError, match=r"C 1 \(grey\) or 3 \(RGB\)"):
        save_patches(
            str(tmp_path / "two.pt"),
            two,
            d["LAFs"].numpy(),
            d["cam_idxs"].numpy(),
            d["view_names"],
            d["patches_mask"].numpy(),
        )


def training_losses(data: str, run: str, pairs: int = 24, kind: str = "amos") -> list[float]:
    """The per-step losses of a short, seeded training run on `data` (a file or a folder)."""
    cfg = TrainConfig(
        datasets=(DatasetSpec(data, kind),),
        batch_size=8,
        pairs_per_epoch=pairs,
        epochs=1,
        sampler="uniform",
        threads=1,
        log_every=1,
        augment=True,
    )
    assert train(cfg, run)["state"] == "done"
    return [r["loss"] for r in read_metrics(run) if "loss" in r]


def test_training_on_a_folder_gives_the_losses_of_the_file(pair, tmp_path):
    src, folder = pair
    runs = [training_losses(p, str(tmp_path / name)) for name, p in (("f", src), ("d", folder))]
    assert len(runs[0]) == 3 and runs[0] == runs[1]


def test_a_broken_or_hostile_folder_is_refused(pair, tmp_path):
    _, folder = pair
    manifest = os.path.join(folder, "manifest.json")
    good = open(manifest).read()

    def expect(match):
        with pytest.raises(PatchFileError, match=match):
            load_patches(folder)

    m = json.loads(good)
    m["files"]["patch_sets.npy"]["shape"][0] += 1  # says more sets than the file holds
    open(manifest, "w").write(json.dumps(m))
    expect("manifest says")
    open(manifest, "wb").write(b"\xff\xfe not json")
    expect("cannot read")
    open(manifest, "w").write("[" * 100_000 + "]" * 100_000)  # nesting deeper than Python's
    expect("cannot read|not an AMOS Patches folder")
    open(manifest, "w").write(good)
    patches = os.path.join(folder, "patch_sets.npy")
    size = os.path.getsize(patches)
    with open(patches, "r+b") as f:
        f.truncate(size - 100)  # a copy cut short
    expect("cut short")
    os.remove(patches)
    os.symlink("/dev/zero", patches)
    expect("not a regular file")
    os.remove(patches)
    expect("cannot read")
    m = json.loads(good)
    m["files"]["LAFs.npy"] = "big"
    open(manifest, "w").write(json.dumps(m))
    expect("size in bytes")


def test_hostile_collision_lists_are_refused(pair):
    _, folder = pair
    coll = os.path.join(folder, "collisions.json")
    size = os.path.getsize(coll)
    os.remove(coll)
    os.mkfifo(coll)  # a reader would wait forever
    with pytest.raises(PatchFileError, match="not a regular file"):
        load_patches(folder)
    with pytest.raises(PatchFileError, match="not a regular file"):
        verify_folder(folder)
    os.remove(coll)
    bad = json.dumps([[999]] * 48)  # an index past the 48 sets
    open(coll, "w").write(bad.ljust(size))
    with pytest.raises(PatchFileError, match="one list of set indices"):
        load_patches(folder)


def test_a_failed_write_leaves_nothing_and_a_checksum_catches_a_flipped_byte(pair, tmp_path):
    _, folder = pair
    target = str(tmp_path / "half.patches")
    with (
        pytest.raises(PatchFileError, match="block of shape"),
        PatchFolderWriter(target, 5, 96, ["v0"]) as w,
    ):
        w.add(np.zeros((2, 5, 1, 96, 96), np.uint8), np.zeros((2, 2, 3)), [0, 0], np.ones((2, 5)))
        w.add(np.zeros((1, 4, 1, 96, 96), np.uint8), np.zeros((1, 2, 3)), [0], np.ones((1, 4)))
    assert sorted(os.listdir(tmp_path)) == ["a.patches", "a.pt"]  # no half folder left
    with open(os.path.join(folder, "LAFs.npy"), "r+b") as f:
        f.seek(300)
        byte = f.read(1)
        f.seek(300)
        f.write(bytes([byte[0] ^ 1]))
    with pytest.raises(PatchFileError, match="SHA-256"):
        verify_folder(folder)


def test_cli_converts_both_ways_and_refuses_to_overwrite(tmp_path):
    import subprocess
    import sys

    from .conftest import REPO

    def convert(src, dst):
        return subprocess.run(
            [sys.executable, "-m", "trainer", "convert", src, dst],
            cwd=REPO,
            capture_output=True,
            text=True,
        )

    src = amos_file(tmp_path / "a.pt")
    folder, back = str(tmp_path / "a.patches"), str(tmp_path / "b.pt")
    r = convert(src, folder)
    assert r.returncode == 0 and "48 patch sets" in r.stdout, r.stderr
    assert convert(folder, back).returncode == 0
    assert open(src, "rb").read() == open(back, "rb").read()
    r = convert(src, folder)
    assert r.returncode == 2 and "exists" in r.stderr
    brown, _ = brown_file(tmp_path / "b.pt", n_points=10)
    tracks, brown_back = str(tmp_path / "b.tracks"), str(tmp_path / "b2.pt")
    r = convert(brown, tracks)
    assert r.returncode == 0 and "30 patches of 10 tracks" in r.stdout, r.stderr
    assert convert(tracks, brown_back).returncode == 0
    for x, y in zip(*(torch.load(p, weights_only=True) for p in (brown, brown_back))):
        assert torch.equal(x, y)


@pytest.fixture
def brown_pair(tmp_path):
    """(a Brown file whose labels are shuffled, with image ids and test pairs; its track
    folder)."""
    path, _ = brown_file(tmp_path / "b.pt", n_points=40, per_point=3, images=6)
    patches, labels, _ = torch.load(path, weights_only=True)
    ids = np.load(path.replace(".pt", ".images.npy"))
    rng = np.random.default_rng(5)
    shuffle = rng.permutation(len(labels))  # a point's patches scattered through the file
    same = [(i, j, 1) for i, j in rng.integers(0, 40, (30, 1)) * 3 + [[0, 1]]]
    other = [(i, j, 0) for i, j in rng.integers(0, 120, (30, 2)) if i // 3 != j // 3]
    where = np.argsort(shuffle)  # old index -> index in the shuffled file
    matches = np.array([(where[i], where[j], s) for i, j, s in same + other])
    save_brown(path, patches.numpy()[shuffle], labels.numpy()[shuffle] * 7, matches, ids[shuffle])
    return path, brown_to_tracks(path, str(tmp_path / "b.tracks"), chunk=17)


def test_a_brown_file_and_its_track_folder_sample_score_and_train_alike(brown_pair, tmp_path):
    path, folder = brown_pair
    verify_tracks(folder)
    t = load_tracks(folder)
    assert len(t["labels"]) == 40 and (np.diff(t["offsets"]) == 3).all()
    assert mapping_of(torch.from_numpy(t["patches"])) == os.path.join(folder, "patches.npy")
    a, b = load_brown(path), load_brown(folder)
    assert np.array_equal(a.index.counts, b.index.counts)
    for kind in ("uniform", "images"):
        sa, sb = make_sampler(kind, a, 8, 2), make_sampler(kind, b, 8, 2)
        for k in range(4):
            (sets, cols), (sets_b, cols_b) = (s.next(np.random.default_rng(k)) for s in (sa, sb))
            assert np.array_equal(sets, sets_b) and np.array_equal(cols, cols_b)
            assert torch.equal(a.gather(sets, cols), b.gather(sets, cols))
            assert np.array_equal(
                a.images[a.index.at(sets, cols)], b.images[b.index.at(sets, cols)]
            )
    # the test pairs follow their patches into the folder's order
    assert brown_fpr95(path, pixels_describe) == brown_fpr95(folder, pixels_describe)
    runs = [
        training_losses(p, str(tmp_path / name), kind="brown")
        for name, p in (("f", path), ("d", folder))
    ]
    assert len(runs[0]) == 3 and runs[0] == runs[1]
    # and back: the patches by label, a label each, the pairs and ids carried along
    back = tracks_to_brown(folder, str(tmp_path / "back.pt"))
    again = load_tracks(brown_to_tracks(back, str(tmp_path / "again.tracks")))
    for k in ("patches", "offsets", "labels", "images", "matches"):
        assert np.array_equal(again[k], t[k]), k


def test_a_track_folder_keeps_long_tracks_in_an_index_not_a_table(tmp_path):
    """One point seen 3 000 times among 2 000 seen twice: 8 bytes per track of index, and a
    batch draws distinct, existing patches from tracks of any length."""
    lengths = np.array([3000] + [2] * 2000)
    with TrackFolderWriter(str(tmp_path / "t"), np.arange(len(lengths)) * 2, lengths, 32) as w:
        w.patches[:] = (np.arange(len(w.patches)) % 251)[:, None, None]
        w.close()
    data = load_brown(str(tmp_path / "t"))
    assert data.index.offsets.nbytes == 8 * (len(lengths) + 1)
    assert not hasattr(data.index, "table")
    s = make_sampler("uniform", data, 64, 2)
    for k in range(3):
        sets, cols = s.next(np.random.default_rng(k))
        idx = data.index.at(sets, cols)
        assert (idx >= 0).all() and (idx[:, 0] != idx[:, 1]).all()
        assert (idx >= data.index.offsets[sets][:, None]).all()
        assert (idx < data.index.offsets[sets + 1][:, None]).all()  # inside its own track


def test_a_broken_or_hostile_track_folder_is_refused(brown_pair, tmp_path):
    _, folder = brown_pair
    manifest = os.path.join(folder, "manifest.json")
    good = open(manifest).read()

    def expect(match):
        with pytest.raises(PatchFileError, match=match):
            load_tracks(folder)

    def rewrite(name, arr):
        np.save(os.path.join(folder, f"{name}.npy"), arr)
        m = json.loads(good)
        m["files"][f"{name}.npy"].update(
            shape=list(arr.shape), bytes=os.path.getsize(os.path.join(folder, f"{name}.npy"))
        )
        open(manifest, "w").write(json.dumps(m))

    offsets, matches = (load_tracks(folder)[k].copy() for k in ("offsets", "matches"))
    backwards = offsets.copy()
    backwards[[5, 6]] = backwards[[6, 5]]
    rewrite("offsets", backwards)
    expect("offsets must run from 0")
    short = offsets.copy()
    short[-1] -= 1
    rewrite("offsets", short)
    expect("offsets must run from 0")
    wraps = np.array([0, 2**63 - 1, -(2**63) + 5, *offsets[3:]])  # differences wrap round
    rewrite("offsets", wraps)
    expect("offsets must run from 0")
    rewrite("offsets", offsets)
    labels = load_tracks(folder)["labels"].copy()
    rewrite("labels", labels[::-1].copy())
    expect("labels must increase")
    rewrite("labels", labels)
    rewrite("matches", np.array([[0, 10**9, 1]]))
    expect("outside the 120 patches")
    rewrite("matches", matches)
    rewrite("images", np.zeros(7, np.int64))
    expect("7 image ids for 120 patches")
    m = json.loads(good)
    m["files"]["../../etc/passwd.npy"] = {"bytes": 1}
    open(manifest, "w").write(json.dumps(m))
    expect("another format")
    open(manifest, "w").write(good)
    patches = os.path.join(folder, "patches.npy")
    os.remove(patches)
    os.mkfifo(patches)  # a reader would wait forever
    expect("not a regular file")
    with pytest.raises(PatchFileError, match="labels must increase"):
        TrackFolderWriter(str(tmp_path / "w"), [3, 1], [2, 2], 32)
    # a Brown file whose test pairs name patches it does not have
    path, _ = brown_file(tmp_path / "bad.pt", n_points=4)
    p, lab, _ = torch.load(path, weights_only=True)
    for bad in ([[0, 12, 1]], [[-1, 0, 1]]):
        save_brown(path, p.numpy(), lab.numpy(), np.array(bad))
        with pytest.raises(PatchFileError, match="matches must be"):
            brown_to_tracks(path, str(tmp_path / "bad.tracks"))
    assert not os.path.exists(tmp_path / "bad.tracks")
    assert not os.path.exists(f"{tmp_path}/w.tmp-{os.getpid()}")
