"""Typed, frozen, validated configs: dataclass fields carry their unit and allowed range.

Every config in jaxnav is a frozen dataclass whose fields are declared with `param(...)`.
`validate` runs in `__post_init__`, so a config with an out-of-range value can never exist;
`from_dict` builds nested configs from YAML-like dicts and rejects unknown keys by name.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")


class ConfigError(ValueError):
    """A config field is unknown, has the wrong type, or lies outside its allowed range."""


def param(
    default: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    choices: tuple | None = None,
    unit: str = "",
    doc: str = "",
    lo_open: bool = False,
) -> Any:
    """A dataclass field with its unit and allowed range (`lo <= x <= hi`, `lo < x` if lo_open)."""
    meta = dict(lo=lo, hi=hi, choices=choices, unit=unit, doc=doc, lo_open=lo_open)
    if isinstance(default, (list, dict)):
        raise TypeError("use tuples for sequence defaults: configs are frozen")
    return dataclasses.field(default=default, metadata=meta)


def _range_text(meta: dict) -> str:
    if meta.get("choices") is not None:
        return f"one of {list(meta['choices'])}"
    lo, hi = meta.get("lo"), meta.get("hi")
    left = "(" if meta.get("lo_open") else "["
    return f"{left}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]"


def _check_scalar(name: str, value: Any, meta: dict) -> None:
    if meta.get("choices") is not None:
        if value not in meta["choices"]:
            raise ConfigError(f"{name}={value!r} is not allowed: must be {_range_text(meta)}")
        return
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is None and hi is None:
        return
    values = value if isinstance(value, tuple) else (value,)
    for v in values:
        if isinstance(v, tuple):  # e.g. height bands: check every number
            _check_scalar(name, v, meta)
            continue
        bad = not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v)
        bad = bad or (lo is not None and (v <= lo if meta.get("lo_open") else v < lo))
        bad = bad or (hi is not None and v > hi)
        if bad:
            raise ConfigError(f"{name}={value!r} is out of range: must be in {_range_text(meta)}")


def validate(cfg: Any) -> None:
    """Check every field of a config dataclass against its declared range; raise ConfigError."""
    hints = typing.get_type_hints(type(cfg))
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        name = f"{type(cfg).__name__}.{f.name}"
        expected = hints.get(f.name)
        if expected is float and isinstance(value, int) and not isinstance(value, bool):
            object.__setattr__(cfg, f.name, float(value))
            value = float(value)
        if expected in (int, float, bool, str) and not isinstance(value, expected):
            raise ConfigError(f"{name}={value!r} has type {type(value).__name__}: expected {expected.__name__}")
        if expected is int and isinstance(value, bool):
            raise ConfigError(f"{name}={value!r}: expected an int, not a bool")
        _check_scalar(name, value, dict(f.metadata))


def _coerce(tp: Any, value: Any, name: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise ConfigError(f"{name} must be a mapping of {tp.__name__} fields, got {value!r}")
        return from_dict(tp, value, prefix=f"{name}.")
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{name}={value!r} must be a list")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, f"{name}.{i}") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{name}={value!r} must have {len(args)} entries")
        return tuple(_coerce(a, v, name) for a, v in zip(args, value, strict=True))
    if origin in (typing.Union, types.UnionType):
        return value
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if tp in (int, float) and isinstance(value, str):
        # YAML 1.1 reads 1e-4 or 6e7 (no dot) as a string: take it as the number it spells.
        try:
            num = float(value)
        except ValueError:
            return value  # validate() names the field and the expected type
        if tp is int and num.is_integer():
            return int(num)
        return num if tp is float else value
    return value


def from_dict(cls: type[T], data: dict, prefix: str = "") -> T:
    """Build config `cls` from a (nested) dict; unknown keys raise ConfigError naming them.

    A key in `cls.RETIRED` (a removed option: key -> the value that meant today's behaviour) is
    dropped at that value, so that runs saved before its removal still load, and refused at any
    other.
    """
    if data is None:
        data = {}
    retired = getattr(cls, "RETIRED", {})
    for k in sorted(set(data) & set(retired)):
        if data[k] != retired[k]:
            raise ConfigError(
                f"{prefix}{k}={data[k]!r}: the option was removed; only {retired[k]!r}, what runs now, is read"
            )
    data = {k: v for k, v in data.items() if k not in retired}
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(
            f"unknown config key(s) {', '.join(prefix + u for u in unknown)}: "
            f"{cls.__name__} has {', '.join(sorted(names))}"
        )
    hints = typing.get_type_hints(cls)
    kwargs = {k: _coerce(hints[k], v, prefix + k) for k, v in data.items()}
    return cls(**kwargs)


def to_dict(cfg: Any) -> dict:
    """A plain nested dict (tuples as lists) that `from_dict` turns back into the same config."""

    def plain(v: Any) -> Any:
        if isinstance(v, (tuple, list)):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v

    return plain(dataclasses.asdict(cfg))


def parse_override(text: str) -> tuple[list[str], Any]:
    """`a.b=value` -> (['a', 'b'], value parsed as YAML)."""
    if "=" not in text:
        raise ConfigError(f"override {text!r} must look like key=value (e.g. env.max_speed=6)")
    key, raw = text.split("=", 1)
    return key.strip().split("."), yaml.safe_load(raw)


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Return a copy of nested dict `data` with `key.sub=value` overrides applied."""
    out = yaml.safe_load(yaml.safe_dump(data)) or {}
    for text in overrides:
        keys, value = parse_override(text)
        node: Any = out
        for depth, k in enumerate(keys):
            last = depth == len(keys) - 1
            if isinstance(node, list):  # a list of sections (the curriculum): index by number
                if not (k.isdigit() and int(k) < len(node)):
                    raise ConfigError(f"override {text!r}: {k!r} must be an index in [0, {len(node) - 1}]")
                if last:
                    node[int(k)] = value
                else:
                    node = node[int(k)]
            elif isinstance(node, dict):
                if last:
                    node[k] = value
                else:
                    node = node.setdefault(k, {})
            else:
                raise ConfigError(f"override {text!r}: {keys[depth - 1]} is not a section")
    return out


def load(cls: type[T], path: str | Path | None = None, overrides: list[str] = ()) -> T:
    """Load config `cls` from a YAML file (or defaults when path is None) plus overrides."""
    data: dict = {}
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"config file {str(path)!r} does not exist")
        data = yaml.safe_load(path.read_text()) or {}
        if not isinstance(data, dict):
            raise ConfigError(f"config file {str(path)!r} must hold a mapping at top level")
    return from_dict(cls, apply_overrides(data, list(overrides)))
