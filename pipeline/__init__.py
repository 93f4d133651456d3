"""Pure image processing for AMOS Curator: no store, no UI.

Modules:
- `appearance`: Global image descriptors and appearance clustering (thesis: "Appearance
  clustering by K-means").
- `archive`: Walking a webcam archive: AMOS as distributed (`<camera>/<YYYY.MM>.zip` holding
  `<YYYYMMDD_HHMMSS>.jpg` members, read in place).
- `colmap`: COLMAP sparse models as patch sets (thesis: IMW Phototourism patches; its public
  `extract_patches`), for the trainer's Brown-kind data with source image ids.
- `conditions`: The light a frame was taken in, measured without truth: night, dim (dusk, dawn,
  storm).
- `config`: The one config dialect of every layer (pipeline, trainer, curator).
- `contact_sheet`: Contact sheets: a grid of labelled thumbnails (camera selection, exports).
- `detect`: Patch-centre selection on a registered view (thesis: "Sampling of Feature Points",
  "Deterministic Selection of Feature Points").
- `dynamic`: Dynamic-content score from temporal residuals (replaces the thesis' car/boat
  detector).
- `filters`: Automatic per-image filters f1..f5 of the thesis and the camera-selection rule.
- `heatmap`: Loss heatmaps (thesis: "Distribution of Loss Values").
- `imageio`: Reading webcam image files: header probing without decoding pixels, and guarded
  decoding.
- `overlay`: Burnt-in overlays (clocks, dates, station names, logos) found from a camera's
  frames.
- `patches`: Cutting patch sets: one point seen in every image of a registered view (thesis:
  "Extracting AMOS Patches").
- `patchsets`: Patch-set formats: the AMOS Patches and Brown files (`.pt`), and the folders of
  `.npy` arrays for sets larger than memory.
- `places`: One place on two cameras: AMOS holds duplicate streams and neighbouring cameras
  filming the same scene.
- `plots`: Small plots drawn with OpenCV (no plotting library needed): histograms with a
  threshold.
- `real_pairs`: Real-photograph pairs (HPatches protocol) for checking a model trained on
  synthetic or curated webcam data.
- `register`: Two-view registration: RootSIFT + MAGSAC homographies (the MODS step of the
  thesis) and ECC refinement (replacing GDB-ICP).
- `register_robust`: Registration that does not depend on daylight features (night, dusk, fog).
- `sky`: A classical sky detector that needs no network weights.
- `synth`: A synthetic AMOS-like webcam archive with ground truth (the demo's and the tests'
  data).
- `view_mask`: The per-view mask (`Masks/<camID>.png` of AMOS views): pixels usable for patches.
- `viewpoints`: Viewpoint clustering (thesis: "Viewpoint clustering with MODS"), greedy.
- `warp`: Warping a view member into the reference frame and the review previews built on it:
  difference, checkerboard, blend and mask overlay (all BGR uint8).
"""
