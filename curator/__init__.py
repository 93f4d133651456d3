"""AMOS Curator: the application (store, stage runners, CLI, web app).

Modules:
- `app`: The curator web app: `build_app(services) -> gr.Blocks`, and `serve` to launch it.
- `cli`: `amos-curator`, the command line: a thin layer over the stage registry and the library.
- `decisions`: Manual review decisions (thesis: "Manual Pruning"): accept, reject with a reason,
  choose the train/test split, drop or restore single images.
- `executors`: Parallel work behind one interface: map a function over units (one camera, one
  view).
- `heatmaps`: Loss heatmaps of a training run per view (thesis: "Distribution of Loss Values").
- `jobs`: The durable job queue's worker: every stage of the registry (and training) as a job.
- `report`: `amos-curator report`: what a store holds and, against a synthetic archive's
  `truth.json`, how accurate each stage was.
- `roots`: Which folders a job may read and write, and which the app may serve.
- `runs`: Training runs seen from the curator: start `python -m trainer train` as a child
  process of a job, and mirror its run directory into the store.
- `stages`: The pipeline's stages, one module per CLI verb (`ingest`, `filter`, `cluster`,
  `views`, `register`, `export`, and the `train` job).
- `store`: The SQLite store: the only package that speaks SQL.
- `workspace`: The files a store owns beside it.
"""
