"""The embedded descriptor trainer (HardNet family); reads exported patch files only.

Modules:
- `architectures`: The HardNet family's layer tables (thesis table "Variants of the HardNet
  architecture").
- `augment`: Batched, on-device preparation of patches for the network (thesis: AMOS
  augmentation).
- `cli`: `python -m trainer {train,evaluate,lr-find,reduce,describe,subsets,config,...}`:
  the trainer on its own, on any machine with torch (a GPU box included).
- `config`: The training configuration: one frozen dataclass whose defaults are the thesis'
  values (chapters "HardNet Descriptor" and "Improving HardNet").
- `data`: Training data as one shape for every source: patch sets behind an index.
- `describe`: Descriptors of whole images: DoG keypoints, one keypoint -> patch convention,
  batched inference (`python -m trainer describe`).
- `evaluate`: Evaluation (thesis: "Evaluation"): AMOS Patches test mAP, HPatches matching mAP
  for a standard HPatches folder.
- `global_model`: A global image descriptor from a TorchScript model in a local file.
- `hpatches`: HPatches' verification and retrieval tasks on the patch release, with the
  benchmark's protocol and quirks.
- `losses`: Descriptor losses: the hard-in-batch triplet margin loss and its variants.
- `lr_find`: The LR range test (Smith) used to pick the 1-cycle peak: train with the learning
  rate growing exponentially from `lr_min` to `lr_max`.
- `matching`: Image-level matching evaluation: keypoints, descriptors, mutual nearest
  neighbours, a RANSAC homography, MMA and corner-error AUC against the true homography.
- `metrics`: Evaluation measures (thesis: "Evaluation"): HPatches-protocol matching AP / mAP,
  the AMOS Patches test mAP.
- `models`: The HardNet family (thesis table "Variants of the HardNet architecture").
- `pairs`: Image pairs with a true homography for the matching evaluation: photographs,
  a synthetic archive's conditions, HPatches sequences.
- `pca`: PCA compression of descriptors (thesis: "Compression"): fit on the model's outputs over
  training patches.
- `real`: Scoring a real-photograph pairs file (`pipeline.real_pairs` writes it; `amos-curator
  real-pairs OUT` or `make demo` makes one): per pair.
- `reduce`: Dataset reduction (thesis: "Dataset Reduction"): run a trained model over sampled
  batches without updating it.
- `rundir`: The run directory: the contract between the trainer and whoever watches it (the
  curator).
- `samplers`: Batch samplers of the thesis ("Sampling of Patches for a Batch") and dataset
  combination.
- `session`: One training session's moving parts — data on the device, samplers, model,
  optimiser, loss — and the single training step that `train` repeats.
- `subsets`: Which views to train on: the recipe trained on nested subsets of an export's
  views, scored on image matching (`python -m trainer subsets`).
- `train`: The training loop: reads top to bottom (nanoGPT-style), writes the run directory
  (`trainer.rundir`), stops cleanly on a cancel file or SIGTERM.
"""

# The only pipeline modules the trainer imports (tests/test_layers.py checks it): formats and
# conventions, no curator and no store, so it runs on its own on a GPU machine.
PIPELINE_IMPORTS = {
    "pipeline.config": "the config dialect",
    "pipeline.patchsets.file": "the patch-file formats",
    "pipeline.patchsets.folder": "the patch-folder format (sets larger than memory)",
    "pipeline.patchsets.tracks": "the track folder (Brown-kind sets larger than memory)",
    "pipeline.imageio": "the guarded image-file reader (describe, the matching pairs)",
    "pipeline.patches": "the patch pyramid (describe cuts patches as the exporter does)",
    "pipeline.real_pairs": "the photograph pairs (the matching evaluation's `real` source)",
    "pipeline.colmap": "COLMAP models as Brown-kind patch files (`python -m trainer colmap`)",
    "pipeline.plots": "small OpenCV charts (the subsets study's plot)",
}
