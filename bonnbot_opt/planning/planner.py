"""``plan(instance, assign=…, solver=…)``: the one entry point from an instance to a :class:`Plan`.

``assign="joint"`` (default) solves assignment and routing together with a joint solver (default: ``flow``
for small problems, ``ssp`` from :func:`field_scale` candidate weeds on, whichever is faster; with
``pass_speed > 0`` ``milp-highs``, and ``lagrange`` from :data:`CROSSING_FIELD_SCALE` weeds on; also
``milp-highs``, ``milp-ortools``, ``brute``; any route solver when there is one head).
``distance``/``static``/``dynamic`` divide the reachable weeds first, then route each head alone with
a route solver (default ``dag-dp``).

Limits and options (``time_limit_s``, ``mip_gap``, ``solver_options``) go to the solver as
:class:`~bonnbot_opt.solvers.base.SolveOptions`; the time limit is one deadline for the whole call (the
dividing strategies' per-head solves share it). A solver stopped by a limit does not raise: the plan carries
its ``status`` and the best routes found. Timings: ``build_s`` (route DAGs and the solver's own formulation),
``setup_s`` (solver start-up; on a solver's first call in a process also its one-time ``prepare()``, and
``stats["cold"]`` is true), ``solve_s`` (the rest of the solver call).

``objective="hits"`` (DESIGN "Cover-aware planning") plans spray points instead of one spray per weed: most
distinct weeds within a spray's footprint, then fewest sprays, then least ``Σ Δy²``, with a coverage solver
(default ``cover-lanes``; exact: ``cover-milp``, ``cover-dp``). For the dividing strategies the candidate spray
points are divided (a point belongs to the head whose share holds it) and each head maximises the weeds its own
sprays hit; the plan's ``hits`` counts distinct weeds over all heads.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from bonnbot_opt import kinematics
from bonnbot_opt.errors import InvalidInputError, SolverError, SolverLimitError
from bonnbot_opt.formulations import crop_safety, zones
from bonnbot_opt.formulations.cover import (
    CoverProblem,
    candidate_states,
    covered_by,
    footprint_radius,
    safely_hittable,
)
from bonnbot_opt.formulations.route_graph import RoutingGraph
from bonnbot_opt.model import OBJECTIVES, Instance, Plan, Route, Spray, Weed, WeedId
from bonnbot_opt.planning import assignment
from bonnbot_opt.planning.tie_break import canonical_paths
from bonnbot_opt.solvers.base import (
    DEFAULT_OPTIONS,
    FEASIBLE,
    OPTIMAL,
    GraphSolution,
    SolveOptions,
    Solver,
    SolverInfo,
    available_solvers,
    get_solver,
    prepare,
    worst_status,
)

DEFAULT_ROUTE_SOLVER = "dag-dp"
DEFAULT_JOINT_SOLVER = "flow"
#: The joint solver for ``pass_speed > 0`` (fly-through, DESIGN §15): the level-expanded MILP (flow and ssp refuse it),
#: and from :data:`CROSSING_FIELD_SCALE` candidate weeds on the Lagrangian solver with a proven count bound.
CROSSING_JOINT_SOLVER = "milp-highs"
CROSSING_FIELD_SCALE_SOLVER = "lagrange"
#: Candidate weeds from which ``lagrange`` replaces ``milp-highs`` for ``pass_speed > 0`` (several heads). Measured
#: (docs/results.md "Fly-through (issue 22)", λ = 40 kinematic patches, H = 4, 1 m/s): the MILP takes 2–4 s at 25
#: weeds, 14–46 s at 50 and does not finish in 60 s at 100; ``lagrange`` proves the same count at 25 and 50 in
#: under 0.5 s and stays within its bound (1–2 % of the weeds) beyond.
CROSSING_FIELD_SCALE = 40
DEFAULT_COVER_SOLVER = "cover-lanes"
FIELD_SCALE_JOINT_SOLVER = "ssp"


def field_scale(n_heads: int) -> int:
    """Candidate weeds from which ``ssp`` solves the joint problem faster than ``flow`` with ``n_heads`` heads.

    Measured (CPU time) on the offline bounds of ``experiment figure`` (both models, λ = 3–40, 93–1096 weeds) and
    on λ = 40 kinematic patches: ``flow``'s C++ wins while its ``O(n²)`` arcs are few, ``ssp`` from about 150–290
    weeds at H = 2, 290–560 at H = 4 and 560–1100 at H = 8 (it needs up to ``H`` shortest paths), and then by a
    factor that grows with ``n`` (5–40 at 1100 weeds, 400 at 5200). ``50·H + 100`` sits in each band; a wrong
    side near it costs a few ms.
    """
    return 50 * n_heads + 100


def default_solver(assign: str, objective: str = "targets", n_weeds: int = 0, n_heads: int = 1,
                   pass_speed: float = 0.0) -> str:
    """The default solver; for the joint ``targets`` problem it depends on the candidate weeds and heads, and on
    whether heads cross weeds at speed (``pass_speed > 0``: ``dag-dp`` for one head, else the level-expanded MILP, and
    ``lagrange`` from :data:`CROSSING_FIELD_SCALE` candidate weeds on)."""
    if objective == "hits":
        return DEFAULT_COVER_SOLVER
    if assign != "joint" or (pass_speed > 0 and n_heads == 1):
        return DEFAULT_ROUTE_SOLVER
    if pass_speed > 0:
        return CROSSING_FIELD_SCALE_SOLVER if n_weeds >= CROSSING_FIELD_SCALE else CROSSING_JOINT_SOLVER
    return FIELD_SCALE_JOINT_SOLVER if n_weeds >= field_scale(n_heads) else DEFAULT_JOINT_SOLVER


def check_objective(objective: str) -> str:
    if objective not in OBJECTIVES:
        raise InvalidInputError("objective", f"must be one of {', '.join(OBJECTIVES)}, got {objective!r}")
    return objective


def check_options(info: SolverInfo, options: SolveOptions) -> None:
    """Refuse ``solver_options`` that ``info``'s solver does not declare (one line naming the first)."""
    if "*" in info.options:
        return
    unknown = sorted(set(options.solver_options) - set(info.options))
    if unknown:
        takes = ", ".join(info.options) if info.options else "none"
        raise InvalidInputError(f"solver_options.{unknown[0]}", f"{info.name} does not take this option "
                                f"(it takes: {takes})")


