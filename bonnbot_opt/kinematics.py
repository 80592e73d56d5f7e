"""Rest-to-rest move times and route feasibility (DESIGN §1), vectorised over numpy arrays.

Two models share one code path:

* **paper** (``a_max is None``, ``s = 0``): ``τ(δ) = δ / v_max`` — exactly the paper's condition
  ``γ/ϑ < δx/δy`` (eq. weedingProb);
* **kinematic**: a trapezoidal (or triangular) rest-to-rest move, ``τ(δ) = 2·sqrt(δ/a_max)`` for
  ``δ ≤ v_max²/a_max`` and ``δ/v_max + v_max/a_max`` beyond, plus the valve's spray time ``s``
  between consecutive targets.

Every comparison of a move time with a time budget allows :data:`FEAS_TOL` seconds of slack, so that
a plan computed in floating point is not rejected for a rounding error; all solvers and the verifier
use the same tolerance.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from bonnbot_opt.model import AxisLimits, Instance

#: Slack (s) allowed in every feasibility comparison.
FEAS_TOL = 1e-9


def move_time(delta: np.ndarray | float, v_max: float, a_max: float | None) -> np.ndarray | float:
    """Minimum rest-to-rest time (s) to move a lateral distance ``|delta|`` (m).

    Scalars give a float, arrays an array of the same shape.
    """
    d = np.abs(np.asarray(delta, dtype=float))
    if a_max is None:
        out = d / v_max
    else:
        d_switch = v_max * v_max / a_max  # distance at which the triangular profile reaches v_max
        out = np.where(d <= d_switch, 2.0 * np.sqrt(d / a_max), d / v_max + v_max / a_max)
    return float(out) if np.ndim(out) == 0 else out


def move_time_scalar(delta: float, v_max: float, a_max: float | None) -> float:
    """:func:`move_time` for one float, without numpy (for the inner loops of the DP)."""
    d = abs(delta)
    if a_max is None:
        return d / v_max
    if d * a_max <= v_max * v_max:
        return 2.0 * math.sqrt(d / a_max)
    return d / v_max + v_max / a_max


def all_pairs_gap(axis: AxisLimits, spray_time: float) -> float:
    """Time gap (s) beyond which *every* pair of in-stroke targets is feasible: ``τ(W) + s``."""
    return move_time_scalar(axis.width, axis.v_max, axis.a_max) + spray_time


def _f64(x: np.ndarray | float) -> npt.NDArray[np.float64]:
    # a float64 array, not asarray's array of unknown dtype: arithmetic on that is Any to mypy (numpy's stubs)
    return np.asarray(x, dtype=np.float64)


def pair_feasible(dy: np.ndarray | float, dt: np.ndarray | float, axis: AxisLimits, spray_time: float) -> np.ndarray:
    """Can a head spray one target, then move ``dy`` (m) and spray the next ``dt`` (s) later?"""
    return _f64(move_time(dy, axis.v_max, axis.a_max)) + spray_time <= _f64(dt) + FEAS_TOL


def first_move_feasible(dy: np.ndarray | float, slack: np.ndarray | float, axis: AxisLimits) -> np.ndarray:
    """Can a head at rest move ``dy`` (m) within ``slack = t_ij - t_free_i`` (s)?"""
    return _f64(move_time(dy, axis.v_max, axis.a_max)) <= _f64(slack) + FEAS_TOL


def start_feasibility(instance: Instance) -> np.ndarray:
    """Boolean (H, n): head ``i`` can reach weed ``j`` as its first target (in-stroke weeds only).

    Because ``τ`` is subadditive (it is concave with ``τ(0) = 0``), a weed that is not reachable as a
    first target is not reachable through any route either: this mask *is* reachability. With ``pass_speed > 0``
    (DESIGN §15): reachable as a first target at some crossing speed (:func:`crossing_start_levels`).
    """
    if instance.pass_speed > 0:
        return np.asarray(crossing_start_levels(instance).any(axis=2))
    t = instance.passing_times()
    dy = instance.weed_y[None, :] - instance.head_y[:, None]
    ok = first_move_feasible(dy, t - instance.head_t_free[:, None], instance.axis)
    return np.asarray(ok & instance.in_stroke()[None, :])


def route_feasible(instance: Instance, head: int, weeds: list[int] | np.ndarray) -> bool:
    """Is the route (weed indices, in order) feasible for head index ``head``?"""
    w = np.asarray(weeds, dtype=int)
    if w.size == 0:
        return True
    ys = instance.weed_y[w]
    if not instance.in_stroke()[w].all():
        return False
    t = (instance.weed_x[w] + instance.heads[head].offset) / instance.robot_speed
    h = instance.heads[head]
    if not bool(first_move_feasible(ys[0] - h.y, t[0] - h.t_free, instance.axis)):
        return False
    return bool(np.all(pair_feasible(np.diff(ys), np.diff(t), instance.axis, instance.spray_time)))


def route_cost(start_y: float, ys: Sequence[float]) -> tuple[float, float]:
    """``(Σ Δy², Σ |Δy|)`` of visiting ``ys`` (m, floats) in order from ``start_y`` (m², m).

    Plain floats: a route is short next to numpy's per-call cost (DESIGN §6.1, ``plan()`` at 10 weeds)."""
    cost = travel = 0.0
    prev = float(start_y)
    for y in ys:
        d = y - prev
        cost += d * d
        travel += abs(d)
        prev = y
    return cost, travel


