"""``lagrange``: the fly-through joint problem at field scale, with a certificate (DESIGN §15).

With ``pass_speed > 0`` the joint problem is the level-expanded DAG of
:class:`~bonnbot_opt.formulations.crossing_graph.CrossingGraph` with one row per weed, ``Σ_i Σ_l v[i, k, l] <= 1``
(a weed is sprayed once, by one head, at one level). Those rows are what break the flow; relaxing them with
multipliers ``μ_k >= 0`` leaves one longest-path problem per head::

    UB(μ) = Σ_k μ_k + Σ_i max over routes P of head i of  Σ_{k ∈ P} (1 - μ_k)

and for *every* ``μ >= 0`` ``UB(μ)`` is at least the most weeds any plan sprays: a plan's routes are routes of the
relaxed problem, worth ``Σ_k μ_k + Σ_{k sprayed} (1 - μ_k) = count + Σ_{k not sprayed} μ_k >= count``. So
``floor(min UB)`` over the points evaluated is a proven bound on the count (``stats["bound_count"]``), whichever
method chose the points. The best ``μ`` gives the LP bound of the level-expanded model (each head's route polytope
is integral).

**The dual** (``solver_options={"dual": …}``, ``stats["dual"]``). ``"bundle"`` (default from ``BUNDLE_FROM`` candidate
weeds on, ``BUNDLE_ITERATIONS = 40``): a proximal bundle method. Each evaluation at ``μ_j`` is a cut
``UB(μ) >= c_j + g_j·μ`` (``c_j`` the relaxed routes' weed count, ``g_j = 1 - x_j``, ``x_jk`` the heads visiting
``k``: the routes stay routes for every ``μ``); the next point is
``argmin over μ >= 0 of max_j (c_j + g_j·μ) + ‖μ - μ̂‖²/(2t)`` over ``BUNDLE_CUTS`` cuts (the newest; older ones
folded into their aggregate ``Σ α_j·cut_j`` with the master's weights, itself a valid cut), solved through its dual
over the simplex of cut weights by accelerated projected gradient (``BUNDLE_MASTER_ITERS`` steps; ~4 ms at 1 040
weeds); the centre ``μ̂`` moves when ``UB`` falls by ``BUNDLE_SERIOUS`` of the decrease the cuts predicted (``t``
doubled when it fell by half of it), else ``t`` shrinks by ``BUNDLE_DOWN`` down to ``BUNDLE_T_FLOOR`` of its start,
``BUNDLE_T0`` times Polyak's step ``(UB - LB)/‖g‖²``. The master need not be exact: the bound is read off the
evaluations only. ``"subgradient"`` (the earlier method, the default below ``BUNDLE_FROM``, ``MAX_ITERATIONS = 60``):
steps ``μ ← max(0, μ - θ·(UB - LB)/‖d‖²·d)`` along ``d = g + 0.7·d_prev``, ``g_k = 1 - (heads visiting k)`` (Polyak's
step on a deflected subgradient, ``θ`` halved when ``UB`` stalls). Only the count is certified: the movement cost of
the plan is a good one, not a proven least.

**The longest paths** are exact: states ``(k, l)`` in time order; a state's best value is its reward plus the best
of its start arc, its near arcs (the crossing graph's, tested) and its far predecessors — every admissible state
of nodes ``j < far[k]`` — whose best is a running prefix maximum (the count objective has no movement term, so
the envelope of ``dag-dp`` is not needed). All heads are swept at once, vectorised over heads and arcs:
``O(n·(w·L² + L)·H)`` array work per evaluation, ``n`` Python steps.

**Primal plans** (lower bounds ``LB``), the best kept:

1. the rest-to-rest joint optimum (``ssp`` on the same weeds with ``pass_speed`` ignored, each route crossed at
   level 0), the floor: the plan is never worse than rest-to-rest;
2. block coordinate ascent: one head at a time re-plans its route exactly over the weeds no other head takes, by
   the same longest path with reward ``1 + ε·(1 - μ_k)`` (``ε·n < 1``: the most weeds first; among routes with
   as many, the least contested weeds under the current ``μ``, which leaves the contested ones to the others).
   A head's count never drops, so the plan never gets worse; started from the floor and, every few
   iterations, from the relaxed routes with each weed kept by its first head.
3. polish: each head's route re-planned once more, exactly lexicographic (most weeds, then least ``Σ Δy²``) over
   the weeds it sprays and those nobody sprays: the same sweep with the movement cost weighted by ``1/M``
   (``M = n·W² + 1`` m², more than any route's cost), far predecessors then priced one by one (``O(n²)``).

**Warm start** (online planning; ``solver_options={"warm_start": warm_start_option(routes)}``, routes
``{head id: weed ids in visiting order}``, e.g. the previous frame's uncommitted ones): the routes' crossable
prefixes (weeds not in the instance dropped, a weed kept by its first head), then ``WARM_ROUNDS`` rounds of 3's
exact lexicographic re-plan, each head over its own and the free weeds. No subgradient and no floor: a few
longest paths instead of ~100, never fewer weeds than the start, ``bound_count`` the trivial one (the candidates),
``stats["warm_count"]`` the start's count, ``floor_count`` ``None``. Not with ``max_iterations`` (one line).

``time_limit_s`` stops the dual loop (status ``time_limit``; the bound is the best found so far, the final
re-plan of 3 still runs); ``solver_options={"max_iterations": N}`` caps it (default 40 bundle, 60 subgradient).
``status``: ``feasible`` (the cost is not certified); ``stats``: ``bound_count``, ``gap_count`` (bound - count),
``gap_pct`` (in % of the ``candidates``, the reachable weeds), ``count_proven`` (``gap_count == 0``),
``floor_count`` (the rest-to-rest optimum), ``iterations``, ``dp_evaluations``, ``lagrange_s``/``floor_s``/``polish_s``,
``dual``.

Size: one solver — the relaxation's sweep, its two dual methods and the primal repair share the sweep's arrays.
"""

