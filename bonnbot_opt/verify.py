"""Independent checker of any plan: re-derives feasibility and the objective from the instance alone.

Deliberately written in plain Python (no numpy, none of :mod:`bonnbot_opt.kinematics`, no solver
code) so that a bug in the vectorised code or a solver cannot hide itself. It uses the same rules
as DESIGN §1 and the same feasibility slack (1e-9 s, repeated here on purpose).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from bonnbot_opt.errors import BonnbotError
from bonnbot_opt.model import Instance, Plan

FEAS_TOL_S = 1e-9
TIME_TOL_S = 1e-9
COST_RTOL = 1e-9
COST_ATOL = 1e-12


class PlanInvalidError(BonnbotError, ValueError):
    """A plan broke a rule of DESIGN §1; the message lists every violation found."""


@dataclass
class Verification:
    """The checker's findings. ``ok`` is true when ``errors`` is empty; figures are recomputed."""

    errors: list[str] = field(default_factory=list)
    sprayed: int = 0
    cost: float = 0.0
    travel: float = 0.0
    unreachable: list[Any] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.errors

    def raise_if_invalid(self) -> None:
        if self.errors:
            raise PlanInvalidError(f"plan: {len(self.errors)} violation(s): " + "; ".join(self.errors))

    def to_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "errors": self.errors, "sprayed": self.sprayed, "cost": self.cost,
                "travel": self.travel, "unreachable": self.unreachable}


def _tau(d: float, v: float, a: float | None) -> float:
    d = abs(d)
    if a is None:
        return d / v
    if d <= v * v / a:
        return 2.0 * math.sqrt(d / a)
    return d / v + v / a


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= COST_ATOL + COST_RTOL * max(abs(a), abs(b))


def verify(instance: Instance, plan: Plan) -> Verification:
    """Check ``plan`` against ``instance``; never raises for a bad plan (see ``raise_if_invalid``)."""
    out = Verification()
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
        y_prev, t_prev = head.y, None
        cost = travel = 0.0
        for k, wid in enumerate(route.weeds):
            w = weeds.get(wid)
            if w is None:
                out.errors.append(f"{where}: weed {wid!r} does not exist")
                continue
            if wid in seen_weeds:
                out.errors.append(f"{where}: weed {wid!r} is already in the route of head {seen_weeds[wid]!r}")
            seen_weeds[wid] = route.head
            t = (w.x + head.offset) / gamma
            if route.times and k < len(route.times) and abs(route.times[k] - t) > TIME_TOL_S * max(1.0, abs(t)):
                out.errors.append(f"{where}: weed {wid!r} passes at t={t!r} s, the plan says {route.times[k]!r}")
            if not lo <= w.y <= hi:
                out.errors.append(f"{where}: weed {wid!r} at y={w.y} is outside the stroke [{lo}, {hi}]")
            dy = w.y - y_prev
            if t_prev is None:
                need, have = _tau(dy, v, a), t - head.t_free
                if need > have + FEAS_TOL_S:
                    out.errors.append(
                        f"{where}: first move to weed {wid!r} needs {need:.6g} s, only {have:.6g} s from t_free"
                    )
            else:
                need, have = _tau(dy, v, a) + s, t - t_prev
                if need > have + FEAS_TOL_S:
                    out.errors.append(
                        f"{where}: move to weed {wid!r} needs {need:.6g} s (spray included), only {have:.6g} s"
                    )
            cost += dy * dy
            travel += abs(dy)
            y_prev, t_prev = w.y, t
        if not _close(cost, route.cost):
            out.errors.append(f"{where}: cost is {cost!r} m², the plan says {route.cost!r}")
        if not _close(travel, route.travel):
            out.errors.append(f"{where}: travel is {travel!r} m, the plan says {route.travel!r}")
        out.sprayed += len(route.weeds)
        out.cost += cost
        out.travel += travel
    if plan.sprayed != out.sprayed:
        out.errors.append(f"sprayed: the routes hold {out.sprayed} weeds, the plan says {plan.sprayed}")
    if not _close(out.cost, plan.cost):
        out.errors.append(f"cost: the routes cost {out.cost!r} m², the plan says {plan.cost!r}")
    if not _close(out.travel, plan.travel):
        out.errors.append(f"travel: the routes travel {out.travel!r} m, the plan says {plan.travel!r}")
    # reachability: a weed is reachable iff some head can make it its first target
    for w in instance.weeds:
        reachable = lo <= w.y <= hi and any(
            _tau(w.y - h.y, v, a) <= (w.x + h.offset) / gamma - h.t_free + FEAS_TOL_S for h in instance.heads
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
