"""The axis-profile problem: one linear axis over the plan horizon as a CasADi QP (``casadi.Opti``).

The problem's data and its QP live here; the result it describes (the
:class:`~bonnbot_opt.formulations.axis_profile.AxisProfile`) and the analytic profile's phases
(:mod:`bonnbot_opt.phases`) live apart.

Frames and units: times are seconds of *plan time* (``t = 0`` when the instance was built), positions
are metres along the axis in the tool's ``y`` (the stroke ``[stroke_lo, stroke_hi]``), velocities m/s,
accelerations m/s², jerks m/s³.

The problem (DESIGN §1, §6.4: smooth motion that still meets every spray window). Given the axis's state
``(p0, v0)`` at ``t0`` and the route's targets ``(t_j, y_j)`` — weed ``j`` passes the head at ``t_j`` and is
sprayed from ``t_j`` to ``t_j + s`` — find a motion on a time grid (default step 5 ms) with

* states position ``p`` and velocity ``v`` (and acceleration ``a`` when the control is jerk), exact
  double-integrator (triple-integrator) dynamics with the control constant over each step;
* the stroke ``stroke_lo <= p <= stroke_hi``, ``|v| <= v_max``, ``|a| <= a_max`` (``a_max = None``:
  no bound);
* the nozzle within ``tolerance`` of ``y_j`` through the spray window ``[t_j, t_j + s]`` (the window's
  ends are grid nodes, so the bound holds exactly there);
* a fly-through target (``Target.v = v_j != 0``, DESIGN §15) is *crossed*: the velocity is ``v_j`` at every
  window node and the acceleration zero through the window, so the nozzle runs on its line, from
  ``y_j - v_j·s/2`` when the window opens to ``y_j + v_j·s/2`` when it closes (within ``tolerance`` too); the
  move after it starts from that state, moving;
* with ``stop_at_targets`` (default) the axis at rest exactly at ``y_j`` at ``t_j + s``: that is the
  state the route model assumes after a spray (a head "at rest at ``y`` from ``t_free``"), so that a later
  plan may start from it and the analytic fallback is always feasible;
* objective: smoothness, ``∫ a² dt`` (acceleration control) or ``∫ j² dt`` (jerk control);
* after a last target crossed at ``v`` the axis brakes at ``a_max`` to rest (inside the stroke: the planner's
  crossing rule keeps the braking distance in it, DESIGN §15); not part of the QP, the solver appends it.

It is a QP. With ``stop_at_targets`` the rest points split it exactly into independent per-move QPs
(the optimum of the whole is the sum of the optima of the parts): :func:`moves` and
:func:`move_grid` describe those parts, :func:`horizon_grid` the undivided problem; :class:`AxisQP` is the
``casadi.Opti`` problem for any such grid, with every number a parameter, so that one built problem
serves every grid with the same number of steps (and a solver can stay warm between cycles).

Nothing here solves, prints, reads files or parses arguments; :mod:`bonnbot_opt.solvers.profile_qp`
solves these problems (OSQP or qpOASES through CasADi — never HiGHS, DESIGN §5).

The analytic rest-to-rest profile (bang-bang: trapezoid or triangle at ``v_max``/``a_max``, leaving
each target as soon as its spray ends) is closed-form data too: :func:`bonnbot_opt.phases.rest_to_rest_phases`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.kinematics import move_time_scalar, transfer_times
from bonnbot_opt.model import AxisLimits, HeadId, Instance, Route, WeedId

CONTROLS = ("acceleration", "jerk")
#: Default control grid step (s).
DEFAULT_DT = 0.005
#: Default nozzle tolerance around a target through its spray window (m).
DEFAULT_TOLERANCE = 0.002
#: Default longest move (s): in a longer gap the axis rests, then moves over the last ``max_move_s``.
DEFAULT_MAX_MOVE_S = 1.0
#: Default most control steps per move: a move longer than ``max_steps · dt`` gets steps of ``T / max_steps``.
DEFAULT_MAX_STEPS = 64
#: Relative margin by which the QP tightens ``v_max`` and ``a_max`` (room for solver round-off).
LIMIT_MARGIN = 1e-6
#: Margin (m) by which the QP tightens the target tolerance and the stroke.
POSITION_MARGIN = 1e-7
#: Acceleration scale used when ``a_max`` is ``None`` (m/s²): only normalises the QP's variables.
UNLIMITED_A_REF = 10.0


# --------------------------------------------------------------------------- problem data
@dataclass(frozen=True)
class Target:
    """A spray target on this axis: be at ``y`` (m) from ``t`` to ``t + spray_time`` (s, plan time); with a crossing
    velocity ``v`` (m/s, fly-through, DESIGN §15; ``0``: a stop) run through it at ``v``: at ``y - v·s/2`` at ``t``,
    at ``y + v·s/2`` at ``t + s``."""

    t: float
    y: float
    id: WeedId | None = None
    v: float = 0.0


@dataclass(frozen=True)
class ProfileProblem:
    """One axis over the plan horizon (see the module docstring).

    ``t0``/``p0``/``v0``: the start state (s, m, m/s); ``targets`` in time order; ``axis``: limits and
    stroke; ``spray_time``: s; ``tolerance``: m; ``dt``: grid step (s); ``control``: ``"acceleration"``
    (objective ∫a²) or ``"jerk"`` (objective ∫j²); ``stop_at_targets``: rest exactly at each target at the
    end of its spray window; ``max_move_s``: longest move in a long gap (``None``: use the whole gap);
    ``max_steps``: most control steps per move (a longer move gets proportionally longer steps; ``None``:
    always ``dt``, at a higher cost for long moves).
    """

    t0: float
    p0: float
    targets: tuple[Target, ...]
    axis: AxisLimits
    spray_time: float = 0.0
    v0: float = 0.0
    tolerance: float = DEFAULT_TOLERANCE
    dt: float = DEFAULT_DT
    control: str = "acceleration"
    stop_at_targets: bool = True
    max_move_s: float | None = DEFAULT_MAX_MOVE_S
    max_steps: int | None = DEFAULT_MAX_STEPS
    head: HeadId | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "targets", tuple(self.targets))
        for name in ("t0", "p0", "v0"):
            if not math.isfinite(getattr(self, name)):
                raise InvalidInputError(name, f"must be finite, got {getattr(self, name)!r}")
        if self.control not in CONTROLS:
            raise InvalidInputError("control", f"must be one of {', '.join(CONTROLS)}, got {self.control!r}")
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise InvalidInputError("dt", f"must be > 0 s, got {self.dt!r}")
        if not (math.isfinite(self.tolerance) and self.tolerance >= 0):
            raise InvalidInputError("tolerance", f"must be >= 0 m, got {self.tolerance!r}")
        if not (math.isfinite(self.spray_time) and self.spray_time >= 0):
            raise InvalidInputError("spray_time", f"must be >= 0 s, got {self.spray_time!r}")
        if self.max_steps is not None and not (isinstance(self.max_steps, int) and self.max_steps >= 2):
            raise InvalidInputError("max_steps", f"must be an integer >= 2 or None, got {self.max_steps!r}")
        if self.max_move_s is not None and not (math.isfinite(self.max_move_s) and self.max_move_s > 0):
            raise InvalidInputError("max_move_s", f"must be > 0 s or None, got {self.max_move_s!r}")
        lo, hi = self.axis.stroke_lo, self.axis.stroke_hi
        if not lo <= self.p0 <= hi:
            raise InvalidInputError("p0", f"must lie inside the stroke [{lo}, {hi}], got {self.p0}")
        t_prev = self.t0
        for k, tg in enumerate(self.targets):
            if not (math.isfinite(tg.t) and math.isfinite(tg.y) and math.isfinite(tg.v)):
                raise InvalidInputError(f"targets[{k}]", "t, y and v must be finite")
            if abs(tg.v) > self.axis.v_max:
                raise InvalidInputError(f"targets[{k}].v", f"must be within v_max {self.axis.v_max} m/s, got {tg.v}")
            if not lo <= tg.y <= hi:
                raise InvalidInputError(f"targets[{k}].y", f"must lie inside the stroke [{lo}, {hi}], got {tg.y}")
            if tg.t < t_prev - 1e-12:
                raise InvalidInputError(f"targets[{k}].t", f"targets must be in time order from t0, got {tg.t} "
                                                           f"after {t_prev}")
            t_prev = tg.t

    @property
    def a_ref(self) -> float:
        """Scale (m/s²) of the QP's normalised control."""
        return float(self.axis.a_max) if self.axis.a_max is not None else UNLIMITED_A_REF

    @property
    def t_end(self) -> float:
        """End of the last spray window (s), or ``t0`` without targets."""
        return self.targets[-1].t + self.spray_time if self.targets else self.t0

    @classmethod
    def for_route(cls, instance: Instance, route: Route, *, t0: float | None = None, p0: float | None = None,
                  v0: float = 0.0, **options: object) -> ProfileProblem:
        """The problem of one head's route: from rest at the head's ``y`` at ``t_free`` (defaults) through
        every weed of the route at its passing time ``t_ij = (x_j + d_i) / γ`` at its crossing speed — or, for a
        route of spray points (objective ``hits``: sprays, no weeds), through every spray point at ``(x + d_i) / γ``
        (its id: the first weed it hits)."""
        head = instance.heads[instance.head_index[route.head]]
        targets = []
        for k, wid in enumerate(route.weeds):
            w = instance.weeds[instance.weed_index[wid]]
            t = route.times[k] if route.times else (w.x + head.offset) / instance.robot_speed
            targets.append(Target(float(t), float(w.y), wid, float(route.speed_of(k))))
        if not route.weeds:
            for sp in route.sprays:
                t = (sp.x + head.offset) / instance.robot_speed
                targets.append(Target(float(t), float(sp.y), sp.covers[0] if sp.covers else None,
                                      float(sp.speed or 0.0)))
        return cls(
            t0=head.t_free if t0 is None else float(t0),
            p0=head.y if p0 is None else float(p0),
            v0=float(v0),
            targets=tuple(targets),
            axis=instance.axis,
            spray_time=instance.spray_time,
            head=route.head,
            **options,  # type: ignore[arg-type]
        )


