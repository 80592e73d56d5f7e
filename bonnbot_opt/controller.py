"""The plug-in intervention controller: weed detections + robot pose → plans → axis profiles → drives and valves.

A robot's control loop calls :meth:`InterventionController.step` once per cycle (e.g. at the camera's rate)
with the weeds detected in the **world frame** and the robot **pose** ``(x, y, yaw)`` (m, m, rad; yaw
counter-clockwise from the world ``x`` axis). No ROS here: a ROS 2 node wraps this object; time comes from
an injectable clock (default ``time.monotonic``, which the dryve driver and the valve banks use too).

Frames. Robot frame: ``x`` forward, ``y`` to the left (REP 103), origin at the pose. The tool frame of the
formal core (DESIGN §1): a weed's ``x`` is its distance ahead of the first axis, ``x_tool = x_robot - tool_x``;
its ``y`` runs along the stroke, ``y_tool = y_robot - tool_y0`` (``tool_y0``: where the stroke's zero end
lies in the robot frame, e.g. ``-0.65`` for a 1.3 m stroke centred on the robot).

Each cycle (``now`` = the clock at the call, plan time 0):

1. the target map takes the detections: one with a known id, or within ``merge_radius_m`` of a target, is
   that target seen again (a pending target takes the new position; a committed, sprayed or aborted one
   keeps its own, so a camera may report a weed in every frame without it being sprayed twice); otherwise
   it is a new target;
2. health: every axis's statusword and its follow thread; a fault, a lost connection or the loss of enable
   (DI7) trips the controller (below) and nothing else happens;
3. committed targets whose spray has ended become ``sprayed``; pending targets behind the last head ``missed``;
   sprayed and missed targets more than ``forget_behind_m`` behind the last head leave the map (no camera sees
   them again; :meth:`InterventionController.counts` keeps counting them), so a long run's map stays small;
4. commitments: a head is busy with its *committed* targets (their move has started or starts within
   ``commit_horizon_s``); it rests at the last one's ``y`` from the end of its spray (``t_free``, at least
   ``deadline_s`` from now: a new profile cannot act sooner);
5. the robot-frame :class:`~bonnbot_opt.model.Instance` of the pending targets within ``horizon_m`` is
   planned (assignment + routes, :func:`bonnbot_opt.plan`), and each head's route gets an axis profile (QP
   with the analytic fallback) within what is left of ``deadline_s``; a cycle that overruns its deadline
   is dropped (reported) and changes nothing. A move that starts more than ``commit_horizon_s + quick_lead_s``
   ahead and whose QP is not cached yet gets its analytic motion as a placeholder once the cycle has spent
   ``refine_budget_s`` on such moves — at once in a *quick* cycle (``step(..., quick=True)``, e.g. the one a
   new detection triggers) — and a later cycle solves its QP, long before the move can be committed (a
   committed move is always the QP's, or its documented fallback);
6. targets whose move starts within ``commit_horizon_s`` are committed: their sprays are scheduled on the
   :class:`~bonnbot_opt.hardware.valves.ValveBank` (which compensates the valve latency) and each head's
   committed profile-position segments (or cyclic-synchronous samples) are sent to its axis when they
   changed. Only committed motion reaches a drive: if the loop stalls, the heads wait at their last target.

Spray re-timing (``retime_margin_s = m``, ``retime_late_s = l``; off when both are 0). A committed spray's time
comes from the pose and speed of the cycle that committed it, up to a second before it; a newer estimate may move
the weed's passing time by some milliseconds (speed error, the estimate's corrections). Every cycle re-times each
committed spray whose valve has not opened yet to the passing time the current pose and speed predict, within
what the committed motion allows: the head is over the weed from the start of the planned window until it leaves
for its next committed target. With ``m > 0`` each target is planned with a window ``m`` longer on both sides (the
formal problem's ``spray_time`` is ``spray_time + 2m``, its passing time ``m`` earlier): a spray may then move up
to ``m`` earlier and ``m`` later at no risk; ``l`` lets it move up to ``l`` later still while the head waits there
anyway (the head's next move, if not committed yet, is then planned from the later spray's end).
Defaults ``m = 0``, ``l = 0.03 s``: moving later costs nothing where timing is exact (the same hits with true
poses), while a margin lengthens every window the planner must fit (m = 5 ms cost 0–2 of ~60 hits, 20 ms cost 5);
with the default 4 cm GNSS model ``l`` raised the hits of 15 simulated runs from 644 to 677 (issue 6's note).

The commanded motion (:meth:`InterventionController.commanded`): each cycle's profile of a head starts where
its committed motion ends, so the motion at time ``t`` is that of the last profile starting at or before
``t`` — the latest entirely (committed, then planned), an earlier one up to the end of what was committed
from it (its planned rest was replaced). :attr:`InterventionController.revision` counts the changes of that
motion: a cycle whose profile of a head equals the one before (the same motion from its start on) keeps it.

Trip (any fault): all valves closed and pending sprays cancelled, every axis stopped at once (its follow
cancelled, then a CiA 402 quick stop: the drive brakes with its quick-stop deceleration; ``halt`` where an
axis has no quick stop), committed targets aborted; :attr:`InterventionController.fault` says why. It stays
tripped until :meth:`InterventionController.reset` (fault reset, enable, homing if needed) succeeds.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Any, Protocol

import numpy as np

from bonnbot_opt.errors import BonnbotError, InvalidInputError
from bonnbot_opt.formulations.axis_profile import (
    DEFAULT_DT,
    DEFAULT_MAX_STEPS,
    DEFAULT_TOLERANCE,
    ProfileProblem,
    rest_to_rest_phases,
    step_bucket,
)
from bonnbot_opt.hardware.dryve import cia402
from bonnbot_opt.model import AxisLimits, Head, HeadId, Instance, Weed
from bonnbot_opt.planner import plan as plan_instance
from bonnbot_opt.solvers.profile import AxisProfile, ProfileSegment, ProfileSolver, analytic_profile

log = logging.getLogger(__name__)


class ControllerFaultError(BonnbotError, RuntimeError):
    """The controller is tripped (or a reset failed); the message says why."""


class ControllerState(StrEnum):
    """``idle`` (not started), ``running``, ``faulted`` (tripped: valves closed, axes halted)."""

    IDLE = "idle"
    RUNNING = "running"
    FAULTED = "faulted"

    def __str__(self) -> str:
        return self.value


class AxisPort(Protocol):
    """What the controller needs from an axis (:class:`bonnbot_opt.hardware.dryve.Axis` has it all)."""

    def statusword(self) -> int: ...
    def follow(self, profile: Any, *, t0: float | None = None, mode: str | None = None, wait: bool = True,
               **kwargs: Any) -> Any: ...
    def halt(self) -> None: ...
    def quick_stop(self) -> None: ...
    def position(self) -> float: ...
    def enable(self) -> Any: ...
    def fault_reset(self) -> Any: ...
    def home(self, **kwargs: Any) -> None: ...


# --------------------------------------------------------------------------- configuration and records
@dataclass(frozen=True)
class ControllerConfig:
    """Platform and behaviour (SI units; defaults: BonnBot-I, DESIGN §4).

    ``head_offsets``: each head's axis distance behind the first axis (m); head ``i`` drives axis ``i`` and
    valve ``i``. ``head_ids``: ids in the instance (default ``0..H-1``). ``axis``: stroke and limits.
    ``spray_time``: valve on-time (s). ``robot_speed``: nominal γ (m/s; :meth:`InterventionController.step`
    may pass a measured one). ``tool_x``/``tool_y0``: see the module docstring (m). ``assign``/``solver``:
    planner choices. ``profile_method``: ``"qp"`` or ``"analytic"``; ``profile_backend``: ``"osqp"`` or
    ``"qpoases"``; ``tolerance``: nozzle tolerance of the profiles (m). ``commit_horizon_s``; ``deadline_s``
    (planning + profiles, per cycle); ``horizon_m``: farthest target planned, ahead of the first axis.
    ``merge_radius_m``. ``axis_mode``: ``"pp"`` (profile-position segments) or ``"csp"`` (cyclic
    synchronous samples); ``csp_start_tolerance_m``: how far the axis may be from the samples when they are
    re-sent mid-move (m). ``min_pulse_s``: shortest valve pulse (used when ``spray_time`` is 0).
    ``quick_lead_s``: in a quick cycle, moves starting later than ``commit_horizon_s + quick_lead_s`` (s) from
    now may get an analytic placeholder (module docstring, step 5); ``forget_behind_m``: how far (m) behind the
    last head a sprayed or missed target leaves the map; ``refine_budget_s``: how long (s) a full cycle
    may spend on such moves' QPs before it defers the rest (5 ms: short enough not to hold up the next quick
    cycle; at 15 Hz that is 75 ms of QPs a second, some 15–30 moves, against ~8 new moves a second at λ = 20).
    ``retime_margin_s``: how far (s) a committed spray may be re-timed each way, planned into every window;
    ``retime_late_s``: how much later still (s) while the head waits over the weed anyway (module docstring;
    both 0: never re-timed).
    """

    head_offsets: tuple[float, ...] = (0.0, 0.12, 0.24, 0.36)
    head_ids: tuple[HeadId, ...] | None = None
    axis: AxisLimits = field(default_factory=AxisLimits)
    spray_time: float = 0.011
    robot_speed: float = 0.5
    tool_x: float = 0.0
    tool_y0: float = -0.65
    assign: str = "joint"
    solver: str | None = None
    profile_method: str = "qp"
    profile_backend: str = "osqp"
    tolerance: float = DEFAULT_TOLERANCE
    commit_horizon_s: float = 0.15
    deadline_s: float = 0.05
    horizon_m: float = 2.5
    merge_radius_m: float = 0.01
    axis_mode: str = "pp"
    min_pulse_s: float = 0.005
    csp_start_tolerance_m: float = 0.05
    quick_lead_s: float = 0.1
    forget_behind_m: float = 1.0
    refine_budget_s: float = 0.005
    retime_margin_s: float = 0.0
    retime_late_s: float = 0.03

    def __post_init__(self) -> None:
        object.__setattr__(self, "head_offsets", tuple(float(d) for d in self.head_offsets))
        if not self.head_offsets or any(not (math.isfinite(d) and d >= 0) for d in self.head_offsets):
            raise InvalidInputError("head_offsets", "need at least one head, offsets >= 0 m")
        if self.head_ids is not None:
            ids = tuple(self.head_ids)
            object.__setattr__(self, "head_ids", ids)
            if len(ids) != len(self.head_offsets) or len(set(ids)) != len(ids):
                raise InvalidInputError("head_ids", "must be unique, one per head offset")
        for name in ("robot_speed", "commit_horizon_s", "deadline_s", "horizon_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InvalidInputError(name, f"must be > 0, got {v!r}")
        if not (math.isfinite(self.retime_margin_s) and 0 <= self.retime_margin_s <= 0.5):
            raise InvalidInputError("retime_margin_s", f"must be in [0, 0.5] s, got {self.retime_margin_s!r}")
        if not (math.isfinite(self.retime_late_s) and 0 <= self.retime_late_s <= 0.5):
            raise InvalidInputError("retime_late_s", f"must be in [0, 0.5] s, got {self.retime_late_s!r}")
        if not (self.forget_behind_m >= 0):  # inf: never forget
            raise InvalidInputError("forget_behind_m", f"must be >= 0 m, got {self.forget_behind_m!r}")
        if not (math.isfinite(self.refine_budget_s) and self.refine_budget_s >= 0):
            raise InvalidInputError("refine_budget_s", f"must be >= 0 s, got {self.refine_budget_s!r}")
        if not (math.isfinite(self.quick_lead_s) and self.quick_lead_s >= 0):
            raise InvalidInputError("quick_lead_s", f"must be >= 0 s, got {self.quick_lead_s!r}")
        if self.deadline_s >= self.commit_horizon_s:
            raise InvalidInputError("deadline_s", f"must be shorter than commit_horizon_s ({self.commit_horizon_s} s)"
                                    f", got {self.deadline_s}")
        if self.profile_method not in ("qp", "analytic"):
            raise InvalidInputError("profile_method", f"must be 'qp' or 'analytic', got {self.profile_method!r}")
        if self.axis_mode not in ("pp", "csp"):
            raise InvalidInputError("axis_mode", f"must be 'pp' or 'csp', got {self.axis_mode!r}")
        if self.axis.a_max is None and self.axis_mode == "csp":
            raise InvalidInputError("axis.a_max", "cyclic synchronous following needs a finite a_max")

    @property
    def ids(self) -> tuple[HeadId, ...]:
        return self.head_ids if self.head_ids is not None else tuple(range(len(self.head_offsets)))

    @property
    def pulse_s(self) -> float:
        """One spray's valve pulse (s): ``max(spray_time, min_pulse_s)``."""
        return max(self.spray_time, self.min_pulse_s)

    @property
    def plan_spray_time(self) -> float:
        """The spray window the planner and the profiles are given (s): ``spray_time + 2·retime_margin_s``."""
        return self.spray_time + 2.0 * self.retime_margin_s


