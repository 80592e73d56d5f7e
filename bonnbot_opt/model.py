"""The intervention-planning problem as data (DESIGN §1, §3).

Frames: robot frame, ``x`` in the direction of travel (a weed's ``x`` is its distance in metres
ahead of the first axis at plan time ``t = 0``), ``y`` across the tool (metres, the axes' stroke
is ``[stroke_lo, stroke_hi]``). Times are seconds from plan time.

Everything here is a frozen dataclass. ``Instance.from_dict`` validates every field and raises
:class:`~bonnbot_opt.errors.InvalidInputError` (a ``ValueError``) naming the field and the rule.

Size: the instance and plan schemas (DESIGN §3) with their optional parts — footprint, fly-through (§15), crop
keep-out (§16) — are one contract read and written in one place; a split would scatter the JSON rules.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from bonnbot_opt import platform_facts
from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.io import read_json
from bonnbot_opt.validation import MAX_MAGNITUDE, describe, finite, integer, number, positive
from bonnbot_opt.validation import crop_clearance as _crop_clearance
from bonnbot_opt.validation import crop_clearance as _zone_clearance  # the same rule: [0, 1] m

INSTANCE_SCHEMA = "bonnbot-opt/instance/v1"
PLAN_SCHEMA = "bonnbot-opt/plan/v1"
#: What a plan maximises first: ``targets`` (weeds aimed at, one spray each) or ``hits`` (distinct weeds within
#: a spray's footprint, then fewest sprays); DESIGN §1 and "Cover-aware planning".
OBJECTIVES = ("targets", "hits")
#: Fly-through (DESIGN §15): the default number of crossing-speed levels per direction, and the most accepted.
DEFAULT_PASS_LEVELS = 2
MAX_PASS_LEVELS = 20
#: Slack (m) of a moving head's braking point against the stroke (rounding of y + v·s/2 + v²/2a; DESIGN §15).
MOVING_STOP_TOL_M = 1e-9

WeedId = str | int
HeadId = str | int


# --------------------------------------------------------------------------- validation helpers
def _finite(value: Any, field_: str) -> float:
    return finite(value, field_)  # finite, |v| <= 1e9 (bonnbot_opt.validation)


def _positive(value: Any, field_: str) -> float:
    return positive(value, field_)  # and >= 1e-9


def _non_negative(value: Any, field_: str) -> float:
    v = _finite(value, field_)
    if v < 0:
        raise InvalidInputError(field_, f"must be >= 0, got {describe(value)}")
    return v


def _ident(value: Any, field_: str) -> str | int:
    if isinstance(value, bool) or not isinstance(value, str | int):
        raise InvalidInputError(field_, f"must be a string or an integer, got {describe(value)}")
    if isinstance(value, str) and not value:
        raise InvalidInputError(field_, "must not be empty")
    return value


def _mapping(value: Any, field_: str, allowed: Sequence[str], required: Sequence[str]) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise InvalidInputError(field_, f"must be an object, got {type(value).__name__}")
    unknown = [k for k in value if k not in allowed]
    if unknown:
        where = f"{field_}.{unknown[0]}" if field_ else str(unknown[0])
        raise InvalidInputError(where, f"unknown key (allowed: {', '.join(allowed)})")
    for k in required:
        if k not in value:
            raise InvalidInputError(f"{field_}.{k}" if field_ else k, "is required")
    return value


def _list(value: Any, field_: str) -> list[Any]:
    if not isinstance(value, list | tuple):
        raise InvalidInputError(field_, f"must be a list, got {type(value).__name__}")
    return list(value)


# --------------------------------------------------------------------------- instance
@dataclass(frozen=True)
class AxisLimits:
    """Limits shared by every linear axis. ``a_max=None`` means unlimited (the paper's model)."""

    stroke_lo: float = platform_facts.STROKE[0]
    stroke_hi: float = platform_facts.STROKE[1]
    v_max: float = platform_facts.V_MAX
    a_max: float | None = platform_facts.A_MAX

    def __post_init__(self) -> None:
        lo = _finite(self.stroke_lo, "axis.stroke[0]")
        hi = _finite(self.stroke_hi, "axis.stroke[1]")
        if hi <= lo:
            raise InvalidInputError("axis.stroke", f"must be [lo, hi] with lo < hi, got [{lo}, {hi}]")
        _positive(self.v_max, "axis.v_max")
        if self.a_max is not None:
            if isinstance(self.a_max, bool) or not isinstance(self.a_max, int | float) or not (
                math.isfinite(self.a_max) and self.a_max > 0
            ):
                raise InvalidInputError("axis.a_max", f"must be null or a positive number, got {describe(self.a_max)}")
            positive(self.a_max, "axis.a_max")

    @property
    def width(self) -> float:
        """Stroke length ``W = hi - lo`` (m)."""
        return self.stroke_hi - self.stroke_lo

    def to_dict(self) -> dict[str, Any]:
        return {"stroke": [self.stroke_lo, self.stroke_hi], "v_max": self.v_max, "a_max": self.a_max}

    @classmethod
    def from_dict(cls, d: Any, field_: str = "axis") -> AxisLimits:
        d = _mapping(d, field_, ["stroke", "v_max", "a_max"], ["stroke", "v_max", "a_max"])
        stroke = _list(d["stroke"], f"{field_}.stroke")
        if len(stroke) != 2:
            raise InvalidInputError(f"{field_}.stroke", f"must be [lo, hi], got {len(stroke)} numbers")
        a_max = d["a_max"]  # checked in __post_init__
        return cls(
            _finite(stroke[0], f"{field_}.stroke[0]"),
            _finite(stroke[1], f"{field_}.stroke[1]"),
            _positive(d["v_max"], f"{field_}.v_max"),
            float(a_max) if isinstance(a_max, int | float) and not isinstance(a_max, bool) else a_max,
        )


@dataclass(frozen=True)
class Head:
    """One spray head: its nozzle rides on its own linear axis.

    ``y``: lateral position (m) where it rests from ``t_free`` (s) on; ``offset``: distance (m) of its
    axis behind the first axis (``d_i``).

    ``v`` (m/s, fly-through, DESIGN §15): the head's lateral velocity at ``t_free``; ``0`` (the default, not written):
    at rest. A moving head (an online loop's committed state after a crossing) cannot wait: its first move is a
    transfer of exactly the time to its first target's window; it needs ``pass_speed > 0``.
    """

    id: HeadId
    y: float
    offset: float = 0.0
    t_free: float = 0.0
    v: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"id": self.id, "y": self.y, "offset": self.offset, "t_free": self.t_free}
        if self.v != 0:
            d["v"] = self.v
        return d


