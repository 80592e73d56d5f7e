"""The axis-profile QP solver: the CasADi QP of :mod:`bonnbot_opt.formulations.profile_problem` solved with
OSQP (default) or qpOASES through CasADi (never HiGHS: DESIGN §5).

Result: an :class:`~bonnbot_opt.formulations.axis_profile.AxisProfile` — samples ``t, p, v, a`` (numpy
arrays; s of plan time, m, m/s, m/s²; ``a[k]`` is the acceleration on ``[t[k], t[k+1])``), the
point-to-point :class:`~bonnbot_opt.formulations.axis_profile.ProfileSegment` list for a drive in
profile-position mode, ``method="qp"`` — or, when the QP has none, the reason why not. Falling back on the
analytic rest-to-rest profile is the motion stage's decision (:mod:`bonnbot_opt.motion.profile_solver`,
:mod:`bonnbot_opt.motion.analytic`), not this solver's.

How it stays fast and warm between control cycles:

* with ``stop_at_targets`` (the default) the QP splits exactly into one small QP per move, each on a
  grid of at most ``dt`` steps whose count comes from a small set of sizes; one ``casadi.Opti`` problem is
  built per size and kept, all data being parameters, so that OSQP starts from the last solution of that
  size (primal warm start) and qpOASES hot-starts from its last working set;
* each move is first solved as a relaxation that keeps only the bounds that bind in a typical move (the
  window, the rest at the end: :func:`~bonnbot_opt.formulations.profile_problem.window_rows`); when its
  optimum keeps every other bound it *is* the full QP's optimum, otherwise the full QP is solved;
* a move whose QP data equal one already solved (the same move seen again in the next cycle, shifted in
  time) reuses that solution (an LRU cache).

The solver checks its own output against the limits, stroke and windows (the same tolerances as
:mod:`bonnbot_opt.motion.profile_check`); a failed, inaccurate, or late QP gives the reason instead of a profile.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import logging
import math
import os
import sys
import threading
import time
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.formulations.axis_profile import AxisProfile, ProfileSegment
from bonnbot_opt.formulations.profile_problem import (
    DEFAULT_DT,
    AxisQP,
    Grid,
    Move,
    ProfileProblem,
    condensed,
    horizon_grid,
    integrate,
    move_grid,
    moves,
    window_rows,
)
from bonnbot_opt.kinematics import move_time_scalar
from bonnbot_opt.phases import evaluate_phases, rest_to_rest_phases, stop_phases

log = logging.getLogger(__name__)

BACKENDS = ("qpoases", "osqp")


def _clip_words(msg: str, n: int = 120) -> str:
    """The last ``n`` characters of a back-end's message, starting at a word (``…`` marks the cut)."""
    if len(msg) <= n:
        return msg
    tail = msg[-n:]
    cut = tail.find(" ")
    return "…" + (tail[cut + 1:] if 0 <= cut < len(tail) - 1 else tail)
_Rows = tuple[tuple[int, ...], tuple[int, ...]]  # a relaxation: (p_rows, v_rows), see window_rows
DEFAULT_BACKEND = "osqp"
#: Default time budget (s) for one axis profile; past it the solver falls back.
DEFAULT_BUDGET_S = 0.1
#: Profile-position segments of a QP profile arrive up to this much (s) before the window, slack allowing.
PP_ARRIVAL_MARGIN_S = 0.02
#: Self-check tolerances (the independent check uses the same): relative on v and a, absolute (m) on positions.
REL_TOL = 1e-6
ABS_A_TOL = 1e-6
POS_TOL = 1e-7
STROKE_TOL = 1e-9
#: Solved moves remembered (LRU). A move is met again only while it stays in the horizon (the next cycles, shifted in
#: time): replaying the 41 610 look-ups of a 2-minute soak (4 heads, λ = 20) through LRUs of each size, 128 entries
#: hit as often as an unbounded cache (93.3 %), 32 lose 0.5 points; 256 leaves room for 8 heads, at ~0.2 MB. The
#: old 2048 bought no hit and took minutes of a real-time soak to fill (~2 MiB of its rss growth, DESIGN §17).
DEFAULT_CACHE_SIZE = 256


class ProfileSolveError(InvalidInputError):
    """A profile problem the solver cannot even fall back on (malformed input)."""


