"""Independent checker of any plan: re-derives feasibility and the objective from the instance alone.

Deliberately written in plain Python (no numpy, none of :mod:`bonnbot_opt.kinematics`, no solver
code) so that a bug in the vectorised code or a solver cannot hide itself. It uses the same rules
as DESIGN §1 and the same feasibility slack (1e-9 s, repeated here on purpose).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from bonnbot_opt.errors import BonnbotError
from bonnbot_opt.model import Instance, Plan

FEAS_TOL_S = 1e-9
TIME_TOL_S = 1e-9
COST_RTOL = 1e-9
COST_ATOL = 1e-12
#: Slack (m) of the footprint test ``dx·dx + dy·dy ≤ (footprint/2 + tol)²`` (the same rule as the formulation).
COVER_TOL_M = 1e-9
#: The crop rule (DESIGN §16) has no slack toward the crop: a point is allowed iff every crop has
#: ``dx·dx + dy·dy > R²``, ``R = footprint/2 + crop_clearance``. The ``unsafe`` list is judged with margins of this
#: size (m; the formulation's, repeated here): a weed that a point this far clear can hit must not be listed, and a
#: listed-as-safe weed must be hit by some allowed point within the hit slack (DESIGN §16).
CROP_TOL_M = 1e-8
#: No-spray zones (DESIGN §16): a spray's disc of radius ``R = footprint/2 + zone_clearance (+ pass_speed·s/2)`` must
#: keep more than ``R`` from every zone and inside the boundary, with no slack. ``in_zone`` is judged with a margin
#: of this size (m; the formulation's, repeated here): a weed whose own disc is this far clear must not be listed.
ZONE_TOL_M = 1e-8


class PlanInvalidError(BonnbotError, ValueError):
    """A plan broke a rule of DESIGN §1; the message lists every violation found."""


@dataclass
class Verification:
    """The checker's findings. ``ok`` is true when ``errors`` is empty; figures are recomputed.

    ``sprayed`` counts sprays (under ``targets`` one per weed); ``hits`` the distinct weeds within a spray's
    footprint, ``None`` when the instance has no footprint (nothing is hit-tested then)."""

    errors: list[str] = field(default_factory=list)
    sprayed: int = 0
    cost: float = 0.0
    travel: float = 0.0
    unreachable: list[Any] = field(default_factory=list)
    hits: int | None = None
    unsafe: list[Any] = field(default_factory=list)
    in_zone: list[Any] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.errors

    def raise_if_invalid(self) -> None:
        if self.errors:
            raise PlanInvalidError(f"plan: {len(self.errors)} violation(s): " + "; ".join(self.errors))

    def to_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "errors": self.errors, "sprayed": self.sprayed, "hits": self.hits, "cost": self.cost,
                "travel": self.travel, "unreachable": self.unreachable, "unsafe": self.unsafe,
                "in_zone": self.in_zone}


def _tau(d: float, v: float, a: float | None) -> float:
    d = abs(d)
    if a is None:
        return d / v
    if d <= v * v / a:
        return 2.0 * math.sqrt(d / a)
    return d / v + v / a


# --------------------------------------------------------------------------- fly-through (DESIGN §15), again
# Written apart from bonnbot_opt.kinematics on purpose: the reachable displacements are built from each profile's
# phase durations, and the least duration is the smallest candidate root that passes the exact-duration test.
SPEED_TOL = 1e-12  # m/s: a route's speed is one of the instance's levels k·pass_speed/m


def _fly_bounds(T: float, v0: float, v1: float, vm: float, am: float | None) -> tuple[float, float]:
    """Nearest and farthest displacement (m) in exactly ``T`` s from velocity ``v0`` to ``v1``; (inf, -inf) if none."""
    if am is None:
        return (-vm * T, vm * T) if T >= 0 else (math.inf, -math.inf)
    if am * T < abs(v1 - v0):
        return math.inf, -math.inf
    top = min(vm, (v0 + v1 + am * T) / 2)  # speed up to top, hold it, slow down to v1
    t1, t3 = (top - v0) / am, (top - v1) / am
    far = v0 * t1 + am * t1 * t1 / 2 + top * (T - t1 - t3) + top * t3 - am * t3 * t3 / 2
    bot = max(-vm, (v0 + v1 - am * T) / 2)  # slow down to bot, hold it, speed up to v1
    t1, t3 = (v0 - bot) / am, (v1 - bot) / am
    near = v0 * t1 - am * t1 * t1 / 2 + bot * (T - t1 - t3) + bot * t3 + am * t3 * t3 / 2
    return near, far


def _fly_exact(d: float, T: float, v0: float, v1: float, vm: float, am: float | None) -> bool:
    """Is there a transfer over ``d`` m from ``v0`` to ``v1`` lasting within FEAS_TOL_S of ``T`` s? (The extremes over
    the window lie at its ends: the farthest displacement is convex in the duration, the nearest concave.)"""
    if am is None:  # velocity jumps: only the distance counts (the rest-to-rest rule's form)
        return abs(d) / vm <= T + FEAS_TOL_S
    floor = abs(v1 - v0) / am
    if T + FEAS_TOL_S < floor:
        return False
    ends = [max(T - FEAS_TOL_S, floor), T + FEAS_TOL_S]
    bounds = [_fly_bounds(e, v0, v1, vm, am) for e in ends]
    return min(b[0] for b in bounds) <= d <= max(b[1] for b in bounds)


def _fly_t_min(d: float, v0: float, v1: float, vm: float, am: float | None) -> float:
    """Least duration (s) of a transfer over ``d`` m from ``v0`` to ``v1``: the smallest candidate (the least
    duration for the velocity change, or a duration where the farthest or the nearest displacement equals ``d``,
    in either regime) that passes :func:`_fly_exact`."""
    if am is None:
        return abs(d) / vm
    cands = [abs(v1 - v0) / am]
    q = v0 * v0 + v1 * v1
    for sign in (1.0, -1.0):
        r = (2 * am * d + q) / 2  # farthest = d: peak² = r
        if r >= 0:
            cands.append((2 * sign * math.sqrt(r) - v0 - v1) / am)
        r = (q - 2 * am * d) / 2  # nearest = d: trough² = r
        if r >= 0:
            cands.append((v0 + v1 - 2 * sign * math.sqrt(r)) / am)
    cands.append((d - (2 * vm * vm - q) / (2 * am)) / vm + (2 * vm - v0 - v1) / am)  # farthest, at v_max
    cands.append((-(2 * vm * vm - q) / (2 * am) - d) / vm + (2 * vm + v0 + v1) / am)  # nearest, at -v_max
    ok = [c for c in cands if c >= 0 and _fly_exact(d, c, v0, v1, vm, am)]
    return min(ok) if ok else math.inf


def _speed_ok(instance: Instance, v: float) -> bool:
    """Is ``v`` (m/s) one of the instance's crossing speeds ``k·pass_speed/m``, ``|k| <= m``?"""
    ps, m = instance.pass_speed, instance.pass_levels
    if v == 0:
        return True
    if ps == 0:
        return False
    k = round(v * m / ps)
    return abs(k) <= m and abs(v - k * ps / m) <= SPEED_TOL