@dataclass(frozen=True)
class Detection:
    """A weed seen in the world frame (m). ``id``: the tracker's id, if it has one."""

    x: float
    y: float
    id: Any = None


@dataclass
class TargetRecord:
    """One weed of the target map. ``x, y``: world frame (m). ``status``: ``pending``, ``committed``,
    ``sprayed`` (its spray window has passed), ``missed`` (passed unplanned) or ``aborted`` (by a trip).
    ``head``: the head it was committed to; ``t_spray``: when its spray starts (clock s); ``y_tool``: the
    stroke position aimed at (m)."""

    id: Any
    x: float
    y: float
    status: str = "pending"
    head: HeadId | None = None
    t_spray: float | None = None
    y_tool: float | None = None
    seen: int = 1


@dataclass
class CycleReport:
    """What one :meth:`InterventionController.step` did. ``t``: clock (s); durations in s."""

    t: float
    state: str
    elapsed_s: float = 0.0
    plan_s: float = 0.0
    profile_s: float = 0.0
    candidates: int = 0
    planned: int = 0
    committed: list[Any] = field(default_factory=list)
    sent: int = 0
    overrun: bool = False
    fallbacks: int = 0
    deferred: int = 0
    retimed: int = 0
    fault: str | None = None


@dataclass
class _Commit:
    target: Any
    y: float
    t_start: float  # move start (clock s)
    t_arrive: float  # the planned window's start (the spray's earliest start)
    t_end: float  # the planned window's end; at rest at y until then
    t_nominal: float = math.nan  # the spray's planned start (the window's middle less half the spray)
    t_spray: float = math.nan  # its scheduled start (re-timed: module docstring, "Spray re-timing")
    ticket: Any = None  # the valve bank's ticket of the scheduled pulse


