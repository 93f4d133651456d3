"""Imports go one way: curator -> pipeline/trainer; pipeline and trainer never import the
application, the store library or the UI toolkit."""
import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parent.parent
FORBIDDEN = {"pipeline": {"curator", "gradio", "sqlite_utils", "sqlite3", "trainer"},
             "trainer": {"curator", "gradio", "sqlite_utils", "sqlite3"}}


def imported_modules(path: pathlib.Path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module.split(".")[0]


def test_import_direction():
    bad = []
    for package, forbidden in FORBIDDEN.items():
        for path in (ROOT / package).rglob("*.py"):
            bad += [f"{path.relative_to(ROOT)} imports {m}" for m in imported_modules(path)
                    if m in forbidden]
    assert not bad, bad


def test_only_the_store_speaks_sql():
    offenders = []
    for path in (ROOT / "curator").rglob("*.py"):
        if path.parent.name == "store":
            continue
        text = path.read_text()
        if "import sqlite3" in text or ".execute(" in text:
            offenders.append(str(path.relative_to(ROOT)))
    assert not offenders, offenders
