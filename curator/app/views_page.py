"""The view-review screens (grid and view page) as Gradio components wired to the handlers
of `curator.app.review`. Keyboard shortcuts live in static/app.js and click these buttons."""

from __future__ import annotations

import html

import gradio as gr

from curator.app import grid as triage
from curator.app import review
from curator.app.prefetch import Prefetcher
from curator.app.review_layout import review_layout
from curator.app.services import Services

FILTERS = ["to review", "accepted", "rejected", "dropped", "all"]
TABS = ("overview", "cameras", "views", "review", "jobs", "train")  # `?tab=` of a link


def build_review(sv: Services, demo: gr.Blocks, tabs: gr.Tabs) -> None:
    """Add the Views (grid) and Review (one view) tabs to the enclosing Blocks."""
    with gr.Tab("Views", id="views") as views_tab:
        # Session state lives inside a tab: a component directly under gr.Tabs makes Gradio 6
        # draw tab buttons twice.
        # view_id: the view asked for; shown: the view (and version) on screen, which is what
        # every decision acts on; seen: the views shown so far (k walks back through them)
        view_id, index, shown, seen = gr.State(None), gr.State(1), gr.State(None), gr.State([])
        who = gr.State("")  # the reviewer's name; app.js keeps it in localStorage
        pages, last, ids = gr.State([None]), gr.State(None), gr.State([])
        with gr.Row():
            status = gr.Dropdown(
                FILTERS, value="to review", label="Show", scale=1, elem_id="filter"
            )
            split = gr.Dropdown(
                ["any", "train", "test", "none"], value="any", label="Split", scale=1
            )
            order = gr.Dropdown(
                ["id", "quality ↑", "quality ↓"], value="id", label="Sort by", scale=1
            )
            prev_page = gr.Button("◀ Previous page", elem_id="btn-prev-page", scale=1)
            next_page = gr.Button("Next page ▶", elem_id="btn-next-page", scale=1)
        page_info = gr.Markdown(elem_id="page-info")
        with gr.Row(elem_id="bulk-bar"):
            gr.HTML(
                '<button class="amos-act" data-act="page">Select page</button> '
                '<button class="amos-act" data-act="clear">Clear</button> '
                '<span id="amos-picked">0 selected</span>',
                scale=2,
            )
            bulk_reason = gr.Dropdown(
                review.view_choices(),
                value="dynamic",
                show_label=False,
                scale=1,
                elem_id="bulk-reason",
            )
            bulk_accept = gr.Button("✔ Accept selected", size="sm", elem_id="btn-bulk-accept")
            bulk_reject = gr.Button("✖ Reject selected", size="sm", elem_id="btn-bulk-reject")
            bulk_train = gr.Button("Train", size="sm", elem_id="btn-bulk-train")
            bulk_test = gr.Button("Test", size="sm", elem_id="btn-bulk-test")
        bulk_said = gr.Markdown(elem_id="bulk-said")
        # app.js keeps the selection here: JSON [[view id, version shown], ...]
        selection = gr.Textbox(visible="hidden", elem_id="grid-selection")
        grid = gr.HTML(elem_id="grid")
        # app.js puts the id of a clicked tile here (one payload per page, no per-image files)
        opened = gr.Textbox(visible="hidden", elem_id="open-view")
        open_btn = gr.Button(visible="hidden", elem_id="btn-open-view")

        def views_page(status: str = "to review", split: str = "any", order: str = "id") -> str:
            """The first grid page as HTML (the same call the grid makes), for HTTP clients."""
            return first_page(status, split, order)[0]

        gr.api(views_page, api_name="views_page", concurrency_limit=None)

    with gr.Tab("Review", id="review"):
        ui = review_layout()
    (
        header,
        reviewer,
        url_state,
        dropped,
        restore_view,
        decision_bar,
        accept,
        reason,
        note,
        reject,
        train,
        test,
        undo_btn,
        prev_view,
        next_view,
        advance,
        message,
        strip,
        prev_img,
        next_img,
        mode,
        cycle,
        drop,
        restore,
        slider,
        single,
        figures,
        mask,
        play,
        lapse,
        log,
        place,
    ) = (
        getattr(ui, k)
        for k in (
            "header",
            "reviewer",
            "url_state",
            "dropped",
            "restore_view",
            "decision_bar",
            "accept",
            "reason",
            "note",
            "reject",
            "train",
            "test",
            "undo",
            "prev_view",
            "next_view",
            "advance",
            "message",
            "strip",
            "prev_img",
            "next_img",
            "mode",
            "cycle",
            "drop",
            "restore",
            "slider",
            "single",
            "figures",
            "mask",
            "play",
            "lapse",
            "log",
            "place",
        )
    )

    # -- handlers ------------------------------------------------------------------------------
    # what the next key will most likely open is rendered while the person looks at this one
    ahead = Prefetcher(lambda vid, how: review.view_page(sv, vid, 1, how))

    def render_next(vid, st, how):
        if vid is not None:
            ahead.ask(lambda: review.neighbour(sv, vid, 1, st), how)

    def show(vid, idx, how, history):
        if vid is None:
            return (
                "### Nothing to review with this filter",
                None,
                "",
                gr.update(value=None),
                gr.update(value=None, visible=False),
                None,
                "",
                idx,
                None,
                history,
                "",
                gr.update(visible=False),
                gr.update(visible=False),
                gr.update(visible=True),
                gr.update(value=None, visible=False),
            )
        ahead.settle(vid)  # being drawn ahead: wait for those files rather than draw them again
        p = review.view_page(sv, vid, idx, how)
        history = history if history[-1:] == [vid] else (history + [vid])[-200:]
        version = review.view_version(sv, vid)
        why_dropped, can_restore = review.dropped_note(sv, vid)
        query = html.escape(f"view={int(vid)}&image={p['index']}&overlay={how}")
        marker = f'<span data-q="{query}" data-v="{version}"></span>'
        return (
            p["header"],
            p["strip"],
            p["figures"],
            gr.update(value=p["slider"], visible=p["slider"] is not None),
            gr.update(value=p["image"], visible=p["image"] is not None),
            p["mask"],
            p["log"],
            p["index"],
            {"view": vid, "version": version},
            history,
            marker,
            gr.update(value=why_dropped, visible=bool(why_dropped)),
            gr.update(visible=can_restore),
            gr.update(visible=not why_dropped),  # nothing to accept on a dropped view
            gr.update(value=p["place"], visible=p["place"] is not None),
        )

    shown_out = [
        header,
        strip,
        figures,
        slider,
        single,
        mask,
        log,
        index,
        shown,
        seen,
        url_state,
        dropped,
        restore_view,
        decision_bar,
        place,
    ]
    show_in = [view_id, index, mode, seen]

    def load(st, sp, od, start_keys):
        """Grid pages are fetched by key: `start_keys` holds the first key of each page seen."""
        page, vids, last_key = triage.grid_html(sv, st, sp, od, start_keys[-1])
        more = len(vids) == triage.PAGE
        info = (
            f"page {len(start_keys)} · {len(vids)} views"
            + ("" if vids else " — none with this filter")
            + ("" if more else " · last page")
            + " · ρ = worst ECC correlation · tick a tile's box to select it (shift: a range), "
            "arrows move, Enter opens, Space selects"
        )
        return page, vids, info, start_keys, last_key if more else None

    grid_out = [grid, ids, page_info, pages, last]
    grid_in = [status, split, order, pages]

    def first_page(st, sp, od):
        return load(st, sp, od, [None])

    for widget in (status, split, order):
        widget.change(first_page, [status, split, order], grid_out)

    next_page.click(
        lambda st, sp, od, p, k: load(st, sp, od, p + [k] if k else p),
        [status, split, order, pages, last],
        grid_out,
    )
    prev_page.click(
        lambda st, sp, od, p: load(st, sp, od, p[:-1] or [None]),
        [status, split, order, pages],
        grid_out,
    )

    def bulk_accept_(sel, name, request: gr.Request):
        return triage.bulk(sv, sel, "accept", client=_client(request, name))

    def bulk_reject_(sel, name, why, request: gr.Request):
        return triage.bulk(sv, sel, "reject", why, client=_client(request, name))

    def bulk_split(value):
        def run(sel, name, request: gr.Request):
            return triage.bulk(sv, sel, "split", value, client=_client(request, name))

        return run

    for event in (
        bulk_accept.click(bulk_accept_, [selection, who], bulk_said),
        bulk_reject.click(bulk_reject_, [selection, who, bulk_reason], bulk_said),
        bulk_train.click(bulk_split("train"), [selection, who], bulk_said),
        bulk_test.click(bulk_split("test"), [selection, who], bulk_said),
    ):
        event.then(load, [status, split, order, pages], grid_out, show_progress="hidden")

    def open_view(text):
        """`view:image:time` from app.js (a grid tile, a loss row, a map point)."""
        vid, image = (text.split(":") + ["", ""])[:2]
        return int(vid), review.member_index(sv, int(vid), image), gr.Tabs(selected="review")

    quiet = {"show_progress": "hidden"}  # never grey out what is on screen while loading
    open_btn.click(open_view, [opened], [view_id, index, tabs]).then(
        show, show_in, shown_out, **quiet
    )

    def pick_image(v, how, history, evt: gr.SelectData):
        """An image clicked in the strip sheet (evt.index: the pixel clicked)."""
        return show(v, review.strip_member(sv, v, evt.index), how, history)

    strip.select(pick_image, [view_id, mode, seen], shown_out, **quiet)
    # Every key is one round trip: the handler decides or moves and returns the new view.
    # Moving clears the message line: it spoke of the view left behind.
    nav_out = [message, view_id] + shown_out

    def forward(v, st, how, history, name, request: gr.Request):
        nxt = review.neighbour(sv, v, 1, st, _client(request, name))
        shown_now = show(nxt, 1, how, history)
        render_next(nxt, st, how)
        return ("", nxt, *shown_now)

    def back(v, st, how, history, name, request: gr.Request):
        """k: the view seen before this one, else the previous one in the filter."""
        if len(history) >= 2:
            return ("", history[-2], *show(history[-2], 1, how, history[:-2]))
        nxt = review.neighbour(sv, v, -1, st, _client(request, name))
        return ("", nxt, *show(nxt, 1, how, history))

    next_view.click(forward, [view_id, status, mode, seen, who], nav_out, **quiet)
    prev_view.click(back, [view_id, status, mode, seen, who], nav_out, **quiet)
    for btn, step in ((next_img, 1), (prev_img, -1)):
        btn.click(
            lambda v, i, how, h, s=step: show(v, i + s, how, h),
            [view_id, index, mode, seen],
            shown_out,
            **quiet,
        )
    mode.change(show, show_in, shown_out, show_progress="hidden")
    cycle.click(
        lambda m: review.OVERLAYS[(review.OVERLAYS.index(m) + 1) % len(review.OVERLAYS)],
        [mode],
        [mode],
    )

    def decide(
        on_screen,
        adv,
        st,
        name,
        idx,
        how,
        history,
        request: gr.Request,
        action,
        value=None,
        note_text=None,
        image_at=None,
    ):
        """A decision on the view on screen, at the version on screen; then what to show."""
        vid = on_screen["view"] if on_screen else None
        image_id = (
            review.member_figures(sv, vid, image_at)[0] if image_at is not None and vid else None
        )
        client = _client(request, name)
        msg = review.act(
            sv,
            vid,
            action,
            value,
            note_text,
            image_id,
            client,
            on_screen["version"] if on_screen else None,
        )
        ok = not msg.startswith("⚠") and vid is not None
        nxt = (
            review.neighbour(sv, vid, 1, st, client)
            if ok and adv and action in ("accept", "reject")
            else vid
        )
        shown_now = show(nxt, idx if nxt == vid else 1, how, history)
        if nxt != vid:
            render_next(nxt, st, how)
            # the line is about the view just decided: say which one the screen shows now
            msg = f"{msg} Now view {nxt}." if nxt is not None else msg
        return (msg, nxt, *shown_now)

    dec_in, dec_out = (
        [shown, advance, status, who, index, mode, seen],
        [message, view_id] + shown_out,
    )

    # The grid is redrawn when it is shown, not after every decision: a page is ~1.7 MB of
    # inlined thumbnails, and redrawing it in a hidden tab slowed every key press 10x.
    views_tab.select(load, grid_in, grid_out, show_progress="hidden")

    def on_accept(on, a, st, w, i, how, h, request: gr.Request):
        return decide(on, a, st, w, i, how, h, request, "accept")

    def on_reject(on, a, st, w, i, how, h, r, n, request: gr.Request):
        return decide(on, a, st, w, i, how, h, request, "reject", r, n)

    accept.click(on_accept, dec_in, dec_out, **quiet)
    reject.click(on_reject, dec_in + [reason, note], dec_out, **quiet)
    for btn, value in ((train, "train"), (test, "test")):

        def on_split(on, a, st, w, i, how, h, request: gr.Request, val=value):
            return decide(on, False, st, w, i, how, h, request, "split", val)

        btn.click(on_split, dec_in, dec_out, **quiet)

    def on_restore_view(on, a, st, w, i, how, h, request: gr.Request):
        return decide(on, False, st, w, i, how, h, request, "restore_view")

    restore_view.click(on_restore_view, dec_in, dec_out, **quiet)
    for btn, action in ((drop, "drop_image"), (restore, "restore_image")):

        def on_image(on, a, st, w, i, how, h, request: gr.Request, act=action):
            return decide(on, False, st, w, i, how, h, request, act, image_at=i)

        btn.click(on_image, dec_in, dec_out, **quiet)

    def undo_mine(vid, name, idx, how, history, request: gr.Request):
        """u: my latest decision still in effect, wherever it was (from the store)."""
        client = _client(request, name)
        target = review.my_last_view(sv, client)
        if target is None:
            return ("Nothing of yours to undo.", vid, *show(vid, idx, how, history))
        msg = review.act(sv, target, "undo", client=client)
        return (msg, target, *show(target, idx if target == vid else 1, how, history))

    undo_btn.click(undo_mine, [view_id, who, index, mode, seen], dec_out, **quiet)
    play.click(
        lambda v: gr.update(value=review.mask_and_timelapse(sv, v, True)[1], visible=True),
        [view_id],
        [lapse],
    )

    def keep_name(name):
        return name.strip()[:40]

    # the name is kept by this browser (app.js: localStorage, shared by its tabs)
    reviewer.change(keep_name, reviewer, who, js="(n) => { keepReviewer(n); return n; }")

    def on_load(st, sp, od, name, request: gr.Request):
        """The first grid page, the reviewer's name, and the view a link asks for
        (`?view=N&image=M&overlay=...`) or the first one to review."""
        query = dict(request.query_params) if request else {}
        link = review.deep_link(sv, query)
        name = name or review.new_reviewer_name()
        vid = link["view"] if link else review.neighbour(sv, None, 1, st, _client(request, name))
        tab = "review" if link else query.get("tab") if query.get("tab") in TABS else None
        render_next(vid, st, "slider")
        return (
            *load(st, sp, od, [None]),
            vid,
            link["image"] if link else 1,
            link["overlay"] if link else "slider",
            name,
            name,
            gr.Tabs(selected=tab) if tab else gr.skip(),
        )

    demo.load(
        on_load,
        [status, split, order, reviewer],  # a textbox: the browser sends it (a State it would not)
        grid_out + [view_id, index, mode, who, reviewer, tabs],
        # the name this browser keeps (app.js) replaces the empty one before the server sees it
        js="(st, sp, od, name) => [st, sp, od, storedReviewer()]",
    ).then(show, show_in, shown_out)


def _client(request: gr.Request | None, name: str) -> str:
    """Who decides: the logged-in user (`serve --auth`), else the name this browser keeps."""
    user = getattr(request, "username", None) if request else None
    return user or (name or "").strip() or "anonymous"
