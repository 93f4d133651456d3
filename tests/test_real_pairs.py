"""The real-photograph check: pairs built from scikit-image's bundled photographs
(`pipeline.real_pairs`, `amos-curator real-pairs`), correspondences that are right, targets
that are hard, and the scores per pair (`python -m trainer evaluate --real FILE`)."""

import numpy as np
import pytest

from pipeline.patchsets.file import PatchFileError, load_patches
from pipeline.real_pairs import (
    NOT_USED,
    PHOTOS,
    jitter,
    photo_pairs,
    relight,
    stereo_pairs,
    write_real_pairs,
)
from trainer.evaluate import pixels_describe, sift_describe
from trainer.real import format_real, real_check


def ncc(sets):
    """Median NCC of the central 64 x 64 windows of (reference, target) patches."""
    a = sets[:, 0, 16:80, 16:80].reshape(len(sets), -1).astype(float)
    b = sets[:, 1, 16:80, 16:80].reshape(len(sets), -1).astype(float)
    a -= a.mean(1, keepdims=True)
    b -= b.mean(1, keepdims=True)
    return float(np.median((a * b).sum(1) / np.sqrt((a * a).sum(1) * (b * b).sum(1) + 1e-9)))


@pytest.fixture(scope="module")
def pairs():
    return photo_pairs() + stereo_pairs()


def test_pairs_cover_every_photograph_and_never_the_textures(pairs):
    names = [p.name for p in pairs]
    assert names[:3] == ["astronaut/illum", "astronaut/view", "astronaut/both"]
    assert {n.split("/")[0] for n in names} == set(PHOTOS) | {"motorcycle"}
    assert not set(NOT_USED) & {n.split("/")[0] for n in names}
    assert all(len(p.sets) >= 100 and p.sets.shape[1:] == (2, 96, 96) for p in pairs)
    again = photo_pairs()  # seeded: the same check on every machine
    assert all(np.array_equal(a.sets, b.sets) for a, b in zip(pairs, again))


def test_correspondences_are_right_and_the_relighting_is_strong(pairs):
    by = {p.name: p.sets for p in pairs}
    stereo = by["motorcycle/stereo"]
    assert ncc(stereo) > 0.8  # the disparity planes map left windows onto the right image
    shuffled = np.stack([stereo[:, 0], np.roll(stereo[:, 1], 7, axis=0)], 1)
    assert abs(ncc(shuffled)) < 0.2
    for name in ("camera/illum", "chelsea/illum", "motorcycle/stereo+illum"):
        assert ncc(by[name]) < 0.9, name  # not undone by a gain and an offset


def test_relight_and_jitter_are_seeded_and_bounded():
    rgb = np.random.default_rng(0).integers(0, 256, (64, 80, 3), dtype=np.uint8)
    a = relight(rgb, np.random.default_rng(1), strong=True)
    assert a.shape == (64, 80) and a.dtype == np.uint8
    assert np.array_equal(a, relight(rgb, np.random.default_rng(1), strong=True))
    pts = np.array([[40.0, 30.0, 20.0]] * 200, np.float32)
    pj, aj = jitter(pts, np.zeros(200, np.float32), np.random.default_rng(2))
    assert np.abs(pj[:, :2] - pts[:, :2]).max() <= 0.05 * 1.333 * 20 + 1e-4
    assert np.abs(np.log2(pj[:, 2] / 20)).max() <= 0.15 + 1e-6 and np.abs(aj).max() <= 8


def test_the_pairs_file_is_scored_pair_by_pair(pairs, tmp_path, monkeypatch):
    import pipeline.real_pairs as rp

    few = [type(p)(p.name, p.sets[:150], p.points[:150]) for p in pairs[:3] + pairs[-1:]]
    monkeypatch.setattr(rp, "real_pairs", lambda seed=0: few)
    path = str(tmp_path / "real.pt")
    write_real_pairs(path)
    d = load_patches(path)
    assert d["view_names"] == [p.name for p in few] and d["patch_sets"].shape[1:] == (2, 1, 96, 96)
    res, counts = real_check({"SIFT": sift_describe, "pixels": pixels_describe}, path)
    assert counts == {p.name: 150 for p in few}
    for r in res.values():
        assert all(0 <= v <= 1 for v in r.values())
        assert r["mean"] == pytest.approx(np.mean([r[p.name] for p in few]))
    table = format_real(res, counts).splitlines()
    assert table[0].split() == ["pair", "sets", "SIFT", "pixels"]
    assert table[1].split()[:2] == ["astronaut/illum", "150"] and table[-1].startswith("mean")
    with pytest.raises(PatchFileError, match="two images"):
        real_check({"pixels": pixels_describe}, three_image_file(tmp_path))


def three_image_file(tmp_path):
    """An AMOS file with three images per set: not a pairs file."""
    from pipeline.patchsets.file import save_patches

    path = str(tmp_path / "three.pt")
    save_patches(
        path,
        np.zeros((4, 3, 1, 96, 96), np.uint8),
        np.zeros((4, 2, 3), np.float32),
        np.zeros(4, np.int64),
        ["v"],
        np.ones((4, 3), bool),
    )
    return path