def _fly_room(instance: Instance, y: float, v: float) -> bool:
    """Crossing ``y`` at ``v`` keeps the window and the braking distance on both sides inside the stroke."""
    a = instance.axis.a_max
    room = abs(v) * instance.spray_time / 2 + (0.0 if a is None else v * v / (2 * a))
    return abs(v) <= instance.axis.v_max and instance.axis.stroke_lo <= y - room and y + room <= instance.axis.stroke_hi


def _first_ok(instance: Instance, y_from: float, y: float, v: float, have: float, v_from: float = 0.0) -> bool:
    """A head at rest at ``y_from`` crosses ``y`` at ``v`` ``have`` s later (waiting allowed); a head moving at
    ``v_from`` there cannot wait: a transfer of exactly ``have`` s."""
    ax = instance.axis
    d = y - v * instance.spray_time / 2 - y_from
    if v_from != 0:
        return _fly_exact(d, have, v_from, v, ax.v_max, ax.a_max)
    if v == 0:
        return _tau(y - y_from, ax.v_max, ax.a_max) <= have + FEAS_TOL_S
    return _fly_t_min(d, 0.0, v, ax.v_max, ax.a_max) <= have + FEAS_TOL_S


def _next_ok(instance: Instance, y0: float, v0: float, y: float, v: float, gap: float) -> bool:
    """Having crossed ``y0`` at ``v0``, cross ``y`` at ``v`` with window openings ``gap`` s apart."""
    ax, s = instance.axis, instance.spray_time
    if v0 == 0 and v == 0:
        return _tau(y - y0, ax.v_max, ax.a_max) + s <= gap + FEAS_TOL_S
    return _fly_exact((y - v * s / 2) - (y0 + v0 * s / 2), gap - s, v0, v, ax.v_max, ax.a_max)


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= COST_ATOL + COST_RTOL * max(abs(a), abs(b))