@dataclass(frozen=True)
class Weed:
    """A target: ``x`` metres ahead of the first axis at plan time, ``y`` lateral (m)."""

    id: WeedId
    x: float
    y: float

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "x": self.x, "y": self.y}


@dataclass(frozen=True)
class Crop:
    """A crop plant no spray may wet: its stem at ``x`` ahead of the first axis, ``y`` lateral (m; the weeds' frame)."""

    id: WeedId
    x: float
    y: float

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "x": self.x, "y": self.y}


Ring = tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class Zone:
    """A polygon on the ground (the weeds' frame, m; DESIGN §16): a no-spray zone, or the field boundary.

    ``exterior``: its outer ring, ``holes``: rings cut out of it; each ring at least 3 vertices, listed without the
    closing repeat (a repeated first vertex is dropped when read), of non-zero area. The polygon is closed: a point on
    its edge is in it."""

    id: WeedId
    exterior: Ring
    holes: tuple[Ring, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"id": self.id, "exterior": [list(v) for v in self.exterior]}
        if self.holes:
            d["holes"] = [[list(v) for v in ring] for ring in self.holes]
        return d

    def rings(self) -> tuple[Ring, ...]:
        """The exterior, then the holes."""
        return (self.exterior, *self.holes)

    def mapped(self, fn: Any) -> Zone:
        """The zone with every vertex ``(x, y)`` replaced by ``fn(xs, ys)`` (arrays in, two arrays out): a change of
        frame (a rigid one keeps it valid)."""
        def ring(r: Ring) -> Ring:
            xs, ys = fn(np.array([v[0] for v in r], dtype=float), np.array([v[1] for v in r], dtype=float))
            return tuple(zip(np.atleast_1d(xs).tolist(), np.atleast_1d(ys).tolist(), strict=True))
        return Zone(self.id, ring(self.exterior), tuple(ring(h) for h in self.holes))

    @classmethod
    def from_dict(cls, d: Any, f: str = "zone") -> Zone:
        d = _mapping(d, f, ["id", "exterior", "holes"], ["id", "exterior"])
        holes = tuple(_ring(h, f"{f}.holes[{k}]") for k, h in enumerate(_list(d.get("holes", []), f"{f}.holes")))
        return cls(_ident(d["id"], f"{f}.id"), _ring(d["exterior"], f"{f}.exterior"), holes)


def _ring(value: Any, f: str) -> Ring:
    """A ring of ``[x, y]`` pairs (m): finite, at least 3 vertices without the closing repeat, non-zero area."""
    pts = []
    for k, v in enumerate(_list(value, f)):
        if isinstance(v, str | bytes) or not isinstance(v, Sequence) or len(v) != 2:
            raise InvalidInputError(f"{f}[{k}]", f"must be an [x, y] pair, got {describe(v)}")
        pts.append((_finite(v[0], f"{f}[{k}][0]"), _finite(v[1], f"{f}[{k}][1]")))
    if len(pts) > 1 and pts[0] == pts[-1]:
        pts.pop()
    if len(pts) < 3:
        raise InvalidInputError(f, f"a ring needs at least 3 distinct vertices, got {len(pts)}")
    area2 = sum(pts[k - 1][0] * pts[k][1] - pts[k][0] * pts[k - 1][1] for k in range(len(pts)))
    if not area2 or not math.isfinite(area2):
        raise InvalidInputError(f, "a ring must enclose a non-zero area")
    return tuple(pts)


