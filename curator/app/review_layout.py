"""The Review screen's layout: the image being judged and the decisions side by side in the
first screen (1280x720 and up), the strip, mask and log below. `views_page` wires it."""

from __future__ import annotations

from types import SimpleNamespace

import gradio as gr

from curator.app import review

SHORTCUTS = [
    ("a", "accept"),
    ("r", "reject with the chosen reason"),
    ("t / e", "train / test"),
    ("u", "undo my last decision"),
    ("j / k", "next / previous view"),
    (". / ,", "next / previous image"),
    ("d", "drop the shown image"),
    ("o", "cycle the overlay"),
    ("?", "this help"),
]


def review_layout() -> SimpleNamespace:
    """The Review screen: the image being judged and the decisions side by side in the
    first screen (1280x720 and up), the strip, mask and log below."""
    c = SimpleNamespace()
    with gr.Row(equal_height=False, elem_id="review-main"):
        with gr.Column(scale=3, min_width=420):
            c.header = gr.Markdown(elem_id="view-header")
            c.slider = gr.ImageSlider(
                show_label=False, type="filepath", format="png", elem_id="slider"
            )
            c.single = gr.Image(
                show_label=False, type="filepath", format="png", visible=False, elem_id="single"
            )
            with gr.Row(elem_id="image-bar"):
                c.prev_img = gr.Button("◀ image (,)", elem_id="btn-prev-img", size="sm")
                c.next_img = gr.Button("image (.) ▶", elem_id="btn-next-img", size="sm")
                c.mode = gr.Radio(
                    list(review.OVERLAYS),
                    value="slider",
                    show_label=False,
                    elem_id="overlay",
                    scale=4,
                )
                c.cycle = gr.Button("overlay (o)", elem_id="btn-cycle", size="sm")
        with gr.Column(scale=1, min_width=300, elem_id="review-side"):
            c.dropped = gr.Markdown(visible=False, elem_id="dropped-note")
            c.restore_view = gr.Button(
                "⟲ Restore view", visible=False, variant="primary", elem_id="btn-restore-view"
            )
            with gr.Row(elem_id="decision-bar") as c.decision_bar:
                c.accept = gr.Button("✔ Accept (a)", variant="primary", elem_id="btn-accept")
                c.reject = gr.Button("✖ Reject (r)", variant="stop", elem_id="btn-reject")
            with gr.Row():
                c.reason = gr.Dropdown(
                    review.view_choices(), value="dynamic", label="Reject reason", elem_id="reason"
                )
                c.note = gr.Textbox(label="Note (for 'other')", elem_id="note")
            with gr.Row():
                c.train = gr.Button("Train (t)", elem_id="btn-train", size="sm")
                c.test = gr.Button("Test (e)", elem_id="btn-test", size="sm")
                c.undo = gr.Button("↶ Undo mine (u)", elem_id="btn-undo", size="sm")
            with gr.Row():
                c.prev_view = gr.Button("◀ view (k)", elem_id="btn-prev-view", size="sm")
                c.next_view = gr.Button("view (j) ▶", elem_id="btn-next-view", size="sm")
            c.advance = gr.Checkbox(True, label="next view after accept / reject")
            c.message = gr.Markdown(elem_id="message")
            c.figures = gr.Markdown(elem_id="figures")
            with gr.Row():
                c.drop = gr.Button("Drop image (d)", elem_id="btn-drop", size="sm")
                c.restore = gr.Button("Restore image", elem_id="btn-restore", size="sm")
            c.reviewer = gr.Textbox(label="Reviewer (kept by this browser)", elem_id="reviewer")
    c.url_state = gr.HTML(visible="hidden", elem_id="view-url")  # app.js mirrors it in the URL
    # one sheet image per view, not a gallery of 50 files nor inlined HTML: both made every
    # key slower (measured); a click on it picks the member under the pointer
    c.strip = gr.Image(
        type="filepath",
        interactive=False,
        show_label=False,
        elem_id="strip",
        buttons=[],
        container=False,
    )
    with gr.Row():
        c.mask = gr.Image(
            label="usable pixels (red: masked; magenta box: burnt-in overlay)",
            type="filepath",
            elem_id="mask",
            height=260,
        )
        with gr.Column():
            c.play = gr.Button("Play time-lapse of the registered images")
            c.lapse = gr.Image(label="time-lapse", type="filepath", visible=False)
    c.place = gr.Image(
        label="same place on another camera (the frames that matched)",
        type="filepath",
        visible=False,
        elem_id="place",
        height=260,
    )
    with gr.Accordion("Keyboard shortcuts and decision log", open=False):
        gr.Markdown("\n".join(f"- **{k}** — {v}" for k, v in SHORTCUTS))
        c.log = gr.Code(label="decisions (newest first)", language="json")
    return c
