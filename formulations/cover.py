"""The coverage problem as data (DESIGN "Cover-aware planning"): candidate spray points, what each hits,
their route DAG, and the coverage MILP.

A spray at ground point ``p`` (robot frame, m) hits every weed ``w`` with ``|p - w| ≤ r``, ``r = footprint/2``
(with :data:`COVER_TOL_M` of slack, evaluated as ``dx·dx + dy·dy ≤ (r + tol)²`` in float64, exactly as the
verifier does). Routes are sequences of spray points under DESIGN §1's feasibility rules. Objective,
lexicographic: most distinct weeds hit, then fewest sprays, then least ``Σ Δy²``.

**Candidate set.** Every weed, and the (one or two) points at distance ``r`` from both weeds of every pair at
most ``2r`` apart; candidates outside the stroke are dropped, coincident ones merged.

*Covering property*: if a set ``S`` of weeds can be hit by one spray (``F = ∩_{w∈S} D(w, r) ≠ ∅``), some
candidate lies in ``F``. ``F`` is a non-empty compact convex set bounded by arcs of the circles ``∂D(w, r)``.
If all weeds of ``S`` coincide, ``F = D(w, r)`` contains the weed ``w``, a candidate. Otherwise two discs of
equal radius with distinct centres never contain one another, so the boundary of ``F`` uses arcs of at least
two distinct circles; where an arc of ``∂D(a, r)`` meets an arc of ``∂D(b, r)`` lies a point of ``F`` at
distance exactly ``r`` from ``a`` and ``b`` (so ``|a − b| ≤ 2r``): a pair candidate. (``|a − b| = 2r``: the
circles touch at the midpoint, which is then ``F``.) Hence the candidate set hits every hittable subset and
restricting spray points to it loses nothing — up to the stroke: a subset hittable only from a point whose
candidates all lie outside the stroke is lost (optimal means optimal over this set). ``tests/core`` checks the
property on random sets.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.formulations.crop_safety import CLEAR_TOL_M, aimable, crop_safe_swept, offset_points
from bonnbot_opt.formulations.milp import RoutingMILP, StandardFormMILP
from bonnbot_opt.formulations.route_graph import RoutingGraph
from bonnbot_opt.formulations.zones import zone_clear
from bonnbot_opt.model import Crop, Instance, Weed

#: Slack (m) of the coverage test; the verifier repeats it.
COVER_TOL_M = 1e-9


def footprint_radius(instance: Instance) -> float:
    """``footprint / 2`` (m); the hit objective needs a footprint."""
    if instance.footprint is None:
        raise InvalidInputError("footprint", "is required for objective 'hits' (diameter of the sprayed disc, m)")
    return float(instance.footprint) / 2


def covered_by(points: np.ndarray, weed_xy: np.ndarray, radius: float) -> list[np.ndarray]:
    """For each point ``(x, y)`` (m) the sorted indices of the weeds within ``radius`` (+ tolerance) of it."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(weed_xy) == 0:
        return [np.zeros(0, dtype=np.int64) for _ in range(len(points))]
    tree = cKDTree(weed_xy)
    lim = (radius + COVER_TOL_M) ** 2
    out = []
    for p, near in zip(points, tree.query_ball_point(points, radius + 1e-6), strict=True):
        idx = np.asarray(sorted(near), dtype=np.int64)
        if idx.size:
            dx = p[0] - weed_xy[idx, 0]
            dy = p[1] - weed_xy[idx, 1]
            idx = idx[dx * dx + dy * dy <= lim]
        out.append(idx)
    return out


