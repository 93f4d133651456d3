"""Run every benchmark, each in its own subprocess, and print one summary.

    python -m bench [--quick] [--only filters,register,...] [--write | --no-write]
                    [--results DIR] [--timeout S] [--jobs N]

Each benchmark runs as `python -m bench.NAME [--quick] --json OUT`, so an import error, a
crash or a hang (past --timeout) of one is recorded as its failure while the others still
run. The summary is a table of every figure with its peer or limit, the ratio, the target and
whether it meets it, then the machine. A full run writes `bench/results/<date>-<host>.json`
(`--no-write` not; a quick run only with `--write`, as `<date>-<host>-quick.json`). The exit
status is 1 when any benchmark failed; a missed target is reported, not a failure.

`--only` takes names of `bench/` modules or dotted module paths (`pkg.mod`), which is how the
tests run a deliberately broken benchmark. `--jobs 2` runs two at a time: for quick checks
only, since benchmarks running side by side slow each other down.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, fields

from bench import BENCHES
from bench.core import REPO, RESULTS, Figure, format_summary, machine, write_results


@dataclass
class Outcome:
    """What one benchmark's subprocess gave: its figures or why it failed, and its output
    (kept when it ran beside others, printed when it ends)."""

    name: str
    figures: list[Figure] = field(default_factory=list)
    failure: str | None = None
    seconds: float = 0.0
    output: str = ""


def module_of(name: str) -> str:
    """`filters` -> `bench.filters`; a dotted name is a module path already."""
    return name if "." in name else f"bench.{name}"


def run_one(name: str, quick: bool, timeout: float, live: bool) -> Outcome:
    """Run one benchmark in a subprocess (its own session, so a hang is killed with every
    process it started) and collect its figures from the --json file it writes."""
    out = Outcome(name)
    env = dict(os.environ)
    # `bench` is not installed: the repository must be importable from any working folder
    env["PYTHONPATH"] = os.pathsep.join(p for p in (REPO, env.get("PYTHONPATH")) if p)
    if live:
        env["PYTHONUNBUFFERED"] = "1"  # progress shows as it happens under make | tee
    with tempfile.TemporaryDirectory() as tmp:
        figures, log = os.path.join(tmp, "figures.json"), os.path.join(tmp, "stdout")
        cmd = [sys.executable, "-m", module_of(name), "--json", figures] + (
            ["--quick"] if quick else []
        )
        tail: list[str] = []
        t0 = time.perf_counter()
        with open(log, "w+") as stdout:
            proc = subprocess.Popen(
                cmd,
                stdout=None if live else stdout,
                stderr=subprocess.PIPE,
                text=True,
                env=env,
                start_new_session=True,
            )

            def pump():  # stderr: shown live (or kept), and its last lines name a failure
                for line in proc.stderr:
                    if live:
                        sys.stderr.write(line)
                        sys.stderr.flush()
                    tail.append(line)
                    del tail[:-200]

            reader = threading.Thread(target=pump, daemon=True)
            reader.start()
            try:
                rc = proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
                rc = None
            reader.join(5)
            out.seconds = time.perf_counter() - t0
            stdout.seek(0)
            out.output = stdout.read() + ("" if live else "".join(tail))
        last = next((line.strip() for line in reversed(tail) if line.strip()), "")
        if rc is None:
            out.failure = f"timed out after {timeout:.0f} s"
        elif rc != 0:
            out.failure = f"exit status {rc}" + (f": {last}" if last else "")
        elif not os.path.exists(figures):
            out.failure = "exited without writing its figures"
        else:
            with open(figures) as f:
                names = {x.name for x in fields(Figure)}
                out.figures = [
                    Figure(**{k: v for k, v in d.items() if k in names})
                    for d in json.load(f)["figures"]
                ]
            if not out.figures:
                out.failure = "gave no figures"
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the benchmarks, print the summary, write the results; 1 if any failed."""
    p = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0])
    p.add_argument(
        "--quick",
        action="store_true",
        help="tiny generated inputs, seconds each (what `make test` runs)",
    )
    p.add_argument("--only", help=f"comma-separated benchmarks (default {','.join(BENCHES)})")
    p.add_argument(
        "--write",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="write the results file (default: full runs do, quick runs do not)",
    )
    p.add_argument(
        "--results",
        default=RESULTS,
        metavar="DIR",
        help="folder of the results files (default bench/results)",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=None,
        help="seconds per benchmark before it counts as hung (quick 180, full 3600)",
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="benchmarks run at a time (more than 1: quick checks only)",
    )
    a = p.parse_args(argv)
    names = [n.strip() for n in (a.only or ",".join(BENCHES)).split(",") if n.strip()]
    timeout = a.timeout or (180 if a.quick else 3600)
    live = a.jobs <= 1

    def one(name: str) -> Outcome:
        if live:
            print(f"\n== {module_of(name)}{' --quick' if a.quick else ''}", flush=True)
        o = run_one(name, a.quick, timeout, live)
        if not live:
            print(
                f"\n== {module_of(name)}{' --quick' if a.quick else ''}\n{o.output.rstrip()}",
                flush=True,
            )
        print(
            f"-- {name}: {'FAILED, ' + o.failure if o.failure else 'ok'} ({o.seconds:.1f} s)",
            flush=True,
        )
        return o

    with ThreadPoolExecutor(max(1, a.jobs)) as pool:
        outcomes = list(pool.map(one, names))
    figures = [f for o in outcomes for f in o.figures]
    failures = {o.name: o.failure for o in outcomes if o.failure}
    m = machine()
    print(
        "\nsummary"
        + (" (quick sizes: the figures only show that the benchmarks run)" if a.quick else "")
    )
    print(format_summary(figures, failures, m))
    print("ran: " + ", ".join(f"{o.name} {o.seconds:.1f} s" for o in outcomes))
    if a.write if a.write is not None else not a.quick:
        path = write_results(figures, failures, m, a.results, quick=a.quick)
        print(
            f"results: {os.path.relpath(path)}; `python -m bench.readme` puts them in the "
            "docs/benchmarks.md, `make bench-compare` compares them with the previous file"
        )
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