def check_size(info: SolverInfo, n_weeds: int, n_heads: int) -> None:
    """Refuse a problem of ``n_weeds`` candidate weeds and ``n_heads`` heads past ``info``'s declared limits
    (:class:`SolverLimitError`), or with several heads for a route-only solver (:class:`InvalidInputError`)."""
    if info.max_weeds is not None and n_weeds > info.max_weeds:
        raise SolverLimitError(
            f"solver: {info.name} accepts at most {info.max_weeds} reachable weeds per problem, got {n_weeds}")
    if n_heads <= 1:
        return
    if not info.joint:
        raise InvalidInputError(
            "solver", f"{info.name} is a route-only solver (one head); the joint problem with {n_heads} heads "
            "needs one of: " + ", ".join(s.name for s in available_solvers() if s.joint))
    cap_n, cap_a = info.max_joint_weeds, info.max_assignments
    if (cap_n is not None and n_weeds > cap_n) or (cap_a is not None and n_heads**n_weeds > cap_a):
        raise SolverLimitError(f"solver: {info.name} (joint) accepts at most {cap_n} weeds and H^n <= {cap_a}, "
                               f"got n={n_weeds}, H={n_heads}")


def check_crossing(info: SolverInfo, pass_speed: float) -> None:
    """Refuse ``pass_speed > 0`` (fly-through, DESIGN §15) in one line unless ``info``'s solver plans crossing speeds
    (``SolverInfo.crossing``): a rest-to-rest plan in its place would be a silent downgrade."""
    if pass_speed > 0 and not info.crossing:
        names = ", ".join(s.name for s in available_solvers() if s.crossing)
        raise InvalidInputError("solver", f"{info.name} plans rest-to-rest routes only; pass_speed > 0 needs one of: "
                                f"{names}")


def check_hittable(info: SolverInfo, problem: CoverProblem) -> None:
    """Refuse a coverage problem with more hittable weeds than ``info.max_weeds`` (:class:`SolverLimitError`)."""
    if info.max_weeds is not None:
        hittable = len({int(j) for c in problem.covers for j in c.tolist()})
        if hittable > info.max_weeds:
            raise SolverLimitError(f"solver: {info.name} accepts at most {info.max_weeds} hittable weeds per "
                                   f"problem, got {hittable}")


