"""The renderer's light is physical enough that corresponding patches change in more than a
gain and an offset: the sun follows the solar geometry, relief casts shadows toward the
side away from it, and the same static scene at two hours differs non-affinely."""

import cv2
import numpy as np
import pytest

from pipeline.synth.light import Conditions, relief_light, sun_direction
from pipeline.synth.render import CameraStyle, ViewRenderer
from pipeline.synth.scene import build_scene

W, H = 400, 300


def test_sun_follows_the_solar_geometry():
    # 45° N at local noon: elevation 90 - 45 + declination (≈ 23° in June, ≈ -23° in Dec)
    june, dec = sun_direction(12.0, 6, 0.0), sun_direction(12.0, 12, 0.0)
    assert np.rad2deg(np.arcsin(june[1])) == pytest.approx(68, abs=2)
    assert np.rad2deg(np.arcsin(dec[1])) == pytest.approx(22, abs=2)
    assert sun_direction(6.0, 12, 0.0)[1] < 0  # December dawn: still below the horizon
    # a camera looking north sees south-facing facades lit at noon; looking south, from behind
    assert june[2] > 0 and sun_direction(12.0, 6, 180.0)[2] < 0
    # morning sun in the east: on the right of a camera looking north
    assert sun_direction(8.0, 6, 0.0)[0] > 0 > sun_direction(16.0, 6, 0.0)[0]


def test_relief_shadows_fall_away_from_the_light():
    z = np.zeros((40, 40), np.float32)
    z[18:22, :] = 3.0  # a sill across the facade
    lit = relief_light(z, 0.0, -1.0, 0.5)  # light from above, rising 0.5 px per px
    assert lit[10, 20] == 1 and lit[20, 20] == 1  # above the sill and on it
    assert lit[24, 20] == 0 and lit[26, 20] < 1  # under it: in its shadow (3 / 0.5 = 6 px)
    assert lit[32, 20] == 1  # far below: lit again


def test_the_row_across_the_street_shades_more_as_the_sun_sinks():
    rng = np.random.default_rng(2)
    m = (int(W * 0.15), int(H * 0.15))
    scene = build_scene(rng, H + 2 * m[1], W + 2 * m[0], horizon_frac=0.55)
    view = ViewRenderer(scene, np.array([[1, 0, m[0]], [0, 1, m[1]], [0, 0, 1.0]]), (W, H), rng)
    shaded = []
    for elevation in (60, 35, 15):  # the sun in front of the facades, ever lower
        e = np.deg2rad(elevation)
        sun = np.array([0.3 * np.cos(e), np.sin(e), 0.95 * np.cos(e)])
        lit = view._opposite_shadow(*(sun / np.linalg.norm(sun)))
        shaded.append(float((lit < 0.5).mean()))
    assert 0 < shaded[0] < shaded[1] < shaded[2] < 1
    behind = view._sun(np.array([0.0, 0.8, -0.6]))  # from behind: the facades get no sun
    assert behind[view.vert > 0].mean() < 0.05  # (but the tops of sills and cornices do)


def test_two_hours_of_one_static_scene_differ_non_affinely():
    rng = np.random.default_rng(4)
    m = (int(W * 0.15), int(H * 0.15))
    scene = build_scene(rng, H + 2 * m[1], W + 2 * m[0], horizon_frac=0.55)
    view = ViewRenderer(scene, np.array([[1, 0, m[0]], [0, 1, m[1]], [0, 0, 1.0]]), (W, H), rng)
    style = CameraStyle(noise_sigma=0.0, facing_deg=20.0)
    a, b = (
        cv2.cvtColor(view.render(Conditions(h, 6, "clear"), style, rng), cv2.COLOR_BGR2GRAY).astype(
            np.float32
        )
        for h in (8.5, 16.5)
    )
    nccs = []
    for y in range(0, view.horizon - 32, 16):  # 32 x 32 windows of the facades
        for x in range(0, W - 32, 16):
            p, q = a[y : y + 32, x : x + 32].ravel(), b[y : y + 32, x : x + 32].ravel()
            if p.std() > 3 and q.std() > 3:
                nccs.append(np.corrcoef(p, q)[0, 1])
    assert len(nccs) > 50 and np.median(nccs) < 0.9


def test_window_glass_mirrors_the_sky_so_panes_and_walls_change_apart(monkeypatch):
    """By day a pane adds the sky it mirrors to the little light its glass scatters: beside
    a sunlit white wall it is darker than the wall, under an overcast sky brighter — the
    pane-to-wall contrast changes with the weather, not only the exposure (without the
    mirror it stays put); panes differ from each other."""
    import pipeline.synth.light as light

    def pane_to_wall(weather):
        rng = np.random.default_rng(5)
        m = (int(W * 0.15), int(H * 0.15))
        scene = build_scene(
            rng,
            H + 2 * m[1],
            W + 2 * m[0],
            horizon_frac=0.55,
            building_frac=1.6,
            trees=0,
            layout="white",
        )
        view = ViewRenderer(scene, np.array([[1, 0, m[0]], [0, 1, m[1]], [0, 0, 1.0]]), (W, H), rng)
        wall = (view.vert > 0) & ~view.window & (view.up > 0)
        img = view.render(
            Conditions(12.0, 6, weather), CameraStyle(noise_sigma=0.0), np.random.default_rng(0)
        )
        grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
        panes = grey[view.window]
        return np.median(panes) / np.median(grey[wall]), np.ptp(np.percentile(panes, [10, 90]))

    (clear, _), (overcast, spread) = pane_to_wall("clear"), pane_to_wall("overcast")
    assert clear < 1 < overcast and spread > 40
    monkeypatch.setattr(light, "GLASS_MIN", 0.0)
    monkeypatch.setattr(light, "GLASS_SPAN", 0.0)
    (clear, _), (overcast, _) = pane_to_wall("clear"), pane_to_wall("overcast")
    assert overcast == pytest.approx(clear, rel=0.15)
