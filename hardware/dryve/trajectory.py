"""One-dimensional trapezoidal motion (piecewise constant acceleration), evaluated analytically.

Used by the emulator to move its axes (so that its positions are exact whatever the tick jitter) and
by the driver to budget how long a move should take. A trajectory is a list of
:class:`bonnbot_opt.phases.Phase`, the project's one constant-acceleration phase. Units are whatever the
caller uses consistently (the emulator uses drive units and seconds; the driver metres and seconds).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from bonnbot_opt.phases import Phase

_EPS = 1e-12


@dataclass
class Trajectory:
    """Phases back to back from ``t_start``; at rest at ``p_end`` after :attr:`t_end`.

    An empty phase list is a standstill at ``p_end``.
    """

    t_start: float
    p_end: float
    phases: list[Phase] = field(default_factory=list)

    @property
    def t_end(self) -> float:
        return self.phases[-1].t1 if self.phases else self.t_start

    def at(self, t: float) -> tuple[float, float]:
        """(position, velocity) at time ``t``."""
        if not self.phases or t >= self.t_end:
            return self.p_end, 0.0
        if t <= self.phases[0].t0:
            return self.phases[0].p0, self.phases[0].v0
        for ph in self.phases:
            if t < ph.t1:
                return ph.at(t)
        return self.p_end, 0.0  # pragma: no cover - guarded by t_end

    def moving(self, t: float) -> bool:
        return bool(self.phases) and t < self.t_end


def standstill(t: float, p: float) -> Trajectory:
    return Trajectory(t, p, [])


def plan_stop(t0: float, p0: float, v0: float, d: float) -> Trajectory:
    """Decelerate from speed ``v0`` to rest with deceleration ``d`` > 0."""
    if abs(v0) < _EPS:
        return standstill(t0, p0)
    d = max(d, _EPS)
    dt = abs(v0) / d
    a = -math.copysign(d, v0)
    ph = Phase(t0, dt, p0, v0, a)
    p_end, _ = ph.at(ph.t1)
    return Trajectory(t0, p_end, [ph])


def plan_move(t0: float, p0: float, v0: float, target: float, v_max: float, a: float, d: float) -> Trajectory:
    """Time-optimal move from (``p0``, ``v0``) to rest at ``target`` under |v| ≤ v_max, accel ``a``,
    decel ``d`` (all > 0). If the axis moves away from the target, or is too fast to stop before it,
    it first stops and then comes back."""
    v_max, a, d = max(v_max, _EPS), max(a, _EPS), max(d, _EPS)
    dist_signed = target - p0
    if abs(dist_signed) < 1e-9 and abs(v0) < _EPS:
        return standstill(t0, target)
    s = math.copysign(1.0, dist_signed) if abs(dist_signed) >= 1e-9 else -math.copysign(1.0, v0)
    w0 = v0 * s
    dist = abs(dist_signed)
    if w0 < -_EPS or w0 * w0 / (2 * d) > dist + 1e-9:
        stop = plan_stop(t0, p0, v0, d)
        rest = plan_move(stop.t_end, stop.p_end, 0.0, target, v_max, a, d)
        return Trajectory(t0, target, stop.phases + rest.phases)
    w0 = max(w0, 0.0)
    phases: list[Phase] = []
    t, p, v = t0, p0, w0 * s

    def add(dt: float, acc: float) -> None:
        nonlocal t, p, v
        if dt <= _EPS:
            return
        ph = Phase(t, dt, p, v, acc)
        phases.append(ph)
        p, v = ph.at(ph.t1)
        t = ph.t1

    if w0 > v_max:
        d1 = (w0 * w0 - v_max * v_max) / (2 * d)
        d3 = v_max * v_max / (2 * d)
        add((w0 - v_max) / d, -s * d)
        add(max(dist - d1 - d3, 0.0) / v_max, 0.0)
        add(v_max / d, -s * d)
    else:
        vp = math.sqrt((dist + w0 * w0 / (2 * a)) / (1 / (2 * a) + 1 / (2 * d)))
        if vp <= v_max:
            add((vp - w0) / a, s * a)
            add(vp / d, -s * d)
        else:
            d1 = (v_max * v_max - w0 * w0) / (2 * a)
            d3 = v_max * v_max / (2 * d)
            add((v_max - w0) / a, s * a)
            add(max(dist - d1 - d3, 0.0) / v_max, 0.0)
            add(v_max / d, -s * d)
    return Trajectory(t0, target, phases)


def plan_constant_velocity(t0: float, p0: float, target: float, v: float) -> Trajectory:
    """Move at constant speed ``|v|`` from ``p0`` to ``target`` (cyclic synchronous interpolation)."""
    dist = target - p0
    if abs(dist) < 1e-9 or v <= 0:
        return standstill(t0, target)
    dt = abs(dist) / v
    return Trajectory(t0, target, [Phase(t0, dt, p0, math.copysign(v, dist), 0.0)])


def rest_to_rest_duration(distance: float, v_max: float, a: float, d: float | None = None) -> float:
    """Duration (s) of a rest-to-rest trapezoidal move over ``|distance|``."""
    d = a if d is None else d
    traj = plan_move(0.0, 0.0, 0.0, abs(distance), v_max, a, d)
    return traj.t_end