from __future__ import annotations

import bisect
import json
import math
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from bonnbot_opt.errors import InvalidInputError, SolverError
from bonnbot_opt.formulations.route_graph import RoutingGraph
from bonnbot_opt.solvers.base import (
    DEFAULT_OPTIONS,
    FEASIBLE,
    TIME_LIMIT,
    GraphSolution,
    SolveOptions,
    SolverInfo,
    register,
)

_NEG = -math.inf
#: Most dual iterations of the subgradient method (``solver_options["max_iterations"]`` changes it) ...
MAX_ITERATIONS = 60
#: ... and of the proximal bundle method, the default (20 m lanes at λ = 40, seeds 12–14, not tuned on: bounds
#: 709 / 709 / 690 in 40 iterations against the subgradient's 711 / 710 / 692 in 60; docs/results.md).
BUNDLE_ITERATIONS = 40
#: Iterations without a better ``UB`` after which ``θ`` is halved.
STALL = 6
#: The relaxed routes are repaired into a plan every this many iterations (and at the last).
REPAIR_EVERY = 10
#: Rounds of block coordinate ascent (each: every head re-plans once) at most per repair.
ASCENT_ROUNDS = 2
#: Slack (weeds) added to ``UB`` before its floor is taken, far above the rounding of a sum of ``n`` rewards.
BOUND_SLACK = 1e-6
#: Polyak's step factor at the start (halved after every ``STALL`` iterations without a better ``UB``).
THETA0 = 1.0
#: Deflection: the step direction is the subgradient plus this times the previous direction (Camerini, Fratta and
#: Maffioli's damping of the zig-zag; measured on a 20 m lane at λ = 40, 60 iterations: UB 707.7 against 712.3).
DEFLECTION = 0.7
#: Rounds of lexicographic re-plans (each head once per round) from a warm start (``solver_options["warm_start"]``).
WARM_ROUNDS = 1
#: The dual methods (``solver_options["dual"]``), the default at field scale first.
DUALS = ("bundle", "subgradient")
#: Candidate weeds from which the bundle is the default; below, the subgradient (a simulator frame of ~80 weeds at
#: λ = 40: the master's ~1–4 ms per iteration outweighs the ~1 ms sweep; per-frame p95 183–199 ms against 138–166 ms,
#: loss 33.40–33.49 % against 33.21–33.49 %, seeds 31 and 32, same run; 260 weeds: bound 176 against 177, 0.71 s
#: against 0.82 s).
BUNDLE_FROM = 200
#: Proximal bundle: the prox weight ``t`` starts at this times Polyak's step ``(UB - LB)/‖g‖²`` (measured on a 5 m
#: lane at λ = 40, seed 11, 60 evaluations: UB 177.1 with 4, 177.5 with 2, 179.2 with 0.5).
BUNDLE_T0 = 4.0
#: ``t`` is multiplied by this after a serious step that achieved at least half the predicted decrease ...
BUNDLE_UP = 2.0
#: ... and by this after a null step, down to ``BUNDLE_T_FLOOR`` times its start (tuned on seed 11, 20 m lane, 60
#: evaluations: UB 701.4 with 0.9 and 0.5, 704.5 with 0.8 and no floor, 714.0 with 0.6; the subgradient 707.1).
BUNDLE_DOWN = 0.9
BUNDLE_T_FLOOR = 0.5
#: A serious step (the centre moves) needs this share of the decrease the model predicted.
BUNDLE_SERIOUS = 0.1
#: Cuts kept (the newest, the rest folded into their aggregate); accelerated projected-gradient iterations per
#: master solve (seed 11, 20 m: bound 704 with 100, 703 with 50, 702 with 30; 50 kept).
BUNDLE_CUTS = 20
BUNDLE_MASTER_ITERS = 50
#: Subgradient steps of a warm start that carries multipliers (:func:`warm_start_option` with ``mu``), and their
#: Polyak factor: a few steps from the last frame's ``μ`` (measured, 3 × 20 m, λ = 20/40, 1 m/s, seeds 33/34: 5 steps
#: recover most of the cold plan's weeds, 15 no more and 2-3× the time; results.md, issue 22).
WARM_DUAL_STEPS = 5
WARM_THETA = 0.5


