"""Batch samplers of the thesis ("Sampling of Patches for a Batch") and dataset combination.

A batch is `sets` (B,) of a PatchData's sets and `cols` (B, n) the n images (positives) of
each set: columns of its index (`trainer.data`). Every draw comes from the numpy Generator
passed in, which the trainer seeds from (seed, epoch): the same seed gives the same batches,
and a resumed run replays an epoch's draws up to its step (the public code's batch generation
was not reproducible).

- views (public default): whole views in random order, the view's sets shuffled, one random
  image tuple per view per batch; a batch is the next B sets of that stream.
- uniform: B sets uniformly from `views_per_batch` random views (0: all), each set with its
  own random images.
- pairs: views in random order, each giving up to B / views_per_batch sets all from one
  random image pair ("as few source images as possible").
- collisions: uniform, but a set whose square overlaps one already taken is skipped.
- images: Brown-kind data with source image ids (table "fewimgs", HardNet8-PT): the batch is
  filled image by image, in random order; each set seen in an image gives that image's patch
  and the rest from its other images, so the batch comes from as few source images as
  possible. On AMOS data this is `pairs` (a view's images are its sources).
"""

from __future__ import annotations

import numpy as np

from pipeline.config import ConfigError
from trainer.data import PatchData


def random_cols(valid: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(B, n) distinct random valid columns per row of `valid` (B, m)."""
    keys = rng.random(valid.shape)
    keys[~valid] = 2.0  # invalid columns sort last
    return np.argsort(keys, axis=1)[:, :n]


class Sampler:
    """Base: per-view bookkeeping shared by all strategies."""

    shared_images = False  # one image tuple per view and batch: views need n common images

    def __init__(self, data: PatchData, batch_size: int, positives: int, views_per_batch: int = 0):
        self.data, self.batch_size, self.n = data, batch_size, positives
        self.views_per_batch = views_per_batch
        usable = data.usable(positives)
        if len(usable) < batch_size:
            raise ConfigError(
                f"batch size {batch_size} is larger than the {len(usable)} sets of {data.name} "
                f"that have {positives} or more patches (hardest-in-batch needs distinct sets)"
            )
        groups = data.groups[usable]
        self.group_ids = np.unique(groups)
        self.sets_of = {int(g): usable[groups == g] for g in self.group_ids}
        # columns every set of a view has (AMOS pads a short view at the end)
        self.common = {g: data.index.common(s) for g, s in self.sets_of.items()}
        if self.shared_images:
            self.group_ids = np.array(
                [g for g in self.group_ids if len(self.common[int(g)]) >= positives]
            )
            if sum(len(self.sets_of[int(g)]) for g in self.group_ids) < batch_size:
                raise ConfigError(
                    f"{data.name}: not enough views with {positives} "
                    f"shared images for batches of {batch_size}"
                )

    def start_epoch(self, rng: np.random.Generator) -> None:
        """Reset any per-epoch state (only the streaming sampler has some)."""

    def _choose_views(self, rng: np.random.Generator) -> list[int]:
        """views_per_batch random views, topped up with more while they hold < B sets."""
        order = [int(g) for g in rng.permutation(self.group_ids)]
        k = self.views_per_batch or len(order)
        chosen, total = order[:k], sum(len(self.sets_of[g]) for g in order[:k])
        for g in order[k:]:
            if total >= self.batch_size:
                break
            chosen.append(g)
            total += len(self.sets_of[g])
        return chosen

    def _shared(self, g: int, rng: np.random.Generator) -> np.ndarray:
        return rng.choice(self.common[g], self.n, replace=False)

    def next(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError


class UniformSampler(Sampler):
    def next(self, rng):
        pool = np.concatenate([self.sets_of[g] for g in self._choose_views(rng)])
        sets = rng.choice(pool, self.batch_size, replace=False)
        return sets, random_cols(self.data.index.valid(sets), self.n, rng)


class CollisionSampler(Sampler):
    def __init__(self, data, batch_size, positives, views_per_batch=0):
        if data.collisions is None:
            raise ConfigError(
                f"{data.name} has no collision lists: export it with "
                "--set collisions=true to use the collisions sampler"
            )
        super().__init__(data, batch_size, positives, views_per_batch)

    def next(self, rng):
        blocked: set[int] = set()
        taken: list[int] = []
        order = [int(g) for g in rng.permutation(self.group_ids)]
        views = self._choose_views(rng)
        views += [g for g in order if g not in views]  # more views if collisions thin them
        for g in views:
            for s in rng.permutation(self.sets_of[g]).tolist():
                if s not in blocked:
                    taken.append(s)
                    blocked.update(self.data.collisions[s])
                    if len(taken) == self.batch_size:
                        sets = np.array(taken)
                        return sets, random_cols(self.data.index.valid(sets), self.n, rng)
        raise ConfigError(
            f"{self.data.name}: fewer than {self.batch_size} sets that do "
            "not collide; lower the batch size"
        )


class PairsSampler(Sampler):
    shared_images = True

    def next(self, rng):
        quota = -(-self.batch_size // self.views_per_batch) if self.views_per_batch else None
        sets, cols = [], []
        for g in rng.permutation(self.group_ids).tolist():
            need = self.batch_size - sum(map(len, sets))
            if need <= 0:
                break
            pool = self.sets_of[g]
            take = rng.choice(pool, min(len(pool), need, quota or len(pool)), replace=False)
            sets.append(take)
            cols.append(np.broadcast_to(self._shared(g, rng), (len(take), self.n)))
        return np.concatenate(sets), np.concatenate(cols)


class ViewStreamSampler(Sampler):
    """The public default: a stream of whole views."""

    shared_images = True

    def __init__(self, data, batch_size, positives, views_per_batch=0):
        super().__init__(data, batch_size, positives, views_per_batch)
        self.stream = np.zeros(0, np.int64)

    def _refill(self, rng, exclude: np.ndarray) -> None:
        parts = [rng.permutation(self.sets_of[int(g)]) for g in rng.permutation(self.group_ids)]
        new = np.concatenate(parts)
        late = np.isin(new, exclude)  # never the same set twice in one batch
        self.stream = np.concatenate([self.stream, new[~late], new[late]])

    def start_epoch(self, rng):
        self.stream = np.zeros(0, np.int64)
        self._refill(rng, self.stream)

    def next(self, rng):
        if len(self.stream) < self.batch_size:
            self._refill(rng, self.stream)
        sets, self.stream = self.stream[: self.batch_size], self.stream[self.batch_size :]
        cols = np.empty((len(sets), self.n), np.int64)
        groups = self.data.groups[sets]
        for g in np.unique(groups):
            cols[groups == g] = self._shared(int(g), rng)
        return sets, cols


class ImagesSampler(Sampler):
    """Batches from as few source images as possible (Brown-kind data with image ids)."""

    def __init__(self, data, batch_size, positives, views_per_batch=0):
        if data.images is None:
            raise ConfigError(
                f"{data.name} has no source image ids: the images sampler needs them "
                "(the .images.npy beside it, or a dataset's `images` file)"
            )
        super().__init__(data, batch_size, positives, views_per_batch)
        usable = data.usable(positives)
        sets, cols, patch = data.index.entries(usable)
        image = data.images[patch]
        order = np.argsort(image, kind="stable")
        _, starts = np.unique(image[order], return_index=True)
        # per source image, its (set, column) entries
        self.entries = np.split(np.stack([sets[order], cols[order]], 1), starts[1:])

    def _first_patches(self, rng) -> dict[int, int]:
        """Sets in the order random images show them: set -> the column of that image."""
        taken: dict[int, int] = {}
        for k in rng.permutation(len(self.entries)).tolist():
            for s, c in rng.permutation(self.entries[k]).tolist():
                taken.setdefault(s, c)
                if len(taken) == self.batch_size:
                    return taken
        return taken  # not reached: the base class checked there are enough sets

    def next(self, rng):
        taken = self._first_patches(rng)
        sets = np.fromiter(taken, np.int64, len(taken))
        first = np.fromiter(taken.values(), np.int64, len(taken))
        rows = np.arange(len(sets))
        patch = self.data.index.rows(sets)
        valid = patch >= 0
        # the others from other images than the first's (UBC's ids are reference images: a
        # point may have two patches of one image); from any where a set has too few
        image = np.where(valid, self.data.images[np.maximum(patch, 0)], -1)
        other = valid & (image != image[rows, first][:, None])
        short = other.sum(1) < self.n - 1
        other[short] = valid[short]
        other[rows, first] = False
        rest = random_cols(other, self.n - 1, rng)
        return sets, np.concatenate([first[:, None], rest], 1)


SAMPLER_CLASSES = {
    "views": ViewStreamSampler,
    "uniform": UniformSampler,
    "pairs": PairsSampler,
    "collisions": CollisionSampler,
    "images": ImagesSampler,
}


def make_sampler(
    kind: str, data: PatchData, batch_size: int, positives: int, views_per_batch: int = 0
) -> Sampler:
    """The named sampler over one dataset. Brown data (one view) samples uniformly unless
    the images sampler is asked for; on AMOS data that is the pairs sampler."""
    if data.kind == "brown" and kind != "images":
        kind = "uniform"
    elif data.kind != "brown" and kind == "images":
        kind = "pairs"
    return SAMPLER_CLASSES[kind](data, batch_size, positives, views_per_batch)


def split_batch(batch_size: int, freqs: list[float]) -> list[int]:
    """Sub-batch sizes proportional to `freqs` summing to `batch_size` (largest remainder)."""
    share = np.array(freqs) / sum(freqs) * batch_size
    sizes = np.floor(share).astype(int)
    for i in np.argsort(-(share - sizes))[: batch_size - sizes.sum()]:
        sizes[i] += 1
    return sizes.tolist()


class Mixture:
    """Several datasets combined per batch (one dataset per batch, drawn with the
    frequencies), per epoch (contiguous blocks of an epoch's steps) or in batch (every batch
    concatenates a sub-batch of each dataset)."""

    def __init__(
        self,
        datas: list[PatchData],
        kind: str,
        mode: str,
        batch_size: int,
        positives: int,
        views_per_batch: int,
        freqs: list[float],
        steps_per_epoch: int,
    ):
        if not datas:
            raise ConfigError("no training datasets given")
        self.mode, self.steps_per_epoch = mode, steps_per_epoch
        self.p = np.array(freqs) / sum(freqs)
        sizes = split_batch(batch_size, freqs) if mode == "in_batch" else [batch_size] * len(datas)
        if min(sizes) < 2:
            raise ConfigError(
                f"in-batch combination leaves sub-batches of {sizes}; raise "
                "the batch size or even out the frequencies"
            )
        self.samplers = [
            make_sampler(kind, d, b, positives, views_per_batch) for d, b in zip(datas, sizes)
        ]

    def start_epoch(self, rng: np.random.Generator) -> None:
        for s in self.samplers:
            s.start_epoch(rng)

    def next(
        self, rng: np.random.Generator, step_in_epoch: int
    ) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """[(dataset index, sets, cols)] for one training step."""
        if len(self.samplers) == 1 or self.mode == "in_batch":
            return [(i, *s.next(rng)) for i, s in enumerate(self.samplers)]
        if self.mode == "batch":
            i = int(rng.choice(len(self.samplers), p=self.p))
        else:  # epoch: dataset i owns a contiguous block of the epoch's steps
            i = int(
                np.searchsorted(
                    np.cumsum(self.p) * self.steps_per_epoch, step_in_epoch, side="right"
                )
            )
            i = min(i, len(self.samplers) - 1)
        return [(i, *self.samplers[i].next(rng))]
