"""Typed stage configs as data: to/from plain dicts, `section.field=value` overrides, and a
printable description that reuses the one-line comments written beside each default.
"""
from __future__ import annotations

import dataclasses
import hashlib
import inspect
import json
import re
import typing
from typing import Any

class ConfigError(ValueError):
    """A setting that does not exist or a value of the wrong type."""


_COMMENT = re.compile(r"^\s+(\w+)\s*:[^=]+=.*?#\s*(.+)$")


def to_dict(cfg: Any) -> dict:
    """A config dataclass (nested) as a JSON-ready dict."""
    return dataclasses.asdict(cfg)


def from_dict(cls: type, data: dict) -> Any:
    """Build config `cls` from a (possibly partial, nested) dict; unknown keys are an error."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ConfigError(f"unknown {cls.__name__} setting(s): {', '.join(sorted(unknown))}; "
                         f"known: {', '.join(sorted(names))}")
    kwargs = {}
    for key, value in data.items():
        kind = hints[key]
        if dataclasses.is_dataclass(kind):
            kwargs[key] = from_dict(kind, value) if isinstance(value, dict) else value
        elif kind is tuple or typing.get_origin(kind) is tuple:
            kwargs[key] = tuple(value)
        else:
            kwargs[key] = value
    return cls(**kwargs)


def _parse(text: str, kind: Any) -> Any:
    if kind is bool:
        if text.lower() in ("1", "true", "yes", "on"):
            return True
        if text.lower() in ("0", "false", "no", "off"):
            return False
        raise ConfigError(f"not a boolean: {text!r}")
    if kind in (int, float, str):
        return kind(text)
    return json.loads(text)


def apply_overrides(cfg: Any, overrides: list[str]) -> Any:
    """Return `cfg` with `path.to.field=value` overrides applied (values parsed by type)."""
    data = to_dict(cfg)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override must look like name=value, got {item!r}")
        path, text = item.split("=", 1)
        keys = path.strip().split(".")
        cls, node = type(cfg), data
        for key in keys[:-1]:
            hints = typing.get_type_hints(cls)
            if key not in hints or not dataclasses.is_dataclass(hints[key]):
                raise ConfigError(f"unknown setting section {key!r} in {path!r}")
            cls, node = hints[key], node[key]
        hints = typing.get_type_hints(cls)
        if keys[-1] not in hints:
            raise ConfigError(f"unknown setting {path!r}; see `amos-curator config`")
        try:
            node[keys[-1]] = _parse(text.strip(), hints[keys[-1]])
        except (ValueError, json.JSONDecodeError) as exc:
            raise ConfigError(f"bad value for {path}: {text!r} ({exc})") from None
    try:
        return from_dict(type(cfg), data)
    except ValueError as exc:  # a config's own validation (__post_init__)
        raise ConfigError(str(exc)) from None


def comments(cls: type) -> dict[str, str]:
    """The `# comment` written after each field default in the class source."""
    try:
        source = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    return {m.group(1): m.group(2).strip() for m in map(_COMMENT.match, source.splitlines()) if m}


def describe(cfg: Any, prefix: str = "") -> list[str]:
    """Lines `name = value  # comment` for every field, nested sections dotted."""
    notes = comments(type(cfg))
    lines = []
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            lines += describe(value, f"{prefix}{f.name}.")
        else:
            note = f"  # {notes[f.name]}" if f.name in notes else ""
            lines.append(f"{prefix}{f.name} = {json.dumps(value)}{note}")
    return lines


def fingerprint(cfg: Any) -> str:
    """Short hash of a config's resolved values, or of any JSON-able value (stored with
    results to detect stale ones)."""
    data = to_dict(cfg) if dataclasses.is_dataclass(cfg) else cfg
    text = json.dumps(data, sort_keys=True)
    return hashlib.sha1(text.encode()).hexdigest()[:12]