# --------------------------------------------------------------------------- helpers
def sample_times(t0: float, t1: float, dt: float, events: Sequence[float], min_gap: float = 1e-4) -> np.ndarray:
    """Uniform times every ``dt`` from ``t0`` to ``t1`` with ``events`` inserted; grid times closer than
    ``dt/4`` to an event and events closer than ``min_gap`` to each other are dropped."""
    ev = np.unique(np.asarray([e for e in events if t0 - 1e-12 <= e <= t1 + 1e-12] + [t0, t1], dtype=float))
    keep = [ev[0]]
    for e in ev[1:]:
        if e - keep[-1] >= min_gap:
            keep.append(e)
        elif e == ev[-1]:
            keep[-1] = e  # the end time wins
    ev = np.asarray(keep)
    n = int(math.floor((t1 - t0) / dt + 1e-9))
    grid = t0 + dt * np.arange(n + 1)
    if ev.size:
        pos = np.clip(np.searchsorted(ev, grid), 1, ev.size - 1) if ev.size > 1 else np.zeros(grid.size, dtype=int)
        near = np.minimum(np.abs(grid - ev[pos]), np.abs(grid - ev[np.maximum(pos - 1, 0)]))
        grid = grid[near >= dt / 4]
    return np.unique(np.concatenate([ev, grid]))


def pp_segment(move: Move, v_max: float, a_max: float | None, margin_s: float = PP_ARRIVAL_MARGIN_S,
               stretch: bool = True) -> ProfileSegment | None:
    """The profile-position set-point for ``move``: bang-bang (``v_max``, ``a_max``) from ``t_start``, or with
    ``stretch`` the trapezoid of least acceleration that still arrives ``margin_s`` before the window
    (bang-bang when there is no slack). ``None`` when the move has no distance, or starts or ends moving (a
    fly-through crossing, DESIGN §15: profile position stops at each set-point, so no segment can express it)."""
    d = move.distance
    if d <= 1e-12 or move.crossing:
        return None
    if a_max is None:
        return ProfileSegment(move.t_start, move.y_to, v_max, math.inf)
    tau = move_time_scalar(d, v_max, a_max)
    T = move.t_arrive - move.t_start
    t_eff = max(tau, T - margin_s)
    if not stretch or t_eff <= tau * (1 + 1e-9):
        return ProfileSegment(move.t_start, move.y_to, v_max, a_max)
    if 2 * d / t_eff <= v_max:  # triangle reaching 2d/T at mid-move
        a = 4 * d / (t_eff * t_eff)
        v = min(v_max, 2 * d / t_eff * (1 + 1e-9))
    else:  # trapezoid at v_max
        a = v_max / (t_eff - d / v_max)
        v = v_max
    return ProfileSegment(move.t_start, move.y_to, v, min(a, a_max))


def _rest_profile(problem: ProfileProblem, method: str, backend: str, elapsed: float) -> AxisProfile:
    t = np.array([problem.t0])
    return AxisProfile(t, np.array([problem.p0]), np.array([0.0]), np.array([0.0]), (), method, problem.head,
                       (), (), problem.spray_time, problem.tolerance, "", backend, elapsed, {"moves": 0})


def _analytic_move(problem: ProfileProblem, mv: Move) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Samples ``(t, p, v, a)`` from ``mv.t_start`` to ``mv.t_end`` of the time-optimal rest-to-rest move of ``mv``
    (then at rest at ``y_to``): the analytic profile's motion for this move, as the placeholder part of a QP profile
    (``defer_after``)."""
    ax = problem.axis
    phases = rest_to_rest_phases(mv.y_from, mv.y_to, mv.t_start, ax.v_max, ax.a_max)
    events = [mv.t_start, mv.t_arrive, mv.t_end] + [e for ph in phases for e in (ph.t0, ph.t1)]
    t = sample_times(mv.t_start, mv.t_end, problem.dt, events)
    p, v, a = evaluate_phases(phases, mv.y_from, t)
    if ax.a_max is None:
        a = np.zeros_like(p)
    p[-1], v[-1], a[-1] = mv.y_to, 0.0, 0.0
    return t, p, v, a


def _with_brake(problem: ProfileProblem, t: np.ndarray, p: np.ndarray, v: np.ndarray,
                a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The samples with the brake to rest at ``a_max`` after a last target crossed at ``v != 0`` (DESIGN §15)
    appended (sampled every ``dt``); unchanged otherwise (``a_max = None``: the velocity drops at once)."""
    ax = problem.axis
    if not problem.targets or problem.targets[-1].v == 0.0 or ax.a_max is None or t.size == 0:
        if problem.targets and problem.targets[-1].v != 0.0 and v.size:
            v = v.copy()
            v[-1] = 0.0
        return t, p, v, a
    phases = stop_phases(float(p[-1]), float(v[-1]), float(t[-1]), ax.a_max)
    tb = sample_times(float(t[-1]), phases[-1].t1, problem.dt, [phases[-1].t1])[1:]
    pb, vb, ab = evaluate_phases(phases, float(p[-1]), tb)
    a = a.copy()
    a[-1] = phases[0].a
    pb[-1], vb[-1], ab[-1] = phases[-1].p1, 0.0, 0.0
    return np.concatenate([t, tb]), np.concatenate([p, pb]), np.concatenate([v, vb]), np.concatenate([a, ab])


