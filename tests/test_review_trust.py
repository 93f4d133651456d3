"""Review a person can trust, in a real browser: keys act only on the Review screen and only
on the view that is painted, decisions are bound to the version a reviewer saw, undo is
mine, reviewers are named, and the address bar holds the view (reload, Back, Forward)."""

import re

import pytest

from curator.app import review
from curator.app.services import open_services
from tests.conftest import register_strictly
from tests.test_app import free_port, launch_browser, require_browser


@pytest.fixture
def live(views_copy):
    require_browser()
    from curator.app import serve

    sv = open_services(views_copy)
    demo, url = serve(sv, port=free_port(), block=False)
    yield sv, url
    demo.close()


def _open(page, url, view):
    page.goto(f"{url}?view={view}")
    from playwright.sync_api import expect

    expect(page.locator("#view-header")).to_contain_text(f"View {view} ", timeout=30_000)
    expect(page.locator("#amos-keys")).to_contain_text("keys on")
    page.locator("#view-header").click()  # focus the page, not a field


def test_t_on_the_train_tab_starts_nothing(live):
    from playwright.sync_api import sync_playwright

    sv, url = live
    with sync_playwright() as p:
        page = launch_browser(p).new_page(viewport={"width": 1440, "height": 900})
        page.goto(url)
        page.get_by_role("tab", name="Train").click()
        page.locator("#runs-table").click()  # focus the Train tab, not a field
        for key in "tae":
            page.keyboard.press(key)
        page.wait_for_timeout(1500)
        assert sv.store.jobs() == [] and sv.store.runs() == []
        assert all(not sv.store.decisions(v.id) for v in sv.store.views())


def test_keys_pressed_while_a_view_loads_decide_only_the_view_on_screen(live, monkeypatch):
    import time

    from playwright.sync_api import expect, sync_playwright

    sv, url = live
    decide = review.act

    def slow_act(*args, **kwargs):  # the next view cannot paint before this returns
        time.sleep(0.6)
        return decide(*args, **kwargs)

    # A fast server paints the next view within the 80 ms below (prefetched images), and the
    # second key is then rightly taken: slow the decision down so "still loading" is certain.
    monkeypatch.setattr(review, "act", slow_act)
    first = review.neighbour(sv, None, 1, "to review")
    following = review.neighbour(sv, first, 1, "to review")
    with sync_playwright() as p:
        page = launch_browser(p).new_page(viewport={"width": 1440, "height": 900})
        _open(page, url, first)
        page.keyboard.press("a")
        page.wait_for_timeout(80)
        page.keyboard.press("a")  # the next view is not painted yet: this key must not count
        expect(page.locator("#amos-keys")).to_contain_text("“a” not taken", timeout=1000)
        expect(page.locator("#view-header")).to_contain_text(f"View {following} ")
        page.wait_for_timeout(1500)
    assert sv.store.view(first).status == "accepted"
    assert sv.store.view(following).status == "auto" and not sv.store.decisions(following)


def test_a_stale_tab_is_refused_and_undo_never_undoes_another_reviewer(live):
    from playwright.sync_api import expect, sync_playwright

    sv, url = live
    vid = review.neighbour(sv, None, 1, "to review")
    with sync_playwright() as p:
        browser = launch_browser(p)
        a = browser.new_context(viewport={"width": 1440, "height": 900}).new_page()
        b = browser.new_context(viewport={"width": 1440, "height": 900}).new_page()
        _open(a, url, vid)
        _open(b, url, vid)
        b.locator("#reason input").click()
        b.get_by_role("option", name="sky").click()
        b.locator("#view-header").click()
        b.keyboard.press("r")
        expect(b.locator("#message")).to_contain_text(f"View {vid} rejected")
        a.keyboard.press("a")  # A still shows the view as it was before B's reject
        expect(a.locator("#message")).to_contain_text("the view changed since you opened it")
        expect(a.locator("#message")).to_contain_text("reject sky")
        expect(a.locator("#view-header")).to_contain_text("rejected")  # the fresh state
        a.locator("#view-header").click()
        a.keyboard.press("u")
        expect(a.locator("#message")).to_contain_text("Nothing of yours to undo")
        names = {d.client for d in sv.store.decisions(vid)}
        assert len(names) == 1 and re.fullmatch(r"reviewer-[0-9a-f]{4}", names.pop())
    assert sv.store.view(vid).status == "rejected"  # B's decision stands