def plan(
    instance: Instance,
    assign: str = "joint",
    solver: str | None = None,
    *,
    time_limit_s: float | None = None,
    mip_gap: float = 0.0,
    solver_options: Mapping[str, Any] | None = None,
    objective: str = "targets",
    canonical: bool = False,
) -> Plan:
    """An optimal plan for ``instance`` under assignment strategy ``assign`` with ``solver``.

    Optimal means (DESIGN §1): the most weeds sprayed, then the least ``Σ Δy²``; for the dividing
    strategies, optimal per head given the division. ``time_limit_s`` (s, whole call), ``mip_gap``
    (relative) and ``solver_options`` (back-end option names) bound solvers that can stop early
    (``SolverInfo.limits``); a plan stopped by one has ``status`` other than ``optimal``.
    ``objective="hits"``: see the module docstring (the coverage solvers take no limits; ``cover-lanes`` takes the
    option ``bound``: ``auto``, ``lp`` or ``hittable``, how its proven hits bound in ``stats`` is found).
    ``canonical``: among tied optimal plans return the canonical one (:mod:`bonnbot_opt.planning.tie_break`; the same
    routes from every exact solver); its time is part of ``solve_s`` and reported as ``stats["canonical_s"]``,
    and ``stats["canonical_changed"]`` says whether the solver's own routes were another tied optimum.
    """
    assignment.check_strategy(assign)
    check_objective(objective)
    feasible = None  # the instance's start feasibility (H, n): computed once, shared with the graph builds
    if not solver and assign == "joint" and objective == "targets":
        feasible = kinematics.start_feasibility(instance)
        solver = default_solver(assign, objective, int(feasible.any(axis=0).sum()), len(instance.heads),
                                instance.pass_speed)
    solver = solver or default_solver(assign, objective)
    s = get_solver(solver)
    if s.info.objective != objective:
        names = ", ".join(i.name for i in available_solvers() if i.objective == objective)
        raise InvalidInputError("solver", f"{solver} solves objective {s.info.objective!r}; for {objective!r} use "
                                f"one of: {names}")
    check_crossing(s.info, instance.pass_speed)  # fly-through (DESIGN §15): no silent rest-to-rest plan
    if canonical and instance.pass_speed > 0:
        raise InvalidInputError("canonical", "applies to rest-to-rest plans (pass_speed = 0) only")
    if instance.has_zones:  # no-spray zones (DESIGN §16): weeds whose own spray disc touches one are dropped
        mask = zones.in_zone(instance)
        if mask.any():
            return _plan_outside_zones(instance, mask, assign, solver, objective=objective, canonical=canonical,
                                       time_limit_s=time_limit_s, mip_gap=mip_gap, solver_options=solver_options)
    if objective == "hits":
        if canonical:
            raise InvalidInputError("canonical", "applies to objective 'targets' (routes of weeds) only")
        if time_limit_s is not None or mip_gap:
            raise InvalidInputError("time_limit_s" if time_limit_s is not None else "mip_gap",
                                    "the coverage solvers take no limits (objective 'hits')")
        check_options(s.info, SolveOptions(solver_options=dict(solver_options or {})))
        return _plan_hits(instance, assign, solver, dict(solver_options or {}))
    if instance.crops and (instance.pass_speed == 0 or not crop_safety.aimable(instance).all()):
        # crop keep-out (DESIGN §16): only weeds whose own point is allowed are aimed at
        return _plan_targets_with_crops(instance, assign, solver, time_limit_s=time_limit_s, mip_gap=mip_gap,
                                        solver_options=solver_options, canonical=canonical)
    t0 = time.perf_counter()
    if time_limit_s is None and type(mip_gap) is float and mip_gap == 0.0 and solver_options is None:
        options = DEFAULT_OPTIONS  # no limits, no options: the checked default
    else:
        options = SolveOptions(time_limit_s, mip_gap, dict(solver_options or {}),
                               deadline=None if time_limit_s is None else t0 + time_limit_s)
    check_options(s.info, options)
    tp = time.perf_counter()
    cold = prepare(s)
    setup_s = time.perf_counter() - tp
    tb = time.perf_counter()
    if feasible is None:
        feasible = kinematics.start_feasibility(instance)
    reach = feasible.any(axis=0)
    build_s = time.perf_counter() - tb
    paths: dict[int, list[int]] = {}  # head index -> weed indices in visiting order
    speeds: dict[int, list[float]] = {}  # head index -> crossing speeds (fly-through only)
    stats: dict[str, object] = {}
    statuses: list[str] = []
    if assign == "joint":
        tb = time.perf_counter()
        graph = RoutingGraph.build(instance, feasible=feasible)
        build_s += time.perf_counter() - tb
        sol, timing = _timed_solve(s, graph, options, canonical)
        for h, path in enumerate(sol.paths):
            paths[int(graph.heads[h])] = graph.weeds[path].tolist() if path else []
            if graph.crossing is not None:
                speeds[int(graph.heads[h])] = _route_speeds(graph, h, path, solver)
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
            graph = RoutingGraph.build(instance, heads=[i], weeds=group, feasible=feasible)
            graph_s = time.perf_counter() - tb
            build_s += graph_s
            sol, t_head = _timed_solve(s, graph, options, canonical)
            for k in timing:
                timing[k] += t_head[k]
            paths[i] = graph.weeds[sol.paths[0]].tolist() if sol.paths and sol.paths[0] else []
            if graph.crossing is not None:
                speeds[i] = _route_speeds(graph, 0, sol.paths[0] if sol.paths else [], solver)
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
                      unreachable=np.flatnonzero(~reach).tolist(), stats=stats, status=worst_status(statuses),
                      build_s=build_s, setup_s=setup_s, solve_s=max(0.0, elapsed - build_s - setup_s),
                      speeds=speeds if instance.pass_speed > 0 else None)


