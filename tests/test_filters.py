"""Per-image statistics, the verdict rules and the camera-selection rule."""

import cv2
import numpy as np
import pytest

from pipeline.dynamic import DynamicConfig, dynamic_scores
from pipeline.filters import (
    FilterConfig,
    ImageStats,
    Thresholds,
    camera_verdict,
    image_verdict,
    laplacian_variance,
    repeated_frames,
    sample_images,
)
from pipeline.sky import SkyConfig, sky_fraction
from pipeline.synth.scene import value_noise

TH = Thresholds()


def textured(seed=0, shape=(360, 400)):
    return (value_noise(np.random.default_rng(seed), shape, 4, 4) * 200 + 20).astype(np.uint8)


def test_laplacian_variance_matches_float_reference_and_drops_with_blur():
    img = textured()
    ref = cv2.Laplacian(img, cv2.CV_64F).var()
    assert laplacian_variance(img) == pytest.approx(ref, rel=1e-6)
    assert laplacian_variance(cv2.GaussianBlur(img, (0, 0), 2)) < ref / 5


def test_sample_is_reproducible_and_depends_on_camera_and_seed():
    ids = list(range(100))
    a = sample_images(ids, "00000001", 20, 0)
    assert a == sample_images(ids, "00000001", 20, 0) and len(set(a)) == 20 and a == sorted(a)
    assert a != sample_images(ids, "00000002", 20, 0)
    assert a != sample_images(ids, "00000001", 20, 1)
    assert sample_images(ids[:5], "00000001", 20, 0) == ids[:5]


def test_repeated_frames():
    assert repeated_frames(["a", "a", "b", None, None, "b", "b"]) == [
        False,
        True,
        False,
        False,
        False,
        False,
        True,
    ]


def stats(**kw):
    base = dict(image_id=1, lap_var=500.0, mean_luma=100.0, sky_frac=0.2, dyn_score=0.0)
    return ImageStats(**{**base, **kw})


@pytest.mark.parametrize(
    "kw, size, fails",
    [
        ({}, (800, 720), []),
        ({"sky_frac": 0.5}, (800, 720), ["sky"]),  # f1: sky < 50 %, strictly
        ({"sky_frac": 0.499}, (800, 720), []),
        ({"dyn_score": 0.2}, (800, 720), ["dynamic"]),
        ({"dyn_score": None}, (800, 720), []),  # no score is not "dynamic"
        ({"lap_var": 179.9}, (800, 720), ["blur"]),  # f3: >= 180
        ({"lap_var": 180.0}, (800, 720), []),
        ({"mean_luma": 30.0, "lap_var": 20.0}, (800, 720), ["dark"]),  # dark, not also blurry
        ({}, (700, 720), ["size"]),  # f5: > 700 x 700, strictly
        ({}, (701, 701), []),
        ({"error": "cannot decode"}, (800, 720), ["unreadable"]),
    ],
)
def test_image_verdict(kw, size, fails):
    assert image_verdict(stats(**kw), *size, TH) == fails


def test_camera_rule_is_14_of_20():
    ok, bad = [], ["sky"]
    v = camera_verdict([ok] * 14 + [bad] * 6, 60, 0, 0, TH, 20)
    assert v.kept and v.n_passed == 14
    v = camera_verdict([ok] * 13 + [bad] * 7, 60, 0, 0, TH, 20)
    assert not v.kept and v.codes == ("sky",) and "only 13 of 20" in v.reason


def test_camera_health_rules():
    ok = [[]] * 20
    assert camera_verdict([], 0, 0, 0, TH, 20).codes == ("empty",)
    assert camera_verdict(ok, 60, 13, 0, TH, 20).codes == ("corrupt",)
    assert camera_verdict(ok, 60, 0, 31, TH, 20).codes == ("frozen",)
    assert camera_verdict(ok[:12], 12, 0, 0, TH, 20).codes == ("too_few",)
    assert camera_verdict(ok, 60, 12, 30, TH, 20).kept


def test_config_rejects_impossible_rule():
    with pytest.raises(ValueError, match="min_passed"):
        FilterConfig(thresholds=Thresholds(min_passed=21))


def busy(seed, shape):
    """Strongly textured (facade-like) content."""
    return np.random.default_rng(seed).integers(20, 230, shape).astype(np.uint8)


def street(sky_rows, seed=0, h=90, w=100):
    img = busy(seed, (h, w))
    img[:sky_rows] = 200  # bright and smooth, touching the top border
    return img


def test_sky_detector_finds_top_connected_bright_smooth_region():
    frac, mask = sky_fraction(street(60))
    assert frac == pytest.approx(60 / 90, abs=0.05)
    assert mask[:50].all() and not mask[70:].any()
    bright_wall = busy(1, (90, 100))
    bright_wall[60:] = 220  # smooth and bright, but not connected to the top: not sky
    assert sky_fraction(bright_wall)[0] < 0.05
    night = street(60)
    night[:60] = 10
    assert sky_fraction(night)[0] < 0.05  # documented failure mode: dark sky is missed