# --------------------------------------------------------------------------- fly-through transfers (DESIGN §15)
# A transfer goes from the state (p0, v0) to the state (p1, v1) in a duration T under |v| <= v_max, |a| <= a_max
# (no jerk limit). With D = p1 - p0, a transfer of exactly T exists iff |v1 - v0| <= a_max·T and
# reach_bounds(T)[0] <= D <= reach_bounds(T)[1]: the positions reachable in T with the end velocity fixed form an
# interval (the controls form a convex set and the dynamics are linear), bounded by bang-coast-bang profiles.
ArrayLike = np.ndarray | float


def _peak_distance(t: np.ndarray, v0: np.ndarray, v1: np.ndarray, v_max: float, a_max: float) -> np.ndarray:
    """The farthest displacement (m) in exactly ``t`` (s) from velocity ``v0`` to ``v1`` (m/s): accelerate to the
    peak ``min(v_max, (v0 + v1 + a·t)/2)``, cruise at it, decelerate. Requires ``t >= |v1 - v0|/a``."""
    up = (v1 - v0 + a_max * t) / 2  # peak - v0, >= 0 on the domain
    dn = (v0 - v1 + a_max * t) / 2  # peak - v1
    peak = v0 + up
    # uncapped: (peak² - v0² + peak² - v1²) / (2a), written without cancellation
    free = (up * (peak + v0) + dn * (peak + v1)) / (2 * a_max)
    capped = ((v_max - v0) * (v_max + v0) + (v_max - v1) * (v_max + v1)) / (2 * a_max) + v_max * (
        t - (2 * v_max - v0 - v1) / a_max)
    out: np.ndarray = np.where(peak <= v_max, free, capped)
    return out


def reach_bounds(t: ArrayLike, v0: ArrayLike, v1: ArrayLike, v_max: float,
                 a_max: float | None) -> tuple[np.ndarray, np.ndarray]:
    """``(d_lo, d_hi)`` (m): the nearest and farthest displacement reachable in exactly ``t`` (s) from velocity ``v0``
    to ``v1`` (m/s); ``(inf, -inf)`` (empty) where ``t < |v1 - v0|/a_max``. With ``a_max = None`` the velocity may
    jump: ``±v_max·t``."""
    t, v0, v1 = np.broadcast_arrays(np.asarray(t, float), np.asarray(v0, float), np.asarray(v1, float))
    if a_max is None:
        ok = t >= 0
        return np.where(ok, -v_max * t, np.inf), np.where(ok, v_max * t, -np.inf)
    ok = a_max * t >= np.abs(v1 - v0)
    ts = np.where(ok, t, np.abs(v1 - v0) / a_max)
    hi = _peak_distance(ts, v0, v1, v_max, a_max)
    lo = -_peak_distance(ts, -v0, -v1, v_max, a_max)
    return np.where(ok, lo, np.inf), np.where(ok, hi, -np.inf)


