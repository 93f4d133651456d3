"""The generated pages of docs/ match the code (settings from the registry, the architecture
from the package docstrings), and the README stays the front door."""

import pathlib

from curator.cli import docs

ROOT = pathlib.Path(__file__).resolve().parent.parent


def test_generated_pages_are_current():
    assert docs.main(["--check"]) == 0, "run `python -m curator.cli.docs`"


def test_every_stage_and_setting_is_in_the_settings_reference():
    from curator.stages.registry import STAGES
    from pipeline.config import fields_of

    page = (ROOT / "docs" / "settings.md").read_text()
    for name, st in STAGES.items():
        assert f"## `{name}`" in page
        for info in fields_of(st.config):
            assert f"| `{info.path}` |" in page, (name, info.path)


def test_the_readme_is_short_and_its_links_resolve():
    import re

    readme = (ROOT / "README.md").read_text()
    assert readme.count("\n") <= 200
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
            if "://" not in target:
                assert (page.parent / target).exists(), (page.name, target)
