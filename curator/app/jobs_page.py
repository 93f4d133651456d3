"""The Jobs and Train tabs as Gradio components wired to `curator.app.jobs`."""

from __future__ import annotations

import gradio as gr

from curator.app import jobs, study
from curator.app import matching as matching_view
from curator.app.services import Services
from trainer.config import TrainConfig, presets
from trainer.subsets import RULES

POLL_S = 1.0  # gr.Timer period of the live tables and curves


def build_jobs(sv: Services, demo: gr.Blocks) -> None:
    """Add the Jobs tab: any stage as a job from its config, the live queue, cancel."""
    with gr.Tab("Jobs", id="jobs"):
        with gr.Row():
            kind = gr.Dropdown(
                list(jobs.STAGE_KINDS),
                value=jobs.STAGE_KINDS[0],
                label="Stage",
                scale=1,
                elem_id="job-kind",
            )
            start = gr.Button("Start job", variant="primary", scale=1, elem_id="btn-start-job")
        said = gr.Markdown(elem_id="job-said")
        with gr.Row():
            config = gr.Code(
                language="json",
                label="Settings (the stage's config; edit)",
                elem_id="job-config",
                max_lines=14,
            )
            inputs = gr.Code(language="json", label="Inputs", elem_id="job-inputs")
        clusters = gr.Markdown(elem_id="jobs-dashboards")
        table = gr.Dataframe(
            label="Jobs (live; select a row to cancel it)",
            interactive=False,
            elem_id="jobs-table",
            max_height=420,
        )
        with gr.Row():
            job_id = gr.Number(label="Job id", precision=0, scale=1, elem_id="cancel-id")
            cancel = gr.Button("Cancel job", scale=1, elem_id="btn-cancel-job")
        with gr.Accordion("What each setting means", open=False):
            about = gr.Markdown()
        timer = gr.Timer(POLL_S)

    def pick(evt: gr.SelectData):
        return evt.row_value[0] if evt.row_value else gr.skip()

    table.select(pick, None, job_id)
    kind.change(lambda k: jobs.stage_form(sv, k), kind, [config, inputs, about])
    start.click(lambda k, c, i: jobs.start_job(sv, k, c, i), [kind, config, inputs], said).then(
        lambda: jobs.jobs_table(sv), None, table
    )
    cancel.click(lambda j: jobs.cancel(sv, j), job_id, said)
    timer.tick(lambda: (jobs.jobs_table(sv), jobs.dashboards(sv)), None, [table, clusters])
    demo.load(
        lambda k: (*jobs.stage_form(sv, k), jobs.jobs_table(sv)),
        kind,
        [config, inputs, about, table],
    )


