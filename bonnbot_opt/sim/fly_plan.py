"""The simulator's joint planner when heads cross weeds at speed (fly-through, DESIGN §15).

The exact joint solvers of the level-expanded problem (``milp-highs``, ``milp-ortools``) take tens of seconds on one
frame's weeds on the shared development machine (54 weeds, λ = 20, 4 heads, 1 m/s: 35 s and 96 s), so the online loop
and the offline figure of a lane use the fast joint solver with a certificate, ``lagrange`` (issue 22 item 4; its plan
is feasible and its count bound proven). Where it is not registered the joint plan is :func:`sequential_plan`: the
heads one after the other in head order, each routed by the exact per-head DP (``dag-dp``) over the weeds the heads
before it left. Either plan is feasible, not optimal (``status = "feasible"``): offline it is a **reference**, not a
bound.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping

import numpy as np

from bonnbot_opt import kinematics
from bonnbot_opt.model import Instance, Plan, WeedId
from bonnbot_opt.planning.planner import build_plan
from bonnbot_opt.planning.planner import plan as core_plan
from bonnbot_opt.solvers.base import available_solvers
from bonnbot_opt.solvers.lagrange import warm_mu, warm_start_option

__all__ = ["crossing_joint_plan", "fast_solver", "moving_hits", "sequential_plan", "warm_mu"]

#: The registered fast joint solver of the crossing problem, used when present.
FAST_CROSSING_SOLVER = "lagrange"
#: The name the sequential plans carry.
SEQUENTIAL = "dag-dp-sequential"


def fast_solver() -> str | None:
    """``lagrange`` when it is registered, else ``None``."""
    return FAST_CROSSING_SOLVER if any(i.name == FAST_CROSSING_SOLVER for i in available_solvers()) else None


def sequential_plan(instance: Instance) -> Plan:
    """Heads in order, each its exact ``dag-dp`` route over the reachable weeds the earlier heads left (the weeds are
    the instance's; crops and ``unsafe`` as :func:`bonnbot_opt.plan` does them). ``status = "feasible"``."""
    t0 = time.perf_counter()
    reach: np.ndarray = np.asarray(kinematics.start_feasibility(instance).any(axis=0))
    left: np.ndarray = reach.copy()
    paths: dict[int, list[int]] = {}
    speeds: dict[int, list[float]] = {}
    unsafe: tuple[WeedId, ...] = ()
    index = instance.weed_index
    for i, head in enumerate(instance.heads):
        idx = np.nonzero(left)[0]
        if idx.size == 0:
            break
        sub = dataclasses.replace(instance, heads=(head,), weeds=tuple(instance.weeds[j] for j in idx.tolist()))
        p = core_plan(sub, assign="joint", solver="dag-dp")
        if i == 0:
            unsafe = p.unsafe
        r = p.routes[0]
        paths[i] = [index[w] for w in r.weeds]
        speeds[i] = [r.speed_of(k) for k in range(len(r.weeds))]
        left[paths[i]] = False
        if unsafe:
            left[[index[w] for w in unsafe]] = False
    out = build_plan(instance, paths, assign="joint", solver=SEQUENTIAL, solve_time_s=time.perf_counter() - t0,
                     unreachable=np.flatnonzero(~reach).tolist(), status="feasible",
                     speeds=speeds if instance.pass_speed > 0 else None)
    return dataclasses.replace(out, unsafe=unsafe) if unsafe else out


def crossing_joint_plan(instance: Instance, warm: Mapping[int, list[int]] | None = None,
                        mu: Mapping[int, float] | None = None) -> Plan:
    """The joint plan of an instance with ``pass_speed > 0``: the fast solver when registered, else
    :func:`sequential_plan` (one head: the exact ``dag-dp``). ``warm`` (online planning: ``{head id: weed ids}``,
    the previous frame's uncommitted routes): the fast solver's warm start instead of its cold subgradient, so a
    frame costs a few exact per-head re-plans (``lagrange``'s ``warm_start``, DESIGN §15); ``mu`` (``{weed id: μ}``,
    the last warm plan's :func:`~bonnbot_opt.solvers.lagrange.warm_mu`, ``{}`` at first): the start also carries
    the multipliers and takes a few subgradient steps from them."""
    if len(instance.heads) == 1:
        return core_plan(instance, assign="joint", solver="dag-dp")
    fast = fast_solver()
    if fast and warm is not None:
        return core_plan(instance, assign="joint", solver=fast,
                         solver_options={"warm_start": warm_start_option(warm, mu)})
    return core_plan(instance, assign="joint", solver=fast) if fast else sequential_plan(instance)


def moving_hits(tree: object, centre: np.ndarray, v: float, spray_time: float, radius: float) -> list[int]:
    """Indices of the points of a :class:`scipy.spatial.cKDTree` within ``radius`` (m) of a nozzle crossing ``centre``
    (lane frame, m) laterally at ``v`` (m/s) for ``spray_time`` (s): within the radius of both window ends
    ``centre ∓ (0, v·s/2)`` (the distance to a segment is convex, its maximum at an end; DESIGN §15)."""
    if v == 0:
        return list(tree.query_ball_point(centre, radius))  # type: ignore[attr-defined]
    half = np.array([0.0, v * spray_time / 2])
    a = set(tree.query_ball_point(centre - half, radius))  # type: ignore[attr-defined]
    b = set(tree.query_ball_point(centre + half, radius))  # type: ignore[attr-defined]
    return sorted(a & b)
