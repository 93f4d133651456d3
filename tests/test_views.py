"""Views end to end on the small seeded archive, against its truth: purity, the split of
switching cameras, registration accuracy, and idempotent reruns."""

import os

import numpy as np
import pytest

from curator.report.truth import views_report
from curator.stages.registry import run_stage
from curator.workspace import Workspace
from curator.workspace.previews import KINDS, preview
from tests.conftest import query, register_strictly


@pytest.fixture(scope="module")
def report(views_store):
    store, truth = views_store
    return views_report(store, truth)


def test_funnel_and_reasons(views_store, report):
    store, _ = views_store
    f = report["funnel"]
    assert f["kept_cameras"] == f["clustered_cameras"] > 0
    assert f["views_registered"] >= 3
    assert f["singletons"] > 0  # fog/night frames match nothing
    for v in store.views(status="dropped"):
        assert v.reason  # every dropped view says why


def test_every_view_shows_one_true_viewpoint(report):
    assert report["min_purity"] >= 0.98
    assert report["min_purity_all_clusters"] >= 0.98


def test_switching_cameras_are_split(report):
    assert report["switching_cameras"]
    for cam, s in report["switching_cameras"].items():
        assert s["true_views_found"] == s["true_views"], cam


def test_refined_homographies_match_truth(report):
    err = report["corner_err_refined_px"]
    assert err["pairs"] >= 30
    assert err["median"] <= 0.5 and err["p95"] <= 1.5
    # any two members agree too, not only each member with the reference
    pairs = report["corner_err_member_pairs_px"]
    assert pairs["pairs"] > err["pairs"] and pairs["median"] <= 0.75 and pairs["p95"] <= 2.0


def test_registered_views_are_complete(views_store):
    store, _ = views_store
    for v in store.views(status="auto"):
        members = store.view_members(v.id)
        assert v.registered == 1 and v.mask_path
        # each member passed one of the two tests: intensity ECC ρ >= 0.7, or (night, fog)
        # the structure ECC, whose row says so
        assert all(
            m.status == "ok" and (m.ecc_rho >= 0.7 or m.method == "structure") for m in members
        )
        assert members[0].image_id == v.reference_image_id


def test_reruns_compute_nothing(views_store):
    store, _ = views_store
    before = query(store, "SELECT * FROM view_images ORDER BY view_id, image_id")
    assert run_stage(store, "cluster").n_computed == 0
    assert run_stage(store, "views").n_computed == 0
    assert run_stage(store, "register").n_computed == 0
    assert query(store, "SELECT * FROM view_images ORDER BY view_id, image_id") == before


def test_previews_are_rendered_once(views_store):
    store, _ = views_store
    v = store.views(status="auto")[0]
    m = store.view_members(v.id)[1]
    ws = Workspace(store.path)
    paths = {k: preview(store, ws, v.id, m.image_id, k) for k in KINDS}
    assert len(set(paths.values())) == len(KINDS)
    mtimes = {k: os.path.getmtime(p) for k, p in paths.items()}
    assert {k: os.path.getmtime(preview(store, ws, v.id, m.image_id, k)) for k in KINDS} == mtimes
    with pytest.raises(KeyError):
        preview(store, ws, v.id, -1, "blend")


def test_view_members_carry_their_homographies(views_store):
    store, truth = views_store
    v = store.views(status="auto")[0]
    for m in store.view_members(v.id):
        H = m.H_refined
        assert abs(H[2, 2] - 1) < 1e-9 and np.isfinite(H).all()


def test_a_failed_image_drops_the_view_or_only_itself(views_store, tmp_path):
    from curator.store import Store

    store, _ = views_store
    strict = Store(str(tmp_path / "strict.db"))
    store.backup(strict.path)
    failed_views = register_strictly(strict)
    assert failed_views, "a strict correlation test must fail some members"
    for vid in failed_views:
        (v,) = strict.views_by_id([vid])
        assert v.status == "dropped" and "registration failed" in v.reason
    copy = Store(str(tmp_path / "copy.db"))
    store.backup(copy.path)
    register_strictly(copy, on_failure="image", min_images=5)
    back = copy.views_by_id(sorted(failed_views))
    assert any(v.status == "auto" for v in back)
    for v in back:
        members = copy.view_members(v.id)
        ok = sum(m.status == "ok" for m in members)
        assert any(m.status == "dropped" for m in members) and v.n_images == ok
        # kept without its failed images, unless too few are left
        assert (v.status, v.reason) == (
            ("auto", None) if ok >= 5 else ("dropped", f"only {ok} images registered")
        )


def test_night_and_fog_frames_reach_the_registered_views(views_store):
    """The per-condition funnel on the small archive: every step only loses frames, and the
    night frames of kept cameras end in registered views within the registration targets."""
    from curator.report.conditions import STEPS, condition_funnel, format_condition_funnel

    store, truth = views_store
    rows = condition_funnel(store, truth)
    for r in rows.values():
        steps = [r[c] for c in STEPS]
        assert r["frames"] >= r["representatives"] and steps == sorted(steps, reverse=True)
        assert r["no_view"] + r["other_viewpoint"] <= r["frames"]
    night = rows["night"]
    assert night["frames"] > 0 and night["registered"] > 0
    assert night["err_median_px"] <= 0.5 and night["err_p95_px"] <= 1.5
    table = format_condition_funnel(rows)
    assert table.splitlines()[2].startswith("clear") and "night" in table


def test_measured_light_agrees_with_the_truth(views_store):
    """Without truth, the views stage's light numbers tell night and fog frames apart."""
    from curator.report.conditions import format_light_table, light_table

    store, truth = views_store
    t = light_table(store, truth)
    # lamps light some night frames to dim (on the demo 50 of 57 measure night), never day
    assert t["night"]["night"] >= 0.5 * sum(t["night"].values()) > 0
    assert t["night"]["day"] + t["night"]["fog"] == 0
    assert t["day"]["night"] + t["day"]["fog"] <= 0.05 * sum(t["day"].values())
    assert format_light_table(t).splitlines()[1].split() == ["truth", "day", "dim", "fog", "night"]
