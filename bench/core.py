"""What every benchmark shares: its figures, the machine it ran on, the summary table and the
results files.

A `Figure` is one measured number beside what it is judged against (a peer measured in the
same run, or a limit) and its target; `python -m bench` collects the figures of every
benchmark into one table and, for full runs, one `bench/results/<date>-<host>.json`.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import re
import socket
import subprocess
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RESULTS = os.path.join(REPO, "bench", "results")
FORMAT = "amos-bench/1"


@dataclass
class Figure:
    """One measured number. `against` names its peer or limit in words (e.g. "bare
    grayscale decode 4.1 ms"; otherwise what it was measured on), `ratio` is the comparison
    with it as the benchmark states it (ours / peer in time, e.g. filter pass / decode; the
    limit's share; the speed-up of 2 workers over 1), `target` a condition such as
    "ratio <= 1.5" or "value < 300", and `meets` whether it holds (evaluated from `target`
    when not given; None without a target)."""

    bench: str
    name: str
    value: float
    unit: str
    against: str = ""
    ratio: float | None = None
    target: str = ""
    meets: bool | None = None

    def __post_init__(self):
        self.value = float(self.value)
        self.ratio = None if self.ratio is None else float(self.ratio)
        if self.meets is None:
            self.meets = meets_target(self.value, self.ratio, self.target)


_TARGET = re.compile(r"^\s*(value|ratio)\s*(<=|>=|<|>)\s*([-+0-9.eE_ ]+)\s*$")
_OPS = {"<=": float.__le__, ">=": float.__ge__, "<": float.__lt__, ">": float.__gt__}


def meets_target(value: float, ratio: float | None, target: str) -> bool | None:
    """Whether `target` ("value|ratio  <, <=, >, >=  number") holds; None without a target.
    A target that does not parse is a bug in the benchmark, so it raises."""
    if not target:
        return None
    m = _TARGET.match(target)
    if not m:
        raise ValueError(f"target must be like 'ratio <= 1.5' or 'value < 300', not {target!r}")
    what, op, limit = m.group(1), m.group(2), float(m.group(3).replace("_", "").replace(" ", ""))
    x = value if what == "value" else ratio
    return None if x is None else _OPS[op](float(x), limit)


def lower_is_better(fig: Figure) -> bool | None:
    """Which way a figure improves: from its target when it has one, else from its unit
    (times go down, rates go up); None when neither says."""
    m = _TARGET.match(fig.target or "")
    if m:
        return m.group(2).startswith("<")
    per, _, unit = fig.unit.partition("/")
    if unit in ("s", "min"):  # images/s, patches/s, /min
        return False
    if per in ("s", "ms", "µs", "us"):  # ms, ms/image, s/camera
        return True
    return None


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (platform's guess elsewhere)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def git_commit() -> str:
    """The checkout's commit (short), with "+changes" when the working tree differs."""

    def git(*args):
        return subprocess.run(
            ["git", *args], cwd=REPO, capture_output=True, text=True, timeout=10
        ).stdout.strip()

    try:
        commit = git("rev-parse", "--short=12", "HEAD")
        dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (commit or "unknown") + ("+changes" if dirty else "")


def machine() -> dict:
    """What the figures depend on: cores, CPU model, torch threads, native bf16, Python,
    host and the git commit."""
    import torch  # here, not at import: the benchmarks that do not need torch stay light

    from trainer.session import native_bf16

    return {
        "cores": os.cpu_count(),
        "cpu": cpu_model(),
        "torch_threads": torch.get_num_threads(),
        "native_bf16": native_bf16(torch.device("cpu")),
        "python": platform.python_version(),
        "host": socket.gethostname(),
        "commit": git_commit(),
    }


def machine_line(m: dict) -> str:
    """The machine dict in one line."""
    return (
        f"machine: {m.get('cores')} cores, {m.get('cpu')}, torch threads "
        f"{m.get('torch_threads')}, native bf16 {'yes' if m.get('native_bf16') else 'no'}, "
        f"Python {m.get('python')}, host {m.get('host')}, commit {m.get('commit')}"
    )


def fmt(x: float | None) -> str:
    """A number with about four significant digits, as the tables show it."""
    if x is None:
        return ""
    a = abs(x)
    if a >= 1000:
        return f"{x:,.0f}".replace(",", " ")
    if a >= 100:
        return f"{x:.1f}"
    if a >= 1:
        return f"{x:.2f}"
    return f"{x:.3g}"


def verdict(meets: bool | None) -> str:
    """yes / NO / blank (no target) for the meets column."""
    return {True: "yes", False: "NO", None: ""}[meets]


def table_rows(figures: list[Figure]) -> list[list[str]]:
    """Header + one row of cells per figure (the summary and docs/benchmarks.md share them)."""
    rows = [["bench", "figure", "value", "against", "ratio", "target", "meets"]]
    for f in figures:
        rows.append(
            [
                f.bench,
                f.name,
                f"{fmt(f.value)} {f.unit}",
                f.against,
                "" if f.ratio is None else f"{fmt(f.ratio)}x",
                f.target,
                verdict(f.meets),
            ]
        )
    return rows


def format_summary(figures: list[Figure], failures: dict[str, str], machine: dict | None) -> str:
    """The summary: a table of every figure (value, peer or limit, ratio, target, whether it
    meets it), the benchmarks that failed, and the machine line."""
    rows = table_rows(figures)
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    missed = [f for f in figures if f.meets is False]
    lines.append(
        f"{len(figures)} figures; targets met: {sum(f.meets is True for f in figures)}, "
        f"missed: {len(missed)}"
        + (f" ({'; '.join(f'{f.bench}: {f.name}' for f in missed)})" if missed else "")
    )
    for name, why in failures.items():
        lines.append(f"FAILED {name}: {why}")
    if machine:
        lines.append(machine_line(machine))
    return "\n".join(lines)


def results_name(when: dt.datetime, host: str, quick: bool = False) -> str:
    """`<YYYY-MM-DD>-<host>.json`; quick runs (written only when asked) end in -quick so the
    docs/benchmarks.md and the comparison never take them for full results."""
    host = re.sub(r"[^A-Za-z0-9_.-]", "_", host)
    return f"{when:%Y-%m-%d}-{host}{'-quick' if quick else ''}.json"


def write_results(
    figures: list[Figure],
    failures: dict[str, str],
    machine: dict,
    folder: str = RESULTS,
    quick: bool = False,
) -> str:
    """Write the figures, failures and machine to `folder/<date>-<host>.json` (a second full
    run on the same day and host replaces the first); returns the path."""
    now = dt.datetime.now().astimezone()
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, results_name(now, machine.get("host") or "host", quick))
    data = {
        "format": FORMAT,
        "when": now.isoformat(timespec="seconds"),
        "quick": quick,
        "machine": machine,
        "failures": failures,
        "figures": [asdict(f) for f in figures],
    }
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(data, f, indent=1, ensure_ascii=False)
        f.write("\n")
    os.replace(tmp, path)
    return path


def load_results(path: str) -> dict:
    """A results file as written by `write_results`, with `figures` as `Figure`s."""
    with open(path) as f:
        data = json.load(f)
    if data.get("format") != FORMAT:
        raise ValueError(f"{path}: not a benchmark results file ({data.get('format')!r})")
    names = {f.name for f in fields(Figure)}
    data["figures"] = [
        Figure(**{k: v for k, v in d.items() if k in names}) for d in data["figures"]
    ]
    return data


def result_files(folder: str = RESULTS) -> list[str]:
    """The full-run results files in `folder`, oldest first (by name: date, then host)."""
    if not os.path.isdir(folder):
        return []
    return [
        os.path.join(folder, n)
        for n in sorted(os.listdir(folder))
        if n.endswith(".json") and not n.endswith("-quick.json")
    ]


def bench_main(
    name: str,
    run: Callable[..., list[Figure]],
    parser: argparse.ArgumentParser,
    options: tuple[str, ...] = (),
    argv: list[str] | None = None,
) -> None:
    """The `main()` of one benchmark: parse `parser` (plus --quick and --json), call
    `run(quick, **options)` with those parsed arguments (its paths and settings), then print
    the summary of its figures and the machine, or, with --json (how `python -m bench`
    collects them from its subprocess, and prints one summary of all), write them to that
    file instead."""
    parser.add_argument(
        "--quick",
        action="store_true",
        help="seconds-long run on tiny generated inputs (what `make test` runs)",
    )
    parser.add_argument(
        "--json", metavar="OUT", help="write the figures to this file (instead of the summary)"
    )
    a = parser.parse_args(argv)
    figures = run(quick=a.quick, **{o: getattr(a, o) for o in options})
    if not a.json:
        print()
        print(format_summary(figures, {}, machine()), flush=True)
    else:
        with open(a.json, "w") as f:
            json.dump({"bench": name, "figures": [asdict(x) for x in figures]}, f)


def stderr(msg: str) -> None:
    """Progress notes go to stderr, so stdout holds the figures alone."""
    print(msg, file=sys.stderr, flush=True)


def engine_overhead(
    base, stage: str, unit: str, count, tmp: str, bench: str, repeats: int = 3
) -> list[Figure]:
    """`stage` on copies of `base` with the local pool and a Dask LocalCluster of the same
    size (2 workers each), both started and warmed up before the clock: the engine's own
    cost per unit. The two alternate (which goes first swaps each round, a pause between:
    a cluster's processes take seconds to go) and each keeps its median of `repeats` runs.
    Skipped, and said so, without the cluster extra."""
    import importlib.util
    import statistics
    import time

    from curator.executors.local import make_executor
    from curator.stages.registry import run_stage
    from curator.store import Store

    if importlib.util.find_spec("distributed") is None:
        print(f"{stage} stage on dask-local:2: skipped (pip install 'amos-curator[cluster]')")
        return []
    specs, times, n = ["local:2", "dask-local:2"], {}, 0
    for rnd in range(repeats):
        order = specs if rnd % 2 == 0 else specs[::-1]
        for spec in order:
            with make_executor(spec=spec) as ex:
                # every worker up with the stage's modules imported (what a first unit pays)
                list(ex.map(_import, [f"curator.stages.{stage}"] * 2 * ex.workers))
                path = os.path.join(tmp, f"{stage}-{spec.replace(':', '-')}-{rnd}.db")
                base.backup(path)
                store = Store(path)
                t0 = time.perf_counter()
                run_stage(store, stage, executor=ex)
                times.setdefault(spec, []).append(time.perf_counter() - t0)
            n = count(store)
            if rnd < repeats - 1 or spec != order[-1]:
                time.sleep(3)  # not after the last
    med = {spec: statistics.median(t) for spec, t in times.items()}
    for spec in specs:
        print(
            f"{stage} stage on {spec:12s} {n / med[spec]:7.3g} {unit}/s ({n} in "
            f"{med[spec]:.2f} s, median of {repeats}, alternating)"
        )
    return [
        Figure(
            bench,
            f"{stage} stage on dask-local:2",
            n / med["dask-local:2"],
            f"{unit}/s",
            f"local:2 {n / med['local:2']:.3g} {unit}/s, same run",
            med["dask-local:2"] / med["local:2"],
            "ratio <= 1.15",
        )
    ]


def _import(module: str) -> None:
    """Import `module` in a worker (the warm-up of `engine_overhead`)."""
    import importlib

    importlib.import_module(module)