def _check_zones(inst: Instance) -> None:
    """Zones (DESIGN §16): :class:`Zone` objects with unique ids and valid rings; the boundary one too."""
    seen: set[Any] = set()
    named = [(f"zones[{k}]", z) for k, z in enumerate(inst.zones)]
    named += [] if inst.boundary is None else [("boundary", inst.boundary)]
    for f, z in named:
        if not isinstance(z, Zone):
            raise InvalidInputError(f, f"must be a Zone, got {type(z).__name__}")
        _ident(z.id, f"{f}.id")
        if f != "boundary":
            if z.id in seen:
                raise InvalidInputError(f"{f}.id", f"must be unique, {z.id!r} appears twice")
            seen.add(z.id)
        for k, ring in enumerate(z.rings()):
            _ring([list(v) for v in ring], f"{f}.exterior" if k == 0 else f"{f}.holes[{k - 1}]")
    _zone_clearance(inst.zone_clearance, "zone_clearance")


@dataclass(frozen=True)
class Instance:
    """One planning instance (DESIGN §1): robot speed γ (m/s), axis limits, spray time s (s), heads, weeds.

    ``footprint`` (m, optional): diameter of the disc a spray wets on the ground; a spray at ``(x, y)`` hits
    every weed within ``footprint / 2`` of it (DESIGN "Cover-aware planning"). ``None``: not given (the
    ``targets`` objective needs none; ``objective="hits"`` does).

    Fly-through (DESIGN §15): ``pass_speed`` (m/s, ``>= 0``; ``0`` = every weed is sprayed at rest, the
    rest-to-rest model) and ``pass_levels`` ``m`` (``>= 1``): a head crosses a weed at a lateral velocity from
    :attr:`crossing_speeds` ``= {k·pass_speed/m : k = -m..m}``, constant through the valve window.

    ``crops`` (optional, the weeds' frame) and ``crop_clearance`` (m, ≥ 0): a spray point is allowed only if every
    crop lies more than :attr:`crop_exclusion` ``= footprint/2 + crop_clearance`` from it (no footprint: the weed
    itself is the spray point and the radius is the clearance alone); DESIGN §16.

    ``zones`` (no-spray polygons) and ``boundary`` (the field's outline; optional, the weeds' frame) with
    ``zone_clearance`` (m, ≥ 0): a spray's disc of radius :attr:`zone_exclusion` ``= footprint/2 + zone_clearance``
    (with a crossing nozzle's smear) must not touch a zone and must lie inside the boundary; a weed whose own disc
    does not keep to that is ``in_zone`` (DESIGN §16).
    """

    robot_speed: float
    axis: AxisLimits
    spray_time: float
    heads: tuple[Head, ...]
    weeds: tuple[Weed, ...]
    footprint: float | None = None
    pass_speed: float = 0.0  # fly-through (DESIGN §15)
    pass_levels: int = DEFAULT_PASS_LEVELS  # fly-through (DESIGN §15)
    # crop keep-out (DESIGN §16); kept apart from the other fields on purpose
    crops: tuple[Crop, ...] = ()
    crop_clearance: float = 0.0
    # no-spray zones and the field boundary (DESIGN §16)
    zones: tuple[Zone, ...] = ()
    boundary: Zone | None = None
    zone_clearance: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "heads", tuple(self.heads))
        object.__setattr__(self, "weeds", tuple(self.weeds))
        object.__setattr__(self, "crops", tuple(self.crops))
        object.__setattr__(self, "zones", tuple(self.zones))
        _validate(self)

    # ---- derived data (arrays in the order of ``weeds`` / ``heads``)
    @property
    def model(self) -> str:
        """``"paper"`` when ``a_max`` is null and the spray time is 0, else ``"kinematic"``."""
        return "paper" if self.axis.a_max is None and self.spray_time == 0 else "kinematic"

    @cached_property
    def weed_x(self) -> np.ndarray:
        return np.array([w.x for w in self.weeds], dtype=float)

    @cached_property
    def weed_y(self) -> np.ndarray:
        return np.array([w.y for w in self.weeds], dtype=float)

    @cached_property
    def head_y(self) -> np.ndarray:
        return np.array([h.y for h in self.heads], dtype=float)

    @cached_property
    def head_offset(self) -> np.ndarray:
        return np.array([h.offset for h in self.heads], dtype=float)

    @cached_property
    def head_v(self) -> np.ndarray:
        """Lateral velocity (m/s) of each head at its ``t_free`` (fly-through; 0: at rest)."""
        return np.array([h.v for h in self.heads], dtype=float)

    @cached_property
    def head_t_free(self) -> np.ndarray:
        return np.array([h.t_free for h in self.heads], dtype=float)

    @cached_property
    def weed_index(self) -> dict[WeedId, int]:
        return {w.id: j for j, w in enumerate(self.weeds)}

    @cached_property
    def head_index(self) -> dict[HeadId, int]:
        return {h.id: i for i, h in enumerate(self.heads)}

    @cached_property
    def crossing_speeds(self) -> np.ndarray:
        """The crossing velocities ``V`` (m/s, ascending, ``2m + 1`` of them, ``V[m] = 0``): ``k·pass_speed/m``
        for ``k = -m..m``; just ``[0.0]`` when ``pass_speed`` is 0 (DESIGN §15)."""
        if self.pass_speed == 0:
            return np.zeros(1)
        m = self.pass_levels
        return np.array([k * self.pass_speed / m for k in range(-m, m + 1)], dtype=float)

    def passing_times(self) -> np.ndarray:
        """``t[i, j] = (x_j + d_i) / γ``: when weed ``j`` passes head ``i`` (s), shape (H, n)."""
        t: np.ndarray = (self.weed_x[None, :] + self.head_offset[:, None]) / self.robot_speed
        return t

    def in_stroke(self) -> np.ndarray:
        """Boolean mask of weeds inside the stroke (only those can be sprayed)."""
        y = self.weed_y
        return (y >= self.axis.stroke_lo) & (y <= self.axis.stroke_hi)

    def with_weeds(self, weeds: Sequence[Weed]) -> Instance:
        return dataclasses.replace(self, weeds=tuple(weeds))

    def with_heads(self, heads: Sequence[Head]) -> Instance:
        return dataclasses.replace(self, heads=tuple(heads))

    def with_footprint(self, footprint: float | None) -> Instance:
        return dataclasses.replace(self, footprint=footprint)

    def with_pass_speed(self, pass_speed: float, pass_levels: int | None = None) -> Instance:
        """The same instance with crossing speeds up to ``pass_speed`` (m/s) in ``pass_levels`` levels (DESIGN §15).

        With ``pass_speed = 0`` a moving head (``Head.v``) becomes the head at rest where it stops, braking at once at
        ``a_max``, from the time it stops: every rest-to-rest plan from there is one the moving head can fly (brake,
        then move), so a rest-to-rest plan of the result is feasible for the instance."""
        levels = self.pass_levels if pass_levels is None else pass_levels
        heads = self.heads
        if pass_speed == 0 and any(h.v != 0 for h in heads):
            a = self.axis.a_max
            heads = tuple(h if h.v == 0 else dataclasses.replace(
                h, y=min(max(h.y + (0.0 if a is None else h.v * abs(h.v) / (2 * a)), self.axis.stroke_lo),
                         self.axis.stroke_hi),
                t_free=h.t_free + (0.0 if a is None else abs(h.v) / a), v=0.0) for h in heads)
        return dataclasses.replace(self, heads=heads, pass_speed=pass_speed, pass_levels=levels)
    # ---- crop keep-out (DESIGN §16)
    def with_crops(self, crops: Sequence[Crop], crop_clearance: float | None = None) -> Instance:
        """The same instance with ``crops`` (and ``crop_clearance``, m, when given)."""
        return dataclasses.replace(self, crops=tuple(crops), crop_clearance=(
            self.crop_clearance if crop_clearance is None else crop_clearance))

    @property
    def crop_exclusion(self) -> float:
        """Radius (m) around a crop in which no spray point may lie: ``footprint/2 + crop_clearance``."""
        return (0.0 if self.footprint is None else self.footprint / 2) + self.crop_clearance

    @cached_property
    def crop_xy(self) -> np.ndarray:
        """Crop positions, shape (c, 2) (m)."""
        return np.array([(c.x, c.y) for c in self.crops], dtype=float).reshape(-1, 2)

    # ---- no-spray zones and the field boundary (DESIGN §16)
    def with_zones(self, zones: Sequence[Zone], boundary: Zone | None = None,
                   zone_clearance: float | None = None) -> Instance:
        """The same instance with no-spray ``zones``, the field ``boundary`` (and ``zone_clearance``, m, when given)."""
        return dataclasses.replace(self, zones=tuple(zones), boundary=boundary, zone_clearance=(
            self.zone_clearance if zone_clearance is None else zone_clearance))

    @property
    def has_zones(self) -> bool:
        return bool(self.zones) or self.boundary is not None

    @property
    def zone_exclusion(self) -> float:
        """Radius (m) of the disc that must keep off every zone and inside the boundary: ``footprint/2 +
        zone_clearance``, plus ``pass_speed · spray_time / 2`` (a crossing nozzle's smear, DESIGN §15)."""
        return ((0.0 if self.footprint is None else self.footprint / 2) + self.zone_clearance
                + self.pass_speed * self.spray_time / 2)

    # ---- JSON
    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "schema": INSTANCE_SCHEMA,
            "robot_speed": self.robot_speed,
            "axis": self.axis.to_dict(),
            "spray_time": self.spray_time,
        }
        if self.footprint is not None:
            d["footprint"] = self.footprint
        if self.pass_speed != 0 or self.pass_levels != DEFAULT_PASS_LEVELS:  # fly-through (DESIGN §15)
            d["pass_speed"], d["pass_levels"] = self.pass_speed, self.pass_levels
        d["heads"] = [h.to_dict() for h in self.heads]
        d["weeds"] = [w.to_dict() for w in self.weeds]
        if self.crops or self.crop_clearance:  # crop keep-out (DESIGN §16); absent: instance/v1 as before
            d["crops"] = [c.to_dict() for c in self.crops]
            d["crop_clearance"] = self.crop_clearance
        if self.has_zones or self.zone_clearance:  # no-spray zones (DESIGN §16); absent: as before
            d["zones"] = [z.to_dict() for z in self.zones]
            if self.boundary is not None:
                d["boundary"] = self.boundary.to_dict()
            d["zone_clearance"] = self.zone_clearance
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n"

    @classmethod
    def from_dict(cls, d: Any) -> Instance:
        keys = ["schema", "robot_speed", "axis", "spray_time", "heads", "weeds", "footprint"]
        keys += ["pass_speed", "pass_levels"]  # fly-through (DESIGN §15), optional
        keys += ["crops", "crop_clearance"]  # crop keep-out (DESIGN §16), optional
        keys += ["zones", "boundary", "zone_clearance"]  # no-spray zones (DESIGN §16), optional
        d = _mapping(d, "", keys, ["robot_speed", "axis", "spray_time", "heads", "weeds"])
        if "schema" in d and d["schema"] != INSTANCE_SCHEMA:
            raise InvalidInputError("schema", f"must be {INSTANCE_SCHEMA!r}, got {d['schema']!r}")
        axis = AxisLimits.from_dict(d["axis"])
        heads = []
        for i, h in enumerate(_list(d["heads"], "heads")):
            f = f"heads[{i}]"
            h = _mapping(h, f, ["id", "y", "offset", "t_free", "v"], ["id", "y", "offset", "t_free"])
            heads.append(
                Head(
                    _ident(h["id"], f"{f}.id"),
                    _finite(h["y"], f"{f}.y"),
                    _non_negative(h["offset"], f"{f}.offset"),
                    _non_negative(h["t_free"], f"{f}.t_free"),
                    _finite(h.get("v", 0.0), f"{f}.v"),  # fly-through (DESIGN §15), optional
                )
            )
        weeds = _points_from(d["weeds"], "weeds", Weed)
        crops = _points_from(d.get("crops", []), "crops", Crop)
        zones = tuple(Zone.from_dict(z, f"zones[{k}]") for k, z in enumerate(_list(d.get("zones", []), "zones")))
        boundary = None if d.get("boundary") is None else Zone.from_dict(d["boundary"], "boundary")
        return cls(
            _positive(d["robot_speed"], "robot_speed"),
            axis,
            _non_negative(d["spray_time"], "spray_time"),
            tuple(heads),
            tuple(weeds),
            None if d.get("footprint") is None else _positive(d["footprint"], "footprint"),
            number(d.get("pass_speed", 0.0), "pass_speed", lo=0.0, unit="m/s"),
            integer(d.get("pass_levels", DEFAULT_PASS_LEVELS), "pass_levels", lo=1, hi=MAX_PASS_LEVELS),
            tuple(crops),
            _crop_clearance(d.get("crop_clearance", 0.0), "crop_clearance"),
            zones,
            boundary,
            _zone_clearance(d.get("zone_clearance", 0.0), "zone_clearance"),
        )


