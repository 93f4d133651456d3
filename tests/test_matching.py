"""Image-level matching: the keypoint -> patch convention, `describe`, the homography
metrics on hand-computed cases, the pair sources."""

import os
import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch

from tests.conftest import REPO
from trainer.describe import (
    Keypoints,
    at_keypoints,
    describe_image,
    detect,
    keypoint_patches,
    load_features,
    network_describer,
    pixels_describer,
    rootsift_features,
    save_features,
    sift_features,
)
from trainer.matching import (
    Pair,
    corner_error,
    error_auc,
    evaluate_pairs,
    match_errors,
    mutual_nn,
    score_pair,
)
from trainer.models import build_model, export_torchscript
from trainer.pairs import HPATCHES_EXCLUDED, hpatches_sequences, source_pairs, synthetic_pairs


def photo(h=300, w=400):
    """A textured, non-square grey image (scikit-image's camera, cropped)."""
    import skimage.data

    return np.ascontiguousarray(skimage.data.camera()[50 : 50 + h, 30 : 30 + w])


def test_corner_error_hand_computed_and_width_height_not_swapped():
    # A 100 x 50 image (W = 100, H = 50); the estimate doubles x: the corners (0, 0),
    # (100, 0), (100, 50), (0, 50) move by 0, 100, 100, 0 -> mean 50. With W and H swapped
    # the corners would be (50, 0), (50, 100), ...: mean 25.
    assert corner_error(np.diag([2.0, 1, 1]), np.eye(3), 100, 50) == 50.0
    assert corner_error(np.diag([2.0, 1, 1]), np.eye(3), 50, 100) == 25.0
    T = np.array([[1, 0, 3], [0, 1, 4], [0, 0, 1.0]])  # a 3-4-5 shift: every corner 5 px off
    assert corner_error(T, np.eye(3), 640, 480) == pytest.approx(5.0, abs=1e-12)
    assert corner_error(None, np.eye(3), 640, 480) == float("inf")


def test_auc_counts_failures_as_infinite_error():
    # errors 0.5, 2 and a failure: the cumulative curve (0, 0) (0.5, 1/3) (2, 2/3), flat after
    auc = error_auc([0.5, 2.0, float("inf")], (1, 3, 5))
    assert auc[1] == pytest.approx(0.25)
    assert auc[3] == pytest.approx(0.5)
    assert error_auc([float("inf")] * 3, (1, 3))[3] == 0.0
    assert error_auc([0.0, 0.0], (1,))[1] == pytest.approx(1.0)


def test_mma_counts_matches_within_threshold_of_the_true_homography():
    H = np.array([[1.1, 0.05, 10], [-0.02, 0.95, 5], [1e-4, 0, 1.0]])
    xy1 = np.array([[10.0, 20], [100, 50], [200, 150]])
    proj = cv2.perspectiveTransform(xy1[None], H)[0]
    xy2 = proj + np.array([[0.5, 0], [0, 2.5], [20, 0]])
    m = np.array([[0, 0], [1, 1], [2, 2]])
    assert np.allclose(match_errors(xy1, xy2, m, H), [0.5, 2.5, 20])
    desc = np.eye(3, dtype=np.float32)
    pair = Pair("p", "g", np.zeros((200, 300), np.uint8), np.zeros((200, 300), np.uint8), H)
    r = score_pair(xy1, desc, xy2, desc, pair)
    assert r.matches == 3 and r.mma[0] == pytest.approx(1 / 3) and r.mma[2] == pytest.approx(2 / 3)
    assert r.corner_error == float("inf")  # fewer than 4 matches: a failure, not a skip


def test_mutual_nearest_neighbours_and_ratio_test():
    a = np.array([[1.0, 0], [0.9, 0.1], [0, 1]], np.float32)
    b = np.array([[1.0, 0], [0, 1]], np.float32)
    # a0 and a1 both pick b0; b0 picks a0: only (0, 0) and (2, 1) are mutual
    assert mutual_nn(a, b).tolist() == [[0, 0], [2, 1]]
    c = np.array([[1.0, 0], [0.98, 0.02], [0, 1]], np.float32)
    q = np.array([[0.99, 0.01]], np.float32)  # as close to c0 as to c1: ambiguous
    assert mutual_nn(q, c).tolist() == [[0, 0]] and mutual_nn(q, c, ratio=0.8).tolist() == []
    assert mutual_nn(np.zeros((0, 2), np.float32), b).shape == (0, 2)


