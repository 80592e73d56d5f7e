"""``profile`` and ``run``: from plans to axis motion on the command line.

* ``bonnbot-opt profile INSTANCE.json [--plan PLAN.json] [--plot profile.png]``: each head's axis profile
  (QP with the analytic fallback), checked independently, with its smoothness beside the bang-bang
  (analytic rest-to-rest) profile's; ``--plot`` draws p, v, a of each head against the limits, targets marked.
* ``bonnbot-opt run --emulate``: a simulated field driven through the intervention controller, four
  emulated dryve D1 axes over Modbus TCP on 127.0.0.1 and simulated valves, in real time; prints the hit
  rate. Without ``--emulate`` the same loop runs on in-process kinematic axes and a simulated clock (fast).

:func:`run_field` is the loop itself (also used by the tests and the benchmarks).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bonnbot_opt.commands._common import add_format_argument, dump_json, format_table, read_json

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("profile", help="axis profiles of a plan (QP, analytic fallback), checked and plotted",
                       description="Plan INSTANCE.json (or take --plan), build each head's axis profile, check it "
                                   "from its samples alone, and compare its smoothness with the bang-bang profile.")
    p.add_argument("instance", help="instance JSON (bonnbot-opt/instance/v1); - for stdin")
    p.add_argument("--plan", default=None, help="plan JSON (default: plan the instance with --assign/--solver)")
    p.add_argument("--assign", default="joint", choices=["distance", "static", "dynamic", "joint"])
    p.add_argument("--solver", default=None, help="route solver (default: flow for joint, dag-dp otherwise)")
    p.add_argument("--method", default="qp", choices=["qp", "analytic"], help="qp (default) or analytic")
    p.add_argument("--backend", default="osqp", choices=["osqp", "qpoases"], help="QP solver through CasADi "
                                                                              "(default osqp)")
    p.add_argument("--control", default="acceleration", choices=["acceleration", "jerk"],
                   help="QP control: acceleration (minimise ∫a²) or jerk (∫j²)")
    p.add_argument("--tolerance", type=float, default=0.002, help="nozzle tolerance at a target (m, default 0.002)")
    p.add_argument("--dt", type=float, default=0.005, help="QP grid step (s, default 0.005)")
    p.add_argument("--budget", type=float, default=1.0, help="time budget per head (s, default 1)")
    p.add_argument("--plot", default=None, metavar="PNG", help="write a plot of p, v, a per head")
    p.add_argument("--samples", action="store_true", help="with --format json: include the samples")
    add_format_argument(p)
    p.set_defaults(func=_profile)

    r = sub.add_parser("run", help="drive a simulated field through the controller (--emulate: dryve emulator)",
                       description="A simulated field → intervention controller → axes → simulated valves; prints "
                                   "the hit rate. --emulate: 4 emulated dryve D1 axes over Modbus TCP on 127.0.0.1, "
                                   "in real time; otherwise in-process kinematic axes on a simulated clock.")
    r.add_argument("--emulate", action="store_true", help="use the dryve D1 emulator on loopback (real time)")
    r.add_argument("--length", type=float, default=3.0, help="field length (m, default 3)")
    r.add_argument("--density", type=float, default=10.0, help="weeds per m² (default 10)")
    r.add_argument("--heads", type=int, default=4, help="heads / axes (default 4)")
    r.add_argument("--speed", type=float, default=0.5, help="robot speed (m/s, default 0.5)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--period", type=float, default=0.05, help="control cycle (s, default 0.05)")
    r.add_argument("--method", default="qp", choices=["qp", "analytic"], help="axis profiles (default qp)")
    r.add_argument("--mode", default="pp", choices=["pp", "csp"], help="drive mode: profile position or cyclic "
                                                                       "synchronous position (default pp)")
    r.add_argument("--footprint", type=float, default=0.05, help="spray footprint diameter (m, default 0.05)")
    add_format_argument(r)
    r.set_defaults(func=_run)


# --------------------------------------------------------------------------- profile
def _profile(args: argparse.Namespace) -> int:
    import bonnbot_opt
    from bonnbot_opt.axis_profiles import profiles
    from bonnbot_opt.errors import InvalidInputError
    from bonnbot_opt.profile_check import check_profiles

    for name, val in (("--tolerance", args.tolerance), ("--dt", args.dt), ("--budget", args.budget)):
        if not (math.isfinite(val) and val > 0):
            raise InvalidInputError(name, f"must be > 0, got {val}")
    inst = bonnbot_opt.load_instance(read_json(args.instance, "instance"))
    if args.plan:
        plan = bonnbot_opt.load_plan(read_json(args.plan, "plan"))
        report = bonnbot_opt.verify(inst, plan)
        if not report.ok:
            raise InvalidInputError("plan", f"does not fit the instance: {report.errors[0]}")
    else:
        plan = bonnbot_opt.plan(inst, assign=args.assign, solver=args.solver)
    opts = {"tolerance": args.tolerance, "dt": args.dt, "control": args.control}
    profs = profiles(inst, plan, method=args.method, backend=args.backend, budget_s=args.budget, **opts)
    bang = profiles(inst, plan, method="analytic", **opts)
    check = check_profiles(inst, plan, profs, tolerance=args.tolerance, ruckig=True)
    rows = []
    for head, prof in profs.items():
        sm, sb = prof.smoothness(), bang[head].smoothness()
        rows.append({"head": head, "targets": len(prof.targets), "method": prof.method,
                     "int_a2": sm["int_a2"], "bang_int_a2": sb["int_a2"], "peak_a": sm["peak_a"],
                     "bang_peak_a": sb["peak_a"], "peak_v": sm["peak_v"], "solve_ms": prof.solve_time_s * 1e3,
                     "reason": prof.reason})
    if args.plot:
        path = plot_profiles(inst, profs, args.plot, bang=bang)
        log.info("wrote %s", path)
    if args.format == "json":
        clean = [{k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()}
                 for r in rows]
        out = {"profiles": {str(h): p.to_dict(samples=args.samples) for h, p in profs.items()},
               "check": check.to_dict(), "rows": clean}
        sys.stdout.write(dump_json(out))
    else:
        sys.stdout.write(format_table(rows, ["head", "targets", "method", "int_a2", "bang_int_a2", "peak_a",
                                             "bang_peak_a", "peak_v", "solve_ms", "reason"]))
        print(f"check: {'ok' if check.ok else 'FAILED'} (max speed {check.max_speed:.4g} m/s, max accel "
              f"{check.max_accel:.4g} m/s², worst window error {check.max_window_error:.3g} m)")
        for e in check.errors[:10]:
            print(f"error: {e}")
        if args.plot:
            print(f"wrote {args.plot}")
    return 0 if check.ok else 1


def plot_profiles(instance: Any, profs: dict[Any, Any], path: str | Path, *,
                  bang: dict[Any, Any] | None = None) -> Path:
    """p, v, a of each head (columns) against the limits; targets and their windows marked; the bang-bang
    profile dashed beside the QP's when ``bang`` is given."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ax_lim = instance.axis
    heads = list(profs)
    fig, axes = plt.subplots(3, max(1, len(heads)), figsize=(4.2 * max(1, len(heads)), 7.5), squeeze=False,
                             sharex="col")
    for c, head in enumerate(heads):
        prof = profs[head]
        pa, va, aa = axes[0][c], axes[1][c], axes[2][c]
        if bang is not None and head in bang:
            b = bang[head]
            pa.plot(b.t, b.p, "--", color="0.6", lw=0.9, label="bang-bang")
            va.plot(b.t, b.v, "--", color="0.6", lw=0.9)
            aa.step(b.t, b.a, "--", where="post", color="0.6", lw=0.9)
        pa.plot(prof.t, prof.p, color="C0", lw=1.2, label=prof.method)
        va.plot(prof.t, prof.v, color="C1", lw=1.2)
        aa.step(prof.t, prof.a, where="post", color="C2", lw=1.2)
        for tg in prof.targets:
            pa.plot([tg.t, tg.t + prof.spray_time], [tg.y, tg.y], color="C3", lw=3)
            pa.plot(tg.t, tg.y, "x", color="C3", ms=5)
        pa.axhline(ax_lim.stroke_lo, color="k", lw=0.6, ls=":")
        pa.axhline(ax_lim.stroke_hi, color="k", lw=0.6, ls=":")
        for s in (-1, 1):
            va.axhline(s * ax_lim.v_max, color="k", lw=0.6, ls=":")
            if ax_lim.a_max is not None:
                aa.axhline(s * ax_lim.a_max, color="k", lw=0.6, ls=":")
        pa.set_title(f"head {head} ({prof.method}, {len(prof.targets)} targets)")
        pa.set_ylabel("p (m)")
        va.set_ylabel("v (m/s)")
        aa.set_ylabel("a (m/s²)")
        aa.set_xlabel("t (s, plan time)")
        pa.legend(loc="best", fontsize=7)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


