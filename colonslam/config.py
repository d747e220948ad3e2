"""Configuration: dataclasses with the paper's defaults, overridden from a TOML file or the CLI.

One mechanism for every stage: ``apply_overrides(config, {"slam": {"m": 3}})`` returns a new
config, checking every key and type, so a typo in a TOML file is an error and not a silent default.
"""

from __future__ import annotations

import dataclasses
import sys
import typing
from pathlib import Path
from typing import Any, TypeVar

from colonslam.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

T = TypeVar("T")


def load_toml(path: str | Path) -> dict:
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(path, "config file does not exist") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(path, f"not valid TOML ({exc})") from None


def apply_overrides(config: T, overrides: dict[str, Any], source: str | Path = "config") -> T:
    if not dataclasses.is_dataclass(config):
        raise TypeError("config must be a dataclass instance")
    hints = typing.get_type_hints(type(config))
    names = {f.name for f in dataclasses.fields(config)}
    changes = {}
    for key, value in overrides.items():
        if key not in names:
            raise ConfigError(source, f"unknown option {key!r} (known: {', '.join(sorted(names))})")
        current = getattr(config, key)
        if dataclasses.is_dataclass(current):
            if not isinstance(value, dict):
                raise ConfigError(source, f"{key!r} must be a table")
            changes[key] = apply_overrides(current, value, source)
        else:
            changes[key] = _coerce(value, hints[key], key, source)
    return dataclasses.replace(config, **changes)


def _coerce(value: Any, hint: Any, key: str, source: str | Path) -> Any:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in (a for a in args if a is not type(None)):
            try:
                return _coerce(value, arg, key, source)
            except ConfigError as exc:
                errors.append(exc)
        raise errors[0]
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(source, f"{key!r} must be one of {', '.join(map(repr, args))}, got {value!r}")
        return value
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(source, f"{key!r} must be a list, got {value!r}")
        return type(value)(value) if origin is list else tuple(value)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, f"{key!r} must be true or false, got {value!r}")
        return value
    if hint is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if hint is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if hint is str and isinstance(value, str):
        return value
    if hint is Any:
        return value
    raise ConfigError(source, f"{key!r} must be of type {getattr(hint, '__name__', hint)}, got {value!r}")


def parse_assignment(text: str) -> dict:
    """``slam.m=3`` -> {"slam": {"m": 3}}; the value is read as TOML (numbers, booleans, strings)."""
    if "=" not in text:
        raise ConfigError("--set", f"expected KEY=VALUE, got {text!r}")
    key, raw = text.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    result: dict = {}
    node = result
    parts = key.strip().split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value
    return result


def to_dict(config: Any) -> dict:
    return dataclasses.asdict(config)
