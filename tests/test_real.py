"""The real-photograph check (`python -m trainer evaluate --real`): pairs built from
scikit-image's bundled photographs, correspondences that are right, targets that are hard,
and a table a user can read."""
import numpy as np
import pytest

from trainer.evaluate import pixels_describe, sift_describe
from trainer.real import (
    NOT_USED,
    PHOTOS,
    format_real,
    jitter,
    photo_pairs,
    real_check,
    relight,
    stereo_pairs,
)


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


def test_check_scores_and_formats_every_pair(pairs):
    few = [type(p)(p.name, p.sets[:150]) for p in pairs[:3] + pairs[-1:]]
    res = real_check({"SIFT": sift_describe, "pixels": pixels_describe}, few)
    for r in res.values():
        assert all(0 <= v <= 1 for v in r.values())
        assert r["mean"] == pytest.approx(np.mean([r[p.name] for p in few]))
    table = format_real(res, few).splitlines()
    assert table[0].split() == ["pair", "sets", "SIFT", "pixels"]
    assert table[1].split()[:2] == ["astronaut/illum", "150"] and table[-1].startswith("mean")