# --------------------------------------------------------------------------- run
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
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def hit_rate(self) -> float:
        return self.hit / self.weeds if self.weeds else 1.0

    def to_dict(self) -> dict[str, Any]:
        return {"weeds": self.weeds, "planned": self.planned, "hit": self.hit, "planned_hit": self.planned_hit,
                "hit_rate": self.hit_rate, "missed": self.missed, "cycles": self.cycles, "overruns": self.overruns,
                "fallbacks": self.fallbacks, "cycle_p95_ms": self.cycle_p95_ms, "faults": self.faults,
                "unhit_planned": [str(x) for x in self.unhit_planned], "emulated": self.emulated,
                "duration_s": self.duration_s, "late_valve_commands": self.late_valve_commands, **self.extra}


def run_field(*, emulate: bool = False, length: float = 3.0, density: float = 10.0, heads: int = 4,
              speed: float = 0.5, seed: int = 0, period_s: float = 0.05, profile_method: str = "qp",
              axis_mode: str = "pp", footprint: float = 0.05, camera: tuple[float, float] = (0.3, 1.1),
              on_cycle: Any = None) -> FieldRunResult:
    """Drive a uniform field (``length`` m × the 1.3 m stroke, ``density`` weeds/m²) under the robot at
    ``speed`` through the intervention controller; the camera sees weeds ``camera`` = (near, far) m ahead of
    the first axis. ``emulate``: dryve emulator on 127.0.0.1 in real time; otherwise kinematic axes on a
    simulated clock. ``on_cycle(controller, t)`` is called after every cycle (tests inject faults there)."""
    import numpy as np

    from bonnbot_opt.controller import ControllerConfig, Detection, InterventionController, KinematicAxis
    from bonnbot_opt.errors import InvalidInputError
    from bonnbot_opt.generate import default_heads
    from bonnbot_opt.hardware.valves import SimulatedValveBank
    from bonnbot_opt.model import AxisLimits
    from bonnbot_opt.sim.fields import FieldSpec, make_field

    for name, val in (("length", length), ("density", density), ("speed", speed), ("period", period_s),
                      ("footprint", footprint)):
        if not (math.isfinite(val) and val > 0):
            raise InvalidInputError(f"--{name}", f"must be > 0, got {val}")
    if not 1 <= heads <= 8:
        raise InvalidInputError("--heads", f"must be 1..8, got {heads}")
    axis = AxisLimits(0.0, 1.3, 5.0, 10.0)
    fld = make_field(FieldSpec(kind="uniform", density=density, length=length), (0.0, 1.3), seed)
    weeds = np.asarray(fld.weeds, dtype=float).reshape(-1, 2)
    offsets = tuple(h.offset for h in default_heads(heads))
    cfg = ControllerConfig(head_offsets=offsets, axis=axis, spray_time=0.011, robot_speed=speed, tool_x=0.0,
                           tool_y0=0.0, profile_method=profile_method, axis_mode=axis_mode,
                           commit_horizon_s=max(0.15, 2.5 * period_s), deadline_s=min(0.05, 0.8 * period_s),
                           horizon_m=camera[1] + 0.1,
                           forget_behind_m=math.inf)  # the evaluation reads every target's record at the end
    x_start = -camera[1] - 0.05
    t_total = (length - x_start + max(offsets) + 0.15) / speed
    radius = footprint / 2
    cycle_ms: list[float] = []
    overruns = fallbacks = 0
    if emulate:
        from bonnbot_opt.hardware.dryve import Axis, run_in_thread

        with run_in_thread(axes=heads) as emu:
            drives = [Axis(emu.host, port, timeout_s=0.25, connect_timeout_s=0.5, name=f"axis{k}")
                      for k, port in enumerate(emu.ports)]
            valves = SimulatedValveBank(heads)
            ctl = InterventionController(drives, valves, cfg)
            try:
                ctl.start(home=True, home_speed_mps=0.5)
                t0 = time.monotonic()
                trace_since = t0
                k = 0
                while True:
                    now = time.monotonic()
                    t_rel = now - t0
                    if t_rel > t_total:
                        break
                    pose = (x_start + speed * t_rel, 0.0, 0.0)
                    dets = _visible(weeds, pose[0], camera)
                    rep = ctl.step([Detection(float(x), float(y), int(i)) for i, x, y in dets], pose, now=now)
                    cycle_ms.append(rep.elapsed_s * 1e3)
                    overruns += rep.overrun
                    fallbacks += rep.fallbacks
                    if on_cycle is not None:
                        on_cycle(ctl, t_rel, emu)
                    k += 1
                    time.sleep(max(0.0, t0 + k * period_s - time.monotonic()))
                time.sleep(0.05)
                traces = [emu.trace(i, since=trace_since) for i in range(heads)]
            finally:
                ctl.shutdown()
                for d in drives:
                    d.close()
                valves.shutdown()

        def head_y(i: int, t: Any) -> Any:
            tt, pp = traces[i]
            return np.interp(t, tt, pp)

        def robot_x(t: Any) -> Any:
            return x_start + speed * (np.asarray(t) - t0)

        late = valves.late_commands
    else:
        clock = _SimClock()
        drives = [KinematicAxis(0.0, clock=clock) for _ in range(heads)]
        valves = SimulatedValveBank(heads, clock=clock, threaded=False)
        ctl = InterventionController(drives, valves, cfg, clock=clock)
        ctl.start(home=True)
        tick = 0.001
        n_ticks = int(t_total / tick) + 1
        per = max(1, round(period_s / tick))
        ts = np.arange(n_ticks) * tick
        pos = np.zeros((heads, n_ticks))
        for k in range(n_ticks):
            clock.t = float(ts[k])
            if k % per == 0:
                pose = (x_start + speed * clock.t, 0.0, 0.0)
                dets = _visible(weeds, pose[0], camera)
                rep = ctl.step([Detection(float(x), float(y), int(i)) for i, x, y in dets], pose)
                cycle_ms.append(rep.elapsed_s * 1e3)
                overruns += rep.overrun
                fallbacks += rep.fallbacks
                if on_cycle is not None:
                    on_cycle(ctl, clock.t, None)
            valves.run_pending(clock.t)
            for i, d in enumerate(drives):
                pos[i, k] = d.position_at(clock.t)
        ctl.shutdown()

        def head_y(i: int, t: Any) -> Any:
            return np.interp(t, ts, pos[i])

        def robot_x(t: Any) -> Any:
            return x_start + speed * np.asarray(t)

        late = valves.late_commands
    # which weeds were sprayed within the footprint
    hit = np.zeros(len(weeds), dtype=bool)
    for i in range(heads):
        for a, b in valves.spray_intervals(i):
            if not math.isfinite(b):
                continue
            tt = np.arange(a, b + 1e-9, 0.0005)
            xs = robot_x(tt) - offsets[i]  # the nozzle along the lane (tool_x = 0)
            ys = head_y(i, tt)
            near = np.abs(weeds[:, 0][:, None] - xs[None, :]) <= radius
            close = np.abs(weeds[:, 1][:, None] - ys[None, :]) <= radius
            hit |= (near & close).any(axis=1)
    recs = ctl.targets
    planned_ids = [tid for tid, r in recs.items() if r.status in ("sprayed", "committed")]
    planned_hit = sum(bool(hit[int(t)]) for t in planned_ids)
    unhit = [t for t in planned_ids if not hit[int(t)]]
    return FieldRunResult(
        weeds=len(weeds), planned=len(planned_ids), hit=int(hit.sum()), planned_hit=planned_hit,
        missed=sum(1 for r in recs.values() if r.status == "missed"), cycles=len(cycle_ms), overruns=int(overruns),
        fallbacks=int(fallbacks), cycle_p95_ms=float(np.percentile(cycle_ms, 95)) if cycle_ms else 0.0,
        faults=[f for _, f in ctl.faults], unhit_planned=unhit, emulated=emulate, duration_s=t_total,
        late_valve_commands=int(late),
        extra={"never_seen": int(len(weeds) - len(recs)), "profile_fallbacks_solver": ctl.solver.counters["fallbacks"]},
    )


