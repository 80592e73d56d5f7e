"""Solvers of the coverage problem (:class:`~bonnbot_opt.formulations.cover.CoverProblem`), objective ``hits``.

* ``cover-milp`` — the exact reference: the three-phase coverage MILP of
  :class:`~bonnbot_opt.formulations.cover.CoverMILP`, solved by HiGHS (``scipy.optimize.milp``, zero gap).
* ``cover-dp`` — exact for small instances, sharing nothing with the MILP but the problem data: a DP per head
  over (last spray point, set of weeds hit so far) keeping the fewest sprays and then the least cost per set, then
  a subset-union combination over the heads. Exact because every head's contribution to the objective depends only
  on the set it hits, its sprays and its cost, and lexicographic minima add up.
* ``cover-lanes`` — fast, for lanes; *not* exact (its gap to ``cover-milp`` is measured in ``make bench``).
  Guarantee: its plan is at least as good in (hits, then fewer sprays) as each of its three starts: the greedy
  disc cover + weighted flow over every candidate point (the issue's baseline), the same over the reachable
  points, and every weed alone (the ``targets`` flow, so it never hits fewer weeds than the targets plan aims
  at). A start: a greedy disc cover partitions the hittable weeds into groups, each with the candidate point that
  hits it; a min-cost flow of H units picks the routes with the most weeds in the groups they spray, then the
  fewest sprays (integer rewards, proven lexicographic like ``flow``'s). An improvement round keeps the weeds the
  routes hit assigned to the points that hit them, regroups the unhit ones (greedily, or each alone), and runs
  the flow again over both; the previous routes are feasible in it, so the objective never decreases (and a
  round is accepted only if it improves). Far arcs (always feasible, ``Δt ≥ τ(W) + s``) go through a
  time-ordered chain of nodes with capacity H instead of ``O(n²)`` explicit arcs: every feasible route is still
  representable, so each flow is exact for its weighted problem; far moves are free in the flow, so the third
  criterion (``Σ Δy²``) is only approximated.

Fly-through (``pass_speed > 0``, DESIGN §13/§15): all three work on the level-expanded candidates unchanged. Each
node is a state ``(point, level)`` crossed at its own fixed velocity, so the route graph is still a DAG of nodes
(arcs: exact-duration transfers, far pairs past the crossing gap), the MILP's routing is still a unit-capacity flow and
a weed is counted once by ``u_j`` (MILP) or the hit set (DP), whichever head and level hit it. No one-level-per-point
row is needed: unlike a ``targets`` weed, a point sprayed at two levels is two sprays that the objective already
prices, and is never optimal (same hits from one of them, one spray fewer).
"""

from __future__ import annotations

import heapq
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bonnbot_opt.errors import InvalidInputError, SolverError
from bonnbot_opt.formulations.cover import CoverMILP, CoverProblem, covered_moving
from bonnbot_opt.formulations.milp import StandardFormMILP
from bonnbot_opt.solvers.base import SolverInfo, register

#: Time limit (s) of one MILP phase; hitting it is an error (the result would not be proven optimal).
TIME_LIMIT_S = 300.0
_INT63 = 2**63 - 1
#: Largest integer cost of a full-stroke move in the weighted flow (finer only slows OR-Tools down).
QUANTUM_MAX = 10**6
#: ``cover-lanes`` proves an upper bound on the hits with the LP relaxation of the coverage MILP's phase 1 when the
#: MILP has at most this many variables (a small window, ~50 weeds: ≤ 70 ms of HiGHS' LP, measured 73 ms at 2042
#: variables, 385 ms at 14519); beyond, the bound is the number of hittable weeds (free). Solver option ``bound``:
#: ``auto`` (this rule, the default), ``lp`` (always), ``hittable`` (never the LP: the online loop's choice).
LP_BOUND_MAX_VARS = 2_500
BOUND_OPTIONS = ("auto", "lp", "hittable")


@dataclass
class CoverSolution:
    """One path of node indices (spray points, in time order) per head of the problem's graph."""

    paths: list[list[int]]
    stats: dict[str, Any] = field(default_factory=dict)