def test_the_address_bar_holds_the_view_for_reload_back_and_forward(live):
    from playwright.sync_api import expect, sync_playwright

    sv, url = live
    first = review.neighbour(sv, None, 1, "all")
    second = review.neighbour(sv, first, 1, "to review")
    with sync_playwright() as p:
        page = launch_browser(p).new_page(viewport={"width": 1440, "height": 900})
        page.goto(f"{url}?view={first}&image=2&overlay=difference")
        expect(page.locator("#view-header")).to_contain_text(f"View {first} ", timeout=30_000)
        expect(page.locator("#overlay input[value=difference]")).to_be_checked()
        page.reload()
        expect(page.locator("#view-header")).to_contain_text(f"View {first} ", timeout=30_000)
        page.locator("#overlay input[value=blend]").click()  # a radio: keys still work
        page.keyboard.press("j")
        expect(page.locator("#view-header")).to_contain_text(f"View {second} ")
        expect(page).to_have_url(re.compile(rf"view={second}&"))
        page.go_back()
        expect(page.locator("#view-header")).to_contain_text(f"View {first} ")
        page.go_forward()
        expect(page.locator("#view-header")).to_contain_text(f"View {second} ")


def test_triage_grid_selects_a_range_and_decides_it_in_bulk(live):
    from playwright.sync_api import expect, sync_playwright

    sv, url = live
    ids = [r.id for r in sv.store.view_page("to review", limit=3)]
    with sync_playwright() as p:
        page = launch_browser(p).new_page(viewport={"width": 1440, "height": 900})
        page.goto(url)
        page.get_by_role("tab", name="Views").click()
        tiles = page.locator("#grid .amos-tile")
        expect(tiles.first).to_contain_text("to review")  # a status badge on every tile
        tiles.first.focus()  # keyboard: arrows move between tiles, Enter opens one
        page.keyboard.press("ArrowRight")
        second = tiles.nth(1).get_attribute("data-view")
        page.keyboard.press("Enter")
        expect(page.locator("#view-header")).to_contain_text(f"View {second} ")
        page.get_by_role("tab", name="Views").click()
        tiles.nth(0).locator(".amos-pick input").click()
        tiles.nth(2).locator(".amos-pick input").click(modifiers=["Shift"])
        expect(page.locator("#amos-picked")).to_have_text("3 selected")
        page.locator("#btn-bulk-accept").click()
        expect(page.locator("#bulk-said")).to_contain_text("3 view(s) accepted")
        expect(tiles.first).not_to_have_attribute("data-view", str(ids[0]))  # grid is fresh
    assert all(sv.store.view(v).status == "accepted" for v in ids)


def test_at_1440_1280_and_800_the_image_and_decisions_are_in_the_first_screen(live):
    from playwright.sync_api import expect, sync_playwright

    sv, url = live
    vid = review.neighbour(sv, None, 1, "to review")
    with sync_playwright() as p:
        browser = launch_browser(p)
        for w, h in ((1440, 900), (1280, 720), (800, 900)):  # 800: the decisions stack
            page = browser.new_page(viewport={"width": w, "height": h})
            page.goto(f"{url}?view={vid}")
            expect(page.locator("#view-header")).to_contain_text(f"View {vid} ", timeout=30_000)
            for sel in ("#slider", "#btn-accept", "#btn-reject", "#view-header"):
                box = page.locator(sel).bounding_box()
                assert box and box["y"] >= 0 and box["y"] + min(box["height"], 60) <= h, (
                    w,
                    h,
                    sel,
                    box,
                )
            slider = page.locator("#slider").bounding_box()
            page.locator("#overlay input[value=difference]").click()
            expect(page.locator("#single")).to_be_visible()
            single = page.locator("#single").bounding_box()
            assert abs(single["height"] - slider["height"]) < 4  # no jump between modes


