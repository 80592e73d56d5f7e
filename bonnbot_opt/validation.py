"""Shared checks for configuration values: one message format for every config section.

Each check raises :class:`~bonnbot_opt.errors.InvalidInputError` naming the field (``section.key``)
and the rule, e.g. ``platform.v_max: must be > 0 m/s, got -1``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from bonnbot_opt.errors import InvalidInputError


def number(value: Any, name: str, *, lo: float | None = None, hi: float | None = None, strict: bool = False,
           unit: str = "") -> float:
    """``value`` as a float if it is a finite number within ``[lo, hi]`` (``(lo, hi]`` when ``strict``)."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InvalidInputError(name, f"must be a finite number, got {value!r}")
    u = f" {unit}" if unit else ""
    if lo is not None and (value <= lo if strict else value < lo):
        raise InvalidInputError(name, f"must be {'>' if strict else '>='} {lo:g}{u}, got {value!r}")
    if hi is not None and value > hi:
        raise InvalidInputError(name, f"must be <= {hi:g}{u}, got {value!r}")
    return float(value)


def choice(value: Any, name: str, allowed: tuple[str, ...]) -> str:
    """``value`` if it is one of ``allowed``."""
    if value not in allowed:
        raise InvalidInputError(name, f"must be one of {', '.join(allowed)}, got {value!r}")
    return value


def coerce_field(cls: type, section: str, key: str, value: Any) -> Any:
    """A TOML value coerced to the type of dataclass ``cls``'s field ``key`` (judged by its default):
    bools stay bools, ints stay ints, ints become floats for float fields, lists become tuples."""
    f = {f.name: f for f in dataclasses.fields(cls)}[key]
    default = f.default if f.default is not dataclasses.MISSING else None
    where = f"{section}.{key}"
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise InvalidInputError(where, f"must be true or false, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise InvalidInputError(where, f"must be an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise InvalidInputError(where, f"must be a number, got {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise InvalidInputError(where, f"must be a string, got {value!r}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, list | tuple):
            raise InvalidInputError(where, f"must be a list, got {value!r}")
        return tuple(value)
    return value