def transfer_feasible(dist: ArrayLike, t: ArrayLike, v0: ArrayLike, v1: ArrayLike, v_max: float,
                      a_max: float | None, tol: float = FEAS_TOL) -> np.ndarray:
    """Does a transfer over ``dist`` (m) from velocity ``v0`` to ``v1`` (m/s) of a duration within ``tol`` (s) of
    ``t`` exist? The exact-duration test: a moving head cannot arrive early and wait.

    The reachable displacements over durations ``[t - tol, t + tol]`` form ``[min d_lo, max d_hi]`` there, and
    both extremes sit at an end of the window (``d_hi`` is convex in the duration, ``d_lo`` concave).
    """
    dist, t, v0, v1 = np.broadcast_arrays(*(np.asarray(a, float) for a in (dist, t, v0, v1)))
    if a_max is None:  # the velocity may jump: |dist| <= v_max·(t + tol), written as the rest-to-rest rule is
        free: np.ndarray = np.abs(dist) / v_max <= t + tol
        return free
    t_floor = np.abs(v1 - v0) / a_max
    ta = np.maximum(t - tol, t_floor)
    tb = t + tol
    lo_a, hi_a = reach_bounds(ta, v0, v1, v_max, a_max)
    lo_b, hi_b = reach_bounds(tb, v0, v1, v_max, a_max)
    ok: np.ndarray = (tb >= t_floor) & (dist <= np.maximum(hi_a, hi_b)) & (dist >= np.minimum(lo_a, lo_b))
    return ok


def _root_up(dist: np.ndarray, v0: np.ndarray, v1: np.ndarray, v_max: float, a_max: float) -> np.ndarray:
    """The duration (s) at which the farthest displacement, on its rising branch (peak >= 0), equals ``dist``."""
    d_cap = ((v_max - v0) * (v_max + v0) + (v_max - v1) * (v_max + v1)) / (2 * a_max)
    peak = np.sqrt(np.maximum((2 * a_max * dist + v0 * v0 + v1 * v1) / 2, 0.0))
    free = (2 * peak - v0 - v1) / a_max
    capped = (dist - d_cap) / v_max + (2 * v_max - v0 - v1) / a_max
    out: np.ndarray = np.where(dist <= d_cap, free, capped)
    return out


def _root_down(dist: np.ndarray, v0: np.ndarray, v1: np.ndarray, a_max: float) -> np.ndarray:
    """The duration (s) at which the farthest displacement, on its falling branch (peak < 0), equals ``dist``."""
    peak = -np.sqrt(np.maximum((2 * a_max * dist + v0 * v0 + v1 * v1) / 2, 0.0))
    out: np.ndarray = (2 * peak - v0 - v1) / a_max
    return out