class _WeedGrid:
    """Weeds bucketed on a square grid of ``cell`` metres, to find those near a point in plain Python."""

    def __init__(self, weeds: Any, cell: float) -> None:
        self.cell = cell
        self.cells: dict[tuple[int, int], list[Any]] = {}
        for w in weeds:
            self.cells.setdefault((math.floor(w.x / cell), math.floor(w.y / cell)), []).append(w)

    def within(self, x: float, y: float, radius: float) -> list[Any]:
        cx, cy = math.floor(x / self.cell), math.floor(y / self.cell)
        lim = (radius + COVER_TOL_M) ** 2
        out = []
        for i in (cx - 1, cx, cx + 1):
            for j in (cy - 1, cy, cy + 1):
                for w in self.cells.get((i, j), ()):
                    dx, dy = x - w.x, y - w.y
                    if dx * dx + dy * dy <= lim:
                        out.append(w)
        return out


def _check_sprays(instance: Instance, plan: Plan, out: Verification) -> None:
    """Footprint rules: each spray's time is its point's passing time, it lists exactly the weeds within
    ``footprint/2`` of its point, a targets route sprays at its weeds, and ``hits`` counts distinct weeds hit."""
    fp = instance.footprint
    if fp is None:
        if plan.objective_name == "hits" or any(r.sprays for r in plan.routes):
            out.errors.append("footprint: the plan lists sprays but the instance has no footprint")
        return
    radius = fp / 2
    grid = _WeedGrid(instance.weeds, max(radius + 2 * COVER_TOL_M, 1e-6))
    heads = {h.id: h for h in instance.heads}
    hit: set[Any] = set()
    for r_i, route in enumerate(plan.routes):
        where = f"routes[{r_i}] (head {route.head!r})"
        head = heads.get(route.head)
        if head is None:
            continue
        if plan.objective_name == "targets" and route.weeds and len(route.sprays) != len(route.weeds):
            out.errors.append(f"{where}: {len(route.sprays)} sprays for {len(route.weeds)} weeds")
        by_id = {w.id: w for w in instance.weeds}
        for k, sp in enumerate(route.sprays):
            t = (sp.x + head.offset) / instance.robot_speed
            if abs(sp.time - t) > TIME_TOL_S * max(1.0, abs(t)):
                out.errors.append(f"{where}: spray {k} at x={sp.x!r} happens at t={t!r} s, the plan says {sp.time!r}")
            if plan.objective_name == "targets" and k < len(route.weeds):
                w = by_id.get(route.weeds[k])
                if w is not None and (w.x != sp.x or w.y != sp.y):
                    out.errors.append(f"{where}: spray {k} is not at its weed {w.id!r}")
            v = sp.speed or 0.0
            if plan.objective_name == "targets" and k < len(route.weeds) and (sp.speed or 0.0) != route.speed_of(k):
                out.errors.append(f"{where}: spray {k} crosses at {sp.speed!r} m/s, its weed at {route.speed_of(k)!r}")
            if v:  # a moving nozzle hits what stays within the radius through the window: both window ends
                ends = [{w.id for w in grid.within(sp.x, sp.y + e * v * instance.spray_time / 2, radius)}
                        for e in (-1.0, 1.0)]
                truly = ends[0] & ends[1]
            else:
                truly = {w.id for w in grid.within(sp.x, sp.y, radius)}
            listed = set(sp.covers)
            for wid in listed - truly:
                out.errors.append(f"{where}: spray {k} lists weed {wid!r}, which is not within footprint/2 of it")
            for wid in truly - listed:
                out.errors.append(f"{where}: spray {k} hits weed {wid!r} but does not list it")
            hit |= truly
    out.hits = len(hit)
    if plan.hits != out.hits:
        out.errors.append(f"hits: the sprays hit {out.hits} distinct weeds, the plan says {plan.hits}")


