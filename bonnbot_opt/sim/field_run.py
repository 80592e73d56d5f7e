"""A simulated field driven through the intervention controller: the loop behind ``bonnbot-opt run``.

:func:`run_field` drives a uniform field under the robot through an
:class:`~bonnbot_opt.control.controller.InterventionController`, on in-process
:class:`~bonnbot_opt.control.kinematic_axis.KinematicAxis` stand-ins and a simulated clock (fast, deterministic), or on
emulated igus dryve D1 drives over Modbus TCP on 127.0.0.1 in real time (``emulate=True``); valves are simulated.
It returns a :class:`FieldRunResult`: which weeds were hit within the spray footprint, and the run's counters.
"""

from __future__ import annotations

import dataclasses
import gc
import logging
import math
import os
import time
from array import array
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from bonnbot_opt.hardware.dryve.injection import (
    ChaosDraws,
    ChaosSchedule,
    Injection,
    InjectionSchedule,
    parse_injection,
)
from bonnbot_opt.sim.crossing_speed import crossing_speed_errors
from bonnbot_opt.sim.resources import ResourceSampler


@dataclass
class FieldRunResult:
    """The outcome of :func:`run_field`. Counts are weeds of the field; ``hit``: sprayed within the footprint
    (the nozzle within ``footprint/2`` of the weed, across and along, while its valve sprayed)."""

    weeds: int
    planned: int
    hit: int
    planned_hit: int
    missed: int
    cycles: int
    overruns: int
    fallbacks: int
    cycle_p95_ms: float
    faults: list[str] = field(default_factory=list)
    unhit_planned: list[Any] = field(default_factory=list)
    emulated: bool = False
    duration_s: float = 0.0
    late_valve_commands: int = 0
    injections: list[dict[str, Any]] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)
    #: Per weed of the field (in field order): hit or not (not in :meth:`to_dict`; the campaign compares runs).
    weed_hit: list[bool] = field(default_factory=list)
    #: Per weed: the clock time (s from the run's start) its spray began, ``None`` when it was not hit (empty
    #: with ``stream``).
    weed_spray_t: list[float | None] = field(default_factory=list)
    #: Per weed of the field: planned (its target sprayed or committed) or not.
    weed_planned: list[bool] = field(default_factory=list)
    #: Per weed: when it passes the first and the last head (s from the run's start).
    weed_pass_t: list[tuple[float, float]] = field(default_factory=list)
    #: The process's ``t_s``, ``rss_mb``, ``fds``, ``threads`` every ``sample_every_s`` (:mod:`.resources`).
    resources: list[dict[str, float | int]] = field(default_factory=list)
    #: With ``as_applied``: every commanded and every skipped pulse (:func:`bonnbot_opt.sim.as_applied.
    #: controller_records`; not in :meth:`to_dict`).
    as_applied: list[dict[str, Any]] = field(default_factory=list)

    @property
    def hit_rate(self) -> float:
        """``hit / weeds`` (a fraction; the JSON record has it once, as ``hit_pct``)."""
        return self.hit / self.weeds if self.weeds else 1.0

    def to_dict(self) -> dict[str, Any]:
        return {"weeds": self.weeds, "planned": self.planned, "hit": self.hit, "planned_hit": self.planned_hit,
                "missed": self.missed, "cycles": self.cycles, "overruns": self.overruns,
                "fallbacks": self.fallbacks, "cycle_p95_ms": self.cycle_p95_ms, "faults": self.faults,
                "unhit_planned": [str(x) for x in self.unhit_planned], "emulated": self.emulated,
                "duration_s": self.duration_s, "late_valve_commands": self.late_valve_commands,
                "hit_pct": 100.0 * self.hit_rate, "injections": self.injections, "resources": self.resources,
                **self.extra}


