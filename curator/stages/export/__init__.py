"""The `export` stage: AMOS Patches files and AMOS Views folders from the registered views.

Modules:
- `stage`: the stage's config, the patch cutting per view and the files it writes.
- `split`: which views go to train and test (reviewed splits, or a seeded hold-out of whole
  places).
- `mix`: the light conditions (day, dusk, night ...) an export holds, counted and reported.
"""

from curator.stages.export.stage import STAGE  # the registry finds the stage here

__all__ = ["STAGE"]