class _Sweep:
    """The expanded DAG in the arrays the vectorised longest-path sweep reads: per node its near in-arcs' tails as
    flat state indices ``j·L + lj``, grouped by head level, every level present (a level without arcs points at a
    padding state of value ``-inf``), so one ``reduceat`` gives the best near predecessor of each of its states."""

    def __init__(self, graph: RoutingGraph) -> None:
        cg = graph.crossing
        assert cg is not None
        n, L = graph.n, cg.n_levels
        self.n, self.L = n, L
        self.far = cg.far.tolist()
        self.y = graph.y
        self.yl = graph.y.tolist()
        #: additive mask (n, L, 1): 0 where the state is admissible, -inf where not
        self.adm_add = np.where(cg.admissible, 0.0, _NEG)[:, :, None]
        #: (n, L, H): 0 where head h may start at (k, l), -inf otherwise; the start arcs' costs (n, 1, H), m²
        self.start = np.where(cg.start_ok.transpose(1, 2, 0), 0.0, _NEG)
        self.start_cost = graph.start_cost.T[:, None, :]
        pad = n * L  # the padding state
        key = cg.near_head * L + cg.near_head_level
        tails = cg.near_tail * L + cg.near_tail_level
        cost = (graph.y[cg.near_head] - graph.y[cg.near_tail]) ** 2
        sptr = np.searchsorted(key, np.arange(n * L + 1), side="left")
        cnt = np.diff(sptr)
        empty = np.flatnonzero(cnt == 0)  # states without near arcs get the padding arc
        ins = sptr[empty]
        tails = np.insert(tails, ins, pad)
        cost = np.insert(cost, ins, 0.0)
        cnt = np.maximum(cnt, 1)
        sptr = np.concatenate(([0], np.cumsum(cnt)))
        #: per state's near arcs, as flat lists sliced on demand by the backtrack (``_arcs_l[_sl[u]:_sl[u + 1]]``)
        self._arcs_l, self._cost_l, self._sl = tails.tolist(), cost.tolist(), sptr.tolist()
        nptr = sptr[::L]
        # the count sweep's rows: states, the padding state, the start arcs' values (s0 + u), the prefix maxima
        # (p0 + c); each state's arcs then its start and its far predecessors' prefix maximum, as two more arcs
        nl = n * L
        self.s0, self.p0 = nl + 1, 2 * nl + 1
        owner = np.repeat(np.arange(nl), cnt)
        cptr = np.concatenate(([0], np.cumsum(cnt + 2)))
        ctails = np.empty(int(cptr[-1]), dtype=np.int64)
        ctails[np.arange(len(tails)) + 2 * owner] = tails
        ctails[cptr[1:] - 2] = self.s0 + np.arange(nl)
        ctails[cptr[1:] - 1] = self.p0 + np.repeat(cg.far, L)
        # groups of consecutive nodes with no arc among them (near or far): a sweep does a group at once
        far_np = cg.far
        maxtail = np.full(n, -1)
        has = np.diff(cg.near_ptr) > 0
        if cg.near_tail.size:
            maxtail[has] = np.maximum.reduceat(cg.near_tail, cg.near_ptr[:-1][has])
        self.groups: list[tuple[int, int, np.ndarray, np.ndarray, np.ndarray]] = []
        #: per group, for the count sweep: its arcs (pseudo-arcs included) and their segments per state
        self.gcount: list[tuple[np.ndarray, np.ndarray]] = []
        #: per group, for the cost-weighted sweep: the near arcs' costs (arcs, 1), m², the largest far count
        #: ``F`` and ``y[:F, None] - y[None, a:b]`` (F, b - a), m, with the mask ``j >= far[k]`` (F, b - a)
        self.gcost: list[tuple[np.ndarray, int, np.ndarray, np.ndarray]] = []
        a = 0
        for k in range(1, n + 1):
            if k == n or maxtail[k] >= a or far_np[k] > a:
                gfar = far_np[a:k]
                self.groups.append((a, k, tails[nptr[a]:nptr[k]], sptr[a * L:k * L] - nptr[a], gfar))
                self.gcount.append((ctails[cptr[a * L]:cptr[k * L]], cptr[a * L:k * L] - cptr[a * L]))
                f = int(gfar.max())
                self.gcost.append((cost[nptr[a]:nptr[k], None], f, graph.y[:f, None] - graph.y[None, a:k],
                                   np.arange(f)[:, None] >= gfar[None, :]))
                a = k

    def longest(self, reward: np.ndarray, heads: list[int], cost_weight: float = 0.0
                ) -> tuple[np.ndarray, list[list[int]]]:
        """The best route of each column: column ``c`` is head ``heads[c]`` (index into the graph's heads) with node
        rewards ``reward[:, c]`` (``-inf``: the node is not available). A route's value is the sum of its rewards,
        less ``cost_weight`` times its movement cost ``Σ Δy²`` (m², first move included) when that is positive.
        Returns each column's best value (0: the empty route) and route (nodes in visiting order)."""
        n, L = self.n, self.L
        C = len(heads)
        radd = self.adm_add + reward.reshape(n, 1, C)  # (n, L, C)
        start = self.start[:, :, heads]
        withcost = cost_weight > 0
        if withcost:
            start = start - cost_weight * self.start_cost[:, :, heads]
        maximum, reduceat, mreduce = np.maximum, np.maximum.reduceat, np.maximum.reduce
        accumulate = np.maximum.accumulate
        nl = n * L
        if not withcost:
            # one array: state values, the padding state, the start arcs (s0 + u), the prefix maxima (p0 + c); a
            # state's best predecessor (near arcs, its start, its far predecessors' PM) is one maximum over them
            W = np.full((2 * nl + n + 2, C), _NEG)
            W[self.s0:self.p0] = start.reshape(nl, C)
            Vf = W[:nl + 1]
            V = Vf[:-1].reshape(n, L, C)
            PM = W[self.p0:]  # PM[c]: best value of any state of nodes 0..c-1 (no movement cost); PM[0] = -inf
            # each state's best predecessor value (its arcs' maximum, before its reward), kept for the backtrack
            top = np.empty((nl, C))
            for (a, b, _, _, _), (gt, gseg) in zip(self.groups, self.gcount, strict=True):
                blk = V[a:b]
                gtop = top[a * L:b * L]
                reduceat(W[gt], gseg, axis=0, out=gtop)
                np.add(gtop.reshape(b - a, L, C), radd[a:b], out=blk)
                # the nodes' best values go where their prefix maxima will be (no arc of the group reads those),
                # then one running maximum from PM[a] on
                pm = PM[a:b + 1]
                mreduce(blk, axis=1, out=pm[1:])
                accumulate(pm, axis=0, out=pm)
        else:
            Vf = np.full((nl + 1, C), _NEG)  # state values; the last row is the padding state
            NB = np.full((n, C), _NEG)  # best value over each node's levels
            V = Vf[:-1].reshape(n, L, C)
            PM = np.full((n + 1, C), _NEG)
            for (a, b, gt, gseg, _), (gc, f, gd, gmask) in zip(self.groups, self.gcost, strict=True):
                blk = V[a:b]
                # a node's near arcs, less the weighted cost; its far predecessors ``j < far[k]`` priced one by one
                # (the same floating-point operations node by node: the values do not depend on the grouping)
                maximum(reduceat(Vf[gt] - cost_weight * gc, gseg, axis=0).reshape(b - a, L, C), start[a:b], out=blk)
                if f:
                    fv = NB[:f, None, :] - (cost_weight * gd * gd)[:, :, None]  # (F, b - a, C)
                    fv[gmask] = _NEG
                    maximum(blk, mreduce(fv, axis=0)[:, None, :], out=blk)
                blk += radd[a:b]
                mreduce(blk, axis=1, out=NB[a:b])
                pm = PM[a + 1:b + 1]
                accumulate(NB[a:b], axis=0, out=pm)
                maximum(pm, PM[a], out=pm)
        values = np.maximum(PM[n], 0.0)
        if withcost:
            paths = [self._backtrack(Vf, NB, start, c, cost_weight) if PM[n, c] > 0 else [] for c in range(C)]
        else:
            paths = [self._backtrack_count(W, top, c) if PM[n, c] > 0 else [] for c in range(C)]
        return values, paths

    def _backtrack_count(self, W: np.ndarray, top: np.ndarray, c: int) -> list[int]:
        """Column ``c``'s best route under the count objective, from the sweep's array ``W`` (state values, the
        padding state, the start arcs ``s0 + u``, the prefix maxima ``p0 + c``) and each state's best predecessor
        value ``top[u]`` (the maximum the sweep took): the choice of the recomputing :meth:`_backtrack` — the start
        arc if it gave ``top``, else the first far predecessor (the first node whose best reaches ``PM[far[k]]``, at
        its first best level), else the first near arc in arc order — with no maximum taken again."""
        L, nl, s0, p0 = self.L, self.n * self.L, self.s0, self.p0
        arcs_l, sl, far = self._arcs_l, self._sl, self.far
        w = W[:, c].tolist()
        get = w.__getitem__
        tc = top[:, c]
        u = int(W[:nl, c].argmax())
        k = u // L
        path = [k]
        while True:
            t = tc.item(u)
            if t == _NEG:
                raise SolverError("lagrange: a route state without a predecessor (inconsistent sweep)")
            if w[s0 + u] == t:
                break
            fk = far[k]
            if fk and w[p0 + fk] == t:
                j = bisect.bisect_left(w, t, p0 + 1, p0 + fk + 1) - p0 - 1
                row = w[j * L:(j + 1) * L]
                u = j * L + row.index(max(row))
            else:
                lo = sl[u]
                near = list(map(get, arcs_l[lo:sl[u + 1]]))
                u = arcs_l[lo + near.index(t)]
            k = u // L
            path.append(k)
        return path[::-1]

    def _backtrack(self, Vf: np.ndarray, NB: np.ndarray, start: np.ndarray, c: int, cost_weight: float) -> list[int]:
        """Column ``c``'s best route under the cost-weighted objective, recovered from the values: at each state the
        candidate that gave its value (its start arc, a far predecessor, a near arc), recomputed with the same
        floating-point operations as the sweep (plain floats here: a route has a few hundred states, a state a few
        dozen arcs)."""
        L = self.L
        Vc = Vf[:, c].tolist()
        NBc = NB[:, c]
        stc = start[:, :, c].ravel().tolist()  # stc[u]: the start arc's value of state u = k·L + l
        u = int(Vf[:-1, c].argmax())
        k = u // L
        path = [k]
        arcs_l, cost_l, sl, far, y = self._arcs_l, self._cost_l, self._sl, self.far, self.y
        while True:
            fk = far[k]
            lo, hi = sl[u], sl[u + 1]
            arcs = arcs_l[lo:hi]
            near = [Vc[t] - cost_weight * cc for t, cc in zip(arcs, cost_l[lo:hi], strict=True)]
            best_near = max(near)
            far_val, j = _NEG, -1
            if fk:
                d = y[:fk] - y[k]
                fv = NBc[:fk] - cost_weight * d * d
                j = int(fv.argmax())
                far_val = float(fv[j])
            st = stc[u]
            top = max(best_near, far_val, st)
            if top == _NEG:
                raise SolverError("lagrange: a route state without a predecessor (inconsistent sweep)")
            if st == top:
                break
            if far_val == top:
                row = Vc[j * L:(j + 1) * L]
                u = j * L + row.index(max(row))
            else:
                u = arcs[near.index(best_near)]
            k = u // L
            path.append(k)
        return path[::-1]


