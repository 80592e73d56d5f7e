"""MILP back-ends for :class:`~bonnbot_opt.formulations.milp.RoutingMILP`: ``milp-highs`` and ``milp-ortools``.

Both solve the same standard-form model in the same two phases (count, then cost; see the
formulation). ``milp-highs`` goes through cvxpy to HiGHS (highspy); ``milp-ortools`` through OR-Tools'
``pywraplp`` with SCIP (DESIGN §5: never HiGHS from OR-Tools or CasADi in the same process). Gaps are
set to zero so that the optimum is proven, not approximated.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable

import numpy as np

from bonnbot_opt.errors import SolverError
from bonnbot_opt.formulations.milp import RoutingMILP, StandardFormMILP
from bonnbot_opt.formulations.route_graph import RoutingGraph
from bonnbot_opt.solvers.base import GraphSolution, SolverInfo, check_size, register

#: Time limit (s) of one MILP phase; hitting it is an error (the result would not be proven optimal).
TIME_LIMIT_S = 300.0

#: HiGHS options: no MIP gap, and the tightest feasibility tolerances HiGHS accepts (its defaults,
#: 1e-7, let it stop at a vertex whose cost is 1e-7 relative above the optimum).
HIGHS_OPTIONS = {
    "mip_rel_gap": 0.0,
    "mip_abs_gap": 1e-12,
    "primal_feasibility_tolerance": 1e-10,
    "dual_feasibility_tolerance": 1e-10,
    "mip_feasibility_tolerance": 1e-10,
}

Backend = Callable[[StandardFormMILP], np.ndarray]


_highs_banner_swallowed = False


def _swallow_highs_banner() -> None:
    """HiGHS prints a banner on stdout (from C++) when the first ``Highs`` object of a process is made,
    whatever its options; that would corrupt ``--format json`` output. Make that first object here with
    file descriptor 1 pointed at /dev/null."""
    global _highs_banner_swallowed
    if _highs_banner_swallowed:
        return
    import highspy

    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            highspy.Highs()
    finally:
        os.dup2(saved, 1)
        os.close(saved)
    _highs_banner_swallowed = True


def solve_cvxpy_highs(model: StandardFormMILP) -> np.ndarray:
    """Solve ``model`` with cvxpy's HiGHS interface; returns ``x``."""
    import cvxpy as cp

    _swallow_highs_banner()

    x = cp.Variable(model.n_vars, boolean=True)
    cons = [model.A_eq @ x == model.b_eq]
    if model.A_ub.shape[0]:
        cons.append(model.A_ub @ x <= model.b_ub)
    prob = cp.Problem(cp.Minimize(model.c @ x), cons)
    try:
        prob.solve(solver=cp.HIGHS, time_limit=TIME_LIMIT_S, output_flag=False, **HIGHS_OPTIONS)
    except cp.error.SolverError as exc:
        raise SolverError(f"milp-highs: HiGHS failed: {exc}") from exc
    if prob.status not in (cp.OPTIMAL,):
        raise SolverError(f"milp-highs: HiGHS ended with status {prob.status}")
    return np.asarray(x.value, dtype=float)


def solve_ortools_scip(model: StandardFormMILP) -> np.ndarray:
    """Solve ``model`` with OR-Tools ``pywraplp`` and SCIP; returns ``x``."""
    from ortools.linear_solver import pywraplp

    solver = pywraplp.Solver.CreateSolver("SCIP")
    if solver is None:
        raise SolverError("milp-ortools: OR-Tools was built without SCIP")
    solver.SetTimeLimit(int(TIME_LIMIT_S * 1000))
    xs = [solver.BoolVar(f"x{i}") for i in range(model.n_vars)]
    for A, b, eq in ((model.A_eq, model.b_eq, True), (model.A_ub, model.b_ub, False)):
        A = A.tocsr()
        for r in range(A.shape[0]):
            lo, hi = A.indptr[r], A.indptr[r + 1]
            ct = solver.Constraint(float(b[r]) if eq else -solver.infinity(), float(b[r]))
            for col, val in zip(A.indices[lo:hi].tolist(), A.data[lo:hi].tolist(), strict=True):
                ct.SetCoefficient(xs[col], val)
    obj = solver.Objective()
    for i in np.nonzero(model.c)[0].tolist():
        obj.SetCoefficient(xs[i], float(model.c[i]))
    obj.SetMinimization()
    params = pywraplp.MPSolverParameters()
    params.SetDoubleParam(params.RELATIVE_MIP_GAP, 0.0)
    status = solver.Solve(params)
    if status != pywraplp.Solver.OPTIMAL:
        raise SolverError(f"milp-ortools: SCIP ended with status {status}")
    return np.array([v.solution_value() for v in xs])


def solve_lexicographic(graph: RoutingGraph, backend: Backend) -> GraphSolution:
    """Phase 1 (most weeds) then phase 2 (least cost at that count) with ``backend``."""
    if graph.n == 0:
        return GraphSolution([[] for _ in range(graph.n_heads)])
    t0 = time.perf_counter()
    milp = RoutingMILP.build(graph)
    x1 = backend(milp.phase1())
    count = int(round(float(x1[milp.visit_slice].sum())))
    t1 = time.perf_counter()
    x2 = backend(milp.phase2(count))
    t2 = time.perf_counter()
    paths = milp.decode(x2)
    if sum(len(p) for p in paths) != count:
        raise SolverError(f"MILP phase 2 decoded {sum(len(p) for p in paths)} weeds, phase 1 proved {count}")
    return GraphSolution(paths, {"milp_vars": milp.n_vars, "phase1_s": t1 - t0, "phase2_s": t2 - t1})


class _MILPSolver:
    def __init__(self, info: SolverInfo, backend: Backend) -> None:
        self.info = info
        self._backend = backend

    def solve(self, graph: RoutingGraph) -> GraphSolution:
        check_size(self.info, graph)
        return solve_lexicographic(graph, self._backend)


register(_MILPSolver(
    SolverInfo("milp-highs", True, True, True, None, "MILP (network LP relaxation is integral in phase 1)",
               "two-phase routing MILP through cvxpy with HiGHS"),
    solve_cvxpy_highs,
))
register(_MILPSolver(
    SolverInfo("milp-ortools", True, True, True, None, "MILP (branch and bound)",
               "two-phase routing MILP through OR-Tools pywraplp with SCIP"),
    solve_ortools_scip,
))

