"""Crop keep-out as data (DESIGN §16): which spray points are allowed, the crop-safe offset points that still hit a
weed, and which weeds no allowed point can hit (``unsafe``).

Frames and units: the instance's robot frame, metres. ``R = footprint/2 + crop_clearance``
(:attr:`~bonnbot_opt.model.Instance.crop_exclusion`; without a footprint the weed itself is the spray point and
``R = crop_clearance``). A point ``p`` is **allowed** when every crop ``c`` has ``|p − c|² > R²`` in float64 (a crop
exactly ``R`` away counts as wetted). The verifier repeats the rule in its own code.

**Crossing at a speed** (fly-through, DESIGN §15/§16): a nozzle crossing ``p`` laterally at ``v`` sweeps the segment
``[p − (0, |v|·s/2), p + (0, |v|·s/2)]`` during the valve window ``s``; the crossing is allowed when every crop's
distance to that segment exceeds ``R`` (:func:`crop_safe_swept`; ``v = 0``: the point rule, bit for bit).

**Offset points.** Where a weed's disc ``D(w, r)`` meets a crop's exclusion circle, and where two exclusion circles
meet inside some weed's disc. They are computed on circles of radius ``R + CLEAR_TOL_M``, and every candidate must
be ``CLEAR_TOL_M / 2`` clear, so that rounding (~1e-15 m) never decides whether a spray is allowed; the covering
claim of DESIGN §13 then holds for the points at least ``CLEAR_TOL_M`` clear of every exclusion circle (the proof is
in DESIGN §13, "with exclusions"). ``CLEAR_TOL_M`` is larger than the hit test's slack (1 nm) so that a candidate
clear of a crop cannot "hit", within that slack, a weed lying on the crop.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.spatial import cKDTree

from bonnbot_opt.model import Instance

#: Offset candidates sit this far (m) outside the exclusion circles; every candidate is at least half of it clear.
CLEAR_TOL_M = 1e-8
#: Slack (m) of the hit test, the same as :data:`bonnbot_opt.formulations.cover.COVER_TOL_M`.
HIT_TOL_M = 1e-9


def crop_safe(points: np.ndarray, crop_xy: np.ndarray, radius: float) -> np.ndarray:
    """Boolean mask: ``True`` where every crop of ``crop_xy`` ((c, 2), m) lies more than ``radius`` (m) from the
    point (``dx² + dy² > radius²``)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    ok = np.ones(len(pts), dtype=bool)
    if len(crop_xy) == 0 or len(pts) == 0:
        return ok
    k, c = _near_pairs(cKDTree(crop_xy), pts, radius + 1e-6)
    d = crop_xy[c] - pts[k]
    ok[k[d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] <= radius * radius]] = False
    return ok


