"""The house rules DESIGN.md states, checked on the source: imports go one way
(curator -> pipeline/trainer), no import cycles, SQL only inside `curator/store/`, one stage
registry read by CLI, jobs and UI, small modules and functions."""

import ast
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGES = ("curator", "pipeline", "trainer")
FORBIDDEN = {
    "pipeline": {"curator", "gradio", "sqlite_utils", "sqlite3", "trainer"},
    "trainer": {"curator", "gradio", "sqlite_utils", "sqlite3"},
}
SQL = re.compile(r"\b(SELECT|INSERT|UPDATE|DELETE)\b")
# Functions allowed past 100 formatted lines, each with the reason (docs/architecture.md).
LONG_FUNCTIONS = {
    "curator/app/views_page.py:build_review",  # one Gradio layout + its wiring, top to bottom
    "curator/app/jobs_page.py:build_train",  # the same for the Train tab
    "trainer/train.py:_run",  # the training loop, read top to bottom
}
# Modules allowed past 600 formatted lines, each with the reason (none today).
BIG_MODULES: dict[str, str] = {}


def sources(*packages: str):
    for package in packages:
        yield from sorted((ROOT / package).rglob("*.py"))


def imported_modules(path: pathlib.Path, top_only: bool = True):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name.split(".")[0] if top_only else a.name
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module.split(".")[0] if top_only else node.module


def test_import_direction():
    bad = []
    for package, forbidden in FORBIDDEN.items():
        for path in sources(package):
            bad += [
                f"{path.relative_to(ROOT)} imports {m}"
                for m in imported_modules(path)
                if m in forbidden
            ]
    assert not bad, bad


def test_trainer_uses_only_the_formats_and_dialect_of_pipeline():
    from trainer import PIPELINE_IMPORTS

    allowed = set(PIPELINE_IMPORTS)
    bad = [
        f"{p.relative_to(ROOT)} imports {m}"
        for p in sources("trainer")
        for m in imported_modules(p, top_only=False)
        if m.startswith("pipeline") and m not in allowed
    ]
    assert not bad, bad


def _module_name(path: pathlib.Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _imports(path: pathlib.Path, modules: dict) -> set[str]:
    """The project modules `path` imports anywhere: at the top, or inside a function (a lazy
    import is still a dependency: it runs the other module, and a cycle through it is one)."""
    deps = set()
    for node in ast.walk(ast.parse(path.read_text())):
        targets = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            # `from pkg import mod` depends on pkg.mod; `from mod import name` on mod
            subs = [f"{node.module}.{a.name}" for a in node.names]
            targets = [t for t in subs if t in modules] or [node.module]
        deps |= {t for t in targets if t in modules}
    return deps


def test_no_import_cycles():
    """Imports between the project's modules, lazy ones included, form no cycle."""
    modules = {_module_name(p): p for p in sources(*PACKAGES)}
    graph = {}
    for name, path in modules.items():
        # a package's own submodules importing it back is how Python packages work
        graph[name] = {
            t for t in _imports(path, modules) if t != name and not name.startswith(t + ".")
        }
    state: dict[str, int] = {}

    def visit(n, trail):
        state[n] = 1
        for d in sorted(graph[n]):
            if state.get(d) == 1:
                raise AssertionError("import cycle: " + " -> ".join(trail + [n, d]))
            if d not in state:
                visit(d, trail + [n])
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n, [])


def test_no_module_imports_private_names_of_another():
    """`from x import _name` reaches into another module's insides (tests may)."""
    bad = []
    for path in sources(*PACKAGES, "bench"):
        for node in ast.walk(ast.parse(path.read_text())):
            if (
                isinstance(node, ast.ImportFrom)
                and node.level == 0
                and node.module
                and node.module.split(".")[0] in (*PACKAGES, "bench")
            ):
                bad += [
                    f"{path.relative_to(ROOT)}: {node.module}.{a.name}"
                    for a in node.names
                    if a.name.startswith("_")
                ]
    assert not bad, bad


def _package_dirs():
    for package in PACKAGES:
        yield from sorted(p.parent for p in (ROOT / package).rglob("__init__.py"))


def test_every_package_docstring_names_each_of_its_modules():
    """A package's `__init__` docstring is its table of contents: one line per module."""
    missing = []
    for d in _package_dirs():
        doc = ast.get_docstring(ast.parse((d / "__init__.py").read_text())) or ""
        for p in sorted(d.iterdir()):
            name = p.stem if p.suffix == ".py" else p.name
            is_module = p.suffix == ".py" or (p / "__init__.py").exists()
            if is_module and not name.startswith("__") and f"`{name}`" not in doc:
                missing.append(f"{d.relative_to(ROOT)}: `{name}`")
    assert not missing, missing


def test_siblings_sharing_a_prefix_are_a_package():
    """Three or more modules named `x.py`, `x_a.py`, `x_b.py` ... are a family: `x/`."""
    crowded = []
    for d in _package_dirs():
        prefixes: dict[str, int] = {}
        for p in d.glob("*.py"):
            if not p.name.startswith("__"):
                prefix = p.stem.split("_")[0]
                prefixes[prefix] = prefixes.get(prefix, 0) + 1
        crowded += [f"{d.relative_to(ROOT)}/{k}_*" for k, n in prefixes.items() if n >= 3]
    assert not crowded, crowded


def test_only_the_store_speaks_sql():
    offenders = []
    for path in [*sources("curator"), *sorted((ROOT / "bench").glob("*.py"))]:
        if path.parent.name == "store":
            continue
        text = path.read_text()
        if "import sqlite3" in text or ".execute(" in text or SQL.search(text) or ".rows(" in text:
            offenders.append(str(path.relative_to(ROOT)))
    assert not offenders, offenders


