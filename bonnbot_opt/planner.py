"""``plan(instance, assign=…, solver=…)``: the one entry point from an instance to a :class:`Plan`.

``assign="joint"`` (default) solves assignment and routing together with a joint solver (default
``flow``; also ``milp-highs``, ``milp-ortools``, ``brute``; any route solver when there is one head).
``distance``/``static``/``dynamic`` divide the reachable weeds first, then route each head alone with
a route solver (default ``dag-dp``).

Limits and options (``time_limit_s``, ``mip_gap``, ``solver_options``) go to the solver as
:class:`~bonnbot_opt.solvers.base.SolveOptions`; the time limit is one deadline for the whole call (the
dividing strategies' per-head solves share it). A solver stopped by a limit does not raise: the plan carries
its ``status`` and the best routes found. Timings: ``build_s`` (route DAGs and the solver's own formulation),
``setup_s`` (solver start-up; on a solver's first call in a process also its one-time ``prepare()``, and
``stats["cold"]`` is true), ``solve_s`` (the rest of the solver call).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from bonnbot_opt import assignment, kinematics
from bonnbot_opt.formulations.route_graph import RoutingGraph
from bonnbot_opt.model import Instance, Plan, Route
from bonnbot_opt.solvers.base import OPTIMAL, GraphSolution, SolveOptions, Solver, get_solver, prepare, worst_status

DEFAULT_ROUTE_SOLVER = "dag-dp"
DEFAULT_JOINT_SOLVER = "flow"


def default_solver(assign: str) -> str:
    return DEFAULT_JOINT_SOLVER if assign == "joint" else DEFAULT_ROUTE_SOLVER


def plan(
    instance: Instance,
    assign: str = "joint",
    solver: str | None = None,
    *,
    time_limit_s: float | None = None,
    mip_gap: float = 0.0,
    solver_options: Mapping[str, Any] | None = None,
) -> Plan:
    """An optimal plan for ``instance`` under assignment strategy ``assign`` with ``solver``.

    Optimal means (DESIGN §1): the most weeds sprayed, then the least ``Σ Δy²``; for the dividing
    strategies, optimal per head given the division. ``time_limit_s`` (s, whole call), ``mip_gap``
    (relative) and ``solver_options`` (back-end option names) bound solvers that can stop early
    (``SolverInfo.limits``); a plan stopped by one has ``status`` other than ``optimal``.
    """
    assignment.check_strategy(assign)
    solver = solver or default_solver(assign)
    s = get_solver(solver)
    t0 = time.perf_counter()
    options = SolveOptions(time_limit_s, mip_gap, dict(solver_options or {}),
                           deadline=None if time_limit_s is None else t0 + time_limit_s)
    tp = time.perf_counter()
    cold = prepare(s)
    setup_s = time.perf_counter() - tp
    tb = time.perf_counter()
    reach = kinematics.start_feasibility(instance).any(axis=0)
    build_s = time.perf_counter() - tb
    paths: dict[int, list[int]] = {}  # head index -> weed indices in visiting order
    stats: dict[str, object] = {}
    statuses: list[str] = []
    if assign == "joint":
        tb = time.perf_counter()
        graph = RoutingGraph.build(instance)
        build_s += time.perf_counter() - tb
        sol, timing = _timed_solve(s, graph, options)
        for h, path in enumerate(sol.paths):
            paths[int(graph.heads[h])] = graph.weeds[path].tolist() if path else []
        stats.update(sol.stats)
        statuses.append(sol.status)
    else:
        tb = time.perf_counter()
        groups = assignment.divide(instance, assign, np.nonzero(reach)[0])
        build_s += time.perf_counter() - tb
        per_head = []
        timing = {"build_s": 0.0, "setup_s": 0.0, "solve_s": 0.0}
        for i, group in enumerate(groups):
            tb = time.perf_counter()
            graph = RoutingGraph.build(instance, heads=[i], weeds=group)
            graph_s = time.perf_counter() - tb
            build_s += graph_s
            sol, t_head = _timed_solve(s, graph, options)
            for k in timing:
                timing[k] += t_head[k]
            paths[i] = graph.weeds[sol.paths[0]].tolist() if sol.paths and sol.paths[0] else []
            statuses.append(sol.status)
            per_head.append({"head": instance.heads[i].id, "candidates": graph.n, "sprayed": len(paths[i]),
                             "status": sol.status, "build_s": graph_s + t_head["build_s"],
                             "setup_s": t_head["setup_s"], "solve_s": t_head["solve_s"], **sol.stats})
        stats["heads"] = per_head
    build_s += timing["build_s"]
    setup_s += timing["setup_s"]
    stats["cold"] = cold
    elapsed = time.perf_counter() - t0
    return build_plan(instance, paths, assign=assign, solver=solver, solve_time_s=elapsed,
                      unreachable=np.nonzero(~reach)[0].tolist(), stats=stats, status=worst_status(statuses),
                      build_s=build_s, setup_s=setup_s, solve_s=max(0.0, elapsed - build_s - setup_s))


def _timed_solve(s: Solver, graph: RoutingGraph, options: SolveOptions) -> tuple[GraphSolution, dict[str, float]]:
    """``s.solve(graph, options)`` and its ``build_s``/``setup_s``/``solve_s`` (the solver reports the first
    two; ``solve_s`` is the rest of the call)."""
    t = time.perf_counter()
    sol = s.solve(graph, options)
    total = time.perf_counter() - t
    b = float(sol.timings.get("build_s", 0.0))
    u = float(sol.timings.get("setup_s", 0.0))
    return sol, {"build_s": b, "setup_s": u, "solve_s": max(0.0, total - b - u)}


def build_plan(
    instance: Instance,
    paths: dict[int, list[int]],
    *,
    assign: str,
    solver: str,
    solve_time_s: float = 0.0,
    unreachable: list[int] | None = None,
    stats: dict | None = None,
    status: str = OPTIMAL,
    build_s: float = 0.0,
    setup_s: float = 0.0,
    solve_s: float = 0.0,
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
        status=status,
        build_s=build_s,
        setup_s=setup_s,
        solve_s=solve_s,
    )
