"""Configuration: dataclasses with the paper's defaults, overridden from a TOML file or the CLI.

One loader for every command: ``load_config(SLAMConfig(), "run.toml", ["m=3"], table="slam")``
applies defaults < TOML file < ``--set`` assignments < command-line flags, checking every key and
type, so a typo in a TOML file is an error and not a silent default. Each config dataclass checks
its own values in ``__post_init__`` (with ``at_least`` / ``within``); the loader turns such a
failure into one line naming where the bad value came from: ``--set m=-1: m must be >= 0, got -1``.
"""

from __future__ import annotations

import dataclasses
import os
import stat
import sys
import types
import typing
from collections.abc import Iterable
from pathlib import Path
from typing import Any, TypeVar

from colonslam.errors import ColonSLAMError, ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

T = TypeVar("T")


def load_config(config: T, path: str | Path | None = None, sets: Iterable[str] = (), table: str | None = None,
                flags: dict[str, dict[str, Any]] | None = None) -> T:
    """``config`` with a TOML file, then ``--set KEY=VALUE`` assignments, then flags applied.

    ``table`` names the command's TOML table (``[slam]``, ``[sim]``, ``[train]``): its options may
    sit at the top level of the file or in that table, and ``--set slam.m=3`` equals ``--set m=3``.
    ``flags`` maps a flag's name to the options it sets, e.g. ``{"--mode": {"mode": "network"}}``;
    options whose value is None were not given and change nothing.
    """
    if path:
        data = load_toml(path)
        section = data.pop(table, {}) if table else {}
        if not isinstance(section, dict):
            raise ConfigError(path, f"{table!r} must be a table")
        config = apply_overrides(config, data, source=path)
        config = apply_overrides(config, section, source=path)
    for text in sets:
        assignment = parse_assignment(text)
        if table and set(assignment) == {table}:  # --set slam.m=3 is the [slam] table's m
            if not isinstance(assignment[table], dict):
                raise ConfigError(f"--set {text}", f"{table!r} must be a table")
            assignment = assignment[table]
        config = apply_overrides(config, assignment, source=f"--set {text}")
    for flag, options in (flags or {}).items():
        given = {k: v for k, v in options.items() if v is not None}
        if given:
            config = apply_overrides(config, given, source=flag)
    return config


def load_toml(path: str | Path) -> dict:
    path = Path(path)
    refuse_named_fifo(path, ConfigError, "config file")
    try:  # a pipe from the shell is fine (--config <(...) reads /dev/fd/N, which has its writer)
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(path, "config file does not exist") from None
    except IsADirectoryError:
        raise ConfigError(path, "config file is a folder") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(path, f"not valid TOML ({exc})") from None
    except RecursionError:
        raise ConfigError(path, "not valid TOML for a configuration (nested too deeply)") from None


def refuse_named_fifo(path: Path, error: type[ColonSLAMError], what: str) -> None:
    """Refuse a FIFO in the file system, for a file the user names and may pipe in: a shell's pipe
    (``<(...)``, read as /dev/fd/N) has its writer already, a named FIFO may never get one, and
    opening it would block without a word."""
    try:
        fifo = stat.S_ISFIFO(os.stat(path).st_mode)
    except (OSError, ValueError):
        return
    if fifo and not str(path).startswith(("/dev/fd/", "/proc/self/fd/", "/dev/stdin")):
        raise error(path, f"{what} is a FIFO, not a regular file; refusing to open it (it would wait for a writer)")


def apply_overrides(config: T, overrides: dict[str, Any], source: str | Path = "config", prefix: str = "") -> T:
    """A copy of the dataclass ``config`` with ``overrides`` (nested dicts for nested dataclasses)."""
    if not dataclasses.is_dataclass(config):
        raise TypeError("config must be a dataclass instance")
    hints = typing.get_type_hints(type(config))
    names = {f.name for f in dataclasses.fields(config)}
    changes = {}
    for key, value in overrides.items():
        name = f"{prefix}{key}"
        if key not in names:
            raise ConfigError(source, f"unknown option {name!r} (known: {', '.join(sorted(names))})")
        current = getattr(config, key)
        if dataclasses.is_dataclass(current):
            if not isinstance(value, dict):
                raise ConfigError(source, f"{name!r} must be a table")
            changes[key] = apply_overrides(current, value, source, prefix=f"{name}.")
        else:
            changes[key] = _coerce(value, hints[key], name, source)
    try:
        return dataclasses.replace(config, **changes)
    except ConfigError as exc:  # a value the dataclass's own check refused
        raise ConfigError(source, exc.reason) from None


def at_least(config: Any, **minimums: float) -> None:
    """ConfigError naming the first option below its minimum; an option set to None is unset and passes."""
    for name, minimum in minimums.items():
        value = getattr(config, name)
        if value is not None and not value >= minimum:  # 'not >=' also refuses nan
            unset = " or unset" if _optional(type(config), name) else ""
            raise ConfigError(None, f"{name} must be >= {minimum}{unset}, got {value}")


def above(config: Any, **minimums: float) -> None:
    """ConfigError naming the first option not strictly above its bound (sizes, rates, lengths); None passes."""
    for name, minimum in minimums.items():
        value = getattr(config, name)
        if value is not None and not (value > minimum and value != float("inf")):
            raise ConfigError(None, f"{name} must be a finite number > {minimum}, got {value}")


def ordered_range(config: Any, *names: str, minimum: float = 0.0) -> None:
    """ConfigError for a (low, high) option that is not two numbers with minimum <= low <= high."""
    for name in names:
        value = getattr(config, name)
        ok = (isinstance(value, (tuple, list)) and len(value) == 2
              and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
              and minimum <= value[0] <= value[1] < float("inf"))
        if not ok:
            raise ConfigError(None, f"{name} must be [low, high] with {minimum} <= low <= high, got {value}")


def within(config: Any, **ranges: tuple[float, float]) -> None:
    """ConfigError naming the first option outside its closed range (None passes)."""
    for name, (low, high) in ranges.items():
        value = getattr(config, name)
        if value is not None and not low <= value <= high:
            raise ConfigError(None, f"{name} must be in [{low}, {high}], got {value}")


def one_of(config: Any, **choices: Iterable[str]) -> None:
    """ConfigError naming the first option whose value is not one of its choices."""
    for name, allowed in choices.items():
        allowed = tuple(allowed)
        if getattr(config, name) not in allowed:
            raise ConfigError(None, f"{name} must be one of {', '.join(allowed)}, got {getattr(config, name)!r}")


def _optional(cls: type, name: str) -> bool:
    return type(None) in typing.get_args(typing.get_type_hints(cls).get(name))


def _coerce(value: Any, hint: Any, key: str, source: str | Path) -> Any:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, getattr(types, "UnionType", None)):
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
        return list(value) if origin is list else tuple(value)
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
    except RecursionError:
        raise ConfigError("--set", f"value of {key.strip()!r} is nested too deeply") from None
    result: dict = {}
    node = result
    parts = key.strip().split(".")
    if not all(parts):
        raise ConfigError("--set", f"expected KEY=VALUE with a dotted KEY, got {text!r}")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value
    return result


def to_dict(config: Any) -> dict:
    return dataclasses.asdict(config)