def _validate(inst: Instance) -> None:
    """Rules that hold for an instance however it was built (from JSON or in Python)."""
    _positive(inst.robot_speed, "robot_speed")
    _non_negative(inst.spray_time, "spray_time")
    if inst.footprint is not None:
        _positive(inst.footprint, "footprint")
    if not isinstance(inst.axis, AxisLimits):
        raise InvalidInputError("axis", "must be an AxisLimits")
    if len(inst.heads) == 0:
        raise InvalidInputError("heads", "must list at least one head")
    seen: set[Any] = set()
    lo, hi = inst.axis.stroke_lo, inst.axis.stroke_hi
    for i, h in enumerate(inst.heads):
        f = f"heads[{i}]"
        _ident(h.id, f"{f}.id")
        if h.id in seen:
            raise InvalidInputError(f"{f}.id", f"must be unique, {h.id!r} appears twice")
        seen.add(h.id)
        y = _finite(h.y, f"{f}.y")
        if not lo <= y <= hi:
            raise InvalidInputError(f"{f}.y", f"must lie inside the stroke [{lo}, {hi}], got {y}")
        _non_negative(h.offset, f"{f}.offset")
        _non_negative(h.t_free, f"{f}.t_free")
    _check_points(inst.weeds, "weeds")
    _check_points(inst.crops, "crops", Crop)  # crop keep-out (DESIGN §16)
    _crop_clearance(inst.crop_clearance, "crop_clearance")
    _check_zones(inst)  # no-spray zones (DESIGN §16)
    _validate_pass(inst)