def test_modules_are_split_by_meaning_not_packed_to_a_size():
    """Sizes are measured on formatted code (`ruff format --check` runs in `make lint`): a
    module past 400 lines asks whether it is still one idea (a warning names it), past 600 it
    fails unless listed with the reason in BIG_MODULES; a function past 100 lines the same,
    with LONG_FUNCTIONS."""
    import warnings

    big = []
    for path in sources(*PACKAGES):
        rel = str(path.relative_to(ROOT))
        text = path.read_text()
        n = text.count("\n")
        if n > 600 and rel not in BIG_MODULES:
            big.append(f"{rel}: {n} lines")
        elif n > 400:
            warnings.warn(f"{rel}: {n} formatted lines; is it still one idea?", stacklevel=1)
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > 100 and f"{rel}:{node.name}" not in LONG_FUNCTIONS:
                    big.append(f"{rel}:{node.name}: {length} lines")
    assert not big, big


def test_one_list_of_stages():
    """CLI verbs, job kinds and the Jobs tab's stages all come from the registry."""
    from curator import jobs
    from curator.app import jobs as app_jobs
    from curator.cli.main import build_parser
    from curator.stages.registry import STAGES

    assert list(STAGES) == [
        "ingest",
        "filter",
        "cluster",
        "embed",
        "views",
        "register",
        "places",
        "export",
        "train",
        "subsets",
    ]
    assert tuple(STAGES) == jobs.KINDS
    assert tuple(n for n in STAGES if n != "train") == app_jobs.STAGE_KINDS
    verbs = set(build_parser()._subparsers._group_actions[0].choices)
    assert set(STAGES) <= verbs
    text = "\n".join(p.read_text() for p in sources("curator") if p.parent.name != "stages")
    for name in ("ingest", "cluster", "register"):  # no second list spelled out elsewhere
        assert not re.search(rf'\(\s*"{name}",\s*"', text), name


# tables written by a second store module, and why
SHARED_TABLES = {
    # the review module replays the decisions log into a view's review state (status,
    # split, reason) and its members' drops; the pipeline module writes the rest
    ("views", "review.py"),
    ("view_images", "review.py"),
}


def test_one_store_module_writes_each_table():
    """Each table has one owner in `curator/store/` (migrations aside); another module that
    must change it calls the owner's helper, so a table's rules live in one place."""
    writes = {}
    pattern = re.compile(
        r'db\["(\w+)"\]\.(?:insert|upsert|update|delete)|'
        r"(?:INSERT(?: OR \w+)? INTO|UPDATE|DELETE FROM)\s+(\w+)"
    )
    for path in sorted((ROOT / "curator/store").glob("*.py")):
        if path.name == "schema.py":
            continue
        for m in pattern.finditer(path.read_text()):
            table = m.group(1) or m.group(2)
            if (table, path.name) not in SHARED_TABLES:
                writes.setdefault(table, set()).add(path.name)
    shared = {t: sorted(w) for t, w in writes.items() if len(w) > 1}
    assert not shared, shared
    assert {"views", "images", "decisions", "stage_state", "jobs"} <= set(writes)


PROGRESS_CALLS = ("stage_summaries", "stage_version", "record_stage_run", "_mark_done")


def test_stage_names_are_written_once():
    """A stage's name is spelled once: in its `Stage(...)`, or, for the stages whose progress
    the store records, in `curator/store/results.py`; every progress call and SQL statement
    takes the name from there, so renaming a stage cannot silently break resume."""
    from curator.stages.registry import STAGES

    names = set(STAGES)
    bad = []
    for path in [*sources("curator"), *sorted((ROOT / "bench").glob("*.py"))]:
        rel = str(path.relative_to(ROOT))
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.Call):
                continue
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            args = node.args[:2] if name == "_mark_done" else node.args[:1]
            if name in PROGRESS_CALLS and any(
                isinstance(a, ast.Constant) and a.value in names for a in args
            ):
                bad.append(f"{rel}:{node.lineno}: {name}({args[-1].value!r})")
            if name == "execute" and any(
                isinstance(a, ast.Constant)
                and isinstance(a.value, str)
                and re.search(r"stage\s*(=|IN)\s*\(?\s*'", a.value)
                for a in node.args[:1]
            ):
                bad.append(f"{rel}:{node.lineno}: a stage name inside SQL")
    assert not bad, bad
    stored = (ROOT / "curator/store/results.py").read_text()
    for st in STAGES.values():  # the store's names and the registry's agree
        if f'"{st.name}"' in stored:
            assert re.search(rf'^[A-Z]+_STAGE = "{st.name}"$', stored, re.M), st.name


@pytest.mark.parametrize("literal", ["96", "32"])
def test_patch_and_input_sizes_are_named_once(literal):
    """The patch side (96) and the network input (32) are constants, not literals in code."""
    allowed = {"pipeline/patches.py", "trainer/architectures.py"}
    bad = []
    for path in sources(*PACKAGES):
        rel = str(path.relative_to(ROOT))
        for node in ast.walk(ast.parse(path.read_text())):
            if (
                isinstance(node, ast.Constant)
                and node.value == int(literal)
                and type(node.value) is int
                and rel not in allowed
                and _is_size_use(path, node)
            ):
                bad.append(f"{rel}:{node.lineno}")
    assert not bad, bad


def _is_size_use(path: pathlib.Path, node: ast.Constant) -> bool:
    """A literal that sits in a shape-like context (a reshape, a shape tuple, a compare with
    .shape), as opposed to e.g. a batch size default."""
    line = path.read_text().splitlines()[node.lineno - 1]
    return bool(re.search(r"reshape|shape|\(\s*\w+,\s*1,\s*\d+,\s*\d+\)|, 1, 96|, 1, 32", line))