def _route_speeds(graph: RoutingGraph, head: int, path: list[int], solver: str) -> list[float]:
    """The crossing speeds (m/s) of a solver's node path (DESIGN §15: a stop where it can be, else the slowest)."""
    assert graph.crossing is not None
    levels = graph.crossing.route_levels(head, list(path))
    if levels is None:
        raise SolverError(f"{solver}: returned a route that no crossing speeds make feasible")
    return [float(graph.crossing.speeds[lvl]) for lvl in levels]


def _plan_targets_with_crops(instance: Instance, assign: str, solver: str, **options: Any) -> Plan:
    """The ``targets`` plan of an instance with crops: the weeds whose own point lies within ``footprint/2 +
    crop_clearance`` of a crop are ``unsafe`` and left out; the rest is planned as usual and the plan is rebuilt
    against the whole instance (so a safe spray that also hits an unsafe weed counts it). Crossed at speed
    (``pass_speed > 0``) the rest keep their crops: a level is admissible only when its swept segment keeps clear
    (:func:`~bonnbot_opt.formulations.crop_safety.crossing_safe`), and the stop always is for an aimable weed."""
    t0 = time.perf_counter()
    ok = crop_safety.aimable(instance)
    sub = dataclasses.replace(instance, weeds=tuple(w for w, k in zip(instance.weeds, ok.tolist(), strict=True) if k),
                              crops=() if instance.pass_speed == 0 else instance.crops)
    reach = None
    if instance.pass_speed > 0:  # one weed's start levels do not depend on the others: computed once for both
        levels = kinematics.crossing_start_levels(instance)
        reach = np.flatnonzero(~levels.any(axis=(0, 2))).tolist()
        kinematics.keep_start_levels(sub, levels[:, ok])
    p = plan(sub, assign, solver, **options)
    index = instance.weed_index
    paths = {instance.head_index[r.head]: [index[w] for w in r.weeds] for r in p.routes}
    speeds = {instance.head_index[r.head]: list(r.speeds) for r in p.routes} if instance.pass_speed > 0 else None
    full = build_plan(instance, paths, assign=p.assign, solver=p.solver, stats=p.stats, status=p.status,
                      build_s=p.build_s, setup_s=p.setup_s, solve_s=p.solve_s,
                      solve_time_s=time.perf_counter() - t0, speeds=speeds, unreachable=reach)
    return dataclasses.replace(full, unsafe=tuple(instance.weeds[j].id for j in np.nonzero(~ok)[0].tolist()))