# --------------------------------------------------------------------------- the moves (rest to rest)
@dataclass(frozen=True)
class Move:
    """The motion towards target ``index``: leave ``y_from`` at ``t_start`` (state ``v_from``) and be
    within the tolerance of ``y_to`` from ``t_arrive`` to ``t_end`` (rest exactly at ``y_to`` at ``t_end``);
    with ``v_to != 0`` (a crossing, DESIGN §15) run on the target's line at ``v_to`` instead, from
    :attr:`p_arrive` at ``t_arrive`` to :attr:`p_end` at ``t_end``.

    ``t_depart`` is when the previous spray ended (or ``t0``); the axis rests at ``y_from`` from
    ``t_depart`` to ``t_start`` (``t_start > t_depart`` only when the gap is longer than ``max_move_s``, and
    only from rest). A move from a crossing (``v_from != 0``) takes exactly ``t_arrive - t_depart``.
    """

    index: int
    t_depart: float
    t_start: float
    t_arrive: float
    t_end: float
    y_from: float
    y_to: float
    v_from: float = 0.0
    v_to: float = 0.0

    @property
    def distance(self) -> float:
        return abs(self.y_to - self.y_from)

    @property
    def p_arrive(self) -> float:
        """Where the nozzle is when the window opens (m): ``y_to - v_to·s/2``."""
        return self.y_to - 0.5 * self.v_to * (self.t_end - self.t_arrive)

    @property
    def p_end(self) -> float:
        """Where the nozzle is when the window closes (m): ``y_to + v_to·s/2`` (``y_to`` for a stop)."""
        return self.y_to + 0.5 * self.v_to * (self.t_end - self.t_arrive)

    @property
    def crossing(self) -> bool:
        """Does the move start or end moving (a fly-through transfer, DESIGN §15)?"""
        return self.v_from != 0.0 or self.v_to != 0.0


