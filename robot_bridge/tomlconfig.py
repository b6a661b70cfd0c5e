"""Typed configuration: frozen dataclasses filled from TOML, with messages a person understands.

Every config in dqnbot is a dataclass tree. ``from_dict`` fills one from plain data (a parsed
TOML table), checking each key against the fields and each value against the field's type,
and runs each dataclass's ``validate()``. Any problem raises :class:`ConfigError` naming the
dotted field path, e.g. ``sim.cameras[0].hfov_deg: must be in (0, 180), got 200``.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

from robot_bridge.errors import UserError

T = TypeVar("T")


class ConfigError(UserError, ValueError):
    """A configuration value is wrong; the message names the field."""


def check(condition: bool, field: str, message: str) -> None:
    """Raise a ConfigError for ``field`` unless ``condition`` holds."""
    if not condition:
        raise ConfigError(f"{field}: {message}")


def check_positive(instance: Any, path: str, *names: str, zero_ok: bool = False) -> None:
    """Each named field of ``instance`` must be positive (or zero, with ``zero_ok``)."""
    for name in names:
        value = getattr(instance, name)
        if zero_ok:
            check(value >= 0, f"{path}.{name}", f"must be zero or positive, got {value}")
        else:
            check(value > 0, f"{path}.{name}", f"must be positive, got {value}")


def _convert(value: Any, hint: Any, path: str) -> Any:
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise ConfigError(f"{path}: expected a table, got {value!r}")
        return from_dict(hint, value, path)
    if origin in (types.UnionType, typing.Union):
        options = typing.get_args(hint)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _convert(value, option, path)
            except ConfigError as error:
                errors.append(str(error))
        raise ConfigError(errors[0] if errors else f"{path}: unexpected value {value!r}")
    if origin is typing.Literal:
        choices = typing.get_args(hint)
        if value not in choices:
            raise ConfigError(f"{path}: must be one of {', '.join(map(repr, choices))}, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{path}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{path}: expected {len(args)} values, got {len(value)}")
        return tuple(_convert(v, a, f"{path}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path}: expected a number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true or false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {value!r}")
        return value
    return value


def from_dict(cls: type[T], data: dict[str, Any], path: str = "") -> T:
    """Build dataclass ``cls`` from ``data``; unknown keys and wrong types are errors."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    prefix = f"{path}." if path else ""
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"{prefix}{unknown[0]}: unknown key (known keys: {', '.join(sorted(fields))})"
        )
    values = {name: _convert(value, hints[name], f"{prefix}{name}") for name, value in data.items()}
    try:
        instance = cls(**values)
    except ConfigError as error:  # raised while the dataclass builds itself (a file it reads): name the table
        raise ConfigError(f"{prefix}{error}") from None
    validate(instance, path)
    return instance


def validate(instance: Any, path: str = "") -> None:
    """Run ``validate(path)`` on a dataclass and on every dataclass inside it."""
    prefix = f"{path}." if path else ""
    for field in dataclasses.fields(instance):
        value = getattr(instance, field.name)
        if dataclasses.is_dataclass(value):
            validate(value, f"{prefix}{field.name}")
        elif isinstance(value, tuple):
            for i, item in enumerate(value):
                if dataclasses.is_dataclass(item):
                    validate(item, f"{prefix}{field.name}[{i}]")
    own = getattr(instance, "validate", None)
    if callable(own):
        own(path or type(instance).__name__)


def read_toml(file: str | Path) -> dict[str, Any]:
    """A TOML file as nested dicts; a missing or malformed file is a ConfigError naming it."""
    file = Path(file)
    try:
        return tomllib.loads(file.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{file}: no such config file") from None
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{file}: not valid TOML ({error})") from None


def toml_text(data: dict[str, Any], prefix: str = "") -> str:
    """A tiny TOML writer for nested tables of scalars and lists of scalars, and arrays of such
    tables (``[[sim.cameras]]``): what ``read_toml`` reads back as ``data``."""

    def is_array_of_tables(value: Any) -> bool:
        return isinstance(value, list) and bool(value) and all(isinstance(v, dict) for v in value)

    def body(table: dict[str, Any], prefix: str) -> list[str]:
        scalars = [f"{k} = {json.dumps(v)}" for k, v in table.items() if not isinstance(v, dict) and not is_array_of_tables(v)]
        tables = [toml_text(v, f"{prefix}{k}.") for k, v in table.items() if isinstance(v, dict)]
        arrays = [f"[[{prefix}{k}]]\n" + "\n".join(body(entry, f"{prefix}{k}.")) for k, v in table.items() if is_array_of_tables(v) for entry in v]
        return scalars + [t.rstrip("\n") for t in tables + arrays if t.strip()]

    lines = body(data, prefix)
    has_scalars = any(not isinstance(v, dict) and not is_array_of_tables(v) for v in data.values())
    head = [f"[{prefix[:-1]}]"] if prefix and has_scalars else []
    return "\n".join(head + lines) + "\n"


def load_toml(cls: type[T], file: str | Path, table: str | None = None) -> T:
    """Read ``file`` (or one ``table`` of it) into dataclass ``cls``."""
    data = read_toml(file)
    if table is not None:
        data = data.get(table, {})
    return from_dict(cls, data, table or "")


def to_dict(instance: Any) -> dict[str, Any]:
    """The dataclass as plain data, ready for TOML or JSON (tuples become lists)."""

    def plain(value: Any) -> Any:
        if isinstance(value, tuple):
            return [plain(v) for v in value]
        if isinstance(value, dict):
            return {k: plain(v) for k, v in value.items() if v is not None}
        return value

    return plain(dataclasses.asdict(instance))


def replace(instance: T, overrides: dict[str, Any], path: str = "") -> T:
    """A copy of ``instance`` with nested ``overrides`` applied, validated like ``from_dict``."""
    merged = merge(to_dict(instance), overrides)
    return from_dict(type(instance), merged, path)


def merge(base: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out
