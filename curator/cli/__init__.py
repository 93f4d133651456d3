"""`amos-curator`, the command line: a thin layer over the stage registry and the library.

Modules:
- `main`: the parser, one sub-command per stage of the registry, `run-all`, `main()`.
- `commands`: the commands that are not stages (`synth`, `serve`, `worker`, `config`,
  `report`, `real-pairs`) and what every command shares (opening a store, progress bars).
- `train`: `amos-curator train`, a training job run in this process and watched.
- `docs`: the generated pages of `docs/` (settings reference, architecture), `--check`ed.
"""