def _check_crossing(instance: Instance, out: Verification, where: str, label: str, y: float, v: float, t: float,
                    head: Any, y_prev: float, v_prev: float, t_prev: float | None) -> None:
    """Fly-through rules for one crossing (DESIGN §15): the speed is a level, the crossing keeps window and braking
    distance inside the stroke, and the transfer from the previous crossing (or from rest) exists."""
    if not _speed_ok(instance, v):
        out.errors.append(f"{where}: {label} is crossed at {v!r} m/s, not one of the instance's crossing speeds "
                          f"(k·{instance.pass_speed}/{instance.pass_levels})")
    if not _fly_room(instance, y, v):
        out.errors.append(f"{where}: crossing {label} at {v!r} m/s leaves the stroke (window or braking distance)")
    if t_prev is None:
        if not _first_ok(instance, y_prev, y, v, t - head.t_free, head.v):
            start = "rest" if head.v == 0 else f"{head.v!r} m/s"
            out.errors.append(f"{where}: no first move from {start} reaches {label} at {v!r} m/s in "
                              f"{t - head.t_free:.6g} s")
    elif not _next_ok(instance, y_prev, v_prev, y, v, t - t_prev):
        out.errors.append(f"{where}: no transfer of exactly {t - t_prev - instance.spray_time:.6g} s goes from "
                          f"{v_prev!r} m/s to {label} at {v!r} m/s")
def _circles_meet(ax: float, ay: float, ra: float, bx: float, by: float, rb: float) -> list[tuple[float, float]]:
    """Where circle ``(a, ra)`` meets circle ``(b, rb)`` (plain Python; [] when they do not or share a centre)."""
    dx, dy = bx - ax, by - ay
    d = math.hypot(dx, dy)
    if d == 0.0 or d > ra + rb + 1e-12 or d < abs(ra - rb) - 1e-12:
        return []
    along = (ra * ra - rb * rb + d * d) / (2.0 * d)
    h = math.sqrt(max(ra * ra - along * along, 0.0))
    mx, my = ax + along * dx / d, ay + along * dy / d
    return [(mx - h * dy / d, my + h * dx / d), (mx + h * dy / d, my - h * dx / d)]