@dataclass
class _HeadState:
    index: int
    id: HeadId
    offset: float
    rest_y: float = 0.0  # where the head rests when it has no committed target (m)
    committed: list[_Commit] = field(default_factory=list)
    committed_segments: list[tuple[ProfileSegment, float]] = field(default_factory=list)  # (segment, arrival)
    committed_t: np.ndarray = field(default_factory=lambda: np.zeros(0))  # committed samples (clock s, m)
    committed_p: np.ndarray = field(default_factory=lambda: np.zeros(0))
    planned: list[ProfileSegment] = field(default_factory=list)  # the last plan's uncommitted part (not sent)
    handle: Any = None
    sent_key: tuple = ()
    profile: AxisProfile | None = None  # the latest profile (clock times) = pieces[-1]
    pieces: list[AxisProfile] = field(default_factory=list)  # the commanded motion (module docstring)
    cuts: list[float] = field(default_factory=list)  # per piece: the end of the motion committed from it
    origin_y: float = 0.0  # the commanded position before the first piece (m)
    commit_end: float = -math.inf  # the end of the last committed spray (clock s)

    def drop_commitments(self) -> None:
        """Forget the committed targets, the plan and the commanded motion (a trip or a reset)."""
        self.committed.clear()
        self.committed_segments.clear()
        self.planned = []
        self.pieces, self.cuts, self.profile, self.commit_end = [], [], None, -math.inf


@dataclass
class _FollowProfile:
    """What :meth:`Axis.follow` is given: segments (profile position) or samples (cyclic synchronous)."""

    segments: list[ProfileSegment] | None = None
    t: np.ndarray | None = None
    p: np.ndarray | None = None


