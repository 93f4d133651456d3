"""The curator web app: `build_app(services) -> gr.Blocks`, and `serve` to launch it.

Thin: handlers live in `overview.py` / `review.py` and call the store and stage functions;
no SQL and no image algorithm here. Files are served only from the archive, cache and
export folders (`Services.allowed`); thumbnails and previews are pre-made files served
statically, never copied per response.

Modules:
- `cameras`: Handlers of the cameras screen: the camera grid, the filter statistics with
  thresholds that can be tried live (re-thresholding stored numbers, never pixels).
- `cameras_page`: The cameras screen as Gradio components wired to `curator.app.cameras`.
- `grid`: Handlers of the Views grid (triage): one page of views as one HTML payload with status
  badges, reasons and selection boxes.
- `guard`: A small ASGI guard in front of the app: what a page on another site must not be able
  to do.
- `jobs`: Handlers of the Jobs and Train pages: queue jobs from config forms, list jobs and
  runs, a run's curves, evaluations, heatmaps and model file.
- `jobs_page`: The Jobs and Train tabs as Gradio components wired to `curator.app.jobs`.
- `matching`: Handlers of the Train tab's image-matching section: a run's matching results as
  a table per source and group, and MMA against the threshold.
- `maps`: The embedding map of a camera (the `embed` stage's 2-D projection of every image's
  global descriptor) drawn as one SVG: a point per image.
- `overview`: Handlers of the overview screen: what to do next, the pipeline funnel with its
  numbers, counts per status and per reviewer.
- `prefetch`: Rendering ahead: while a reviewer looks at a view, one background thread renders
  what the next one will show, so the key that moves on finds it on disk.
- `review`: Handlers of the view-review screens: plain functions of `Services` and widget
  values, testable without a browser.
- `review_layout`: The Review screen's layout: the image being judged and the decisions side by
  side in the first screen (1280x720 and up), the strip, mask and log below.
- `services`: What the app's handlers need: the store, its workspace, the allowed folders, and
  the folders it may serve files from (fixed when the server starts).
- `study`: Handlers of the Train tab's "which views to train on" section: a `subsets` job
  from the training form, and the newest study's plot and table.
- `text`: Text that comes from files and people (camera folder names, reasons, notes, reviewer
  names), made safe to show: markup in it is displayed as written.
- `views_page`: The view-review screens (grid and view page) as Gradio components wired to the
  handlers of `curator.app.review`.
"""

from __future__ import annotations

import os

import gradio as gr
from starlette.middleware import Middleware

from curator.app import overview
from curator.app.cameras_page import build_cameras
from curator.app.guard import RequestGuard, allowed_names
from curator.app.jobs_page import build_jobs, build_train
from curator.app.services import Services
from curator.app.views_page import build_review

STATIC = os.path.join(
    os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "static"
)


def build_app(sv: Services) -> gr.Blocks:
    """The whole app for one store."""
    gr.set_static_paths(sv.allowed)
    with gr.Blocks(title="AMOS Curator") as demo:
        gr.Markdown("## AMOS Curator", elem_id="title")
        with gr.Tabs() as tabs:
            with gr.Tab("Overview", id="overview") as overview_tab:
                todo = gr.Markdown(elem_id="next-step")
                with gr.Row():
                    with gr.Column(scale=2):
                        plot = gr.HTML(label="Pipeline funnel", elem_id="funnel")
                    with gr.Column(scale=1):
                        counts = gr.Markdown(elem_id="counts")
                        refresh = gr.Button("Refresh", size="sm")
                runs = gr.Dataframe(
                    label="What ran when, how long, with which settings", wrap=True, max_height=320
                )
                outputs = gr.Dataframe(label="Exports and training runs", wrap=True, max_height=240)
                conditions = gr.Dataframe(
                    label="Per condition against the synthetic truth (serve --truth): frames "
                    "of kept cameras -> registered kept views; recall = registered / frames "
                    "of the kept viewpoint",
                    visible=sv.truth is not None,
                    elem_id="conditions",
                )
                parts = [todo, plot, counts, runs, outputs, conditions]

                def show_overview():
                    return (
                        overview.next_step(sv),
                        overview.funnel_html(sv),
                        overview.counts_markdown(sv),
                        overview.runs_table(sv),
                        overview.outputs_table(sv),
                        overview.conditions_table(sv),
                    )

                refresh.click(show_overview, None, parts)
                overview_tab.select(show_overview, None, parts)  # fresh whenever it is shown
                demo.load(show_overview, None, parts)
            build_cameras(sv, demo)
            build_review(sv, demo, tabs)
            build_jobs(sv, demo)
            build_train(sv, demo)
    return demo


def _read(name: str) -> str:
    with open(os.path.join(STATIC, name)) as f:
        return f.read()


def serve(
    sv: Services,
    host: str = "127.0.0.1",
    port: int | None = None,
    auth: tuple[str, str] | None = None,
    block: bool = True,
    allowed_hosts: list[str] | tuple[str, ...] = (),
):
    """Launch the app; returns (app, local url). Binds to 127.0.0.1 unless told otherwise;
    answers only to the bound address, localhost and `allowed_hosts` (`RequestGuard`)."""
    demo = build_app(sv)
    guard = Middleware(RequestGuard, allowed=allowed_names(host, allowed_hosts))
    app, url, _ = demo.launch(
        server_name=host,
        server_port=port,
        auth=auth,
        allowed_paths=sv.allowed,
        prevent_thread_lock=not block,
        css=_read("app.css"),
        head=f"<script>{_read('app.js')}</script>",
        footer_links=[],
        quiet=True,
        app_kwargs={"middleware": [guard]},
    )
    return demo, url
