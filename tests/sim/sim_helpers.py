"""Helpers of the simulator tests, imported by name: short lanes (a few metres) keep the folder fast."""

from __future__ import annotations

from typing import Any

from bonnbot_opt.sim.fields import Field, make_field
from bonnbot_opt.sim.platform import SimConfig, load_config

STRATEGIES = ("distance", "static", "dynamic", "joint")


def small_config(over: dict[str, Any] | None = None, **kw: Any) -> SimConfig:
    """Paper defaults on a 4 m lane, then ``over`` (``{"field.length": 3}``) and bare keys (``heads=8``)."""
    base: dict[str, Any] = {"field.length": 4.0}
    base.update(over or {})
    base.update(kw)
    return load_config(None, base)


def field_of(cfg: SimConfig) -> Field:
    return make_field(cfg.field, tuple(cfg.platform.stroke), cfg.run.seed)