def _short_set(dist: np.ndarray, v0: np.ndarray, v1: np.ndarray, v_max: float,
               a_max: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The durations at which even the farthest displacement falls short of ``dist``: ``[lo, hi)`` as
    ``(lo, hi, prefix)``; ``prefix``: the set starts at the least duration ``|v1 - v0|/a`` (empty: ``lo = hi``)."""
    t0 = np.abs(v1 - v0) / a_max
    d0 = (v0 + v1) / 2 * t0  # the one displacement possible at t0
    big = np.maximum(v0, v1)
    d_min = -(v0 * v0 + v1 * v1) / (2 * a_max)  # the farthest displacement's minimum, when it falls first
    up = _root_up(dist, v0, v1, v_max, a_max)
    prefix = dist > d0
    dip = (big < 0) & ~prefix & (dist > d_min)
    lo = np.where(prefix, t0, np.where(dip, _root_down(dist, v0, v1, a_max), t0))
    hi = np.where(prefix | dip, up, t0)
    return lo, hi, prefix


def transfer_times(dist: ArrayLike, v0: ArrayLike, v1: ArrayLike, v_max: float,
                   a_max: float | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t_min, blocked_lo, blocked_hi)`` (s) of transfers over ``dist`` (m) from velocity ``v0`` to ``v1`` (m/s).

    The feasible durations are ``[t_min, ∞)`` less the open *blocked interval* ``(blocked_lo, blocked_hi)``
    (``nan`` where there is none). There is at most one: the farthest displacement ``d_hi`` is convex in the
    duration and the nearest ``d_lo`` concave, so each falls short of ``dist`` on one interval; one of the two
    is a prefix unless both velocities have one sign, and then only the other can be interior. From rest
    (``v0 = 0``) none exists: waiting is allowed.
    """
    dist, v0, v1 = np.broadcast_arrays(*(np.asarray(a, float) for a in (dist, v0, v1)))
    if a_max is None:
        nan = np.full(dist.shape, np.nan)
        return np.abs(dist) / v_max, nan, nan.copy()
    lo1, hi1, pre1 = _short_set(dist, v0, v1, v_max, a_max)  # d_hi < dist
    lo2, hi2, pre2 = _short_set(-dist, -v0, -v1, v_max, a_max)  # d_lo > dist
    t0 = np.abs(v1 - v0) / a_max
    t_min = np.where(pre1, hi1, np.where(pre2, hi2, t0))
    inner1 = ~pre1 & (hi1 > lo1)
    inner2 = ~pre2 & (hi2 > lo2)
    b_lo = np.where(inner1, lo1, np.where(inner2, lo2, np.nan))
    b_hi = np.where(inner1, hi1, np.where(inner2, hi2, np.nan))
    return t_min, b_lo, b_hi


def crossing_reach(instance: Instance) -> np.ndarray:
    """Boolean (n, L): may a head cross weed ``j`` at ``instance.crossing_speeds[l]``? The weed lies in the stroke,
    ``|v| <= v_max``, and ``y_j ∓ (|v|·s/2 + v²/(2·a_max))`` (the window and the braking distance, both sides)
    lie inside the stroke (DESIGN §15)."""
    v = np.abs(instance.crossing_speeds)[None, :]
    y = instance.weed_y[:, None]
    a = instance.axis.a_max
    reach = v * instance.spray_time / 2 + (0.0 if a is None else v * v / (2 * a))
    ok: np.ndarray = ((y - reach >= instance.axis.stroke_lo) & (y + reach <= instance.axis.stroke_hi)
                      & (v <= instance.axis.v_max) & instance.in_stroke()[:, None])
    return ok


def crossing_admissible(instance: Instance, y: ArrayLike, v: ArrayLike) -> np.ndarray:
    """Elementwise :func:`crossing_reach` for points ``y`` (m) crossed at their own velocities ``v`` (m/s): the point
    lies in the stroke, ``|v| <= v_max``, and window and braking distance fit the stroke on both sides (DESIGN §15)."""
    y, v = np.broadcast_arrays(np.asarray(y, float), np.abs(np.asarray(v, float)))
    a, ax = instance.axis.a_max, instance.axis
    reach = v * instance.spray_time / 2 + (0.0 if a is None else v * v / (2 * a))
    ok: np.ndarray = ((y - reach >= ax.stroke_lo) & (y + reach <= ax.stroke_hi) & (v <= ax.v_max)
                      & (y >= ax.stroke_lo) & (y <= ax.stroke_hi))
    return ok


def fixed_speed_start(instance: Instance, speeds: ArrayLike) -> np.ndarray:
    """Boolean (H, n): head ``i`` can cross weed ``j`` as its first target at the weed's own velocity ``speeds[j]``
    (m/s; cover-aware fly-through, DESIGN §13/§15: a candidate spray point carries its level), admissible ones only."""
    v = np.asarray(speeds, dtype=float)
    t = instance.passing_times()
    ok = crossing_start_feasible(instance.head_y[:, None], instance.weed_y[None, :], v[None, :],
                                 t - instance.head_t_free[:, None], instance.axis, instance.spray_time,
                                 instance.head_v[:, None])
    out: np.ndarray = ok & crossing_admissible(instance, instance.weed_y, v)[None, :]
    return out


def crossing_transfer_feasible(y0: ArrayLike, v0: ArrayLike, y1: ArrayLike, v1: ArrayLike, dt: ArrayLike,
                               axis: AxisLimits, spray_time: float) -> np.ndarray:
    """Can a head cross a point at ``y0`` (m) at velocity ``v0`` (m/s), then one at ``y1`` at ``v1`` whose window opens
    ``dt`` (s) after the first one's opened? The transfer runs from ``(y0 + v0·s/2, v0)`` to ``(y1 - v1·s/2, v1)`` in
    exactly ``dt - s``. Two stops use the rest-to-rest rule :func:`pair_feasible` itself (waiting allowed)."""
    y0, v0, y1, v1, dt = np.broadcast_arrays(*(np.asarray(a, float) for a in (y0, v0, y1, v1, dt)))
    s = spray_time
    stops = (v0 == 0) & (v1 == 0)
    if stops.ndim:  # each rule on its own elements only (elementwise: the same values as both on all)
        out = np.empty(stops.shape, bool)
        mv = ~stops
        y0m, v0m, y1m, v1m = y0[mv], v0[mv], y1[mv], v1[mv]
        out[mv] = transfer_feasible((y1m - v1m * s / 2) - (y0m + v0m * s / 2), dt[mv] - s, v0m, v1m, axis.v_max,
                                    axis.a_max)
        out[stops] = pair_feasible(y1[stops] - y0[stops], dt[stops], axis, s)
        return out
    moving = transfer_feasible((y1 - v1 * s / 2) - (y0 + v0 * s / 2), dt - s, v0, v1, axis.v_max, axis.a_max)
    out0: np.ndarray = np.where(stops, pair_feasible(y1 - y0, dt, axis, s), moving)
    return out0


def crossing_start_feasible(y_head: ArrayLike, y1: ArrayLike, v1: ArrayLike, slack: ArrayLike,
                            axis: AxisLimits, spray_time: float, v_head: ArrayLike = 0.0) -> np.ndarray:
    """Can a head at ``y_head`` (m) moving at ``v_head`` (m/s; 0: at rest) cross a point at ``y1`` at ``v1`` (m/s)
    whose window opens ``slack`` (s) after it is free? From rest waiting is allowed, so the exact-duration test is
    ``t_min <= slack`` (a stop uses :func:`first_move_feasible` itself); a moving head cannot wait: a transfer of
    exactly ``slack`` from ``(y_head, v_head)`` to ``(y1 - v1·s/2, v1)`` (DESIGN §15)."""
    y_head, y1, v1, slack, v_head = np.broadcast_arrays(*(np.asarray(a, float) for a in (y_head, y1, v1, slack,
                                                                                          v_head)))
    moving = transfer_feasible(y1 - v1 * spray_time / 2 - y_head, slack, v_head, v1, axis.v_max, axis.a_max)
    rest = (v_head == 0) & (v1 == 0)
    out: np.ndarray = np.where(rest, first_move_feasible(y1 - y_head, slack, axis), moving)
    return out


def crossing_start_levels(instance: Instance) -> np.ndarray:
    """Boolean (H, n, L): head ``i`` can cross weed ``j`` at level ``l`` as its first target (admissible levels only).

    A weed reachable through any route is reachable as a first target at the level the route crosses it: the
    route's trajectory from the head's state (at rest, or moving: ``Head.v``) is itself a first move of that
    duration (DESIGN §15). The last instance's answer is kept (an instance is immutable; ``plan()`` asks for it
    once for reachability and again for the crossing graph's start arcs); the array returned is read-only."""
    global _START_LEVELS
    last = _START_LEVELS
    if last is not None and last[0] is instance:
        return last[1]
    out = _crossing_start_levels(instance)
    out.flags.writeable = False
    _START_LEVELS = (instance, out)
    return out


#: ``(instance, crossing_start_levels(instance))`` of the last call (one entry; compared by identity).
_START_LEVELS: tuple[Instance, np.ndarray] | None = None


def keep_start_levels(instance: Instance, levels: np.ndarray) -> None:
    """Keep ``levels`` as :func:`crossing_start_levels` of ``instance``: for an instance whose heads and weeds are
    another's (the crop rule's sub-instance, :func:`bonnbot_opt.plan`), ``levels`` being the columns of those weeds
    in the other's answer; each entry depends on its own head and weed only (elementwise operations, and
    :func:`crossing_reach` per weed), so the array is the one a fresh call computes, bit for bit."""
    global _START_LEVELS
    out = np.array(levels, dtype=bool)
    out.flags.writeable = False
    _START_LEVELS = (instance, out)


def _crossing_start_levels(instance: Instance) -> np.ndarray:
    t = instance.passing_times()
    v = instance.crossing_speeds
    ok = crossing_start_feasible(instance.head_y[:, None, None], instance.weed_y[None, :, None], v[None, None, :],
                                 (t - instance.head_t_free[:, None])[:, :, None], instance.axis, instance.spray_time,
                                 instance.head_v[:, None, None])
    out: np.ndarray = ok & crossing_reach(instance)[None, :, :]
    return out


def crossing_gap(instance: Instance) -> float:
    """Time gap (s) between window openings beyond which every transfer between admissible crossings exists:
    stop (``|v0|/a``), a rest-to-rest move of at most the stroke, wait, accelerate (``|v1|/a``), plus the window."""
    a = instance.axis.a_max
    brake = 0.0 if a is None else 2 * instance.pass_speed / a
    return all_pairs_gap(instance.axis, instance.spray_time) + brake
