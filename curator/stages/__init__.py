"""The pipeline's stages, one module per CLI verb (`ingest`, `filter`, `cluster`, `views`,
`register`, `export`, and the `train` job); `registry` lists them, `base` holds what they
share. Importing this package imports no stage: ask `curator.stages.registry`."""