class _CropCheck:
    """The crop keep-out from the instance alone (plain Python): which points are allowed, which weeds can be
    aimed at, which can be hit by some allowed point."""

    def __init__(self, instance: Instance) -> None:
        fp = instance.footprint
        self.r = 0.0 if fp is None else fp / 2
        self.R = self.r + instance.crop_clearance
        self.has_footprint = fp is not None
        sweep = instance.pass_speed * instance.spray_time / 2  # the longest half-segment a crossing sweeps (m)
        self.grid = _WeedGrid(instance.crops, max(self.r + self.R + 3 * CROP_TOL_M + sweep, 1e-6))

    def nearest(self, x: float, y: float, half: float = 0.0) -> float:
        """The distance (m) from the segment ``x, [y − half, y + half]`` to the nearest crop within the grid's reach
        (``inf`` when none is that close)."""
        best = math.inf
        for c in self.grid.within(x, y, self.grid.cell):
            ty = min(max(c.y, y - half), y + half)
            best = min(best, math.hypot(x - c.x, ty - c.y))
        return best

    def swept_allowed(self, x: float, y: float, half: float) -> bool:
        """A nozzle crossing ``(x, y)`` laterally sweeps ``x, [y − half, y + half]`` (m) in the valve window: every
        crop farther than ``R`` from that segment (its nearest point clamped in plain Python; ``half = 0``: the
        point rule)."""
        lim = self.R * self.R
        for c in self.grid.within(x, y, self.R + half):
            ty = min(max(c.y, y - half), y + half)
            dx, dy = c.x - x, c.y - ty
            if dx * dx + dy * dy <= lim:
                return False
        return True

    def allowed(self, x: float, y: float, margin: float = 0.0) -> bool:
        """Every crop farther than ``R`` (+ ``margin``, m) from ``(x, y)``."""
        lim = (self.R + margin) ** 2
        for c in self.grid.within(x, y, self.grid.cell):
            dx, dy = x - c.x, y - c.y
            if dx * dx + dy * dy <= lim:
                return False
        return True

    def hittable(self, w: Any, strong: bool) -> bool:
        """Whether an allowed point hits weed ``w``, by the claim of DESIGN §13 (with exclusions): the weed itself or
        a point where an exclusion circle meets the weed's circle or another exclusion circle. ``strong``: a point
        ``CROP_TOL_M`` clear within ``r`` (the planner must then hit it); otherwise any allowed point within
        ``r`` + the hit slack, with exclusion circles a quarter margin out (the planner may hit no more than that)."""
        if self.allowed(w.x, w.y, CROP_TOL_M if strong else 0.0):
            return True
        if not self.has_footprint:
            return False
        rw = self.r if strong else self.r + COVER_TOL_M
        big = self.R + (CROP_TOL_M if strong else CROP_TOL_M / 4)
        near = self.grid.within(w.x, w.y, rw + big)
        pts = [p for c in near for p in _circles_meet(w.x, w.y, rw, c.x, c.y, big)]
        pts += [p for i, c in enumerate(near) for c2 in near[i + 1:] for p in _circles_meet(c.x, c.y, big, c2.x, c2.y,
                                                                                              big)]
        lim = (rw + COVER_TOL_M) ** 2
        margin = CROP_TOL_M / 2 if strong else CROP_TOL_M / 8
        return any((px - w.x) ** 2 + (py - w.y) ** 2 <= lim and self.allowed(px, py, margin) for px, py in pts)


