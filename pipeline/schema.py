"""Typed configs: frozen dataclasses filled from TOML tables, strictly.

A stage declares its config as a frozen, keyword-only dataclass whose fields all have defaults.
:func:`build_config` fills it from a TOML table: an unknown key is an error that lists the valid ones,
a value of the wrong type says what was expected. Supported field types: ``bool``, ``int``,
``float`` (an int is accepted), ``str``, ``Literal[...]``, ``X | None``, ``tuple[X, ...]`` (from a
TOML array), nested config dataclasses (from a table), and unions of these.

:func:`canonical` turns a config back into plain JSON values for cache keys.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

from .errors import ConfigError

__all__ = ["build_config", "canonical", "check_config_class", "ConfigT"]

ConfigT = TypeVar("ConfigT")


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return " or ".join(repr(a) for a in get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in get_args(tp))
    if origin is tuple:
        return f"a list of {_type_name(get_args(tp)[0])}"
    if tp is type(None):
        return "nothing"
    if dataclasses.is_dataclass(tp):
        return "a table"
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(tp, getattr(tp, "__name__", str(tp)))


def _convert(value: Any, tp: Any, where: str) -> Any:
    origin = get_origin(tp)
    if origin is Literal:
        if value in get_args(tp) and type(value) in {type(a) for a in get_args(tp)}:
            return value
        raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")
    if origin in (typing.Union, types.UnionType):
        errors = []
        for option in get_args(tp):
            if option is type(None):
                if value is None:
                    return None
                continue
            try:
                return _convert(value, option, where)
            except ConfigError as exc:
                errors.append(exc)
        raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(_convert(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a table, got {value!r}")
        return build_config(tp, value, where)
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if not math.isfinite(value):
                raise ConfigError(f"{where}: expected a finite number, got {value!r}")
            return float(value)
    elif tp is str:
        if isinstance(value, str):
            return value
    elif tp is Any:
        return value
    else:
        raise ConfigError(f"{where}: unsupported config type {tp!r}")
    raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")


def build_config(cls: type[ConfigT], table: Mapping[str, Any] | None, where: str) -> ConfigT:
    """An instance of the config dataclass ``cls`` from a TOML table (``where`` names it in errors)."""
    table = dict(table or {})
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    unknown = sorted(set(table) - set(fields))
    if unknown:
        plural = "keys" if len(unknown) > 1 else "key"
        raise ConfigError(
            f"{where}: unknown {plural} {', '.join(repr(k) for k in unknown)}. Valid keys: {sorted(fields)}"
        )
    values = {name: _convert(table[name], hints[name], f"{where}.{name}") for name in table}
    try:
        instance = cls(**values)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return instance


def check_config_class(cls: Any, owner: str) -> None:
    """Raise TypeError unless ``cls`` is a frozen dataclass whose fields all have defaults."""
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise TypeError(f"{owner}.Config must be a dataclass, got {cls!r}")
    if not cls.__dataclass_params__.frozen:  # type: ignore[attr-defined]
        raise TypeError(f"{owner}.Config must be frozen")
    for f in dataclasses.fields(cls):
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise TypeError(f"{owner}.Config field {f.name!r} has no default")
    cls()  # defaults must validate


def canonical(config: Any) -> Any:
    """Plain JSON values (dicts with sorted keys, lists, numbers, strings) for hashing."""
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        return {f.name: canonical(getattr(config, f.name)) for f in dataclasses.fields(config)}
    if isinstance(config, (list, tuple)):
        return [canonical(v) for v in config]
    if isinstance(config, Mapping):
        return {str(k): canonical(v) for k, v in sorted(config.items())}
    if isinstance(config, float) and config.is_integer():
        return config  # json writes 1.0 as 1.0: stable
    return config
