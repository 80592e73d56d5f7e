"""``plan(instance, assign=…, solver=…)``: the one entry point from an instance to a :class:`Plan`.

``assign="joint"`` (default) solves assignment and routing together with a joint solver (default
``flow``; also ``milp-highs``, ``milp-ortools``, ``brute``; any route solver when there is one head).
``distance``/``static``/``dynamic`` divide the reachable weeds first, then route each head alone with
a route solver (default ``dag-dp``).
"""

from __future__ import annotations

import time

import numpy as np

from bonnbot_opt import assignment, kinematics
from bonnbot_opt.formulations.route_graph import RoutingGraph
from bonnbot_opt.model import Instance, Plan, Route
from bonnbot_opt.solvers.base import get_solver

DEFAULT_ROUTE_SOLVER = "dag-dp"
DEFAULT_JOINT_SOLVER = "flow"


def default_solver(assign: str) -> str:
    return DEFAULT_JOINT_SOLVER if assign == "joint" else DEFAULT_ROUTE_SOLVER


def plan(instance: Instance, assign: str = "joint", solver: str | None = None) -> Plan:
    """An optimal plan for ``instance`` under assignment strategy ``assign`` with ``solver``.

    Optimal means (DESIGN §1): the most weeds sprayed, then the least ``Σ Δy²``; for the dividing
    strategies, optimal per head given the division.
    """
    assignment.check_strategy(assign)
    solver = solver or default_solver(assign)
    s = get_solver(solver)
    t0 = time.perf_counter()
    reach = kinematics.start_feasibility(instance).any(axis=0)
    paths: dict[int, list[int]] = {}  # head index -> weed indices in visiting order
    stats: dict[str, object] = {}
    if assign == "joint":
        graph = RoutingGraph.build(instance)
        sol = s.solve(graph)
        for h, path in enumerate(sol.paths):
            paths[int(graph.heads[h])] = graph.weeds[path].tolist() if path else []
        stats.update(sol.stats)
    else:
        groups = assignment.divide(instance, assign, np.nonzero(reach)[0])
        for i, group in enumerate(groups):
            graph = RoutingGraph.build(instance, heads=[i], weeds=group)
            sol = s.solve(graph)
            paths[i] = graph.weeds[sol.paths[0]].tolist() if sol.paths and sol.paths[0] else []
    elapsed = time.perf_counter() - t0
    return build_plan(instance, paths, assign=assign, solver=solver, solve_time_s=elapsed,
                      unreachable=np.nonzero(~reach)[0].tolist(), stats=stats)


def build_plan(
    instance: Instance,
    paths: dict[int, list[int]],
    *,
    assign: str,
    solver: str,
    solve_time_s: float = 0.0,
    unreachable: list[int] | None = None,
    stats: dict | None = None,
) -> Plan:
    """A :class:`Plan` from weed-index paths per head index, with times, costs and travel computed."""
    routes = []
    for i, head in enumerate(instance.heads):
        idx = paths.get(i, [])
        ys = instance.weed_y[idx] if idx else np.zeros(0)
        cost, travel = kinematics.route_cost(head.y, ys)
        times = tuple(float((instance.weed_x[j] + head.offset) / instance.robot_speed) for j in idx)
        routes.append(Route(head.id, tuple(instance.weeds[j].id for j in idx), times, cost, travel))
    if unreachable is None:
        unreachable = np.nonzero(~kinematics.start_feasibility(instance).any(axis=0))[0].tolist()
    return Plan(
        routes=tuple(routes),
        sprayed=sum(len(r.weeds) for r in routes),
        cost=float(sum(r.cost for r in routes)),
        travel=float(sum(r.travel for r in routes)),
        assign=assign,
        solver=solver,
        solve_time_s=solve_time_s,
        unreachable=tuple(instance.weeds[j].id for j in unreachable),
        stats=dict(stats or {}),
    )
