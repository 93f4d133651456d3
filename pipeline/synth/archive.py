"""A synthetic AMOS-like webcam archive with ground truth.

Writes `<8-digit camera id>/<YYYY.MM>/<YYYYMMDD_HHMMSS>.jpg` for cameras of known kinds (good,
jittering, switching viewpoints, sky-dominated, blurry, dark, low resolution, dynamic, frozen,
broken; by name only: with a burnt-in logo or clock, moved half-way keeping its clock) and
a `truth.json` that says, per camera, whether it should be kept and why not, its overlays'
boxes, and per image its viewpoint, the true homography from the view frame to the image, and flags.

Truth homographies: `H` maps pixel coordinates of the view's canonical frame to pixel
coordinates of the image (`x_img ~ H @ x_view`); between two images a, b of one view the
homography a -> b is `H_b @ inv(H_a)`.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field

import cv2
import numpy as np

from pipeline.config import ConfigError, setting
from pipeline.synth.light import Conditions, draw_weather, frame_flags, frame_times
from pipeline.synth.overlay import camera_overlays
from pipeline.synth.render import CameraStyle, ViewRenderer
from pipeline.synth.scene import build_scene
from pipeline.synth.views import jitter_frame, view_matrices

# kind -> (weight, should be kept, reasons for rejection). Real AMOS is ~91 % low-resolution;
# the demo caps that share so that enough usable cameras remain to show the later stages.
KINDS: dict[str, tuple[float, bool, tuple[str, ...]]] = {
    "static": (8, True, ()),
    "jitter": (4, True, ()),
    "switching": (3, True, ()),
    "sky": (2, False, ("sky",)),
    "blurry": (2, False, ("blur",)),
    "dark": (2, False, ("dark",)),
    "lowres": (3, False, ("size",)),
    "traffic": (1.5, False, ("dynamic",)),
    "water": (1.5, False, ("dynamic",)),
    "frozen": (1, False, ("frozen",)),
    "broken": (1, False, ("corrupt",)),
    # burnt-in overlays (pipeline/synth/overlay.py); weight 0: only where asked for by name
    "logo": (0, True, ()),  # a static camera with a station logo
    "clock": (0, True, ()),  # a static camera with a clock (date and time on a bar)
    "moved": (0, True, ()),  # turned to a new viewpoint half-way through, clock kept
    # one place on two cameras (a static camera of the archive is the partner): kept by the
    # filters, linked by the `places` stage
    "duplicate": (0, True, ()),  # the partner's stream again, frame for frame
    "neighbour": (0, True, ()),  # the partner's scene from a nearby viewpoint, its own times
    # what looks like sky and is not (pipeline/synth/scene.py layouts): still good cameras
    "plaza": (0, True, ()),  # a bright, smooth paved square in front
    "white": (0, True, ()),  # white plaster facades, some up to the top border
    "overhead": (0, True, ()),  # looking down on a bright square: no sky at all
    "snowfield": (0, True, ()),  # the ground under deep snow
}
# What a real archive holds beyond the thesis' camera kinds (issue 15): appended to the demo
# archive (`amos-curator synth`'s default) after its 32 cameras.
REAL_WORLD_KINDS = (
    "logo",
    "clock",
    "moved",
    "duplicate",
    "neighbour",
    "plaza",
    "white",
    "overhead",
    "snowfield",
)
LAYOUT = {"plaza": "plaza", "overhead": "plaza", "white": "white", "snowfield": "snowfield"}
PARTNERED = ("duplicate", "neighbour")
OVERLAYS = {"logo": ("logo",), "clock": ("clock",), "moved": ("clock",)}
LARGE_SIZES = ((800, 720), (800, 800), (832, 736))
SMALL_SIZES = ((640, 480), (352, 288), (704, 576))
CORRUPTIONS = ("empty", "truncated", "html")


@dataclass(frozen=True)
class SynthConfig:
    """Size and randomness of a synthetic archive."""

    cameras: int = setting(32, lo=1, about="number of camera folders")
    images_per_camera: int = setting(60, lo=1, about="frames per camera, spread over `YEARS`")
    seed: int = setting(0, about="everything is deterministic for a seed")
    corrupt_rate: float = setting(
        0.015, lo=0, hi=1, about="share of broken files in ordinary cameras"
    )
    kinds: tuple[str, ...] = setting(
        (), about="explicit kind per camera (overrides the proportions)"
    )
    extra_kinds: tuple[str, ...] = setting(
        (),
        about=("cameras appended after those (own ids, own seeds: the others stay byte-identical)"),
    )


@dataclass
class CameraSpec:
    """Everything needed to render one camera, independent of the others."""

    camera_id: str
    kind: str
    index: int
    config: SynthConfig = field(default_factory=SynthConfig)
    partner: CameraSpec | None = None  # duplicate / neighbour: the camera it copies


def allocate_kinds(n: int) -> list[str]:
    """Kinds for `n` cameras in the proportions of KINDS (largest-remainder rounding)."""
    names = [k for k in KINDS if KINDS[k][0] > 0]
    weights = np.array([KINDS[k][0] for k in names], float)
    exact = n * weights / weights.sum()
    counts = np.floor(exact).astype(int)
    for i in np.argsort(-(exact - counts), kind="stable")[: n - counts.sum()]:
        counts[i] += 1
    return [k for k, c in zip(names, counts) for _ in range(c)]


def camera_specs(cfg: SynthConfig) -> list[CameraSpec]:
    """Camera ids and kinds of an archive, shuffled so kinds are not grouped by id."""
    rng = np.random.default_rng(cfg.seed)
    kinds = list(cfg.kinds) if cfg.kinds else allocate_kinds(cfg.cameras)
    unknown = set(kinds + list(cfg.extra_kinds)) - set(KINDS)
    if unknown:
        raise ConfigError(
            f"unknown camera kinds {sorted(unknown)}; known: " + ", ".join(sorted(KINDS))
        )
    order = rng.permutation(len(kinds))
    ids = sorted(rng.choice(np.arange(1, 40000), size=len(kinds), replace=False))
    specs = [
        CameraSpec(f"{cam:08d}", kinds[j], i, cfg) for i, (cam, j) in enumerate(zip(ids, order))
    ]
    if cfg.extra_kinds:  # a stream of their own, so the cameras above do not change
        free = np.setdiff1d(np.arange(1, 40000), ids)
        extra = np.random.default_rng([cfg.seed, 1]).choice(free, len(cfg.extra_kinds), False)
        specs += [
            CameraSpec(f"{cam:08d}", kind, len(specs) + i, cfg)
            for i, (cam, kind) in enumerate(zip(extra, cfg.extra_kinds))
        ]
    statics = [s for s in specs if s.kind == "static"]
    for s in specs:
        if s.kind in PARTNERED:
            if not statics:
                raise ConfigError(f"a {s.kind} camera needs a static camera to copy")
            s.partner = statics[0]
    return specs


def _style(rng, kind):
    return CameraStyle(
        gain=rng.uniform(0.10, 0.17) if kind == "dark" else 1.0,
        blur_sigma=rng.uniform(2.5, 3.5) if kind == "blurry" else 0.0,
        noise_sigma=rng.uniform(1.0, 2.5),
        traffic=int(rng.integers(8, 14)) if kind == "traffic" else int(rng.integers(0, 2)),
        water=kind == "water",
        facing_deg=float(rng.uniform(0, 360)),
        lamp_bgr=(0.25, 0.62, 1.0) if rng.random() < 0.6 else (0.95, 0.93, 0.88),
    )


def _corrupt(rng, data: bytes) -> tuple[bytes, str]:
    how = CORRUPTIONS[int(rng.integers(0, len(CORRUPTIONS)))]
    if how == "empty":
        return b"", how
    if how == "truncated":
        return data[: int(len(data) * rng.uniform(0.3, 0.8))], how
    return b"<html><body><h1>503 Service Unavailable</h1></body></html>\n", how


def _camera_world(spec: CameraSpec):
    """(the camera's random generator, its frame size, its views' renderers): the scene it
    films (a neighbour films its partner's scene) and where it looks."""
    cfg, kind = spec.config, spec.kind
    source = spec.partner or spec
    rng = np.random.default_rng([cfg.seed, source.index, 7])
    sizes = SMALL_SIZES if kind == "lowres" else LARGE_SIZES
    w, h = sizes[int(rng.integers(0, len(sizes)))]
    margin = (int(w * 0.15), int(h * 0.15))
    sky = kind == "sky"
    horizon = rng.uniform(0.8, 0.86) if sky else rng.uniform(0.5, 0.6)
    scene = build_scene(
        rng,
        h + 2 * margin[1],
        w + 2 * margin[0],
        horizon_frac=0.0 if kind == "overhead" else horizon,
        building_frac=0.35 if sky else 1.6 if kind == "white" else 0.85,
        water=kind == "water",
        trees=0 if kind == "overhead" else 6,
        layout=LAYOUT.get(kind, "street"),
    )
    if spec.partner is not None:  # from here on its own camera: viewpoint, times, light
        rng = np.random.default_rng([cfg.seed, spec.index, 7])
    views = [ViewRenderer(scene, m, (w, h), rng) for m in view_matrices(rng, kind, w, h, margin)]
    return rng, (w, h), views


def _write(cam_dir: str, t: dt.datetime, data: bytes) -> str:
    """Write one frame as AMOS names it (`<YYYY.MM>/<YYYYMMDD_HHMMSS>.jpg`); its path."""
    rel = f"{t:%Y.%m}/{t:%Y%m%d_%H%M%S}.jpg"
    os.makedirs(os.path.join(cam_dir, f"{t:%Y.%m}"), exist_ok=True)
    with open(os.path.join(cam_dir, rel), "wb") as f:
        f.write(data)
    return rel


def generate_camera(spec: CameraSpec, out_dir: str) -> tuple[float, dict]:
    """Render and write one camera folder; return the seconds spent rendering its frames and
    its truth entry."""
    cfg = spec.config
    kind = spec.kind
    if kind == "duplicate":  # the partner's stream frame for frame: the same draws
        seconds, entry = generate_camera(
            CameraSpec(spec.camera_id, spec.partner.kind, spec.partner.index, cfg), out_dir
        )
        return seconds, {**entry, "kind": kind, "duplicate_of": spec.partner.camera_id}
    rng, (w, h), views = _camera_world(spec)
    style = _style(rng, kind)
    quality = int(rng.integers(72, 92))
    start = dt.datetime(2019, 1, 1) + dt.timedelta(days=int(rng.integers(0, 300)))
    stamps = frame_times(rng, cfg.images_per_camera, start)
    block = max(3, cfg.images_per_camera // (3 * len(views)))
    if kind == "moved":  # one turn, half-way: every frame after it shows the new viewpoint
        block = -(-cfg.images_per_camera // 2)
    overlays = (
        camera_overlays(rng, OVERLAYS[kind], w, h, f"CAM {spec.camera_id[-4:]}")
        if kind in OVERLAYS
        else []
    )
    images, prev, render_s = {}, None, 0.0
    cam_dir = os.path.join(out_dir, spec.camera_id)
    for i, t in enumerate(stamps):
        view = (i // block) % len(views)
        cond = Conditions(
            hour=t.hour + t.minute / 60, month=t.month, weather=draw_weather(rng, t.month)
        )
        flags = frame_flags(cond, kind)
        frozen = (
            kind == "frozen" and prev is not None and i > len(stamps) * 0.2 and rng.random() < 0.9
        )  # ~70 % of the stream repeats: clearly frozen
        if frozen:
            data, view, H, visible = prev["data"], prev["view"], prev["H"], prev["visible"]
            sky_frac = prev["sky_frac"]
            flags = prev["flags"] + ["frozen"]
        else:
            t0 = time.perf_counter()
            frame = views[view].render(cond, style, rng)
            render_s += time.perf_counter() - t0
            # the scene is visible unless the frame is all but uniform (e.g. black)
            visible = bool(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY).std() > 2.0)
            sky_frac = round(float(views[view].sky.mean()), 4)  # of the view (jitter: ~px)
            H = np.eye(3)
            if kind == "jitter":
                frame, H = jitter_frame(frame, rng)
            for overlay in overlays:
                overlay.draw(frame, t)
            data = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, quality])[1].tobytes()
        prev = {
            "data": data,
            "view": view,
            "H": H,
            "flags": flags,
            "visible": visible,
            "sky_frac": sky_frac,
        }
        rate = 0.65 if kind == "broken" else cfg.corrupt_rate
        if not frozen and rng.random() < rate:
            data, how = _corrupt(rng, data)
            flags = flags + ["corrupt:" + how]
        rel = _write(cam_dir, t, data)
        images[rel] = {
            "view": view,
            "H": np.round(H, 8).tolist(),
            "taken_at": t.isoformat(),
            "flags": flags,
            "visible": visible,
            "sky_frac": sky_frac,
        }
    keep = KINDS[kind][1]
    place = {"same_place_as": spec.partner.camera_id} if spec.partner is not None else {}
    return render_s, {
        "kind": kind,
        "keep": keep,
        "reasons": list(KINDS[kind][2]),
        **place,
        "size": [w, h],
        "jpeg_quality": quality,
        "n_views": len(views),
        "overlays": [o.box() for o in overlays],
        "images": images,
    }


def generate_archive(
    out_dir: str,
    cfg: SynthConfig,
    map_fn: Callable[[Callable, Iterable], Iterable] = map,
    progress: Callable[[Iterable], Iterable] = lambda it: it,
    stats: dict | None = None,
) -> dict:
    """Write the whole archive and `truth.json` into `out_dir` (which must be empty or new).

    `map_fn` runs cameras in parallel (an executor's map); `progress` wraps the result
    iterator (e.g. tqdm); `stats`, when given, receives `render_s` (seconds spent rendering
    frames, over all workers) and `frames` (how many were rendered).
    """
    if os.path.isdir(out_dir) and os.listdir(out_dir):
        raise FileExistsError(f"output folder is not empty: {out_dir}")
    os.makedirs(out_dir, exist_ok=True)
    specs = camera_specs(cfg)
    jobs = [(s, out_dir) for s in specs]
    cams, render_s = {}, 0.0
    for spec, (seconds, entry) in zip(specs, progress(map_fn(_generate_star, jobs))):
        cams[spec.camera_id] = entry
        render_s += seconds
    if stats is not None:  # frozen repeats and corrupt files are not rendered twice
        stats.update(
            render_s=render_s,
            frames=sum(
                1
                for c in cams.values()
                for im in c["images"].values()
                if "frozen" not in im["flags"]
            ),
        )
    truth = {
        "format": "amos-curator-synth/1",
        "config": asdict(cfg),
        "homography": "H maps view-frame pixels to image pixels",
        "cameras": cams,
    }
    tmp = os.path.join(out_dir, ".truth.json.tmp")
    with open(tmp, "w") as f:
        json.dump(truth, f)
    os.replace(tmp, os.path.join(out_dir, "truth.json"))
    return truth


def _generate_star(args):
    return generate_camera(*args)
