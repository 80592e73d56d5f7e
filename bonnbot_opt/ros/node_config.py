"""A ROS node's configuration, resolved: defaults < ``--config`` TOML < ROS parameters (no ROS import).

The sections and which node owns which are :mod:`bonnbot_opt.ros.config`'s; this module turns them into a
:class:`NodeConfig`: :func:`load` (defaults, then a TOML file), :func:`from_parameters` (ROS parameter values),
:func:`with_overrides` (``KEY=VALUE`` strings from the command line), each through :func:`resolve`, which coerces
each value to its field's type (:func:`~bonnbot_opt.validation.coerce_field`), reads renamed keys with a warning,
refuses unknown keys and validates every section by its own rules. :func:`flatten` / :func:`unflatten` convert
between nested sections and ``section.key`` parameter names; :func:`unknown_overrides` finds typos among a node's
parameter overrides (DESIGN §8).
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.localization.sensors import GnssConfig, OdometryConfig
from bonnbot_opt.ros.config import (
    NODE_SECTIONS,
    RENAMED_PARAMETERS,
    ROS_SECTIONS,
    SIM_SECTIONS,
    VARIABLE_LISTS,
    DetectorSettings,
    EkfSettings,
    Frames,
    GnssSettings,
    LocalizationSettings,
    PlayerSettings,
    Safety,
    ToolMount,
    ValveSettings,
    VoSettings,
    validate_plain,
)
from bonnbot_opt.ros.controller_settings import CONTROLLER_RENAMED, ControllerSettings
from bonnbot_opt.validation import coerce_field

log = logging.getLogger(__name__)

if TYPE_CHECKING:
    from bonnbot_opt.sim.platform import SimConfig


@dataclass(frozen=True)
class NodeConfig:
    """A node's resolved configuration: the simulator's sections (``sim``, a
    :class:`~bonnbot_opt.sim.platform.SimConfig`, or ``None`` for the localisation node) and its own, each as a
    typed property (an ``AttributeError`` for a section the node does not own)."""

    node: str
    sim_config: SimConfig | None
    sections: dict[str, Any]

    @property
    def sim(self) -> SimConfig:
        """The simulator's sections (``AttributeError`` for the localisation node, which has none)."""
        if self.sim_config is None:
            raise AttributeError(f"the {self.node} node has no simulator sections")
        return self.sim_config

    def _get(self, name: str) -> Any:  # typed by the properties below
        if name not in self.sections:
            raise AttributeError(f"the {self.node} node has no [{name}] section")
        return self.sections[name]

    @property
    def tool(self) -> ToolMount:
        return self._get("tool")

    @property
    def frames(self) -> Frames:
        return self._get("frames")

    @property
    def safety(self) -> Safety:
        return self._get("safety")

    @property
    def controller(self) -> ControllerSettings:
        return self._get("controller")

    @property
    def ekf(self) -> EkfSettings:
        return self._get("ekf")

    @property
    def gnss(self) -> GnssSettings:
        return self._get("gnss")

    @property
    def localization(self) -> LocalizationSettings:
        return self._get("localization")

    @property
    def player(self) -> PlayerSettings:
        return self._get("player")

    @property
    def odometry_model(self) -> OdometryConfig:
        return self._get("odometry_model")

    @property
    def gnss_model(self) -> GnssConfig:
        return self._get("gnss_model")

    @property
    def vo(self) -> VoSettings:
        return self._get("vo")

    @property
    def detector(self) -> DetectorSettings:
        return self._get("detector")

    @property
    def valves(self) -> ValveSettings:
        return self._get("valves")

    def flat(self) -> dict[str, Any]:
        """Every parameter as ``section.key`` → value (lists for tuples)."""
        nested: dict[str, dict[str, Any]] = {}
        if self.sim_config is not None:
            nested.update({k: v for k, v in self.sim.to_dict().items() if k in NODE_SECTIONS[self.node]})
        for name, obj in self.sections.items():
            nested[name] = {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
        return flatten(nested)


def _plain(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v


def flatten(nested: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """``{"platform": {"heads": 4}}`` → ``{"platform.heads": 4}``."""
    return {f"{sec}.{k}": _plain(v) for sec, vals in nested.items() for k, v in vals.items()}


def unflatten(flat: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """The inverse of :func:`flatten`; keys without a dot are errors."""
    out: dict[str, dict[str, Any]] = {}
    for key, v in flat.items():
        if "." not in key:
            raise InvalidInputError(key, "parameter names are section.key")
        sec, k = key.split(".", 1)
        out.setdefault(sec, {})[k] = v
    return out


def _coerce(cls: type, section: str, key: str, value: Any) -> Any:
    """:func:`~bonnbot_opt.validation.coerce_field`, but a tuple must keep its default's length and hold numbers."""
    default = {f.name: f for f in dataclasses.fields(cls)}[key].default
    if isinstance(default, tuple):
        where = f"{section}.{key}"
        if where in VARIABLE_LISTS:  # one item per valve: any length, the section's rule checks it
            if not isinstance(value, list | tuple):
                raise InvalidInputError(where, f"must be a list of numbers, got {value!r}")
            return tuple(_coerce_item(x, where) for x in value)
        if not isinstance(value, list | tuple) or len(value) != len(default):
            raise InvalidInputError(where, f"must be a list of {len(default)} numbers, got {value!r}")
        return tuple(_coerce_item(x, where) for x in value)
    return coerce_field(cls, section, key, value)


def _coerce_item(x: Any, where: str) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise InvalidInputError(where, f"must hold numbers, got {x!r}")
    return float(x)


def _section(name: str, values: Mapping[str, Any]) -> Any:
    cls = ROS_SECTIONS[name]
    allowed = [f.name for f in dataclasses.fields(cls)]
    kw = {}
    if name == "controller":
        values = _renamed(values)
    for k, v in values.items():
        if k not in allowed:
            raise InvalidInputError(f"{name}.{k}", f"unknown key (allowed: {', '.join(allowed)})")
        kw[k] = _coerce(cls, name, k, v)
    obj = cls(**kw)
    return obj.validate() if hasattr(obj, "validate") else validate_plain(obj, name)


def _renamed(values: Mapping[str, Any]) -> dict[str, Any]:
    """``[controller]`` values with the keys of :data:`CONTROLLER_RENAMED` under their new names (a warning each)."""
    out = dict(values)
    for old, new in CONTROLLER_RENAMED.items():
        if old in out:
            log.warning("controller.%s is now controller.%s (the old name goes in the next release)", old, new)
            v = out.pop(old)
            out.setdefault(new, v)
    return out


def _check_node(node: str) -> tuple[str, ...]:
    if node not in NODE_SECTIONS:
        raise InvalidInputError("node", f"must be one of {', '.join(NODE_SECTIONS)}, got {node!r}")
    return NODE_SECTIONS[node]


def resolve(node: str, nested: Mapping[str, Mapping[str, Any]]) -> NodeConfig:
    """A validated :class:`NodeConfig` for ``node`` from nested sections (missing keys take defaults)."""
    from bonnbot_opt.sim.platform import SimConfig, from_dict

    owned = _check_node(node)
    sim = None
    if any(s in owned for s in SIM_SECTIONS):
        base = SimConfig().to_dict()
        for sec in SIM_SECTIONS:
            if sec in nested:
                base[sec].update(dict(nested[sec]))
        sim = from_dict(base)
    sections = {name: _section(name, nested.get(name, {})) for name in owned if name in ROS_SECTIONS}
    return NodeConfig(node, sim, sections)


def load(node: str, path: str | Path | None = None) -> NodeConfig:
    """``node``'s configuration: defaults, then the TOML file at ``path`` (every section of any node is allowed
    there; unknown sections and keys are errors)."""
    from bonnbot_opt.sim.platform import read_toml

    owned = _check_node(node)
    data: dict[str, Any] = read_toml(path) if path is not None else {}
    known = (*SIM_SECTIONS, *ROS_SECTIONS)
    for sec, vals in data.items():
        if sec not in known:
            raise InvalidInputError(str(sec), f"unknown section (allowed: {', '.join(known)})")
        if not isinstance(vals, Mapping):
            raise InvalidInputError(str(sec), "must be a table ([section] with keys)")
        if sec in ROS_SECTIONS and sec not in owned:
            _section(sec, vals)  # still checked, so a typo in another node's section is caught here too
    return resolve(node, {k: v for k, v in data.items() if k in owned})


def from_parameters(node: str, base: NodeConfig, values: Mapping[str, Any]) -> NodeConfig:
    """``base`` with ROS parameter ``values`` (``section.key`` → value) applied; only owned sections count."""
    owned = _check_node(node)
    nested = unflatten(base.flat())
    for key, v in values.items():
        if "." not in key:
            continue
        sec, k = key.split(".", 1)
        if sec in owned:
            nested.setdefault(sec, {})[k] = v
    return resolve(node, nested)


def unknown_overrides(node: str, override_names: list[str], declared: set[str]) -> list[str]:
    """Parameter overrides in a section ``node`` owns that it did not declare (typos)."""
    owned = set(_check_node(node))
    renamed = RENAMED_PARAMETERS[node]
    return sorted(n for n in override_names
                  if "." in n and n.split(".", 1)[0] in owned and n not in declared and n not in renamed)


def with_overrides(node: str, base: NodeConfig, items: list[str]) -> NodeConfig:
    """``base`` with ``KEY=VALUE`` overrides (``section.key`` or a bare key owned by one of ``node``'s sections;
    values read as TOML, else as strings)."""
    from bonnbot_opt.sim.platform import SECTIONS, parse_value

    owned = _check_node(node)
    fields = {sec: {f.name for f in dataclasses.fields(SECTIONS[sec] if sec in SECTIONS else ROS_SECTIONS[sec])}
              for sec in owned}
    nested = unflatten(base.flat())
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise InvalidInputError("--set", f"expected KEY=VALUE, got {item!r}")
        if "." in key:
            sec, k = key.split(".", 1)
            if sec not in owned:
                raise InvalidInputError(key, f"unknown section {sec!r} (allowed: {', '.join(owned)})")
            if sec == "controller":
                k = next(iter(_renamed({k: None})))
            if k not in fields[sec]:
                raise InvalidInputError(key, f"unknown key (allowed: {', '.join(sorted(fields[sec]))})")
        else:
            owners = [s for s in owned if key in fields[s]]
            if not owners:
                raise InvalidInputError(key, "unknown config key")
            if len(owners) > 1:
                raise InvalidInputError(key, f"ambiguous key, write one of: {', '.join(f'{s}.{key}' for s in owners)}")
            sec, k = owners[0], key
        nested.setdefault(sec, {})[k] = parse_value(value.strip())
    return resolve(node, nested)


__all__ = ["NodeConfig", "flatten", "from_parameters", "load", "resolve", "unflatten", "unknown_overrides",
           "with_overrides"]
