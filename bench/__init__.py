"""The benchmarks: `python -m bench` runs them all and prints one summary (see
`bench.__main__`); `python -m bench.NAME [--quick]` runs one. A package, run with -m, so no
benchmark's file can shadow the packages it measures (`bench/training.py`, not `trainer.py`).
"""

BENCHES = (
    "filters",
    "register",
    "patches",
    "app",
    "training",
    "large_patches",
    "matching",
    "peers",
    "scale",
)
