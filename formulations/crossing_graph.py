"""The level-expanded route DAG of fly-through planning (DESIGN §15).

With ``pass_speed > 0`` a head crosses weed ``k`` at a velocity from ``V = {l·pass_speed/m : l = -m..m}``, so a
node of the route DAG becomes ``2m + 1`` states ``(k, l)``. A state is *admissible* when crossing there keeps the
window and the braking distance inside the stroke (:func:`bonnbot_opt.kinematics.crossing_reach`) and, with crops,
the swept segment clear of them (:func:`~bonnbot_opt.formulations.crop_safety.crossing_safe`, DESIGN §16); an arc
``(j, lj) → (k, lk)`` exists when a transfer of exactly the time between the windows exists
(:func:`bonnbot_opt.kinematics.crossing_transfer_feasible`). The movement cost of an arc is ``(y_k - y_j)²`` whatever
the levels: the objective is unchanged.

Pairs of weeds at least ``gap = τ(W) + s + 2·pass_speed/a_max`` (+1 µs) apart are feasible at every pair of
admissible levels (stop, move at rest, wait, accelerate; DESIGN §15): like the rest-to-rest DAG, only a sliding
window of near pairs needs the test, and those arcs are computed here once, vectorised; near pairs that a lateral
rule proves feasible at every level pair (:func:`sure_pairs`) or at none (:func:`never_pairs`) skip it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from bonnbot_opt import kinematics
from bonnbot_opt.formulations.crop_safety import crossing_safe

if TYPE_CHECKING:
    from bonnbot_opt.formulations.route_graph import RoutingGraph
    from bonnbot_opt.model import Instance

#: Margin (s) added to the all-pairs gap, so that a far pair is feasible by a clear margin, not by rounding.
GAP_MARGIN_S = 1e-6
#: Margin (m) by which a never pair (:func:`never_pairs`) is out of reach, far above the rounding of the bound.
NEVER_MARGIN_M = 1e-9


def level_preference(m: int) -> list[int]:
    """The order levels are preferred in when a route's speeds are chosen among tied ones, as offsets from the
    stop: ``0, -1, 1, -2, 2, …`` (index ``m + offset`` into the speeds): a stop, then the slowest crossings."""
    out = [0]
    for k in range(1, m + 1):
        out += [-k, k]
    return out


def sure_pairs(dy: np.ndarray, dt: np.ndarray, instance: Instance) -> np.ndarray:
    """Boolean: is every admissible level pair of a weed pair ``dy`` (m) apart laterally whose windows open ``dt``
    (s) apart feasible, by the lateral rule ``dt - s >= 2·V/a + τ(|dy| + V·s + V²/a) + GAP_MARGIN_S``
    (``V = pass_speed``)? Brake from the first window's end to rest (``|v0|/a``, ``v0²/(2a)`` on), move at rest,
    wait, accelerate to the second crossing (``|v1|/a``, ``v1²/(2a)`` before its window's start): the rest-to-rest
    move is at most ``|dy| + (|v0| + |v1|)·s/2 + (v0² + v1²)/(2a) <= |dy| + V·s + V²/a``, and ``τ`` is increasing;
    admissibility keeps both braking ends inside the stroke (DESIGN §15's far-pair argument with the pair's own
    ``|dy|`` for ``W``). A sufficient rule, so a sure pair's arcs equal the tested ones; ``False`` everywhere
    without ``a_max``."""
    a = instance.axis.a_max
    if a is None:
        return np.zeros(np.shape(dy), bool)
    v, s = instance.pass_speed, instance.spray_time
    need = 2 * v / a + np.asarray(kinematics.move_time(np.abs(dy) + v * s + v * v / a, instance.axis.v_max, a))
    out: np.ndarray = dt - s >= need + GAP_MARGIN_S
    return out


def never_pairs(dy: np.ndarray, dt: np.ndarray, instance: Instance) -> np.ndarray:
    """Boolean: is no level pair of a weed pair ``dy`` (m) apart laterally whose windows open ``dt`` (s) apart
    feasible, by the lateral rule ``|dy| - V·s > d_hi(dt - s + FEAS_TOL; V, V) + 1 nm`` (``V = pass_speed``,
    ``d_hi`` the farthest displacement in a duration between two velocities, :func:`kinematics._peak_distance`)?
    A transfer covers ``D = dy - (v0 + v1)·s/2``, so ``|D| >= |dy| - V·s``, and a transfer of a duration within the
    test's tolerance of ``dt - s`` exists only if ``|D| <= d_hi(dt - s + FEAS_TOL; |v0|, |v1|)`` (``d_lo`` mirrored);
    ``d_hi`` grows with the duration and with both end velocities (its derivatives ``(peak - v0)/a`` and
    ``(v_max - v0)/a`` are ``>= 0``), so ``d_hi(·; V, V)`` bounds every level pair, and the rest-to-rest rule of two
    stops (``τ(|dy|) + s <= dt + FEAS_TOL``) needs ``|dy| <= d_hi(·; 0, 0)``. A necessary condition, so a never
    pair has no arc, as the level-by-level test finds; ``False`` everywhere without ``a_max``."""
    a = instance.axis.a_max
    if a is None:
        return np.zeros(np.shape(dy), bool)
    v, s = instance.pass_speed, instance.spray_time
    t = np.asarray(dt, float) - s + kinematics.FEAS_TOL
    vv = np.full(t.shape, v)
    reach = kinematics._peak_distance(np.maximum(t, 0.0), vv, vv, instance.axis.v_max, a)
    out: np.ndarray = (t < 0) | (np.abs(dy) - v * s > reach + NEVER_MARGIN_M)
    return out


@dataclass(frozen=True, eq=False)
class CrossingGraph:
    """Crossing states of the nodes of a :class:`RoutingGraph` (same node order).

    * ``speeds`` (m/s, ``L = 2m + 1`` ascending, ``speeds[zero] = 0``);
    * ``admissible[k, l]``: node ``k`` may be crossed at ``speeds[l]``;
    * ``start_ok[h, k, l]``: head ``h`` (index into the graph's heads) reaches ``(k, l)`` as its first target;
    * ``far[k]``: nodes ``0 .. far[k]-1`` are at least ``gap`` s before ``k``: every arc between admissible states
      is feasible; ``near_*``: the feasible arcs from nodes ``far[k] .. k-1``, sorted by head node, ``near_ptr[k]``
      the first of node ``k``'s.
    """

    graph: RoutingGraph
    speeds: np.ndarray
    zero: int
    admissible: np.ndarray
    start_ok: np.ndarray
    far: np.ndarray
    gap: float
    near_tail: np.ndarray
    near_tail_level: np.ndarray
    near_head: np.ndarray
    near_head_level: np.ndarray
    near_ptr: np.ndarray

    @property
    def n_levels(self) -> int:
        return len(self.speeds)

    @classmethod
    def build(cls, graph: RoutingGraph) -> CrossingGraph:
        inst = graph.instance
        speeds = inst.crossing_speeds
        # a level is admissible inside the stroke and, with crops, when its swept segment keeps clear (DESIGN §16)
        adm = (kinematics.crossing_reach(inst) & crossing_safe(inst))[graph.weeds]
        start = kinematics.crossing_start_levels(inst)[np.ix_(graph.heads, graph.weeds)] & adm[None, :, :]
        gap = kinematics.crossing_gap(inst) + GAP_MARGIN_S
        t0 = graph.t0
        n = graph.n
        far = np.minimum(np.searchsorted(t0, t0 - gap, side="right"), np.arange(n))
        while True:  # every j < far[k] at least gap before k, exactly (as in RoutingGraph.build)
            bad = (far > 0) & (t0 - t0[np.maximum(far - 1, 0)] < gap)
            if not bad.any():
                break
            far = np.where(bad, far - 1, far)
        k_idx = np.arange(n)
        counts = k_idx - far
        heads = np.repeat(k_idx, counts)
        tails = np.repeat(far, counts) + (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts))
        # a pair the lateral rules call never feasible has no arc; expand the others over the level pairs (lj, lk);
        # a pair they call sure needs no test
        dy, dt = graph.y[heads] - graph.y[tails], t0[heads] - t0[tails]
        maybe = ~never_pairs(dy, dt, inst)
        heads, tails, dy, dt = heads[maybe], tails[maybe], dy[maybe], dt[maybe]
        sure = sure_pairs(dy, dt, inst)
        # the admissible level pairs of each pair, pair by pair, then (lj, lk) in row-major order
        P, LJ, LK = np.nonzero(adm[tails][:, :, None] & adm[heads][:, None, :])
        T, K, S = tails[P], heads[P], sure[P]
        test = ~S
        ok = S.copy()
        if test.any():
            Tt, Kt = T[test], K[test]
            ok[test] = kinematics.crossing_transfer_feasible(graph.y[Tt], speeds[LJ[test]], graph.y[Kt],
                                                             speeds[LK[test]], t0[Kt] - t0[Tt], inst.axis,
                                                             inst.spray_time)
        T, K, LJ, LK = T[ok], K[ok], LJ[ok], LK[ok]
        order = np.lexsort((LK, K))
        T, K, LJ, LK = T[order], K[order], LJ[order], LK[order]
        ptr = np.searchsorted(K, np.arange(n + 1), side="left")
        return cls(graph, speeds, int(np.argmin(np.abs(speeds))), adm, start, far.astype(np.int64), gap,
                   T.astype(np.int64), LJ.astype(np.int64), K.astype(np.int64), LK.astype(np.int64),
                   ptr.astype(np.int64))

    def pair_ok(self, j: int, lj: int, k: int, lk: int) -> bool:
        """Is the arc ``(j, lj) → (k, lk)`` feasible (node ``j`` crossed first)? Far pairs without a test."""
        if not (self.admissible[j, lj] and self.admissible[k, lk]):
            return False
        if j < self.far[k]:
            return True
        g = self.graph
        inst = g.instance
        return bool(kinematics.crossing_transfer_feasible(g.y[j], self.speeds[lj], g.y[k], self.speeds[lk],
                                                          g.t0[k] - g.t0[j], inst.axis, inst.spray_time))

    def arcs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Every feasible arc ``(tail, tail level) → (head, head level)`` with its cost ``(y_k - y_j)²`` (m²): the
        near ones and every admissible level pair of every far pair (``O(n² L²)``: for the MILP)."""
        n, L = self.graph.n, self.n_levels
        k_idx = np.arange(n)
        counts = self.far
        fh = np.repeat(k_idx, counts)
        ft = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        lj, lk = np.divmod(np.arange(L * L), L)
        T = np.repeat(ft, L * L)
        K = np.repeat(fh, L * L)
        LJ = np.tile(lj, len(ft))
        LK = np.tile(lk, len(ft))
        keep = self.admissible[T, LJ] & self.admissible[K, LK]
        tails = np.concatenate((T[keep], self.near_tail))
        tl = np.concatenate((LJ[keep], self.near_tail_level))
        heads = np.concatenate((K[keep], self.near_head))
        hl = np.concatenate((LK[keep], self.near_head_level))
        y = self.graph.y
        return tails, tl, heads, hl, (y[heads] - y[tails]) ** 2

    def successor_masks(self) -> np.ndarray:
        """Dense ``(n, L, n)`` integers: bit ``lk`` of ``[j, lj, k]`` is set when ``(j, lj) → (k, lk)`` is feasible, for
        every ordered pair ``j ≠ k`` in either time order, each tested directly (no far shortcut): for brute force."""
        g, inst = self.graph, self.graph.instance
        n, L = g.n, self.n_levels
        v = self.speeds
        J, LJ, K, LK = np.meshgrid(np.arange(n), np.arange(L), np.arange(n), np.arange(L), indexing="ij")
        ok = kinematics.crossing_transfer_feasible(g.y[J], v[LJ], g.y[K], v[LK], g.t0[K] - g.t0[J], inst.axis,
                                                   inst.spray_time)
        ok &= self.admissible[J, LJ] & self.admissible[K, LK] & (J != K)
        out: np.ndarray = (ok.astype(np.int64) << np.arange(L, dtype=np.int64)[None, None, None, :]).sum(axis=3)
        return out

    def route_levels(self, head: int, path: list[int]) -> list[int] | None:
        """Level indices for ``path`` (nodes in visiting order) of head ``head``: at each weed the first level of
        :func:`level_preference` (a stop, then the slowest crossings) that still completes the route; ``None``
        when no level assignment makes the route feasible."""
        if not path:
            return []
        L, m = self.n_levels, self.zero
        prefs = [m + o for o in level_preference(m) if 0 <= m + o < L]
        q = len(path)
        # bit masks over levels: step[p][lj] has bit lk when (path[p], lj) -> (path[p+1], lk) is feasible
        step: list[list[int]] = (self._step_array(path).astype(np.int64) << np.arange(L, dtype=np.int64)).sum(
            axis=2).tolist() if q > 1 else []
        # completable[p]: bit l when the route from (path[p], l) on is feasible
        completable = [0] * q
        completable[-1] = sum(1 << lvl for lvl in range(L) if self.admissible[path[-1], lvl])
        for p in range(q - 2, -1, -1):
            nxt, row = completable[p + 1], step[p]
            completable[p] = sum(1 << lj for lj in range(L) if row[lj] & nxt)
        first = self.start_ok[head, path[0]].tolist()
        out: list[int] = []
        for p in range(q):
            for lvl in prefs:
                if not completable[p] >> lvl & 1:
                    continue
                if p == 0 and not first[lvl]:
                    continue
                if p > 0 and not step[p - 1][out[-1]] >> lvl & 1:
                    continue
                out.append(lvl)
                break
            else:
                return None
        return out

    def step_masks(self, path: list[int]) -> list[list[list[bool]]]:
        """``[p][lj][lk]``: is ``(path[p], lj) → (path[p+1], lk)`` feasible? Read off the graph's arcs (the ones
        :meth:`pair_ok` tests): a far pair at every admissible level pair, a near pair at its near arcs' levels."""
        if len(path) < 2:
            return []
        masks: list[list[list[bool]]] = self._step_array(path).tolist()
        return masks

    def _step_array(self, path: list[int]) -> np.ndarray:
        """:meth:`step_masks` as a boolean array ``(len(path) - 1, L, L)`` (``path`` of two nodes at least)."""
        L = self.n_levels
        a = np.asarray(path[:-1], dtype=np.int64)
        b = np.asarray(path[1:], dtype=np.int64)
        out = np.zeros((len(a), L, L), bool)
        far = a < self.far[b]
        out[far] = self.admissible[a[far]][:, :, None] & self.admissible[b[far]][:, None, :]
        ptr, tail = self.near_ptr, self.near_tail
        for p in np.flatnonzero(~far).tolist():
            lo, hi = int(ptr[b[p]]), int(ptr[b[p] + 1])
            sel = np.flatnonzero(tail[lo:hi] == a[p]) + lo
            out[p, self.near_tail_level[sel], self.near_head_level[sel]] = True
        return out