def test_sift_matching_recovers_a_known_homography_on_a_non_square_image():
    a = photo()
    h, w = a.shape
    H = np.array([[0.95, 0.08, 12], [-0.06, 1.02, -8], [5e-5, -3e-5, 1.0]])
    b = cv2.warpPerspective(a, H, (w, h))
    res = evaluate_pairs({"SIFT": sift_features}, [Pair("cam", "view", a, b, H)], 800)
    r = res["view"]["SIFT"]
    assert r["pairs"] == 1 and r["matches"] > 100
    assert r["mma@3"] > 0.8 and r["auc@3"] > 0.6  # the corner error is under a pixel
    # the same matches scored against a wrong truth fail
    wrong = evaluate_pairs({"SIFT": sift_features}, [Pair("cam", "view", a, b, np.eye(3))], 800)
    assert wrong["view"]["SIFT"]["mma@3"] < 0.2 and wrong["view"]["SIFT"]["auc@5"] == 0.0


def test_an_image_shared_by_pairs_is_described_once_with_the_same_results():
    """A reference against several conditions: detected and described once per content, and
    the figures are those of describing it afresh for every pair."""
    a = photo()
    h, w = a.shape
    pairs = []
    for k, t in enumerate((6, -9, 14)):
        H = np.array([[1.0, 0.02 * k, t], [-0.01 * k, 1.0, -t / 2], [0, 0, 1.0]])
        pairs.append(Pair("cam", f"cond{k}", a.copy(), cv2.warpPerspective(a, H, (w, h)), H))
    calls = []

    def counted(gray, kps):
        calls.append(gray.shape)
        return sift_features(gray, kps)

    shared = evaluate_pairs({"SIFT": counted}, pairs, 500)
    assert len(calls) == 4  # the reference once, each warped image once
    apart = [evaluate_pairs({"SIFT": sift_features}, [p], 500)[p.group] for p in pairs]
    assert [shared[p.group] for p in pairs] == apart


def test_patch_convention_follows_the_keypoint_orientation():
    """A picture turned 90 degrees clockwise: its keypoints' OpenCV angles grow by 90 and
    their patches are the same pixels (the sign convention of trainer.describe)."""
    g = photo(256, 256)
    r = cv2.rotate(g, cv2.ROTATE_90_CLOCKWISE)  # (x, y) -> (h - 1 - y, x)
    k1, k2 = detect(g, 400), detect(r, 400)
    mapped = np.stack([g.shape[0] - 1 - k1.xy[:, 1], k1.xy[:, 0]], 1)
    d = np.linalg.norm(mapped[:, None] - k2.xy[None], axis=2)
    j = d.argmin(1)
    same = (d.min(1) < 0.5) & (np.abs(k1.size - k2.size[j]) < 0.1)
    assert same.sum() > 30
    assert np.median((k2.angle[j[same]] - k1.angle[same]) % 360) == pytest.approx(90, abs=1)
    p1 = keypoint_patches(g, k1, 6).astype(float)[same]
    p2 = keypoint_patches(r, k2, 6).astype(float)[j[same]]
    flipped = Keypoints(k1.xy, k1.size, -k1.angle, k1.response)
    q1 = keypoint_patches(g, flipped, 6).astype(float)[same]
    q2 = keypoint_patches(r, Keypoints(k2.xy, k2.size, -k2.angle, k2.response), 6)
    right = np.median(np.abs(p1 - p2).mean((1, 2)))
    wrong = np.median(np.abs(q1 - q2.astype(float)[j[same]]).mean((1, 2)))
    assert right < 12 and wrong > 3 * right


def test_patch_side_is_magnification_times_size():
    """A white disc of diameter D on black, a keypoint of size D at its centre: at
    magnification 2 the 32-px patch spans 2 D, so the disc fills its middle half."""
    img = np.zeros((400, 400), np.uint8)
    cv2.circle(img, (200, 200), 40, 255, -1, cv2.LINE_AA)
    kp = Keypoints.from_array([[200, 200, 80, 0]])
    p = keypoint_patches(img, kp, magnification=2.0)[0]
    row = p[16] > 127
    assert 15 <= row.sum() <= 17  # 16 of 32 pixels: the disc's diameter, half the side