def _floor_paths(graph: RoutingGraph) -> list[list[int]]:
    """The rest-to-rest joint optimum (``ssp``, ``pass_speed`` ignored) as node paths of ``graph``, each checked to
    be crossable at some levels (at level 0, the stops); a route that is not is a model inconsistency."""
    from bonnbot_opt.solvers.ssp import solve_ssp

    inst0 = graph.instance.with_pass_speed(0.0)
    rest = RoutingGraph.build(inst0, heads=graph.heads.tolist(), weeds=graph.weeds)
    sol = solve_ssp(rest)
    node_of = {int(w): k for k, w in enumerate(graph.weeds.tolist())}
    cg = graph.crossing
    assert cg is not None
    paths = []
    for h, p in enumerate(sol.paths):
        path = [node_of[int(rest.weeds[q])] for q in p]
        if cg.route_levels(h, path) is None:
            raise SolverError("lagrange: a rest-to-rest optimal route is not feasible in the crossing model")
        paths.append(path)
    return paths


class Lagrange:
    info = SolverInfo(
        name="lagrange",
        exact=False,
        route=True,
        joint=True,
        max_weeds=None,
        complexity="O(I·n·(w·L² + L)·H), I subgradient iterations (at most 60)",
        description="Lagrangian relaxation of the one-weed-once rows (per-head longest paths on the level-expanded "
                    "DAG, subgradient) with a proven count bound; primal by coordinate ascent from the "
                    "rest-to-rest optimum",
        limits=True,
        options=("max_iterations", "warm_start", "dual"),
        crossing=True,
    )

    def solve(self, graph: RoutingGraph, options: SolveOptions = DEFAULT_OPTIONS) -> GraphSolution:
        if graph.crossing is None:
            from bonnbot_opt.solvers.ssp import solve_ssp

            return solve_ssp(graph)  # rest-to-rest: the exact field-scale solver answers
        dual = options.solver_options.get("dual", DUALS[0] if graph.n >= BUNDLE_FROM else "subgradient")
        if dual not in DUALS:
            raise InvalidInputError("solver_options.dual", f"must be one of {', '.join(DUALS)}, got {dual!r}")
        max_it = options.solver_options.get("max_iterations", BUNDLE_ITERATIONS if dual == "bundle"
                                            else MAX_ITERATIONS)
        if isinstance(max_it, bool) or not isinstance(max_it, int) or max_it < 0:
            raise InvalidInputError("solver_options.max_iterations", f"must be an integer >= 0, got {max_it!r}")
        h = graph.n_heads
        if "warm_start" in options.solver_options:
            if "max_iterations" in options.solver_options:
                raise InvalidInputError("solver_options.warm_start", "takes no max_iterations (a warm start runs "
                                        "the coordinate ascent only, no subgradient)")
            if "dual" in options.solver_options:
                raise InvalidInputError("solver_options.warm_start", "takes no dual (a warm start runs the "
                                        "coordinate ascent only, no dual method)")
            routes, mu = _parse_warm_mu(options.solver_options["warm_start"])
            return _solve_warm(graph, _warm_paths(graph, routes), mu)
        if graph.n == 0 or h == 0:
            return GraphSolution([[] for _ in range(h)], {**_stats(0, 0, 0, 0, 0, 0, {}), "dual": dual}, FEASIBLE)
        return _solve(graph, max_it, options, dual)


