"""The crop and no-spray-zone check of every valve pulse when its open command goes out (DESIGN §16).

The planner already keeps spray points ``footprint/2 + crop_clearance`` away from the crops it was given; this
guard re-checks each pulse against the crops known *at valve-open time* (a crop reported after the plan, a pose
that moved since) and refuses the open when a crop lies within that radius of where the footprint's centre will be
— of any point of the lateral segment it sweeps while open, for a pulse crossed at speed (DESIGN §15/§16).

Frames and units: crops and poses in the world frame (ENU, m; yaw rad counter-clockwise from world ``x``); a
nozzle's ground point in the robot frame (``x`` forward, ``y`` left, m). Times on the controller's clock (s). The
footprint centre at time ``t`` is the nozzle's robot-frame point at the pose extrapolated from the last observed
pose along its heading at the last speed — the controller's own model of the robot between cycles.

No-spray zones and the field boundary (world-frame :class:`~bonnbot_opt.model.Zone` polygons, :meth:`set_zones`)
are checked at the same moment: the open is refused when the wetted disc (radius ``footprint/2 + zone_clearance``)
would touch a zone or reach outside the boundary (shapely's distances, :mod:`bonnbot_opt.formulations.zones`).

It fails closed: with crops or zones known and no pose observed yet, every open is refused.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from scipy.spatial import cKDTree

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.formulations.zones import polygon
from bonnbot_opt.model import Crop, Instance, Zone
from bonnbot_opt.validation import crop_clearance, number


@dataclass(frozen=True)
class PulseCheck:
    """One checked open: when (s, controller clock), which head, the footprint centre (world, m), the nearest known
    crop's distance (m, ``inf`` when none is known), why it was refused (``None``: allowed) and the centre's
    distance to the nearest no-spray zone or to the outside of the field boundary (m, ``0`` inside a zone or outside
    the field, ``inf`` when none is known)."""

    t: float
    head: int
    x: float
    y: float
    crop_distance: float
    reason: str | None
    zone_distance: float = math.inf


class PulseGuard:
    """Refuses a valve pulse whose footprint would come within ``footprint/2 + clearance`` of a known crop.

    ``footprint_m``: diameter of the wetted disc (m); ``clearance_m``: margin beyond it (m, ``[0, 1]``). Thread-safe:
    the valve bank asks from its thread while the control loop adds crops and poses.
    """

    def __init__(self, footprint_m: float = 0.05, clearance_m: float = 0.005, zone_clearance_m: float = 0.005
                 ) -> None:
        self.footprint_m = number(footprint_m, "crop_guard.footprint_m", lo=0.0, strict=True, unit="m")
        self.clearance_m = crop_clearance(clearance_m, "crop_guard.clearance_m")
        #: the exclusion radius (m): no footprint centre closer than this to a crop
        self.radius = self.footprint_m / 2 + self.clearance_m
        #: the wetted disc's radius (m) that must keep off every zone and inside the boundary
        self.zone_radius = self.footprint_m / 2 + crop_clearance(zone_clearance_m, "crop_guard.zone_clearance_m")
        self._zones: tuple[Zone, ...] = ()
        self._boundary: Zone | None = None
        self._zone_geoms: list[tuple[Any, Any]] = []  # (zone id, shapely polygon)
        self._boundary_geom: Any = None
        self._lock = threading.Lock()
        self._crops = np.zeros((0, 2))
        self._tree: cKDTree | None = None
        self._pose: tuple[float, float, float, float, float] | None = None  # t, x, y, yaw, speed
        #: every open checked while crops were known, allowed or refused, in order
        self.checks: list[PulseCheck] = []

    # -- what the guard knows -----------------------------------------------------------------------
    @property
    def crops(self) -> np.ndarray:
        """The known crops, world frame (m), shape (c, 2)."""
        with self._lock:
            return self._crops.copy()

    def set_crops(self, xy: np.ndarray | list[tuple[float, float]]) -> None:
        """Replace the known crops by ``xy`` (world, m)."""
        arr = self._as_xy(xy)
        with self._lock:
            self._crops = arr
            self._tree = cKDTree(arr) if len(arr) else None

    def add_crops(self, xy: np.ndarray | list[tuple[float, float]]) -> None:
        """Add crops ``xy`` (world, m) to those known."""
        arr = self._as_xy(xy)
        if len(arr):
            with self._lock:
                self._crops = np.concatenate((self._crops, arr))
                self._tree = cKDTree(self._crops)

    def observe(self, t: float, pose: tuple[float, float, float], speed: float) -> None:
        """The robot's world pose ``(x, y, yaw)`` at clock time ``t`` (s) and its forward speed (m/s)."""
        with self._lock:
            self._pose = (float(t), float(pose[0]), float(pose[1]), float(pose[2]), float(speed))

    def set_zones(self, zones: Sequence[Zone], boundary: Zone | None = None) -> None:
        """Replace the known no-spray ``zones`` and the field ``boundary`` (world frame, m); invalid polygons are
        refused naming why."""
        geoms = [(z.id, polygon(z, f"zones[{k}]")) for k, z in enumerate(zones)]
        bgeom = None if boundary is None else polygon(boundary, "boundary")
        with self._lock:
            self._zones, self._boundary = tuple(zones), boundary
            self._zone_geoms, self._boundary_geom = geoms, bgeom

    @property
    def zones(self) -> tuple[tuple[Zone, ...], Zone | None]:
        """The known no-spray zones and the field boundary (world frame)."""
        with self._lock:
            return self._zones, self._boundary

    def crops_in_robot_frame(self, pose: tuple[float, float, float]) -> np.ndarray:
        """The known crops in the robot frame at world ``pose`` (m, shape (c, 2))."""
        c = self.crops
        px, py, yaw = pose
        dx, dy = c[:, 0] - px, c[:, 1] - py
        cs, sn = math.cos(yaw), math.sin(yaw)
        return np.column_stack((cs * dx + sn * dy, -sn * dx + cs * dy))

    def with_crops(self, inst: Instance, to_tool: Callable[[np.ndarray, np.ndarray], tuple[Any, Any]],
                   early: float = 0.0) -> Instance:
        """``inst`` (tool frame, no footprint) with the known crops near its weeds — ``to_tool`` maps world to tool
        coordinates, shifted by ``early`` m like the weeds — and this guard's radius as the clearance, so weeds
        within it are ``unsafe`` and never planned; and with the known zones (the same map, the zone radius as
        their clearance), so weeds whose disc touches one are ``in_zone`` and never planned."""
        zones, boundary = self.zones
        if inst.weeds and (zones or boundary is not None):
            def tool(xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
                tx, ty = to_tool(xs, ys)
                return np.asarray(tx, dtype=float) - early, np.asarray(ty, dtype=float)
            inst = inst.with_zones([z.mapped(tool) for z in zones], None if boundary is None else
                                   boundary.mapped(tool), self.zone_radius)
        crops = self.crops
        if not inst.weeds or not len(crops):
            return inst
        cx, cy = to_tool(crops[:, 0], crops[:, 1])
        cx, cy = np.atleast_1d(np.asarray(cx, dtype=float)) - early, np.atleast_1d(np.asarray(cy, dtype=float))
        reach = self.radius + 1e-3
        near = (cx >= inst.weed_x.min() - reach) & (cx <= inst.weed_x.max() + reach)
        return inst.with_crops([Crop(int(k), float(cx[k]), float(cy[k])) for k in np.nonzero(near)[0].tolist()],
                               self.radius)

    # -- the check ----------------------------------------------------------------------------------
    def centre(self, t: float, nozzle_robot: tuple[float, float]) -> tuple[float, float] | None:
        """World point (m) under the nozzle at robot-frame ``nozzle_robot`` at clock time ``t``; ``None`` before
        the first pose."""
        with self._lock:
            pose = self._pose
        if pose is None:
            return None
        t0, px, py, yaw, v = pose
        cs, sn = math.cos(yaw), math.sin(yaw)
        px, py = px + v * (t - t0) * cs, py + v * (t - t0) * sn
        rx, ry = nozzle_robot
        return px + cs * rx - sn * ry, py + sn * rx + cs * ry

    def check(self, t: float, head: int, nozzle_robot: tuple[float, float], sweep_m: float = 0.0) -> str | None:
        """Why the pulse of ``head`` opening at clock time ``t`` (s) must not open, or ``None`` (no crop within the
        radius and the disc clear of every zone, or nothing known). Every check while crops or zones are known is
        recorded in :attr:`checks`.

        ``sweep_m`` (m, signed, robot-frame ``y``): a crossing nozzle moves from ``nozzle_robot`` to ``nozzle_robot +
        (0, sweep_m)`` while the valve is open (``v·pulse`` at its committed crossing velocity ``v``); the pulse is
        refused when a crop lies within the radius of any point of that segment (DESIGN §16). ``0``: the point."""
        with self._lock:
            tree, crops, zones, bgeom = self._tree, self._crops, list(self._zone_geoms), self._boundary_geom
        if tree is None and not zones and bgeom is None:
            return None
        c = self.centre(t, nozzle_robot)
        if c is None:
            lost = (f"head {head}: no pose yet to place the footprint against {len(crops)} known crops and "
                    f"{len(zones) + (bgeom is not None)} zones")
            self.checks.append(PulseCheck(t, head, math.nan, math.nan, math.nan, lost, math.nan))
            return lost
        d = math.inf if tree is None else float(tree.query(c)[0])
        swept = ""
        if sweep_m and tree is not None:  # the segment's far end, on the same pose (a lateral sweep)
            e = self.centre(t, (nozzle_robot[0], nozzle_robot[1] + sweep_m))
            assert e is not None
            d = _segment_distance(crops, tree, c, e)
            swept = f" (swept {abs(sweep_m) * 1e3:.1f} mm while open)"
        why: str | None = None
        if d * d <= self.radius * self.radius:
            why = (f"head {head}: footprint at ({c[0]:.4f}, {c[1]:.4f}) m{swept} is {d * 1e3:.1f} mm from a crop "
                   f"(keep-out {self.radius * 1e3:.1f} mm)")
        dz, zone_why = self._zone_check(c)
        if why is None and zone_why is not None:
            why = f"head {head}: footprint at ({c[0]:.4f}, {c[1]:.4f}) m {zone_why}"
        self.checks.append(PulseCheck(t, head, float(c[0]), float(c[1]), d, why, dz))
        return why

    def _zone_check(self, c: tuple[float, float]) -> tuple[float, str | None]:
        """The disc at world ``c`` against the zones: the distance (m) to the nearest zone or to the outside of the
        boundary (0 inside a zone or outside the field), and why it touches (``None``: clear)."""
        with self._lock:
            zones, bgeom = list(self._zone_geoms), self._boundary_geom
        pt = shapely.Point(c)
        r = self.zone_radius
        best, why = math.inf, None
        for zid, geom in zones:
            dz = float(shapely.distance(geom, pt))
            if dz <= r and why is None:
                why = (f"is inside no-spray zone {zid!r}" if dz == 0 else
                       f"is {dz * 1e3:.1f} mm from no-spray zone {zid!r} (disc radius {r * 1e3:.1f} mm)")
            best = min(best, dz)
        if bgeom is not None:
            inside = bool(shapely.contains_xy(bgeom, c[0], c[1]))
            db = float(shapely.distance(bgeom.boundary, pt)) if inside else 0.0
            if db <= r and why is None:
                why = ("is outside the field boundary" if not inside else
                       f"is {db * 1e3:.1f} mm from the field boundary (disc radius {r * 1e3:.1f} mm)")
            best = min(best, db)
        return best, why

    @property
    def skipped(self) -> list[PulseCheck]:
        """The refused pulses."""
        return [c for c in self.checks if c.reason is not None]

    @staticmethod
    def _as_xy(xy: np.ndarray | list[tuple[float, float]]) -> np.ndarray:
        arr = np.asarray(xy, dtype=float).reshape(-1, 2)
        if not np.isfinite(arr).all():
            raise InvalidInputError("crops", "positions must be finite numbers (m)")
        return arr


def _segment_distance(crops: np.ndarray, tree: cKDTree, a: tuple[float, float], b: tuple[float, float]) -> float:
    """The distance (m) from the segment ``a``–``b`` (world, m) to the nearest of ``crops`` (``tree`` over them)."""
    a_, b_ = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    mid, half = (a_ + b_) / 2, float(np.hypot(*(b_ - a_))) / 2
    d0 = float(tree.query(mid)[0])
    near = tree.query_ball_point(mid, d0 + half + 1e-9)
    if not near:
        return d0
    ab = b_ - a_
    L2 = float(ab @ ab)
    rel = crops[near] - a_
    u = np.clip(rel @ ab / L2, 0.0, 1.0) if L2 > 0 else np.zeros(len(near))
    off = rel - u[:, None] * ab
    return float(np.sqrt((off * off).sum(axis=1)).min())