def _plan_outside_zones(instance: Instance, mask: np.ndarray, assign: str, solver: str, **options: Any) -> Plan:
    """The plan of an instance with weeds ``in_zone`` (``mask``): the others are planned (their candidate sprays
    kept clear of the zones, :mod:`~bonnbot_opt.formulations.zones`) and the plan rebuilt against the whole
    instance, so ``hits`` and ``unreachable`` speak of every weed; the dropped weeds are listed as ``in_zone``."""
    t0 = time.perf_counter()
    keep = np.nonzero(~mask)[0]
    p = plan(instance.with_weeds([instance.weeds[j] for j in keep.tolist()]), assign, solver, **options)
    index, heads = instance.weed_index, instance.head_index
    unreachable = [index[w] for w in p.unreachable]
    meta: dict[str, Any] = {"assign": p.assign, "solver": p.solver, "stats": p.stats, "status": p.status,
                            "build_s": p.build_s, "solve_s": p.solve_s, "unreachable": unreachable}
    if p.objective_name == "hits":
        sp_speeds = ({heads[r.head]: [s.speed or 0.0 for s in r.sprays] for r in p.routes} if instance.pass_speed > 0
                     else None)
        full = build_spray_plan(instance, {heads[r.head]: [(s.x, s.y) for s in r.sprays] for r in p.routes},
                                solve_time_s=time.perf_counter() - t0, speeds=sp_speeds, **meta)
    else:
        speeds = {heads[r.head]: list(r.speeds) for r in p.routes} if instance.pass_speed > 0 else None
        full = build_plan(instance, {heads[r.head]: [index[w] for w in r.weeds] for r in p.routes},
                          setup_s=p.setup_s, solve_time_s=time.perf_counter() - t0, speeds=speeds, **meta)
    unsafe = p.unsafe
    if instance.crops:  # the crop rule speaks of every weed, in a zone or not (the two lists may overlap)
        ok = safely_hittable(instance) if p.objective_name == "hits" else crop_safety.aimable(instance)
        unsafe = tuple(instance.weeds[j].id for j in np.nonzero(~ok)[0].tolist())
    return dataclasses.replace(full, unsafe=unsafe,
                               in_zone=tuple(instance.weeds[j].id for j in np.nonzero(mask)[0].tolist()))


def _timed_solve(s: Solver, graph: RoutingGraph, options: SolveOptions,
                 canonical: bool = False) -> tuple[GraphSolution, dict[str, float]]:
    """``s.solve(graph, options)`` (canonicalised if asked and optimal) and its ``build_s``/``setup_s``/
    ``solve_s`` (the solver reports the first two; ``solve_s`` is the rest of the call)."""
    check_size(s.info, graph.n, graph.n_heads)
    t = time.perf_counter()
    sol = s.solve(graph, options)
    if canonical and sol.status == OPTIMAL:
        tc = time.perf_counter()
        paths = canonical_paths(graph, sol.paths)
        sol.stats["canonical_s"] = time.perf_counter() - tc
        sol.stats["canonical_changed"] = bool(sol.stats.get("canonical_changed")) or paths != sol.paths
        sol.paths = paths
    total = time.perf_counter() - t
    b = float(sol.timings.get("build_s", 0.0))
    u = float(sol.timings.get("setup_s", 0.0))
    return sol, {"build_s": b, "setup_s": u, "solve_s": max(0.0, total - b - u)}


