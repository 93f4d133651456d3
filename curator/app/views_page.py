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
        view_id, index, decided = gr.State(None), gr.State(1), gr.State([])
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
        header = gr.Markdown(elem_id="view-header")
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
    def show(vid, idx, how):
        if vid is None:
            return ("### Nothing to review with this filter", [], "", gr.update(value=None),
                    gr.update(value=None, visible=False), None, "", idx)
        p = review.view_page(sv, vid, idx, how)
        return (p["header"], p["strip"], p["figures"],
                gr.update(value=p["slider"], visible=p["slider"] is not None),
                gr.update(value=p["image"], visible=p["image"] is not None),
                p["mask"], p["log"], p["index"])

    shown = [header, strip, figures, slider, single, mask, log, index]

    def load(st, sp, od, start_keys):
        """Grid pages are fetched by key: `start_keys` holds the first key of each page seen."""
        page, vids, last_key = review.grid_html(sv, st, sp, od, start_keys[-1])
        more = len(vids) == review.PAGE
        info = f"page {len(start_keys)} · {len(vids)} views" + \
            ("" if vids else " — none with this filter") + ("" if more else " · last page") + \
            " · ○ to review ✔ accepted ✖ rejected · dropped · ρ = worst ECC correlation"
        return page, vids, info, start_keys, last_key if more else None

    grid_out = [grid, ids, page_info, pages, last]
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

    open_btn.click(open_view, [opened], [view_id, index, tabs]).then(
        show, [view_id, index, mode], shown)
    def pick_image(evt: gr.SelectData):
        return evt.index

    strip.select(pick_image, None, index).then(show, [view_id, index, mode], shown)

    def go(vid, step, st):
        return review.neighbour(sv, vid, step, st), 1

    for btn, step in ((next_view, 1), (prev_view, -1)):
        btn.click(lambda v, st, s=step: go(v, s, st), [view_id, status], [view_id, index]) \
            .then(show, [view_id, index, mode], shown)
    for btn, step in ((next_img, 1), (prev_img, -1)):
        btn.click(lambda i, s=step: i + s, [index], [index]).then(show, [view_id, index, mode],
                                                                  shown)
    mode.change(show, [view_id, index, mode], shown)
    cycle.click(lambda m: review.OVERLAYS[(review.OVERLAYS.index(m) + 1) % len(review.OVERLAYS)],
                [mode], [mode])

    def decide(vid, stack, adv, st, action, value=None, note_text=None, idx=None):
        image_id = review.member_figures(sv, vid, idx)[0] if idx is not None and vid else None
        msg = review.act(sv, vid, action, value, note_text, image_id, client="app")
        ok = not msg.startswith("⚠") and vid is not None
        stack = stack + [vid] if ok else stack
        nxt = vid
        if ok and adv and action in ("accept", "reject"):
            nxt = review.neighbour(sv, vid, 1, st)
        return msg, stack, nxt

    dec_out = [message, decided, view_id]
    accept.click(lambda v, s, a, st: decide(v, s, a, st, "accept"),
                 [view_id, decided, advance, status], dec_out).then(
        show, [view_id, index, mode], shown)
    reject.click(lambda v, s, a, st, r, n: decide(v, s, a, st, "reject", r, n),
                 [view_id, decided, advance, status, reason, note], dec_out).then(
        show, [view_id, index, mode], shown)
    for btn, value in ((train, "train"), (test, "test")):
        btn.click(lambda v, s, a, st, val=value: decide(v, s, False, st, "split", val),
                  [view_id, decided, advance, status], dec_out).then(
            show, [view_id, index, mode], shown)
    for btn, action in ((drop, "drop_image"), (restore, "restore_image")):
        btn.click(lambda v, s, st, i, act=action: decide(v, s, False, st, act, idx=i),
                  [view_id, decided, status, index], dec_out).then(
            show, [view_id, index, mode], shown)

    def undo_last(vid, stack):
        target = stack[-1] if stack else vid  # my latest decision, wherever it was
        return review.act(sv, target, "undo", client="app"), stack[:-1], target

    undo_btn.click(undo_last, [view_id, decided], dec_out).then(show, [view_id, index, mode],
                                                                 shown)
    play.click(lambda v: gr.update(value=review.mask_and_timelapse(sv, v, True)[1],
                                   visible=True), [view_id], [lapse])

    def on_load(st, sp, od):
        return (*load(st, sp, od, [None]), review.neighbour(sv, None, 1, st), 1)

    demo.load(on_load, [status, split, order], grid_out + [view_id, index]).then(
        show, [view_id, index, mode], shown)