def run_field(*, emulate: bool = False, length: float = 3.0, density: float = 10.0, heads: int = 4,
              speed: float = 0.5, seed: int = 0, period_s: float = 0.05, profile_method: str = "qp",
              axis_mode: str = "pp", footprint: float = 0.05, camera: tuple[float, float] = (0.3, 1.1),
              on_cycle: Any = None, inject: Sequence[str | Injection] = (),
              inject_duration_s: float = 0.3, watchdog: bool | None = None, chaos: ChaosDraws | None = None,
              sample_every_s: float | None = None, reset_trips: bool = False, pass_speed: float = 0.0,
              assign: str = "joint", as_applied: bool = False, valves_config: Any = None,
              emulator: str = "process", qp_worker: bool = False, stream: bool = False,
              stops: Sequence[tuple[float, float, str]] = (), gc_freeze: bool = False) -> FieldRunResult:
    """Drive a uniform field (``length`` m × the 1.3 m stroke, ``density`` weeds/m²) under the robot at
    ``speed`` through the intervention controller; the camera sees weeds ``camera`` = (near, far) m ahead of
    the first axis. ``emulate``: dryve emulator on 127.0.0.1 in real time; otherwise kinematic axes on a
    simulated clock. ``on_cycle(controller, t)`` is called after every cycle (tests inject faults there).

    ``inject``: faults ``KIND@SECONDS[:AXIS]`` (:mod:`bonnbot_opt.hardware.dryve.injection`; seconds from the
    run's start), each cleared ``inject_duration_s`` later, after which the run resets the controller (once a
    cycle until it succeeds). With the emulator they act on the emulated drives, on a thread of their own; on
    the simulated clock on the kinematic stand-ins, with the drive watchdog run every ``drive_poll_s``. The result's
    ``injections`` say, per injection, how long the valves took to close (``trip_latency_s``) and how many valve
    openings were commanded after the fault (``opens_after_fault``) and after the valves closed
    (``opens_after_trip``), both until the controller ran again. ``watchdog``: the controller's (default: on threads
    with the emulator, inline on the simulated clock; ``False`` with the emulator polls the axes in each cycle,
    one after another — the design before the watchdog, kept as the benchmark's baseline).

    ``chaos``: a fault campaign instead of ``inject`` (DESIGN §17): injections drawn from it one at a time, each
    after the run recovered from the one before (:class:`~bonnbot_opt.hardware.dryve.injection.ChaosSchedule` on the
    emulator; the same rule on the simulated clock). ``sample_every_s``: sample the process's rss, open file
    descriptors and threads that often (wall clock) into ``resources``. ``reset_trips``: reset a tripped controller
    once a cycle whatever tripped it (an operator who resets every trip: the campaign's runs, so that a trip from a
    starved cycle does not end a clean run; counted in ``faults`` as before).

    ``pass_speed`` (m/s, fly-through, DESIGN §15; needs ``axis_mode="csp"``): heads may cross weeds at up to this
    speed; the result's ``crossing_speed_err_max_mps`` is then measured from the axes' position samples against each
    crossing's planned velocity (:mod:`bonnbot_opt.sim.crossing_speed`). ``assign``: the controller's assignment.
    ``as_applied``: also record every commanded and every skipped valve pulse with why (``as_applied``; DESIGN §16).
    ``valves_config``: the valve bank's :class:`~bonnbot_opt.hardware.valve_service.ValveConfig` (per-valve
    calibrated open/close delays, compensated by the bank; its GPIO pins are not used: the valves are simulated);
    ``None``: 11 ms to open, 0 to close, every valve. ``emulator`` (with ``emulate``): ``"process"`` serves the
    emulated drives from a child process (:mod:`bonnbot_opt.hardware.dryve.emulator_process`; a real D1 is hardware
    of its own, and the emulator then takes no share of this interpreter from the csp writers), ``"thread"`` from a
    thread of this process (the design before, kept as the baseline); a child that dies trips the controller (its
    drives stop answering) and ends the run with :class:`~bonnbot_opt.hardware.dryve.emulator_process.
    EmulatorProcessError`. ``qp_worker`` (with ``emulate`` and ``profile_method="qp"``): the profile QPs are solved
    by a worker process holding the warm solver (:class:`~bonnbot_opt.motion.profile_worker.ProfileWorker`, same
    budget and fallback); a worker that dies trips the controller and ends the run with its error.

    ``stream`` (the campaign's runs, DESIGN §17.1): memory bounded whatever the length: sprays scored as the run
    goes and each weed forgotten once every nozzle is past it (the soak's :class:`~bonnbot_opt.sim.soak._Scorer`),
    drive traces of :data:`~bonnbot_opt.sim.soak.TRACE_KEEP` samples, valve events consumed as scored, done targets
    forgotten behind the heads; kept per weed only hit and planned, per valve opening its commanded time; ``extra``
    gains the buffers' peak sizes and the garbage collector's pauses in the loop. ``stops``: ``(from, to, how)``,
    s from the start: in the first cycle at or after ``from`` the controller is tripped (``how="trip"``: an
    operator's stop, no fault) or its valves held (``"hold"``), until the first cycle at or after ``to`` (the fault
    campaign's reference: its windows without the faults). ``gc_freeze``:
    collect, then freeze the heap once the controller started (``gc.freeze``: the cyclic collector then walks only
    what the run allocates; the emulated campaign), unfrozen when the loop ends (frozen, the run's own reference
    cycles would outlive it: +14 MB of rss per run)."""
    import numpy as np

    from bonnbot_opt.control.controller import ControllerConfig, InterventionController
    from bonnbot_opt.control.kinematic_axis import KinematicAxis
    from bonnbot_opt.control.target_map import WeedSighting
    from bonnbot_opt.errors import InvalidInputError
    from bonnbot_opt.hardware.valve_service import ValveConfig
    from bonnbot_opt.model import AxisLimits
    from bonnbot_opt.planning.instances import default_heads
    from bonnbot_opt.sim.fields import FieldSpec, make_field

    for name, val in (("length", length), ("density", density), ("speed", speed), ("period", period_s),
                      ("footprint", footprint)):
        if not (math.isfinite(val) and val > 0):
            raise InvalidInputError(f"--{name}", f"must be > 0, got {val}")
    if not 1 <= heads <= 8:
        raise InvalidInputError("--heads", f"must be 1..8, got {heads}")
    if emulator not in ("process", "thread"):
        raise InvalidInputError("--emulator", f"must be 'process' or 'thread', got {emulator!r}")
    if qp_worker and not (emulate and profile_method == "qp"):
        raise InvalidInputError("--qp-worker", "needs --emulate and --method qp (it moves the QP off the real-time "
                                "controller's interpreter)")
    if stops and (chaos is not None or inject):
        raise InvalidInputError("stops", "a run with stops has no faults (the campaign's reference)")
    if stream and (pass_speed or as_applied):
        raise InvalidInputError("--pass-speed" if pass_speed else "--as-applied", "not with a streamed run")
    injections = sorted((i if isinstance(i, Injection) else parse_injection(i, heads) for i in inject),
                        key=lambda i: i.t_s)
    if chaos is not None and injections:
        raise InvalidInputError("--chaos", "a campaign draws its own faults: give no --inject with it")
    if chaos is not None and chaos.n_axes != heads:
        raise InvalidInputError("--chaos", f"the campaign draws axes of {chaos.n_axes} heads, the run has {heads}")
    sampler = ResourceSampler(sample_every_s) if sample_every_s is not None else None
    if not (math.isfinite(inject_duration_s) and 0 < inject_duration_s <= 10):
        raise InvalidInputError("--inject-duration", f"must be in (0, 10] s, got {inject_duration_s}")
    vcfg = dataclasses.replace(valves_config or ValveConfig(), gpio_pins=())  # simulated valves, calibrated delays
    vcfg.bank(heads, threaded=False).shutdown()  # the delays checked against the heads before anything runs
    axis = AxisLimits()  # BonnBot-I's (bonnbot_opt.platform_facts)
    fld = make_field(FieldSpec(kind="uniform", density=density, length=length), (axis.stroke_lo, axis.stroke_hi), seed)
    weeds = np.asarray(fld.weeds, dtype=float).reshape(-1, 2)
    lane = None
    if stream:
        from bonnbot_opt.sim.soak import FORGET_BEHIND_M, TRACE_KEEP, FieldStream, GcPauses, LazyLane, _Trace

        lane = LazyLane.of(np.arange(len(weeds)), weeds[:, 0], weeds[:, 1])
    offsets = tuple(h.offset for h in default_heads(heads))
    cfg = ControllerConfig(head_offsets=offsets, axis=axis, robot_speed=speed, tool_x=0.0,
                           tool_y0=0.0, profile_method=profile_method, axis_mode=axis_mode, pass_speed=pass_speed,
                           assign=assign,
                           commit_horizon_s=max(0.15, 2.5 * period_s), deadline_s=min(0.05, 0.8 * period_s),
                           horizon_m=camera[1] + 0.1,
                           # the end-of-run evaluation reads every target's record; streamed, each is scored first
                           forget_behind_m=FORGET_BEHIND_M if stream else math.inf)
    x_start = -camera[1] - 0.05
    t_total = (length - x_start + max(offsets) + 0.15) / speed
    radius = footprint / 2
    cycle_ms = array("d")
    overruns = fallbacks = 0
    emulator_pid: int | None = None
    streamed: Any = None
    pauses: Any = GcPauses() if stream else None

    def sightings(x_robot: float) -> list[Any]:
        seen = lane.visible(x_robot, camera) if lane is not None else _visible(weeds, x_robot, camera)
        return [WeedSighting(float(x), float(y), int(i)) for i, x, y in seen]

    if emulate:
        from bonnbot_opt.hardware.dryve import Axis, run_in_thread
        from bonnbot_opt.hardware.dryve.drive_model import AxisConfig
        from bonnbot_opt.hardware.dryve.emulator_process import run_in_process

        serve: Any = run_in_process if emulator == "process" else run_in_thread
        emu_kw = {"config": AxisConfig(trace_maxlen=TRACE_KEEP)} if stream else {}
        with serve(axes=heads, **emu_kw) as emu:
            emulator_pid = getattr(emu, "pid", None) or os.getpid()
            drives = [Axis(emu.host, port, timeout_s=0.25, connect_timeout_s=0.5, name=f"axis{k}")
                      for k, port in enumerate(emu.ports)]
            valves: Any = vcfg.bank(heads)  # simulated: its events are the valve log
            worker: Any = None
            if qp_worker:
                from bonnbot_opt.motion.profile_worker import ProfileWorker

                worker = ProfileWorker(cfg.profile_backend)
            ctl = InterventionController(drives, valves, cfg, watchdog=watchdog, profile_solver=worker)
            if worker is not None:
                worker.on_dead = ctl.trip  # a dead worker trips the controller, saying so
            schedule: InjectionSchedule | ChaosSchedule = InjectionSchedule(emu, injections, inject_duration_s)
            try:
                ctl.start(home=True, home_speed_mps=0.5)
                if gc_freeze:  # the start-up heap (imports, the controller) out of the cyclic collector's walks
                    gc.collect()
                    gc.freeze()
                t0 = time.monotonic()
                trace_since = t0
                if lane is not None:
                    streamed = FieldStream(lane, len(weeds), valves, ctl, offsets, radius,
                                       lambda t: x_start + speed * (np.asarray(t) - t0),
                                       lambda i, since: emu.trace(i, since=since),
                                       lambda: len(emu.trace(0)[0]))  # axis 0's (the emulator may be a child)
                if pauses is not None:
                    pauses.start()
                injector = _Injector(ctl, injections, inject_duration_s, t0, reset_trips=reset_trips,
                                     stops=stops)
                if chaos is not None:
                    schedule = ChaosSchedule(emu, chaos, injector.caught_up, inject_duration_s,
                                             until_s=t_total - _CHAOS_RUN_OUT_S)
                    injector.injections = schedule.injections  # grows as the campaign applies them
                    schedule.start(t0)
                elif injections:
                    schedule.start()
                k = 0
                while True:
                    now = time.monotonic()
                    t_rel = now - t0
                    if t_rel > t_total:
                        break
                    pose = (x_start + speed * t_rel, 0.0, 0.0)
                    rep = ctl.step(sightings(pose[0]), pose, now=now)
                    cycle_ms.append(rep.elapsed_s * 1e3)
                    overruns += rep.overrun
                    fallbacks += rep.fallbacks
                    if on_cycle is not None:
                        on_cycle(ctl, t_rel, emu)
                    injector.after_cycle(time.monotonic())
                    if streamed is not None:
                        streamed.after_cycle(now, t_rel)
                    if sampler is not None:
                        sampler.maybe_sample()
                    k += 1
                    time.sleep(max(0.0, t0 + k * period_s - time.monotonic()))
                if pauses is not None:
                    pauses.stop()
                time.sleep(0.05)
                traces: list[tuple[Any, Any]] = []
                if streamed is not None:
                    streamed.finish()
                else:
                    traces = [emu.trace(i, since=trace_since) for i in range(heads)]
            finally:
                if pauses is not None:
                    pauses.stop()
                if gc_freeze:  # back into the collector: the run's own cycles (threads, loops) die with it
                    gc.unfreeze()
                schedule.stop()
                injector.applied = [(j, ta) for j, ta, _ in schedule.log]
                ctl.shutdown()
                for d in drives:
                    d.close()
                valves.shutdown()
                if worker is not None:
                    worker.close()

        def head_y(i: int, t: Any) -> Any:
            tt, pp = traces[i]
            return np.interp(t, tt, pp)

        def head_samples(i: int) -> tuple[Any, Any]:
            return traces[i]

        def robot_x(t: Any) -> Any:
            return x_start + speed * (np.asarray(t) - t0)

        late = valves.late_commands
        t_base = t0
    else:
        from bonnbot_opt.sim.soak import _SimClock

        clock = _SimClock()
        stand_ins = [KinematicAxis(0.0, clock=clock) for _ in range(heads)]
        valves = vcfg.bank(heads, clock=clock, threaded=False)
        ctl = InterventionController(stand_ins, valves, cfg, clock=clock)
        ctl.start(home=True)
        if gc_freeze:
            gc.collect()
            gc.freeze()
        injector = _Injector(ctl, injections, inject_duration_s, 0.0, axes=stand_ins, chaos=chaos,
                             until_s=t_total - _CHAOS_RUN_OUT_S, reset_trips=reset_trips, stops=stops)
        faulty = bool(injections) or chaos is not None
        watch_every = 5 if faulty else 0  # the watchdog judges every 5 ms (inline: it polls then too)
        tick = 0.001
        n_ticks = int(t_total / tick) + 1
        per = max(1, round(period_s / tick))
        ts = np.arange(n_ticks) * tick
        trace = _Trace(heads, forget=True) if stream else None
        pos = np.zeros((heads, 0 if stream else n_ticks))
        if lane is not None:
            assert trace is not None
            streamed = FieldStream(lane, len(weeds), valves, ctl, offsets, radius,
                                   lambda t: x_start + speed * np.asarray(t), trace.since,
                                   lambda: max(len(t) for t in trace.t))
        if pauses is not None:
            pauses.start()
        for k in range(n_ticks):
            clock.t = float(ts[k])
            if faulty:
                injector.tick(clock.t)
                if k % watch_every == 0 and k % per != 0:
                    ctl.watch()
            if k % per == 0:
                pose = (x_start + speed * clock.t, 0.0, 0.0)
                rep = ctl.step(sightings(pose[0]), pose)
                cycle_ms.append(rep.elapsed_s * 1e3)
                overruns += rep.overrun
                fallbacks += rep.fallbacks
                if on_cycle is not None:
                    on_cycle(ctl, clock.t, None)
                injector.after_cycle(clock.t)
                if streamed is not None:
                    streamed.after_cycle(clock.t, clock.t)
                if sampler is not None:
                    sampler.maybe_sample()
            valves.run_pending(clock.t)
            for i, stand_in in enumerate(stand_ins):
                if trace is not None:
                    trace.add(i, clock.t, stand_in.position_at(clock.t))
                else:
                    pos[i, k] = stand_in.position_at(clock.t)
        if pauses is not None:
            pauses.stop()
        if gc_freeze:
            gc.unfreeze()
        if streamed is not None:
            streamed.finish()
        ctl.shutdown()

        def head_y(i: int, t: Any) -> Any:
            return np.interp(t, ts, pos[i])

        def head_samples(i: int) -> tuple[Any, Any]:
            return ts, pos[i]

        def robot_x(t: Any) -> Any:
            return x_start + speed * np.asarray(t)

        late = valves.late_commands
        t_base = 0.0
    # which weeds were sprayed within the footprint
    hit = np.zeros(len(weeds), dtype=bool)
    spray_t = np.full(len(weeds), np.inf)
    for i in range(heads if streamed is None else 0):  # (streamed: scored as the run went)
        for a, b in valves.spray_intervals(i):
            if not math.isfinite(b):
                continue
            tt = np.arange(a, b + 1e-9, 0.0005)
            xs = robot_x(tt) - offsets[i]  # the nozzle along the lane (tool_x = 0)
            ys = head_y(i, tt)
            near = np.abs(weeds[:, 0][:, None] - xs[None, :]) <= radius
            close = np.abs(weeds[:, 1][:, None] - ys[None, :]) <= radius
            on = near & close
            hit |= on.any(axis=1)
            first = np.where(on.any(axis=1), tt[np.argmax(on, axis=1)], np.inf)
            spray_t = np.minimum(spray_t, first)
    rows: list[dict[str, Any]] = []
    if as_applied:  # the nozzle's ground point: lane x of the head (tool_x = 0), its measured y
        from bonnbot_opt.sim.as_applied import controller_records

        rows = controller_records(valves, ctl.targets, [h.id for h in ctl.heads],
                                  lambda i, t: (float(robot_x(t)) - offsets[i], float(head_y(i, t))), t_base,
                                  faults=list(ctl.faults))
    recs = ctl.targets
    planned_mask = np.zeros(len(weeds), dtype=bool)
    for tid, r in recs.items():
        if r.status in ("sprayed", "committed"):
            planned_mask[int(tid)] = True
    if streamed is not None:  # and those forgotten as the run went
        hit, planned_mask = streamed.hit, planned_mask | streamed.planned
        counts = ctl.counts()
        missed, seen = int(counts.get("missed", 0)), sum(counts.values())
        more: dict[str, Any] = {"buffers_peak": streamed.peak, "gc": pauses.to_dict() if pauses is not None else None}
    else:
        missed, seen = sum(1 for r in recs.values() if r.status == "missed"), len(recs)
        more = crossing_speed_errors(recs.values(), head_samples, {h.id: h.index for h in ctl.heads},
                                     cfg.plan_spray_time)
    planned_ids = [int(t) for t in np.nonzero(planned_mask)[0]]
    unhit = [t for t in planned_ids if not hit[t]]
    n_weeds = len(weeds)
    return FieldRunResult(
        weeds=n_weeds, planned=len(planned_ids), hit=int(hit.sum()), planned_hit=len(planned_ids) - len(unhit),
        missed=missed, cycles=len(cycle_ms), overruns=int(overruns),
        fallbacks=int(fallbacks), cycle_p95_ms=float(np.percentile(cycle_ms, 95)) if cycle_ms else 0.0,
        faults=[f for _, f in ctl.faults], unhit_planned=unhit, emulated=emulate, duration_s=t_total,
        late_valve_commands=int(late),
        injections=injector.report(valves, period_s, opens=streamed.opens if streamed is not None else None),
        extra={"never_seen": n_weeds - seen, "profile_fallbacks_solver": ctl.solver.counters["fallbacks"],
               "refused_opens": len(valves.refused), "holds": [f"{t - t_base:.3f}: {r}" for t, r in ctl.holds],
               "notes": [f"{t - t_base:.3f}: {r}" for t, r in ctl.notes], "pass_speed": pass_speed,
               **({"emulator": emulator, "emulator_pid": emulator_pid, "qp_worker": qp_worker} if emulate else {}),
               **more},
        weed_hit=[bool(h) for h in hit], weed_planned=[bool(p) for p in planned_mask],
        weed_spray_t=[] if streamed is not None else
        [float(t - t_base) if math.isfinite(t) else None for t in spray_t],
        weed_pass_t=[(float((x - x_start) / speed), float((x + max(offsets) - x_start) / speed)) for x in weeds[:, 0]],
        resources=sampler.to_dicts() if sampler is not None else [],
        as_applied=rows,
    )


