"""The review app: handlers without a browser, then the real thing in Chromium."""

import json
import os
import shutil
import socket
import urllib.error
import urllib.request

import cv2
import numpy as np
import pytest

from curator.app import grid, review
from curator.app.services import is_allowed, open_services
from curator.store import Store
from curator.workspace import thumbnails
from curator.workspace.thumbnails import STRIP_COLUMNS, strip_cell
from tests.conftest import query

# the next view is on screen and its images decoded (when static/app.js re-arms the keys)
PAINTED = """() => { const imgs = Array.from(document.querySelectorAll('#slider img, #single img'))
    .filter(i => i.offsetParent !== null);
  return imgs.length > 0 && imgs.every(i => i.complete && i.naturalWidth > 0); }"""


@pytest.fixture
def sv(views_copy):
    return open_services(views_copy)


def test_grid_pages_by_key(sv, monkeypatch):
    monkeypatch.setattr(grid, "PAGE", 2)
    seen, after = [], None
    while True:
        items, ids, after = grid.grid_page(sv, "all", "any", "id", after)
        seen += ids
        assert len(items) == len(ids) <= 2
        assert all(os.path.exists(p) and is_allowed(sv, p) for p, _ in items)
        if len(ids) < 2:
            break
    assert seen == sorted(seen) == [v.id for v in sv.store.views()]
    by_q = grid.grid_page(sv, "to review", "any", "quality", None)[1]
    q = {v.id: v.quality for v in sv.store.views()}
    assert [q[i] for i in by_q] == sorted(q[i] for i in by_q)


