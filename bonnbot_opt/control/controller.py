"""The plug-in intervention controller: weed detections + robot pose → plans → axis profiles → drives and valves.

The contract. A robot's control loop calls :meth:`InterventionController.step` once per cycle with the weeds
detected in the **world frame** and the robot **pose** ``(x, y, yaw)`` (m, m, rad; yaw counter-clockwise from world
``x``); the tool frame and ``tool_x``/``tool_y0`` are DESIGN §2.4's. Time comes from an injectable monotonic clock
(default ``time.monotonic``, shared with the dryve driver and the valve banks). No ROS here: a node wraps this object.
Each cycle (``now`` = the clock at the call, plan time 0) reads

1. *merge* the detections into the weed map (:class:`~bonnbot_opt.control.target_map.TargetMap`: a known id or one
   within ``merge_radius_m`` is that target seen again; a committed one keeps its position, so it is sprayed once);
2. *health*: a fault, a lost connection, a follow error or a head off its commanded motion trips, and nothing else
   happens (:class:`~bonnbot_opt.control.watchdog.DriveWatchdog`);
3. *retire*: ended sprays → ``sprayed`` (``refused`` when the permit refused the open), pending targets behind the
   last head → ``missed``; done targets ``forget_behind_m`` behind leave the map (:meth:`counts` keeps them);
4. *plan* the pending targets within ``horizon_m``, each head from its committed state (busy until ``t_free``, at
   least ``deadline_s`` from now), and give each route a profile (QP, analytic fallback) within what is left of
   ``deadline_s``; a cycle that overruns is dropped and changes nothing; far moves may get analytic placeholders
   (``refine_budget_s``, ``quick``) that a later cycle replaces before they can be committed;
5. *commit* the targets whose move starts within ``commit_horizon_s`` (sprays scheduled on the
   :class:`~bonnbot_opt.hardware.valves.ValveBank`), re-time committed sprays not yet open to the passing time the
   latest pose predicts (``retime_margin_s``, ``retime_late_s``), and *send* each head's committed motion to its
   :class:`~bonnbot_opt.control.axis_port.AxisPort` when it changed. Only committed motion reaches a drive.

:meth:`~InterventionController.commanded`: the motion each head was told (30 s of history); a trip closes every
valve, stops every axis, aborts the committed targets and holds the heads; :attr:`~InterventionController.fault` says
why until :meth:`~InterventionController.reset` succeeds. Why: DESIGN §6.5 (cycle, re-timing), §9.1, §9.3–§9.4, §16.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterable, Sequence
from enum import StrEnum
from typing import Any, cast

import numpy as np

from bonnbot_opt.control.axis_port import AxisPort
from bonnbot_opt.control.commanded_motion import CommandedMotion
from bonnbot_opt.control.config import ControllerConfig, CycleReport
from bonnbot_opt.control.crossing import commit_count, cycle_solver, rest_after
from bonnbot_opt.control.head_state import Commitment, HeadState
from bonnbot_opt.control.kinematic_axis import KinematicAxis  # re-exported: it used to live here
from bonnbot_opt.control.pulse_guard import PulseGuard
from bonnbot_opt.control.retiming import retime_sprays
from bonnbot_opt.control.speed_estimate import SpeedEstimate
from bonnbot_opt.control.target_map import TargetMap, TargetRecord, TargetStatus, WeedSighting
from bonnbot_opt.control.watchdog import DriveWatchdog
from bonnbot_opt.errors import BonnbotError, InvalidInputError
from bonnbot_opt.formulations.axis_profile import AxisProfile
from bonnbot_opt.formulations.profile_problem import DEFAULT_DT, ProfileProblem, move_sizes
from bonnbot_opt.hardware.valves import ValveBank
from bonnbot_opt.model import Head, Instance, Weed
from bonnbot_opt.motion.analytic import analytic_profile
from bonnbot_opt.motion.profile_solver import ProfileSolver
from bonnbot_opt.planning.planner import plan as plan_instance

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


# --------------------------------------------------------------------------- the controller
class InterventionController:
    """See the module docstring. ``axes[i]`` and valve ``i`` belong to head ``i``.

    ``valves``: a :class:`~bonnbot_opt.hardware.valves.ValveBank` with at least as many valves as heads;
    ``clock``: monotonic seconds (the clock of the valve bank and of the axes' follow threads too);
    ``profile_solver``: a :class:`~bonnbot_opt.motion.profile_solver.ProfileSolver` (default: a new one);
    ``watchdog``: watch the drives on threads of their own (:class:`~bonnbot_opt.control.watchdog.DriveWatchdog`;
    default: when ``clock`` is ``time.monotonic``) or inline, in every :meth:`step` and :meth:`watch` (simulated
    clocks).
    ``crop_guard``: the crops known and the keep-out (:class:`~bonnbot_opt.control.pulse_guard.PulseGuard`, DESIGN
    §16): plans keep clear of its crops and every valve open is re-checked against them; ``None``: no crop check.
    """

    def __init__(self, axes: Sequence[AxisPort], valves: ValveBank, config: ControllerConfig | None = None, *,
                 clock: Callable[[], float] = time.monotonic, profile_solver: ProfileSolver | None = None,
                 watchdog: bool | None = None, crop_guard: PulseGuard | None = None) -> None:
        self.crop_guard = crop_guard  # DESIGN §16
        self.config = config or ControllerConfig()
        n = len(self.config.head_offsets)
        if len(axes) != n:
            raise InvalidInputError("axes", f"need one axis per head ({n}), got {len(axes)}")
        if valves.n < n:
            raise InvalidInputError("valves", f"need one valve per head ({n}), the bank has {valves.n}")
        self.axes = list(axes)
        self.valves = valves
        self.clock = clock
        self.solver = profile_solver or ProfileSolver(self.config.profile_backend)
        self.heads = [HeadState(i, hid, d) for i, (hid, d) in
                      enumerate(zip(self.config.ids, self.config.head_offsets, strict=True))]
        #: The weed map (:class:`~bonnbot_opt.control.target_map.TargetMap`): every target seen, its status.
        self.map = TargetMap(self.config.merge_radius_m)
        self.state = ControllerState.IDLE
        self.fault: str | None = None
        #: ``(clock s, reason)`` of every trip.
        self.faults: list[tuple[float, str]] = []
        self.pose: tuple[float, float, float] | None = None
        self.last_plan: Any = None
        self._ids: list[Any] = []  # the map ids of last_plan's weeds (its instance names them 0..n-1)
        self.last_report: CycleReport | None = None
        self.cycles = 0
        #: Counts the changes of the commanded motion (:meth:`commanded`); unchanged, so is the motion.
        self.revision = 0
        self.threaded = (clock is time.monotonic) if watchdog is None else bool(watchdog)
        #: Hold, trip and spray permit (:class:`~bonnbot_opt.control.watchdog.DriveWatchdog`; it owns the trip lock).
        self.watchdog = DriveWatchdog(self.axes, valves, self.heads, self.config, clock=clock, threaded=self.threaded,
                                      running=lambda: self.state is ControllerState.RUNNING)
        self.monitor = self.watchdog.monitor  # the drives' pollers and judge
        #: ``(clock s, reason)`` of every hold; ``(clock s, "released" | "reset")``: each release after one or a trip.
        self.holds, self.resumes = self.watchdog.holds, self.watchdog.resumes
        #: ``(clock s, message)`` of notable events: speed disagreements, reconnects, refused sprays.
        self.notes: list[tuple[float, str]] = []
        self._pulse_y = self.watchdog.spray_targets  # valve ticket → (head index, target y)
        if crop_guard is not None:
            valves.permit = self._permit  # the watchdog's permit, then the crop check (DESIGN §16)
        self._refused_tickets: set[Any] = set()
        self._refused_seen = 0
        #: The robot's speed from its poses (:class:`~bonnbot_opt.control.speed_estimate.SpeedEstimate`).
        self.speed_estimate = SpeedEstimate(self.config.speed_window_s, self.config.speed_flag_ratio)

    @property
    def holding(self) -> str | None:
        """Why the valves are held now (an axis late or just reconnected), ``None`` when they are not."""
        return self.watchdog.holding

    @property
    def targets(self) -> dict[Any, TargetRecord]:
        """The map's targets by id (:attr:`map` ``.records``)."""
        return self.map.records

    @property
    def forgotten(self) -> dict[str, int]:
        """Targets the map forgot (``forget_behind_m``), by their last status."""
        return self.map.forgotten

    # -- lifetime -----------------------------------------------------------------------------------
    def start(self, *, home: bool = True, home_speed_mps: float = 0.5, warm_up: bool = True, arm: bool = True
              ) -> None:
        """Enable (and home, if not homed) every axis, read where the heads are, build the QP problems of every
        size a move can have (so that the first cycles meet their deadline); then RUNNING. With ``arm=False`` it
        stays IDLE until :meth:`arm` (a caller with slow start-up work of its own left, which would starve the
        drive watchdog's pollers: the ROS node's garbage collection before it spins)."""
        now = self.clock()
        for h, y in zip(self.heads, self._bring_up(home=home, home_speed_mps=home_speed_mps), strict=True):
            h.rest_y = y
            h.motion = CommandedMotion(y, since=now)
        if warm_up and self.config.profile_method == "qp":
            st = self.config.plan_spray_time
            w = int(math.ceil(st / DEFAULT_DT - 1e-9)) if st > 1e-12 else 0
            a, cross = self.config.axis.a_max, self.config.pass_speed > 0
            self.solver.warm_up(move_sizes(st), "acceleration", 10.0 if a is None else float(a), spray_steps=w,
                                crossing=cross)
        if warm_up:  # the planner's first call pays for lazy imports (OR-Tools): not in a cycle
            inst = Instance(self.config.robot_speed, self.config.axis, self.config.plan_spray_time,
                            (Head(self.heads[0].id, self.config.axis.stroke_lo, 0.0, 0.0),),
                            (Weed(0, 1.0, self.config.axis.stroke_lo),), pass_speed=self.config.pass_speed)
            plan_instance(inst, assign=self.config.assign, solver=self.config.solver)
        if arm:
            self.arm()

    def arm(self) -> None:
        """Arm the drive watchdog (fresh readings first) and run: the end of :meth:`start`."""
        self.watchdog.arm()
        self.state = ControllerState.RUNNING
        self.fault = None
        log.info("intervention controller running: %d heads (drive watchdog %s)", len(self.heads),
                 "on threads" if self.threaded else "inline")

    def _bring_up(self, *, home: bool, home_speed_mps: float) -> list[float]:
        """Fault reset where an axis reports a problem, enable, home if not homed; where each head is (m)."""
        at = []
        for i, axis in enumerate(self.axes):
            try:
                if axis.fault() is not None:
                    axis.fault_reset()
                axis.enable()
                if home and not axis.homed:
                    a = self.config.axis.a_max
                    axis.home(speed_mps=home_speed_mps, acceleration_mps2=5.0 if a is None else min(5.0, float(a)))
                at.append(self._clamp_y(float(axis.position())))
            except Exception as exc:
                raise ControllerFaultError(f"axis {i}: bring-up failed: {type(exc).__name__}: {exc}") from exc
        return at

    def _clamp_y(self, y: float) -> float:
        ax = self.config.axis
        return min(max(y, ax.stroke_lo), ax.stroke_hi)

    def reset(self, *, home_speed_mps: float = 0.5) -> None:
        """Leave the tripped state: fault reset where needed, enable, home if not homed, read the heads'
        positions. Raises :class:`ControllerFaultError` (and stays tripped) if that fails."""
        if self.state is ControllerState.RUNNING:
            return
        try:
            self.watchdog.wait_standstill()
            self._bring_up(home=True, home_speed_mps=home_speed_mps)
            self.watchdog.wait_standstill()  # a drive leaving quick stop may finish its last set-point: read it at rest
            at = [self._clamp_y(float(axis.position())) for axis in self.axes]
        except Exception as exc:
            self.fault = str(exc) if isinstance(exc, ControllerFaultError) else f"reset failed: {exc}"
            self.state = ControllerState.FAULTED
            if isinstance(exc, ControllerFaultError):
                raise
            raise ControllerFaultError(self.fault) from exc
        now = self.clock()
        for h, y in zip(self.heads, at, strict=True):
            h.drop_commitments(y, now)
            h.rest_y = y
            h.committed_t = h.committed_p = np.zeros(0)
            h.handle = None
            h.sent_key = ()
        self.revision += 1
        for rec in self.map.with_status(TargetStatus.ABORTED):
            rec.status, rec.head, rec.t_spray, rec.y_tool = TargetStatus.PENDING, None, None, None
        log.info("intervention controller reset (was: %s)", self.fault)
        self.watchdog.arm()
        self.resumes.append((self.clock(), "reset"))
        self.fault = None
        self.state = ControllerState.RUNNING

    def shutdown(self) -> None:
        """Close every valve, stop every axis (best effort), stop watching the drives; state IDLE."""
        self.watchdog.shutdown()
        self.state = ControllerState.IDLE

    # -- the target map -----------------------------------------------------------------------------
    def add_detections(self, detections: Iterable[Any]) -> None:
        """Merge detections (``WeedSighting``, ``(x, y)`` or ``(id, x, y)``; world frame, m) into the map
        (:meth:`bonnbot_opt.control.target_map.TargetMap.add`)."""
        self.map.add(detections)

    def match(self, x: float, y: float) -> TargetRecord | None:
        """The target of the map nearest to world ``(x, y)`` (m) within ``merge_radius_m``, or ``None``."""
        return self.map.match(x, y)

    def to_tool(self, x: Any, y: Any, pose: tuple[float, float, float] | None = None) -> tuple[Any, Any]:
        """World ``(x, y)`` → tool frame ``(x_tool, y_tool)`` (m) at ``pose`` (default: the last one)."""
        px, py, yaw = pose if pose is not None else (self.pose or (0.0, 0.0, 0.0))
        dx, dy = np.asarray(x, dtype=float) - px, np.asarray(y, dtype=float) - py
        c, s = math.cos(yaw), math.sin(yaw)
        return c * dx + s * dy - self.config.tool_x, -s * dx + c * dy - self.config.tool_y0

    def counts(self) -> dict[str, int]:
        """How many targets there were in each status (those the map forgot included)."""
        return self.map.counts()

    # -- the cycle ----------------------------------------------------------------------------------
    def step(self, detections: Iterable[Any], pose: tuple[float, float, float], *, now: float | None = None,
             speed: float | None = None, quick: bool = False) -> CycleReport:
        """One control cycle (see the module docstring): merge → (health) → retire → plan → commit → send.
        ``pose``: world ``(x, y, yaw)`` (m, m, rad) at ``now`` (default: the clock); ``speed``: the measured
        forward speed (m/s; default the configured); ``quick``: answer sooner, leaving far moves' QPs to the
        next full cycle (module docstring, step 4)."""
        if self.state is ControllerState.IDLE:
            raise ControllerFaultError("step() before start() (or after shutdown()): the axes are not enabled and "
                                       "nothing would be planned or sprayed; call start() first")
        now = self.clock() if now is None else float(now)
        t_clock = time.perf_counter()
        self.cycles += 1
        self.pose = (float(pose[0]), float(pose[1]), float(pose[2]))
        self.speed_estimate.remember(now, self.pose)
        self.map.add(detections)  # merge
        rep = CycleReport(now, str(self.state))
        self.last_report = rep
        if self.state is not ControllerState.RUNNING:
            rep.fault = self.fault
            return rep
        if speed is not None and not (math.isfinite(float(speed)) and float(speed) > 0):
            raise InvalidInputError("speed", f"must be > 0 m/s, got {speed!r}")
        why = self.watchdog.check(now)
        if why:
            self.trip(why, now=now)
            rep.state, rep.fault = str(self.state), self.fault
            rep.elapsed_s = time.perf_counter() - t_clock
            return rep
        rep.holding = self.holding
        sp = self.speed_estimate.for_cycle(speed, self.config.robot_speed)
        if sp.newly_flagged:
            self.notes.append((now, str(sp.note)))
            log.warning(sp.note)
        gamma, rep.speed, rep.speed_source, rep.speed_note = sp.speed, sp.speed, sp.source, sp.note
        if self.crop_guard is not None:
            self.crop_guard.observe(now, self.pose, gamma)
        self._retire(now)
        if self.config.retime_margin_s > 0 or self.config.retime_late_s > 0:
            rep.retimed = self._retime(now, gamma)
        inst, ids = self._instance(now, gamma)
        new = self._plan(inst, ids, rep, t_clock, quick)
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

    def _plan(self, inst: Instance, ids: list[Any], rep: CycleReport, t_clock: float, quick: bool
              ) -> dict[int, AxisProfile]:
        """Plan ``inst`` (weeds ``ids``) and profile each route within the deadline (``t_clock``: the cycle's start)."""
        rep.candidates = len(inst.weeds)
        try:  # joint with crossing: the fast solver from the last cycle's routes (crossing.cycle_solver)
            plan = plan_instance(inst, self.config.assign, **cycle_solver(self.config, self.last_plan, self._ids, ids))
        except Exception as exc:  # keep what is committed; nothing new this cycle
            log.warning("planning failed, nothing new committed this cycle: %s", exc)
            plan = None
        rep.plan_s = time.perf_counter() - t_clock
        new: dict[int, AxisProfile] = {}
        if plan is None:
            return new
        defer = self.config.commit_horizon_s + self.config.quick_lead_s
        t_refine = time.perf_counter() + (0.0 if quick else self.config.refine_budget_s)  # far QPs until then
        self.last_plan, self._ids = plan, ids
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
        return new

    def _retire(self, now: float) -> None:
        """Committed targets whose spray ended → sprayed; pending targets behind the last head → missed."""
        refused = self.valves.refused
        for _, _, ticket, _ in refused[self._refused_seen:]:
            if ticket is not None:
                self._refused_tickets.add(ticket)
        self._refused_seen = len(refused)
        for h in self.heads:
            while h.committed and h.committed[0].t_rest <= now:
                c = h.committed.pop(0)
                rec = self.targets.get(c.target)
                if rec is not None and rec.status == TargetStatus.COMMITTED:
                    rec.status = TargetStatus.REFUSED if c.ticket in self._refused_tickets else TargetStatus.SPRAYED
                self._pulse_y.pop(c.ticket, None)
                h.rest_y = c.y_rest
            h.committed_segments = [(s, ta) for s, ta in h.committed_segments if ta > now - 5.0]
            if h.committed_t.size:
                keep = h.committed_t >= now - 1.0
                keep[-1] = True
                h.committed_t, h.committed_p = h.committed_t[keep], h.committed_p[keep]
        last = max(h.offset for h in self.heads)
        pend = self.map.with_status(TargetStatus.PENDING)
        if pend:
            xs, _ = self.to_tool(np.array([r.x for r in pend]), np.array([r.y for r in pend]))
            for rec, x in zip(pend, np.atleast_1d(xs), strict=True):
                if x < -last - 0.05:
                    rec.status = TargetStatus.MISSED
        done = self.map.with_status(TargetStatus.SPRAYED, TargetStatus.MISSED, TargetStatus.REFUSED)
        if done and math.isfinite(self.config.forget_behind_m):
            xs, _ = self.to_tool(np.array([r.x for r in done]), np.array([r.y for r in done]))
            for rec, x in zip(done, np.atleast_1d(xs), strict=True):
                if x < -last - self.config.forget_behind_m:
                    self.map.forget(rec)

    def _instance(self, now: float, gamma: float) -> tuple[Instance, list[Any]]:
        """The robot-frame instance of the pending targets at plan time ``now`` (and their map ids)."""
        cfg = self.config
        heads = []
        for h in self.heads:
            if h.committed:
                y, t_free = h.committed[-1].y_rest, h.committed[-1].t_rest - now
            else:
                y, t_free = h.rest_y, 0.0
            heads.append(Head(h.id, self._clamp_y(y), h.offset, max(t_free, cfg.deadline_s)))
        pend = self.map.with_status(TargetStatus.PENDING)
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
        inst = Instance(gamma, cfg.axis, cfg.plan_spray_time, tuple(heads), tuple(weeds), pass_speed=cfg.pass_speed)
        if self.crop_guard is not None:  # plan clear of the crops known (DESIGN §16)
            inst = self.crop_guard.with_crops(inst, lambda x, y: self.to_tool(x, y), early)
        return inst, ids

    def _retime(self, now: float, gamma: float) -> int:
        """Re-time the committed sprays not yet open (:func:`~bonnbot_opt.control.retiming.retime_sprays`)."""
        return retime_sprays(self.heads, self.targets, self.valves, self._pulse_y, self.config,
                             lambda x, y: float(self.to_tool(x, y)[0]), now, gamma)

    def _commit(self, h: HeadState, prof: AxisProfile, now: float, ids: list[Any]) -> list[Any]:
        """Commit the targets of ``prof`` (clock times) whose move starts within the horizon and schedule their
        sprays; the rest is the head's planned, uncommitted part."""
        horizon = now + self.config.commit_horizon_s
        pulse = self.config.pulse_s
        done: list[Any] = []
        for k, mv in enumerate(prof.moves[:commit_count(prof, horizon)]):  # through crossings to a rest (DESIGN §15)
            tg = prof.targets[k]
            tid = ids[int(cast(int, tg.id))]  # the cycle's instance names its weeds 0..n-1
            rec = self.targets[tid]
            t_spray = tg.t + self.config.retime_margin_s  # the window's middle
            t_end = tg.t + self.config.plan_spray_time
            rec.status, rec.head, rec.t_spray, rec.y_tool = TargetStatus.COMMITTED, h.id, t_spray, tg.y
            rec.v_cross = tg.v
            ticket = self.valves.schedule(h.index, t_spray, t_spray + pulse)
            self._pulse_y[ticket] = (h.index, tg.y)
            h.committed.append(Commitment(tid, tg.y, mv.t_start, tg.t, t_end, t_spray, t_spray, ticket, tg.v != 0.0,
                                          *rest_after(prof, k)))
            h.commit_end = max(h.commit_end, h.committed[-1].t_rest)
            done.append(tid)
        k_cut = len(done)
        by_start = {round(s.t_start, 9): s for s in prof.segments}
        for mv in prof.moves[:k_cut]:
            seg = by_start.get(round(mv.t_start, 9))
            if seg is not None:
                h.committed_segments.append((seg, mv.t_arrive))
        h.planned = [s for s in prof.segments if s.t_start >= horizon]
        t_cut = h.committed[-1].t_rest if k_cut else prof.t_start
        cut = prof.t <= t_cut + 1e-12
        if cut.any():
            keep = h.committed_t < prof.t[0] - 1e-9
            h.committed_t = np.concatenate([h.committed_t[keep], prof.t[cut]])
            h.committed_p = np.concatenate([h.committed_p[keep], prof.p[cut]])
        return done

    def _record_motion(self, h: HeadState, prof: AxisProfile, now: float) -> None:
        """Make ``prof`` (clock times) the head's latest piece of commanded motion, unless the latest piece
        already moves the same from ``prof``'s start on (then only its committed end advances)."""
        if h.motion.record(prof, h.commit_end, now):
            self.revision += 1

    # -- what is commanded --------------------------------------------------------------------------
    def commanded(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Commanded ``(p, v, a)`` of every head (heads × len(t); m in stroke coordinates, m/s, m/s²) at clock
        times ``t`` (s, increasing): what the axes are told to do, committed and planned (module docstring).
        Times before the kept history (:class:`~bonnbot_opt.control.commanded_motion.CommandedMotion`) are refused."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        n = len(self.heads)
        P = np.empty((n, t.size))
        V = np.zeros((n, t.size))
        A = np.zeros((n, t.size))
        for i, h in enumerate(self.heads):
            P[i], V[i], A[i] = h.motion.at(t)
        ax = self.config.axis
        return np.clip(P, ax.stroke_lo, ax.stroke_hi), V, A

    def motion_end(self, now: float) -> float:
        """The last time (clock s) any head's commanded motion or committed spray is defined (``now`` at least)."""
        end = now
        for h in self.heads:
            end = max(end, h.motion.end())
        for _, _, t1 in self.sprays(now):
            end = max(end, t1)
        return end

    def sprays(self, now: float) -> list[tuple[int, float, float]]:
        """``(head index, t_open, t_close)`` (clock s) of the committed sprays not over by ``now``, by opening time:
        what was scheduled on the valve bank (one pulse of ``max(spray_time, min_pulse_s)``)."""
        idx = {h.id: h.index for h in self.heads}
        pulse = self.config.pulse_s
        out = []
        for rec in self.map.with_status(TargetStatus.COMMITTED, TargetStatus.SPRAYED):
            if rec.t_spray is not None and rec.head in idx:
                t0 = float(rec.t_spray)
                if t0 + pulse > now:
                    out.append((idx[rec.head], t0, t0 + pulse))
        return sorted(out, key=lambda s: s[1])

    def _send(self, now: float) -> int:
        """Send each head's committed segments (or samples) when they changed since the last send."""
        sent = 0
        for h in self.heads:
            change = h.follow_request(now, self.config.axis_mode)
            if change is None:
                continue
            key, body = change
            if self.config.axis_mode == "csp" and body.t is not None and body.p is not None:
                measured = self.monitor.position(h.index, now) if self.threaded else None
                old = h.handle
                if (measured is not None and old is not None and not old.done() and abs(
                        float(np.interp(now, body.t, body.p)) - measured) > 0.8 * self.config.csp_start_tolerance_m):
                    # the axis lags its stream (a starved follow thread): a re-send would be refused and cancel
                    # the stream; keep streaming the samples it has (the same motion) and re-send next cycle
                    continue
            if self.watchdog.tripping:  # the watchdog stopped the axes: send nothing more
                return sent
            old = h.handle
            if old is not None and not old.done():
                old.cancel(wait=True)
            if self.config.axis_mode == "csp":  # a re-send meets the axis mid-move, a period ahead of the samples
                h.handle = self.axes[h.index].follow(body, t0=0.0, mode="csp", wait=False,
                                                     start_tolerance_m=self.config.csp_start_tolerance_m)
            else:
                h.handle = self.axes[h.index].follow(body, t0=0.0, mode="pp", wait=False)
            if self.watchdog.tripping:  # tripped while this was sent: stop it again
                self.watchdog.stop_axes()
                return sent
            h.sent_key = key
            sent += 1
        return sent

    # -- faults -------------------------------------------------------------------------------------
    def watch(self, now: float | None = None) -> None:
        """Between cycles, inline: poll every axis and act on what it says (hold, trip). Threaded, the watchdog does
        this by itself every ``drive_poll_s / 2``."""
        if self.state is ControllerState.RUNNING:
            self.watchdog.watch(now)

    def _permit(self, i: int, ticket: Any, now: float) -> str | None:
        """The watchdog's permit, then the crop guard at the head's measured position (DESIGN §16)."""
        why = self.watchdog.permit(i, ticket, now)
        if why is not None or self.crop_guard is None or ticket not in self._pulse_y:
            return why
        try:
            p = self.monitor.position(i, now) if self.threaded else float(self.axes[i].position())
        except Exception:  # noqa: BLE001 - no answer: no spray
            p = None
        if p is None:
            return f"head {i}: no fresh position for the crop check"
        # a crossing sweeps v·pulse at its committed velocity v from where the nozzle is when the valve opens
        rec = next((self.targets.get(c.target) for c in self.heads[i].committed if c.ticket == ticket), None)
        v = 0.0 if rec is None else rec.v_cross
        d0 = self.valves.open_delay(i)
        nozzle = (self.config.tool_x - self.heads[i].offset, self.config.tool_y0 + float(p) + v * d0)
        return self.crop_guard.check(now + d0, i, nozzle, v * self.config.pulse_s)

    def trip(self, reason: str, *, now: float | None = None, level: int = logging.ERROR) -> None:
        """Close every valve and cancel pending sprays, stop every axis (quick stop), abort the committed
        targets; FAULTED (with ``reason``) until :meth:`reset`. Books a trip the watchdog already started.
        ``level``: the log level of the trip's record (a caller that holds on purpose, e.g. before the first
        pose, passes ``logging.INFO``: a hold it expects is not an error)."""
        now = self.clock() if now is None else now
        t_trip, full = self.watchdog.book(reason, now)
        held, _, _ = self.commanded([t_trip])  # where the heads were told to be
        for rec in self.map.with_status(TargetStatus.COMMITTED):
            rec.status = TargetStatus.ABORTED
        for h in self.heads:
            h.drop_commitments(float(held[h.index, 0]), t_trip)
        self.revision += 1
        self.state = ControllerState.FAULTED
        self.fault = full
        self.faults.append((t_trip, full))
        log.log(level, "intervention controller tripped: %s", full)

    def estimated_speed(self) -> float | None:
        """The forward speed (m/s) the poses of the last ``speed_window_s`` show
        (:mod:`bonnbot_opt.control.speed_estimate`),
        ``None`` with too few poses."""
        return self.speed_estimate.estimate()


__all__ = ["AxisPort", "ControllerConfig", "ControllerFaultError", "ControllerState", "CycleReport", "WeedSighting",
           "InterventionController", "KinematicAxis", "TargetRecord", "TargetStatus"]