#: A campaign's last fault starts this long (s) before the run ends, so that the run can recover from it.
_CHAOS_RUN_OUT_S = 1.5


def _visible(weeds: Any, x_robot: float, camera: tuple[float, float]) -> list[tuple[int, float, float]]:
    near, far = camera
    dx = weeds[:, 0] - x_robot
    idx = [int(i) for i in range(len(weeds)) if near <= dx[i] <= far]
    return [(i, float(weeds[i, 0]), float(weeds[i, 1])) for i in idx]


class _Injector:
    """Applies injections on the simulated clock (``axes``: kinematic stand-ins; the emulator's schedule runs on a
    thread of its own), resets the controller once a cycle after each injection is cleared, notes when it runs
    again, and reports per injection (:func:`run_field`)."""

    def __init__(self, ctl: Any, injections: list[Injection], duration_s: float, t0: float,
                 axes: Sequence[Any] | None = None, chaos: ChaosDraws | None = None, until_s: float = math.inf,
                 reset_trips: bool = False, stops: Sequence[tuple[float, float, str]] = ()) -> None:
        self.stops = sorted(stops)
        self.ctl, self.injections, self.duration_s, self.t0, self.axes = ctl, injections, duration_s, t0, axes
        self.applied: list[tuple[Injection, float]] = []  # (injection, clock time applied)
        self.recovered: dict[int, float] = {}  # injection index → clock time the controller ran again
        self._next = 0
        self._cleared: list[Injection] = []
        self.chaos, self.until_s, self.reset_trips = chaos, until_s, reset_trips
        self._chaos_next: tuple[float, str, int | None] | None = None  # (clock time, kind, axis) of the next draw

    def caught_up(self) -> bool:
        """Whether the run recovered from every injection so far (a campaign's next may come)."""
        return len(self.recovered) >= len(self.injections)

    def _draw(self, now: float) -> None:
        """On the simulated clock: the campaign's next injection once the run recovered from the last."""
        assert self.chaos is not None
        if self._chaos_next is None:
            if not self.caught_up():
                return
            gap, kind, axis = self.chaos.next()
            since = self.recovered[len(self.injections) - 1] if self.injections else self.t0
            self._chaos_next = (since + gap, kind, axis)
        t, kind, axis = self._chaos_next
        if now >= t and now - self.t0 <= self.until_s - self.duration_s:
            self.injections.append(Injection(kind, now - self.t0, axis))
            self._chaos_next = None

    def tick(self, now: float) -> None:
        """Apply the injections due at clock ``now`` to the stand-ins; end those whose duration is over."""
        assert self.axes is not None
        if self.chaos is not None:
            self._draw(now)
        while self._next < len(self.injections) and self.t0 + self.injections[self._next].t_s <= now + 1e-12:
            inj = self.injections[self._next]
            self._next += 1
            targets = range(len(self.axes)) if inj.axis is None else (inj.axis,)
            for k in targets:
                self.axes[k].inject("delay" if inj.kind == "delay-all" else inj.kind, self.duration_s)
            self.applied.append((inj, now))
        for inj, ta in self.applied:
            if inj.kind == "remote-off" and now >= ta + self.duration_s and inj not in self._cleared:
                self.axes[inj.axis if inj.axis is not None else 0].remote = True
                self._cleared.append(inj)

    def after_cycle(self, now: float) -> None:
        """After each injection's duration: reset a tripped controller; note when it runs (and sprays) again."""
        from bonnbot_opt.control.controller import ControllerFaultError, ControllerState

        t, valves = now - self.t0, self.ctl.valves
        while self.stops and self.stops[0][1] <= t:
            if self.stops.pop(0)[2] == "hold":
                valves.release()
        if self.stops and self.stops[0][0] <= t:  # an operator's stop: tripped (no reset) or held until it ends
            lo, hi, how = self.stops[0]
            why = f"stop {lo:.3f}-{hi:.3f} s"
            if how == "hold" and valves.inhibited is None:
                valves.inhibit(why)
            elif how != "hold" and self.ctl.state is ControllerState.RUNNING:
                self.ctl.trip(why, now=now, level=logging.INFO)
            return
        for k, inj in enumerate(list(self.injections)):  # a campaign's thread appends to it
            if k in self.recovered or now < self.t0 + inj.t_s + self.duration_s:
                continue
            if self.ctl.state is ControllerState.FAULTED:
                try:
                    self.ctl.reset()
                except ControllerFaultError:
                    return
            if self.ctl.state is ControllerState.RUNNING and self.ctl.holding is None:
                self.recovered[k] = self.ctl.clock()
        if self.reset_trips and self.ctl.state is ControllerState.FAULTED and self.caught_up():
            try:
                self.ctl.reset()
            except ControllerFaultError:
                pass

    def _closed_at(self, t: float) -> str | None:
        """Why the valves were held or tripped at clock ``t`` (the last hold or trip before it, not yet followed by a
        release or reset), ``None`` when they were not."""
        closes = [(tc, r) for tc, r in list(self.ctl.holds) + list(self.ctl.faults) if tc < t]
        if not closes:
            return None
        tc, reason = max(closes, key=lambda c: c[0])
        return None if any(tc <= tr < t for tr, _ in self.ctl.resumes) else str(reason)

    def report(self, valves: Any, period_s: float, opens: Sequence[float] | None = None) -> list[dict[str, Any]]:
        """Per injection: when applied (s from the start), the first hold or trip after it, how long that took,
        and the valve openings commanded after the fault and after the valves closed, until the run recovered.
        ``opens``: the openings' commanded times (default: from the bank's events)."""
        actions = sorted([(t, "hold", r) for t, r in self.ctl.holds] + [(t, "trip", r) for t, r in self.ctl.faults])
        if opens is None:
            opens = [e.commanded_t for e in getattr(valves, "events", ()) if e.action == "open"]
        opens = sorted(opens)
        out: list[dict[str, Any]] = []
        times = [ta for _, ta in self.applied]
        prev: tuple[float, str] | None = None  # (time the run recovered, why closed) of the injection before
        for k, (inj, ta) in enumerate(self.applied):
            t_next = times[k + 1] if k + 1 < len(times) else math.inf
            idx = self.injections.index(inj)
            first: tuple[float, str, str] | None
            closed_by = self._closed_at(ta)
            if prev is not None and prev[0] >= ta - 1e-9:
                # the run had not recovered from the injection before: the valves were closed when this one came
                first = (ta, "already-closed", f"valves closed since the injection before ({prev[1]})")
            elif closed_by is not None:  # held or tripped for something else (a starved poll) and not yet resumed
                first = (ta, "already-closed", f"valves closed since before the injection ({closed_by})")
            else:
                first = next(((t, a, r) for t, a, r in actions if ta - 1e-9 <= t < t_next), None)
            t_closed = first[0] if first is not None else math.inf
            # until the valves may open again (a hold released, a reset): openings then are the run going on
            t_resume = next((t for t, _ in self.ctl.resumes if t >= t_closed), math.inf)
            t_rec = min(self.recovered.get(idx, math.inf), t_resume, t_next)
            prev = (t_rec, first[2]) if first is not None else None
            row: dict[str, Any] = {
                "injection": str(inj), "kind": inj.kind, "axis": inj.axis, "t_s": round(ta - self.t0, 4),
                "action": first[1] if first else None, "reason": first[2] if first else None,
                "trip_latency_s": (t_closed - ta) if first else None,
                "within_one_cycle": bool(first is not None and t_closed - ta <= period_s + 1e-9),
                "opens_after_fault": sum(1 for t in opens if ta <= t < t_rec),
                "opens_after_trip": sum(1 for t in opens if t_closed <= t < t_rec),
                "recovered_after_s": (t_rec - ta) if math.isfinite(t_rec) else None,
            }
            out.append(row)
        return out

