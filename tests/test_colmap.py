"""The COLMAP dataset kind: a tiny synthetic scene written as a COLMAP model (text and
binary), read back, and cut into exactly the crops at the projected points; then trained on
with the images sampler."""

import os
import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch

from pipeline.colmap import (
    Camera,
    ColmapError,
    Image,
    Model,
    Points,
    cut_patches,
    plan_crops,
    read_model,
    write_model,
)
from pipeline.patchsets.file import brown_images_path
from pipeline.patchsets.tracks import load_tracks

from .conftest import REPO

W, H, F = 240, 180, 150.0


def rotation(q):
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def scene(folder, n_points=60, seed=0):
    """(model, images folder, {image id: grey image}, projections {(image, point): (x, y)})
    of three pinhole cameras looking at random points; one point is seen once."""
    rng = np.random.default_rng(seed)
    xyz = np.c_[rng.uniform(-2, 2, (n_points, 2)), rng.uniform(4, 6, n_points)]
    cams = {1: Camera(1, "PINHOLE", W, H, (F, F, W / 2, H / 2))}
    poses = {}
    for i, a in enumerate((-0.1, 0.0, 0.12), start=1):
        poses[i] = ((np.cos(a / 2), 0.0, np.sin(a / 2), 0.0), (0.3 * (i - 2), 0.0, 0.0))
    os.makedirs(f"{folder}/images/sub", exist_ok=True)
    grays, proj, images = {}, {}, {}
    tracks = {k: [] for k in range(n_points)}
    for i, (q, t) in poses.items():
        g = cv2.GaussianBlur(rng.uniform(0, 255, (H, W)).astype(np.float32), (0, 0), 2)
        g = cv2.normalize(g, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
        name = f"sub/im{i}.png"
        cv2.imwrite(f"{folder}/images/{name}", g)
        grays[i] = g
        c = xyz @ rotation(q).T + np.array(t)
        xy = np.c_[F * c[:, 0] / c[:, 2] + W / 2, F * c[:, 1] / c[:, 2] + H / 2]
        seen = [k for k in range(n_points) if 0 <= xy[k, 0] < W and 0 <= xy[k, 1] < H]
        if i > 1 and 0 in seen:
            seen.remove(0)  # point 0: one observation only
        xys, ids = [], []
        for k in seen:
            tracks[k].append((i, len(xys)))
            xys.append(xy[k])
            ids.append(k + 100)  # COLMAP ids need not start at 0
            proj[i, k + 100] = xy[k]
        xys.append((5.0, 5.0))  # a keypoint without a 3-D point
        ids.append(-1)
        images[i] = Image(i, q, t, 1, name, np.array(xys), np.array(ids, np.int64))
    lengths = [len(tracks[k]) for k in range(n_points)]
    points = Points(
        np.arange(n_points, dtype=np.int64) + 100,
        xyz,
        rng.integers(0, 255, (n_points, 3), dtype=np.uint8),
        rng.uniform(0, 1, n_points),
        np.array([r for k in range(n_points) for r in tracks[k]], np.int64).reshape(-1, 2),
        np.concatenate([[0], np.cumsum(lengths)]),
    )
    return Model(cams, images, points), f"{folder}/images", grays, proj


def same_models(a, b):
    assert a.cameras == b.cameras
    assert a.images.keys() == b.images.keys()
    for k in a.images:
        x, y = a.images[k], b.images[k]
        assert (x.name, x.camera_id, x.qvec, x.tvec) == (y.name, y.camera_id, y.qvec, y.tvec)
        assert np.array_equal(x.xys, y.xys) and np.array_equal(x.point3d_ids, y.point3d_ids)
    for f in ("ids", "xyz", "rgb", "error", "track", "offsets"):
        assert np.array_equal(getattr(a.points, f), getattr(b.points, f)), f


def test_text_and_binary_models_read_the_same(tmp_path):
    model, *_ = scene(tmp_path)
    write_model(model, str(tmp_path / "txt"))
    write_model(model, str(tmp_path / "bin"), binary=True)
    same_models(read_model(str(tmp_path / "txt")), model)
    same_models(read_model(str(tmp_path / "bin")), model)
    with pytest.raises(ColmapError, match="no COLMAP model"):
        read_model(str(tmp_path))
    (tmp_path / "bin" / "images.bin").write_bytes(
        (tmp_path / "bin" / "images.bin").read_bytes()[:-7]
    )
    with pytest.raises(ColmapError, match="cut short"):
        read_model(str(tmp_path / "bin"))
    os.remove(tmp_path / "txt" / "cameras.txt")
    os.symlink("/dev/zero", tmp_path / "txt" / "cameras.txt")
    with pytest.raises(ColmapError, match="not a regular file"):
        read_model(str(tmp_path / "txt"))


def test_patches_are_the_crops_at_the_projected_points(tmp_path):
    model, images, grays, proj = scene(tmp_path)
    write_model(model, str(tmp_path / "m"), binary=True)
    out = str(tmp_path / "scene.pt")
    info = cut_patches(read_model(str(tmp_path / "m")), images, out)
    patches, labels, matches = torch.load(out, weights_only=True)  # as torchvision reads it
    ids = np.load(brown_images_path(out))
    assert patches.shape[1:] == (64, 64) and len(matches) == 0
    want, border = {}, 0
    for (i, pid), (x, y) in proj.items():
        x0, y0 = int(np.floor(x - 32 + 0.5)), int(np.floor(y - 32 + 0.5))
        if x0 < 0 or y0 < 0 or x0 + 64 > W or y0 + 64 > H:
            border += 1
            continue
        want[i, pid] = grays[i][y0 : y0 + 64, x0 : x0 + 64]
    per_point = {}
    for _, pid in want:
        per_point[pid] = per_point.get(pid, 0) + 1
    want = {k: v for k, v in want.items() if per_point[k[1]] >= 2}
    got = {(int(i), int(p)): patch.numpy() for i, p, patch in zip(ids, labels, patches)}
    assert got.keys() == want.keys() and len(got) > 20
    assert all(np.array_equal(got[k], want[k]) for k in want)
    assert 100 not in labels.tolist()  # point 0: seen once
    assert labels.tolist() == sorted(labels.tolist())  # a point's patches are contiguous
    assert info["skipped_border"] == border and info["patches"] == len(want)
    assert info["skipped_track"] == sum(1 for v in per_point.values() if v < 2)
    # cut into a track folder instead: the same patches, one track per point, ids inside
    folder = str(tmp_path / "scene.tracks")
    assert cut_patches(read_model(str(tmp_path / "m")), images, folder) == info
    t = load_tracks(folder)
    assert np.array_equal(t["patches"], patches.numpy()) and np.array_equal(t["images"], ids)
    assert np.array_equal(np.repeat(t["labels"], np.diff(t["offsets"])), labels.numpy())


def test_hostile_names_and_mismatched_images(tmp_path):
    model, images, *_ = scene(tmp_path)
    im = model.images[1]
    bad = Model(
        model.cameras,
        {
            1: Image(1, im.qvec, im.tvec, 1, "../../etc/passwd", im.xys, im.point3d_ids),
            2: model.images[2],
        },
        model.points,
    )
    with pytest.raises(ColmapError, match="leaves the images folder"):
        cut_patches(bad, images, str(tmp_path / "x.pt"))
    small = Model(
        {1: Camera(1, "PINHOLE", W + 10, H, (F, F, W / 2, H / 2))}, model.images, model.points
    )
    with pytest.raises(ColmapError, match="its camera 1 says 250x180"):
        cut_patches(small, images, str(tmp_path / "y.pt"))
    assert not os.path.exists(tmp_path / "y.pt") and not any(
        p.suffix == ".npy" for p in tmp_path.iterdir()
    )
    assert len(plan_crops(model, side=64, min_track=4).point_ids) == 0  # 3 images at most


def test_colmap_cli_then_training_with_the_images_sampler(tmp_path):
    model, images, *_ = scene(tmp_path, n_points=120, seed=1)
    write_model(model, str(tmp_path / "m"))
    out = str(tmp_path / "scene.pt")
    args = [sys.executable, "-m", "trainer", "colmap", str(tmp_path / "m"), images, out]
    env = {**os.environ, "PYTHONPATH": REPO}
    r = subprocess.run(args, capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "patches of" in r.stdout and "from 3 images" in r.stdout
    again = subprocess.run(args, capture_output=True, text=True, env=env, timeout=300)
    assert again.returncode == 2 and "exists" in again.stderr  # never overwritten
    from trainer.config import DatasetSpec, TrainConfig
    from trainer.train import train

    cfg = TrainConfig(
        datasets=(DatasetSpec(out, "brown"),),
        sampler="images",
        batch_size=8,
        pairs_per_epoch=16,
        epochs=1,
        threads=1,
        sift_baseline=False,
    )
    assert train(cfg, str(tmp_path / "run"))["state"] == "done"


def _two_views(folder, names, xys):
    """A model of one point seen at `xys` in two images called `names`."""
    cams = {1: Camera(1, "PINHOLE", W, H, (F, F, W / 2, H / 2))}
    images = {
        i: Image(i, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1, n, np.array([xy]), np.array([7]))
        for i, (n, xy) in enumerate(zip(names, xys), start=1)
    }
    track = np.array([[1, 0], [2, 0]], np.int64)
    points = Points(
        np.array([7]),
        np.zeros((1, 3)),
        np.zeros((1, 3), np.uint8),
        np.zeros(1),
        track,
        np.array([0, 2]),
    )
    return Model(cams, images, points)


def test_a_pixel_at_a_colmap_coordinate_lands_beside_the_crop_centre(tmp_path):
    """COLMAP's (0.5, 0.5) is the centre of pixel (0, 0): a bright pixel at array (r, c),
    observed at (c + 0.5, r + 0.5), is pixel (31, 31) of its 64-px crop (the top-left of the
    four around the centre)."""
    os.makedirs(tmp_path / "im")
    spots = [(50, 70), (91, 120)]  # (row, column)
    for k, (r, c) in enumerate(spots):
        g = np.zeros((H, W), np.uint8)
        g[r, c] = 255
        cv2.imwrite(str(tmp_path / "im" / f"{k}.png"), g)
    xys = [(c + 0.5, r + 0.5) for r, c in spots]
    cut_patches(
        _two_views(tmp_path, ["0.png", "1.png"], xys), str(tmp_path / "im"), str(tmp_path / "p.pt")
    )
    patches = torch.load(tmp_path / "p.pt", weights_only=True)[0].numpy()
    for p in patches:
        assert p[31, 31] == 255 and p.sum() == 255


def test_exif_orientation_is_ignored_as_colmap_ignores_it(tmp_path):
    """A JPEG tagged "rotate 180" is cut on its stored pixel grid (what COLMAP matched)."""
    from PIL import Image as PILImage

    os.makedirs(tmp_path / "im")
    rng = np.random.default_rng(0)
    stored = []
    for k in range(2):
        g = cv2.GaussianBlur(rng.uniform(0, 255, (H, W)).astype(np.float32), (0, 0), 3)
        g = cv2.normalize(g, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
        exif = PILImage.Exif()
        exif[0x0112] = 3  # orientation: rotate 180
        PILImage.fromarray(g).save(tmp_path / "im" / f"{k}.jpg", quality=95, exif=exif)
        stored.append(np.array(PILImage.open(tmp_path / "im" / f"{k}.jpg").convert("L")))
    xys = [(60.0, 50.0), (150.0, 100.0)]
    cut_patches(
        _two_views(tmp_path, ["0.jpg", "1.jpg"], xys), str(tmp_path / "im"), str(tmp_path / "p.pt")
    )
    patches = torch.load(tmp_path / "p.pt", weights_only=True)[0].numpy().astype(float)
    for p, g, (x, y) in zip(patches, stored, xys):
        x0, y0 = int(np.floor(x - 32 + 0.5)), int(np.floor(y - 32 + 0.5))
        assert np.abs(p - g[y0 : y0 + 64, x0 : x0 + 64]).mean() < 2  # decoders may differ by 1


def test_image_names_cannot_leave_the_images_folder(tmp_path):
    os.makedirs(tmp_path / "im")
    secret = tmp_path / "secret.png"
    cv2.imwrite(str(secret), np.zeros((H, W), np.uint8))
    os.symlink(secret, tmp_path / "im" / "link.png")
    for name in (str(secret), "../secret.png", "link.png"):
        model = _two_views(tmp_path, [name, name], [(60.0, 50.0), (61.0, 50.0)])
        with pytest.raises(ColmapError, match="leaves the images folder"):
            cut_patches(model, str(tmp_path / "im"), str(tmp_path / "x.pt"))