def test_sky_detector_on_real_photographs():
    """The bundled photographs: the cameraman's sky is found, clean up to the skyline; a
    bright, low-contrast paving of real gravel or grass filling the frame is not sky (it is
    as smooth as an overcast sky at the detector's 100 px: only its pixel-scale texture
    tells them apart)."""
    import skimage.data

    frac, mask = sky_fraction(skimage.data.camera())
    assert 0.2 < frac < 0.4
    assert mask[:15, :25].all() and mask[:15, -25:].all()  # the sky above the skyline
    assert not mask[50:].any()  # the lawn below it
    for side, quality in ((320, 50), (240, 30)):  # small webcam frames, blocky JPEG skies
        small = cv2.resize(skimage.data.camera(), (side, side), interpolation=cv2.INTER_AREA)
        small = cv2.imdecode(cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, quality])[1], 0)
        assert abs(sky_fraction(small)[0] - frac) < 0.03
    for name in ("gravel", "grass"):
        tex = getattr(skimage.data, name)().astype(np.float32)
        pave = np.clip(200 + (tex - tex.mean()) / 6, 0, 255).astype(np.uint8)
        pave = cv2.resize(pave, (800, 720), interpolation=cv2.INTER_AREA)
        pave = cv2.imdecode(cv2.imencode(".jpg", pave, [cv2.IMWRITE_JPEG_QUALITY, 85])[1], 0)
        coarse_only = SkyConfig(max_texture=float("inf"))
        assert sky_fraction(pave, coarse_only)[0] > 0.9, name  # "sky" at 100 px alone
        assert sky_fraction(pave)[0] < 0.05, name


def test_dynamic_score_separates_moving_objects_from_light_and_shadows():
    rng = np.random.default_rng(0)
    size = (150, 200)  # frames at the score's resolution (DynamicConfig.long_side)
    base = textured(2, size).astype(np.float32)
    ys, xs = np.mgrid[0 : size[0], 0 : size[1]]
    static, shadowed, moving = [], [], []
    for _i in range(12):
        gain = rng.uniform(0.5, 1.3)
        static.append(np.clip(base * gain + 10, 0, 255).astype(np.uint8))
        # a cast shadow whose edge sweeps across the scene from frame to frame
        edge = rng.uniform(40, 160) + rng.uniform(-0.8, 0.8) * (ys - 75)
        shade = np.where(xs < edge, rng.uniform(0.3, 0.5), 1.0)
        shadowed.append(np.clip(base * shade * gain + 10, 0, 255).astype(np.uint8))
        frame = base.copy()
        for _ in range(9):  # cars at random places: bodies with parts (roof, windows, wheels)
            x, y = rng.integers(0, 170), rng.integers(80, 135)
            for k in range(3):
                frame[y + 4 * k : y + 4 * k + 4, x : x + 28] = rng.uniform(0, 255)
            frame[y + 1 : y + 5, x + 6 : x + 22] = 20
            frame[y + 12 : y + 16, x + 4 : x + 8] = frame[y + 12 : y + 16, x + 20 : x + 24] = 5
        moving.append(np.clip(frame * gain, 0, 255).astype(np.uint8))
    assert np.nanmax(dynamic_scores(static)) < 0.01
    assert np.nanmax(dynamic_scores(shadowed)) < TH.max_dyn_score / 2
    assert np.nanmin(dynamic_scores(moving)) > TH.max_dyn_score


def test_dynamic_score_groups_viewpoints_and_skips_dark_frames():
    a, b = textured(3, (90, 100)), textured(4, (90, 100))  # two presets of a switching camera
    frames = [a, b, a, b, a, b, np.full((90, 100), 5, np.uint8)]
    s = dynamic_scores(frames, cfg=DynamicConfig())
    assert np.all(s[:6] < 0.01) and np.isnan(s[6])
    assert np.isnan(dynamic_scores([a, b])).all()  # no group large enough for a median


@pytest.mark.parametrize("value", [0, 128, 255])
def test_solid_frames_are_groups_of_their_own(value):
    """A camera's solid "offline" card has no high-pass energy: it correlates with nothing,
    itself included, and once kept the grouping loop from ever ending (`filter` hung)."""
    a = textured(3, (90, 100))
    solid = np.full((90, 100), value, np.uint8)
    frames = [a, solid, a, solid, a, solid]
    s = dynamic_scores(frames, cfg=DynamicConfig())
    assert np.all(s[::2] < 0.01) and np.isnan(s[1::2]).all()
    assert np.isnan(dynamic_scores([solid] * 5)).all()


def test_a_camera_with_solid_frames_is_filtered_in_seconds(tmp_path):
    """Grey, white and blue frames among a camera's images (what webcams show when the
    stream is down): the filter stage ends and gives them verdicts, as CLI and stage."""
    from tests.conftest import run_cli

    cam = tmp_path / "arch" / "cam"
    cam.mkdir(parents=True)
    base = cv2.cvtColor(textured(5, (736, 832)), cv2.COLOR_GRAY2BGR)
    solid = {"grey": (128, 128, 128), "white": (255, 255, 255), "blue": (255, 0, 0)}
    rng = np.random.default_rng(0)
    for i in range(9):  # the same scene, each frame with its own sensor noise
        noisy = np.clip(base + rng.normal(0, 4, base.shape), 0, 255).astype(np.uint8)
        cv2.imwrite(str(cam / f"201901{i + 1:02d}_120000.jpg"), noisy)
    for i, colour in enumerate(solid.values()):
        img = np.zeros_like(base)
        img[:] = colour
        cv2.imwrite(str(cam / f"201902{i + 1:02d}_120000.jpg"), img)
    db = tmp_path / "s.db"
    assert run_cli("ingest", tmp_path / "arch", "--db", db, timeout=120).returncode == 0
    r = run_cli("filter", "--db", db, timeout=60)  # used to spin forever
    assert r.returncode == 0, r.stderr
    from curator.store import Store
    from tests.conftest import query

    rows = query(
        Store(str(db)),
        "SELECT i.path, s.dyn_score, s.error FROM image_stats s JOIN images i ON i.id = s.image_id",
    )
    assert len(rows) == 12 and not any(r["error"] for r in rows)
    scored = {r["path"][:8]: r["dyn_score"] for r in rows}
    assert scored["20190101"] is not None and scored["20190101"] < 0.05  # the scene is still judged
