"""Text that comes from files and people (camera folder names, reasons, notes, reviewer
names), made safe to show: markup in it is displayed as written, never rendered."""

from __future__ import annotations

import html
import re

_MARKDOWN = re.compile(r"([\\`*_\[\]#|~])")


def md_text(value) -> str:
    """`value` as literal text inside Markdown: camera folder names, reasons and notes come
    from files and people, so markup in them is shown, never rendered (Gradio's sanitiser
    would only strip it)."""
    return _MARKDOWN.sub(r"\\\1", html.escape(str(value), quote=False))