def _plan_hits(instance: Instance, assign: str, solver: str, options: dict[str, Any]) -> Plan:
    footprint_radius(instance)  # one-line error without a footprint
    s = get_solver(solver)
    t0 = time.perf_counter()
    reach = kinematics.start_feasibility(instance).any(axis=0)
    sprays: dict[int, list[tuple[float, float]]] = {}
    speeds: dict[int, list[float]] = {}  # fly-through (DESIGN §13/§15): each spray's crossing velocity
    stats: dict[str, object] = {}
    build_s = solve_s = 0.0
    problems: list[tuple[int | None, CoverProblem]] = []
    if assign == "joint":
        problems.append((None, CoverProblem.build(instance)))
    else:
        pts, spd = candidate_states(instance)
        cand = Instance(instance.robot_speed, instance.axis, instance.spray_time, instance.heads,
                        tuple(Weed(k, float(x), float(y)) for k, (x, y) in enumerate(pts.tolist())),
                        pass_speed=instance.pass_speed, pass_levels=instance.pass_levels)
        ok = (kinematics.start_feasibility(cand) if spd is None else kinematics.fixed_speed_start(cand, spd)).any(
            axis=0)
        for i, group in enumerate(assignment.divide(cand, assign, np.nonzero(ok)[0])):
            problems.append((i, CoverProblem.build(instance, heads=[i], points=pts[group],
                                                   speeds=None if spd is None else spd[group])))
    build_s = time.perf_counter() - t0
    candidates = 0
    for _, problem in problems:
        check_hittable(s.info, problem)
        ts = time.perf_counter()
        sol = s.solve(problem, options)  # type: ignore[arg-type]
        solve_s += time.perf_counter() - ts
        xy = problem.node_xy()
        nv = problem.node_speed()
        candidates += problem.n
        for h, path in enumerate(sol.paths):
            sprays[int(problem.graph.heads[h])] = [(float(x), float(y)) for x, y in xy[path].tolist()]
            if nv is not None:
                speeds[int(problem.graph.heads[h])] = [float(v) for v in nv[path].tolist()]
        if assign == "joint":
            stats.update(sol.stats)
    stats["candidates"] = candidates
    unsafe: tuple[WeedId, ...] = ()
    if instance.crops:  # crop keep-out (DESIGN §16): weeds no allowed point can hit
        unsafe = tuple(instance.weeds[j].id for j in np.nonzero(~safely_hittable(instance))[0].tolist())
    elapsed = time.perf_counter() - t0
    # a solver that is not exact gives a feasible plan, not an optimal one (its bound, if any, is in stats)
    p = build_spray_plan(instance, sprays, assign=assign, solver=solver, solve_time_s=elapsed,
                         unreachable=np.nonzero(~reach)[0].tolist(), stats=stats, build_s=build_s,
                         solve_s=solve_s, status=OPTIMAL if s.info.exact else FEASIBLE,
                         speeds=speeds if instance.pass_speed > 0 else None)
    return dataclasses.replace(p, unsafe=unsafe) if unsafe else p


def _spray_list(instance: Instance, head: int, pts: list[tuple[float, float]],
                speeds: list[float] | None = None) -> tuple[Spray, ...]:
    """The sprays at ``pts`` of head index ``head``; with ``speeds`` (fly-through) each covers what stays within the
    footprint's radius through its window, i.e. of both window ends ``y ∓ v·s/2`` (DESIGN §15)."""
    if not pts or instance.footprint is None:
        return ()
    arr = np.asarray(pts, dtype=float)
    wxy = np.column_stack((instance.weed_x, instance.weed_y)) if instance.weeds else np.zeros((0, 2))
    r = instance.footprint / 2
    if speeds is None:
        covers = covered_by(arr, wxy, r)
    else:
        half = np.asarray(speeds, dtype=float) * instance.spray_time / 2
        lo = covered_by(arr - np.column_stack((np.zeros(len(arr)), half)), wxy, r)
        hi = covered_by(arr + np.column_stack((np.zeros(len(arr)), half)), wxy, r)
        covers = [np.intersect1d(a, b) for a, b in zip(lo, hi, strict=True)]
    d, g = instance.heads[head].offset, instance.robot_speed
    vs: list[float | None] = list(speeds) if speeds is not None else [None] * len(arr)
    return tuple(Spray(float(x), float(y), float((x + d) / g), tuple(instance.weeds[j].id for j in c.tolist()), v)
                 for (x, y), c, v in zip(arr.tolist(), covers, vs, strict=True))


def _assemble(instance: Instance, routes: list[Route], unreachable: list[int] | None, sprayed: int,
              hits: int | None, **meta: Any) -> Plan:
    """The :class:`Plan` of ``routes`` (totals, unreachable weeds by id) with its solver metadata ``meta``."""
    if unreachable is None:
        unreachable = np.nonzero(~kinematics.start_feasibility(instance).any(axis=0))[0].tolist()
    meta["stats"] = dict(meta.get("stats") or {})
    return Plan(routes=tuple(routes), sprayed=sprayed, cost=float(sum(r.cost for r in routes)),
                travel=float(sum(r.travel for r in routes)),
                unreachable=tuple(instance.weeds[j].id for j in unreachable), hits=hits, **meta)


