"""Night frames on tiny generated cameras: a static camera's night frame joins its view and
registers within 1.5 px of the truth (the registration target's p95) through its view's dusk
frames; another camera's night frame, or a night frame of another
viewpoint of a switching camera, is refused."""

import cv2
import numpy as np
import pytest

from pipeline.register import FeatureConfig, corner_displacement, sift_features
from pipeline.register_robust import (
    Bridge,
    register_by_bridges,
    register_by_prior,
    structure_image,
)
from pipeline.synth.light import Conditions
from pipeline.synth.render import CameraStyle, ViewRenderer
from pipeline.synth.scene import build_scene
from pipeline.synth.views import jitter_frame, view_matrices
from pipeline.viewpoints import JOIN_FINEST, ViewpointConfig, greedy_viewpoints, join_by_prior

W, H = 400, 300
DAY, NIGHT = Conditions(12.0, 6, "clear"), Conditions(23.0, 6, "clear")


def camera(seed: int, kind: str = "static"):
    """(renderers of the camera's viewpoints, a frame function (view, conditions) -> gray)."""
    rng = np.random.default_rng(seed)
    margin = (int(W * 0.15), int(H * 0.15))
    scene = build_scene(rng, H + 2 * margin[1], W + 2 * margin[0], horizon_frac=0.55)
    views = [ViewRenderer(scene, m, (W, H), rng) for m in view_matrices(rng, kind, W, H, margin)]
    style = CameraStyle(noise_sigma=2.0)

    def frame(view: int, cond: Conditions) -> np.ndarray:
        return cv2.cvtColor(views[view].render(cond, style, rng), cv2.COLOR_BGR2GRAY)

    return views, frame


@pytest.mark.parametrize("seed", [1, 3])
def test_a_night_frame_registers_through_the_views_dusk(seed):
    _, frame = camera(seed)
    night = frame(0, NIGHT)  # no daylight at all: street lamps and windows
    # the view's registered members (a static camera: H = I), from noon to late dusk
    bridges = [
        Bridge(structure_image(frame(0, Conditions(h, 6, "clear"))), np.eye(3), str(h))
        for h in (12.0, 15.0, 17.0, 17.8, 18.4)
    ]
    shaken, H_true = jitter_frame(night, np.random.default_rng(3))
    r, used = register_by_bridges(shaken, np.eye(3), bridges, (W, H))
    assert r.ok, r.reason
    assert used.label in ("17.8", "18.4")  # through the frames lit most like it
    assert corner_displacement(r.H, H_true, (W, H)) < 1.5


@pytest.mark.parametrize("finest", [1.0, JOIN_FINEST])  # the views stage decides at half size
def test_night_frames_of_another_camera_or_viewpoint_are_refused(finest):
    _, frame = camera(1)
    ref_s = structure_image(frame(0, DAY))
    _, other = camera(2)
    assert not register_by_prior(ref_s, other(0, NIGHT), [np.eye(3)], finest=finest).ok
    views, switching = camera(5, "switching")
    assert len(views) >= 2
    ref_s = structure_image(switching(0, DAY))
    assert not register_by_prior(ref_s, switching(1, NIGHT), [np.eye(3)], finest=finest).ok
    shaken, H_true = jitter_frame(switching(0, NIGHT), np.random.default_rng(4))
    r = register_by_prior(ref_s, shaken, [np.eye(3)], finest=finest)
    assert r.ok and corner_displacement(r.H, H_true, (W, H)) < 1.5


@pytest.mark.parametrize("seed", [1, 5])
def test_night_frames_join_their_static_cameras_view_but_not_anothers(seed):
    _, frame = camera(seed)
    _, other = camera(seed + 10)
    day = [9.0 + 0.5 * i for i in range(8)] + [17.4, 17.9, 18.4]  # to dusk
    grays = [frame(0, Conditions(h, 6, "clear")) for h in day]
    grays += [frame(0, NIGHT), frame(0, Conditions(2.0, 6, "clear")), other(0, NIGHT)]
    feats = [sift_features(g, FeatureConfig()) for g in grays]
    views = greedy_viewpoints(feats, cfg=ViewpointConfig())
    # features, and for what they leave out structure, bring the night in
    views, _ = join_by_prior(views, lambda i: grays[i])
    assert {11, 12} <= set(views[0].members) and 13 not in views[0].members
    # the register stage then refines them through the registered members, noon to dusk
    # (static camera: the truth is the identity), from whatever the views stage found
    bridges = [Bridge(structure_image(grays[j]), np.eye(3), str(j)) for j in range(11)]
    for i in (11, 12):
        r, _ = register_by_bridges(grays[i], views[0].members[i].H, bridges, (W, H))
        assert r.ok, r.reason
        assert corner_displacement(r.H, np.eye(3), (W, H)) < 1.5
