"""Typed configuration from TOML tables: the error type, field checks, and dataclass building.

Used by the vehicle, the wind models and the scenarios. Every check names the field it rejects,
by its dotted path in the TOML document.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from typing import Any, Callable, Mapping, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value is missing, unknown or out of range; the message names the field."""


def check_finite(name: str, value: float) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise ConfigError(f"{name}: must be a finite number, got {value!r}")


def check_positive(name: str, value: float) -> None:
    check_finite(name, value)
    if value <= 0:
        raise ConfigError(f"{name}: must be > 0, got {value!r}")


def check_non_negative(name: str, value: float) -> None:
    check_finite(name, value)
    if value < 0:
        raise ConfigError(f"{name}: must be >= 0, got {value!r}")


def check_triple(name: str, value: Any, check=check_finite) -> None:
    if not isinstance(value, tuple) or len(value) != 3:
        raise ConfigError(f"{name}: must be 3 numbers (a TOML list, a Python tuple), got {value!r}")
    for axis, v in zip("xyz", value):
        check(f"{name}[{axis}]", v)


def check_fields(obj: Any, check: Callable[[str, Any], None], *names: str) -> None:
    """Run ``check(name, value)`` on each named field of ``obj``."""
    for name in names:
        check(name, getattr(obj, name))


def check_non_negative_triple(name: str, value: Any) -> None:
    check_triple(name, value, check_non_negative)


def dataclass_from_table(cls: type, table: Mapping[str, Any], prefix: str = "") -> Any:
    """Build the frozen dataclass ``cls`` from a TOML table; unknown keys raise ConfigError.

    Lists become tuples; nested dataclass fields take sub-tables. Error messages name the field
    by its dotted path, prefixed with ``prefix`` (e.g. ``"attitude_control."``).
    """
    if not isinstance(table, Mapping):
        raise ConfigError(f"{prefix.rstrip('.') or 'table'}: must be a table, got {table!r}")
    names = {f.name for f in dataclasses.fields(cls)}
    types = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for key, value in table.items():
        if key not in names:
            known = ", ".join(sorted(names))
            raise ConfigError(f"{prefix}{key}: unknown field (known: {known})")
        if dataclasses.is_dataclass(types[key]):
            kwargs[key] = dataclass_from_table(types[key], value, f"{prefix}{key}.")
        elif isinstance(value, list):
            kwargs[key] = tuple(value)
        else:
            kwargs[key] = value
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        if prefix and not str(exc).startswith(prefix):
            raise ConfigError(f"{prefix}{exc}") from None
        raise


def from_toml(text: str, where: str, build: Callable[[Mapping[str, Any]], T]) -> T:
    """Parse the TOML ``text`` and ``build`` a value from it; errors start with ``where``."""
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: not valid TOML ({exc})") from None
    try:
        return build(table)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
