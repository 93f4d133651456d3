"""The curator web app: `build_app(services) -> gr.Blocks`, and `serve` to launch it.

Thin: handlers live in `overview.py` / `review.py` and call the store and stage functions;
no SQL and no image algorithm here. Files are served only from the archive, cache and
export folders (`Services.allowed`); thumbnails and previews are pre-made files served
statically, never copied per response.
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

STATIC = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__)))), "static")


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
                runs = gr.Dataframe(label="What ran when, how long, with which settings",
                                    wrap=True, max_height=320)
                outputs = gr.Dataframe(label="Exports and training runs", wrap=True,
                                       max_height=240)
                conditions = gr.Dataframe(
                    label="Per condition against the synthetic truth (serve --truth): frames "
                    "of kept cameras -> registered kept views; recall = registered / frames "
                    "of the kept viewpoint", visible=sv.truth is not None,
                    elem_id="conditions")
                parts = [todo, plot, counts, runs, outputs, conditions]

                def show_overview():
                    return (overview.next_step(sv), overview.funnel_html(sv),
                            overview.counts_markdown(sv), overview.runs_table(sv),
                            overview.outputs_table(sv), overview.conditions_table(sv))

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


def serve(sv: Services, host: str = "127.0.0.1", port: int | None = None,
          auth: tuple[str, str] | None = None, block: bool = True,
          allowed_hosts: list[str] | tuple[str, ...] = ()):
    """Launch the app; returns (app, local url). Binds to 127.0.0.1 unless told otherwise;
    answers only to the bound address, localhost and `allowed_hosts` (`RequestGuard`)."""
    demo = build_app(sv)
    guard = Middleware(RequestGuard, allowed=allowed_names(host, allowed_hosts))
    app, url, _ = demo.launch(server_name=host, server_port=port, auth=auth,
                              allowed_paths=sv.allowed, prevent_thread_lock=not block,
                              css=_read("app.css"), head=f"<script>{_read('app.js')}</script>",
                              footer_links=[], quiet=True, app_kwargs={"middleware": [guard]})
    return demo, url