def moves(problem: ProfileProblem) -> list[Move]:
    """One :class:`Move` per target, in order (the parts of the problem with ``stop_at_targets``)."""
    out: list[Move] = []
    t_dep, y, v = problem.t0, problem.p0, problem.v0
    ax = problem.axis
    for k, tg in enumerate(problem.targets):
        gap = max(0.0, tg.t - t_dep)
        t_start = t_dep
        if problem.max_move_s is not None and v == 0.0:
            need = move_time_scalar(tg.y - y, ax.v_max, ax.a_max)
            if tg.v != 0.0:  # from rest to a crossing: any duration from the least one on (DESIGN §15)
                dist = tg.y - 0.5 * tg.v * problem.spray_time - y
                need = float(transfer_times(dist, 0.0, tg.v, ax.v_max, ax.a_max)[0])
            longest = max(problem.max_move_s, 1.5 * need)
            if gap > longest:
                t_start = tg.t - longest
        mv = Move(k, t_dep, t_start, tg.t, tg.t + problem.spray_time, y, tg.y, v, tg.v)
        out.append(mv)
        t_dep, y, v = mv.t_end, mv.p_end, tg.v
    return out


# --------------------------------------------------------------------------- grids
@dataclass
class Grid:
    """A QP's data on a grid of ``n`` steps (``n + 1`` nodes).

    ``t`` node times (s); ``h`` step lengths (s); ``p_lo/p_hi`` and ``v_lo/v_hi`` bounds at nodes 1..n
    (node 0 is the start state ``p0, v0, a0``); ``a_lo/a_hi`` the control's bounds: per step for
    acceleration control, per node 1..n (the acceleration state) for jerk control; ``window`` marks the
    nodes that lie in a spray window (diagnostics); ``move`` the :class:`Move` of a per-move grid.
    """

    t: np.ndarray
    h: np.ndarray
    p0: float
    v0: float
    a0: float
    p_lo: np.ndarray
    p_hi: np.ndarray
    v_lo: np.ndarray
    v_hi: np.ndarray
    a_lo: np.ndarray
    a_hi: np.ndarray
    control: str = "acceleration"
    window: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    move: Move | None = None

    @property
    def n(self) -> int:
        return int(self.h.size)


