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

import numpy as np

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


def pair_feasible(dy: np.ndarray | float, dt: np.ndarray | float, axis: AxisLimits, spray_time: float) -> np.ndarray:
    """Can a head spray one target, then move ``dy`` (m) and spray the next ``dt`` (s) later?"""
    return np.asarray(move_time(dy, axis.v_max, axis.a_max)) + spray_time <= np.asarray(dt) + FEAS_TOL


def first_move_feasible(dy: np.ndarray | float, slack: np.ndarray | float, axis: AxisLimits) -> np.ndarray:
    """Can a head at rest move ``dy`` (m) within ``slack = t_ij - t_free_i`` (s)?"""
    return np.asarray(move_time(dy, axis.v_max, axis.a_max)) <= np.asarray(slack) + FEAS_TOL


def start_feasibility(instance: Instance) -> np.ndarray:
    """Boolean (H, n): head ``i`` can reach weed ``j`` as its first target (in-stroke weeds only).

    Because ``τ`` is subadditive (it is concave with ``τ(0) = 0``), a weed that is not reachable as a
    first target is not reachable through any route either: this mask *is* reachability.
    """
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


def route_cost(start_y: float, ys: np.ndarray) -> tuple[float, float]:
    """``(Σ Δy², Σ |Δy|)`` of visiting ``ys`` in order from ``start_y`` (m², m)."""
    if len(ys) == 0:
        return 0.0, 0.0
    d = np.diff(np.concatenate(([start_y], np.asarray(ys, dtype=float))))
    return float(np.dot(d, d)), float(np.abs(d).sum())