# --------------------------------------------------------------------------- cover-milp
def solve_scipy_highs(model: StandardFormMILP) -> np.ndarray:
    """Solve ``model`` with HiGHS through ``scipy.optimize.milp`` (zero relative gap); returns ``x``."""
    from scipy.optimize import Bounds, LinearConstraint, milp

    cons = [LinearConstraint(model.A_eq, model.b_eq, model.b_eq)]
    if model.A_ub.shape[0]:
        cons.append(LinearConstraint(model.A_ub, -np.inf, model.b_ub))
    res = milp(model.c, integrality=model.integrality.astype(np.uint8), bounds=Bounds(model.lb, model.ub),
               constraints=cons, options={"mip_rel_gap": 0.0, "time_limit": TIME_LIMIT_S})
    if res.status != 0 or res.x is None:
        raise SolverError(f"cover-milp: HiGHS ended with status {res.status} ({res.message})")
    return np.asarray(res.x, dtype=float)


def solve_cover_milp(problem: CoverProblem) -> CoverSolution:
    h = problem.graph.n_heads
    if problem.n == 0:
        return CoverSolution([[] for _ in range(h)])
    t0 = time.perf_counter()
    milp = CoverMILP.build(problem)
    nr = milp.routing.n_vars
    x1 = solve_scipy_highs(milp.phase1())
    hits = int(round(float(x1[milp.u_slice].sum())))
    x2 = solve_scipy_highs(milp.phase2(hits))
    sprays = int(round(float(x2[milp.routing.visit_slice].sum())))
    x3 = solve_scipy_highs(milp.phase3(hits, sprays))
    paths = milp.routing.decode(x3[:nr])
    got = problem.value(paths)
    if got[0] != hits or got[1] != sprays:
        raise SolverError(f"cover-milp: decoded {got[:2]} (hits, sprays), the phases proved {(hits, sprays)}")
    return CoverSolution(paths, {"milp_vars": milp.n_vars, "milp_s": time.perf_counter() - t0})


# --------------------------------------------------------------------------- cover-dp
def solve_cover_dp(problem: CoverProblem) -> CoverSolution:
    g = problem.graph
    n, h = g.n, g.n_heads
    hittable = sorted({int(j) for c in problem.covers for j in c.tolist()})
    bit = {j: b for b, j in enumerate(hittable)}
    mask = [sum(1 << bit[int(j)] for j in c.tolist()) for c in problem.covers]
    feas, sq = g.pair_matrices()
    Best = dict[int, tuple[int, float, tuple[int, ...]]]

    def better(a: tuple[int, float, tuple[int, ...]], b: tuple[int, float, tuple[int, ...]] | None) -> bool:
        return b is None or (a[0], a[1]) < (b[0], b[1])

    per_head: list[Best] = []
    for hh in range(h):
        best: Best = {0: (0, 0.0, ())}
        states: list[dict[int, tuple[int, float, tuple[int, ...]]]] = [{} for _ in range(n)]
        for k in range(n):
            if g.start_ok[hh, k] and mask[k]:
                states[k][mask[k]] = (1, float(g.start_cost[hh, k]), (k,))
        for k in range(n):  # nodes are in time order: every extension goes to a later node
            for m, val in states[k].items():
                if better(val, best.get(m)):
                    best[m] = val
                for nxt in range(k + 1, n):
                    if not feas[k, nxt] or (mask[nxt] & ~m) == 0:  # a spray that hits nothing new is never optimal
                        continue
                    m2 = m | mask[nxt]
                    cand = (val[0] + 1, val[1] + float(sq[k, nxt]), val[2] + (nxt,))
                    if better(cand, states[nxt].get(m2)):
                        states[nxt][m2] = cand
        per_head.append(best)
    total: dict[int, tuple[int, float, tuple[tuple[int, ...], ...]]] = {0: (0, 0.0, ())}
    for best in per_head:
        nxt_total: dict[int, tuple[int, float, tuple[tuple[int, ...], ...]]] = {}
        for m1, (s1, c1, p1) in total.items():
            for m2, (s2, c2, p2) in best.items():
                m = m1 | m2
                joined = (s1 + s2, c1 + c2, p1 + (p2,))
                old = nxt_total.get(m)
                if old is None or (joined[0], joined[1]) < (old[0], old[1]):
                    nxt_total[m] = joined
        total = nxt_total
    m_best = max(total, key=lambda m: (bin(m).count("1"), -total[m][0], -total[m][1]))
    return CoverSolution([list(p) for p in total[m_best][2]], {"masks": len(total)})