def _exact_end(grid: Grid, c: np.ndarray) -> np.ndarray:
    """The controls with the least-norm correction that puts the end state exactly where the grid fixes it
    (an iterative solver stops within its tolerance, ~1e-10 m; the next move starts from the exact rest)."""
    fixed = []
    p, v, a = integrate(grid, c)
    m = condensed(grid)
    if grid.p_lo[-1] == grid.p_hi[-1]:
        fixed.append((m["LP"][-1], p[-1] - grid.p_lo[-1]))
    if grid.v_lo[-1] == grid.v_hi[-1]:
        fixed.append((m["LV"][-1], v[-1] - grid.v_lo[-1]))
    if grid.control == "jerk" and grid.a_lo[-1] == grid.a_hi[-1]:
        fixed.append((m["LA"][-1], a[-1] - grid.a_lo[-1]))
    if not fixed:
        return c
    A = np.vstack([row for row, _ in fixed])
    r = np.array([res for _, res in fixed])
    if not np.all(np.abs(r) < 1e-6):  # not round-off: leave it to the check
        return c
    try:
        corrected: np.ndarray = c - A.T @ np.linalg.solve(A @ A.T, r)
        return corrected
    except np.linalg.LinAlgError:
        return c


def _self_check(grid: Grid, p: np.ndarray, v: np.ndarray, a: np.ndarray, v_max: float, a_max: float | None,
                stroke: tuple[float, float] | None = None) -> str:
    """Empty string when the integrated QP solution keeps the grid's bounds (with the check tolerances) and
    the ``stroke`` (within :data:`STROKE_TOL`, as the independent check)."""
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and np.all(np.isfinite(a))):
        return "non-finite solution"
    if stroke is not None and (np.min(p) < stroke[0] - STROKE_TOL or np.max(p) > stroke[1] + STROKE_TOL):
        return f"stroke left by {max(stroke[0] - np.min(p), np.max(p) - stroke[1]):.3g} m"
    if np.any(p[1:] < grid.p_lo[1:] - POS_TOL) or np.any(p[1:] > grid.p_hi[1:] + POS_TOL):
        k = int(np.argmax(np.maximum(grid.p_lo[1:] - p[1:], p[1:] - grid.p_hi[1:]))) + 1
        return f"position bound broken at t={grid.t[k]:.4f} s by {max(grid.p_lo[k] - p[k], p[k] - grid.p_hi[k]):.3g} m"
    if np.max(np.abs(v)) > v_max * (1 + REL_TOL):
        return f"velocity {np.max(np.abs(v)):.6g} m/s over v_max"
    if a_max is not None and np.max(np.abs(a)) > a_max * (1 + REL_TOL) + ABS_A_TOL:
        return f"acceleration {np.max(np.abs(a)):.6g} m/s² over a_max"
    if grid.v_lo[-1] == grid.v_hi[-1] and abs(v[-1] - grid.v_lo[-1]) > 1e-9:
        return f"end velocity {v[-1]:.3g} m/s, not at rest"
    if grid.p_lo[-1] == grid.p_hi[-1] and abs(p[-1] - grid.p_lo[-1]) > 1e-10:
        return f"end position off by {p[-1] - grid.p_lo[-1]:.3g} m"
    return ""


