"""Training on a patch set larger than memory, against the same steps on a small one.

Writes a patch folder of `--gb` gigabytes (default 30: more than this machine's 24 GiB) of
textured 96 x 96 sets block by block (`pipeline.patchsets.folder`, as the export spills a split over
its memory budget), drops it from the page cache, converts its first `--small-gb` (1) into a
`.pt` file and reads that once (warm), then trains `--steps` (200) steps of HardNet at
`--batch` (256) pairs on each, each in a fresh process. Figures:
  - peak RSS of the process training on the large folder (target ≤ 2 GB);
  - its median step time over the small file's (same steps, same process settings; target
    ratio ≤ 1.2): what the cold, random, mapped reads cost;
  - how fast the folder was written (GB/s).
Everything it wrote is deleted at the end (a temporary folder under `--tmp`, default the
system's). `--quick`: 0.03 GB, 2 steps at batch 16 (it only shows that the path runs).

Usage: python -m bench.large_patches [--gb 30] [--small-gb 1] [--steps 200] [--batch 256]
           [--tmp DIR] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

from bench.core import REPO, Figure, bench_main, stderr
from pipeline.patchsets.file import load_patches, save_patches
from pipeline.patchsets.folder import PatchFolderWriter

NAME = "large_patches"
N_IMGS, PATCH, VIEWS = 4, 96, 27  # 4 images a set (36 KB), 27 views as the thesis' AMOS Patches


def write_folder(path: str, gb: float, seed: int = 0) -> int:
    """A patch folder of about `gb` GB of textured sets (each set one texture under four
    gains and noise); returns the number of sets. Memory: one block of 1024 sets."""
    per_set = N_IMGS * PATCH * PATCH
    n = max(VIEWS * 8, int(gb * 1e9 / per_set))
    rng = np.random.default_rng(seed)
    # a few textures, shifted and mixed per block: random enough, cheap to make at 30 GB
    textures = rng.integers(0, 256, (64, PATCH * 2, PATCH * 2), dtype=np.uint8)
    # the four images of a set: one texture under four gains (lookup tables: no float pass)
    luts = np.clip(np.arange(256)[None] * np.array([[1.0], [0.8], [1.2], [0.6]]), 0, 255)
    luts = luts.astype(np.uint8)
    with PatchFolderWriter(path, N_IMGS, PATCH, [f"v{i:02d}" for i in range(VIEWS)]) as w:
        for start in range(0, n, 1024):
            k = min(1024, n - start)
            t = textures[rng.integers(0, 64, k)]
            dx, dy = rng.integers(0, PATCH, 2)
            base = t[:, dy : dy + PATCH, dx : dx + PATCH]
            ps = np.stack([lut[base] for lut in luts], axis=1)
            lafs = np.zeros((k, 2, 3), np.float32)
            lafs[:, 0, 0] = lafs[:, 1, 1] = 20
            lafs[:, :, 2] = rng.uniform(40, 600, (k, 2))
            cams = (np.arange(start, start + k) * VIEWS // n).astype(np.int64)
            w.add(ps[:, :, None], lafs, cams, np.ones((k, N_IMGS), bool))
        w.close()
    return n


def _drop_cache(folder: str) -> None:
    """Evict a folder's files from the page cache (cold reads, as on a fresh machine)."""
    for name in os.listdir(folder):
        fd = os.open(os.path.join(folder, name), os.O_RDONLY)
        try:
            os.fsync(fd)
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        finally:
            os.close(fd)


def child(path: str, steps: int, batch: int, out: str) -> None:
    """Train `steps` steps on `path` in this process; write step times and peak RSS."""
    import resource

    import torch

    from trainer.config import DatasetSpec, TrainConfig
    from trainer.session import Session, lr_at

    torch.set_num_threads(2)
    cfg = TrainConfig(
        datasets=(DatasetSpec(path),),
        batch_size=batch,
        pairs_per_epoch=batch * (steps + 1),
        epochs=1,
        sampler="uniform",
        threads=2,
        device="cpu",
    )
    s = Session(cfg)
    rng = s.rng(0)
    s.mixture.start_epoch(rng)
    times = []
    for k in range(steps + 1):
        t0 = time.perf_counter()
        s.step(s.batch(rng, k, k).x, lr_at(cfg, k, cfg.total_steps()))
        times.append(time.perf_counter() - t0)
    status = {}
    with open("/proc/self/status") as f:
        for line in f:
            key, _, val = line.partition(":")
            if key in ("RssAnon", "RssFile"):
                status[key] = int(val.split()[0]) * 1024
    with open(out, "w") as f:
        json.dump(
            {
                "step_s": times[1:],  # the first pays for allocation
                "peak_rss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
                **status,
            },
            f,
        )