def step_bucket(n: int) -> int:
    """The number of steps a grid of at least ``n`` steps is given (even, from a small set of sizes), so
    that few distinct QP structures exist: 2, 4, …, 16, then multiples of 4 to 64, of 8 to 128, of 16 on."""
    if n <= 0:
        return 0
    for limit, step in ((16, 2), (64, 4), (128, 8)):
        if n <= limit:
            return int(math.ceil(n / step) * step)
    return int(math.ceil(n / 16) * 16)


def move_sizes(spray_time: float, dt: float = DEFAULT_DT, max_steps: int = DEFAULT_MAX_STEPS) -> list[int]:
    """Every step count :func:`move_grid` can give a move of a problem with this ``spray_time`` (s), ``dt`` (s) and
    ``max_steps`` (a problem without that cap has no bounded set): ``step_bucket`` steps to the window (capped as
    :func:`move_grid` caps them; none for a move in no time) plus the window's ``⌈spray_time/dt⌉``. A bounded,
    known set: the QP problems a control loop builds before it starts (DESIGN §17, "Long runs")."""
    w = int(math.ceil(spray_time / dt - 1e-9)) if spray_time > 1e-12 else 0
    cap = max(2, max_steps - max_steps % 2)
    steps = {step_bucket(m) for m in range(max_steps + 1)}
    return sorted({(cap if m > max_steps else m) + w for m in steps | {cap}} - {0})


def _limits(problem: ProfileProblem) -> tuple[float, float, float, float]:
    """Tightened (stroke_lo, stroke_hi, v_max, a_max) used inside the QP (``a_max`` may be inf)."""
    ax = problem.axis
    a = math.inf if ax.a_max is None else ax.a_max * (1 - LIMIT_MARGIN)
    return ax.stroke_lo + POSITION_MARGIN, ax.stroke_hi - POSITION_MARGIN, ax.v_max * (1 - LIMIT_MARGIN), a