# --------------------------------------------------------------------------- the controller
class InterventionController:
    """See the module docstring. ``axes[i]`` and valve ``i`` belong to head ``i``.

    ``valves``: a :class:`~bonnbot_opt.hardware.valves.ValveBank` with at least as many valves as heads;
    ``clock``: monotonic seconds (the clock of the valve bank and of the axes' follow threads too);
    ``profile_solver``: a :class:`~bonnbot_opt.solvers.profile.ProfileSolver` (default: a new one).
    """

    def __init__(self, axes: Sequence[AxisPort], valves: Any, config: ControllerConfig | None = None, *,
                 clock: Callable[[], float] = time.monotonic, profile_solver: ProfileSolver | None = None) -> None:
        self.config = config or ControllerConfig()
        n = len(self.config.head_offsets)
        if len(axes) != n:
            raise InvalidInputError("axes", f"need one axis per head ({n}), got {len(axes)}")
        if getattr(valves, "n", n) < n:
            raise InvalidInputError("valves", f"need one valve per head ({n}), the bank has {valves.n}")
        self.axes = list(axes)
        self.valves = valves
        self.clock = clock
        self.solver = profile_solver or ProfileSolver(self.config.profile_backend)
        self.heads = [_HeadState(i, hid, d) for i, (hid, d) in
                      enumerate(zip(self.config.ids, self.config.head_offsets, strict=True))]
        self.targets: dict[Any, TargetRecord] = {}
        self.state = ControllerState.IDLE
        self.fault: str | None = None
        #: ``(clock s, reason)`` of every trip.
        self.faults: list[tuple[float, str]] = []
        self.pose: tuple[float, float, float] | None = None
        self.last_plan: Any = None
        self.last_report: CycleReport | None = None
        self.cycles = 0
        #: Counts the changes of the commanded motion (:meth:`commanded`); unchanged, so is the motion.
        self.revision = 0
        self._next_id = 0
        self._cell = max(self.config.merge_radius_m, 1e-3)  # the target map's grid index: cell → target ids
        self._index: dict[tuple[int, int], list[Any]] = {}
        #: Targets the map forgot (``forget_behind_m``), by their last status.
        self.forgotten: dict[str, int] = {"sprayed": 0, "missed": 0}

    # -- lifetime -----------------------------------------------------------------------------------
    def start(self, *, home: bool = True, home_speed_mps: float = 0.5, warm_up: bool = True) -> None:
        """Enable (and home, if not homed) every axis, read where the heads are, build the QP problems of every
        size a move can have (so that the first cycles meet their deadline); then RUNNING."""
        self._bring_up(home=home, home_speed_mps=home_speed_mps)
        if warm_up and self.config.profile_method == "qp":
            st = self.config.plan_spray_time
            w = int(math.ceil(st / DEFAULT_DT - 1e-9)) if st > 1e-12 else 0
            sizes = sorted({step_bucket(m) + w for m in range(1, DEFAULT_MAX_STEPS + 1)})
            a = self.config.axis.a_max
            self.solver.warm_up(sizes, "acceleration", float(a) if a is not None else 10.0)
        if warm_up:  # the planner's first call pays for lazy imports (OR-Tools): not in a cycle
            inst = Instance(self.config.robot_speed, self.config.axis, self.config.plan_spray_time,
                            (Head(self.heads[0].id, self.config.axis.stroke_lo, 0.0, 0.0),),
                            (Weed(0, 1.0, self.config.axis.stroke_lo),))
            plan_instance(inst, assign=self.config.assign, solver=self.config.solver)
        self.state = ControllerState.RUNNING
        self.fault = None
        log.info("intervention controller running: %d heads", len(self.heads))

    def _bring_up(self, *, home: bool, home_speed_mps: float) -> None:
        for i, axis in enumerate(self.axes):
            try:
                if int(axis.statusword()) & cia402.SW_FAULT:
                    axis.fault_reset()
                axis.enable()
                if home and not getattr(axis, "homed", True):
                    a = self.config.axis.a_max
                    axis.home(speed_mps=home_speed_mps, acceleration_mps2=5.0 if a is None else min(5.0, float(a)))
                self.heads[i].rest_y = self.heads[i].origin_y = self._clamp_y(float(axis.position()))
            except Exception as exc:
                raise ControllerFaultError(f"axis {i}: bring-up failed: {type(exc).__name__}: {exc}") from exc

    def _clamp_y(self, y: float) -> float:
        ax = self.config.axis
        return min(max(y, ax.stroke_lo), ax.stroke_hi)

    def reset(self, *, home_speed_mps: float = 0.5) -> None:
        """Leave the tripped state: fault reset where needed, enable, home if not homed, read the heads'
        positions. Raises :class:`ControllerFaultError` (and stays tripped) if that fails."""
        if self.state is ControllerState.RUNNING:
            return
        try:
            self._wait_standstill()
            self._bring_up(home=True, home_speed_mps=home_speed_mps)
        except ControllerFaultError as exc:
            self.fault = str(exc)
            self.state = ControllerState.FAULTED
            raise
        for h in self.heads:
            h.drop_commitments()
            h.committed_t = h.committed_p = np.zeros(0)
            h.handle = None
            h.sent_key = ()
        self.revision += 1
        for rec in self.targets.values():
            if rec.status == "aborted":
                rec.status, rec.head, rec.t_spray, rec.y_tool = "pending", None, None, None
        log.info("intervention controller reset (was: %s)", self.fault)
        self.fault = None
        self.state = ControllerState.RUNNING

    def _wait_standstill(self, timeout_s: float = 1.0, poll_s: float = 0.02) -> None:
        """Wait (real time, at most ``timeout_s``) until no axis that answers still moves, so that the heads'
        rest positions read at reset are where they stay (a quick stop takes up to ``v/a_max``)."""
        deadline = time.monotonic() + timeout_s
        last: list[float | None] = []
        for axis in self.axes:
            try:
                last.append(float(axis.position()))
            except Exception:
                last.append(None)
        while time.monotonic() < deadline:
            time.sleep(poll_s)
            moving = False
            for i, axis in enumerate(self.axes):
                if last[i] is None:
                    continue
                try:
                    p = float(axis.position())
                except Exception:
                    continue
                moving |= abs(p - last[i]) > 1e-6
                last[i] = p
            if not moving:
                return

    def shutdown(self) -> None:
        """Close every valve, stop every axis (best effort); state IDLE."""
        self._stop_everything()
        self.state = ControllerState.IDLE

    # -- the target map -----------------------------------------------------------------------------
    def add_detections(self, detections: Iterable[Any]) -> None:
        """Merge detections (``Detection``, ``(x, y)`` or ``(id, x, y)``; world frame, m) into the map: one with
        a known id, or within ``merge_radius_m`` of a target (the nearest), is that target seen again — a
        pending target takes its position, any other keeps its own; the rest become new pending targets."""
        for det in detections:
            d = _as_detection(det)
            rec = self.targets.get(d.id) if d.id is not None else None
            if rec is None and d.id is None:
                rec = self.match(d.x, d.y)
            if rec is not None:
                if rec.status == "pending":
                    self._unindex(rec)
                    rec.x, rec.y = float(d.x), float(d.y)
                    self._reindex(rec)
                rec.seen += 1
                continue
            tid = d.id
            if tid is None:
                tid = f"t{self._next_id}"
                self._next_id += 1
            rec = TargetRecord(tid, float(d.x), float(d.y))
            self.targets[tid] = rec
            self._reindex(rec)

    def match(self, x: float, y: float) -> TargetRecord | None:
        """The target of the map nearest to world ``(x, y)`` (m) within ``merge_radius_m``, or ``None``."""
        r2 = self.config.merge_radius_m ** 2
        cx, cy = int(math.floor(x / self._cell)), int(math.floor(y / self._cell))
        best, best_d2 = None, math.inf
        for i in (cx - 1, cx, cx + 1):
            for j in (cy - 1, cy, cy + 1):
                for tid in self._index.get((i, j), ()):
                    rec = self.targets[tid]
                    d2 = (rec.x - x) ** 2 + (rec.y - y) ** 2
                    if d2 <= r2 and d2 < best_d2:
                        best, best_d2 = rec, d2
        return best

    def _key(self, rec: TargetRecord) -> tuple[int, int]:
        return int(math.floor(rec.x / self._cell)), int(math.floor(rec.y / self._cell))

    def _reindex(self, rec: TargetRecord) -> None:
        self._index.setdefault(self._key(rec), []).append(rec.id)

    def _unindex(self, rec: TargetRecord) -> None:
        cell = self._index.get(self._key(rec))
        if cell is not None:
            cell.remove(rec.id)

    def to_tool(self, x: Any, y: Any, pose: tuple[float, float, float] | None = None) -> tuple[Any, Any]:
        """World ``(x, y)`` → tool frame ``(x_tool, y_tool)`` (m) at ``pose`` (default: the last one)."""
        px, py, yaw = pose if pose is not None else (self.pose or (0.0, 0.0, 0.0))
        dx, dy = np.asarray(x, dtype=float) - px, np.asarray(y, dtype=float) - py
        c, s = math.cos(yaw), math.sin(yaw)
        return c * dx + s * dy - self.config.tool_x, -s * dx + c * dy - self.config.tool_y0

    def counts(self) -> dict[str, int]:
        """How many targets there were in each status (those the map forgot included)."""
        out = {"pending": 0, "committed": 0, "sprayed": 0, "missed": 0, "aborted": 0}
        for k, v in self.forgotten.items():
            out[k] += v
        for rec in self.targets.values():
            out[rec.status] = out.get(rec.status, 0) + 1
        return out

    # -- the cycle ----------------------------------------------------------------------------------
    def step(self, detections: Iterable[Any], pose: tuple[float, float, float], *, now: float | None = None,
             speed: float | None = None, quick: bool = False) -> CycleReport:
        """One control cycle (see the module docstring). ``pose``: world ``(x, y, yaw)`` (m, m, rad) at
        ``now`` (default: the clock); ``speed``: the measured forward speed (m/s; default the configured);
        ``quick``: answer sooner, leaving far moves' QPs to the next full cycle (module docstring, step 5)."""
        now = self.clock() if now is None else float(now)
        t_clock = time.perf_counter()
        self.cycles += 1
        self.pose = (float(pose[0]), float(pose[1]), float(pose[2]))
        self.add_detections(detections)
        rep = CycleReport(now, str(self.state))
        self.last_report = rep
        if self.state is not ControllerState.RUNNING:
            rep.fault = self.fault
            return rep
        why = self._health()
        if why:
            self.trip(why, now=now)
            rep.state, rep.fault = str(self.state), self.fault
            rep.elapsed_s = time.perf_counter() - t_clock
            return rep
        gamma = self.config.robot_speed if speed is None else float(speed)
        if not (math.isfinite(gamma) and gamma > 0):
            raise InvalidInputError("speed", f"must be > 0 m/s, got {speed!r}")
        self._retire(now)
        if self.config.retime_margin_s > 0 or self.config.retime_late_s > 0:
            rep.retimed = self._retime(now, gamma)
        inst, ids = self._instance(now, gamma)
        rep.candidates = len(inst.weeds)
        try:
            plan = plan_instance(inst, assign=self.config.assign, solver=self.config.solver)
        except Exception as exc:  # keep what is committed; nothing new this cycle
            log.warning("planning failed, nothing new committed this cycle: %s", exc)
            plan = None
        rep.plan_s = time.perf_counter() - t_clock
        new: dict[int, AxisProfile] = {}
        defer = self.config.commit_horizon_s + self.config.quick_lead_s
        t_refine = time.perf_counter() + (0.0 if quick else self.config.refine_budget_s)  # far QPs until then
        if plan is not None:
            self.last_plan = plan
            rep.planned = plan.sprayed
            routes = {r.head: r for r in plan.routes if r.weeds}
            left_heads = sum(1 for h in self.heads if h.id in routes)
            for h in self.heads:
                route = routes.get(h.id)
                if route is None:
                    hd = inst.heads[h.index]
                    new[h.index] = analytic_profile(ProfileProblem(hd.t_free, hd.y, (), inst.axis, inst.spray_time,
                                                                   head=h.id), method="qp")
                    continue
                problem = ProfileProblem.for_route(inst, route, tolerance=self.config.tolerance)
                if self.config.profile_method == "analytic":
                    prof = analytic_profile(problem, "analytic profiles configured")
                else:
                    left = self.config.deadline_s - (time.perf_counter() - t_clock)
                    prof = self.solver.solve(problem, budget_s=max(0.0, left) / max(1, left_heads),
                                             defer_after=defer, defer_budget_s=t_refine - time.perf_counter())
                    rep.fallbacks += int(prof.method == "fallback")
                    rep.deferred += int(prof.stats.get("deferred_moves", 0))
                left_heads -= 1
                new[h.index] = prof
        rep.elapsed_s = time.perf_counter() - t_clock
        rep.profile_s = rep.elapsed_s - rep.plan_s
        if rep.elapsed_s > self.config.deadline_s:
            rep.overrun = True
            for h in self.heads:
                h.planned = []
            log.warning("cycle overran its deadline (%.1f ms > %.1f ms): plan dropped", rep.elapsed_s * 1e3,
                        self.config.deadline_s * 1e3)
            return rep
        for h in self.heads:
            prof = new.get(h.index)
            if prof is not None:
                prof = prof.shifted(now)
                rep.committed += self._commit(h, prof, now, ids)
                self._record_motion(h, prof, now)
        try:
            rep.sent = self._send(now)
        except Exception as exc:
            self.trip(f"sending profiles failed: {type(exc).__name__}: {exc}", now=now)
            rep.state, rep.fault = str(self.state), self.fault
        rep.elapsed_s = time.perf_counter() - t_clock
        return rep

    def _retire(self, now: float) -> None:
        """Committed targets whose spray ended → sprayed; pending targets behind the last head → missed."""
        for h in self.heads:
            while h.committed and h.committed[0].t_end <= now:
                c = h.committed.pop(0)
                rec = self.targets.get(c.target)
                if rec is not None and rec.status == "committed":
                    rec.status = "sprayed"
                h.rest_y = c.y
            h.committed_segments = [(s, ta) for s, ta in h.committed_segments if ta > now - 5.0]
            if h.committed_t.size:
                keep = h.committed_t >= now - 1.0
                keep[-1] = True
                h.committed_t, h.committed_p = h.committed_t[keep], h.committed_p[keep]
        last = max(h.offset for h in self.heads)
        pend = [rec for rec in self.targets.values() if rec.status == "pending"]
        if pend:
            xs, _ = self.to_tool(np.array([r.x for r in pend]), np.array([r.y for r in pend]))
            for rec, x in zip(pend, np.atleast_1d(xs), strict=True):
                if x < -last - 0.05:
                    rec.status = "missed"
        done = [rec for rec in self.targets.values() if rec.status in ("sprayed", "missed")]
        if done and math.isfinite(self.config.forget_behind_m):
            xs, _ = self.to_tool(np.array([r.x for r in done]), np.array([r.y for r in done]))
            for rec, x in zip(done, np.atleast_1d(xs), strict=True):
                if x < -last - self.config.forget_behind_m:
                    self._unindex(rec)
                    del self.targets[rec.id]
                    self.forgotten[rec.status] += 1

    def _instance(self, now: float, gamma: float) -> tuple[Instance, list[Any]]:
        """The robot-frame instance of the pending targets at plan time ``now`` (and their map ids)."""
        cfg = self.config
        heads = []
        for h in self.heads:
            if h.committed:
                y, t_free = h.committed[-1].y, h.committed[-1].t_end - now
            else:
                y, t_free = h.rest_y, 0.0
            heads.append(Head(h.id, self._clamp_y(y), h.offset, max(t_free, cfg.deadline_s)))
        pend = [rec for rec in self.targets.values() if rec.status == "pending"]
        weeds: list[Weed] = []
        ids: list[Any] = []
        early = cfg.retime_margin_s * gamma  # the window opens this much (m) before the weed passes
        if pend:
            xs, ys = self.to_tool(np.array([r.x for r in pend]), np.array([r.y for r in pend]))
            x_min = -max(h.offset for h in self.heads)
            for rec, x, y in zip(pend, np.atleast_1d(xs), np.atleast_1d(ys), strict=True):
                if x_min <= x <= cfg.horizon_m:
                    weeds.append(Weed(len(ids), float(x) - early, float(y)))
                    ids.append(rec.id)
        return Instance(gamma, cfg.axis, cfg.plan_spray_time, tuple(heads), tuple(weeds)), ids

    def _retime(self, now: float, gamma: float) -> int:
        """Move each committed spray whose valve has not opened to the passing time the current pose and speed
        predict, within what the committed motion allows (module docstring); returns how many moved."""
        cfg = self.config
        m, late = cfg.retime_margin_s, cfg.retime_late_s
        pulse = cfg.pulse_s
        guard = getattr(self.valves, "latency_s", 0.0) + 1e-3  # an open command due this soon is left alone
        moved = 0
        for h in self.heads:
            for k, c in enumerate(h.committed):
                if c.ticket is None or c.t_spray - guard <= now:
                    continue
                rec = self.targets.get(c.target)
                if rec is None or rec.status != "committed":
                    continue
                x, _ = self.to_tool(rec.x, rec.y)
                t_pass = now + (float(x) + h.offset) / gamma
                leave = h.committed[k + 1].t_start if k + 1 < len(h.committed) else math.inf  # the head's next move
                hi = min(c.t_nominal + m + late, leave - pulse)
                t_new = min(max(t_pass, c.t_arrive), max(hi, c.t_arrive))
                if abs(t_new - c.t_spray) < 2e-4 or t_new - guard <= now:
                    continue
                cancel = getattr(self.valves, "cancel", None)
                if cancel is None or not cancel(c.ticket):
                    c.ticket = None  # its open command went out meanwhile (or cannot be taken back): it stays
                    continue
                c.ticket = self.valves.schedule(h.index, t_new, t_new + pulse)
                c.t_spray = rec.t_spray = t_new
                if t_new + pulse > c.t_end:  # later than planned: the head stays (its next move is not committed)
                    c.t_end = t_new + pulse
                    h.commit_end = max(h.commit_end, c.t_end)
                moved += 1
        return moved

    def _commit(self, h: _HeadState, prof: AxisProfile, now: float, ids: list[Any]) -> list[Any]:
        """Commit the targets of ``prof`` (clock times) whose move starts within the horizon and schedule their
        sprays; the rest is the head's planned, uncommitted part."""
        horizon = now + self.config.commit_horizon_s
        pulse = self.config.pulse_s
        done: list[Any] = []
        k_cut = 0
        for k, mv in enumerate(prof.moves):
            if mv.t_start >= horizon:
                break
            tg = prof.targets[k]
            tid = ids[int(tg.id)]
            rec = self.targets[tid]
            t_spray = tg.t + self.config.retime_margin_s  # the window's middle
            t_end = tg.t + self.config.plan_spray_time
            rec.status, rec.head, rec.t_spray, rec.y_tool = "committed", h.id, t_spray, tg.y
            ticket = self.valves.schedule(h.index, t_spray, t_spray + pulse)
            h.committed.append(_Commit(tid, tg.y, mv.t_start, tg.t, t_end, t_spray, t_spray, ticket))
            h.commit_end = max(h.commit_end, t_end)
            done.append(tid)
            k_cut = k + 1
        by_start = {round(s.t_start, 9): s for s in prof.segments}
        for mv in prof.moves[:k_cut]:
            seg = by_start.get(round(mv.t_start, 9))
            if seg is not None:
                h.committed_segments.append((seg, mv.t_arrive))
        h.planned = [s for s in prof.segments if s.t_start >= horizon]
        t_cut = prof.moves[k_cut - 1].t_end if k_cut else prof.t_start
        cut = prof.t <= t_cut + 1e-12
        if cut.any():
            keep = h.committed_t < prof.t[0] - 1e-9
            h.committed_t = np.concatenate([h.committed_t[keep], prof.t[cut]])
            h.committed_p = np.concatenate([h.committed_p[keep], prof.p[cut]])
        return done

    def _record_motion(self, h: _HeadState, prof: AxisProfile, now: float) -> None:
        """Make ``prof`` (clock times) the head's latest piece of commanded motion, unless the latest piece
        already moves the same from ``prof``'s start on (then only its committed end advances)."""
        if h.pieces and _same_motion(h.pieces[-1], prof):
            h.cuts[-1] = max(h.cuts[-1], min(h.commit_end, float(h.pieces[-1].t[-1])))
        else:
            h.pieces.append(prof)
            h.cuts.append(max(float(prof.t[0]), h.commit_end))
            self.revision += 1
        while len(h.pieces) > 1 and float(h.pieces[1].t[0]) <= now - 0.1:  # superseded before now
            h.pieces.pop(0)
            h.cuts.pop(0)
        h.profile = h.pieces[-1]

    # -- what is commanded --------------------------------------------------------------------------
    def commanded(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Commanded ``(p, v, a)`` of every head (heads × len(t); m in stroke coordinates, m/s, m/s²) at clock
        times ``t`` (s, increasing): what the axes are told to do, committed and planned (module docstring)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        n = len(self.heads)
        P = np.empty((n, t.size))
        V = np.zeros((n, t.size))
        A = np.zeros((n, t.size))
        for i, h in enumerate(self.heads):
            P[i] = h.origin_y
            if not h.pieces:
                continue
            starts = np.array([float(pr.t[0]) for pr in h.pieces])
            which = np.searchsorted(starts, t, side="right") - 1  # the last profile starting at or before t
            last = len(h.pieces) - 1
            for k in np.unique(which[which >= 0]).tolist():
                prof = h.pieces[k]
                sel = which == k
                tt = t[sel]
                cut = math.inf if k == last else h.cuts[k]
                te = np.minimum(tt, cut)
                p, v = prof.at(te)
                j = np.clip(np.searchsorted(prof.t, te, side="right") - 1, 0, prof.t.size - 1)
                still = (te >= float(prof.t[-1])) | (tt > cut)
                P[i, sel] = p
                V[i, sel] = np.where(still, 0.0, v)
                A[i, sel] = np.where(still | (j >= prof.t.size - 1), 0.0, prof.a[j])
        ax = self.config.axis
        return np.clip(P, ax.stroke_lo, ax.stroke_hi), V, A

    def motion_end(self, now: float) -> float:
        """The last time (clock s) any head's commanded motion or committed spray is defined (``now`` at least)."""
        end = now
        for h in self.heads:
            if h.pieces:
                end = max(end, float(h.pieces[-1].t[-1]))
        for _, _, t1 in self.sprays(now):
            end = max(end, t1)
        return end

    def sprays(self, now: float) -> list[tuple[int, float, float]]:
        """``(head index, t_open, t_close)`` (clock s) of the committed sprays not over by ``now``, by opening time:
        what was scheduled on the valve bank (one pulse of ``max(spray_time, min_pulse_s)``)."""
        idx = {h.id: h.index for h in self.heads}
        pulse = self.config.pulse_s
        out = []
        for rec in self.targets.values():
            if rec.status in ("committed", "sprayed") and rec.t_spray is not None and rec.head in idx:
                t0 = float(rec.t_spray)
                if t0 + pulse > now:
                    out.append((idx[rec.head], t0, t0 + pulse))
        return sorted(out, key=lambda s: s[1])

    def _send(self, now: float) -> int:
        """Send each head's committed segments (or samples) when they changed since the last send."""
        sent = 0
        for h in self.heads:
            if self.config.axis_mode == "pp":
                segs = sorted(h.committed_segments, key=lambda sa: sa[0].t_start)
                future = [s for s, _ in segs if s.t_start > now - 1e-3]
                key: tuple = tuple((round(s.t_start, 6), round(s.p_target, 7)) for s in future)
                if key == h.sent_key or not future:
                    continue
                # the driver skips segments whose successor has started and sends the current one at once:
                # give it the move still under way, if any, so that it is not cut short
                moving = [s for s, ta in segs if s.t_start <= now - 1e-3 and ta > now][-1:]
                body = _FollowProfile(segments=moving + future)
            else:
                t, p = h.committed_t, h.committed_p
                if t.size < 2 or t[-1] <= now:
                    continue
                key = (round(float(t[-1]), 6), int(t.size), round(float(p[-1]), 7))
                if key == h.sent_key:
                    continue
                body = _FollowProfile(t=t, p=p)
            old = h.handle
            if old is not None and not old.done():
                old.cancel(wait=True)
            if self.config.axis_mode == "csp":  # a re-send meets the axis mid-move, a period ahead of the samples
                h.handle = self.axes[h.index].follow(body, t0=0.0, mode="csp", wait=False,
                                                     start_tolerance_m=self.config.csp_start_tolerance_m)
            else:
                h.handle = self.axes[h.index].follow(body, t0=0.0, mode="pp", wait=False)
            h.sent_key = key
            sent += 1
        return sent

    # -- faults -------------------------------------------------------------------------------------
    def _health(self) -> str:
        """Empty when every axis answers, is enabled and fault-free, and no follow ended in an error."""
        problems = []
        for i, axis in enumerate(self.axes):
            handle = self.heads[i].handle
            if handle is not None and handle.done() and getattr(handle, "error", None) is not None:
                problems.append(f"axis {i}: {type(handle.error).__name__}: {handle.error}")
                continue
            try:
                sw = int(axis.statusword())
            except Exception as exc:  # lost connection, timeout, protocol error
                problems.append(f"axis {i}: no answer ({type(exc).__name__}: {exc})")
                continue
            if sw & cia402.SW_FAULT:
                problems.append(f"axis {i}: drive fault (statusword {sw:#06x})")
            elif not sw & cia402.SW_REMOTE:
                problems.append(f"axis {i}: enable input DI7 off (statusword {sw:#06x})")
            elif cia402.decode_state(sw) is not cia402.State.OPERATION_ENABLED:
                problems.append(f"axis {i}: drive left operation enabled ({cia402.decode_state(sw)})")
        return "; ".join(problems)

    def trip(self, reason: str, *, now: float | None = None) -> None:
        """Close every valve and cancel pending sprays, stop every axis (quick stop), abort the committed
        targets; FAULTED (with ``reason``) until :meth:`reset`."""
        now = self.clock() if now is None else now
        held, _, _ = self.commanded([now])  # before the stop: where the heads were told to be
        notes = self._stop_everything()
        full = reason + (f" [{'; '.join(notes)}]" if notes else "")
        for rec in self.targets.values():
            if rec.status == "committed":
                rec.status = "aborted"
        for h in self.heads:
            h.drop_commitments()
            h.origin_y = float(held[h.index, 0])
        self.revision += 1
        self.state = ControllerState.FAULTED
        self.fault = full
        self.faults.append((now, full))
        log.error("intervention controller tripped: %s", full)

    def _stop_everything(self) -> list[str]:
        notes: list[str] = []
        try:
            self.valves.stop()
        except Exception as exc:  # pragma: no cover - a bank that cannot close is reported
            notes.append(f"valves: {exc}")
        for h in self.heads:
            if h.handle is not None:
                try:
                    h.handle.cancel(wait=False)
                except Exception:  # pragma: no cover
                    pass
        for i, axis in enumerate(self.axes):
            # quick stop (controlword 02h) brakes with the quick-stop deceleration 6085h at once; a halt (bit 8)
            # would brake with the profile deceleration of the last set-point, which a smooth profile keeps low
            stop = getattr(axis, "quick_stop", None) or axis.halt
            try:
                stop()
            except Exception as exc:
                notes.append(f"axis {i} not stopped: {type(exc).__name__}: {exc}")
        return notes


def _same_motion(old: AxisProfile, new: AxisProfile, tol_m: float = 1e-7, tol_s: float = 1e-7) -> bool:
    """Whether ``old`` moves exactly as ``new`` from ``new``'s start on (clock times; each rests at its last
    position after its last sample): positions and velocities within ``tol_m`` (m, m/s)."""
    if old.t[0] > new.t[0] + tol_s:
        return False
    p, v = old.at(new.t)
    if not (np.max(np.abs(p - new.p)) <= tol_m and np.max(np.abs(v - new.v)) <= tol_m):
        return False
    beyond = old.t > new.t[-1] + tol_s  # old goes on after new has come to rest: it must rest there too
    return bool(not beyond.any() or (np.max(np.abs(old.p[beyond] - new.p[-1])) <= tol_m
                                     and np.max(np.abs(old.v[beyond])) <= tol_m))


def _as_detection(d: Any) -> Detection:
    if isinstance(d, Detection):
        return d
    if isinstance(d, Weed):
        return Detection(d.x, d.y, d.id)
    if isinstance(d, Sequence) and not isinstance(d, str) and len(d) in (2, 3):
        return Detection(float(d[0]), float(d[1])) if len(d) == 2 else Detection(float(d[1]), float(d[2]), d[0])
    if hasattr(d, "x") and hasattr(d, "y"):
        return Detection(float(d.x), float(d.y), getattr(d, "id", None))
    raise InvalidInputError("detections", f"expected Detection, (x, y) or (id, x, y), got {d!r}")


# --------------------------------------------------------------------------- an in-process axis
@dataclass
class _KinematicHandle:
    error: BaseException | None = None
    cancelled: bool = False

    def done(self) -> bool:
        return True

    def cancel(self, wait: bool = True, timeout_s: float = 2.0) -> None:
        self.cancelled = True

    def wait(self, timeout_s: float | None = None) -> None:
        return None


class KinematicAxis:
    """An in-process stand-in for a drive in profile-position mode (no I/O, no threads), on ``clock``.

    Set-points (:meth:`follow` with segments, issued at ``t0 + t_start``) run as rest-to-rest trapezoids with
    their own ``v``/``a``; one that arrives while the axis moves starts from where the axis is, at rest (a
    simplification). :meth:`halt` stops it at once; :meth:`trip` makes it report a drive fault.
    """

    def __init__(self, position: float = 0.0, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self._p0 = float(position)
        self._segments: list[ProfileSegment] = []  # clock times, ascending
        self.faulted = False
        self.homed = True
        self.halts = 0
        self.follows = 0

    def statusword(self) -> int:
        if self.faulted:
            return 0x0008 | cia402.SW_REMOTE
        return 0x0027 | cia402.SW_VOLTAGE_ENABLED | cia402.SW_REMOTE

    def enable(self) -> None:
        if self.faulted:
            raise ControllerFaultError("kinematic axis in fault")

    def fault_reset(self) -> None:
        self.faulted = False

    def trip(self) -> None:
        self._freeze()
        self.faulted = True

    def home(self, **kwargs: Any) -> None:
        self._segments, self._p0, self.homed = [], 0.0, True

    def halt(self) -> None:
        self.halts += 1
        self._freeze()

    quick_stop = halt

    def _freeze(self) -> None:
        self._p0 = self.position_at(self.clock())
        self._segments = []

    def follow(self, profile: Any, *, t0: float | None = None, mode: str | None = None, wait: bool = True,
               **kwargs: Any) -> _KinematicHandle:
        t0 = self.clock() if t0 is None else float(t0)
        now = self.clock()
        segs = sorted((replace(s, t_start=s.t_start + t0) for s in (profile.segments or [])), key=lambda s: s.t_start)
        # set-points that have started stay (they say where the axis is); one re-sent while under way is not
        # taken twice; future set-points are replaced
        kept = [s for s in self._segments if s.t_start <= now]
        self._segments = kept + [s for s in segs if s.t_start > now or not kept]
        while len(self._segments) >= 2 and self._segments[1].t_start <= now:  # fold finished history into _p0
            self._p0 = self.position_at(self._segments[1].t_start)
            self._segments.pop(0)
        self.follows += 1
        return _KinematicHandle()

    def position(self) -> float:
        return self.position_at(self.clock())

    def position_at(self, t: float) -> float:
        """Where the axis is at clock time ``t`` (m), replaying the set-points from ``_p0``."""
        p = self._p0
        segs = self._segments
        for k, s in enumerate(segs):
            if s.t_start > t:
                break
            t_next = segs[k + 1].t_start if k + 1 < len(segs) else math.inf
            a = s.a if math.isfinite(s.a) else None
            phases = rest_to_rest_phases(p, s.p_target, s.t_start, s.v, a)
            t_eval = min(t, t_next)
            if phases and t_eval < phases[-1].t1:
                ph = next(ph for ph in phases if t_eval < ph.t1)
                tau = max(0.0, t_eval - ph.t0)
                p = ph.p0 + ph.v0 * tau + 0.5 * ph.a * tau * tau
            else:
                p = s.p_target
        return p

    def trace(self, t: np.ndarray) -> np.ndarray:
        """Positions (m) at clock times ``t``."""
        return np.array([self.position_at(float(x)) for x in np.asarray(t, dtype=float)])


__all__ = [
    "AxisPort",
    "ControllerConfig",
    "ControllerFaultError",
    "ControllerState",
    "CycleReport",
    "Detection",
    "InterventionController",
    "KinematicAxis",
    "TargetRecord",
]