def warm_start_option(routes: Mapping[Any, Sequence[Any]], mu: Mapping[Any, float] | None = None) -> str:
    """``solver_options["warm_start"]`` of routes ``{head id: weed ids in visiting order}``: the JSON list
    ``[[head id, [weed id, …]], …]`` (solver options are scalars; JSON keeps integer and string ids apart).
    ``mu`` (``{weed id: μ >= 0}``, e.g. the last plan's ``stats["warm_mu"]`` read by :func:`warm_mu`; ``{}`` for the
    first frame): the start carries multipliers, and the solve takes ``WARM_DUAL_STEPS`` subgradient steps from them
    (weeds without one at ``0``): the JSON object ``{"routes": [...], "mu": [[weed id, μ], …]}``."""
    rs = [[h, list(ws)] for h, ws in routes.items()]
    if mu is None:
        return json.dumps(rs)
    return json.dumps({"routes": rs, "mu": [[w, float(m)] for w, m in mu.items()]})


def warm_mu(stats: Mapping[str, Any]) -> dict[Any, float]:
    """The multipliers a warm solve with ``mu`` leaves in its plan's ``stats["warm_mu"]``, as ``{weed id: μ}``
    (the weeds with ``μ > 0``; ``{}`` when there are none)."""
    raw = stats.get("warm_mu")
    return {w: float(m) for w, m in json.loads(raw)} if isinstance(raw, str) else {}


def _parse_warm(warm: object) -> dict[Any, list[Any]]:
    """The routes of a ``warm_start`` string (:func:`warm_start_option`); anything else is one line."""
    return _parse_warm_mu(warm)[0]


def _parse_warm_mu(warm: object) -> tuple[dict[Any, list[Any]], dict[Any, float] | None]:
    """The routes and multipliers (``None``: none given) of a ``warm_start`` string (:func:`warm_start_option`);
    anything else is one line."""
    try:
        if not isinstance(warm, str):
            raise ValueError
        data = json.loads(warm)
        mu: dict[Any, float] | None = None
        if isinstance(data, dict):
            if set(data) != {"routes", "mu"} or not isinstance(data["mu"], list):
                raise ValueError
            mu = {}
            for e in data["mu"]:
                if not (isinstance(e, list) and len(e) == 2 and isinstance(e[1], (int, float))
                        and not isinstance(e[1], bool) and math.isfinite(e[1]) and e[1] >= 0):
                    raise ValueError
                mu[e[0]] = float(e[1])
            data = data["routes"]
        if not isinstance(data, list) or not all(isinstance(e, list) and len(e) == 2 and isinstance(e[1], list)
                                                 for e in data):
            raise ValueError
        return {h: ws for h, ws in data}, mu
    except (ValueError, TypeError):
        raise InvalidInputError("solver_options.warm_start", "must be routes [[head id, [weed id, ...]], ...] as "
                                "JSON, or {\"routes\": ..., \"mu\": [[weed id, mu >= 0], ...]} "
                                f"(warm_start_option), got {warm!r}") from None


