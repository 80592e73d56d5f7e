"""The solver interface and registry (problem and solver apart, as in cvxpy).

A solver takes a :class:`~bonnbot_opt.formulations.route_graph.RoutingGraph` (one head, or several
heads sharing pairwise feasibility) and returns a :class:`GraphSolution`: one path of node indices per
head of the graph, optimal for the lexicographic objective of DESIGN §1 (most weeds, then least
``Σ Δy²``). Solvers never print, read files or parse arguments.
"""

from __future__ import annotations

import importlib
import threading
from dataclasses import dataclass, field
from typing import Any, Protocol

from bonnbot_opt.errors import InvalidInputError, SolverLimitError
from bonnbot_opt.formulations.route_graph import RoutingGraph


@dataclass(frozen=True)
class SolverInfo:
    """What a solver is and can do.

    ``route``: routes a single head; ``joint``: solves the joint assignment + routing of several heads;
    ``max_weeds``: the largest number of candidate weeds (nodes of the graph) it accepts, ``None`` = any.
    """

    name: str
    exact: bool
    route: bool
    joint: bool
    max_weeds: int | None
    complexity: str
    description: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "exact": self.exact,
            "route": self.route,
            "joint": self.joint,
            "max_weeds": self.max_weeds,
            "complexity": self.complexity,
            "description": self.description,
        }


@dataclass
class GraphSolution:
    """One path per head of the graph (node indices in visiting order) and solver statistics."""

    paths: list[list[int]]
    stats: dict[str, Any] = field(default_factory=dict)


class Solver(Protocol):
    info: SolverInfo

    def solve(self, graph: RoutingGraph) -> GraphSolution: ...


_REGISTRY: dict[str, Solver] = {}


def register(solver: Solver) -> Solver:
    """Add ``solver`` to the registry under ``solver.info.name``."""
    _REGISTRY[solver.info.name] = solver
    return solver


def get_solver(name: str) -> Solver:
    """The registered solver called ``name`` (an ``InvalidInputError`` naming the known ones otherwise)."""
    _load_builtin()
    try:
        return _REGISTRY[name]
    except KeyError:
        raise InvalidInputError("solver", f"unknown solver {name!r}; known: {', '.join(sorted(_REGISTRY))}") from None


def available_solvers() -> list[SolverInfo]:
    """Every registered solver's :class:`SolverInfo`, in registry order."""
    _load_builtin()
    return [s.info for s in _REGISTRY.values()]


def check_size(info: SolverInfo, graph: RoutingGraph) -> None:
    """Raise :class:`SolverLimitError` if ``graph`` is larger than ``info.max_weeds``."""
    if info.max_weeds is not None and graph.n > info.max_weeds:
        raise SolverLimitError(
            f"solver: {info.name} accepts at most {info.max_weeds} reachable weeds per problem, got {graph.n}"
        )
    if graph.n_heads > 1 and not info.joint:
        raise InvalidInputError(
            "solver", f"{info.name} routes one head only; the joint problem with {graph.n_heads} heads needs "
            "one of: " + ", ".join(s.name for s in available_solvers() if s.joint)
        )


_builtin_loaded = False
_builtin_lock = threading.Lock()


def _load_builtin() -> None:
    """Import the built-in solver modules once (thread-safe: Dask workers call this from threads)."""
    global _builtin_loaded
    if _builtin_loaded:
        return
    with _builtin_lock:
        if _builtin_loaded:
            return
        for module in ("brute", "subset_dp", "dag_dp", "milp", "flow"):  # import order = display order
            importlib.import_module(f"bonnbot_opt.solvers.{module}")
        _builtin_loaded = True
