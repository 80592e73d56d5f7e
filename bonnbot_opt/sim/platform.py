"""The simulated platform and run configuration: a TOML file with CLI overrides, BonnBot-I defaults.

A config has four sections (every key optional; the defaults are the paper's values, DESIGN §4, declared in
:mod:`bonnbot_opt.platform_facts`)::

    [platform]              # the tool
    robot_speed = 0.5       # γ, m/s
    model = "paper"         # "paper": a_max unlimited, no spray time; "kinematic": a_max and spray_time apply
    v_max = 5.0             # ϑ, m/s
    a_max = 10.0            # m/s² (kinematic model only)
    spray_time = 0.011      # s, valve on–off (kinematic model only)
    stroke = [0.0, 1.3]     # m, lateral range of every axis (= the lane's width)
    heads = 4               # number of linear axes
    head_offsets = []       # m behind the first axis; empty: evenly over workspace_depth
    workspace_depth = 0.36  # m along x over which the axes are mounted
    min_axis_spacing = 0.04 # m between neighbouring axes (carriage width; an assumption)
    footprint = 0.05        # m, diameter of the spray footprint on the ground
    cover_margin = 0.002    # m, objective hits: plans with a footprint this much smaller in radius (see below)
    crop_clearance = 0.005  # m: no spray centre within footprint/2 + this of a crop (DESIGN §16; 0: the disc only)
    crop_keepout = true     # plan clear of the field's crops; false: crops are only counted (the old behaviour)
    pass_speed = 0.0        # m/s, fly-through (DESIGN §15): heads cross weeds at up to this lateral speed; 0: stop
    pass_levels = 2         # crossing speeds k·pass_speed/pass_levels, k = -pass_levels..pass_levels

    [camera]                # the detector stand-in
    length = 0.78           # m of lane in one view (along x)
    width = 1.4             # m across, centred on the stroke
    gap = 0.33              # m between the view's lower edge and the first axis
    latency = 0.1           # s from capture to detections
    frame_rate = 15.0       # Hz, also the planning rate
    detect_prob = 1.0       # probability that a weed is detected
    position_noise = 0.0    # m, std of the detected position (x and y)

    [field]                 # see bonnbot_opt.sim.fields.FieldSpec
    kind = "uniform"
    density = 10.0
    rows = 3
    length = 20.0

    [run]
    assign = "joint"        # distance | static | dynamic | joint
    objective = "targets"   # targets: one spray per weed | hits: spray points hitting the most weeds (footprint)
    seed = 0
    reuse_plans = true      # skip replanning while nothing new is known (proven equal; see simulator)
    bound = true            # also compute the offline bound

The camera gap (the paper's Γ between the sensed area and the tools) has no number in the paper's text
(0.72 m and 0.78 m there are the heights of the axes and the camera above the ground). 0.33 m is an
assumption of this project: a view centred about 0.72 m ahead of the first axis, minus half the 0.78 m view.
It is a config value (``camera.gap``) and is marked as an assumption wherever reported.

Overrides are ``KEY=VALUE`` strings; ``KEY`` is ``section.key`` or a bare key that exists in one section only
(``heads=8``, ``field.length=5``); ``VALUE`` is read as a TOML value, else taken as a string. Every bad value
raises :class:`~bonnbot_opt.errors.InvalidInputError` naming ``section.key`` and the rule.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bonnbot_opt import io as _io
from bonnbot_opt import platform_facts as facts
from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.model import OBJECTIVES, AxisLimits, Head
from bonnbot_opt.planning.assignment import STRATEGIES
from bonnbot_opt.sim.fields import FieldSpec
from bonnbot_opt.validation import (
    MAX_HEADS,
    MAX_NESTING,
    MAX_SEED,
    MAX_SIM_FRAMES,
    MAX_SIM_WEEDS,
    OversizedInt,
    coerce_field,
    crop_clearance,
    integer,
    number,
    pass_settings,
)

MODELS = ("paper", "kinematic")


@dataclass(frozen=True)
class Platform:
    """The tool (robot frame: offsets are metres behind the first axis, ``y`` in stroke coordinates)."""

    robot_speed: float = facts.ROBOT_SPEED
    model: str = "paper"
    v_max: float = facts.V_MAX
    a_max: float = facts.A_MAX
    spray_time: float = facts.SPRAY_TIME
    stroke: tuple[float, float] = facts.STROKE
    heads: int = facts.HEADS
    head_offsets: tuple[float, ...] = ()
    workspace_depth: float = facts.WORKSPACE_DEPTH
    min_axis_spacing: float = facts.MIN_AXIS_SPACING
    footprint: float = facts.FOOTPRINT
    cover_margin: float = 0.002
    crop_clearance: float = 0.005
    crop_keepout: bool = True
    pass_speed: float = 0.0  # fly-through (DESIGN §15)
    pass_levels: int = 2

    def crop_exclusion(self) -> float | None:
        """Radius (m) around a crop that no spray centre may enter, ``footprint/2 + crop_clearance``
        (DESIGN §16); ``None`` with ``crop_keepout = false``."""
        return float(self.footprint) / 2 + float(self.crop_clearance) if self.crop_keepout else None

    def planning_footprint(self) -> float:
        """Diameter (m) the ``hits`` planner works with: ``footprint − 2·cover_margin``. Pair candidates lie
        exactly ``footprint/2`` from two weeds, so without a margin rounding alone puts half of those weeds just
        outside the disc that the hit test draws (measured: 258 of 344 planned hits on a clustered lane)."""
        return self.footprint - 2 * self.cover_margin

    def validate(self) -> Platform:
        number(self.robot_speed, "platform.robot_speed", lo=0.0, strict=True, unit="m/s")
        if self.model not in MODELS:
            raise InvalidInputError("platform.model", f"must be one of {', '.join(MODELS)}, got {self.model!r}")
        number(self.v_max, "platform.v_max", lo=0.0, strict=True, unit="m/s")
        number(self.a_max, "platform.a_max", lo=0.0, strict=True, unit="m/s²")
        number(self.spray_time, "platform.spray_time", lo=0.0, unit="s")
        if not isinstance(self.stroke, tuple | list) or len(self.stroke) != 2:
            raise InvalidInputError("platform.stroke", f"must be [lo, hi] in m, got {self.stroke!r}")
        lo = number(self.stroke[0], "platform.stroke[0]")
        hi = number(self.stroke[1], "platform.stroke[1]")
        if hi <= lo:
            raise InvalidInputError("platform.stroke", f"must be [lo, hi] with lo < hi, got [{lo}, {hi}]")
        integer(self.heads, "platform.heads", lo=1, hi=MAX_HEADS)
        number(self.workspace_depth, "platform.workspace_depth", lo=0.0, unit="m")
        number(self.min_axis_spacing, "platform.min_axis_spacing", lo=0.0, unit="m")
        number(self.footprint, "platform.footprint", lo=0.0, strict=True, unit="m")
        number(self.cover_margin, "platform.cover_margin", lo=0.0, unit="m")
        crop_clearance(self.crop_clearance, "platform.crop_clearance")
        if not isinstance(self.crop_keepout, bool):
            raise InvalidInputError("platform.crop_keepout", f"must be true or false, got {self.crop_keepout!r}")
        _, spray = self.axis()
        pass_settings(self.pass_speed, self.pass_levels, spray, float(self.footprint), "platform.")
        if not self.planning_footprint() > 0:
            raise InvalidInputError("platform.cover_margin", f"must be less than footprint/2 "
                                    f"({self.footprint / 2:g} m), got {self.cover_margin!r}")
        offs = self.offsets()  # checks that the heads fit the work-space
        if len(offs) > 1:
            gaps = np.diff(np.sort(offs))
            if gaps.min() < self.min_axis_spacing - 1e-12:
                raise InvalidInputError(
                    "platform.heads",
                    f"{self.heads} heads do not fit the {self.workspace_depth:g} m work-space: neighbouring axes "
                    f"are {gaps.min():.4g} m apart, less than min_axis_spacing {self.min_axis_spacing:g} m")
        return self

    def offsets(self) -> np.ndarray:
        """Offsets ``d_i`` (m behind the first axis) of the heads, in head order."""
        if self.head_offsets:
            offs = [number(o, f"platform.head_offsets[{k}]") for k, o in enumerate(self.head_offsets)]
            if len(offs) != self.heads:
                raise InvalidInputError("platform.head_offsets",
                                        f"must list one offset per head ({self.heads}), got {len(offs)}")
            for k, o in enumerate(offs):
                if not 0.0 <= o <= self.workspace_depth:
                    raise InvalidInputError(f"platform.head_offsets[{k}]",
                                            f"must lie in the work-space [0, {self.workspace_depth:g}] m, got {o}")
            return np.array(offs, dtype=float)
        return np.linspace(0.0, self.workspace_depth, self.heads) if self.heads > 1 else np.zeros(1)

    def axis(self) -> tuple[AxisLimits, float]:
        """Axis limits and spray time (s) of the planning model (``paper``: unlimited a, s = 0)."""
        lo, hi = float(self.stroke[0]), float(self.stroke[1])
        if self.model == "paper":
            return AxisLimits(lo, hi, float(self.v_max), None), 0.0
        return AxisLimits(lo, hi, float(self.v_max), float(self.a_max)), float(self.spray_time)

    def initial_heads(self) -> list[Head]:
        """Heads at rest at ``t = 0``, each at the centre of its static sub-section (ids ``0..H-1``)."""
        lo, hi = float(self.stroke[0]), float(self.stroke[1])
        w = (hi - lo) / self.heads
        return [Head(i, float(lo + (i + 0.5) * w), float(d), 0.0) for i, d in enumerate(self.offsets())]


@dataclass(frozen=True)
class Camera:
    """The detector stand-in: a nadir view ``length`` (along x) × ``width`` (across) metres, ``gap`` m ahead."""

    length: float = facts.CAMERA_VIEW_LENGTH_M
    width: float = facts.CAMERA_VIEW_WIDTH_M
    gap: float = facts.CAMERA_GAP_M
    latency: float = 0.1
    frame_rate: float = facts.CAMERA_RATE_HZ
    detect_prob: float = 1.0
    position_noise: float = 0.0

    def validate(self) -> Camera:
        number(self.length, "camera.length", lo=0.0, strict=True, unit="m")
        number(self.width, "camera.width", lo=0.0, strict=True, unit="m")
        number(self.gap, "camera.gap", lo=0.0, unit="m")
        number(self.latency, "camera.latency", lo=0.0, unit="s")
        number(self.frame_rate, "camera.frame_rate", lo=0.0, strict=True, unit="Hz")
        number(self.detect_prob, "camera.detect_prob", lo=0.0, hi=1.0)
        number(self.position_noise, "camera.position_noise", lo=0.0, unit="m")
        return self


@dataclass(frozen=True)
class RunSpec:
    """What to run: the assignment strategy, the planning objective, the seed, and two switches."""

    assign: str = "joint"
    seed: int = 0
    reuse_plans: bool = True
    bound: bool = True
    objective: str = "targets"

    def validate(self) -> RunSpec:
        if self.assign not in STRATEGIES:
            raise InvalidInputError("run.assign", f"must be one of {', '.join(STRATEGIES)}, got {self.assign!r}")
        if self.objective not in OBJECTIVES:
            raise InvalidInputError("run.objective", f"must be one of {', '.join(OBJECTIVES)}, got "
                                    f"{self.objective!r}")
        integer(self.seed, "run.seed", lo=0, hi=MAX_SEED)
        for k in ("reuse_plans", "bound"):
            if not isinstance(getattr(self, k), bool):
                raise InvalidInputError(f"run.{k}", f"must be true or false, got {getattr(self, k)!r}")
        return self


@dataclass(frozen=True)
class SimConfig:
    """Everything one simulated run needs."""

    platform: Platform = dataclasses.field(default_factory=Platform)
    camera: Camera = dataclasses.field(default_factory=Camera)
    field: FieldSpec = dataclasses.field(default_factory=FieldSpec)
    run: RunSpec = dataclasses.field(default_factory=RunSpec)

    def validate(self) -> SimConfig:
        self.platform.validate()
        self.camera.validate()
        self.field.validate()
        self.run.validate()
        self._check_size()
        return self

    def _check_size(self) -> None:
        """A run must stay finite in time and memory (bounds of :mod:`bonnbot_opt.validation`)."""
        p, c, f = self.platform, self.camera, self.field
        travel = f.length + c.gap + c.length + p.workspace_depth  # m the robot drives in one run
        frames = travel / p.robot_speed * c.frame_rate
        if frames > MAX_SIM_FRAMES:
            raise InvalidInputError(
                "(field.length + camera.gap + camera.length + platform.workspace_depth) / platform.robot_speed "
                "× camera.frame_rate",
                f"a run may have at most {MAX_SIM_FRAMES:_} camera frames, got {frames:.3g} "
                f"({travel:g} m at {p.robot_speed:g} m/s and {c.frame_rate:g} Hz)")
        if f.kind == "map":
            return
        width = float(p.stroke[1]) - float(p.stroke[0])
        weeds = f.density * f.length * width
        if weeds > MAX_SIM_WEEDS:
            raise InvalidInputError("field.density × field.length × platform.stroke width",
                                    f"a field may hold at most {MAX_SIM_WEEDS:_} weeds on average, got {weeds:.3g}")
        crops = f.rows * (f.length / f.crop_spacing + 1)
        if crops > MAX_SIM_WEEDS:
            raise InvalidInputError("field.rows × field.length / field.crop_spacing",
                                    f"a field may hold at most {MAX_SIM_WEEDS:_} crop plants, got {crops:.3g}")

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Plain nested dict (TOML/JSON friendly)."""
        out: dict[str, dict[str, Any]] = {}
        for name in SECTIONS:
            sec = dataclasses.asdict(getattr(self, name))
            out[name] = {k: list(v) if isinstance(v, tuple) else v for k, v in sec.items()}
        return out

    def replace(self, **sections: Mapping[str, Any]) -> SimConfig:
        """A copy with keys of sections replaced, e.g. ``cfg.replace(platform={"heads": 8})`` (validated)."""
        return from_dict(_merge(self.to_dict(), {k: dict(v) for k, v in sections.items()}))