def _warm_paths(graph: RoutingGraph, warm: Mapping[Any, Sequence[Any]]) -> list[list[int]]:
    """The warm start (``{head id: weed ids in visiting order}``, :func:`warm_start_option`) as node paths of
    ``graph``: the weeds not in the graph dropped, a weed in two routes kept by the first head, each route cut to its
    longest prefix that is crossable (:meth:`CrossingGraph.route_levels`; a prefix of a crossable route is
    crossable)."""
    cg = graph.crossing
    assert cg is not None
    inst = graph.instance
    node_of = {inst.weeds[w].id: k for k, w in enumerate(graph.weeds.tolist())}
    taken: set[int] = set()
    paths = []
    for h, hi in enumerate(graph.heads.tolist()):
        route = warm.get(inst.heads[hi].id, ())
        path: list[int] = []
        for w in route:
            k = node_of.get(w)
            if k is not None and k not in taken and (not path or k > path[-1]):
                path.append(k)
        lo, hi_n = 0, len(path)  # the longest crossable prefix, by bisection (the whole route: one test)
        if cg.route_levels(h, path) is not None:
            lo = hi_n
        while lo < hi_n:
            mid = (lo + hi_n + 1) // 2
            if cg.route_levels(h, path[:mid]) is not None:
                lo = mid
            else:
                hi_n = mid - 1
        path = path[:lo]
        taken.update(path)
        paths.append(path)
    return paths


def _solve_warm(graph: RoutingGraph, warm: list[list[int]], mu0: Mapping[Any, float] | None = None) -> GraphSolution:
    """Online planning from the previous frame's routes (module docstring, "Warm start"): ``WARM_ROUNDS`` rounds of
    exact lexicographic re-plans, each head over its own and the free weeds; no subgradient, no floor. With
    multipliers ``mu0`` (``{weed id: μ}``, a weed without one at 0) first ``WARM_DUAL_STEPS`` deflected Polyak steps
    from them (factor ``WARM_THETA``), the bound ``floor(min UB)`` of the steps proven as in the cold solve; the
    start (1 round of the μ-tied ascent from the routes) and the relaxed routes' repair compete, the one with more
    weeds is polished; the last ``μ`` goes to ``stats["warm_mu"]`` (JSON ``[[weed id, μ], …]``, ``μ > 0`` only)."""
    n = graph.n
    if n == 0 or graph.n_heads == 0:
        stats0 = _stats(0, 0, 0, -1, 0, 0, {})
        stats0.update(warm_count=0, floor_count=None)
        if mu0 is not None:
            stats0["warm_mu"] = "[]"
        return GraphSolution([[] for _ in range(graph.n_heads)], stats0, FEASIBLE)
    t = time.perf_counter()
    sweep = _Sweep(graph)
    build_s = time.perf_counter() - t
    t = time.perf_counter()
    start = sum(len(p) for p in warm)
    eps, big_m = 1.0 / (n + 1), n * graph.instance.axis.width ** 2 + 1
    bound, iterations, evals = n, 0, 0
    extra: dict[str, Any] = {}
    paths = warm
    if mu0 is not None:
        ids = [graph.instance.weeds[w].id for w in graph.weeds.tolist()]
        mu = np.array([mu0.get(w, 0.0) for w in ids])
        paths, evals = _ascent(graph, sweep, warm, mu, 1, eps, big_m)
        lb = sum(len(p) for p in paths)
        heads = list(range(graph.n_heads))
        direction = np.zeros(n)
        ub_best = math.inf
        relaxed: list[list[int]] = []
        for _ in range(WARM_DUAL_STEPS):
            iterations += 1
            values, relaxed = sweep.longest(np.repeat((1.0 - mu)[:, None], graph.n_heads, axis=1), heads)
            evals += 1
            ub_best = min(ub_best, float(mu.sum() + values.sum()))
            visits = np.zeros(n)
            for p in relaxed:
                visits[p] += 1
            g = 1.0 - visits
            if not g.any():
                break
            direction = g + DEFLECTION * direction
            mu = np.maximum(0.0, mu - WARM_THETA * max(ub_best - lb, 1e-3) / float(direction @ direction) * direction)
        if relaxed:
            cand, e = _ascent(graph, sweep, _first_keeps(relaxed, n), mu, 1, eps, big_m)
            evals += e
            if sum(len(p) for p in cand) > lb:
                paths = cand
        if math.isfinite(ub_best):
            bound = min(n, math.floor(ub_best + BOUND_SLACK))
        extra["warm_mu"] = json.dumps([[w, m] for w, m in zip(ids, mu.tolist(), strict=True) if m > 0])
    best, e = _ascent(graph, sweep, paths, None, WARM_ROUNDS, eps, big_m)
    evals += e
    count = sum(len(p) for p in best)
    if count < start:  # cannot happen (a head's count never drops); fail loud if it does
        raise SolverError(f"lagrange: warm start sprays {start} weeds, the re-plan {count}")
    if bound < count:
        raise SolverError(f"lagrange: count {count} above its own proven bound {bound}")
    stats = _stats(count, bound, n, -1, iterations, evals, {"polish_s": time.perf_counter() - t})
    stats.update(warm_count=start, floor_count=None, **extra)
    return GraphSolution(best, stats, FEASIBLE, {"build_s": build_s})


