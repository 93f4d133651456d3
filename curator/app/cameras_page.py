"""The cameras screen as Gradio components wired to `curator.app.cameras`."""

from __future__ import annotations

import gradio as gr

from curator.app import cameras, maps
from curator.app.services import Services


def build_cameras(sv: Services, demo: gr.Blocks) -> None:
    """Add the Cameras tab: thresholds tried live, the grid, one camera's samples."""
    with gr.Tab("Cameras", id="cameras"):
        ids = gr.State([])
        th = cameras.current_thresholds(sv)
        with gr.Row():
            sliders = {}
            for info in cameras.slider_settings():
                lo, hi, step = info.slider
                sliders[info.path] = gr.Slider(
                    lo, hi, getattr(th, info.path), step=step, label=info.about
                )
        with gr.Row():
            plots = [gr.Image(show_label=False, height=200, format="png") for _ in cameras.STATS]
        with gr.Row():
            effect = gr.Markdown(elem_id="threshold-effect")
            apply = gr.Button("Apply these thresholds", variant="primary", elem_id="btn-apply")
        applied = gr.Markdown()
        grid = gr.Gallery(
            columns=8,
            height=420,
            allow_preview=False,
            object_fit="cover",
            show_label=False,
            elem_id="camera-grid",
        )
        detail = gr.Markdown(elem_id="camera-detail")
        samples = gr.Gallery(
            columns=5,
            height=460,
            allow_preview=True,
            object_fit="contain",
            label="sampled images and why each passed or failed",
        )
        with gr.Row():
            gr.Markdown("**Map of the camera's images** by their global descriptor")
            colour = gr.Radio(
                list(maps.COLOUR_BY), value="view", label="colour by", elem_id="map-colour"
            )
        cam_map = gr.HTML(elem_id="camera-map")
        chosen = gr.State(None)

    names = list(sliders)

    def try_them(*values):
        try:
            imgs, text = cameras.try_thresholds(sv, dict(zip(names, values)))
        except ValueError as exc:  # e.g. min_passed above the stored sample size
            return (*[gr.update()] * len(plots), f"⚠ {exc}")
        return (*imgs, text)

    for s in sliders.values():  # dragging, typing a number and arrow keys all count
        s.input(try_them, list(sliders.values()), plots + [effect], trigger_mode="always_last")

    def load_grid():
        items, cams, _ = cameras.camera_grid(sv)
        return items, cams

    def do_apply(*values):
        said = cameras.apply_thresholds(sv, dict(zip(names, values)))
        return said, *try_them(*values), *load_grid()  # the effect line says "now" anew

    apply.click(do_apply, list(sliders.values()), [applied, *plots, effect, grid, ids])

    def open_camera(cams, by, evt: gr.SelectData):
        cam = cams[evt.index]
        return (*cameras.camera_detail(sv, cam), maps.camera_map(sv, cam, by), cam)

    grid.select(open_camera, [ids, colour], [detail, samples, cam_map, chosen])
    colour.change(
        lambda cam, by: maps.camera_map(sv, cam, by) if cam else "", [chosen, colour], cam_map
    )

    def on_load():
        """The thresholds in effect now (an Apply since the server started included), their
        histograms and effect, and the grid."""
        th = cameras.current_thresholds(sv)
        values = [getattr(th, n) for n in names]
        return (*values, *try_them(*values), *load_grid())

    demo.load(on_load, None, [*sliders.values(), *plots, effect, grid, ids])