def _points_from(value: Any, name: str, kind: type[Weed] | type[Crop]) -> tuple[Any, ...]:
    """A JSON list of ``{id, x, y}`` (weeds or crops) as ``kind`` objects, each field checked."""
    out = []
    for j, w in enumerate(_list(value, name)):
        f = f"{name}[{j}]"
        w = _mapping(w, f, ["id", "x", "y"], ["id", "x", "y"])
        out.append(kind(_ident(w["id"], f"{f}.id"), _finite(w["x"], f"{f}.x"), _finite(w["y"], f"{f}.y")))
    return tuple(out)


def _check_points(items: Sequence[Any], name: str, kind: type | None = None) -> None:
    """Points (weeds, crops) with unique ids and finite positions (and of class ``kind`` when given)."""
    if _plainly_valid(items, kind):
        return
    seen: set[Any] = set()
    for j, w in enumerate(items):
        f = f"{name}[{j}]"
        if kind is not None and not isinstance(w, kind):
            raise InvalidInputError(f, f"must be a {kind.__name__}, got {type(w).__name__}")
        _ident(w.id, f"{f}.id")
        if w.id in seen:
            raise InvalidInputError(f"{f}.id", f"must be unique, {w.id!r} appears twice")
        seen.add(w.id)
        _finite(w.x, f"{f}.x")
        _finite(w.y, f"{f}.y")


