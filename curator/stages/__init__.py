"""The pipeline's stages, one module per CLI verb (`ingest`, `filter`, `cluster`, `views`,
`register`, `export`, and the `train` and `subsets` jobs); `registry` lists them, `base`
holds what they share. Importing this package imports no stage: ask `curator.stages.registry`.

Modules:
- `embed`: The `embed` stage: a 2-D map of every image of each clustered camera by its global
  descriptor (the one appearance clustering used).
- `places`: The `places` stage: cameras that film one place — a duplicate stream (most frames
  byte-identical to another camera's) or the same scene from a nearby viewpoint.
- `subsets`: The `subsets` job: which views to train on, nested subsets of an export trained
  and scored on image matching (`trainer.subsets`).
"""
