"""Burnt-in overlays: found per camera, masked out of matching, ECC and the view mask."""

import cv2
import numpy as np

from curator.report.truth import format_overlay_report, overlay_report
from curator.workspace import Workspace
from pipeline.imageio import FULL, read_gray
from pipeline.overlay import OverlayConfig, boxes_mask, iou, overlay_mask
from pipeline.register import sift_features
from tests.conftest import REAL_KINDS, query


def test_overlays_are_found_where_they_are_and_nowhere_else(real_kinds):
    store, truth = real_kinds
    rep = overlay_report(store, truth)
    assert set(rep["iou"]) == {c for c, t in truth["cameras"].items() if t["overlays"]}
    assert rep["min_iou"] >= 0.8 and rep["false_overlays"] == []
    assert "IoU with the truth min" in format_overlay_report(rep)
    # the camera that turned half-way keeps its clock: the clock must not join its views
    (moved,) = [c for c, t in truth["cameras"].items() if t["kind"] == "moved"]
    assert rep["moved_view_purity"] == {moved: 1.0}


def test_overlays_are_masked_out_of_the_view_mask_and_features(real_kinds):
    store, truth = real_kinds
    ws = Workspace(store.path)
    for v in store.usable_views():
        boxes = store.overlay(v.camera_id)
        if not boxes:
            continue
        mask = cv2.imread(ws.resolve(v.mask_path), cv2.IMREAD_GRAYSCALE)
        inside = boxes_mask(boxes, (mask.shape[1], mask.shape[0]))
        assert (mask[inside] == 0).all() and (mask[~inside] > 0).any()
        ref = store.view_members(v.id)[0]
        f = sift_features(read_gray(ref.file, FULL), exclude=inside)
        x, y = f.xy[:, 0].astype(int), f.xy[:, 1].astype(int)
        assert len(f.xy) and not inside[y, x].any()
    assert query(store, "SELECT COUNT(*) AS n FROM overlays")[0]["n"] == len(REAL_KINDS)


def test_no_decision_from_frames_under_one_light():
    rng = np.random.default_rng(0)
    scene = rng.integers(0, 255, (120, 160)).astype(np.uint8)
    frames = [
        np.clip(scene.astype(int) + rng.integers(-1, 2, scene.shape), 0, 255).astype(np.uint8)
        for _ in range(8)
    ]
    mask, boxes, note = overlay_mask(frames)
    assert mask is None and boxes == [] and "too alike" in note
    lit = [
        np.clip(f.astype(int) * g, 0, 255).astype(np.uint8)
        for f, g in zip(frames, np.linspace(0.3, 1.2, 8))
    ]
    for f in lit:
        f[5:20, 10:70] = 0
        f[8:16, 14:66:4] = 230  # constant text on a bar
    mask, boxes, _ = overlay_mask(lit, OverlayConfig(pad_px=0))
    assert iou(mask > 0, boxes_mask([[10, 5, 70, 20]], (160, 120))) >= 0.8
    assert overlay_mask(lit[:2])[2].startswith("not enough frames")
