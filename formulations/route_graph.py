"""The route DAG shared by every route solver (DESIGN §1).

Every feasible route visits weeds in the order they pass the heads, so sorting the candidate weeds
by ``x`` (ties by instance index) turns the paper's uni-directional node graph into a DAG whose arcs
go forward only. Heads that share ``v_max, a_max, s`` see the same pairwise feasibility, because the
time between two weeds passing a head, ``(x_k - x_j)/γ``, does not depend on the head's offset; only
the *start* arcs (first move from the head's rest position) differ per head.

Pairs more than ``gap = τ(W) + s`` seconds apart are always feasible ("far" pairs); only pairs in a
sliding window of ``gap`` seconds need a check ("near" pairs). At a fixed weed density the window holds
a bounded number of weeds, which is what lets ``dag-dp`` run in near-linear time without ever building
an ``n × n`` matrix.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from bonnbot_opt import kinematics
from bonnbot_opt.formulations.crossing_graph import GAP_MARGIN_S, CrossingGraph
from bonnbot_opt.model import Instance


@dataclass(frozen=True, eq=False)
class RoutingGraph:
    """Candidate weeds of one or more heads, as a time-ordered DAG.

    Node ``k`` is the instance's weed ``weeds[k]``; nodes are sorted by ``x``. Arrays:

    * ``x, y`` (m) and ``t0 = x / γ`` (s, passing time at the first axis; pairwise gaps use it);
    * ``heads`` (instance head indices, length H), ``head_y`` (m);
    * ``start_ok[h, k]``: head ``h`` can reach node ``k`` as its first target;
      ``start_cost[h, k] = (y_k - head_y_h)²`` (m²);
    * ``far[k]``: nodes ``0 .. far[k]-1`` are at least ``gap`` seconds before node ``k``, so every arc
      from them to ``k`` is feasible; nodes ``far[k] .. k-1`` are near and need :meth:`pair_ok`.

    ``crossing`` (fly-through, DESIGN §15): the level-expanded states and arcs when the instance has
    ``pass_speed > 0`` (then ``start_ok`` says "at some level", and the rest-to-rest arrays are the level-0 part),
    ``None`` otherwise. A solver that cannot plan crossing speeds refuses a graph that has one.

    ``node_speed`` (m/s per node, cover-aware fly-through, DESIGN §13/§15): each node is crossed at its own fixed
    velocity (a candidate spray point carries its level), so the graph stays a plain DAG of nodes: ``start_ok`` is the
    first crossing at that velocity, :meth:`pair_ok` the exact-duration transfer between the two nodes' states and
    ``gap`` the crossing gap (every pair of admissible crossings that far apart is feasible); ``crossing`` is ``None``.
    ``None`` (the default): every node is a weed crossed at any level of the instance, or stopped at.
    """

    instance: Instance
    weeds: np.ndarray
    x: np.ndarray
    y: np.ndarray
    t0: np.ndarray
    heads: np.ndarray
    head_y: np.ndarray
    start_ok: np.ndarray
    start_cost: np.ndarray
    far: np.ndarray
    gap: float
    crossing: CrossingGraph | None = None
    node_speed: np.ndarray | None = None

    @property
    def n(self) -> int:
        """Number of nodes (candidate weeds)."""
        return len(self.weeds)

    @property
    def n_heads(self) -> int:
        return len(self.heads)

    @classmethod
    def build(
        cls, instance: Instance, heads: Sequence[int] | None = None, weeds: Sequence[int] | np.ndarray | None = None,
        *, feasible: np.ndarray | None = None, node_speed: np.ndarray | None = None,
    ) -> RoutingGraph:
        """The DAG of ``weeds`` (instance indices; default all) for ``heads`` (default all).

        Weeds that none of ``heads`` can reach are left out (they could never be sprayed). ``feasible``: the
        instance's :func:`~bonnbot_opt.kinematics.start_feasibility` (H, n), when the caller has it already.
        ``node_speed``: one fixed crossing velocity (m/s) per instance weed (see the class docstring).
        """
        if node_speed is not None:
            node_speed = np.asarray(node_speed, dtype=float)
            feasible = kinematics.fixed_speed_start(instance, node_speed)
        elif feasible is None:
            feasible = kinematics.start_feasibility(instance)
        head_idx = np.arange(len(instance.heads)) if heads is None else np.asarray(heads, dtype=int)
        cand = np.arange(len(instance.weeds)) if weeds is None else np.asarray(weeds, dtype=int)
        reach = feasible if heads is None and weeds is None else feasible[np.ix_(head_idx, cand)]
        keep = reach.any(axis=0)
        cand, reach = cand[keep], reach[:, keep]
        order = np.lexsort((cand, instance.weed_x[cand]))
        cand, reach = cand[order], reach[:, order]
        x = instance.weed_x[cand]
        y = instance.weed_y[cand]
        t0 = x / instance.robot_speed
        head_y = instance.head_y[head_idx]
        gap = kinematics.all_pairs_gap(instance.axis, instance.spray_time)
        if node_speed is not None:  # far pairs of admissible crossings (DESIGN §15), by a clear margin
            gap = kinematics.crossing_gap(instance) + GAP_MARGIN_S
        # far[k] = number of nodes j with t0[k] - t0[j] >= gap (a prefix, since t0 is sorted)
        far = np.searchsorted(t0, t0 - gap, side="right")
        # guard the boundary against rounding in t0 - gap: every j < far[k] must satisfy the test exactly
        while True:
            bad = (far > 0) & (t0 - t0[np.maximum(far - 1, 0)] < gap)
            if not bad.any():
                break
            far = np.where(bad, far - 1, far)
        far = np.minimum(far, np.arange(len(cand)))
        graph = cls(
            instance=instance,
            weeds=cand,
            x=x,
            y=y,
            t0=t0,
            heads=head_idx,
            head_y=head_y,
            start_ok=reach,
            start_cost=(y[None, :] - head_y[:, None]) ** 2,
            far=far.astype(np.int64),
            gap=gap,
            node_speed=None if node_speed is None else node_speed[cand],
        )
        if instance.pass_speed > 0 and node_speed is None:  # fly-through (DESIGN §15)
            object.__setattr__(graph, "crossing", CrossingGraph.build(graph))
        return graph

    def pair_ok(self, j: np.ndarray | int, k: np.ndarray | int) -> np.ndarray:
        """Is the arc node ``j`` → node ``k`` feasible (``j`` sprayed, then ``k``)? Requires ``j < k``."""
        inst = self.instance
        if self.node_speed is not None:  # each node at its own velocity: the exact-duration transfer (DESIGN §15)
            v = self.node_speed
            return kinematics.crossing_transfer_feasible(self.y[j], v[j], self.y[k], v[k], self.t0[k] - self.t0[j],
                                                         inst.axis, inst.spray_time)
        return kinematics.pair_feasible(self.y[k] - self.y[j], self.t0[k] - self.t0[j], inst.axis, inst.spray_time)

    def arcs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All feasible arcs ``j → k`` (``j < k``) as ``(tails, heads, costs)``, costs ``(y_k - y_j)²`` (m²).

        Far arcs are enumerated without a check, near arcs are filtered by :meth:`pair_ok`. The number of
        arcs grows with the square of the number of weeds: use it for the MILP and flow formulations.
        """
        n = self.n
        k_idx = np.arange(n)
        far_counts = self.far
        far_heads = np.repeat(k_idx, far_counts)
        far_tails = np.arange(far_counts.sum()) - np.repeat(np.cumsum(far_counts) - far_counts, far_counts)
        near_counts = k_idx - self.far
        near_heads = np.repeat(k_idx, near_counts)
        near_tails = np.repeat(self.far, near_counts) + (
            np.arange(near_counts.sum()) - np.repeat(np.cumsum(near_counts) - near_counts, near_counts)
        )
        ok = self.pair_ok(near_tails, near_heads) if near_tails.size else np.zeros(0, bool)
        tails = np.concatenate((far_tails, near_tails[ok])).astype(np.int64)
        heads = np.concatenate((far_heads, near_heads[ok])).astype(np.int64)
        costs = (self.y[heads] - self.y[tails]) ** 2
        return tails, heads, costs

    def pair_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """Dense ``(F, C)``, ``n × n``: ``F[j, k]`` is the arc ``j → k`` feasible, for every ordered pair
        ``j ≠ k`` in either time order (so a solver using them does not rely on the sort), and
        ``C[j, k] = (y_k - y_j)²``. Only for the small-``n`` reference solvers."""
        inst = self.instance
        dy = self.y[None, :] - self.y[:, None]
        dt = self.t0[None, :] - self.t0[:, None]
        if self.node_speed is not None:
            v = self.node_speed
            feas = kinematics.crossing_transfer_feasible(self.y[:, None], v[:, None], self.y[None, :], v[None, :], dt,
                                                         inst.axis, inst.spray_time)
        else:
            feas = kinematics.pair_feasible(dy, dt, inst.axis, inst.spray_time)
        np.fill_diagonal(feas, False)
        return feas, dy * dy

    def path_value(self, head: int, path: Sequence[int]) -> tuple[int, float]:
        """``(count, cost)`` of visiting nodes ``path`` with head position ``head`` (index into ``heads``)."""
        if not path:
            return 0, 0.0
        ys = np.concatenate(([self.head_y[head]], self.y[np.asarray(path)]))
        d = np.diff(ys)
        return len(path), float(np.dot(d, d))