def covered_moving(points: np.ndarray, speeds: np.ndarray | None, weed_xy: np.ndarray, radius: float,
                   spray_time: float) -> list[np.ndarray]:
    """:func:`covered_by` for nozzles crossing ``points`` laterally at ``speeds`` (m/s, one per point; ``None``: all at
    rest): the weeds within ``radius`` of both window ends ``p ∓ (0, v·s/2)`` — of the whole swept segment, since
    the distance to a segment's points is convex (DESIGN §13/§15)."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if speeds is None or not np.any(speeds):
        return covered_by(points, weed_xy, radius)
    half = np.column_stack((np.zeros(len(points)), np.asarray(speeds, dtype=float) * spray_time / 2))
    lo = covered_by(points - half, weed_xy, radius)
    hi = covered_by(points + half, weed_xy, radius)
    return [np.intersect1d(a, b) for a, b in zip(lo, hi, strict=True)]


def candidate_points(instance: Instance, weeds: Sequence[int] | np.ndarray | None = None, *,
                     in_stroke: bool = True, speed: float = 0.0) -> np.ndarray:
    """The candidate spray points (m, shape (m, 2)) of ``weeds`` (instance indices, default all): every weed
    first, then each close pair's points at distance ``r`` from both; inside the stroke, duplicates merged.

    With crops (DESIGN §16) the crop-safe offset points follow (:func:`~bonnbot_opt.formulations.crop_safety.
    offset_points`) and every candidate not ``CLEAR_TOL_M / 2`` beyond ``footprint/2 + crop_clearance`` of every crop is
    dropped. ``in_stroke=False`` keeps the candidates outside the stroke.

    ``speed`` (m/s, cover-aware fly-through, DESIGN §13): the candidates of a crossing at that lateral velocity. A
    crossing from ``c`` covers ``w`` iff ``c ∈ D(w − δ, r) ∩ D(w + δ, r)``, ``δ = (0, v·s/2)``: the pair points (and
    the crop offset points) are then those of the circles about the *shifted centres* ``w ± δ`` (which includes each
    weed's own lens corners ``w ± (sqrt(r² − δ²), 0)``); the weeds themselves (the lenses' centres) still come
    first. ``speed = 0`` is the rest-to-rest set, computed by the same code. With crops a crossing candidate must keep
    its swept segment ``c ∓ δ`` clear (:func:`~bonnbot_opt.formulations.crop_safety.crop_safe_swept`): the region
    a crop forbids is then a stadium (circles of ``R`` about ``c ∓ δ`` joined by the sides ``x = c_x ± R``), and the
    offset points gain the round ends' circles (about ``c ∓ δ``). Where a straight side meets a circle gives no
    candidate: no grid search found a set that needs one (``tests/core/test_cover_fly.py``; not proven)."""
    r = footprint_radius(instance)
    idx = np.arange(len(instance.weeds)) if weeds is None else np.asarray(weeds, dtype=np.int64)
    xy = np.column_stack((instance.weed_x[idx], instance.weed_y[idx])) if idx.size else np.zeros((0, 2))
    pts = [xy]
    half = abs(speed) * instance.spray_time / 2
    centres = xy if half == 0 else np.concatenate((xy - [0.0, half], xy + [0.0, half]))
    if len(centres) >= 2:
        pairs = cKDTree(centres).query_pairs(2 * r + COVER_TOL_M, output_type="ndarray")
        if len(pairs):
            a, b = centres[pairs[:, 0]], centres[pairs[:, 1]]
            d = b - a
            dist = np.hypot(d[:, 0], d[:, 1])
            ok = dist > 0  # coincident weeds: the weed itself is the candidate
            a, d, dist = a[ok], d[ok], dist[ok]
            mid = a + d / 2
            h = np.sqrt(np.maximum(r * r - (dist / 2) ** 2, 0.0))
            perp = np.column_stack((-d[:, 1], d[:, 0])) / dist[:, None]
            pts += [mid + h[:, None] * perp, mid - h[:, None] * perp]
    allp = np.concatenate(pts) if pts else np.zeros((0, 2))
    lo, hi = instance.axis.stroke_lo, instance.axis.stroke_hi
    if instance.crops:  # crop keep-out (DESIGN §16): offset points, then only allowed points
        allp = np.concatenate((allp, offset_points(instance, idx, None if half == 0 else centres)))
        if half:  # crossing at speed: the swept segment's exclusion region, a stadium about each crop (DESIGN §16)
            cxy = instance.crop_xy
            ends = np.unique(np.concatenate((cxy - [0.0, half], cxy + [0.0, half])), axis=0)
            shifted = tuple(Crop(k, float(x), float(y)) for k, (x, y) in enumerate(ends.tolist()))
            allp = np.concatenate((allp, offset_points(instance.with_crops(shifted), idx, centres)))  # round ends
        allp = allp[crop_safe_swept(allp, half, instance.crop_xy, instance.crop_exclusion + CLEAR_TOL_M / 2)]
    if in_stroke:
        allp = allp[(allp[:, 1] >= lo) & (allp[:, 1] <= hi)]
    # merge coincident points, keeping the first (weeds come first)
    _, first = np.unique(np.round(allp, 12), axis=0, return_index=True)
    return allp[np.sort(first)]


def candidate_states(instance: Instance, weeds: Sequence[int] | np.ndarray | None = None, *,
                     in_stroke: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """The level-expanded candidates (cover-aware fly-through, DESIGN §13): ``(points, speeds)``, the
    :func:`candidate_points` of every crossing speed of the instance in ascending order of speed, each point with its
    speed (m/s). ``speeds`` is ``None`` when ``pass_speed = 0`` (the rest-to-rest set, unchanged)."""
    if instance.pass_speed == 0:
        return candidate_points(instance, weeds, in_stroke=in_stroke), None
    pts, spd = [], []
    for v in instance.crossing_speeds.tolist():
        p = candidate_points(instance, weeds, in_stroke=in_stroke, speed=v)
        pts.append(p)
        spd.append(np.full(len(p), v))
    return np.concatenate(pts), np.concatenate(spd)


def safely_hittable(instance: Instance) -> np.ndarray:
    """Boolean mask per weed: some allowed candidate (the stroke ignored) hits it — the ``hits`` objective's test of
    ``unsafe`` (DESIGN §16). By the covering claim with exclusions (DESIGN §13) every weed that a point
    ``CLEAR_TOL_M`` clear of the crops can hit is among them; without a footprint it is :func:`aimable`."""
    if instance.footprint is None or not instance.crops:
        return aimable(instance) if instance.footprint is None else np.ones(len(instance.weeds), dtype=bool)
    wxy = np.column_stack((instance.weed_x, instance.weed_y)).reshape(-1, 2)
    out = np.zeros(len(wxy), dtype=bool)
    for c in covered_by(candidate_points(instance, in_stroke=False), wxy, footprint_radius(instance)):
        out[c] = True
    return out


@dataclass(frozen=True, eq=False)
class CoverProblem:
    """Candidate spray points of one or more heads as a route DAG, with what each hits.

    ``graph`` is the :class:`RoutingGraph` of a derived instance whose "weeds" are the candidate points (so
    every route solver's rules apply unchanged); node ``k`` is point ``points[graph.weeds[k]]``.
    ``covers[k]``: instance weed indices hit by node ``k``; ``cover_matrix``: the same as a sparse 0/1 matrix
    (nodes × instance weeds).

    ``speeds`` (m/s per point, ``pass_speed > 0``; DESIGN §13/§15): the point is a *state* ``(point, level)``,
    crossed at that velocity; its covers are the lens covers (:func:`covered_moving`) and the graph is the fixed-speed
    DAG (``RoutingGraph.node_speed``). A point may appear at several levels, as separate nodes. ``None``: at rest.
    """

    instance: Instance
    radius: float
    points: np.ndarray
    graph: RoutingGraph
    covers: list[np.ndarray]
    cover_matrix: sp.csr_matrix
    speeds: np.ndarray | None = None

    @property
    def n(self) -> int:
        """Number of nodes (candidate points reachable by the heads)."""
        return self.graph.n

    def node_xy(self) -> np.ndarray:
        xy: np.ndarray = self.points[self.graph.weeds]
        return xy

    def node_speed(self) -> np.ndarray | None:
        """The crossing velocity (m/s) of every node, ``None`` at rest (``pass_speed = 0``)."""
        return None if self.speeds is None else self.speeds[self.graph.weeds]

    @classmethod
    def build(cls, instance: Instance, heads: Sequence[int] | None = None, points: np.ndarray | None = None,
              speeds: np.ndarray | None = None) -> CoverProblem:
        """The problem over ``points`` (default :func:`candidate_states` of every weed) for ``heads``
        (instance indices, default all). Points no head can reach (or outside the stroke, or, crossed at their
        ``speeds``, not admissible), near a crop or whose disc touches a no-spray zone (DESIGN §16) are left out.
        ``speeds``: with given ``points`` and ``pass_speed > 0``, each point's crossing velocity (m/s; required)."""
        r = footprint_radius(instance)
        if points is None:
            pts, spd = candidate_states(instance)
        else:
            pts = np.asarray(points, dtype=float).reshape(-1, 2)
            spd = None if speeds is None else np.asarray(speeds, dtype=float).reshape(-1)
            if (spd is None) != (instance.pass_speed == 0) or (spd is not None and len(spd) != len(pts)):
                raise ValueError("CoverProblem.build: given points need one speed each exactly when pass_speed > 0")
        keep = np.ones(len(pts), dtype=bool)
        if instance.crops and points is not None:  # given points too: never a spray point near a crop (DESIGN §16)
            keep &= crop_safe_swept(pts, 0.0 if spd is None else np.abs(spd) * instance.spray_time / 2,
                                    instance.crop_xy, instance.crop_exclusion + CLEAR_TOL_M / 2)
        if instance.has_zones:  # no spray disc touches a no-spray zone or leaves the field (DESIGN §16)
            keep &= zone_clear(pts, instance)
        if not keep.all():
            pts = pts[keep]
            spd = None if spd is None else spd[keep]
        ws = tuple(Weed(k, float(x), float(y)) for k, (x, y) in enumerate(pts.tolist()))
        if spd is None:
            cand = Instance(instance.robot_speed, instance.axis, instance.spray_time, instance.heads, ws)
            graph = RoutingGraph.build(cand, heads=heads)
        else:  # fly-through (DESIGN §13/§15): each point a state crossed at its own level
            cand = Instance(instance.robot_speed, instance.axis, instance.spray_time, instance.heads, ws,
                            pass_speed=instance.pass_speed, pass_levels=instance.pass_levels)
            graph = RoutingGraph.build(cand, heads=heads, node_speed=spd)
        weed_xy = np.column_stack((instance.weed_x, instance.weed_y)) if instance.weeds else np.zeros((0, 2))
        covers = covered_moving(pts[graph.weeds], None if spd is None else spd[graph.weeds], weed_xy, r,
                                instance.spray_time)
        rows = np.repeat(np.arange(graph.n), [len(c) for c in covers])
        cols = np.concatenate(covers) if covers else np.zeros(0, dtype=np.int64)
        mat = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(graph.n, len(instance.weeds)))
        return cls(instance, r, pts, graph, covers, mat, spd)

    def value(self, paths: Sequence[Sequence[int]]) -> tuple[int, int, float]:
        """``(hits, sprays, cost)`` of node paths per head (head order of the graph)."""
        hit: set[int] = set()
        sprays, cost = 0, 0.0
        for h, path in enumerate(paths):
            for k in path:
                hit.update(self.covers[k].tolist())
            sprays += len(path)
            cost += self.graph.path_value(h, list(path))[1]
        return len(hit), sprays, cost