# --------------------------------------------------------------------------- cover-lanes: what is known
def hits_bound(problem: CoverProblem, max_vars: int = LP_BOUND_MAX_VARS) -> tuple[int, str]:
    """A proven upper bound on the weeds any plan of ``problem`` hits, and how it was found: ``"lp"``, the floor of
    the LP relaxation of :meth:`CoverMILP.phase1` (when the MILP has at most ``max_vars`` variables), else
    ``"hittable"``, the weeds some reachable candidate point hits."""
    hittable = len({int(j) for c in problem.covers for j in c.tolist()})
    if problem.n == 0 or hittable == 0:
        return hittable, "hittable"
    if int(problem.graph.far.sum()) > max_vars:  # the far arcs alone (one variable each) exceed it: not built
        return hittable, "hittable"
    milp = CoverMILP.build(problem)
    if milp.n_vars > max_vars:
        return hittable, "hittable"
    from scipy.optimize import Bounds, LinearConstraint
    from scipy.optimize import milp as scipy_milp

    m = milp.phase1()
    cons = [LinearConstraint(m.A_eq, m.b_eq, m.b_eq)]
    if m.A_ub.shape[0]:
        cons.append(LinearConstraint(m.A_ub, -np.inf, m.b_ub))
    res = scipy_milp(m.c, integrality=np.zeros(len(m.c), dtype=np.uint8), bounds=Bounds(m.lb, m.ub),
                     constraints=cons)
    if res.status != 0 or res.fun is None:  # no bound from the LP: the free one still holds
        return hittable, "hittable"
    return min(hittable, int(np.floor(-float(res.fun) + 1e-6))), "lp"


def greedy_groups(covers: Sequence[np.ndarray], weeds: set[int], nodes: Sequence[int] | None = None
                  ) -> list[tuple[int, list[int]]]:
    """Greedy disc cover of ``weeds`` (instance indices): repeatedly the node hitting the most of them not yet
    grouped (ties: lowest node index) takes those as its group. Returns ``(node, group)`` pairs."""
    cand = range(len(covers)) if nodes is None else nodes
    heap = []
    for k in cand:
        c = sum(1 for j in covers[k].tolist() if j in weeds)
        if c:
            heap.append((-c, k))
    heapq.heapify(heap)
    left = set(weeds)
    out: list[tuple[int, list[int]]] = []
    while heap and left:
        negc, k = heapq.heappop(heap)
        grp = [j for j in covers[k].tolist() if j in left]
        if not grp:
            continue
        if len(grp) < -negc:  # stale count: push back with the current one (lazy greedy)
            heapq.heappush(heap, (-len(grp), k))
            continue
        out.append((k, grp))
        left.difference_update(grp)
    return out


