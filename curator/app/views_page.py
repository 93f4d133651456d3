"""The view-review screens (grid and view page) as Gradio components wired to the handlers
of `curator.app.review`. Keyboard shortcuts live in static/app.js and click these buttons."""
from __future__ import annotations

import gradio as gr

from curator.app import review
from curator.app.services import Services

FILTERS = ["to review", "accepted", "rejected", "dropped", "all"]
SHORTCUTS = [("a", "accept"), ("r", "reject with the chosen reason"), ("t / e", "train / test"),
             ("u", "undo my last decision"), ("j / k", "next / previous view"),
             (". / ,", "next / previous image"), ("d", "drop the shown image"),
             ("o", "cycle the overlay"), ("?", "this help")]


def build_review(sv: Services, demo: gr.Blocks, tabs: gr.Tabs) -> None:
    """Add the Views (grid) and Review (one view) tabs to the enclosing Blocks."""
    with gr.Tab("Views", id="views"):
        # Session state lives inside a tab: a component directly under gr.Tabs makes Gradio 6
        # draw tab buttons twice.
        # view_id: the view asked for; shown: the view (and version) on screen, which is what
        # every decision acts on; seen: the views shown so far (k walks back through them)
        view_id, index, shown, seen = gr.State(None), gr.State(1), gr.State(None), gr.State([])
        who = gr.BrowserState("", storage_key="amos-reviewer")
        pages, last, ids = gr.State([None]), gr.State(None), gr.State([])
        with gr.Row():
            status = gr.Dropdown(FILTERS, value="to review", label="Show", scale=1,
                                 elem_id="filter")
            split = gr.Dropdown(["any", "train", "test", "none"], value="any", label="Split",
                                scale=1)
            order = gr.Dropdown(["id", "quality"], value="id", label="Sort by", scale=1)
            prev_page = gr.Button("◀ Previous page", elem_id="btn-prev-page", scale=1)
            next_page = gr.Button("Next page ▶", elem_id="btn-next-page", scale=1)
        page_info = gr.Markdown(elem_id="page-info")
        grid = gr.HTML(elem_id="grid")
        # app.js puts the id of a clicked tile here (one payload per page, no per-image files)
        opened = gr.Textbox(visible="hidden", elem_id="open-view")
        open_btn = gr.Button(visible="hidden", elem_id="btn-open-view")

        def views_page(status: str = "to review", split: str = "any", order: str = "id") -> str:
            """The first grid page as HTML (the same call the grid makes), for HTTP clients."""
            return first_page(status, split, order)[0]

        gr.api(views_page, api_name="views_page", concurrency_limit=None)

    with gr.Tab("Review", id="review"):
        with gr.Row():
            header = gr.Markdown(elem_id="view-header")
            reviewer = gr.Textbox(label="Reviewer (kept by this browser)", scale=0,
                                  min_width=180, elem_id="reviewer")
        url_state = gr.HTML(visible="hidden", elem_id="view-url")  # app.js mirrors it in the URL
        with gr.Row(elem_id="decision-bar"):
            accept = gr.Button("✔ Accept (a)", variant="primary", elem_id="btn-accept")
            reason = gr.Dropdown(review.view_choices(), value="dynamic", label="Reason",
                                 elem_id="reason", scale=1)
            note = gr.Textbox(label="Note (for 'other')", elem_id="note", scale=2)
            reject = gr.Button("✖ Reject (r)", variant="stop", elem_id="btn-reject")
            train = gr.Button("Train (t)", elem_id="btn-train")
            test = gr.Button("Test (e)", elem_id="btn-test")
            undo_btn = gr.Button("↶ Undo (u)", elem_id="btn-undo")
        with gr.Row():
            prev_view = gr.Button("◀ Previous view (k)", elem_id="btn-prev-view")
            next_view = gr.Button("Next view (j) ▶", elem_id="btn-next-view")
            advance = gr.Checkbox(True, label="Go to the next view after accept/reject")
        message = gr.Markdown(elem_id="message")
        strip = gr.Gallery(columns=10, height=190, allow_preview=False, object_fit="cover",
                           show_label=False, elem_id="strip")
        with gr.Row():
            prev_img = gr.Button("◀ Previous image (,)", elem_id="btn-prev-img")
            next_img = gr.Button("Next image (.) ▶", elem_id="btn-next-img")
            mode = gr.Radio(list(review.OVERLAYS), value="slider", label="Overlay",
                            elem_id="overlay", scale=3)
            cycle = gr.Button("Cycle overlay (o)", elem_id="btn-cycle")
            drop = gr.Button("Drop image (d)", elem_id="btn-drop")
            restore = gr.Button("Restore image", elem_id="btn-restore")
        with gr.Row():
            with gr.Column(scale=3):
                slider = gr.ImageSlider(label="reference ↔ registered image", type="filepath",
                                        format="png", elem_id="slider")
                single = gr.Image(label="overlay", type="filepath", format="png",
                                  visible=False, elem_id="single")
            with gr.Column(scale=1):
                figures = gr.Markdown(elem_id="figures")
                mask = gr.Image(label="usable pixels (red: masked)", type="filepath",
                                elem_id="mask")
                play = gr.Button("Play time-lapse of the registered images")
                lapse = gr.Image(label="time-lapse", type="filepath", visible=False)
        with gr.Accordion("Keyboard shortcuts and decision log", open=False):
            gr.Markdown("\n".join(f"- **{k}** — {v}" for k, v in SHORTCUTS))
            log = gr.Code(label="decisions (newest first)", language="json")

    # -- handlers ------------------------------------------------------------------------------
    def show(vid, idx, how, history):
        if vid is None:
            return ("### Nothing to review with this filter", [], "", gr.update(value=None),
                    gr.update(value=None, visible=False), None, "", idx, None, history, "")
        p = review.view_page(sv, vid, idx, how)
        history = history if history[-1:] == [vid] else (history + [vid])[-200:]
        version = review.view_version(sv, vid)
        marker = (f'<span data-q="view={vid}&image={p["index"]}&overlay={how}" '
                  f'data-v="{version}"></span>')
        return (p["header"], p["strip"], p["figures"],
                gr.update(value=p["slider"], visible=p["slider"] is not None),
                gr.update(value=p["image"], visible=p["image"] is not None),
                p["mask"], p["log"], p["index"], {"view": vid, "version": version}, history,
                marker)

    shown_out = [header, strip, figures, slider, single, mask, log, index, shown, seen, url_state]
    show_in = [view_id, index, mode, seen]

    def load(st, sp, od, start_keys):
        """Grid pages are fetched by key: `start_keys` holds the first key of each page seen."""
        page, vids, last_key = review.grid_html(sv, st, sp, od, start_keys[-1])
        more = len(vids) == review.PAGE
        info = f"page {len(start_keys)} · {len(vids)} views" + \
            ("" if vids else " — none with this filter") + ("" if more else " · last page") + \
            " · ○ to review ✔ accepted ✖ rejected · dropped · ρ = worst ECC correlation"
        return page, vids, info, start_keys, last_key if more else None

    grid_out = [grid, ids, page_info, pages, last]
    grid_in = [status, split, order, pages]

    def first_page(st, sp, od):
        return load(st, sp, od, [None])

    for widget in (status, split, order):
        widget.change(first_page, [status, split, order], grid_out)

    next_page.click(lambda st, sp, od, p, k: load(st, sp, od, p + [k] if k else p),
                    [status, split, order, pages, last], grid_out)
    prev_page.click(lambda st, sp, od, p: load(st, sp, od, p[:-1] or [None]),
                    [status, split, order, pages], grid_out)

    def open_view(text):
        return int(text.split(":")[0]), 1, gr.Tabs(selected="review")

    open_btn.click(open_view, [opened], [view_id, index, tabs]).then(show, show_in, shown_out)

    def pick_image(evt: gr.SelectData):
        return evt.index

    strip.select(pick_image, None, index).then(show, show_in, shown_out)
    next_view.click(lambda v, st: (review.neighbour(sv, v, 1, st), 1), [view_id, status],
                    [view_id, index]).then(show, show_in, shown_out)

    def back(v, st, history):
        """k: the view seen before this one, else the previous one in the filter."""
        if len(history) >= 2:
            return history[-2], 1, history[:-2]
        return review.neighbour(sv, v, -1, st), 1, history

    prev_view.click(back, [view_id, status, seen], [view_id, index, seen]).then(
        show, show_in, shown_out)
    for btn, step in ((next_img, 1), (prev_img, -1)):
        btn.click(lambda i, s=step: i + s, [index], [index]).then(show, show_in, shown_out)
    mode.change(show, show_in, shown_out)
    cycle.click(lambda m: review.OVERLAYS[(review.OVERLAYS.index(m) + 1) % len(review.OVERLAYS)],
                [mode], [mode])

    def decide(on_screen, adv, st, name, request: gr.Request, action, value=None,
               note_text=None, idx=None):
        """A decision on the view on screen, at the version on screen."""
        vid = on_screen["view"] if on_screen else None
        image_id = review.member_figures(sv, vid, idx)[0] if idx is not None and vid else None
        msg = review.act(sv, vid, action, value, note_text, image_id, _client(request, name),
                         on_screen["version"] if on_screen else None)
        ok = not msg.startswith("⚠") and vid is not None
        nxt = review.neighbour(sv, vid, 1, st) if ok and adv and action in (
            "accept", "reject") else vid
        return msg, nxt

    dec_in, dec_out = [shown, advance, status, who], [message, view_id]

    def then_show(event):
        event.then(show, show_in, shown_out).then(load, grid_in, grid_out)

    def on_accept(on, a, st, w, request: gr.Request):
        return decide(on, a, st, w, request, "accept")

    def on_reject(on, a, st, w, r, n, request: gr.Request):
        return decide(on, a, st, w, request, "reject", r, n)

    then_show(accept.click(on_accept, dec_in, dec_out))
    then_show(reject.click(on_reject, dec_in + [reason, note], dec_out))
    for btn, value in ((train, "train"), (test, "test")):
        def on_split(on, a, st, w, request: gr.Request, val=value):
            return decide(on, False, st, w, request, "split", val)
        then_show(btn.click(on_split, dec_in, dec_out))
    for btn, action in ((drop, "drop_image"), (restore, "restore_image")):
        def on_image(on, a, st, w, i, request: gr.Request, act=action):
            return decide(on, False, st, w, request, act, idx=i)
        then_show(btn.click(on_image, dec_in + [index], dec_out))

    def undo_mine(vid, name, request: gr.Request):
        """u: my latest decision still in effect, wherever it was (from the store)."""
        client = _client(request, name)
        target = review.my_last_view(sv, client)
        if target is None:
            return "Nothing of yours to undo.", vid
        return review.act(sv, target, "undo", client=client), target

    then_show(undo_btn.click(undo_mine, [view_id, who], dec_out))
    play.click(lambda v: gr.update(value=review.mask_and_timelapse(sv, v, True)[1],
                                   visible=True), [view_id], [lapse])

    def keep_name(name):
        return name.strip()[:40]

    reviewer.change(keep_name, reviewer, who)

    def on_load(st, sp, od, name, request: gr.Request):
        """The first grid page, the reviewer's name, and the view a link asks for
        (`?view=N&image=M&overlay=...`) or the first one to review."""
        link = review.deep_link(sv, dict(request.query_params) if request else {})
        vid = link["view"] if link else review.neighbour(sv, None, 1, st)
        name = name or review.new_reviewer_name()
        return (*load(st, sp, od, [None]), vid, link["image"] if link else 1,
                link["overlay"] if link else "slider", name, name,
                gr.Tabs(selected="review") if link else gr.skip())

    demo.load(on_load, [status, split, order, who],
              grid_out + [view_id, index, mode, who, reviewer, tabs]).then(
        show, show_in, shown_out)


def _client(request: gr.Request | None, name: str) -> str:
    """Who decides: the logged-in user (`serve --auth`), else the name this browser keeps."""
    user = getattr(request, "username", None) if request else None
    return user or (name or "").strip() or "anonymous"