def test_describe_handles_no_texture_bad_keypoints_and_saves_features(tmp_path):
    describe = network_describer(build_model("HardNet"))
    flat = np.full((240, 320), 128, np.uint8)
    f = describe_image(describe, flat)
    assert len(f.keypoints) == 0 and f.descriptors.shape == (0, 128)
    assert sift_features(flat, f.keypoints).shape == (0, 128)
    assert at_keypoints(pixels_describer)(flat, f.keypoints).shape == (0, 1024)
    with pytest.raises(ValueError):
        Keypoints.from_array([[10, 10, -1, 0]])
    img = photo()
    f = describe_image(describe, img, max_keypoints=50)
    assert 0 < len(f.keypoints) <= 50 and f.descriptors.shape == (len(f.keypoints), 128)
    assert np.allclose(np.linalg.norm(f.descriptors, axis=1), 1, atol=1e-5)
    save_features(str(tmp_path / "x.npz"), f)
    back = load_features(str(tmp_path / "x.npz"))
    assert np.array_equal(back.descriptors, f.descriptors)
    assert np.array_equal(back.keypoints.xy, f.keypoints.xy)
    root = rootsift_features(img, f.keypoints)
    assert root.shape == (len(f.keypoints), 128) and (root >= 0).all()


def test_half_precision_is_finite_on_flat_patches_and_torchscript_matches(tmp_path):
    torch.manual_seed(0)
    model = build_model("HardNet").train()
    with torch.no_grad():  # BatchNorm statistics as a trained model has them
        for _ in range(3):
            model(torch.rand(128, 1, 32, 32) * 255)
    model.eval()
    x = torch.rand(8, 1, 32, 32) * 255
    x[:3] = torch.tensor([0.0, 128.0, 255.0])[:, None, None, None]
    with torch.no_grad():
        full = model(x)
        half = model.half()(x.half()).float()
    assert torch.isfinite(half).all()
    assert (half - full).abs().max() < 5e-3
    diff = export_torchscript(model.float(), str(tmp_path / "m.ts"))
    script = torch.jit.load(str(tmp_path / "m.ts"))
    with torch.no_grad():
        assert diff <= 1e-5 and (script(x) - model(x)).abs().max() <= 1e-5


