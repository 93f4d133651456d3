"""The one config dialect of every layer (pipeline, trainer, curator).

A config is a frozen dataclass whose defaults are the thesis' values, each field with a
one-line `# comment` (its description) and, where it has them, limits declared with
`setting(default, lo=..., hi=..., choices=..., slider=...)`. From that one declaration come:

- `from_dict(cls, data)`: typed construction from JSON-like data; unknown keys, wrong types,
  non-finite numbers, values outside the limits and unknown choices are a `ConfigError` that
  names the setting (`thresholds.min_lap_var`);
- `override(cfg, ["a.b=value", ...])`: the CLI's `--set`, values parsed by the field's type;
- `describe(cfg)` / `fields_of(cls)`: the printable listing and the metadata UI controls read;
- `load(cls, name_or_file, presets, overrides)`: named presets (JSON files) and config files;
- `fingerprint(cfg)`: a short hash stored with results to recognise stale ones.

This module imports nothing but the standard library, so any layer may use it.
"""

from __future__ import annotations

import dataclasses
import glob
import hashlib
import json
import math
import os
import stat
import typing
from dataclasses import dataclass
from typing import Any


class ConfigError(ValueError):
    """A setting that does not exist, a value of the wrong type or out of its range."""


def setting(
    default: Any = dataclasses.MISSING,
    *,
    lo: float | None = None,
    hi: float | None = None,
    choices: tuple | None = None,
    slider: tuple[float, float, float] | None = None,
    factory: Any = dataclasses.MISSING,
    about: str = "",
) -> Any:
    """A dataclass field with limits: `lo <= value <= hi`, `value in choices`; `slider`
    (min, max, step) is the range a UI offers when it differs from the valid one; `about`
    is the one line that `config`, the Jobs tab and docs/settings.md show beside it."""
    meta = {
        k: v
        for k, v in (("lo", lo), ("hi", hi), ("choices", choices), ("slider", slider))
        if v is not None
    }
    meta["about"] = about
    if factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def section(cls: type, about: str = "") -> Any:
    """A nested config section with its own defaults (`about`: what it is for here)."""
    return dataclasses.field(default_factory=cls, metadata={"about": about})


def about(f: dataclasses.Field) -> str:
    """The one-line description declared with a field (`setting(..., about=...)`)."""
    return f.metadata.get("about", "")


@dataclass(frozen=True)
class FieldInfo:
    """What a UI or a listing needs to know about one setting."""

    path: str  # dotted name, e.g. thresholds.min_lap_var
    kind: Any  # the annotated type
    default: Any
    about: str  # the one line declared with the setting
    lo: float | None = None
    hi: float | None = None
    choices: tuple | None = None
    slider: tuple | None = None


def to_dict(cfg: Any) -> dict:
    """A config dataclass (nested) as a JSON-ready dict (tuples become lists in JSON)."""
    return dataclasses.asdict(cfg)


def _type_name(kind: Any) -> str:
    return getattr(kind, "__name__", str(kind))


def _check_limits(path: str, value: Any, meta: typing.Mapping) -> None:
    if "choices" in meta and value not in meta["choices"]:
        raise ConfigError(
            f"{path} must be one of {', '.join(map(str, meta['choices']))}, got {value!r}"
        )
    if "lo" in meta and value < meta["lo"]:
        raise ConfigError(f"{path} must be at least {meta['lo']}, got {value!r}")
    if "hi" in meta and value > meta["hi"]:
        raise ConfigError(f"{path} must be at most {meta['hi']}, got {value!r}")