def _solve(graph: RoutingGraph, max_it: int, options: SolveOptions, dual: str = DUALS[0]) -> GraphSolution:
    n, h = graph.n, graph.n_heads
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    sweep = _Sweep(graph)
    times["build_s"] = time.perf_counter() - t0
    t = time.perf_counter()
    floor = _floor_paths(graph)
    times["floor_s"] = time.perf_counter() - t
    floor_count = sum(len(p) for p in floor)
    evals = 0
    eps = 1.0 / (n + 1)
    big_m = n * graph.instance.axis.width ** 2 + 1.0  # more than any route's movement cost (m²)

    def ascent(paths: list[list[int]], mu: np.ndarray | None, rounds: int = ASCENT_ROUNDS) -> list[list[int]]:
        """Block coordinate ascent (module docstring, 2; ``mu is None``: the exact lexicographic re-plan, 3)."""
        nonlocal evals
        out, e = _ascent(graph, sweep, paths, mu, rounds, eps, big_m)
        evals += e
        return out

    t = time.perf_counter()
    mu = np.zeros(n)
    best = ascent(floor, mu)
    lb = sum(len(p) for p in best)
    ub_best = math.inf
    theta, stall, it = THETA0, 0, 0
    status = FEASIBLE
    heads = list(range(h))
    direction = np.zeros(n)
    bundle = _Bundle() if dual == "bundle" else None
    while it < max_it:
        if options.deadline is not None and time.perf_counter() >= options.deadline:
            status = TIME_LIMIT
            break
        it += 1
        values, relaxed = sweep.longest(np.repeat((1.0 - mu)[:, None], h, axis=1), heads)
        evals += 1
        ub = float(mu.sum() + values.sum())
        if ub < ub_best - 1e-9:
            ub_best, stall = ub, 0
        elif bundle is None:
            stall += 1
            if stall >= STALL:
                theta, stall = theta / 2, 0
        if math.floor(ub_best + BOUND_SLACK) <= lb:
            break
        if it % REPAIR_EVERY == 0 or it == max_it:
            cand = ascent(_first_keeps(relaxed, n), mu, rounds=1)
            if sum(len(p) for p in cand) > lb:
                best, lb = cand, sum(len(p) for p in cand)
                if math.floor(ub_best + BOUND_SLACK) <= lb:
                    break
        visits = np.zeros(n)
        for p in relaxed:
            visits[p] += 1
        g = 1.0 - visits
        if not g.any():  # the relaxed routes spray every weed once: a plan, optimal for this μ
            if n > lb:
                best, lb = [list(p) for p in relaxed], n
            break
        if bundle is not None:
            mu = bundle.step(mu, ub, visits, lb)
            continue
        direction = g + DEFLECTION * direction
        norm = float(direction @ direction)
        mu = np.maximum(0.0, mu - theta * max(ub - lb, 1e-3) / norm * direction)
    times["lagrange_s"] = time.perf_counter() - t
    bound = min(n, math.floor(ub_best + BOUND_SLACK)) if math.isfinite(ub_best) else n
    t = time.perf_counter()
    best = ascent(best, None, rounds=1)
    times["polish_s"] = time.perf_counter() - t
    count = sum(len(p) for p in best)
    if count < floor_count:  # cannot happen (ascent never lowers a head's count); fail loud if it does
        raise SolverError(f"lagrange: plan sprays {count} weeds, fewer than the rest-to-rest optimum {floor_count}")
    if bound < count:
        raise SolverError(f"lagrange: count {count} above its own proven bound {bound}")
    stats = _stats(count, bound, n, floor_count, it, evals, times)
    stats["dual"] = dual
    return GraphSolution(best, stats, status, {"build_s": times["build_s"]})


class _Bundle:
    """Proximal bundle method for ``min UB(μ)``, ``μ >= 0`` (module docstring, "The dual"). Each evaluation at ``μ_j``
    (relaxed routes visiting weed ``k`` ``x_jk`` times) gives the cut ``UB(μ) >= c_j + g_j·μ`` with
    ``c_j = Σ_k x_jk`` and ``g_j = 1 - x_j`` (the routes stay routes for every ``μ``); the next point minimises the
    cuts' maximum plus ``‖μ - μ̂‖²/(2t)`` over ``μ >= 0`` (:func:`_prox_master`). The centre ``μ̂`` moves only when
    ``UB`` falls by ``BUNDLE_SERIOUS`` of the predicted decrease. The master is solved approximately; the bound does
    not depend on it (it is ``min UB`` over the points evaluated)."""

    def __init__(self) -> None:
        self.c: list[float] = []
        self.g: list[np.ndarray] = []
        self.alpha = np.zeros(0)
        self.center = np.zeros(0)
        self.ub_center = math.inf
        self.t = self.t0 = 0.0
        self.predicted = 0.0

    def step(self, mu: np.ndarray, ub: float, visits: np.ndarray, lb: float) -> np.ndarray:
        """Record the evaluation ``UB(mu) = ub`` with its routes' ``visits``; return the next point to evaluate."""
        g = 1.0 - visits
        if not self.g:
            self.center, self.ub_center = mu, ub
            self.t = self.t0 = BUNDLE_T0 * max(ub - lb, 1e-3) / float(g @ g)
        elif self.ub_center - ub >= BUNDLE_SERIOUS * self.predicted:
            if self.ub_center - ub >= 0.5 * self.predicted:
                self.t *= BUNDLE_UP
            self.center, self.ub_center = mu, ub
        else:
            self.t = max(self.t * BUNDLE_DOWN, BUNDLE_T_FLOOR * self.t0)
        if len(self.c) >= BUNDLE_CUTS:  # the cuts folded into their aggregate, a valid cut (a convex combination)
            a = self.alpha
            self.c = [float(a @ np.asarray(self.c))] + self.c[len(self.c) - BUNDLE_CUTS + 2:]
            self.g = [a @ np.asarray(self.g)] + self.g[len(self.g) - BUNDLE_CUTS + 2:]
            self.alpha = np.zeros(len(self.c))
            self.alpha[0] = 1.0  # the aggregate alone gives the last master's point
        self.c.append(float(visits.sum()))
        self.g.append(g)
        self.alpha = np.append(self.alpha, 0.0)
        if self.alpha.sum() <= 0:
            self.alpha[-1] = 1.0
        nxt, model, self.alpha = _prox_master(np.asarray(self.c), np.asarray(self.g), self.center, self.t,
                                              self.alpha / self.alpha.sum())
        self.predicted = self.ub_center - model
        return nxt