def write_hpatches(root, names=("i_small", "v_small", HPATCHES_EXCLUDED[0])):
    """A tiny hpatches-sequences-release folder: per sequence 1.ppm .. 6.ppm and H_1_k."""
    base = photo(240, 320)
    for n, name in enumerate(names):
        d = os.path.join(root, name)
        os.makedirs(d)
        cv2.imwrite(os.path.join(d, "1.ppm"), cv2.cvtColor(base, cv2.COLOR_GRAY2BGR))
        for k in range(2, 7):
            H = np.array([[1, 0.01 * k, 2.0 * k], [0, 1, -1.0 * n], [0, 0, 1]])
            img = cv2.warpPerspective(base, H, (320, 240))
            if name.startswith("i_"):
                img = cv2.convertScaleAbs(img, alpha=0.6 + 0.1 * k, beta=5)
            cv2.imwrite(os.path.join(d, f"{k}.ppm"), cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
            np.savetxt(os.path.join(d, f"H_1_{k}"), H)


def test_hpatches_sequences_reader_skips_the_oversized_sequences(tmp_path):
    write_hpatches(str(tmp_path))
    pairs = hpatches_sequences(str(tmp_path))
    assert len(pairs) == 10 and {p.group for p in pairs} == {"illum", "view"}
    assert not any(p.name.startswith(HPATCHES_EXCLUDED[0]) for p in pairs)
    assert pairs[0].a.shape == (240, 320) and pairs[0].H.shape == (3, 3)
    name, again = source_pairs(str(tmp_path))
    assert name == "hpatches" and len(again) == 10
    with pytest.raises(FileNotFoundError):
        source_pairs(str(tmp_path / "i_small"))
    res = evaluate_pairs({"SIFT": sift_features}, pairs[:2], 500)
    assert res["illum"]["SIFT"]["mma@3"] > 0.8


def test_synthetic_pairs_by_condition(small_archive):
    root, truth = small_archive
    pairs = synthetic_pairs(root, per_group=3)
    groups = {p.group for p in pairs}
    assert {"day-day", "day-night"} <= groups
    for g in groups:  # at most 3 per group, from different scenes first
        names = [p.name for p in pairs if p.group == g]
        assert len(names) <= 3 and len({n.rsplit("/", 1)[0] for n in names}) == len(names)
    for p in pairs:
        assert truth["cameras"][p.name.split("/")[0]]["keep"] and p.a.shape == p.b.shape
    every = synthetic_pairs(root, per_group=1000)
    jittered = [p for p in every if truth["cameras"][p.name.split("/")[0]]["kind"] == "jitter"]
    assert jittered and not all(np.allclose(p.H, np.eye(3)) for p in jittered)
    day = [p for p in jittered if p.group == "day-day"][:4]
    res = evaluate_pairs({"SIFT": sift_features}, day)
    assert res["day-day"]["SIFT"]["mma@3"] > 0.5  # the truth's homography is the right one


def test_describe_cli_writes_features_and_reports_bad_images(tmp_path):
    import skimage.data

    good = str(tmp_path / "good.png")
    cv2.imwrite(good, photo())
    bad = str(tmp_path / "bad.jpg")
    open(bad, "wb").write(b"\xff\xd8 not a jpeg")
    run = str(tmp_path / "m.ts")
    export_torchscript(build_model("HardNet"), run, tolerance=1.0)
    kp_dir = tmp_path / "kps"
    kp_dir.mkdir()
    np.save(kp_dir / "coins.npy", np.array([[50, 60, 12, 30], [100, 80, 20, 0]], np.float32))
    coins = str(tmp_path / "coins.png")
    cv2.imwrite(coins, skimage.data.coins())
    r = subprocess.run(
        [sys.executable, "-m", "trainer", "describe", "--model", run, good, bad, "--out"]
        + [str(tmp_path / "out"), "--max-keypoints", "100"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 1 and "bad.jpg" in r.stderr and "Traceback" not in r.stderr
    f = load_features(str(tmp_path / "out" / "good.npz"))
    assert 0 < len(f.keypoints) <= 100 and f.descriptors.shape[1] == 128
    assert not os.path.exists(tmp_path / "out" / "bad.npz")
    r = subprocess.run(
        [sys.executable, "-m", "trainer", "describe", "--model", run, coins]
        + ["--keypoints", str(kp_dir), "--out", str(tmp_path / "out")],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    f = load_features(str(tmp_path / "out" / "coins.npz"))
    assert f.keypoints.xy.tolist() == [[50, 60], [100, 80]] and f.descriptors.shape == (2, 128)


def test_an_rgb_model_describes_colour_images_in_colour_and_grey_ones_too():
    """A model of table "modality" gets R, G, B patches of a colour image, cut with the grey
    convention's geometry channel by channel; a grey image feeds it grey in three channels;
    its TorchScript export keeps the channel count."""
    import skimage.data

    rgb = np.ascontiguousarray(skimage.data.astronaut()[:300, :400])
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    kps = detect(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), 60)
    cut = keypoint_patches(bgr, kps, 12, colour=True)
    assert cut.shape == (len(kps), 3, 32, 32)
    for c in range(3):  # channel c is the grey cut of the image's channel c
        assert np.array_equal(
            cut[:, c], keypoint_patches(np.ascontiguousarray(rgb[:, :, c]), kps, 12)
        )
    torch.manual_seed(0)
    describe = network_describer(build_model("HardNet8-rgb-learned"))
    colour = describe_image(describe, bgr, kps)
    grey = describe_image(describe, cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), kps)
    assert colour.descriptors.shape == grey.descriptors.shape == (len(kps), 256)
    assert not np.allclose(colour.descriptors, grey.descriptors, atol=1e-3)
    same = describe(cut)
    assert np.allclose(colour.descriptors, same, atol=1e-6)
