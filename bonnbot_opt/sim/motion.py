"""Rest-to-rest axis moves: the minimum-time profile whose duration is the core's ``τ(δ)``.

A :class:`Move` starts at rest at ``y_from`` at time ``t_start`` (s, simulation clock) and comes to rest at
``y_to`` after ``duration = τ(|y_to − y_from|)``:

* ``a_max = None`` (the paper's model): constant speed ``v_max``, velocity steps at both ends;
* otherwise triangular (accelerate ``a_max`` to the midpoint, decelerate) when ``δ ≤ v_max²/a_max``, and
  trapezoidal (accelerate to ``v_max``, cruise, decelerate) beyond.

So by construction the profile stays within ``|v| ≤ v_max`` and ``|a| ≤ a_max``; the tests sample it to check.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bonnbot_opt.kinematics import move_time_scalar


@dataclass(frozen=True)
class Move:
    """One committed move of head ``head`` to target ``weed`` (a field index), sprayed at ``t_target`` (s)."""

    head: int
    weed: int
    t_start: float
    y_from: float
    y_to: float
    duration: float
    t_target: float

    @property
    def t_end(self) -> float:
        """When the head comes to rest at ``y_to`` (s)."""
        return self.t_start + self.duration


def make_move(head: int, weed: int, t_start: float, y_from: float, y_to: float, t_target: float, v_max: float,
              a_max: float | None) -> Move:
    return Move(head, weed, t_start, y_from, y_to, move_time_scalar(y_to - y_from, v_max, a_max), t_target)


def displacement(u: np.ndarray, dist: float, duration: float, v_max: float, a_max: float | None) -> np.ndarray:
    """Distance covered (m, ``0 .. dist``) ``u`` seconds after the start of a rest-to-rest move of ``dist`` m."""
    u = np.clip(np.asarray(u, dtype=float), 0.0, duration)
    if dist <= 0 or duration <= 0:
        return np.zeros_like(u)
    if a_max is None:
        return np.minimum(v_max * u, dist)
    if dist * a_max <= v_max * v_max:  # triangular
        half = duration / 2
        return np.where(u <= half, 0.5 * a_max * u * u, dist - 0.5 * a_max * (duration - u) ** 2)
    ta = v_max / a_max
    return np.where(u <= ta, 0.5 * a_max * u * u,
                    np.where(u <= duration - ta, 0.5 * a_max * ta * ta + v_max * (u - ta),
                             dist - 0.5 * a_max * (duration - u) ** 2))


def head_positions(moves: list[Move], y0: float, t: np.ndarray, v_max: float, a_max: float | None) -> np.ndarray:
    """Lateral position (m) of one head at times ``t`` (s), from its moves (sorted by start, not overlapping)."""
    t = np.asarray(t, dtype=float)
    y = np.full(t.shape, float(y0))
    for m in moves:
        after = t >= m.t_start
        sign = 1.0 if m.y_to >= m.y_from else -1.0
        d = displacement(t[after] - m.t_start, abs(m.y_to - m.y_from), m.duration, v_max, a_max)
        y[after] = m.y_from + sign * d
    return y