def _check_crops(instance: Instance, plan: Plan, out: Verification) -> None:
    """Crop keep-out (DESIGN §16): no spray point (a targets route's weeds, every listed spray) lies within
    ``footprint/2 + crop_clearance`` of a crop, and ``unsafe`` lists exactly the weeds no allowed point can hit."""
    if not instance.crops:
        for wid in plan.unsafe:
            out.errors.append(f"unsafe: weed {wid!r} is listed but the instance has no crops")
        return
    check = _CropCheck(instance)
    weeds = {w.id: w for w in instance.weeds}
    for r_i, route in enumerate(plan.routes):
        where = f"routes[{r_i}] (head {route.head!r})"
        if plan.objective_name == "hits":
            points = [(f"spray {k}", sp.x, sp.y, sp.speed or 0.0) for k, sp in enumerate(route.sprays)]
        else:  # a targets route sprays at its weeds (_check_sprays holds its listed sprays to them)
            points = [(f"weed {wid!r}", weeds[wid].x, weeds[wid].y, route.speed_of(k))
                      for k, wid in enumerate(route.weeds) if wid in weeds]
        for label, x, y, v in points:
            if not check.allowed(x, y):
                out.errors.append(f"{where}: {label} at ({x!r}, {y!r}) is {check.nearest(x, y):.6g} m from a crop, "
                                  f"within footprint/2 + crop_clearance = {check.R:.6g} m")
            elif v and not check.swept_allowed(x, y, abs(v) * instance.spray_time / 2):
                half = abs(v) * instance.spray_time / 2
                out.errors.append(f"{where}: {label} crossed at {v!r} m/s sweeps ±{half:.6g} m, "
                                  f"{check.nearest(x, y, half):.6g} m from a crop, within footprint/2 + "
                                  f"crop_clearance = {check.R:.6g} m (DESIGN §16)")
    listed = set(plan.unsafe)
    hits = plan.objective_name == "hits"
    for w in instance.weeds:
        if hits:
            must_hit, may_hit = check.hittable(w, strong=True), check.hittable(w, strong=False)
        else:
            must_hit = may_hit = check.allowed(w.x, w.y)
        if not may_hit:
            out.unsafe.append(w.id)
        if w.id in listed and must_hit:
            out.errors.append(f"unsafe: weed {w.id!r} is listed but an allowed spray point can reach it")
        elif w.id not in listed and not may_hit:
            out.errors.append(f"unsafe: weed {w.id!r} cannot be sprayed clear of the crops but is not listed")
    for wid in sorted(listed - {w.id for w in instance.weeds}, key=repr):
        out.errors.append(f"unsafe: weed {wid!r} does not exist")