def _jerk_room(problem: ProfileProblem, h: np.ndarray) -> float:
    """With a jerk control the velocity is quadratic within a step and can exceed its values at the nodes by
    at most ``a_max · h / 2``: the velocity bound at the nodes keeps that much room (m/s)."""
    if problem.control != "jerk" or problem.axis.a_max is None or h.size == 0:
        return 0.0
    return 0.5 * problem.axis.a_max * float(np.max(h))


def move_grid(problem: ProfileProblem, move: Move) -> Grid:
    """The per-move QP's grid: ``t_start`` → ``t_arrive`` in ``step_bucket(⌈T/dt⌉)`` equal steps (each at
    most ``dt``; at most ``max_steps`` of them, longer then), then the spray window in ``⌈s/dt⌉`` equal
    steps, rest exactly at ``y_to`` at the end."""
    lo, hi, vmax, amax = _limits(problem)
    # the margin keeps round-off inside the stroke, but never shuts out the move's own ends (a target at
    # the stroke's end would otherwise leave only a sliver of room: a needlessly hard QP)
    ends = (move.y_from, move.y_to, move.p_arrive, move.p_end)
    lo, hi = min(lo, *ends), max(hi, *ends)
    tol = max(0.0, problem.tolerance - POSITION_MARGIN)
    T = move.t_arrive - move.t_start
    m = step_bucket(int(math.ceil(T / problem.dt - 1e-9))) if T > 1e-12 else 0
    if problem.max_steps is not None and m > problem.max_steps:
        m = max(2, problem.max_steps - problem.max_steps % 2)
    w = int(math.ceil(problem.spray_time / problem.dt - 1e-9)) if problem.spray_time > 1e-12 else 0
    n = m + w
    h = np.concatenate([np.full(m, T / m if m else 0.0), np.full(w, problem.spray_time / w if w else 0.0)])
    t = move.t_start + np.concatenate([[0.0], np.cumsum(h)])
    if m:
        t[m] = move.t_arrive  # exact node times at the window's ends
    t[-1] = move.t_end if n else move.t_start
    p_lo = np.full(n + 1, lo)
    p_hi = np.full(n + 1, hi)
    window = np.zeros(n + 1, dtype=bool)
    window[m:] = True
    line = move.y_to + move.v_to * (t[m:] - 0.5 * (move.t_arrive + move.t_end))  # the nozzle's line (a stop: y_to)
    p_lo[m:] = np.maximum(lo, line - tol)
    p_hi[m:] = np.minimum(hi, line + tol)
    p_lo[-1] = p_hi[-1] = move.p_end
    vmax = vmax - _jerk_room(problem, h)
    v_lo = np.full(n + 1, -vmax)
    v_hi = np.full(n + 1, vmax)
    v_lo[-1] = v_hi[-1] = move.v_to
    n_a = n if problem.control == "acceleration" else n + 1
    a_lo = np.full(n_a, -amax)
    a_hi = np.full(n_a, amax)
    if problem.control == "jerk":
        a_lo[-1] = a_hi[-1] = 0.0  # at rest (or crossing at constant velocity), no acceleration
    if move.v_to != 0.0:  # a crossing: v_to at every window node, no acceleration through the window
        v_lo[m:] = v_hi[m:] = move.v_to
        a_lo[m:] = a_hi[m:] = 0.0  # the window's steps (acceleration control) or nodes (jerk control)
    return Grid(t, h, move.y_from, move.v_from, 0.0, p_lo, p_hi, v_lo, v_hi, a_lo, a_hi, problem.control,
                window, move)


