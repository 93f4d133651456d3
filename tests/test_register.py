"""Two-view registration: SAD, features, ECC acceptance tests on wrong and unrelated pairs."""

import cv2
import numpy as np
import pytest

from pipeline.appearance import AppearanceConfig, cluster_representatives, describe_image
from pipeline.register import (
    EccConfig,
    corner_displacement,
    match_pair,
    refine_pair,
    sad_to_identity,
    sift_features,
)
from pipeline.viewpoints import ViewCluster, reduce_view


def scene(seed=0, shape=(480, 640)):
    """A textured frame with structure at several scales."""
    rng = np.random.default_rng(seed)
    img = np.zeros(shape, np.float32)
    for cell in (4, 16, 64):
        g = rng.random((shape[0] // cell + 2, shape[1] // cell + 2)).astype(np.float32)
        img += cv2.resize(g, shape[::-1], interpolation=cv2.INTER_CUBIC) * cell**0.5
    img = (img - img.min()) / (img.max() - img.min()) * 220 + 15
    return img.astype(np.uint8)


def shifted(img, H):
    """The image seen through H (reference -> image)."""
    return cv2.warpPerspective(
        img, H, img.shape[::-1], flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT
    )


H_TRUE = np.array([[1.002, 0.001, 3.2], [-0.001, 0.999, -2.1], [1e-6, 0, 1]])


def test_sad_is_resolution_independent():
    H = np.array([[1, 0, 20.0], [0, 1, 0], [0, 0, 1]])
    half = np.array([[1, 0, 10.0], [0, 1, 0], [0, 0, 1]])
    assert sad_to_identity(H, (700, 700)) == pytest.approx(sad_to_identity(half, (350, 350)))
    assert sad_to_identity(np.eye(3), (700, 700)) == 0


def test_features_and_magsac_recover_a_known_homography():
    ref = scene(1)
    img = shifted(ref, H_TRUE)
    m = match_pair(sift_features(ref), sift_features(img))
    assert m.inliers > 100
    assert corner_displacement(m.H, H_TRUE, (640, 480)) < 0.5
    r = refine_pair(ref, img, m.H)
    assert r.ok and r.rho > 0.9
    assert corner_displacement(r.H, H_TRUE, (640, 480)) < 0.1


def test_unrelated_pair_is_never_registered():
    """ECC may "converge" on unrelated images; the acceptance tests must still refuse."""
    a, b = scene(2), scene(3)
    fm = match_pair(sift_features(a), sift_features(b))
    assert fm.inliers < 50
    for H0 in (np.eye(3), H_TRUE):
        r = refine_pair(a, b, H0)
        assert not r.ok and r.reason


def test_converged_but_wrong_warp_is_refused():
    """Started far from the truth, ECC ends somewhere: the corner-shift test refuses it."""
    ref = scene(4)
    img = shifted(ref, H_TRUE)
    far = H_TRUE @ np.array([[1, 0, 9.0], [0, 1, 7.0], [0, 0, 1]])
    r = refine_pair(ref, img, far, cfg=EccConfig(max_shift_px=4.0))
    assert not r.ok


def test_dark_frame_is_never_wrongly_registered():
    """An almost black frame may fail or succeed, but an accepted warp must be right."""
    ref = scene(5)
    night = (shifted(ref, H_TRUE) * 0.03).astype(np.uint8)
    m = match_pair(sift_features(ref), sift_features(night))
    if m.H is not None and m.inliers > 50:  # CLAHE may recover a few matches ...
        assert corner_displacement(m.H, H_TRUE, (640, 480)) < 2  # ... but never wrong ones
    for H0 in (H_TRUE, H_TRUE @ np.array([[1, 0, 9.0], [0, 1, 7.0], [0, 0, 1]])):
        r = refine_pair(ref, night, H0)
        if r.ok:
            assert corner_displacement(r.H, H_TRUE, (640, 480)) < 1.0
        else:
            assert r.reason


def test_representatives_are_unique_and_nearest():
    rng = np.random.default_rng(0)
    desc = np.concatenate([rng.normal(c, 0.05, (30, 4)) for c in range(5)]).astype(np.float32)
    labels, reps = cluster_representatives(desc, AppearanceConfig(k=5))
    assert len(reps) == len(set(reps)) == 5
    assert sorted({labels[r] for r in reps}) == [0, 1, 2, 3, 4]
    labels, reps = cluster_representatives(desc[:4], AppearanceConfig(k=5))
    assert reps == [0, 1, 2, 3]  # fewer images than K: keep all


def test_global_descriptor_separates_scenes_more_than_light():
    a = cv2.cvtColor(scene(6), cv2.COLOR_GRAY2BGR)
    darker = (a * 0.7).astype(np.uint8)
    other = cv2.cvtColor(scene(7), cv2.COLOR_GRAY2BGR)
    da, dd, do = (describe_image(x) for x in (a, darker, other))
    assert np.linalg.norm(da) == pytest.approx(1, abs=1e-5)
    assert np.linalg.norm(da - dd) < np.linalg.norm(da - do)


def test_reduce_view_keeps_reference_and_is_seeded():
    members = {i: None for i in range(30)}
    v = ViewCluster(7, members)
    a = reduce_view(v, 10, "00000001", 0)
    assert len(a) == 10 and 7 in a and a == reduce_view(v, 10, "00000001", 0)
    assert a != reduce_view(v, 10, "00000002", 0)
    assert reduce_view(v, 50, "00000001", 0) == list(range(30))


def test_reduction_by_appearance_keeps_a_rare_condition():
    """A demo-sized view: 56 daylight members around one look, 4 night members around
    another, reduced to 24: a uniform draw keeps ~1.6 of the night; the appearance-stratified
    reduction (4 groups taking turns, ~6 places each) keeps all of them."""
    rng = np.random.default_rng(0)
    day, night = rng.normal(size=16), rng.normal(size=16)
    rare = {5, 12, 33, 58}
    desc = np.array([(night if i in rare else day) + 0.05 * rng.normal(size=16) for i in range(60)])
    v = ViewCluster(0, {i: None for i in range(60)})
    kept = reduce_view(v, 24, "00000001", 0, desc)
    assert len(kept) == 24 and 0 in kept and rare <= set(kept)
    assert kept == reduce_view(v, 24, "00000001", 0, desc)  # seeded: the same every run
    uniform = [len(rare & set(reduce_view(v, 24, f"{c:08d}", 0))) for c in range(50)]
    assert np.mean(uniform) < 2


def test_torchscript_global_model(tmp_path):
    torch = pytest.importorskip("torch")
    from trainer.global_model import load_global_model

    class Tiny(torch.nn.Module):
        def forward(self, x):
            return torch.nn.functional.adaptive_avg_pool2d(x, 2)

    path = tmp_path / "m.pt"
    torch.jit.script(Tiny()).save(str(path))
    describe = load_global_model(str(path))
    out = describe([np.zeros((40, 60, 3), np.uint8), np.full((50, 50, 3), 200, np.uint8)])
    assert out.shape == (2, 12) and np.allclose(np.linalg.norm(out, axis=1), 1, atol=1e-5)
    with pytest.raises(FileNotFoundError):
        load_global_model(str(tmp_path / "missing.pt"))


def test_reduction_by_illumination_level_keeps_dusk_the_descriptor_does_not_see():
    """Dusk frames whose global descriptors look like daylight: grouped by appearance they
    compete with 50 daylight frames; grouped by brightness level (what the views stage
    passes) every dusk and night frame of the view is kept."""
    rng = np.random.default_rng(1)
    day, night = rng.normal(size=16), rng.normal(size=16)
    dusk, dark = set(range(3, 60, 10)), {7, 29, 41, 55}
    desc = np.array([(night if i in dark else day) + 0.05 * rng.normal(size=16) for i in range(60)])
    grey = np.array([20.0 if i in dark else 60.0 if i in dusk else 120.0 for i in range(60)])
    grey += rng.uniform(-5, 5, 60)
    v = ViewCluster(0, {i: None for i in range(60)})
    by_level = reduce_view(v, 24, "00000001", 0, desc, grey)
    assert len(by_level) == 24 and (dusk | dark) <= set(by_level)
    assert not dusk <= set(reduce_view(v, 24, "00000001", 0, desc))


def test_the_reference_becomes_the_frame_with_the_most_typical_edges():
    """A view whose clustering seed is lit unlike the others (here: a stripe of strong edges
    no other frame has) is re-anchored on a typical frame; every homography then maps the
    new reference to its image, and a joined frame (matched on structure, no inliers) is
    never chosen however typical it looks."""
    from pipeline.register import PairMatch
    from pipeline.viewpoints import ViewpointConfig, reanchor, structure_medoid

    base = scene(3)
    shifts = [(0, 0), (2.0, -1.0), (-1.5, 2.5), (3.0, 1.0), (-2.0, -2.0), (1.0, 3.0)]
    Hs = [np.array([[1, 0, dx], [0, 1, dy], [0, 0, 1]], float) for dx, dy in shifts]
    frames = [shifted(base, H) for H in Hs]
    odd = frames[0].copy()
    odd[100:380:8, :] = 255  # the seed: edges of a light nobody else saw
    frames[0] = odd
    feats = [sift_features(f) for f in frames]
    members = {0: PairMatch(np.eye(3), 500, 500, 0.0, 0.0)}
    for i in range(1, 6):  # what the clustering stored: seed -> image
        members[i] = PairMatch(Hs[i], 0 if i == 5 else 300, 400, 0.0, 0.0)
    view = ViewCluster(0, members)
    size = (base.shape[1], base.shape[0])
    anchor = structure_medoid(view, list(range(6)), lambda i: frames[i], size)
    assert anchor not in (0, 5)
    moved = reanchor(view, list(range(6)), anchor, feats, ViewpointConfig())
    assert moved.reference == anchor and np.allclose(moved.members[anchor].H, np.eye(3))
    for i in range(6):  # anchor -> image i, matched again or composed
        truth = Hs[i] @ np.linalg.inv(Hs[anchor])
        assert corner_displacement(moved.members[i].H, truth, size) < 0.5, i
    assert moved.members[5].inliers == 0  # the joined frame was composed, not matched