def test_the_embedding_map_opens_an_image_in_its_view(live):
    from playwright.sync_api import expect, sync_playwright

    from curator.stages.registry import run_stage

    sv, url = live
    assert run_stage(sv.store, "embed").n_computed > 0
    cam = next(
        c.id for c in sv.store.cameras("kept") if any(p.view_id for p in sv.store.embedding(c.id))
    )
    point = next(p for p in sv.store.embedding(cam) if p.view_id)
    assert len(sv.store.embedding(cam)) == len(sv.store.descriptors(cam))  # every image
    with sync_playwright() as p:
        page = launch_browser(p).new_page(viewport={"width": 1440, "height": 900})
        page.goto(url)
        page.get_by_role("tab", name="Cameras").click()
        ids = [c.id for c in sv.store.camera_page()]
        page.locator("#camera-grid .thumbnail-item").nth(ids.index(cam)).click()
        dot = page.locator(f'#camera-map .amos-pt[data-image="{point.image_id}"]')
        expect(dot).to_have_count(1, timeout=30_000)
        page.locator("#map-colour input[value=cluster]").click()
        expect(page.locator("#camera-map .amos-legend")).to_contain_text("cluster")
        # points overlap where images look alike: click this one whatever lies on top
        page.locator(f'#camera-map .amos-pt[data-image="{point.image_id}"]').dispatch_event("click")
        expect(page.locator("#view-header")).to_contain_text(f"View {point.view_id} ")
        expect(page.locator("#figures")).to_contain_text(f"{point.image_id} (")


def test_a_dropped_view_offers_restore_and_the_strip_picks_an_image(live):
    from playwright.sync_api import expect, sync_playwright

    from curator.decisions import restorable

    sv, url = live
    register_strictly(sv.store)  # views dropped for a failed member
    dropped = next(v.id for v in sv.store.views(status="dropped") if restorable(sv.store, v))
    with sync_playwright() as p:
        page = launch_browser(p).new_page(viewport={"width": 1440, "height": 900})
        _open(page, url, dropped)
        expect(page.locator("#dropped-note")).to_contain_text("Restore view")
        expect(page.locator("#btn-accept")).to_be_hidden()  # no button that always refuses
        page.locator("#btn-restore-view").click()
        expect(page.locator("#message")).to_contain_text(f"View {dropped} restored")
        expect(page.locator("#btn-accept")).to_be_visible()
        expect(page.locator("#btn-restore-view")).to_be_hidden()
        strip = page.locator("#strip img")
        strip.scroll_into_view_if_needed()
        box = strip.bounding_box()  # one sheet: a click in its third cell opens image 2
        cell_w = box["width"] / min(10, len(sv.store.view_members(dropped)))
        page.mouse.click(box["x"] + 2.5 * cell_w, box["y"] + 10)
        expect(page.locator("#view-url [data-q]")).to_have_attribute(
            "data-q", re.compile(rf"view={dropped}&image=2&")
        )
    assert sv.store.view(dropped).usable


def test_a_reviewer_keeps_their_name_across_reloads_and_tabs_and_links_stay_in_the_tab(live):
    """The name lives in the browser (localStorage): a reload, a second tab and a restart
    keep it, so `u` finds one's own decision after a reload and counts do not splinter; an
    in-app link opens its view in the same tab (a new tab was a full app load)."""
    from playwright.sync_api import expect, sync_playwright

    sv, url = live
    vid = review.neighbour(sv, None, 1, "to review")
    with sync_playwright() as p:
        ctx = launch_browser(p).new_context(viewport={"width": 1440, "height": 900})
        page = ctx.new_page()
        _open(page, url, vid)
        name = page.locator("#reviewer input, #reviewer textarea").first
        expect(name).to_have_value(re.compile(r"reviewer-[0-9a-f]{4}"))
        first_name = name.input_value()
        page.keyboard.press("a")
        expect(page.locator("#message")).to_contain_text(f"View {vid} accepted")
        page.reload()
        _open(page, url, vid)
        expect(name).to_have_value(first_name)
        page.keyboard.press("u")
        expect(page.locator("#message")).to_contain_text(f"Undone: view {vid}")
        other = ctx.new_page()  # a second tab is the same reviewer
        _open(other, url, vid)
        expect(other.locator("#reviewer input, #reviewer textarea").first).to_have_value(first_name)
        name.fill("ana")
        name.press("Tab")
        page.wait_for_timeout(500)
        page.reload()
        _open(page, url, vid)
        expect(name).to_have_value("ana")
        other.close()
        page.get_by_role("tab", name="Overview").click()
        page.get_by_role("link", name="open the first one").click()
        expect(page.locator("#view-header")).to_contain_text("View ", timeout=30_000)
        page.wait_for_timeout(500)
        assert len(ctx.pages) == 1
    assert {d.client for d in sv.store.decisions(vid)} == {first_name}