def horizon_grid(problem: ProfileProblem) -> Grid:
    """The undivided problem's grid: ``t0`` to the last window's end in steps of ``dt``, with every window
    end inserted as a node (grid nodes closer than ``dt/4`` to one are dropped); the axis ends at rest.

    Needed when ``stop_at_targets`` is off (the moves are then coupled); with it on, the optimum equals the
    sum of the :func:`move_grid` problems (a test checks that).
    """
    lo, hi, vmax, amax = _limits(problem)
    tol = max(0.0, problem.tolerance - POSITION_MARGIN)
    s = problem.spray_time
    t_end = problem.t_end
    events = sorted({problem.t0, t_end, *(tg.t for tg in problem.targets), *(tg.t + s for tg in problem.targets)})
    uniform = problem.t0 + problem.dt * np.arange(0, int(math.floor((t_end - problem.t0) / problem.dt)) + 1)
    ev = np.asarray(events)
    keep = [x for x in uniform if np.min(np.abs(ev - x)) >= problem.dt / 4]
    t = np.unique(np.concatenate([ev, np.asarray(keep, dtype=float)]))
    t = t[np.concatenate([[True], np.diff(t) > 1e-9])]
    n = t.size - 1
    h = np.diff(t)
    vmax = vmax - _jerk_room(problem, h)
    p_lo = np.full(n + 1, lo)
    p_hi = np.full(n + 1, hi)
    v_lo = np.full(n + 1, -vmax)
    v_hi = np.full(n + 1, vmax)
    window = np.zeros(n + 1, dtype=bool)
    n_a = n if problem.control == "acceleration" else n + 1
    a_lo = np.full(n_a, -amax)
    a_hi = np.full(n_a, amax)
    for tg in problem.targets:
        inside = (t >= tg.t - 1e-9) & (t <= tg.t + s + 1e-9)
        window |= inside
        line = tg.y + tg.v * (t[inside] - tg.t - 0.5 * s)  # a crossing's line (DESIGN §15); a stop: y
        p_lo[inside] = np.maximum(p_lo[inside], np.maximum(lo, line - tol))
        p_hi[inside] = np.minimum(p_hi[inside], np.minimum(hi, line + tol))
        if tg.v != 0.0:  # crossed at v: v at every window node, no acceleration through the window
            v_lo[inside] = v_hi[inside] = tg.v
            k_in = np.nonzero(inside)[0]
            a_lo[k_in[:-1] if problem.control == "acceleration" else k_in] = 0.0
            a_hi[k_in[:-1] if problem.control == "acceleration" else k_in] = 0.0
        elif problem.stop_at_targets:
            k = int(np.argmin(np.abs(t - (tg.t + s))))
            p_lo[k] = p_hi[k] = tg.y
            v_lo[k] = v_hi[k] = 0.0
    if not problem.targets or problem.targets[-1].v == 0.0:  # after a last crossing the solver appends the brake
        v_lo[-1] = v_hi[-1] = 0.0
    if problem.control == "jerk":
        a_lo[-1] = a_hi[-1] = 0.0
    return Grid(t, h, problem.p0, problem.v0, 0.0, p_lo, p_hi, v_lo, v_hi, a_lo, a_hi, problem.control, window)


# --------------------------------------------------------------------------- the CasADi problem
def condensed(grid: Grid) -> dict[str, np.ndarray]:
    """The grid's dynamics as matrices of the per-step control ``c`` (m/s², or m/s³ for jerk control):
    ``P[1:] = P_off + LP @ c``, ``V[1:] = V_off + LV @ c`` (and ``A[1:] = A_off + LA @ c``), node 0 being the
    start state. Exact for a control constant over each step (see :class:`AxisQP`)."""
    h = grid.h
    n = h.size
    t = np.concatenate([[0.0], np.cumsum(h)])
    tk = t[1:, None]  # node k+1 (row), ...
    ti1 = t[None, 1:]  # ... step i ends at t[i+1] (column)
    hi = h[None, :]
    lower = np.tri(n, dtype=bool)  # step i influences node k+1 when i <= k
    dt_end = tk - ti1  # time from the end of step i to node k+1
    tau = t[1:]
    if grid.control == "acceleration":
        LV = np.where(lower, hi, 0.0)
        LP = np.where(lower, hi * dt_end + 0.5 * hi * hi, 0.0)
        out = {"LP": LP, "LV": LV, "P_off": grid.p0 + grid.v0 * tau, "V_off": np.full(n, grid.v0)}
    else:
        LA = np.where(lower, hi, 0.0)
        LV = np.where(lower, hi * dt_end + 0.5 * hi * hi, 0.0)
        LP = np.where(lower, 0.5 * hi * dt_end ** 2 + 0.5 * hi * hi * dt_end + hi ** 3 / 6.0, 0.0)
        out = {"LP": LP, "LV": LV, "LA": LA,
               "P_off": grid.p0 + grid.v0 * tau + 0.5 * grid.a0 * tau * tau,
               "V_off": grid.v0 + grid.a0 * tau, "A_off": np.full(n, grid.a0)}
    return out