def _coerce(path: str, kind: Any, value: Any) -> Any:
    """`value` as type `kind`, or a ConfigError naming `path`."""
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if dataclasses.is_dataclass(kind):
        short = getattr(kind, "shorthand", None)  # e.g. a dataset given as its path alone
        if short and isinstance(value, str):
            value = {short: value}
        if not isinstance(value, dict):
            raise ConfigError(f"{path} must be a section (a JSON object), got {value!r}")
        return from_dict(kind, value, path + ".")
    if origin is tuple:
        if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path} must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(f"{path}[{i}]", args[0], v) for i, v in enumerate(value))
        if args and len(args) != len(value):
            raise ConfigError(f"{path} must have {len(args)} values, got {value!r}")
        return tuple(_coerce(f"{path}[{i}]", a, v) for i, (a, v) in enumerate(zip(args, value)))
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path} must be true or false, got {value!r}")
        return value
    if kind is int:
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or not float(value).is_integer()
        ):
            raise ConfigError(f"{path} must be a whole number, got {value!r}")
        return int(value)
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{path} must be a finite number, got {value!r}")
        return float(value)
    if kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path} must be text, got {value!r}")
        return value
    raise ConfigError(f"{path}: settings of type {_type_name(kind)} are not supported")


def from_dict(cls: type, data: dict, prefix: str = "") -> Any:
    """Build config `cls` from a (partial, nested) dict; keys starting with `_` are comments.
    Every value is checked against its field's type and limits."""
    if not isinstance(data, dict):
        raise ConfigError(
            f"{prefix.rstrip('.') or cls.__name__} must be a JSON object, got {data!r}"
        )
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    data = {k: v for k, v in data.items() if not str(k).startswith("_")}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"unknown setting(s) {', '.join(prefix + k for k in unknown)}; "
            f"known: {', '.join(prefix + k for k in sorted(fields))}"
        )
    kwargs = {}
    for key, value in data.items():
        kwargs[key] = _coerce(prefix + key, hints[key], value)
        _check_limits(prefix + key, kwargs[key], fields[key].metadata)
    try:
        return cls(**kwargs)
    except ValueError as exc:  # a config's own cross-field checks (__post_init__)
        raise ConfigError(str(exc)) from None


def _parse_text(text: str, kind: Any) -> Any:
    """A `--set` value typed by the field: words for booleans, JSON for lists and sections,
    the bare text for strings."""
    if kind is bool:
        words = {
            "1": True,
            "true": True,
            "yes": True,
            "on": True,
            "0": False,
            "false": False,
            "no": False,
            "off": False,
        }
        if text.lower() not in words:
            raise ConfigError(f"not a boolean: {text!r}")
        return words[text.lower()]
    if kind is str:
        return text
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        raise ConfigError(f"not a {_type_name(kind)}: {text!r}") from None


def override(cfg: Any, items: typing.Sequence[str]) -> Any:
    """`cfg` with `path.to.field=value` overrides applied and checked like `from_dict`."""
    data = to_dict(cfg)
    for item in items:
        path, sep, text = item.partition("=")
        if not sep:
            raise ConfigError(f"override must look like name=value, got {item!r}")
        keys = path.strip().split(".")
        cls, node = type(cfg), data
        for depth, key in enumerate(keys):
            hints = typing.get_type_hints(cls)
            if key not in hints:
                raise ConfigError(f"unknown setting {path.strip()!r}; see `amos-curator config`")
            if depth == len(keys) - 1:
                try:
                    node[key] = _parse_text(text.strip(), hints[key])
                except ConfigError as exc:
                    raise ConfigError(f"bad value for {path.strip()}: {exc}") from None
            elif dataclasses.is_dataclass(hints[key]):
                cls, node = hints[key], node[key]
            else:
                raise ConfigError(f"{key!r} in {path.strip()!r} is not a section")
    return from_dict(type(cfg), data)


def fields_of(cls: type, prefix: str = "") -> list[FieldInfo]:
    """Every leaf setting of `cls` (nested sections flattened, dotted)."""
    hints, out = typing.get_type_hints(cls), []
    defaults = cls()
    for f in dataclasses.fields(cls):
        kind = hints[f.name]
        if dataclasses.is_dataclass(kind):
            out += fields_of(kind, f"{prefix}{f.name}.")
        else:
            out.append(
                FieldInfo(
                    prefix + f.name,
                    kind,
                    getattr(defaults, f.name),
                    about(f),
                    **{k: v for k, v in f.metadata.items() if k != "about"},
                )
            )
    return out


