"""The change per figure between two results files (default: the last two in bench/results).

    python -m bench.compare [OLD.json NEW.json] [--results DIR]

Per figure: the old and the new value, the change in %, whether that is better or worse
(from the figure's target, else its unit: times go down, rates go up), and whether it meets
its target in each. Figures present in only one file are listed as new or gone.
"""

from __future__ import annotations

import argparse
import os
import sys

from bench.core import RESULTS, Figure, fmt, load_results, lower_is_better, result_files, verdict


def compare(old: dict, new: dict) -> str:
    """The comparison table of two loaded results (`load_results`)."""
    before = {(f.bench, f.name): f for f in old["figures"]}
    after = {(f.bench, f.name): f for f in new["figures"]}
    rows = [["bench", "figure", "old", "new", "change", "", "meets"]]
    for key in list(before) + [k for k in after if k not in before]:
        o, n = before.get(key), after.get(key)
        ref: Figure = n or o
        cells = [
            ref.bench,
            ref.name,
            f"{fmt(o.value)} {o.unit}" if o else "(new)",
            f"{fmt(n.value)} {n.unit}" if n else "(gone)",
        ]
        if o and n and o.value:
            change = (n.value - o.value) / abs(o.value)
            lower = lower_is_better(ref)
            way = (
                ""
                if lower is None or abs(change) < 0.005
                else ("better" if (change < 0) == lower else "worse")
            )
            cells += [f"{change:+.1%}", way]
        else:
            cells += ["", ""]
        cells.append(
            f"{verdict(o.meets) if o else '-'} -> {verdict(n.meets) if n else '-'}"
            if (o and o.target) or (n and n.target)
            else ""
        )
        rows.append(cells)
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    for name, why in new.get("failures", {}).items():
        lines.append(f"FAILED in the new run: {name}: {why}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Print the comparison of two results files; 0 also when there are fewer than two."""
    p = argparse.ArgumentParser(prog="python -m bench.compare", description=__doc__.splitlines()[0])
    p.add_argument("files", nargs="*", metavar="FILE", help="OLD and NEW results files")
    p.add_argument(
        "--results",
        default=RESULTS,
        metavar="DIR",
        help="folder whose last two files are compared (default bench/results)",
    )
    a = p.parse_args(argv)
    if a.files and len(a.files) != 2:
        p.error("give two results files (OLD NEW) or none")
    files = a.files or result_files(a.results)[-2:]
    if len(files) < 2:
        print(
            f"nothing to compare: {len(files)} results file(s) in "
            f"{os.path.relpath(a.results)} (each full `make bench` writes one)"
        )
        return 0
    old, new = (load_results(f) for f in files)
    print(
        f"{os.path.basename(files[0])} ({old.get('machine', {}).get('commit')}) -> "
        f"{os.path.basename(files[1])} ({new.get('machine', {}).get('commit')})"
    )
    print(compare(old, new))
    return 0


if __name__ == "__main__":
    sys.exit(main())