def _near_pairs(tree: cKDTree, pts: np.ndarray, r: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """``(point index, crop index)`` of every crop of ``tree`` within ``r`` (m; one per point or one for all) of a
    point, as flat arrays (one ``query_ball_point`` call for all points)."""
    near = tree.query_ball_point(pts, r)
    sizes = np.fromiter(map(len, near), dtype=np.int64, count=len(pts))
    k = np.repeat(np.arange(len(pts)), sizes)
    c = np.fromiter(itertools.chain.from_iterable(near), dtype=np.int64, count=int(sizes.sum()))
    return k, c


def crop_safe_swept(points: np.ndarray, half: np.ndarray | float, crop_xy: np.ndarray, radius: float) -> np.ndarray:
    """Boolean mask: ``True`` where every crop of ``crop_xy`` ((c, 2), m) lies more than ``radius`` (m) from the
    lateral segment ``[p − (0, h), p + (0, h)]`` of each point ``p`` (``h = half``, m, ≥ 0, one per point or one for
    all: ``|v|·s/2`` of a crossing at ``v``). Where ``h = 0`` it is :func:`crop_safe`'s test, bit for bit."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    h = np.abs(np.broadcast_to(np.asarray(half, dtype=float), (len(pts),)))
    if not h.any():
        return crop_safe(pts, crop_xy, radius)
    ok = np.ones(len(pts), dtype=bool)
    if len(crop_xy) == 0 or len(pts) == 0:
        return ok
    k, c = _near_pairs(cKDTree(crop_xy), pts, radius + h + 1e-6)  # each point's own search radius
    d = crop_xy[c] - pts[k]
    dy = d[:, 1] - np.clip(d[:, 1], -h[k], h[k])  # to the segment's nearest point
    ok[k[d[:, 0] * d[:, 0] + dy * dy <= radius * radius]] = False
    return ok


def crossing_safe(instance: Instance) -> np.ndarray:
    """Boolean (n, L): may weed ``j`` be crossed at ``instance.crossing_speeds[l]`` clear of the crops (the
    ``targets`` objective: the weed is the spray point)? Every column is :func:`crop_safe_swept` of the weeds with
    ``h = |v|·s/2`` and ``R`` = :attr:`~bonnbot_opt.model.Instance.crop_exclusion`; all ``True`` without crops."""
    speeds = instance.crossing_speeds
    n = len(instance.weeds)
    if not instance.crops or not n:
        return np.ones((n, len(speeds)), dtype=bool)
    wxy = np.column_stack((instance.weed_x, instance.weed_y)).reshape(-1, 2)
    cols = {}
    for v in sorted({abs(float(v)) for v in speeds.tolist()}):
        cols[v] = crop_safe_swept(wxy, v * instance.spray_time / 2, instance.crop_xy, instance.crop_exclusion)
    return np.column_stack([cols[abs(float(v))] for v in speeds.tolist()])


def nearest_crop_distance(points: np.ndarray, crop_xy: np.ndarray) -> np.ndarray:
    """Distance (m) from each point to the nearest crop (``inf`` without crops)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(crop_xy) == 0:
        return np.full(len(pts), np.inf)
    d, _ = cKDTree(crop_xy).query(pts)
    return np.asarray(d, dtype=float)


def circle_intersections(a: np.ndarray, ra: np.ndarray | float, b: np.ndarray, rb: np.ndarray | float) -> np.ndarray:
    """The points where circles ``(a_k, ra_k)`` and ``(b_k, rb_k)`` meet (m, shape (≤ 2k, 2)): two per pair that
    crosses, one (the touching point, once) per pair that touches, none for concentric or separate circles."""
    a = np.asarray(a, dtype=float).reshape(-1, 2)
    b = np.asarray(b, dtype=float).reshape(-1, 2)
    ra = np.broadcast_to(np.asarray(ra, dtype=float), (len(a),))
    rb = np.broadcast_to(np.asarray(rb, dtype=float), (len(b),))
    d = b - a
    dist = np.hypot(d[:, 0], d[:, 1])
    slack = 1e-12
    ok = (dist > 0) & (dist <= ra + rb + slack) & (dist >= np.abs(ra - rb) - slack)
    a, d, dist, ra, rb = a[ok], d[ok], dist[ok], ra[ok], rb[ok]
    if not len(a):
        return np.zeros((0, 2))
    u = d / dist[:, None]
    along = (ra * ra - rb * rb + dist * dist) / (2 * dist)
    h = np.sqrt(np.maximum(ra * ra - along * along, 0.0))
    base = a + along[:, None] * u
    perp = np.column_stack((-u[:, 1], u[:, 0]))
    two = h > 0
    return np.concatenate((base + h[:, None] * perp, base[two] - h[two, None] * perp[two]))


def offset_points(instance: Instance, weeds: np.ndarray | None = None, centres: np.ndarray | None = None
                  ) -> np.ndarray:
    """The crop-safe offset candidates of ``weeds`` (instance indices, default all; m, shape (m, 2)), not yet
    tested for safety or the stroke: every point where a weed's disc ``∂D(w, r)`` meets an exclusion circle
    ``∂D(c, R + CLEAR_TOL_M)``, and every point where two exclusion circles meet within ``r`` of one of the weeds.
    Empty without crops or without a footprint (then the weed itself is the only spray point).

    ``centres`` ((k, 2), m; cover-aware fly-through, DESIGN §13): the disc centres to use in place of the weeds (a
    crossing at ``v`` covers ``w`` from the lens ``D(w − δ, r) ∩ D(w + δ, r)``, ``δ = (0, v·s/2)``)."""
    if not instance.crops or instance.footprint is None or not instance.weeds:
        return np.zeros((0, 2))
    r = instance.footprint / 2
    big = instance.crop_exclusion + CLEAR_TOL_M
    idx = np.arange(len(instance.weeds)) if weeds is None else np.asarray(weeds, dtype=np.int64)
    wxy = (np.column_stack((instance.weed_x[idx], instance.weed_y[idx])).reshape(-1, 2) if centres is None
           else np.asarray(centres, dtype=float).reshape(-1, 2))
    cxy = np.unique(instance.crop_xy, axis=0)  # two crops at one spot: one circle
    if not len(wxy):
        return np.zeros((0, 2))
    ctree = cKDTree(cxy)
    near = ctree.query_ball_point(wxy, r + big + 1e-9)
    wi = np.repeat(np.arange(len(wxy)), [len(n) for n in near])
    ci = np.concatenate([np.asarray(n, dtype=np.int64) for n in near]) if len(wi) else np.zeros(0, np.int64)
    pts = [circle_intersections(wxy[wi], r, cxy[ci], big)]
    pairs = ctree.query_pairs(2 * big + 1e-9, output_type="ndarray")
    if len(pairs):
        cc = circle_intersections(cxy[pairs[:, 0]], big, cxy[pairs[:, 1]], big)
        if len(cc):
            d, _ = cKDTree(wxy).query(cc, distance_upper_bound=r + 1e-6)
            cc = cc[np.isfinite(d)]
            if len(cc):
                dd = wxy[cKDTree(wxy).query(cc)[1]] - cc
                cc = cc[dd[:, 0] * dd[:, 0] + dd[:, 1] * dd[:, 1] <= (r + HIT_TOL_M) ** 2]
            pts.append(cc)
    return np.concatenate(pts) if pts else np.zeros((0, 2))


def aimable(instance: Instance) -> np.ndarray:
    """Boolean mask per weed: its own point is an allowed spray point (the ``targets`` objective's rule)."""
    wxy = np.column_stack((instance.weed_x, instance.weed_y)).reshape(-1, 2)
    return crop_safe(wxy, instance.crop_xy, instance.crop_exclusion)