@dataclass(frozen=True)
class CoverMILP:
    """The coverage MILP: the routing network flow of :class:`RoutingMILP` over the candidate points (``v_k``:
    point ``k`` is sprayed) plus ``u_j ∈ [0, 1]`` per hittable weed with ``u_j ≤ Σ_{k hits j} v_k``.

    Three phases, each exact (``u`` needs no integrality: with ``v`` binary the optimum has ``u_j = 1`` exactly
    where some sprayed point hits ``j``): (1) max ``Σ u``; (2) ``Σ u ≥ hits``, min ``Σ v``; (3) also
    ``Σ v ≤ sprays``, min ``Σ Δy²`` (scaled so that a full-stroke move costs 1000).
    Variables: the routing model's, then ``u``.
    """

    routing: RoutingMILP
    weeds: np.ndarray  # instance indices of the hittable weeds (one u each)
    A_cover: sp.csr_matrix  # rows: u_j - Σ v_k ≤ 0

    @classmethod
    def build(cls, problem: CoverProblem) -> CoverMILP:
        routing = RoutingMILP.build(problem.graph)
        mat = problem.cover_matrix.tocsc()
        weeds = np.nonzero(np.diff(mat.indptr) > 0)[0]
        nv, nu = routing.n_vars, len(weeds)
        hits_vt = mat[:, weeds].T.tocsr()  # (nu, n nodes)
        v = routing.visit_slice
        left = sp.csr_matrix((nu, v.start))
        right = sp.csr_matrix((nu, nv - v.stop))
        A = sp.hstack([left, -hits_vt, right, sp.identity(nu, format="csr")]).tocsr()
        return cls(routing, weeds, A)

    @property
    def n_vars(self) -> int:
        return self.routing.n_vars + len(self.weeds)

    def _ones(self, sel: slice) -> np.ndarray:
        row = np.zeros(self.n_vars)
        row[sel] = 1.0
        return row

    def _model(self, c: np.ndarray, extra: list[tuple[np.ndarray, float]]) -> StandardFormMILP:
        nr = self.routing.n_vars
        A_eq = sp.hstack([self.routing.A_eq, sp.csr_matrix((self.routing.A_eq.shape[0], len(self.weeds)))]).tocsr()
        ub_rows = [self.A_cover] + [sp.csr_matrix(r[None, :]) for r, _ in extra]
        b_ub = np.concatenate((np.zeros(self.A_cover.shape[0]), [b for _, b in extra]))
        integrality = np.concatenate((np.ones(nr, dtype=bool), np.zeros(len(self.weeds), dtype=bool)))
        return StandardFormMILP(c, A_eq, self.routing.b_eq, sp.vstack(ub_rows).tocsr(), b_ub,
                                np.zeros(self.n_vars), np.ones(self.n_vars), integrality)

    @property
    def u_slice(self) -> slice:
        return slice(self.routing.n_vars, self.n_vars)

    def phase1(self) -> StandardFormMILP:
        """Maximise the weeds hit (``min -Σ u``)."""
        c = np.zeros(self.n_vars)
        c[self.u_slice] = -1.0
        return self._model(c, [])

    def phase2(self, hits: int) -> StandardFormMILP:
        """Fewest sprays among plans hitting ``hits`` weeds."""
        c = np.zeros(self.n_vars)
        c[self.routing.visit_slice] = 1.0
        return self._model(c, [(-self._ones(self.u_slice), -(hits - 0.5))])

    def phase3(self, hits: int, sprays: int) -> StandardFormMILP:
        """Least ``Σ Δy²`` among plans hitting ``hits`` weeds with ``sprays`` sprays."""
        c = np.zeros(self.n_vars)
        c[: self.routing.n_vars] = self.routing.cost * (1e3 / self.routing.graph.instance.axis.width ** 2)
        return self._model(c, [(-self._ones(self.u_slice), -(hits - 0.5)),
                               (self._ones(self.routing.visit_slice), sprays + 0.5)])
