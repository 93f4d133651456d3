"""The synthetic archive: AMOS layout, determinism, ground truth that is really true."""

import json
import os
import re

import cv2
import numpy as np

from pipeline.synth.archive import (
    KINDS,
    CameraSpec,
    SynthConfig,
    allocate_kinds,
    camera_specs,
    generate_camera,
    jitter_frame,
)

AMOS_NAME = re.compile(r"^\d{4}\.\d{2}/\d{8}_\d{6}\.jpg$")


def test_kind_allocation_covers_kinds_in_proportion():
    kinds = allocate_kinds(32)
    drawn = {k for k, (weight, _, _) in KINDS.items() if weight > 0}  # others: by name only
    assert len(kinds) == 32 and set(kinds) == drawn
    assert kinds.count("static") > kinds.count("sky") > 0
    assert len(allocate_kinds(5)) == 5


def test_extra_kinds_leave_the_other_cameras_unchanged():
    """The demo archive gains the real-world kinds after its 32 cameras: same ids, kinds and
    seeds (hence the same pixels) for those, new ids for the appended ones."""
    base = camera_specs(SynthConfig(cameras=12, seed=4))
    more = camera_specs(SynthConfig(cameras=12, seed=4, extra_kinds=("logo", "duplicate")))
    assert [(s.camera_id, s.kind, s.index) for s in more[:12]] == [
        (s.camera_id, s.kind, s.index) for s in base
    ]
    assert [s.kind for s in more[12:]] == ["logo", "duplicate"]
    assert len({s.camera_id for s in more}) == 14
    assert more[13].partner.kind == "static" and more[13].partner in more[:12]


def test_layout_truth_and_determinism(tmp_path):
    cfg = SynthConfig(images_per_camera=8, seed=11)
    spec = CameraSpec("00000042", "jitter", 0, cfg)
    seconds, t1 = generate_camera(spec, str(tmp_path / "a"))
    _, t2 = generate_camera(spec, str(tmp_path / "b"))
    assert t1 == t2 and seconds > 0
    files = sorted(t1["images"])
    assert all(AMOS_NAME.match(f) for f in files)
    for f in files:
        with (
            open(tmp_path / "a" / "00000042" / f, "rb") as fa,
            open(tmp_path / "b" / "00000042" / f, "rb") as fb,
        ):
            assert fa.read() == fb.read()
    assert t1["keep"] and t1["kind"] == "jitter"
    w, h = t1["size"]
    assert w > 700 and h > 700
    for f, im in t1["images"].items():
        H = np.array(im["H"])
        corners = np.float32([[0, 0], [w, 0], [w, h], [0, h]]).reshape(-1, 1, 2)
        moved = cv2.perspectiveTransform(corners, H) - corners
        assert np.abs(moved).max() < 6  # "a few px" of jitter
        if not any(fl.startswith("corrupt") for fl in im["flags"]):
            img = cv2.imread(str(tmp_path / "a" / "00000042" / f))
            assert img.shape == (h, w, 3)


def test_true_homography_maps_view_frame_to_image():
    """Sampling the jittered image at H @ x gives back the view frame at x (interior)."""
    rng = np.random.default_rng(0)
    frame = cv2.GaussianBlur(rng.integers(0, 255, (300, 320), dtype=np.uint8), (0, 0), 2)
    for _ in range(5):
        img, H = jitter_frame(frame, rng)
        assert np.abs(H - np.eye(3)).max() > 1e-4  # it really moved
        back = cv2.warpPerspective(
            img, H, (320, 300), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        ).astype(np.float32)
        shifted = H @ np.array([[1, 0, 1.0], [0, 1, 0], [0, 0, 1]])  # 1 px wrong
        wrong = cv2.warpPerspective(
            img, shifted, (320, 300), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        ).astype(np.float32)
        inner = (slice(10, -10), slice(10, -10))
        err = np.abs(back - frame)[inner].mean()
        assert err < 1.0 and err < np.abs(wrong - frame)[inner].mean() / 3


def test_bad_kinds_carry_their_reasons(tmp_path):
    cfg = SynthConfig(images_per_camera=6, seed=2)
    for i, kind in enumerate(["lowres", "frozen", "broken"]):
        _, t = generate_camera(CameraSpec(f"0000010{i}", kind, i, cfg), str(tmp_path))
        assert not t["keep"] and t["reasons"] == list(KINDS[kind][2])
    lowres = json.dumps(generate_camera(CameraSpec("00000200", "lowres", 9, cfg), str(tmp_path))[1])
    w, h = json.loads(lowres)["size"]
    assert w <= 700 or h <= 700
    assert os.path.isdir(tmp_path / "00000200")


def test_scenes_build_for_many_seeds_and_sizes():
    from pipeline.synth.scene import SKY, build_scene

    for seed in range(40):
        rng = np.random.default_rng(seed)
        h, w = [(288, 352), (936, 1040), (480, 640)][seed % 3]
        sc = build_scene(
            rng,
            h,
            w,
            horizon_frac=rng.uniform(0.5, 0.86),
            building_frac=rng.choice([0.35, 0.85]),
            water=seed % 2 == 0,
        )
        assert sc.albedo.shape == (h, w, 3) and 0 < (sc.material == SKY).mean() < 0.9