def build_spray_plan(
    instance: Instance,
    sprays: dict[int, list[tuple[float, float]]],
    *,
    assign: str,
    solver: str,
    solve_time_s: float = 0.0,
    unreachable: list[int] | None = None,
    stats: dict[str, Any] | None = None,
    build_s: float = 0.0,
    solve_s: float = 0.0,
    status: str = OPTIMAL,
    speeds: dict[int, list[float]] | None = None,
) -> Plan:
    """A ``hits`` :class:`Plan` from spray points ``(x, y)`` (m, time order) per head index.

    ``status``: ``optimal`` from an exact cover solver (they raise :class:`SolverError` on anything else),
    ``feasible`` from ``cover-lanes``. ``speeds`` (fly-through, DESIGN §13/§15): each spray's crossing velocity (m/s)
    per head index (a head missing from it stops at each point); the sprays then carry ``speed`` and cover what stays
    within the footprint's radius through the window. ``None``: a rest-to-rest plan."""
    routes = []
    hit: set[object] = set()
    for i, head in enumerate(instance.heads):
        pts = sprays.get(i, [])
        vs = None if speeds is None else [float(v) for v in speeds.get(i, [0.0] * len(pts))]
        if vs is not None and len(vs) != len(pts):
            raise ValueError(f"build_spray_plan: head {head.id!r} has {len(pts)} sprays and {len(vs)} speeds")
        sp = _spray_list(instance, i, pts, vs)
        for s in sp:
            hit.update(s.covers)
        cost, travel = kinematics.route_cost(head.y, [s.y for s in sp])
        routes.append(Route(head.id, (), (), cost, travel, sp))
    return _assemble(instance, routes, unreachable, sum(len(r.sprays) for r in routes), len(hit), assign=assign,
                     solver=solver, solve_time_s=solve_time_s, stats=stats, build_s=build_s, solve_s=solve_s,
                     objective_name="hits", status=status)


def build_plan(
    instance: Instance,
    paths: dict[int, list[int]],
    *,
    assign: str,
    solver: str,
    solve_time_s: float = 0.0,
    unreachable: list[int] | None = None,
    stats: dict[str, Any] | None = None,
    status: str = OPTIMAL,
    build_s: float = 0.0,
    setup_s: float = 0.0,
    solve_s: float = 0.0,
    speeds: dict[int, list[float]] | None = None,
) -> Plan:
    """A :class:`Plan` from weed-index paths per head index, with times, costs and travel computed.

    ``speeds`` (fly-through, DESIGN §15): crossing speeds (m/s) per head index, one per weed of its path (a head
    missing from it stops at each weed); ``None``: a rest-to-rest plan (routes list no speeds)."""
    routes = []
    weeds, speed, footprint = instance.weeds, instance.robot_speed, instance.footprint is not None
    for i, head in enumerate(instance.heads):
        idx = paths.get(i, [])
        xs: list[float] = instance.weed_x[idx].tolist() if idx else []
        ys: list[float] = instance.weed_y[idx].tolist() if idx else []
        cost, travel = kinematics.route_cost(head.y, ys)
        times = tuple((x + head.offset) / speed for x in xs)
        vs = None if speeds is None else [float(v) for v in speeds.get(i, [0.0] * len(idx))]
        if vs is not None and len(vs) != len(idx):
            raise ValueError(f"build_plan: head {head.id!r} has {len(idx)} weeds and {len(vs)} speeds")
        sprays = _spray_list(instance, i, list(zip(xs, ys, strict=True)), vs) if footprint else ()
        routes.append(Route(head.id, tuple(weeds[j].id for j in idx), times, cost, travel, sprays,
                            tuple(vs) if vs is not None else ()))
    hits = len({w for r in routes for s in r.sprays for w in s.covers}) if instance.footprint is not None else None
    return _assemble(instance, routes, unreachable, sum(len(r.weeds) for r in routes), hits, assign=assign,
                     solver=solver, solve_time_s=solve_time_s, stats=stats, status=status, build_s=build_s,
                     setup_s=setup_s, solve_s=solve_s)