def _plainly_valid(items: Sequence[Any], kind: type | None) -> bool:
    """Do all ``items`` pass :func:`_check_points` with plain fields (ids ``int`` or non-empty ``str``, positions
    ``float`` within ±:data:`~bonnbot_opt.validation.MAX_MAGNITUDE`, ``NaN`` and ``inf`` fail the comparison)? A
    check without building field names (the simulator builds a few instances a frame); ``False`` leaves the rules
    and their messages to the per-point loop (other types, an error)."""
    seen: set[Any] = set()
    for w in items:
        if kind is not None and not isinstance(w, kind):
            return False
        i, x, y = w.id, w.x, w.y
        t = type(i)
        if not (t is int or (t is str and i)) or type(x) is not float or type(y) is not float:
            return False
        if not (-MAX_MAGNITUDE <= x <= MAX_MAGNITUDE and -MAX_MAGNITUDE <= y <= MAX_MAGNITUDE):
            return False
        seen.add(i)
    return len(seen) == len(items)


def _validate_pass(inst: Instance) -> None:
    """Fly-through rules (DESIGN §15): ``pass_speed >= 0`` m/s, ``1 <= pass_levels <= 20``, and a nozzle crossing
    at ``pass_speed`` must stay inside its own footprint's radius through the valve window."""
    ps = number(inst.pass_speed, "pass_speed", lo=0.0, unit="m/s")
    object.__setattr__(inst, "pass_speed", ps)
    integer(inst.pass_levels, "pass_levels", lo=1, hi=MAX_PASS_LEVELS)
    ax = inst.axis
    for i, h in enumerate(inst.heads):  # a moving head (DESIGN §15): a crossing's end state, so it can brake in stroke
        v = _finite(h.v, f"heads[{i}].v")
        if v == 0:
            continue
        if ps == 0:
            raise InvalidInputError(f"heads[{i}].v", f"a moving head needs pass_speed > 0, got v = {v} m/s")
        brake = h.y + (0.0 if ax.a_max is None else v * abs(v) / (2 * ax.a_max))
        if abs(v) > ax.v_max or not ax.stroke_lo - MOVING_STOP_TOL_M <= brake <= ax.stroke_hi + MOVING_STOP_TOL_M:
            raise InvalidInputError(f"heads[{i}].v", f"|v| must be <= v_max and the head must stop inside the stroke "
                                    f"[{ax.stroke_lo}, {ax.stroke_hi}], got v = {v} m/s at y = {h.y} "
                                    f"(stops at {brake})")
    if inst.footprint is not None and ps * inst.spray_time / 2 >= inst.footprint / 2:
        raise InvalidInputError("pass_speed", f"pass_speed·spray_time/2 must be < footprint/2 (a crossing nozzle "
                                f"smears past its own disc), got {ps}·{inst.spray_time}/2 >= {inst.footprint}/2")


def load_instance(source: str | os.PathLike[str] | Mapping[str, Any]) -> Instance:
    """An :class:`Instance` from a JSON file path or an already parsed dict (validated)."""
    if not isinstance(source, str | os.PathLike):
        return Instance.from_dict(source)  # a dict, or anything else: from_dict names what is wrong
    return Instance.from_dict(read_json(source, "instance"))


# --------------------------------------------------------------------------- plans
@dataclass(frozen=True)
class Spray:
    """One spray: the nozzle's ground point ``(x, y)`` (m, robot frame at plan time), when it happens
    ``time = (x + d_i)/γ`` (s), and the weeds within ``footprint / 2`` of the point (``covers``).

    ``speed`` (m/s, fly-through, DESIGN §15): the nozzle's lateral velocity through the valve window, which it
    crosses the point at (``y - speed·s/2`` when the valve opens, ``y + speed·s/2`` when it closes); ``covers`` then
    lists the weeds within ``footprint / 2`` of the nozzle through the whole window. ``None``: a rest-to-rest plan
    (the key is not written); ``0.0``: a stop in a fly-through plan."""

    x: float
    y: float
    time: float
    covers: tuple[WeedId, ...] = ()
    speed: float | None = None

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"x": self.x, "y": self.y, "time": self.time, "covers": list(self.covers)}
        if self.speed is not None:
            d["speed"] = self.speed
        return d


