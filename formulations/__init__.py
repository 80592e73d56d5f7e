"""Solver-independent mathematics: the route DAG, the routing MILPs, the axis optimal-control problem.

A formulation is data (arrays, a standard-form model, a CasADi problem); it neither solves, prints,
reads files nor parses arguments. Solvers in :mod:`bonnbot_opt.solvers` consume it.
"""

from bonnbot_opt.formulations.route_graph import RoutingGraph

__all__ = ["RoutingGraph"]