SECTIONS: dict[str, type] = {"platform": Platform, "camera": Camera, "field": FieldSpec, "run": RunSpec}


def _merge(base: dict[str, dict[str, Any]], over: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    out = {k: dict(v) for k, v in base.items()}
    for sec, vals in over.items():
        out.setdefault(sec, {}).update(vals)
    return out


def from_dict(data: Mapping[str, Any]) -> SimConfig:
    """A validated :class:`SimConfig` from a nested dict (sections as in the module docstring)."""
    if not isinstance(data, Mapping):
        raise InvalidInputError("config", "must be a table of sections")
    sections: dict[str, Any] = {}
    for sec, vals in data.items():
        if sec not in SECTIONS:
            raise InvalidInputError(str(sec), f"unknown section (allowed: {', '.join(SECTIONS)})")
        cls = SECTIONS[sec]
        if not isinstance(vals, Mapping):
            raise InvalidInputError(sec, "must be a table")
        allowed = [f.name for f in dataclasses.fields(cls)]
        kw = {}
        for k, v in vals.items():
            if k not in allowed:
                raise InvalidInputError(f"{sec}.{k}", f"unknown key (allowed: {', '.join(allowed)})")
            kw[k] = coerce_field(cls, sec, k, v)
        sections[sec] = cls(**kw)
    return SimConfig(**sections).validate()


def parse_value(text: str) -> Any:
    """A CLI override value: a TOML value when it parses (``8``, ``0.5``, ``true``, ``[0, 1.3]``), else the string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text
    except RecursionError:  # an array nested thousands deep
        raise InvalidInputError("--set", f"value must nest at most {MAX_NESTING} levels deep") from None
    except ValueError:  # an integer over Python's 4300-digit conversion limit
        return OversizedInt(len(text.strip().lstrip("+-")))


def resolve_key(key: str) -> tuple[str, str]:
    """``section.key`` for an override key given as ``section.key`` or a bare key unique to one section."""
    key = key.strip()
    if "." in key:
        sec, k = key.split(".", 1)
        if sec not in SECTIONS:
            raise InvalidInputError(key, f"unknown section {sec!r} (allowed: {', '.join(SECTIONS)})")
        if k not in {f.name for f in dataclasses.fields(SECTIONS[sec])}:
            allowed = ", ".join(f.name for f in dataclasses.fields(SECTIONS[sec]))
            raise InvalidInputError(key, f"unknown key (allowed: {allowed})")
        return sec, k
    owners = [s for s, cls in SECTIONS.items() if key in {f.name for f in dataclasses.fields(cls)}]
    if not owners:
        raise InvalidInputError(key, "unknown config key")
    if len(owners) > 1:
        raise InvalidInputError(key, f"ambiguous key, write one of: {', '.join(f'{s}.{key}' for s in owners)}")
    return owners[0], key


def overrides_to_dict(overrides: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """``{"heads": "8", "field.length": 5}`` → ``{"platform": {"heads": 8}, "field": {"length": 5}}``."""
    out: dict[str, dict[str, Any]] = {}
    for key, value in overrides.items():
        sec, k = resolve_key(str(key))
        out.setdefault(sec, {})[k] = parse_value(value) if isinstance(value, str) else value
    return out


def read_toml(path: str | Path) -> dict[str, Any]:
    """The TOML file at ``path`` (UTF-8, nesting and integer bounds of :mod:`bonnbot_opt.io`); errors name it."""
    return _io.read_toml(path, "config")


def load_config(path: str | Path | None = None, overrides: Mapping[str, Any] | None = None,
                extra_sections: tuple[str, ...] = ()) -> SimConfig:
    """The paper's defaults, then the TOML file at ``path`` (if any), then ``overrides``; validated.

    ``extra_sections`` are top-level tables that another reader handles (``sweep``) and are skipped here.
    """
    data: dict[str, Any] = {}
    if path is not None:
        data = {k: v for k, v in read_toml(path).items() if k not in extra_sections}
    for sec, vals in data.items():
        if sec not in SECTIONS:
            allowed = ", ".join((*SECTIONS, *extra_sections))
            raise InvalidInputError(str(sec), f"unknown section (allowed: {allowed})")
        if not isinstance(vals, Mapping):
            raise InvalidInputError(str(sec), "must be a table ([section] with keys)")
    data = _merge(SimConfig().to_dict(), data)
    if overrides:
        data = _merge(data, overrides_to_dict(overrides))
    return from_dict(data)


def default_config() -> SimConfig:
    """The paper's defaults (γ = 0.5 m/s, ϑ = 5 m/s, 4 heads over 0.36 m, 3 rows × 20 m, λ = 10)."""
    return SimConfig().validate()
