"""Which views to train on: the thesis' question, asked of a curator's own export.

The thesis found that "a small and diverse subset is better than a bigger one". This study
trains the same recipe on nested subsets of one export's train views and scores every run
on the image-matching evaluation (the config's `matching` sources), so that a curator can
check the claim on their archive before paying for a large training:

- `diverse`: views in farthest-first order. Two views are far apart when they film
  different places (`places` links in the manifest: duplicate streams, the same place seen
  by two cameras) and when their light mixes differ (day / dim / fog / night shares). Each
  next view adds the most that is not there yet.
- `random`: views in a random order drawn per seed (the control: as many views, no
  choice; its spread includes the draw).
- `accepted`: the views a reviewer accepted (an export with `train_views=all` also holds
  the views nobody reviewed; the manifest says which is which), beside `all`.
- `all`: every train view of the export.

The subsets of one order are nested: the first k views of it, for each size k. Every
subset is trained with each seed (the spread between seeds says which margins mean
nothing) into `OUT/<rule>-<k>-s<seed>`; a finished run is reused and an interrupted one
resumed. The table (`study.md`, `study.json`) and the plot (`study.png`: MMA@3 px against
the number of views, one line per rule, the seeds' range as bars, RootSIFT dashed) are
written after every subset (all its seeds).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

import pipeline.config as dialect
from pipeline.config import ConfigError
from pipeline.patchsets.file import EXPORT_FILES
from trainer.config import DatasetSpec, TrainConfig

RULES = ("diverse", "random", "accepted", "all")
LIGHTS = ("day", "dim", "fog", "night")


def _check_choice(rules: Sequence[str], sizes: Sequence[int]) -> None:
    """Known rules and sizes of at least one view, or a ConfigError (a ValueError) naming
    what is wrong."""
    bad = sorted(set(rules) - set(RULES))
    if bad:
        raise ConfigError(f"unknown rule {', '.join(bad)}: choose from {', '.join(RULES)}")
    if any(k < 1 for k in sizes):
        raise ConfigError("subset sizes are numbers of views, at least 1")


@dataclass(frozen=True)
class StudyConfig(TrainConfig):
    """The study: the training recipe (its `datasets` are replaced by each subset of the
    export's train views) and what to compare."""

    export: str = dialect.setting("", about="the export folder whose train views are chosen")
    sizes: tuple[int, ...] = dialect.setting(
        (4, 8), about="views per subset of the nested rules (each smaller than the export)"
    )
    rules: tuple[str, ...] = dialect.setting(
        ("diverse", "random", "all"), about=f"how views are chosen: {', '.join(RULES)}"
    )
    seeds: tuple[int, ...] = dialect.setting(
        (0, 1), about="every subset is trained once per seed (their spread: what is noise)"
    )

    def __post_init__(self):
        super().__post_init__()
        _check_choice(self.rules, self.sizes)
        if not self.seeds or not self.rules:
            raise ValueError("a study needs at least one rule and one seed")

    def recipe(self, data: DatasetSpec, seed: int) -> TrainConfig:
        """The training config of one run: this recipe on `data` with `seed`."""
        own = {f.name: getattr(self, f.name) for f in dataclasses.fields(TrainConfig)}
        return TrainConfig(**{**own, "datasets": (data,), "seed": seed})


@dataclass(frozen=True)
class ExportView:
    """One train view of an export, as its manifest describes it."""

    name: str
    place: str  # views linked by `places` share one
    light: tuple[float, ...]  # shares of its images by light, LIGHTS order
    accepted: bool  # a reviewer accepted it (False: kept by the filters alone)


@dataclass(frozen=True)
class Subset:
    """A named choice of train views."""

    rule: str
    views: tuple[str, ...]

    @property
    def label(self) -> str:
        return f"{self.rule}-{len(self.views)}"


def export_views(export: str) -> tuple[str, list[ExportView]]:
    """(the export's train file or folder, its train views) from `export/manifest.json`."""
    path = os.path.join(export, EXPORT_FILES["manifest"])
    try:
        with open(path) as f:
            manifest = json.load(f)
        views = manifest["views"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"{export}: not an export folder ({path}: {exc})") from None
    parent = {}  # union-find over cameras, as the export's leak check links them

    def root(c):
        while parent.get(c, c) != c:
            c = parent[c]
        return c

    for link in manifest.get("places", []):
        a, b = link.get("camera_a"), link.get("camera_b")
        if a is not None and b is not None and root(a) != root(b):
            ra, rb = sorted((root(a), root(b)))
            parent[rb] = ra
    out = []
    for name in sorted(views):
        v = views[name]
        if v.get("split") != "train":
            continue
        light = v.get("light") or {}
        total = sum(light.get(k, 0) for k in LIGHTS) or 1
        out.append(
            ExportView(
                name,
                str(root(v.get("camera", name))),  # views of one camera: one place
                tuple(light.get(k, 0) / total for k in LIGHTS),
                v.get("status") == "accepted",
            )
        )
    if not out:
        raise ConfigError(f"{export}: the export has no train views")
    files = [os.path.join(export, EXPORT_FILES[k]) for k in ("train", "train_folder")]
    train = next((f for f in files if os.path.exists(f)), None)
    if train is None:
        raise ConfigError(f"{export}: no {' or '.join(files)}")
    return train, out


def diverse_order(views: Sequence[ExportView]) -> list[str]:
    """The views farthest-first: a new place counts 1, the light mix its L1 distance (0..2).
    It starts with the view of the most even light mix; ties go to the name."""

    def entropy(v):
        return -sum(p * math.log(p) for p in v.light if p > 0)

    def distance(a, b):
        return (a.place != b.place) + sum(abs(x - y) for x, y in zip(a.light, b.light))

    left = sorted(views, key=lambda v: (-entropy(v), v.name))
    chosen = [left.pop(0)]
    nearest = [distance(v, chosen[0]) for v in left]
    while left:  # `left` is in (entropy, name) order: -i keeps it among equals
        k = max(range(len(left)), key=lambda i: (round(nearest[i], 9), -i))
        new = left.pop(k)
        nearest.pop(k)
        chosen.append(new)
        nearest = [min(d, distance(v, new)) for d, v in zip(nearest, left)]
    return [v.name for v in chosen]


def random_order(views: Sequence[ExportView], seed: int) -> list[str]:
    """The views in the order a seeded shuffle gives."""
    names = [v.name for v in views]
    return [names[i] for i in np.random.default_rng(seed).permutation(len(names))]


def subsets(
    views: Sequence[ExportView], sizes: Sequence[int], rules: Sequence[str], seed: int = 0
) -> list[Subset]:
    """The subsets to train: for `diverse` and `random` (its order drawn by `seed`), the
    first k views of their order for each size k; `accepted` when some but not all views
    were accepted; `all` once. A size that is not smaller than the export is refused."""
    _check_choice(rules, sizes)
    n = len(views)
    nested = [r for r in rules if r in ("diverse", "random")]
    too_big = sorted(k for k in set(sizes) if k >= n)
    if nested and too_big:
        raise ConfigError(
            f"subsets of {', '.join(map(str, too_big))} views: the export has {n} train views "
            f"(sizes below {n}; rule all trains on every view)"
        )
    out = []
    for rule in rules:
        if rule in nested:
            order = diverse_order(views) if rule == "diverse" else random_order(views, seed)
            out += [Subset(rule, tuple(order[:k])) for k in sorted(set(sizes))]
        elif rule == "accepted":
            accepted = tuple(v.name for v in views if v.accepted)
            if not accepted or len(accepted) == n:
                raise ConfigError(
                    "rule accepted needs an export with accepted and unreviewed train views "
                    f"(this one has {len(accepted)} accepted of {n}): export with "
                    "--set train_views=all after reviewing some"
                )
            out.append(Subset(rule, accepted))
    if "all" in rules or not out:
        out.append(Subset("all", tuple(v.name for v in views)))
    return out


def train_here(cfg: TrainConfig, run: str) -> None:
    """Train `cfg` into `run` in this process (continuing the run there, if any)."""
    from trainer.train import train

    resume = os.path.exists(os.path.join(run, "config.json"))
    status = train(None if resume else cfg, run, resume=resume)
    if status["state"] != "done":
        raise RuntimeError(f"{run}: {status.get('message', status['state'])}")


# Settings of where and how fast a run goes, not of what it learns: a study started on one
# machine may be continued on another.
_NOT_THE_RECIPE = ("device", "threads", "log_every", "eval_batch")


def _same_recipe(run: str, cfg: TrainConfig) -> None:
    """Refuse to reuse (or resume) a run folder that holds a run of another recipe."""
    try:
        with open(os.path.join(run, "config.json")) as f:
            saved = TrainConfig.from_dict(json.load(f)).to_dict()
    except FileNotFoundError:
        return
    except (ValueError, ConfigError) as exc:
        raise ConfigError(f"{run}: unreadable config.json ({exc}); remove the folder") from None
    differ = sorted(
        k for k, v in cfg.to_dict().items() if k not in _NOT_THE_RECIPE and saved.get(k) != v
    )
    if differ:
        raise ConfigError(
            f"{run} holds a run of another recipe ({', '.join(differ)} differ): "
            "give the study another folder"
        )


def _scored(run: str, cfg: TrainConfig) -> dict | None:
    """The run's matching figures when it finished and scored every source of `cfg`; None
    otherwise (a run cancelled during matching writes the sources it finished)."""
    from trainer.pairs import source_label

    try:
        with open(os.path.join(run, "status.json")) as f:
            done = json.load(f).get("state") == "done"
        with open(os.path.join(run, "matching.json")) as f:
            found = json.load(f)
    except (OSError, ValueError):
        return None
    labels: dict = {}
    for spec in cfg.matching:
        labels[source_label(spec, labels)] = spec
    whole = all(isinstance(found.get(k), dict) and "error" not in found[k] for k in labels)
    return found if done and whole else None


def plan(study: StudyConfig) -> tuple[str, int, dict[int, list[Subset]]]:
    """(the export's train file, its number of train views, the subsets to train per seed:
    the random order is drawn per seed, so its spread includes the draw), checked before
    anything trains."""
    if not study.matching:
        raise ConfigError("the study scores runs on image matching: give the config `matching`")
    if not study.export:
        raise ConfigError("the study needs `export`, an export folder")
    train_file, views = export_views(study.export)
    chosen = {seed: subsets(views, study.sizes, study.rules, seed) for seed in study.seeds}
    return train_file, len(views), chosen


def run_study(
    study: StudyConfig,
    out: str,
    train_one: Callable[[TrainConfig, str, int, int], None] | None = None,
    say: Callable[[str], None] = print,
) -> dict:
    """Train the recipe on every subset of `study.export`'s train views once per seed, into
    `out/<rule>-<k>-s<seed>`, and gather the matching figures; writes the study after each
    subset (`write_study`) and returns it. A run that finished and scored every source is
    reused; an interrupted one resumed (its matching done again). `train_one(cfg, run, k,
    n)` trains the k-th of n runs (default: `train_here`)."""
    train_file, n_views, chosen = plan(study)
    os.makedirs(out, exist_ok=True)
    result = {"export": study.export, "views": n_views, "subsets": [], "config": study.to_dict()}
    first = chosen[study.seeds[0]]
    n, k = len(first) * len(study.seeds), 0
    for i, sub in enumerate(first):
        runs = []
        for seed in study.seeds:
            mine = chosen[seed][i]  # the same rule and size, views of this seed's draw
            run = os.path.join(out, f"{mine.label}-s{seed}")
            names = ", ".join(mine.views[:4]) + (", ..." if len(mine.views) > 4 else "")
            say(f"run {k + 1} of {n}: {mine.label} ({names}), seed {seed} -> {run}")
            cfg = study.recipe(DatasetSpec(train_file, views=mine.views), seed)
            _same_recipe(run, cfg)
            scored = _scored(run, cfg)
            if scored is None:
                if os.path.exists(os.path.join(run, "matching.json")):
                    os.remove(os.path.join(run, "matching.json"))  # partial: done again
                if train_one is None:
                    train_here(cfg, run)
                else:
                    train_one(cfg, run, k, n)
                scored = _scored(run, cfg)
                if scored is None:
                    raise RuntimeError(f"{run}: finished without scoring every source")
            runs.append({"seed": seed, "run": run, "views": list(mine.views), "matching": scored})
            k += 1
        result["subsets"].append({"rule": sub.rule, "size": len(sub.views), "runs": runs})
        write_study(result, out)
    return result


def figures(study: dict, metric: str = "mma@3") -> list[dict]:
    """Rows of the table: per subset and (source, group), the model's `metric` per seed,
    and SIFT's and RootSIFT's (the same at every subset: their descriptors do not train)."""
    rows = []
    for sub in study["subsets"]:
        groups = {}
        for r in sub["runs"]:
            for source, by_group in r["matching"].items():
                for group, by_desc in by_group.items():
                    if not isinstance(by_desc, dict) or "model" not in by_desc:
                        continue  # a source that failed
                    g = groups.setdefault((source, group), {"model": [], "refs": by_desc})
                    g["model"].append(by_desc["model"][metric])
        for (source, group), g in groups.items():
            rows.append(
                {
                    "rule": sub["rule"],
                    "views": sub["size"],
                    "source": source,
                    "group": group,
                    "model": g["model"],
                    "sift": g["refs"]["sift"][metric],
                    "rootsift": g["refs"]["rootsift"][metric],
                }
            )
    return rows


def markdown(study: dict) -> str:
    """The study as a table: MMA@3 and AUC@3 (%) per subset and condition, each seed."""
    mma, auc = figures(study, "mma@3"), figures(study, "auc@3")
    lines = [
        f"Which views to train on: {study['export']} ({study['views']} train views); model "
        "figures per seed, then their mean and spread (max - min).",
        "",
        "| subset | views | source | group | MMA@3 per seed | mean | spread | RootSIFT "
        "| AUC@3 per seed | mean | RootSIFT |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m, a in zip(mma, auc):
        per = " / ".join(f"{100 * x:.1f}" for x in m["model"])
        aper = " / ".join(f"{100 * x:.1f}" for x in a["model"])
        lines.append(
            f"| {m['rule']} | {m['views']} | {m['source']} | {m['group']} | {per} "
            f"| {100 * np.mean(m['model']):.1f} | {_spread(m['model'])} "
            f"| {100 * m['rootsift']:.1f} | {aper} | {100 * np.mean(a['model']):.1f} "
            f"| {100 * a['rootsift']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def _spread(values: list[float]) -> str:
    """max - min in %, or "-" for one seed (no spread measured)."""
    return f"{100 * (max(values) - min(values)):.1f}" if len(values) > 1 else "-"


def plot(study: dict, group: str = "all") -> np.ndarray:
    """RGB image: MMA@3 (%) of the model against the number of views, a line per nested
    rule ending at `all`, the seeds' range as bars, RootSIFT dashed; one panel per
    source, its `group` rows (each source's first group where it has no `group`)."""
    from pipeline.plots import line_chart

    rows = figures(study)
    panels = []
    for source in dict.fromkeys(r["source"] for r in rows):
        mine = [r for r in rows if r["source"] == source]
        g = group if any(r["group"] == group for r in mine) else mine[0]["group"]
        mine = [r for r in mine if r["group"] == g]
        series = {}
        for r in mine:
            series.setdefault(r["rule"], []).append(
                (
                    r["views"],
                    100 * np.mean(r["model"]),
                    100 * min(r["model"]),
                    100 * max(r["model"]),
                )
            )
        nested = [r for r in ("diverse", "random") if r in series]
        if "all" in series and nested:  # each nested order ends at all of the views
            everything = series.pop("all")
            for rule in nested:
                series[rule] += everything
        refs = {"RootSIFT": 100 * mine[0]["rootsift"], "SIFT": 100 * mine[0]["sift"]}
        panels.append(line_chart(series, refs, f"{source} ({g}): MMA@3 px %", "views trained on"))
    return np.concatenate(panels, axis=0) if panels else np.full((60, 480, 3), 255, np.uint8)


def write_study(study: dict, out: str) -> None:
    """study.json, study.md and study.png in `out`."""
    import cv2

    def replace(name, write):  # whole files only: the app reads them while a study runs
        tmp = os.path.join(out, f".{name}.{os.getpid()}.tmp{os.path.splitext(name)[1]}")
        write(tmp)
        os.replace(tmp, os.path.join(out, name))

    def text(content):
        def write(path):
            with open(path, "w") as f:
                f.write(content)

        return write

    replace("study.png", lambda p: cv2.imwrite(p, cv2.cvtColor(plot(study), cv2.COLOR_RGB2BGR)))
    replace("study.md", text(markdown(study)))
    replace("study.json", text(json.dumps(study, indent=1)))  # last: it says a subset is in