class AxisQP:
    """The QP on a grid of ``n_steps`` steps as a ``casadi.Opti`` (conic) problem, every number a parameter.

    Condensed form: the only variables are the normalised controls ``u`` (``a / a_ref`` per step, or
    ``j / (a_ref / dt_ref)`` per step for jerk control); positions ``P``, velocities ``V`` (and
    accelerations ``A``) at nodes 1..n are affine in ``u`` through the exact dynamics over the steps ``h``
    (:func:`condensed` gives the matrices, which are parameters here):

    ``v[k+1] = v[k] + h a[k]``, ``p[k+1] = p[k] + h v[k] + h²/2 a[k]`` (acceleration control), or with a
    jerk ``j[k]``: ``a[k+1] = a[k] + h j``, ``v[k+1] = v[k] + h a[k] + h²/2 j``,
    ``p[k+1] = p[k] + h v[k] + h²/2 a[k] + h³/6 j``.

    Constraints: ``p_lo <= P <= p_hi``, ``v_lo <= V <= v_hi`` at nodes 1..n, the acceleration bounds (on
    ``u`` per step, or on ``A`` at nodes 1..n for jerk control). Objective ``Σ h u²`` (∫a² or ∫j², up to the
    constant factor ``u_ref²``). Load a :class:`Grid` with :meth:`assign`; choose a QP plugin on
    :attr:`opti` and solve it elsewhere.

    ``p_rows``/``v_rows`` keep only some nodes' position/velocity bounds (row ``k`` is node ``k + 1``): a
    *relaxation*. Its optimum is the full problem's whenever it keeps the bounds left out — which a solver
    can check from the solution (:func:`window_rows` gives the usual relaxation of a move).
    """

    def __init__(self, n_steps: int, control: str = "acceleration", a_ref: float = 10.0, dt_ref: float = DEFAULT_DT,
                 *, p_rows: Sequence[int] | None = None, v_rows: Sequence[int] | None = None):
        import casadi

        if n_steps < 1:
            raise InvalidInputError("n_steps", f"must be >= 1, got {n_steps}")
        if control not in CONTROLS:
            raise InvalidInputError("control", f"must be one of {', '.join(CONTROLS)}, got {control!r}")
        self.n = n = int(n_steps)
        self.control = control
        self.a_ref = float(a_ref)
        #: the control's scale: ``c = u_ref * u`` (m/s² or m/s³)
        self.u_ref = self.a_ref if control == "acceleration" else self.a_ref / dt_ref
        #: the nodes (1..n, as row indices 0..n-1) whose position / velocity bounds are constraints
        self.p_rows = np.arange(n) if p_rows is None else np.asarray(sorted(set(p_rows)), dtype=int)
        self.v_rows = np.arange(n) if v_rows is None else np.asarray(sorted(set(v_rows)), dtype=int)
        n_p, n_v = len(self.p_rows), len(self.v_rows)
        opti = casadi.Opti("conic")
        self.opti = opti
        self.u = opti.variable(n)
        self.h = opti.parameter(n)
        self.LP = opti.parameter(n_p, n)
        self.LV = opti.parameter(n_v, n)
        self.P_off = opti.parameter(n_p)
        self.V_off = opti.parameter(n_v)
        self.p_lo = opti.parameter(n_p)
        self.p_hi = opti.parameter(n_p)
        self.v_lo = opti.parameter(n_v)
        self.v_hi = opti.parameter(n_v)
        self.a_lo = opti.parameter(n)
        self.a_hi = opti.parameter(n)
        c = self.u * self.u_ref
        #: positions, velocities (and accelerations) at nodes 1..n as expressions of ``u``
        self.P = self.P_off + casadi.mtimes(self.LP, c)
        self.V = self.V_off + casadi.mtimes(self.LV, c)
        opti.subject_to(opti.bounded(self.p_lo, self.P, self.p_hi))
        opti.subject_to(opti.bounded(self.v_lo, self.V, self.v_hi))
        if control == "acceleration":
            self.A = c
            opti.subject_to(opti.bounded(self.a_lo / self.u_ref, self.u, self.a_hi / self.u_ref))
        else:
            self.LA = opti.parameter(n, n)
            self.A_off = opti.parameter(n)
            self.A = self.A_off + casadi.mtimes(self.LA, c)
            opti.subject_to(opti.bounded(self.a_lo, self.A, self.a_hi))
        self.objective = casadi.sum1(self.h * self.u * self.u)
        opti.minimize(self.objective)

    @property
    def parameters(self) -> list[Any]:
        """The parameters, in the order of :meth:`values`."""
        out = [self.h, self.LP, self.LV, self.P_off, self.V_off, self.p_lo, self.p_hi, self.v_lo, self.v_hi,
               self.a_lo, self.a_hi]
        if self.control == "jerk":
            out += [self.LA, self.A_off]
        return out

    def values(self, grid: Grid) -> list[np.ndarray]:
        """``grid``'s numbers for :attr:`parameters` (``grid.n`` must equal :attr:`n`)."""
        if grid.n != self.n or grid.control != self.control:
            raise InvalidInputError("grid", f"has {grid.n} {grid.control} steps, the QP {self.n} {self.control}")
        m = condensed(grid)
        a_lo, a_hi = (grid.a_lo, grid.a_hi) if self.control == "acceleration" else (grid.a_lo[1:], grid.a_hi[1:])
        pr, vr = self.p_rows, self.v_rows
        out = [grid.h, m["LP"][pr], m["LV"][vr], m["P_off"][pr], m["V_off"][vr], grid.p_lo[1:][pr],
               grid.p_hi[1:][pr], grid.v_lo[1:][vr], grid.v_hi[1:][vr], np.maximum(a_lo, -1e20),
               np.minimum(a_hi, 1e20)]
        if self.control == "jerk":
            out += [m["LA"], m["A_off"]]
        return out

    def assign(self, grid: Grid) -> None:
        """Load ``grid``'s numbers into the parameters (for ``opti.solve()``)."""
        for par, val in zip(self.parameters, self.values(grid), strict=True):
            self.opti.set_value(par, val)