# --------------------------------------------------------------------------- the solver
class QPProfileSolver:
    """Solves the QP of :class:`ProfileProblem` s; keeps its CasADi problems (one per grid size) warm between calls.

    ``backend``: ``"osqp"`` (ADMM, polished; default, the faster here) or ``"qpoases"`` (active set);
    ``budget_s``: default time budget per profile (s); ``cache_size``: solved moves remembered;
    ``backend_options``: extra CasADi plugin options; ``rescue``: the backend that retries a move this one
    gives up on (``"auto"``: qpOASES behind OSQP, none behind qpOASES). Not thread-safe across concurrent calls (a lock
    serialises them).
    """

    def __init__(self, backend: str = DEFAULT_BACKEND, *, budget_s: float | None = DEFAULT_BUDGET_S,
                 cache_size: int = DEFAULT_CACHE_SIZE, backend_options: dict[str, Any] | None = None,
                 rescue: str | None = "auto") -> None:
        if backend not in BACKENDS:
            raise InvalidInputError("backend", f"must be one of {', '.join(BACKENDS)}, got {backend!r} "
                                    "(HiGHS through CasADi is not allowed: DESIGN §5)")
        if budget_s is not None and not budget_s >= 0:
            raise InvalidInputError("budget_s", f"must be >= 0 s or None, got {budget_s!r}")
        self.backend = backend
        self.budget_s = budget_s
        self.cache_size = int(cache_size)
        self.backend_options = dict(backend_options or {})
        if rescue == "auto":
            rescue = "qpoases" if backend == "osqp" else None
        if rescue is not None and rescue not in BACKENDS:
            raise InvalidInputError("rescue", f"must be one of {', '.join(BACKENDS)} or None, got {rescue!r}")
        #: the backend asked when this one gives up on a move (OSQP's infeasibility test can misfire on a
        #: feasible but nearly degenerate move; qpOASES, an active-set method, settles it)
        self._rescue = type(self)(rescue, budget_s=None, cache_size=0, rescue=None) if rescue else None
        self._qps: dict[tuple[Any, ...], tuple[AxisQP, Any]] = {}
        self._warm: dict[tuple[Any, ...], np.ndarray] = {}
        self._called: set[tuple[Any, ...]] = set()
        self._solutions: OrderedDict[bytes, np.ndarray] = OrderedDict()
        self._lock = threading.RLock()
        #: Counters: QP solves, cache hits, problems built; ``fallbacks``: counted by the caller that falls back.
        self.counters = {"qp_solves": 0, "qp_failures": 0, "cache_hits": 0, "fallbacks": 0, "structures": 0,
                         "late_structures": 0, "profiles": 0}
        self._warmed = False

    def held(self) -> dict[str, int]:
        """What the solver keeps between calls (its rescue's included): ``structures`` (CasADi problems built),
        ``late_structures`` (built after :meth:`warm_up`), ``solutions`` (cached moves), ``warm`` (warm starts).
        Each is bounded once warmed up: by the warm-up's sizes and ``cache_size`` (DESIGN §17, "Long runs")."""
        with self._lock:
            out = {"structures": len(self._qps), "late_structures": self.counters["late_structures"],
                   "solutions": len(self._solutions), "warm": len(self._warm)}
            if self._rescue is not None:
                for k, v in self._rescue.held().items():
                    out[k] += v
            return out

    # -- CasADi problems ----------------------------------------------------------------------------
    def _plugin_options(self, n: int) -> dict[str, Any]:
        if self.backend == "qpoases":
            opts: dict[str, Any] = {"printLevel": "none", "error_on_fail": False, "nWSR": 20 * n + 200}
        else:
            opts = {"error_on_fail": False, "warm_start_primal": True, "warm_start_dual": False,
                    "osqp": {"verbose": False, "scaling": 0, "polish": True, "eps_abs": 1e-9, "eps_rel": 1e-9,
                             "max_iter": 20000}}
        opts.update(self.backend_options)
        return opts

    def qp(self, n: int, control: str, a_ref: float, rows: _Rows | None = None) -> AxisQP:
        """The kept :class:`AxisQP` for ``n`` steps (built, with its plugin, on first use); ``rows``:
        ``(p_rows, v_rows)`` of a relaxation, ``None`` for the full problem."""
        return self._entry(n, control, a_ref, rows)[0]

    def _entry(self, n: int, control: str, a_ref: float, rows: _Rows | None = None) -> tuple[AxisQP, Any]:
        key = (n, control, a_ref, rows)
        entry = self._qps.get(key)
        if entry is None:
            p_rows, v_rows = rows if rows is not None else (None, None)
            qp = AxisQP(n, control, a_ref, p_rows=p_rows, v_rows=v_rows)
            qp.opti.solver(self.backend, self._plugin_options(n))
            # one CasADi function per size: parameters and the warm start in, the controls out
            with _c_stdout_silenced(self.backend == "qpoases"):
                fn = qp.opti.to_function(f"axis_qp_{control}_{n}", [*qp.parameters, qp.u], [qp.u])
            entry = self._qps[key] = (qp, fn)
            self.counters["structures"] += 1
            if self._warmed:
                self.counters["late_structures"] += 1
                log.warning("%s profile QP of %d %s steps (%s) built after the warm-up", self.backend, n, control,
                            "full" if rows is None else "relaxation")
        return entry

    def warm_up(self, sizes: Sequence[int], control: str = "acceleration", a_ref: float = 10.0,
                spray_steps: int = 3, *, crossing: bool = False) -> None:
        """Build the problems of moves with these step counts (``spray_steps`` of them in the window) now and solve
        each once (at rest: the back-end allocates its workspace on a problem's first solve), so that a control
        loop's first cycles are fast and its memory is set before it starts; ``crossing``: those of moves to a
        crossing too (the velocity fixed through the window, DESIGN §15). A problem built later counts in
        ``counters["late_structures"]`` and is logged: a size the caller's set missed, or a full QP (its own or the
        rescue's), built only when a relaxation fails — none was in 5 simulated and 2.5 emulated soak minutes
        (DESIGN §17, "Long runs"), so they are not built ahead (~19 MiB and 1.5 s for the 21 sizes; ~90 ms and
        0.6–2.8 MiB each when one is built in a cycle)."""
        with self._lock:
            self._warmed = False  # (a second warm-up's problems are not late)
            for n in sizes:
                n = int(n)
                w = min(spray_steps, n - 1)
                rows = (tuple(range(n - w - 1, n)), (n - 1,))
                for r in ((rows, (rows[0], rows[0])) if crossing else (rows,)):
                    self._prime((n, control, a_ref, r))
            self._warmed = True
            if self._rescue is not None:
                self._rescue._warmed = True

    def _prime(self, key: tuple[Any, ...]) -> None:
        """Build the problem of ``key`` and solve it once on a grid at rest (``u = 0`` keeps every bound)."""
        n, control, a_ref, rows = key
        qp, fn = self._entry(n, control, a_ref, rows)
        if key in self._called:
            return
        h = np.full(n, DEFAULT_DT)
        n_a = n if control == "acceleration" else n + 1
        grid = Grid(np.concatenate([[0.0], np.cumsum(h)]), h, 0.0, 0.0, 0.0, np.full(n + 1, -1.0), np.full(n + 1, 1.0),
                    np.full(n + 1, -1.0), np.full(n + 1, 1.0), np.full(n_a, -a_ref), np.full(n_a, a_ref), control)
        with _c_stdout_silenced(True):
            self._called.add(key)
            fn(*qp.values(grid), np.zeros(n))

    def _solve_grid(self, grid: Grid, a_ref: float, rows: _Rows | None = None) -> tuple[np.ndarray | None, str]:
        """Control values per step (m/s² or m/s³) of the grid's QP (or of its relaxation ``rows``), or
        ``None`` and why not."""
        qp, fn = self._entry(grid.n, grid.control, a_ref, rows)
        key = (grid.n, grid.control, a_ref, rows)
        warm = self._warm.get(key)
        if warm is None:
            warm = np.zeros(grid.n)
        try:
            with _c_stdout_silenced(key not in self._called):
                self._called.add(key)
                u = np.asarray(fn(*qp.values(grid), warm), dtype=float).reshape(-1)
        except RuntimeError as exc:  # CasADi raises when the plugin reports failure
            self.counters["qp_failures"] += 1
            msg = " ".join(str(exc).split())
            return None, f"{self.backend} found no solution ({_clip_words(msg)})"
        self.counters["qp_solves"] += 1
        if not np.all(np.isfinite(u)):
            return None, f"{self.backend} returned a non-finite solution"
        return u * qp.u_ref, ""

    def _checked(self, grid: Grid, a_ref: float, rows: _Rows | None, axis: Any
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | str:
        """Solve, make the end state exact, integrate and check; the controls and ``(p, v, a)``, or why not.
        Only a solution that passes becomes the next warm start of its problem size."""
        c, why = self._solve_grid(grid, a_ref, rows)
        if c is None:
            return why
        c = _exact_end(grid, c)
        p, v, a = integrate(grid, c)
        why = _self_check(grid, p, v, a, axis.v_max, axis.a_max, (axis.stroke_lo, axis.stroke_hi))
        if why:
            return why
        self._warm[(grid.n, grid.control, a_ref, rows)] = c / self._entry(grid.n, grid.control, a_ref, rows)[0].u_ref
        return c, p, v, a

    # -- the public entry ---------------------------------------------------------------------------
    def solve_qp(self, problem: ProfileProblem, *, budget_s: float | None = -1.0,
                 defer_after: float | None = None, defer_budget_s: float = 0.0) -> AxisProfile | str:
        """The QP's :class:`AxisProfile` for ``problem`` when it solves within the budget, else why not (a failed,
        inaccurate or late solve, or an exception: a solver bug must not stop the machine). ``budget_s=-1``: the
        solver's default; ``None``: unlimited.

        ``defer_after`` (s, plan time; ``stop_at_targets`` only): a move that starts at or after it and whose QP
        is not in the cache gets its analytic rest-to-rest motion instead (a *placeholder*, counted in
        ``stats["deferred_moves"]``, their indices in ``stats["deferred"]``) once this call has spent
        ``defer_budget_s`` (s; 0: at once), so that a control loop can answer in time and solve that QP in a later
        cycle, before the move is due. Moves before ``defer_after`` are always the QP's."""
        budget = self.budget_s if budget_s == -1.0 else budget_s
        t_clock = time.perf_counter()
        with self._lock:
            self.counters["profiles"] += 1
            if not problem.targets:
                return _rest_profile(problem, "qp", self.backend, time.perf_counter() - t_clock)
            try:
                prof = self._solve_qp(problem, t_clock, budget, defer_after, defer_budget_s)
            except Exception as exc:  # a solver bug must not stop the machine: say why, the caller falls back
                log.warning("profile QP failed with an exception: %s", exc)
                return f"{type(exc).__name__}: {exc}"
            if isinstance(prof, AxisProfile):
                prof.solve_time_s = time.perf_counter() - t_clock
            return prof

    def _solve_qp(self, problem: ProfileProblem, t_clock: float, budget: float | None,
                  defer_after: float | None = None, defer_budget_s: float = 0.0) -> AxisProfile | str:
        ax = problem.axis
        if problem.stop_at_targets:
            parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
            mv_list = moves(problem)
            hits = solves = full = rescued = 0
            deferred: list[int] = []
            for mv in mv_list:
                if budget is not None and time.perf_counter() - t_clock > budget:
                    return f"time budget {budget * 1e3:.3g} ms exceeded after {len(parts)} of {len(mv_list)} moves"
                grid = move_grid(problem, mv)
                if grid.n == 0:
                    if abs(mv.p_end - mv.y_from) > 1e-12 or mv.v_from != 0.0 or mv.v_to != 0.0:
                        return f"target {mv.index} needs a move in no time"
                    parts.append((grid.t, grid.p_lo.copy(), np.zeros(1), np.zeros(1)))
                    continue
                key = self._key(grid, problem.a_ref)
                c = self._solutions.get(key)
                if c is not None:
                    self._solutions.move_to_end(key)
                    hits += 1
                    p, v, a = integrate(grid, c)
                elif (defer_after is not None and mv.t_start >= defer_after and not mv.crossing
                      and time.perf_counter() - t_clock >= defer_budget_s):
                    deferred.append(mv.index)
                    parts.append(_analytic_move(problem, mv))
                    continue
                else:
                    # the relaxation first (only the window's bounds and the rest at the end); its optimum is
                    # the full QP's when it keeps every other bound, else the full QP is solved
                    solves += 1
                    res = self._checked(grid, problem.a_ref, window_rows(grid), ax)
                    if isinstance(res, str):
                        full += 1
                        res = self._checked(grid, problem.a_ref, None, ax)
                    if isinstance(res, str) and self._rescue is not None:
                        # an iterative solver can give up on a hard but feasible move: ask the other one
                        rescued += 1
                        first = res
                        res = self._rescue._checked(grid, problem.a_ref, None, ax)
                        if isinstance(res, str):  # both said why: the default back-end first
                            res = f"{self.backend}: {first}; rescue: {res}"
                    if isinstance(res, str):
                        return f"move to target {mv.index}: {res}"
                    c, p, v, a = res
                if key not in self._solutions:
                    self._solutions[key] = c
                    while len(self._solutions) > self.cache_size:
                        self._solutions.popitem(last=False)
                p[-1], v[-1] = mv.p_end, mv.v_to
                parts.append((grid.t, p, v, a))
            self.counters["cache_hits"] += hits
            t, p, v, a = self._assemble(problem, mv_list, parts)
            stats = {"moves": len(mv_list), "qp_solves": solves, "full_qp_solves": full, "rescued": rescued,
                     "cache_hits": hits, "deferred_moves": len(deferred), "deferred": tuple(deferred)}
        else:
            mv_list = moves(replace(problem, max_move_s=None))
            grid = horizon_grid(problem)
            res = self._checked(grid, problem.a_ref, None, ax)
            if isinstance(res, str) and self._rescue is not None:
                first = res
                res = self._rescue._checked(grid, problem.a_ref, None, ax)
                if isinstance(res, str):
                    res = f"{self.backend}: {first}; rescue: {res}"
            if isinstance(res, str):
                return res
            t, (_, p, v, a) = grid.t, res
            stats = {"moves": len(mv_list), "qp_solves": 1, "grid_steps": grid.n}
        t, p, v, a = _with_brake(problem, t, p, v, a)
        if budget is not None and time.perf_counter() - t_clock > budget:
            return f"time budget {budget * 1e3:.3g} ms exceeded"
        segs = tuple(s for s in (pp_segment(mv, ax.v_max, ax.a_max) for mv in mv_list) if s is not None)
        return AxisProfile(t, p, v, a, segs, "qp", problem.head, problem.targets, tuple(mv_list), problem.spray_time,
                           problem.tolerance, "", self.backend, 0.0, stats)

    @staticmethod
    def _key(grid: Grid, a_ref: float) -> bytes:
        data = np.concatenate([[grid.n, a_ref, grid.p0, grid.v0, grid.a0], grid.h, grid.p_lo, grid.p_hi, grid.v_lo,
                               grid.v_hi, np.clip(grid.a_lo, -1e20, 1e20), np.clip(grid.a_hi, -1e20, 1e20)])
        return hashlib.blake2b(np.round(data, 12).tobytes() + grid.control.encode(), digest_size=16).digest()

    @staticmethod
    def _assemble(problem: ProfileProblem, mv_list: list[Move],
                  parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]) -> tuple[np.ndarray, ...]:
        """Concatenate the moves' samples, with rest samples every ``dt`` where the axis waits."""
        ts: list[np.ndarray] = []
        ps: list[np.ndarray] = []
        vs: list[np.ndarray] = []
        as_: list[np.ndarray] = []
        t_prev = problem.t0
        y_prev = problem.p0
        for mv, (t, p, v, a) in zip(mv_list, parts, strict=True):
            if t[0] > t_prev + 1e-12:  # a rest at y_prev from t_prev to the move's start
                tr = sample_times(t_prev, t[0], problem.dt, [])
                tr = tr[1:-1] if ts else tr[:-1]
                ts.append(tr)
                ps.append(np.full(tr.size, y_prev))
                vs.append(np.zeros(tr.size))
                as_.append(np.zeros(tr.size))
            elif ts:  # the previous part's last node is this part's first
                ts[-1], ps[-1], vs[-1], as_[-1] = ts[-1][:-1], ps[-1][:-1], vs[-1][:-1], as_[-1][:-1]
            ts.append(t)
            ps.append(p)
            vs.append(v)
            as_.append(a)
            t_prev, y_prev = float(t[-1]), mv.p_end
        return np.concatenate(ts), np.concatenate(ps), np.concatenate(vs), np.concatenate(as_)


@contextlib.contextmanager
def _c_stdout_silenced(active: bool = True) -> Iterator[None]:
    """qpOASES prints a copyright banner on stdout (from C++) whenever one of its solvers is created and
    first initialised; send the C-level stdout to /dev/null meanwhile, so that CLI output (JSON) stays clean.
    Only used when a new problem size is first built and solved."""
    if not active:
        yield
        return
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no usable fd 1
        saved = None
    try:
        # CasADi routes its plugins' output through Python's sys.stdout, qpOASES itself may write to fd 1
        with open(os.devnull, "w") as null, contextlib.redirect_stdout(io.StringIO()):
            if saved is not None:
                os.dup2(null.fileno(), 1)
            yield
    finally:
        if saved is not None:
            os.dup2(saved, 1)
            os.close(saved)