class _SimClock:
    """A settable clock (s) for the simulated-time loop."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _visible(weeds: Any, x_robot: float, camera: tuple[float, float]) -> list[tuple[int, float, float]]:
    near, far = camera
    dx = weeds[:, 0] - x_robot
    idx = [int(i) for i in range(len(weeds)) if near <= dx[i] <= far]
    return [(i, float(weeds[i, 0]), float(weeds[i, 1])) for i in idx]


def _run(args: argparse.Namespace) -> int:
    import gc

    gc.collect()
    gc.freeze()  # a real-time loop: full collections of the start-up heap would stall cycles (ros/_node.spin)
    res = run_field(emulate=args.emulate, length=args.length, density=args.density, heads=args.heads,
                    speed=args.speed, seed=args.seed, period_s=args.period, profile_method=args.method,
                    axis_mode=args.mode, footprint=args.footprint)
    if args.format == "json":
        print(json.dumps(res.to_dict(), indent=2))
    else:
        where = "4 emulated dryve D1 axes on 127.0.0.1" if args.emulate else "in-process kinematic axes"
        where = where.replace("4", str(args.heads), 1)
        print(f"field {args.length:g} m x 1.3 m, {res.weeds} weeds; {where}; {res.cycles} cycles "
              f"(p95 {res.cycle_p95_ms:.1f} ms, {res.overruns} overruns, {res.fallbacks} profile fallbacks)")
        print(f"planned {res.planned}, sprayed within the {args.footprint:g} m footprint {res.hit} "
              f"({res.planned_hit} of the planned), missed {res.missed}")
        print(f"hit rate: {100 * res.hit_rate:.1f} %")
        for f in res.faults:
            print(f"fault: {f}")
    return 0 if not res.faults else 1