def _segment_distance(px: float, py: float, a: tuple[float, float], b: tuple[float, float]) -> float:
    """Distance (m) from ``(px, py)`` to the segment ``a``–``b`` (plain Python)."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    L2 = dx * dx + dy * dy
    u = 0.0 if L2 == 0.0 else max(0.0, min(1.0, ((px - a[0]) * dx + (py - a[1]) * dy) / L2))
    return math.hypot(px - (a[0] + u * dx), py - (a[1] + u * dy))


def _edge_distance(px: float, py: float, zone: Any) -> float:
    """Distance (m) from ``(px, py)`` to the nearest edge of ``zone`` (any of its rings)."""
    return min(_segment_distance(px, py, ring[k - 1], ring[k]) for ring in zone.rings() for k in range(len(ring)))


def _inside(px: float, py: float, zone: Any) -> bool:
    """Whether ``(px, py)`` lies inside ``zone`` (even-odd crossings over all its rings; an edge point is judged by
    the distance tests that follow it)."""
    inside = False
    for ring in zone.rings():
        for k in range(len(ring)):
            (ax, ay), (bx, by) = ring[k - 1], ring[k]
            if (ay > py) != (by > py) and px < ax + (py - ay) * (bx - ax) / (by - ay):
                inside = not inside
    return inside


def _zone_slack(instance: Instance, x: float, y: float) -> float:
    """How far (m) the spray disc at ``(x, y)`` keeps from every zone and from the boundary's outside, less its
    radius: ``> 0`` clear, ``≤ 0`` it touches (DESIGN §16; negative inside a zone or outside the boundary)."""
    fp = instance.footprint
    R = (0.0 if fp is None else fp / 2) + instance.zone_clearance + instance.pass_speed * instance.spray_time / 2
    slack = math.inf
    for z in instance.zones:
        d = _edge_distance(x, y, z)
        slack = min(slack, (-d if _inside(x, y, z) else d) - R)
    if instance.boundary is not None:
        d = _edge_distance(x, y, instance.boundary)
        slack = min(slack, (d if _inside(x, y, instance.boundary) else -d) - R)
    return slack


def _check_zones(instance: Instance, plan: Plan, out: Verification) -> None:
    """No-spray zones (DESIGN §16): no spray disc (a targets route's weeds, every listed spray) touches a zone or
    leaves the boundary, and ``in_zone`` lists exactly the weeds whose own disc does."""
    if not instance.zones and instance.boundary is None:
        for wid in plan.in_zone:
            out.errors.append(f"in_zone: weed {wid!r} is listed but the instance has no zones")
        return
    weeds = {w.id: w for w in instance.weeds}
    for r_i, route in enumerate(plan.routes):
        where = f"routes[{r_i}] (head {route.head!r})"
        if plan.objective_name == "hits":
            points = [(f"spray {k}", sp.x, sp.y) for k, sp in enumerate(route.sprays)]
        else:
            points = [(f"weed {wid!r}", weeds[wid].x, weeds[wid].y) for wid in route.weeds if wid in weeds]
        for label, x, y in points:
            slack = _zone_slack(instance, x, y)
            if slack <= 0.0:
                out.errors.append(f"{where}: the spray disc of {label} at ({x!r}, {y!r}) touches a no-spray zone "
                                  f"or leaves the field boundary ({-slack:.6g} m too close)")
    listed = set(plan.in_zone)
    for w in instance.weeds:
        slack = _zone_slack(instance, w.x, w.y)
        if slack <= 0.0:
            out.in_zone.append(w.id)
        if w.id in listed and slack > ZONE_TOL_M:
            out.errors.append(f"in_zone: weed {w.id!r} is listed but its spray disc keeps {slack:.6g} m clear")
        elif w.id not in listed and slack <= 0.0:
            out.errors.append(f"in_zone: weed {w.id!r}'s spray disc touches a zone but it is not listed")
    for wid in sorted(listed - set(weeds), key=repr):
        out.errors.append(f"in_zone: weed {wid!r} does not exist")


def verify(instance: Instance | Mapping[str, Any], plan: Plan | Mapping[str, Any]) -> Verification:
    """Check ``plan`` (a :class:`Plan` or its JSON dict) against ``instance``; never raises for a bad plan: one
    that does not parse is a report with that error (see ``raise_if_invalid``). A bad instance is bad input
    (:class:`~bonnbot_opt.errors.InvalidInputError`)."""
    out = Verification()
    if not isinstance(instance, Instance):
        instance = Instance.from_dict(instance)
    if not isinstance(plan, Plan):
        try:
            plan = Plan.from_dict(plan)
        except ValueError as exc:
            out.errors.append(f"plan: {exc}")
            return out
    v, a, s = instance.axis.v_max, instance.axis.a_max, instance.spray_time
    lo, hi = instance.axis.stroke_lo, instance.axis.stroke_hi
    gamma = instance.robot_speed
    heads = {h.id: h for h in instance.heads}
    weeds = {w.id: w for w in instance.weeds}
    seen_heads: set[Any] = set()
    seen_weeds: dict[Any, Any] = {}
    for r_i, route in enumerate(plan.routes):
        where = f"routes[{r_i}] (head {route.head!r})"
        head = heads.get(route.head)
        if head is None:
            out.errors.append(f"{where}: no such head")
            continue
        if route.head in seen_heads:
            out.errors.append(f"{where}: head has more than one route")
        seen_heads.add(route.head)
        if route.times and len(route.times) != len(route.weeds):
            out.errors.append(f"{where}: {len(route.times)} times for {len(route.weeds)} weeds")
        hits_route = plan.objective_name == "hits"
        if hits_route and route.weeds:
            out.errors.append(f"{where}: a hits plan's route lists sprays, not weeds")
        # the points the head must be at: its weeds (targets) or its spray points (hits)
        stops = ([(f"spray {k}", sp) for k, sp in enumerate(route.sprays)] if hits_route
                 else [(f"weed {wid!r}", weeds.get(wid)) for wid in route.weeds])
        if route.speeds and len(route.speeds) != len(route.weeds):
            out.errors.append(f"{where}: {len(route.speeds)} speeds for {len(route.weeds)} weeds")
        speeds = ([sp.speed or 0.0 for sp in route.sprays] if hits_route
                  else [route.speeds[k] if k < len(route.speeds) else 0.0 for k in range(len(route.weeds))])
        y_prev, t_prev, v_prev = head.y, None, head.v
        cost = travel = 0.0
        for k, (label, w) in enumerate(stops):
            wid = route.weeds[k] if not hits_route else None
            if w is None:
                out.errors.append(f"{where}: weed {wid!r} does not exist")
                continue
            if not hits_route:
                if wid in seen_weeds:
                    out.errors.append(f"{where}: weed {wid!r} is already in the route of head {seen_weeds[wid]!r}")
                seen_weeds[wid] = route.head
            t = (w.x + head.offset) / gamma
            if route.times and k < len(route.times) and abs(route.times[k] - t) > TIME_TOL_S * max(1.0, abs(t)):
                out.errors.append(f"{where}: weed {wid!r} passes at t={t!r} s, the plan says {route.times[k]!r}")
            if not lo <= w.y <= hi:
                out.errors.append(f"{where}: {label} at y={w.y} is outside the stroke [{lo}, {hi}]")
            dy = w.y - y_prev
            vk = speeds[k]
            if vk != 0 or v_prev != 0:  # fly-through (DESIGN §15)
                _check_crossing(instance, out, where, label, w.y, vk, t, head, y_prev, v_prev, t_prev)
            elif t_prev is None:
                need, have = _tau(dy, v, a), t - head.t_free
                if need > have + FEAS_TOL_S:
                    out.errors.append(
                        f"{where}: first move to {label} needs {need:.6g} s, only {have:.6g} s from t_free"
                    )
            else:
                need, have = _tau(dy, v, a) + s, t - t_prev
                if need > have + FEAS_TOL_S:
                    out.errors.append(
                        f"{where}: move to {label} needs {need:.6g} s (spray included), only {have:.6g} s"
                    )
            cost += dy * dy
            travel += abs(dy)
            y_prev, t_prev, v_prev = w.y, t, vk
        if not _close(cost, route.cost):
            out.errors.append(f"{where}: cost is {cost!r} m², the plan says {route.cost!r}")
        if not _close(travel, route.travel):
            out.errors.append(f"{where}: travel is {travel!r} m, the plan says {route.travel!r}")
        out.sprayed += len(stops)
        out.cost += cost
        out.travel += travel
    if plan.sprayed != out.sprayed:
        what = "sprays" if plan.objective_name == "hits" else "weeds"
        out.errors.append(f"sprayed: the routes hold {out.sprayed} {what}, the plan says {plan.sprayed}")
    _check_sprays(instance, plan, out)
    _check_crops(instance, plan, out)
    _check_zones(instance, plan, out)
    if not _close(out.cost, plan.cost):
        out.errors.append(f"cost: the routes cost {out.cost!r} m², the plan says {plan.cost!r}")
    if not _close(out.travel, plan.travel):
        out.errors.append(f"travel: the routes travel {out.travel!r} m, the plan says {plan.travel!r}")
    # reachability: a weed is reachable iff some head can make it its first target (at some crossing speed)
    levels = [0.0] if instance.pass_speed == 0 else [k * instance.pass_speed / instance.pass_levels
                                                     for k in range(-instance.pass_levels, instance.pass_levels + 1)]
    for w in instance.weeds:
        reachable = lo <= w.y <= hi and any(
            _fly_room(instance, w.y, vl) and _first_ok(instance, h.y, w.y, vl, (w.x + h.offset) / gamma - h.t_free, h.v)
            for h in instance.heads for vl in levels
        )
        if not reachable:
            out.unreachable.append(w.id)
    truly = set(out.unreachable)
    for wid in plan.unreachable:
        if wid not in weeds:
            out.errors.append(f"unreachable: weed {wid!r} does not exist")
        elif wid not in truly:
            out.errors.append(f"unreachable: weed {wid!r} is listed but some head can reach it")
    return out