def build_train(sv: Services, demo: gr.Blocks) -> None:
    """Add the Train tab: start a training job, compare runs, watch one, its heatmaps."""
    names, choices = list(presets()), jobs.train_choices()
    first = "demo-cpu" if "demo-cpu" in names else names[0]
    shown_preset = jobs.preset_values(first)
    with gr.Tab("Train", id="train"):
        run_id, shown = gr.State(None), gr.State(None)  # the run shown, and its state
        with gr.Row():
            exports = gr.Dropdown(
                [],
                multiselect=True,
                label="Training data (exports)",
                scale=3,
                elem_id="train-exports",
            )
            combine = gr.Dropdown(
                choices["combine"],
                value=shown_preset["combine"],
                label="Combine several",
                scale=1,
                elem_id="train-combine",
            )
            preset = gr.Dropdown(
                names, value=first, label="Schedule preset", scale=1, elem_id="train-preset"
            )
        with gr.Row():
            model = gr.Dropdown(
                choices["model"], value=shown_preset["model"], label="Model", elem_id="train-model"
            )
            sampler = gr.Dropdown(
                choices["sampler"],
                value=shown_preset["sampler"],
                label="Sampler",
                elem_id="train-sampler",
            )
            positives = gr.Number(
                shown_preset["positives"],
                precision=0,
                label="Positives per set (>2: generalised loss)",
                minimum=TrainConfig.__dataclass_fields__["positives"].metadata["lo"],
            )
            start = gr.Button("Start training", variant="primary", elem_id="btn-start-training")
        with gr.Accordion(
            "Training config (from the preset and the choices above; edit)", open=False
        ):
            config = gr.Code(language="json", elem_id="train-config")
        said = gr.Markdown(elem_id="train-said")
        runs = gr.Dataframe(
            label="Runs compared (settings that differ, loss, the last epoch's test mAP: on "
            "the first eval_max_sets sets per test view when that is set, so it can differ "
            "from `python -m trainer evaluate` on the full file; SIFT on the same patches)",
            interactive=False,
            elem_id="runs-table",
            max_height=300,
        )
        with gr.Row():
            pick = gr.Dropdown([], label="Run", scale=3, elem_id="run-pick")
            cancel = gr.Button("Cancel run", scale=1, elem_id="btn-cancel-run")
        status = gr.Markdown(elem_id="run-status")
        with gr.Row():
            loss_plot = gr.LinePlot(
                x="step", y="value", title="Training loss", height=260, elem_id="loss-plot"
            )
            lr_plot = gr.LinePlot(x="step", y="value", title="Learning rate", height=260)
        with gr.Row():
            evals = gr.Dataframe(label="Evaluations", interactive=False, max_height=260)
            log = gr.Textbox(label="train.log (tail)", lines=10, max_lines=10)
        with gr.Row():
            matching = gr.Dataframe(
                label="Image matching of the finished model (config `matching`): the model "
                "beside SIFT and RootSIFT at the same keypoints; MMA with the matches it "
                "counts, corner-error AUC (docs/matching.md)",
                interactive=False,
                max_height=300,
                elem_id="matching-table",
            )
            mma_plot = gr.LinePlot(
                x="threshold (px)",
                y="MMA %",
                color="descriptor",
                title="Mean matching accuracy against the threshold",
                height=280,
                elem_id="mma-plot",
            )
        model_file = gr.File(label="Model (state dict)", interactive=False)
        scale = gr.Markdown(jobs.heatmap_scale(sv, None))
        with gr.Row():
            with gr.Column(scale=1):
                view_list = gr.HTML(elem_id="loss-views")
            with gr.Column(scale=2):
                view = gr.Dropdown([], label="View", elem_id="heatmap-view")
                heat = gr.Image(label="Loss heatmap", format="png", elem_id="heatmap")
        with gr.Accordion(
            "Which views to train on? A study: the config above trained on nested subsets "
            "of the first chosen export's views (each alone), every seed, scored on image "
            "matching",
            open=False,
        ):
            with gr.Row():
                sizes = gr.Textbox("4,8", label="Views per subset", scale=1)
                rules = gr.CheckboxGroup(
                    list(RULES), value=["diverse", "random", "all"], label="Subsets", scale=2
                )
                seeds = gr.Textbox("0,1", label="Seeds", scale=1)
                study_go = gr.Button("Start study", scale=1, elem_id="btn-start-study")
            study_said = gr.Markdown(elem_id="study-said")
            study_plot = gr.Image(
                label="MMA@3 px against the views trained on (bars: the seeds' range)",
                show_label=False,  # the label would cover the plot's own title
                interactive=False,
                elem_id="study-plot",
            )
            study_table = gr.Dataframe(interactive=False, elem_id="study-table", max_height=300)
            study_seen = gr.State("")
        timer = gr.Timer(POLL_S)

    form = [preset, exports, combine, model, sampler, positives]
    widgets = [combine, model, sampler, positives]  # in jobs.TRAIN_CHOICES order

    def compose(p, e, c, m, s, n):
        try:
            return jobs.compose_train(p, e, combine=c, model=m, sampler=s, positives=n), ""
        except ValueError as exc:
            return gr.skip(), f"**Config not valid:** {exc}"

    def choose_preset(p, e):
        """A new preset shows its own values in the widgets, and its config."""
        values = jobs.preset_values(p)
        return (
            *[values[k] for k in jobs.TRAIN_CHOICES],
            *compose(p, e, *[values[k] for k in jobs.TRAIN_CHOICES]),
        )

    preset.change(choose_preset, [preset, exports], [*widgets, config, said])
    for c in [exports, *widgets]:
        c.change(compose, form, [config, said])

    def refresh_runs(current):
        choices = jobs.run_choices(sv)
        value = (
            current if current in [v for _, v in choices] else (choices[0][1] if choices else None)
        )
        return jobs.runs_table(sv), gr.Dropdown(choices=choices, value=value), value

    def show_run(rid):
        line, table, text, path = jobs.run_detail(sv, rid)
        loss, lr = jobs.curves(sv, rid)
        names_, html = jobs.heatmap_views(sv, rid)
        return (
            line,
            table,
            text,
            path,
            loss,
            lr,
            html,
            gr.Dropdown(choices=names_, value=names_[0] if names_ else None),
            jobs.heatmap_scale(sv, rid),
            matching_view.matching_table(sv, rid),
            matching_view.mma_curves(sv, rid),
        )

    detail = [
        *(status, evals, log, model_file, loss_plot, lr_plot),
        *(view_list, view, scale, matching, mma_plot),
    ]

    def started(text):
        return jobs.start_training(sv, text)

    start.click(started, config, said).then(refresh_runs, run_id, [runs, pick, run_id])
    pick.change(lambda r: r, pick, run_id).then(show_run, run_id, detail)
    view.change(lambda r, v: jobs.heatmap_image(sv, r, v), [run_id, view], heat)
    cancel.click(lambda r: jobs.cancel_run(sv, r), run_id, said)

    def tick(rid, last):
        """Live refresh: the runs table and the shown run's curves; the newest run is shown
        once it appears; a change of state (e.g. done) refreshes the whole detail."""
        pick_out = gr.skip()
        if rid is None:
            choices = jobs.run_choices(sv)
            if not choices:
                return (jobs.runs_table(sv), gr.skip(), None, None, *[gr.skip()] * len(detail))
            rid = choices[0][1]
            pick_out = gr.Dropdown(choices=choices, value=rid)
        state = jobs.run_state(sv, rid)
        if state != last:
            return (jobs.runs_table(sv), pick_out, rid, state, *show_run(rid))
        line, table, text, _ = jobs.run_detail(sv, rid)
        loss, lr = jobs.curves(sv, rid)
        return (
            jobs.runs_table(sv),
            pick_out,
            rid,
            state,
            line,
            table,
            text,
            gr.skip(),
            loss,
            lr,
            *[gr.skip()] * 5,  # heatmaps and matching change only with the state
        )

    timer.tick(tick, [run_id, shown], [runs, pick, run_id, shown, *detail])

    def study_tick(seen):
        """The study's line every tick (which run trains); its plot and table only when a
        subset or the job's state changed."""
        stamp = study.study_stamp(sv)
        line, image, table = study.study_view(sv)
        if stamp == seen:
            return line, gr.skip(), gr.skip(), gr.skip()
        return line, image, table, stamp

    study_out = [study_said, study_plot, study_table, study_seen]
    study_go.click(
        lambda c, e, n, r, s: study.start_study(sv, c, e, n, r, s),
        [config, exports, sizes, rules, seeds],
        study_said,
    )
    timer.tick(study_tick, study_seen, study_out)

    def on_load(*values):
        choices = jobs.export_choices(sv)
        composed = compose(values[0], choices[:1], *values[2:])
        return (gr.Dropdown(choices=choices, value=choices[:1]), *composed, *refresh_runs(None))

    demo.load(on_load, form, [exports, config, said, runs, pick, run_id]).then(
        show_run, run_id, detail
    )