@dataclass(frozen=True)
class Route:
    """The weeds one head sprays, in order, with their passing times ``t_ij`` (s).

    ``cost`` is ``Σ (Δy)²`` (m²) and ``travel`` ``Σ |Δy|`` (m), first move from the head's ``y`` included.

    ``sprays`` (only when the instance has a ``footprint``): the route's spray points in order, each with the
    weeds it hits. Under ``objective="hits"`` the route is its sprays (``weeds`` and ``times`` are empty); under
    ``"targets"`` there is one spray per weed, at the weed.

    ``speeds`` (m/s, fly-through, DESIGN §15): one per weed, the lateral velocity the nozzle crosses it at
    (constant through the valve window ``[t, t + s]``; ``0.0``: it stops there). Empty in a rest-to-rest plan
    (every weed a stop; the key is not written), so a ``pass_speed = 0`` plan is what it was before.
    """

    head: HeadId
    weeds: tuple[WeedId, ...] = ()
    times: tuple[float, ...] = ()
    cost: float = 0.0
    travel: float = 0.0
    sprays: tuple[Spray, ...] = ()
    speeds: tuple[float, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "head": self.head,
            "weeds": list(self.weeds),
            "times": list(self.times),
            "cost": self.cost,
            "travel": self.travel,
        }
        if self.speeds:
            d["speeds"] = list(self.speeds)
        if self.sprays:
            d["sprays"] = [s.to_dict() for s in self.sprays]
        return d

    def speed_of(self, k: int) -> float:
        """The crossing speed (m/s) at the route's ``k``-th weed (``0.0`` in a rest-to-rest route)."""
        return self.speeds[k] if self.speeds else 0.0


