"""Patch sets larger than memory: the patch folder (`pipeline.patchsets.folder`) reads as the
`.pt` file does, converts both ways byte for byte, trains to the same losses, and refuses a
broken or hostile folder with a clear error."""

import json
import os

import numpy as np
import pytest
import torch

from pipeline.patchsets.file import PatchFileError, load_patches, to_file, to_folder
from pipeline.patchsets.folder import PatchFolderWriter, verify_folder
from trainer.config import DatasetSpec, TrainConfig
from trainer.data import load_amos
from trainer.evaluate import amos_test, pixels_describe
from trainer.rundir import read_metrics
from trainer.train import train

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


def training_losses(data: str, run: str, pairs: int = 24) -> list[float]:
    """The per-step losses of a short, seeded training run on `data` (a file or a folder)."""
    cfg = TrainConfig(
        datasets=(DatasetSpec(data),),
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