def field_info(cls: type, path: str) -> FieldInfo:
    """The FieldInfo of one dotted setting of `cls`."""
    for info in fields_of(cls):
        if info.path == path:
            return info
    raise ConfigError(f"unknown setting {path!r}")


def describe(cfg: Any, prefix: str = "") -> list[str]:
    """Lines `name = value  # about` for every field, nested sections dotted."""
    lines = []
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            lines += describe(value, f"{prefix}{f.name}.")
        else:
            note = f"  # {about(f)}" if about(f) else ""
            shown = json.dumps(
                to_dict(value)
                if dataclasses.is_dataclass(value)
                else [to_dict(v) if dataclasses.is_dataclass(v) else v for v in value]
                if isinstance(value, tuple)
                else value
            )
            lines.append(f"{prefix}{f.name} = {shown}{note}")
    return lines


def fingerprint(obj: Any) -> str:
    """Short hash of a config's resolved values, or of any JSON-able value."""
    data = to_dict(obj) if dataclasses.is_dataclass(obj) else obj
    text = json.dumps(data, sort_keys=True)
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def presets_in(folder: str) -> dict[str, str]:
    """Named configs shipped in `folder` (name -> JSON file)."""
    return {
        os.path.splitext(os.path.basename(p))[0]: p
        for p in sorted(glob.glob(os.path.join(folder, "*.json")))
    }


CONFIG_MAX_BYTES = 1 << 20  # a config file is a few kB; more is not one


def read_json(
    path: str, max_bytes: int = CONFIG_MAX_BYTES, what: str = "config file", expect: str = ""
) -> dict:
    """A JSON file (a config, by default) as a dict; a ConfigError, never a traceback or a
    hang, when it is missing, no regular file (a FIFO, `/dev/zero`), larger than
    `max_bytes`, not UTF-8, not JSON, nested too deep, or holds an integer too long."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:  # "no config file X": the message people grep for
        raise ConfigError(f"no {what} {path} (cannot read it)") from None
    except OSError as exc:
        raise ConfigError(f"cannot read the {what} {path}: {exc.strerror}") from None
    with os.fdopen(fd, "rb") as f:
        if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
            raise ConfigError(f"the {what} {path} is not a regular file")
        raw = f.read(max_bytes + 1)
    if len(raw) > max_bytes:
        raise ConfigError(f"the {what} {path} is larger than {max_bytes} bytes")
    try:
        data = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(f"the {what} {path} is not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path} is not JSON: {exc}") from None
    except (RecursionError, ValueError) as exc:  # nesting too deep; an integer too long
        raise ConfigError(f"the {what} {path} cannot be read: {str(exc)[:200]}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path} must hold a JSON object{expect}")
    return data


def load(
    cls: type,
    source: str | None = None,
    presets: dict[str, str] | None = None,
    overrides: typing.Sequence[str] = (),
) -> Any:
    """A config from a preset name or a JSON file (or the defaults when `source` is None),
    then `override`s applied."""
    presets = presets or {}
    # only a regular file shadows a preset: `--preset demo` next to a `demo/` folder (the
    # Makefile's own layout) is the preset
    if source is None:
        cfg = cls()
    elif not os.path.isfile(source) and source in presets:
        cfg = from_dict(cls, read_json(presets[source]))
    elif os.path.isdir(source):
        raise ConfigError(
            f"{source!r} is a folder, not a JSON settings file"
            + (f"; presets: {', '.join(presets)}" if presets else "")
        )
    elif not os.path.isfile(source) and not source.endswith(".json") and presets:
        raise ConfigError(f"no preset or file {source!r}; presets: {', '.join(presets)}")
    else:
        cfg = from_dict(cls, read_json(source))
    return override(cfg, overrides)