@dataclass(frozen=True)
class Plan:
    """A plan: one route per head (DESIGN §3 ``bonnbot-opt/plan/v1``).

    ``sprayed`` counts the weeds in all routes, ``cost`` (m²) and ``travel`` (m) sum over routes,
    ``unreachable`` lists weeds no head can reach (outside the stroke, already passed, or too far
    for the first move), ``solve_time_s`` is the wall time of assignment plus routing.

    ``status`` is ``optimal`` unless a limit stopped a solver early (``time_limit``, ``gap_limit``, …; the
    plan is then the best feasible one found, with incumbent and bound in ``stats``). The wall time splits
    into ``build_s`` (formulation: route DAG, MILP matrices, flow arcs), ``setup_s`` (solver start-up:
    loading the model into the back-end, plus one-time process start-up on a solver's first call, when
    ``stats["cold"]`` is true) and ``solve_s`` (the back-end's run); ``solve_time_s`` is their sum.
    ``objective_name`` is ``"targets"`` (one spray per weed) or ``"hits"`` (spray points that may hit several
    weeds; ``sprayed`` then counts sprays). ``hits`` counts the distinct weeds within a spray's footprint
    (= ``sprayed`` for a plan without footprint data).
    """

    routes: tuple[Route, ...]
    sprayed: int
    cost: float
    travel: float
    assign: str
    solver: str
    solve_time_s: float = 0.0
    unreachable: tuple[WeedId, ...] = ()
    stats: dict[str, Any] = field(default_factory=dict, compare=False)
    status: str = "optimal"
    build_s: float = field(default=0.0, compare=False)
    setup_s: float = field(default=0.0, compare=False)
    solve_s: float = field(default=0.0, compare=False)
    hits: int | None = None
    objective_name: str = "targets"
    #: weeds that no crop-safe spray point can hit (DESIGN §16), never sprayed; listed beside ``unreachable``
    unsafe: tuple[WeedId, ...] = ()
    #: weeds whose own spray disc touches a no-spray zone or leaves the field boundary (DESIGN §16), never sprayed
    in_zone: tuple[WeedId, ...] = ()

    def __post_init__(self) -> None:
        if self.hits is None:
            object.__setattr__(self, "hits", self.sprayed)

    @property
    def has_sprays(self) -> bool:
        return self.objective_name == "hits" or any(r.sprays for r in self.routes)

    @property
    def n_sprays(self) -> int:
        """Number of sprays (valve openings) of the plan."""
        return sum(len(r.sprays) if r.sprays else len(r.weeds) for r in self.routes)

    def route_of(self, head: HeadId) -> Route:
        for r in self.routes:
            if r.head == head:
                return r
        raise KeyError(head)

    @property
    def objective(self) -> tuple[int, float]:
        """``(sprayed, cost)``: the lexicographic objective (more sprayed, then less cost, is better)."""
        return self.sprayed, self.cost

    def to_dict(self) -> dict[str, Any]:
        routes = [r.to_dict() for r in self.routes]
        d = {
            "schema": PLAN_SCHEMA,
            "routes": routes,
            "sprayed": self.sprayed,
            "cost": self.cost,
            "travel": self.travel,
            "assign": self.assign,
            "solver": self.solver,
            "solve_time_s": self.solve_time_s,
            "unreachable": list(self.unreachable),
            "status": self.status,
            "build_s": self.build_s,
            "setup_s": self.setup_s,
            "solve_s": self.solve_s,
        }
        if self.has_sprays:
            d["objective"] = self.objective_name
            d["hits"] = self.hits
            for r in routes:  # an idle head's route too: every route of a plan with sprays lists them
                r.setdefault("sprays", [])
        if self.unsafe:
            d["unsafe"] = list(self.unsafe)
        if self.in_zone:
            d["in_zone"] = list(self.in_zone)
        if self.stats:
            d["stats"] = self.stats
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n"

    @classmethod
    def from_dict(cls, d: Any) -> Plan:
        keys = ["schema", "routes", "sprayed", "cost", "travel", "assign", "solver", "solve_time_s",
                "unreachable", "stats", "status", "build_s", "setup_s", "solve_s", "objective", "hits"]
        keys += ["unsafe", "in_zone"]  # crop keep-out, no-spray zones (DESIGN §16)
        d = _mapping(d, "", keys, ["routes"])
        if "schema" in d and d["schema"] != PLAN_SCHEMA:
            raise InvalidInputError("schema", f"must be {PLAN_SCHEMA!r}, got {d['schema']!r}")
        routes = []
        for i, r in enumerate(_list(d["routes"], "routes")):
            f = f"routes[{i}]"
            r = _mapping(r, f, ["head", "weeds", "times", "cost", "travel", "sprays", "speeds"], ["head", "weeds"])
            weeds = tuple(_ident(w, f"{f}.weeds[{k}]") for k, w in enumerate(_list(r["weeds"], f"{f}.weeds")))
            times = tuple(
                _finite(t, f"{f}.times[{k}]") for k, t in enumerate(_list(r.get("times", []), f"{f}.times"))
            )
            if "times" in r and len(times) != len(weeds):
                raise InvalidInputError(f"{f}.times", f"must have one time per weed ({len(weeds)}), got {len(times)}")
            speeds = tuple(  # fly-through (DESIGN §15)
                _finite(v, f"{f}.speeds[{k}]") for k, v in enumerate(_list(r.get("speeds", []), f"{f}.speeds"))
            )
            if "speeds" in r and len(speeds) != len(weeds):
                raise InvalidInputError(f"{f}.speeds",
                                        f"must have one speed per weed ({len(weeds)}), got {len(speeds)}")
            routes.append(
                Route(
                    _ident(r["head"], f"{f}.head"),
                    weeds,
                    times,
                    _non_negative(r.get("cost", 0.0), f"{f}.cost"),
                    _non_negative(r.get("travel", 0.0), f"{f}.travel"),
                    _sprays_from(r.get("sprays", []), f"{f}.sprays"),
                    speeds,
                )
            )
        sprayed = d.get("sprayed", sum(len(r.sprays) or len(r.weeds) for r in routes))
        if isinstance(sprayed, bool) or not isinstance(sprayed, int) or sprayed < 0:
            raise InvalidInputError("sprayed", f"must be a non-negative integer, got {sprayed!r}")
        unreachable = tuple(
            _ident(w, f"unreachable[{k}]") for k, w in enumerate(_list(d.get("unreachable", []), "unreachable"))
        )
        unsafe = tuple(_ident(w, f"unsafe[{k}]") for k, w in enumerate(_list(d.get("unsafe", []), "unsafe")))
        in_zone = tuple(_ident(w, f"in_zone[{k}]") for k, w in enumerate(_list(d.get("in_zone", []), "in_zone")))
        stats = d.get("stats", {})
        if not isinstance(stats, Mapping):
            raise InvalidInputError("stats", "must be an object")
        status = d.get("status", "optimal")
        if not isinstance(status, str) or not status:
            raise InvalidInputError("status", f"must be a non-empty string, got {status!r}")
        objective = d.get("objective", "targets")
        if objective not in OBJECTIVES:
            raise InvalidInputError("objective", f"must be one of {', '.join(OBJECTIVES)}, got {objective!r}")
        hits = d.get("hits", sprayed)
        if isinstance(hits, bool) or not isinstance(hits, int) or hits < 0:
            raise InvalidInputError("hits", f"must be a non-negative integer, got {hits!r}")
        return cls(
            tuple(routes),
            sprayed,
            _non_negative(d.get("cost", sum(r.cost for r in routes)), "cost"),
            _non_negative(d.get("travel", sum(r.travel for r in routes)), "travel"),
            str(d.get("assign", "")),
            str(d.get("solver", "")),
            _non_negative(d.get("solve_time_s", 0.0), "solve_time_s"),
            unreachable,
            dict(stats),
            status,
            _non_negative(d.get("build_s", 0.0), "build_s"),
            _non_negative(d.get("setup_s", 0.0), "setup_s"),
            _non_negative(d.get("solve_s", 0.0), "solve_s"),
            hits,
            objective,
            unsafe,
            in_zone,
        )


def _sprays_from(value: Any, field_: str) -> tuple[Spray, ...]:
    out = []
    for k, sp in enumerate(_list(value, field_)):
        f = f"{field_}[{k}]"
        sp = _mapping(sp, f, ["x", "y", "time", "covers", "speed"], ["x", "y", "time"])
        covers = tuple(_ident(w, f"{f}.covers[{i}]") for i, w in enumerate(_list(sp.get("covers", []), f"{f}.covers")))
        speed = None if sp.get("speed") is None else _finite(sp["speed"], f"{f}.speed")
        out.append(Spray(_finite(sp["x"], f"{f}.x"), _finite(sp["y"], f"{f}.y"), _finite(sp["time"], f"{f}.time"),
                         covers, speed))
    return tuple(out)


def load_plan(source: str | os.PathLike[str] | Mapping[str, Any]) -> Plan:
    """A :class:`Plan` from a JSON file path or a parsed dict."""
    if not isinstance(source, str | os.PathLike):
        return Plan.from_dict(source)
    return Plan.from_dict(read_json(source, "plan"))