def test_review_handlers(sv):
    first = review.neighbour(sv, None, 1, "to review")
    second = review.neighbour(sv, first, 1, "to review")
    assert first < second and review.neighbour(sv, second, -1, "to review") == first
    assert f"View {first}" in review.view_header(sv, first)
    sheet, n = cv2.imread(review.strip(sv, first)), len(sv.store.view_members(first))
    w, h = strip_cell(review.STRIP_THUMB)
    assert sheet.shape[:2] == (-(-n // STRIP_COLUMNS) * h, min(n, STRIP_COLUMNS) * w)
    for i in (0, 1, n - 1):  # a click in a member's cell picks that member
        xy = ((i % STRIP_COLUMNS) * w + w // 2, (i // STRIP_COLUMNS) * h + h // 2)
        assert review.strip_member(sv, first, xy) == i
    for i in (0, n - 1):  # the image on screen is framed in its cell, and only that one
        framed = cv2.imread(review.view_page(sv, first, i, "slider")["strip"]).astype(int)
        x, y = (i % STRIP_COLUMNS) * w, (i // STRIP_COLUMNS) * h
        edge = framed[y + h // 2, x + 2]
        assert tuple(edge) == pytest.approx((255, 255, 0), abs=40)  # cyan
        plain = sheet[y + h // 2, x + 2].astype(int)
        assert np.abs(plain - (255, 255, 0)).max() > 40
        other = ((i + 1) % n % STRIP_COLUMNS) * w, ((i + 1) % n // STRIP_COLUMNS) * h
        assert np.abs(framed[other[1] + h // 2, other[0] + 2] - (255, 255, 0)).max() > 40
    image_id, table = review.member_figures(sv, first, 1)
    assert "ECC ρ" in table and f"| image | 2 of {n}: id {image_id} (" in table
    for mode in review.OVERLAYS:
        kind, value = review.overlay(sv, first, image_id, mode)
        paths = value if kind == "slider" else (value,)
        assert all(os.path.exists(p) and is_allowed(sv, p) for p in paths)
    assert review.act(sv, first, "accept") == f"View {first} accepted."
    assert review.act(sv, first, "reject", "other").startswith("⚠")  # needs a note
    assert "rejected" in review.act(sv, second, "reject", "sky", "blue sky")
    assert "Undone" in review.act(sv, second, "undo")
    assert review.act(sv, None, "accept") == "Open a view first."
    assert "accept" in review.decision_log(sv, first)


def test_only_allowed_folders(sv, tmp_path):
    assert is_allowed(sv, os.path.join(sv.workspace.cache, "x.jpg"))
    assert not is_allowed(sv, "/etc/passwd")
    link = os.path.join(sv.workspace.cache, "sneaky")
    os.symlink("/etc", link)
    assert not is_allowed(sv, os.path.join(link, "passwd"))


def test_app_has_its_screens_and_unique_shortcut_targets(sv):
    """Every screen is there, and every element id is used once: the keyboard shortcuts
    click by id, so a shared id would let a key press act on another screen."""
    from curator.app import build_app

    comps = build_app(sv).config["components"]
    tabs = [c["props"].get("label") for c in comps if c["type"] == "tabitem"]
    assert tabs == ["Overview", "Cameras", "Views", "Review", "Jobs", "Train"]
    ids = [c["props"]["elem_id"] for c in comps if c["props"].get("elem_id")]
    assert len(ids) == len(set(ids)), sorted(i for i in ids if ids.count(i) > 1)
    shortcut_targets = {
        "btn-accept",
        "btn-reject",
        "btn-train",
        "btn-test",
        "btn-undo",
        "btn-next-view",
        "btn-prev-view",
        "btn-next-img",
        "btn-prev-img",
        "btn-cycle",
        "btn-drop",
    }
    assert shortcut_targets <= set(ids)


# -- in a real browser ------------------------------------------------------------------------
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def require_browser() -> None:
    """Skip without Debian's chromium and Playwright (fail instead where CI demands them)."""
    if not os.path.exists(CHROMIUM):
        if os.environ.get("AMOS_REQUIRE_BROWSER"):
            pytest.fail("chromium is required (AMOS_REQUIRE_BROWSER) but not installed")
        pytest.skip("Debian's chromium is not installed (apt-get install chromium)")
    pytest.importorskip("playwright")


def launch_browser(playwright):
    """Headless Debian chromium (no Playwright browser download)."""
    return playwright.chromium.launch(
        executable_path=CHROMIUM,
        args=["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"],
    )


@pytest.fixture
def server(sv, monkeypatch):
    require_browser()
    from curator.app import serve

    monkeypatch.setattr(grid, "PAGE", 2)  # several pages even on a small store
    demo, url = serve(sv, port=free_port(), block=False)
    yield sv, url
    demo.close()


def test_review_in_the_browser(server, tmp_path):
    from playwright.sync_api import expect, sync_playwright

    sv, url = server
    first, second = [v.id for v in sv.store.view_page("to review", limit=2)]
    with sync_playwright() as p:
        browser = launch_browser(p)
        page = browser.new_page(viewport={"width": 1400, "height": 1000})
        page.goto(url)
        page.get_by_role("tab", name="Views").click()
        expect(page.locator("#page-info")).to_contain_text("page 1")
        page.locator("#btn-next-page").click()
        expect(page.locator("#page-info")).to_contain_text("page 2")
        page.locator("#btn-prev-page").click()
        expect(page.locator("#page-info")).to_contain_text("page 1")
        page.locator("#grid .amos-tile").first.click()
        expect(page.locator("#view-header")).to_contain_text(f"View {first}")
        page.screenshot(path=str(tmp_path / "review.png"))

        page.locator("#view-header").click()  # focus the page, not a text field
        page.keyboard.press("a")  # accept, then the app moves on to the next view
        expect(page.locator("#message")).to_contain_text(
            f"View {first} accepted. Now view {second}."  # the line says what is on screen
        )
        expect(page.locator("#view-header")).to_contain_text(f"View {second}")

        page.locator("#note textarea").fill("a typed r is not a shortcut")
        expect(page.locator("#message")).not_to_contain_text("rejected")
        page.locator("#reason input").click()
        page.get_by_role("option", name="sky").click()
        page.locator("#view-header").click()
        page.keyboard.press("r")
        expect(page.locator("#message")).to_contain_text(f"View {second} rejected (sky")
        expect(page.locator("#view-header")).not_to_contain_text(f"View {second} ")
        # keys wait until the next view's images are decoded: so does the reviewer
        page.wait_for_function(PAINTED)
        page.keyboard.press("u")  # my last decision, though the next view is on screen
        expect(page.locator("#message")).to_contain_text(f"Undone: view {second}")
        page.wait_for_function(PAINTED)
        page.keyboard.press("j")  # moving on: the line about the last view goes
        expect(page.locator("#message")).to_have_text("")

        page.reload()  # the address bar holds the view: the reload reopens it
        expect(page.locator("#view-header")).to_contain_text("View ", timeout=30_000)
        page.get_by_role("tab", name="Views").click()
        page.locator("#grid").wait_for()
        page.locator("#filter input").click()
        page.get_by_role("option", name="accepted").click()
        expect(page.locator("#grid")).to_contain_text(f"#{first}")
        browser.close()
    fresh = Store(sv.store.path)  # what survived, read from the file by a new connection
    assert fresh.view(first).status == "accepted"
    assert fresh.view(second).status == "auto"
    assert [d.action for d in fresh.decisions(second)] == ["reject", "undo"]


def test_files_outside_allowed_folders_are_refused(server):
    sv, url = server
    inside = review.overlay(
        sv,
        review.neighbour(sv, None, 1, "to review"),
        sv.store.view_members(review.neighbour(sv, None, 1, "to review"))[1].image_id,
        "blend",
    )[1]
    with urllib.request.urlopen(f"{url}gradio_api/file={inside}") as r:
        assert r.status == 200
    for path in ("/etc/passwd", os.path.join(sv.workspace.cache, "..", "app.db")):
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(f"{url}gradio_api/file={path}")
        assert err.value.code in (403, 404)


def test_cameras_handlers(sv):
    from curator.app import cameras

    items, cams, last = cameras.camera_grid(sv)
    assert items and len(items) == len(cams) and last is None
    th = cameras.current_thresholds(sv)
    plots, text = cameras.try_thresholds(sv, {})
    assert len(plots) == 4 and plots[0].shape[2] == 3
    kept = len(sv.store.cameras("kept"))
    assert f"**{kept}**" in text and "+0" in text
    before = query(sv.store, "SELECT * FROM camera_verdicts ORDER BY camera_id")
    _, loose = cameras.try_thresholds(sv, {"min_width": 100, "min_height": 100})
    assert "come back" in loose and "+0" not in loose  # the low-res cameras would return
    assert query(sv.store, "SELECT * FROM camera_verdicts ORDER BY camera_id") == before
    assert sv.store.view_count("to review") > 0
    assert "kept" in cameras.apply_thresholds(sv, {"min_lap_var": 10**6})
    assert len(sv.store.cameras("kept")) == 0 and th.min_lap_var == 180.0
    # what the Apply did is what every other place starts from: the sliders after a reload,
    # the Jobs tab's filter form; the rejected cameras' views leave the queue
    assert cameras.current_thresholds(sv).min_lap_var == 10**6
    from curator.app import jobs as app_jobs

    form = json.loads(app_jobs.stage_form(sv, "filter")[0])
    assert form["thresholds"]["min_lap_var"] == 10**6
    assert sv.store.view_count("to review") == 0
    text, samples = cameras.camera_detail(sv, cams[0])
    assert "Camera" in text and samples and all(os.path.exists(p) for p, _ in samples)


def test_overview_says_what_to_do_next_and_labels_every_bar(sv):
    from curator.app import overview

    todo = overview.next_step(sv)
    n = sv.store.view_count("to review")
    first = sv.store.view_page("to review", limit=1)[0].id
    assert f"{n} views to review" in todo and f"(?view={first})" in todo
    bars = overview.funnel_html(sv)
    for name, value in overview.funnel_values(sv):
        assert f">{name}<" in bars and f">{value}<" in bars  # every bar has its number
    review.act(sv, first, "accept", client="ana")
    assert "ana **1**" in overview.counts_markdown(sv)
    assert "took" in overview.runs_table(sv).columns


@pytest.mark.parametrize("order", ["quality ↑", "quality ↓"])
def test_grid_sorts_by_quality_both_ways_with_unregistered_views_last(sv, monkeypatch, order):
    monkeypatch.setattr(grid, "PAGE", 3)
    seen, after = [], None
    while True:
        rows = sv.store.view_page("all", None, order, tuple(after) if after else None, 3)
        seen += rows
        if len(rows) < 3:
            break
        after = rows[-1].key(order)
    assert len(seen) == len(sv.store.views())  # every view once, paged by key
    q = [r.quality for r in seen]
    known = [x for x in q if x is not None]
    assert known == sorted(known, reverse=order.endswith("↓"))
    assert q[len(known) :] == [None] * (len(q) - len(known))  # never registered: last


def test_the_strip_and_header_show_which_images_were_registered_on_edges(sv):
    """Night/dusk/fog members (the structure-ECC path) get their own strip colour and count."""
    hard = [
        (v.id, i)
        for v in sv.store.views()
        if v.usable
        for i, m in enumerate(sv.store.view_members(v.id))
        if m.status == "ok" and m.method == "structure"
    ]
    assert hard, "the small archive's night frames register on edges"
    vid, i = hard[0]
    w, h = strip_cell(review.STRIP_THUMB)
    sheet = cv2.imread(review.strip(sv, vid))
    bar = sheet[(i // STRIP_COLUMNS) * h + h - 4, (i % STRIP_COLUMNS) * w + w - 10]
    assert tuple(int(c) for c in bar) == pytest.approx((150, 60, 130), abs=12)  # purple
    n = sum(1 for v, _ in hard if v == vid)
    assert f"{n} registered on edges" in review.view_header(sv, vid)


def test_the_strip_and_header_show_each_images_light(sv):
    """The condition mix of a view: a badge on night / dim / fog thumbnails (none on day)
    and the counts in the header."""
    from pipeline.conditions import of_members

    vid, members, light = next(
        (v.id, ms, of_members(ms))
        for v in sv.store.views()
        if v.usable
        for ms in [sv.store.view_members(v.id)]
        if "night" in of_members(ms)
    )
    sheet = cv2.imread(review.strip(sv, vid))
    w, h = strip_cell(review.STRIP_THUMB)
    for i, lt in enumerate(light):
        x, y = (i % STRIP_COLUMNS) * w, (i // STRIP_COLUMNS) * h
        badge = tuple(int(c) for c in sheet[y + 4, x + 3])
        if lt == "night":
            assert badge == pytest.approx((90, 30, 20), abs=25)
        elif lt == "day":
            assert badge != pytest.approx((90, 30, 20), abs=25)
    n = light.count("night")
    assert f"{n} night" in review.view_header(sv, vid) and "light: " in review.view_header(sv, vid)


def test_a_missing_image_never_breaks_the_review_page(sv, monkeypatch):
    from pipeline.imageio import ImageError

    vid = review.neighbour(sv, None, 1, "to review")
    monkeypatch.setattr(thumbnails, "thumbnail", lambda *a, **k: None)  # every file unreadable
    sheet = cv2.imread(review.strip(sv, vid))
    assert sheet is not None and sheet.shape[0] > 0  # grey stand-ins keep every member's place

    def gone(*a, **k):
        raise ImageError("cannot read file: No such file or directory")

    monkeypatch.setattr(review, "overlay", gone)
    page = review.view_page(sv, vid, 1, "slider")
    assert "cannot draw this image" in page["figures"] and page["slider"] is None


def test_overview_shows_the_per_condition_funnel_when_truth_is_loaded(sv, views_store):
    """`serve --truth`: the Overview's table, one row per condition, the recall last; none
    without truth."""
    from curator.app import overview

    assert overview.conditions_table(sv).empty
    sv.truth = views_store[1]
    table = overview.conditions_table(sv)
    assert list(table["condition"]) == ["clear", "overcast", "rain", "snow", "fog", "dusk", "night"]
    assert table.columns[-1] == "recall" and "no view" in table.columns
    night = table.set_index("condition").loc["night"]
    assert night["frames"] > 0 and night["recall"] > 0


def test_serve_refuses_a_truth_file_that_is_not_one(tmp_path):
    from curator.cli.commands import load_truth
    from pipeline.config import ConfigError

    bad = tmp_path / "t.json"
    bad.write_text("[1, 2]")
    with pytest.raises(ConfigError, match="not a synthetic archive"):
        load_truth(str(bad))
    with pytest.raises(ConfigError, match="cannot read"):
        load_truth(str(tmp_path / "missing.json"))


def test_a_hostile_deep_link_is_ignored_not_an_error(sv):
    """`?view=` beyond SQLite's 64-bit integers once broke the first load of the app."""
    from curator.app.review import deep_link

    for bad in ("99999999999999999999", "-1", "0", "1e9", "x" * 10_000, ""):
        assert deep_link(sv, {"view": bad}) is None
    first = sv.store.views()[0].id
    link = deep_link(sv, {"view": str(first), "image": "9" * 40, "overlay": "<script>"})
    assert link == {"view": first, "image": 10**6, "overlay": "slider"}  # the page clamps it


def test_the_next_view_is_rendered_ahead_while_this_one_is_looked_at(sv):
    """The key that moves on finds the next view's warped preview, mask and strip on disk; a
    failed guess costs nothing and the thread goes on."""
    from curator.app.prefetch import Prefetcher

    first = review.neighbour(sv, None, 1, "to review")
    nxt = review.neighbour(sv, first, 1, "to review")
    rendered = []

    def render(vid, how):
        rendered.append(vid)
        return review.view_page(sv, vid, 1, how)

    folder = os.path.dirname(sv.workspace.preview_file(nxt, "x"))
    assert not os.listdir(folder)  # nothing of the next view drawn yet
    ahead = Prefetcher(render)
    ahead.ask(lambda: 1 / 0, "slider")  # a guess that raises
    assert ahead.wait_idle()
    ahead.ask(lambda: review.neighbour(sv, first, 1, "to review"), "slider")
    assert ahead.wait_idle() and rendered == [nxt]
    second, ref = sv.store.view_members(nxt)[1].image_id, sv.store.view(nxt).reference_image_id
    drawn = os.listdir(folder)
    for prefix in (f"{second}_warped_", f"{ref}_mask_", "strip-"):
        assert any(f.startswith(prefix) for f in drawn), (prefix, drawn)


def test_the_prefetcher_keeps_only_the_latest_guess():
    """A reviewer who moved on twice while a view was being drawn gets the last one drawn
    next, not the one in between."""
    import threading
    import time

    from curator.app.prefetch import Prefetcher

    started, release, rendered = threading.Event(), threading.Event(), []

    def render(vid, how):
        started.set()
        release.wait(5)
        rendered.append((vid, how))

    ahead = Prefetcher(render)
    ahead.ask(lambda: 1, "slider")
    assert started.wait(5)  # view 1 is being drawn
    ahead.ask(lambda: 2, "slider")
    ahead.ask(lambda: 3, "difference")
    release.set()
    assert ahead.wait_idle() and rendered == [(1, "slider"), (3, "difference")]
    # a handler about to show the view being drawn waits for it instead of drawing it too
    started.clear()
    release.clear()
    ahead.ask(lambda: 4, "slider")
    assert started.wait(5)
    threading.Timer(0.3, release.set).start()
    t0 = time.perf_counter()
    ahead.settle(7)  # another view: no wait
    assert time.perf_counter() - t0 < 0.2
    ahead.settle(4)
    assert time.perf_counter() - t0 >= 0.25 and rendered[-1] == (4, "slider")
