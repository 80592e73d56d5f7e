"""Route and assignment solvers behind one registry (see :mod:`bonnbot_opt.solvers.base`)."""

from bonnbot_opt.solvers.base import GraphSolution, SolverInfo, available_solvers, get_solver, register

__all__ = ["GraphSolution", "SolverInfo", "available_solvers", "get_solver", "register"]