def window_rows(grid: Grid) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """The relaxation of a move's QP that keeps only what binds in a typical move: the position bounds of the
    nodes in the spray window (and wherever they are tighter than the stroke) and the velocity bound where it
    is fixed (the rest at the end). Rows as for :class:`AxisQP` (row ``k`` is node ``k + 1``)."""
    lo, hi = grid.p_lo[1:], grid.p_hi[1:]
    stroke_lo, stroke_hi = float(np.min(grid.p_lo)), float(np.max(grid.p_hi))
    p_rows = tuple(int(k) for k in np.nonzero(grid.window[1:] | (lo > stroke_lo) | (hi < stroke_hi))[0])
    v_rows = tuple(int(k) for k in np.nonzero(grid.v_lo[1:] == grid.v_hi[1:])[0])
    return p_rows, v_rows


def integrate(grid: Grid, control_values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(p, v, a)`` at the grid's nodes from the control per step (m/s² or m/s³), exactly as the QP's
    dynamics. For acceleration control ``a[k]`` is the acceleration on ``[t[k], t[k+1])`` (``a[-1] = 0``)."""
    h = grid.h
    c = np.asarray(control_values, dtype=float)
    n = h.size
    p = np.empty(n + 1)
    v = np.empty(n + 1)
    a = np.zeros(n + 1)
    p[0], v[0], a[0] = grid.p0, grid.v0, grid.a0
    if grid.control == "acceleration":
        v[1:] = grid.v0 + np.cumsum(h * c)
        p[1:] = grid.p0 + np.cumsum(h * v[:-1] + 0.5 * h * h * c)
        a[:-1] = c
    else:
        a[1:] = grid.a0 + np.cumsum(h * c)
        v[1:] = grid.v0 + np.cumsum(h * a[:-1] + 0.5 * h * h * c)
        p[1:] = grid.p0 + np.cumsum(h * v[:-1] + 0.5 * h * h * a[:-1] + h ** 3 / 6.0 * c)
    return p, v, a
