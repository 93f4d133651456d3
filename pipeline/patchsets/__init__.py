"""Patch-set formats: the AMOS Patches and Brown files (`.pt`), and the folders of `.npy`
arrays for sets larger than memory.

Modules:
- `file`: The AMOS Patches file formats: the single source of truth, written by the exporter
  and read by the trainer.
- `folder`: The AMOS Patches folder: the 2020 dict's arrays as `.npy` files, for patch sets
  larger than memory.
- `tracks`: Patch tracks: patches grouped by label (a 3-D point's observations, a
  Brown/PhotoTour label), any number per track, behind a compact offsets index, for sets
  larger than memory.
"""
