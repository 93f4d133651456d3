"""The `places` stage: cameras that film one place — a duplicate stream (most frames
byte-identical to another camera's) or the same scene from a nearby viewpoint (the views
nearest in global-descriptor space, verified by RootSIFT + MAGSAC on their most alike
members, burnt-in overlays excluded). The links, with their evidence, go to the `places`
table: the app shows them on both views and the export keeps a place out of both splits.

One unit for the whole store (the links are pairs): it reruns when the usable views or
the settings change, and a killed run leaves the previous links in place.
"""

from __future__ import annotations

from curator.stages.base import Stage, StageContext, StageResult
from curator.store import Store, now
from curator.store.results import PLACES_STAGE
from curator.store.types import DUPLICATE, SAME_PLACE, Place
from pipeline.config import fingerprint, to_dict
from pipeline.imageio import FULL, ImageError, read_gray
from pipeline.overlay import boxes_mask
from pipeline.places import PlacesConfig, candidate_pairs, most_alike, verify

VERSION = 1  # bump when a code change alters this stage's results


def _verify(args):
    """Match pairs of frames of two cameras (a worker): (the best verdict with the index
    of its pair, by inliers), or None if none was readable."""
    frames, boxes_a, boxes_b, cfg = args
    best = None
    for k, (file_a, file_b) in enumerate(frames):
        try:
            a, b = read_gray(file_a, FULL), read_gray(file_b, FULL)
        except ImageError:
            continue
        ex_a = boxes_mask(boxes_a, (a.shape[1], a.shape[0])) if boxes_a else None
        ex_b = boxes_mask(boxes_b, (b.shape[1], b.shape[0])) if boxes_b else None
        res = verify(a, b, cfg, ex_a, ex_b)
        if best is None or res["inliers"] > best[0]["inliers"]:
            best = res, k
        if res["same"]:
            break
    return best


def run_places(store: Store, cfg: PlacesConfig, ctx: StageContext) -> StageResult:
    """Find the camera pairs that film one place."""
    started = now()
    views = store.view_descriptors()
    overlays = store.overlays()
    version = f"v{VERSION}-{fingerprint(cfg)}/" + fingerprint(
        [[v.view_id, [m.image_id for m in v.members]] for v in views]
    )
    if store.stage_version(PLACES_STAGE, "all") == version:
        summary = store.stage_summaries(PLACES_STAGE)[0].values
        return StageResult(len(views), 0, summary, _line(summary, 0))
    view_of = {v.camera_id: v.view_id for v in views}
    links: dict[tuple[str, str], Place] = {}
    for r in store.shared_frames():
        smaller = min(r.readable_a, r.readable_b)
        if smaller and r.shared >= cfg.duplicate_share * smaller:
            ca, cb = r.camera_a, r.camera_b
            links[ca, cb] = Place(
                ca, cb, DUPLICATE, view_of.get(ca), view_of.get(cb), *[None] * 5, r.shared
            )
    by_id = {v.view_id: v for v in views}
    pairs = candidate_pairs(
        [v.view_id for v in views],
        [v.camera_id for v in views],
        [sum(m.descriptor for m in v.members) for v in views],
        cfg.neighbours,
    )
    jobs, meta = [], []
    for va, vb in pairs:
        a, b = by_id[va], by_id[vb]
        if tuple(sorted((a.camera_id, b.camera_id))) in links:
            continue
        alike = most_alike(*[[m.descriptor for m in x.members] for x in (a, b)], cfg.frame_pairs)
        jobs.append(
            (
                [(a.members[i].file, b.members[j].file) for i, j in alike],
                overlays.get(a.camera_id, []),
                overlays.get(b.camera_id, []),
                cfg,
            )
        )
        meta.append((a, b, alike))
    for (a, b, alike), out in zip(meta, ctx.progress(ctx.executor.map(_verify, jobs), len(jobs))):
        ctx.check_cancel()
        if not out or not out[0]["same"]:
            continue
        res, k = out
        ia, ib = a.members[alike[k][0]].image_id, b.members[alike[k][1]].image_id
        (ca, va, ia), (cb, vb, ib) = sorted(
            [(a.camera_id, a.view_id, ia), (b.camera_id, b.view_id, ib)]
        )
        old = links.get((ca, cb))
        if old is None or res["inliers"] > old.inliers:
            links[ca, cb] = Place(
                ca, cb, SAME_PLACE, va, vb, ia, ib, res["inliers"], res["matches"], res["sad"], None
            )
    rows = sorted(links.values(), key=lambda r: (r.camera_a, r.camera_b))
    summary = {
        "views": len(views),
        "pairs_verified": len(jobs),
        "duplicates": sum(r.kind == DUPLICATE for r in rows),
        "same_place": sum(r.kind == SAME_PLACE for r in rows),
    }
    store.save_places(rows, version, summary)
    store.record_stage_run(PLACES_STAGE, to_dict(cfg), started, summary)
    return StageResult(len(views), 1, summary, _line(summary, 1))


def _line(s: dict, computed: int) -> str:
    return (
        f"{s['views']} views, {s['pairs_verified']} candidate pairs verified"
        f"{'' if computed else ' before (unchanged)'}; {s['duplicates']} duplicate "
        f"streams, {s['same_place']} same-place links"
    )


STAGE = Stage(
    PLACES_STAGE,
    PlacesConfig,
    run_places,
    "find cameras filming one place (duplicate streams, neighbouring cameras)",
    unit="view",
)
