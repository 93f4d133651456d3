"""The benchmarks cannot rot: every one runs at its quick size here, a broken one fails the
run, and the table of docs/benchmarks.md and the comparison come from the results files."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap

import pytest

from bench import BENCHES, compare, readme
from bench.core import Figure, format_summary, load_results, meets_target, write_results

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MACHINE = {
    "cores": 2,
    "cpu": "Test CPU",
    "torch_threads": 2,
    "native_bf16": False,
    "python": "3.11",
    "host": "testhost",
    "commit": "abc123",
}


def bench_cli(*args, env=None, timeout=240):
    return subprocess.run(
        [sys.executable, "-m", "bench", *args],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def summary_rows(stdout: str) -> list[list[str]]:
    """The words of each line after the summary table's header."""
    tail = stdout[stdout.rindex("\nsummary") :].splitlines()
    start = next(i for i, line in enumerate(tail) if line.startswith("---")) + 1
    return [line.split() for line in tail[start:] if line.strip()]


def test_every_benchmark_runs_at_its_quick_size():
    # two at a time: the quick figures only show that each benchmark still runs
    r = bench_cli("--quick", "--no-write", "--jobs", "2")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    rows = summary_rows(r.stdout)
    assert set(BENCHES) <= {row[0] for row in rows}, r.stdout[-3000:]
    assert "FAILED" not in r.stdout
    assert any(
        line.startswith("machine: ")
        and " cores, " in line
        and "native bf16" in line
        and "commit " in line
        for line in r.stdout.splitlines()
    )


def test_a_broken_benchmark_fails_the_run_and_the_others_still_report(tmp_path):
    pkg = tmp_path / "brokenbench"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "good.py").write_text(
        textwrap.dedent("""
        import argparse
        from bench.core import Figure, bench_main
        def run(quick=False):
            return [Figure("good", "the answer", 42, "ms", "limit 50 ms", 0.84, "value < 50")]
        bench_main("good", run, argparse.ArgumentParser())
    """)
    )
    (pkg / "broken.py").write_text("import no_such_module_in_bench_test\n")
    (pkg / "hangs.py").write_text("import time\ntime.sleep(600)\n")
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    r = bench_cli(
        "--quick",
        "--no-write",
        "--timeout",
        "3",
        "--jobs",
        "3",
        "--only",
        "brokenbench.good,brokenbench.broken,brokenbench.hangs",
        env=env,
    )
    assert r.returncode == 1, r.stdout + r.stderr
    assert (
        "FAILED brokenbench.broken: exit status 1: ModuleNotFoundError: No module named "
        "'no_such_module_in_bench_test'"
    ) in r.stdout
    assert "FAILED brokenbench.hangs: timed out after 3 s" in r.stdout
    assert summary_rows(r.stdout)[0][:5] == ["good", "the", "answer", "42.00", "ms"]


def test_targets_summary_and_results_round_trip(tmp_path):
    assert meets_target(1.2, 0.8, "value < 1.5") and not meets_target(1.2, 1.6, "ratio <= 1.5")
    assert meets_target(60_000, None, "value >= 50000") and meets_target(3, None, "") is None
    with pytest.raises(ValueError):
        meets_target(1, None, "fast enough")
    figs = [
        Figure("filters", "filter pass", 2.0, "ms", "bare decode 1.5 ms", 1.33, "ratio <= 1.5"),
        Figure("patches", "cutting", 40_000, "patches/s", target="value >= 50000"),
    ]
    text = format_summary(figs, {"app": "exit status 1: boom"}, MACHINE)
    assert "1.33x" in text and "yes" in text and "NO" in text
    assert "FAILED app: exit status 1: boom" in text and "machine: 2 cores, Test CPU" in text
    path = write_results(figs, {}, MACHINE, str(tmp_path))
    assert os.path.basename(path).endswith("-testhost.json")
    assert load_results(path)["figures"] == figs


def results_file(folder, name, figures, machine=MACHINE):
    path = write_results(figures, {}, machine, str(folder / "tmp"))
    os.makedirs(folder, exist_ok=True)
    shutil.move(path, folder / name)
    return str(folder / name)


def test_readme_section_comes_from_the_latest_results(tmp_path, capsys):
    results = tmp_path / "results"
    md = tmp_path / "benchmarks.md"
    md.write_text(
        f"# Title\n\nhand-written 1.52 ms\n\n{readme.BEGIN}\nold table\n{readme.END}\n\n## Layout\n"
    )
    args = ["--page", str(md), "--results", str(results)]
    assert readme.main(["--check", *args]) == 0  # no results file: nothing to check
    results_file(results, "2024-01-01-testhost.json", [Figure("filters", "old", 9, "ms")])
    results_file(
        results,
        "2024-02-01-testhost.json",
        [Figure("filters", "filter pass", 2.0, "ms", "bare decode 1.5 ms", 1.33, "ratio <= 1.5")],
    )
    assert readme.main(["--check", *args]) == 1  # stale
    assert readme.main(args) == 0
    text = md.read_text()
    assert text.startswith("# Title\n\nhand-written 1.52 ms\n") and text.endswith("## Layout\n")
    assert "old table" not in text and "| filters | filter pass | 2.00 ms |" in text
    assert "2024-02-01-testhost.json" in text and "| old |" not in text
    assert readme.main(["--check", *args]) == 0
    section = readme.render(
        json.load(open(results / "2024-02-01-testhost.json")), "2024-02-01-testhost.json"
    )
    assert section in text and "commit abc123" in section
    capsys.readouterr()


def test_readme_check_passes_on_docs_benchmarks_md():
    assert readme.main(["--check"]) == 0


def test_compare_prints_the_change_per_figure(tmp_path, capsys):
    results = tmp_path / "results"
    results_file(
        results,
        "2024-01-01-testhost.json",
        [
            Figure("filters", "filter pass", 2.0, "ms", target="value < 2.1"),
            Figure("patches", "cutting", 50_000, "patches/s"),
            Figure("app", "gone", 1, "ms"),
        ],
    )
    results_file(
        results,
        "2024-01-02-testhost.json",
        [
            Figure("filters", "filter pass", 2.2, "ms", target="value < 2.1"),
            Figure("patches", "cutting", 55_000, "patches/s"),
            Figure("app", "new", 1, "ms"),
        ],
    )
    assert compare.main(["--results", str(results)]) == 0
    out = capsys.readouterr().out
    lines = {" ".join(line.split()[:2]): line for line in out.splitlines()}
    assert "+10.0%" in lines["filters filter"] and "worse" in lines["filters filter"]
    assert "yes -> NO" in lines["filters filter"]
    assert "+10.0%" in lines["patches cutting"] and "better" in lines["patches cutting"]
    assert "(gone)" in lines["app gone"] and "(new)" in lines["app new"]
    assert compare.main(["--results", str(tmp_path / "none")]) == 0
    assert "nothing to compare" in capsys.readouterr().out