def _prox_master(c: np.ndarray, g: np.ndarray, center: np.ndarray, t: float, alpha: np.ndarray,
                 iters: int = BUNDLE_MASTER_ITERS) -> tuple[np.ndarray, float, np.ndarray]:
    """``argmin over μ >= 0 of max_j (c_j + g_j·μ) + ‖μ - center‖²/(2t)``, approximately, through its dual: the
    concave ``φ(α) = Σ α_j c_j + min over μ >= 0 of ((Gᵀα)·μ + ‖μ - center‖²/(2t))``, maximised over the simplex
    by accelerated projected gradient from ``alpha`` (its minimiser ``μ(α) = max(0, center - t·Gᵀα)``, its
    gradient ``c + G·μ(α)``, Lipschitz ``t·λ_max(G Gᵀ)``). Returns ``μ(α)``, the cuts' maximum there (the model
    value) and ``α``."""
    lip = t * float(np.linalg.eigvalsh(g @ g.T)[-1]) + 1e-12
    a = y = alpha
    tk = 1.0
    for _ in range(iters):
        grad = c + g @ np.maximum(0.0, center - t * (g.T @ y))
        z = _project_simplex(y + grad / lip)
        tn = (1.0 + math.sqrt(1.0 + 4.0 * tk * tk)) / 2.0
        y = z + (tk - 1.0) / tn * (z - a)
        a, tk = z, tn
    mu = np.maximum(0.0, center - t * (g.T @ a))
    return mu, float(np.max(c + g @ mu)), a


def _project_simplex(v: np.ndarray) -> np.ndarray:
    """The Euclidean projection of ``v`` onto ``{α >= 0, Σ α = 1}`` (sort and threshold)."""
    u = np.sort(v)[::-1]
    css = np.cumsum(u) - 1.0
    ind = np.arange(1, len(v) + 1)
    r = int(np.flatnonzero(u - css / ind > 0)[-1])
    out: np.ndarray = np.maximum(v - css[r] / (r + 1), 0.0)
    return out


def _ascent(graph: RoutingGraph, sweep: _Sweep, paths: list[list[int]], mu: np.ndarray | None, rounds: int,
            eps: float, big_m: float) -> tuple[list[list[int]], int]:
    """Block coordinate ascent (module docstring, 2; ``mu is None``: the exact lexicographic re-plan, 3): ``rounds``
    rounds at most, each head in turn re-planning over the weeds no other head takes; stops after a round without
    a gain in count. Returns the routes and the number of longest-path evaluations."""
    n, h = graph.n, graph.n_heads
    evals = 0
    paths = [list(p) for p in paths]
    owner = np.full(n, -1)
    for i, p in enumerate(paths):
        owner[p] = i
    tie = np.ones(n) if mu is None else 1.0 + eps * np.clip(1.0 - mu, 0.0, 1.0)
    weight = 1.0 / big_m if mu is None else 0.0
    for _ in range(rounds):
        gained = False
        for i in range(h):
            reward = np.where((owner < 0) | (owner == i), tie, _NEG)
            _, (new,) = sweep.longest(reward[:, None], [i], weight)
            evals += 1
            q_old, q_new = len(paths[i]), len(new)  # the counts; the costs decide a tie only in the polish
            if mu is None:
                better = q_new > q_old or (q_new == q_old and graph.path_value(i, new)[1]
                                           < graph.path_value(i, paths[i])[1])
            else:
                better = q_new > q_old or (q_new == q_old and new != paths[i])
            if better:
                gained |= q_new > q_old
                owner[paths[i]] = -1
                owner[new] = i
                paths[i] = new
        if not gained:
            break
    return paths, evals


def _first_keeps(relaxed: list[list[int]], n: int) -> list[list[int]]:
    """A plan from relaxed routes: each weed stays with the first head (in head order) that visits it; a later head
    keeps the longest prefix of its route that avoids the weeds already kept (a prefix of a feasible route is
    feasible)."""
    taken = np.zeros(n, bool)
    out = []
    for p in relaxed:
        keep: list[int] = []
        for k in p:
            if taken[k]:
                break
            keep.append(k)
        taken[keep] = True
        out.append(keep)
    return out


def _stats(count: int, bound: int, n: int, floor_count: int, iterations: int, evals: int,
           times: dict[str, float]) -> dict[str, Any]:
    gap = bound - count
    return {"bound_count": bound, "gap_count": gap, "candidates": n, "gap_pct": 100.0 * gap / n if n else 0.0,
            "count_proven": gap == 0, "floor_count": floor_count, "iterations": iterations,
            "dp_evaluations": evals, **{k: v for k, v in times.items() if k != "build_s"}}


register(Lagrange())