def weighted_flow(problem: CoverProblem, nodes: np.ndarray, weight: np.ndarray,
                  heads: Sequence[int] | None = None) -> list[list[int]]:
    """Routes over ``nodes`` (sorted node indices) maximising ``(Σ weight, -sprays)`` lexicographically, then a
    quantised ``Σ Δy²`` in which far moves are free (see the module docstring). ``weight``: positive integers.
    ``heads``: the graph's head indices to route (default all), one path each in that order."""
    from ortools.graph.python import min_cost_flow

    g = problem.graph
    hidx = np.arange(g.n_heads) if heads is None else np.asarray(heads, dtype=np.int64)
    h = len(hidx)
    p = len(nodes)
    if p == 0:
        return [[] for _ in range(h)]
    nodes = np.asarray(nodes, dtype=np.int64)
    t0, y = g.t0[nodes], g.y[nodes]
    gap = g.gap
    # first far successor of each node: smallest q with t0[q] - t0[i] >= gap (exact differences)
    q = np.searchsorted(t0, t0 + gap, side="left")
    while True:
        up = (q < p) & (t0[np.minimum(q, p - 1)] - t0 < gap)
        down = (q - 1 > np.arange(p)) & (t0[np.maximum(q - 1, 0)] - t0 >= gap)
        if not (up.any() or down.any()):
            break
        q = np.where(up, q + 1, np.where(down, q - 1, q))
    q = np.maximum(q, np.arange(p) + 1)
    counts = q - np.arange(p) - 1
    tails = np.repeat(np.arange(p), counts)
    heads = tails + 1 + (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts))
    inst = g.instance
    # the graph's own arc test: rest-to-rest, or the exact-duration transfer between fixed-speed states (DESIGN §15)
    ok = g.pair_ok(nodes[tails], nodes[heads]) if tails.size else np.zeros(0, bool)
    tails, heads = tails[ok], heads[ok]
    source, sink = 0, 1
    head_node = 2 + np.arange(h)
    in_node = 2 + h + np.arange(p)
    out_node = 2 + h + p + np.arange(p)
    chain = 2 + h + 2 * p + np.arange(p)
    n_nodes = 2 + h + 3 * p
    limit = _INT63 // (8 * (n_nodes + 1) ** 2)
    wmax = int(weight.max())
    # lexicographic by integer weights: a plan's quantised movement cost is at most p·Q (one costed arc into each
    # sprayed node), so a spray costs B = p·Q + 1 more than any cost difference, and a weed in a group is worth
    # A = p·B + p·Q + 1, more than any change of sprays and cost together
    quantum = int(min(QUANTUM_MAX, max(0, (limit // wmax - p - 1) // (p * p + p))))
    spray_pen = p * quantum + 1
    scale = p * spray_pen + p * quantum + 1
    width2 = inst.axis.width ** 2

    def quant(c: np.ndarray) -> np.ndarray:
        return np.rint(np.asarray(c, dtype=np.float64) / width2 * quantum).astype(np.int64)

    sh, sn = np.nonzero(g.start_ok[hidx][:, nodes])
    has_far = q < p
    far_from = np.nonzero(has_far)[0]
    blocks = [
        (np.full(h, source), head_node, np.zeros(h, np.int64), 1),
        (head_node, np.full(h, sink), np.zeros(h, np.int64), 1),
        (head_node[sh], in_node[sn], quant(g.start_cost[hidx[sh], nodes[sn]]), 1),
        (in_node, out_node, -(weight.astype(np.int64) * scale - spray_pen), 1),
        (out_node[tails], in_node[heads], quant((y[heads] - y[tails]) ** 2), 1),
        (out_node, np.full(p, sink), np.zeros(p, np.int64), 1),
        (out_node[far_from], chain[q[far_from]], np.zeros(len(far_from), np.int64), 1),
        (chain[:-1], chain[1:], np.zeros(p - 1, np.int64), h),
        (chain, in_node, np.zeros(p, np.int64), 1),
    ]
    t = np.concatenate([b[0] for b in blocks]).astype(np.int64)
    hd = np.concatenate([b[1] for b in blocks]).astype(np.int64)
    cost = np.concatenate([b[2] for b in blocks]).astype(np.int64)
    cap = np.concatenate([np.full(len(b[0]), b[3], np.int64) for b in blocks])
    smcf = min_cost_flow.SimpleMinCostFlow()
    arcs = smcf.add_arcs_with_capacity_and_unit_cost(t, hd, cap, cost)
    smcf.set_nodes_supplies(np.array([source, sink], np.int64), np.array([h, -h], np.int64))
    status = smcf.solve()
    if status != smcf.OPTIMAL:
        raise SolverError(f"cover-lanes: OR-Tools min_cost_flow ended with status {status}")
    used = smcf.flows(arcs) > 0
    tu, hu = t[used], hd[used]
    first_in, first_out, first_chain = 2 + h, 2 + h + p, 2 + h + 2 * p
    start_of: dict[int, int] = {}
    near_pred: dict[int, int] = {}
    enters: dict[int, int] = {}  # local node -> chain position its unit enters at
    for a, b in zip(tu.tolist(), hu.tolist(), strict=True):
        if first_in <= b < first_out:
            k = b - first_in
            if 2 <= a < first_in:
                start_of[k] = a - 2
            elif first_out <= a < first_chain:
                near_pred[k] = a - first_out
        elif first_chain <= b and first_out <= a < first_chain:
            enters[a - first_out] = b - first_chain
    visited = {a - first_in for a, b in zip(tu.tolist(), hu.tolist(), strict=True)
               if first_in <= a < first_out and b == a + p}
    paths: list[list[int]] = [[] for _ in range(h)]
    unit: dict[int, int] = {}
    arriving: dict[int, list[int]] = {}
    pool: list[int] = []
    for k in range(p):
        pool.extend(arriving.pop(k, []))
        if k not in visited:
            continue
        if k in start_of:
            u = start_of[k]
        elif k in near_pred:
            u = unit[near_pred[k]]
        else:
            if not pool:
                raise SolverError("cover-lanes: flow decomposition found no unit in the chain")
            u = pool.pop()
        unit[k] = u
        paths[u].append(int(nodes[k]))
        if k in enters:
            arriving.setdefault(enters[k], []).append(u)
    return paths


def singleton_groups(problem: CoverProblem, weeds: set[int], allowed: np.ndarray | None = None
                     ) -> list[tuple[int, list[int]]]:
    """Each weed of ``weeds`` alone, with the reachable point nearest to it that hits it (its own position
    when that is a candidate); ``allowed``: a boolean mask of the nodes it may pick (default all)."""
    cm = problem.cover_matrix.tocsc()
    xy = problem.node_xy()
    inst = problem.instance
    out = []
    for j in sorted(weeds):
        ks = cm.indices[cm.indptr[j]:cm.indptr[j + 1]]
        if allowed is not None:
            ks = ks[allowed[ks]]
        if ks.size:
            d = (xy[ks, 0] - inst.weed_x[j]) ** 2 + (xy[ks, 1] - inst.weed_y[j]) ** 2
            out.append((int(ks[np.argmin(d)]), [j]))
    return out


def global_groups(problem: CoverProblem, weeds: set[int], stops_only: bool = False) -> list[tuple[int, list[int]]]:
    """The greedy disc cover over *every* candidate point of the problem, reachable or not (the baseline's
    grouping); groups whose point no head can reach are dropped. Returns ``(node, group)`` pairs. ``stops_only``
    (fly-through): the points crossed at speed 0 only."""
    inst = problem.instance
    wxy = np.column_stack((inst.weed_x, inst.weed_y))
    all_covers = covered_moving(problem.points, problem.speeds, wxy, problem.radius, inst.spray_time)
    node_of = {int(pt): k for k, pt in enumerate(problem.graph.weeds.tolist())}
    pts = None if not stops_only or problem.speeds is None else np.nonzero(problem.speeds == 0)[0].tolist()
    return [(node_of[pt], grp) for pt, grp in greedy_groups(all_covers, weeds, pts) if pt in node_of]


def _stop_nodes(problem: CoverProblem) -> np.ndarray | None:
    """Boolean mask of the nodes crossed at speed 0 (fly-through), ``None`` at rest (every node is a stop)."""
    nv = problem.node_speed()
    return None if nv is None else np.asarray(nv == 0)


def _regroup(problem: CoverProblem, paths: list[list[int]], grouping: str, hittable: set[int]
             ) -> tuple[list[list[int]], bool]:
    """One round: keep what ``paths`` hit assigned to the points hitting it, group the rest (``global``,
    ``greedy`` or ``single``), solve the weighted flow. Returns the new paths and whether any weed was left.
    With crossing speeds the new groups go to stops (speed-0 nodes) only; :func:`_level_round` adds the speeds."""
    covers = problem.covers
    stops = _stop_nodes(problem)
    assigned, hit = _groups_of(covers, paths)
    left = hittable - hit
    if grouping == "global":
        groups = global_groups(problem, left, stops_only=stops is not None)
    elif grouping == "greedy":
        groups = greedy_groups(covers, left, None if stops is None else np.nonzero(stops)[0].tolist())
    else:
        groups = singleton_groups(problem, left, stops)
    for k, grp in groups:
        assigned.setdefault(k, []).extend(grp)
    nodes = np.array(sorted(assigned), dtype=np.int64)
    weight = np.array([len(assigned[k]) for k in nodes.tolist()], dtype=np.int64)
    return weighted_flow(problem, nodes, weight), bool(groups)


def _groups_of(covers: Any, paths: list[list[int]]) -> tuple[dict[int, list[int]], set[int]]:
    """Each spray of ``paths`` (heads in order) with the weeds it is first to hit (sprays that hit nothing new left
    out), and every weed hit."""
    assigned: dict[int, list[int]] = {}
    hit: set[int] = set()
    for path in paths:
        for k in path:
            grp = [j for j in covers[k].tolist() if j not in hit]
            hit.update(grp)
            if grp:
                assigned[k] = grp
    return assigned, hit


def _pruned(problem: CoverProblem, paths: list[list[int]]) -> list[list[int]]:
    """``paths`` less every spray that hits no weed the sprays before it (heads in order) did not: same hits, fewer
    sprays, still feasible (the motion through a dropped crossing is itself a transfer of the exact duration)."""
    hit: set[int] = set()
    out = []
    for path in paths:
        keep = []
        for k in path:
            new = set(problem.covers[k].tolist()) - hit
            if new:
                hit |= new
                keep.append(k)
        out.append(keep)
    return out


def _level_round(problem: CoverProblem, paths: list[list[int]], hittable: set[int]) -> list[list[int]]:
    """Fly-through: keep the groups of ``paths`` (and every weed left, alone), offer each group's point at every
    crossing speed it has a candidate at (weight: the group's weeds that level still covers) and route the heads one
    after the other, each by the weighted flow over the groups the heads before it left (so no group is counted
    twice; a joint flow would take one group at two levels by two heads), then prune sprays that hit nothing new."""
    covers = problem.covers
    assigned, hit = _groups_of(covers, paths)
    for k, grp in singleton_groups(problem, hittable - hit, _stop_nodes(problem)):
        assigned.setdefault(k, []).extend(grp)
    xy = np.round(problem.node_xy(), 12)
    at: dict[tuple[float, float], list[int]] = {}
    for k, (x, y) in enumerate(xy.tolist()):
        at.setdefault((x, y), []).append(k)
    weight: dict[int, int] = {}
    group_of: dict[int, int] = {}
    for k, grp in assigned.items():
        g = set(grp)
        for alt in at[(float(xy[k, 0]), float(xy[k, 1]))]:
            w = len(g.intersection(covers[alt].tolist()))
            if w and w > weight.get(alt, 0):
                weight[alt], group_of[alt] = w, k
    out: list[list[int]] = []
    taken: set[int] = set()
    for hh in range(problem.graph.n_heads):
        nodes = np.array(sorted(a for a in weight if group_of[a] not in taken), dtype=np.int64)
        path = weighted_flow(problem, nodes, np.array([weight[k] for k in nodes.tolist()], dtype=np.int64),
                             heads=[hh])[0]
        taken.update(group_of[k] for k in path)
        out.append(path)
    return _pruned(problem, out)


def solve_cover_lanes(problem: CoverProblem, max_rounds: int = 4, bound: str = "auto") -> CoverSolution:
    h = problem.graph.n_heads
    hittable = {int(j) for c in problem.covers for j in c.tolist()}

    def key(paths: list[list[int]]) -> tuple[int, int]:
        hits, sprays, _ = problem.value(paths)
        return hits, -sprays

    # three starts: the greedy disc cover of every candidate point + weighted flow (the guarantee's reference),
    # the greedy cover of the reachable points, and every weed alone (the targets plan's flow); the best start is
    # then improved by alternating the "single" and "greedy" regroupings until a round fails to improve it
    starts = [_regroup(problem, [[] for _ in range(h)], g, hittable)[0] for g in ("global", "greedy", "single")]
    keys = [key(p) for p in starts]
    history = [k[0] for k in keys]
    best_i = max(range(len(starts)), key=lambda i: (keys[i], -i))  # ties: the earlier start
    paths, cur = starts[best_i], keys[best_i]
    rounds, stale = len(starts), 0
    while rounds < len(starts) + max_rounds and stale < 1:
        new, any_left = _regroup(problem, paths, ("single", "greedy")[(rounds - len(starts)) % 2], hittable)
        rounds += 1
        k = key(new)
        history.append(k[0])
        if k > cur:  # never accept a worse plan: monotone by construction and by this test
            paths, cur, stale = new, k, 0
        else:
            stale += 1
        if not any_left:
            break
    if problem.speeds is not None:  # fly-through: the stops' plan above, then speeds where they pay (accepted only
        for _ in range(max_rounds):  # when better, so never worse than the stops' plan)
            new = _level_round(problem, paths, hittable)
            rounds += 1
            k = key(new)
            history.append(k[0])
            if k <= cur:
                break
            paths, cur = new, k
    limit = {"auto": LP_BOUND_MAX_VARS, "lp": 2**62, "hittable": -1}[bound]
    best, how = hits_bound(problem, limit)
    hits = cur[0]
    return CoverSolution(paths, {"rounds": rounds, "hits_per_round": history, "bound_hits": best,
                                 "bound_method": how, "hits_gap_pct": 100.0 * (best - hits) / best if best else 0.0})


# --------------------------------------------------------------------------- registry
class _CoverSolver:
    def __init__(self, info: SolverInfo, fn: Any) -> None:
        self.info = info
        self._fn = fn

    def solve(self, problem: CoverProblem, options: Mapping[str, Any] | None = None) -> CoverSolution:
        """``problem`` solved (its hittable weeds within ``info.max_weeds`` and ``options``' keys among
        ``info.options``: the planner checks both); an option's value is checked here."""
        options = dict(options or {})
        if "bound" in options and options["bound"] not in BOUND_OPTIONS:
            raise InvalidInputError("solver_options.bound",
                                    f"must be one of {', '.join(BOUND_OPTIONS)}, got {options['bound']!r}")
        return self._fn(problem, **options)  # type: ignore[no-any-return]


register(_CoverSolver(SolverInfo(  # type: ignore[arg-type]  # the registry's Solver protocol is the route solvers'
    "cover-milp", True, True, True, None, "MILP (branch and bound), three phases",
    "coverage MILP: spray-point selection + network-flow routing + coverage rows, HiGHS via scipy", objective="hits",
    crossing=True),
    solve_cover_milp))
register(_CoverSolver(SolverInfo(  # type: ignore[arg-type]  # the registry's Solver protocol is the route solvers'
    "cover-dp", True, True, True, 10, "O(H·m²·2ⁿ + H·4ⁿ) for m candidate points, n hittable weeds",
    "exact DP per head over (last spray point, weeds hit), then a subset-union over heads", objective="hits",
    crossing=True),
    solve_cover_dp))
register(_CoverSolver(SolverInfo(  # type: ignore[arg-type]  # the registry's Solver protocol is the route solvers'
    "cover-lanes", False, True, True, None, "a few min-cost flows on O(m·w) arcs",
    "greedy disc cover + weighted min-cost flow, improved by regrouping unhit weeds (≥ its first round)",
    objective="hits", options=("bound",), crossing=True), solve_cover_lanes))