def _train(path: str, steps: int, batch: int, tmp: str) -> dict:
    out = os.path.join(tmp, "child.json")
    env = dict(os.environ, PYTHONPATH=REPO)
    cmd = [sys.executable, "-m", "bench.large_patches", "--child", path]
    cmd += ["--steps", str(steps), "--batch", str(batch), "--child-out", out]
    subprocess.run(cmd, check=True, env=env, cwd=REPO)
    with open(out) as f:
        return json.load(f)


def run(
    quick: bool = False,
    gb: float | None = None,
    small_gb: float | None = None,
    steps: int | None = None,
    batch: int | None = None,
    tmp: str | None = None,
) -> list[Figure]:
    """Write, train on and delete a large patch folder and a small file; the figures."""
    gb = gb or (0.03 if quick else 30.0)
    small_gb = min(small_gb or (0.01 if quick else 1.0), gb)
    steps = steps or (2 if quick else 200)
    batch = batch or (16 if quick else 256)
    work = tempfile.mkdtemp(prefix="amos-large-", dir=tmp)
    try:
        folder, small = os.path.join(work, "large"), os.path.join(work, "small.pt")
        t0 = time.perf_counter()
        n = write_folder(folder, gb)
        write_s = time.perf_counter() - t0
        size = sum(os.path.getsize(os.path.join(folder, f)) for f in os.listdir(folder))
        stderr(f"wrote {n} sets, {size / 1e9:.3g} GB, in {write_s:.0f} s")
        n_small = max(VIEWS * 8, int(small_gb * 1e9 / (N_IMGS * PATCH * PATCH)))
        data = load_patches(folder)  # mapped: the first sets are read, copied and saved
        save_patches(
            small,
            *(data[k][:n_small].numpy() for k in ("patch_sets", "LAFs", "cam_idxs")),
            data["view_names"],
            data["patches_mask"][:n_small].numpy(),
        )
        del data
        with open(small, "rb") as f:  # warm: the small file is in the page cache
            while f.read(1 << 24):
                pass
        _drop_cache(folder)
        big = _train(folder, steps, batch, work)
        warm = _train(small, steps, batch, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    t_big, t_small = float(np.median(big["step_s"])), float(np.median(warm["step_s"]))
    gib = 1 << 30
    stderr(
        f"large folder {size / 1e9:.3g} GB: peak RSS {big['peak_rss'] / gib:.2f} GiB "
        f"(anon {big.get('RssAnon', 0) / gib:.2f}, file {big.get('RssFile', 0) / gib:.2f} at "
        f"the end), median step {t_big * 1e3:.0f} ms; small warm file: {t_small * 1e3:.0f} ms"
    )
    on = f"{size / 1e9:.3g} GB patch folder, {steps} steps of HardNet at batch {batch}"
    return [
        Figure(
            NAME,
            "peak RSS training on a set larger than memory",
            big["peak_rss"] / 1e9,
            "GB",
            on,
            target="value <= 2",
        ),
        Figure(
            NAME,
            "step time, large mapped folder vs small warm file",
            t_big * 1e3,
            "ms",
            f"{small_gb:g} GB file, warm: {t_small * 1e3:.0f} ms",
            ratio=t_big / t_small,
            target="ratio <= 1.2",
        ),
        Figure(NAME, "patch folder written", size / 1e9 / write_s, "GB/s", on),
    ]


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--gb", type=float, help="size of the large folder (default 30)")
    p.add_argument("--small-gb", type=float, help="size of the small file (default 1)")
    p.add_argument("--steps", type=int, help="training steps on each (default 200)")
    p.add_argument("--batch", type=int, help="pairs per batch (default 256)")
    p.add_argument("--tmp", help="where to write (default the system's temporary folder)")
    p.add_argument("--child", help=argparse.SUPPRESS)
    p.add_argument("--child-out", help=argparse.SUPPRESS)
    args, _ = p.parse_known_args(argv)
    if args.child:
        child(args.child, args.steps, args.batch, args.child_out)
        return
    bench_main(NAME, run, p, ("gb", "small_gb", "steps", "batch", "tmp"), argv)


if __name__ == "__main__":
    main()
