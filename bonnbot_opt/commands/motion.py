"""``profile`` and ``run``: from plans to axis motion on the command line.

* ``bonnbot-opt profile INSTANCE.json [--plan PLAN.json] [--plot profile.png]``: each head's axis profile
  (QP with the analytic fallback), checked independently, with its smoothness beside the bang-bang
  (analytic rest-to-rest) profile's; ``--plot`` draws p, v, a of each head against the limits, targets marked.
* ``bonnbot-opt run --emulate``: a simulated field driven through the intervention controller, four
  emulated dryve D1 axes over Modbus TCP on 127.0.0.1 and simulated valves, in real time; prints the hit
  rate. Without ``--emulate`` the same loop runs on in-process kinematic axes and a simulated clock (fast).
* ``bonnbot-opt run --emulate --chaos SEED --duration S``: a fault campaign (random faults of every kind, one at a
  time, each cleared and reset), then the reference (the field without faults, stopped in the fault windows) and
  the whole field clean; exit 1 unless every fault was caught within one cycle, no valve opened from a fault until
  the run recovered, and every reset recovered (DESIGN §17.1).
* ``bonnbot-opt run --emulate --soak MINUTES``: a long run at λ = 20 (``--density``) that scores its hits as it goes
  and forgets (:mod:`bonnbot_opt.sim.soak`): per minute cycle p95/max, rss, fds, threads; exit 1 unless issue 23's
  targets hold (DESIGN §17, "Long runs").

:func:`bonnbot_opt.sim.field_run.run_field` is the loop itself (also used by the tests and the benchmarks).
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from pathlib import Path
from typing import Any

from bonnbot_opt.commands._common import (
    add_format_argument,
    dump_json,
    format_table,
    output_file,
    output_path,
    plot_path,
    read_json,
)

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("profile", help="axis profiles of a plan (QP, analytic fallback), checked and plotted",
                       description="Plan INSTANCE.json (or take --plan), build each head's axis profile, check it "
                                   "from its samples alone, and compare its smoothness with the bang-bang profile.")
    p.add_argument("instance", help="instance JSON (bonnbot-opt/instance/v1); - for stdin")
    p.add_argument("--plan", default=None, help="plan JSON (default: plan the instance with --assign/--solver)")
    p.add_argument("--assign", default="joint", choices=["distance", "static", "dynamic", "joint"])
    p.add_argument("--solver", default=None,
                   help="route solver (default: joint flow, ssp at field scale; dag-dp otherwise)")
    p.add_argument("--method", default="qp", choices=["qp", "analytic"], help="qp (default) or analytic")
    p.add_argument("--backend", default="osqp", choices=["osqp", "qpoases"], help="QP solver through CasADi "
                                                                              "(default osqp)")
    p.add_argument("--control", default="acceleration", choices=["acceleration", "jerk"],
                   help="QP control: acceleration (minimise ∫a²) or jerk (∫j²)")
    p.add_argument("--tolerance", type=float, default=0.002, help="nozzle tolerance at a target (m, default 0.002)")
    p.add_argument("--dt", type=float, default=0.005, help="QP grid step (s, default 0.005)")
    p.add_argument("--budget", type=float, default=1.0, help="time budget per head (s, default 1)")
    p.add_argument("--plot", default=None, type=output_file, metavar="PNG",
                   help="write a plot of p, v, a per head (a folder: FOLDER/profile.png)")
    p.add_argument("--samples", action="store_true", help="with --format json: include the samples")
    add_format_argument(p)
    p.set_defaults(func=_profile)

    r = sub.add_parser("run", help="drive a simulated field through the controller (--emulate: dryve emulator)",
                       description="A simulated field → intervention controller → axes → simulated valves; prints "
                                   "the hit rate. --emulate: 4 emulated dryve D1 axes over Modbus TCP on 127.0.0.1, "
                                   "in real time; otherwise in-process kinematic axes on a simulated clock.")
    r.add_argument("--emulate", action="store_true", help="use the dryve D1 emulator on loopback (real time)")
    r.add_argument("--emulator", default=None, choices=["process", "thread"],
                   help="with --emulate: serve the emulated drives from a child process (default; a drive is "
                        "hardware of its own) or from a thread of this process (the earlier design, a baseline); "
                        "not with --soak (its drives run on a thread)")
    r.add_argument("--qp-worker", action="store_true",
                   help="with --emulate --method qp: solve the profile QPs in a worker process holding the warm "
                        "solver (same budget and fallback; a dead worker trips the controller)")
    r.add_argument("--length", type=float, default=None, help="field length (m, default 3; or give --duration)")
    r.add_argument("--duration", type=float, default=None, metavar="S",
                   help="run this long (s): sets the field length for --speed (instead of --length)")
    r.add_argument("--density", type=float, default=None, help="weeds per m² (default 10; 20 with --soak)")
    r.add_argument("--heads", type=int, default=4, help="heads / axes (default 4)")
    r.add_argument("--speed", type=float, default=0.5, help="robot speed (m/s, default 0.5)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--period", type=float, default=0.05, help="control cycle (s, default 0.05)")
    r.add_argument("--method", default="qp", choices=["qp", "analytic"], help="axis profiles (default qp)")
    r.add_argument("--mode", default="pp", choices=["pp", "csp"], help="drive mode: profile position or cyclic "
                                                                       "synchronous position (default pp)")
    r.add_argument("--footprint", type=float, default=0.05, help="spray footprint diameter (m, default 0.05)")
    r.add_argument("--pass-speed", type=float, default=0.0, metavar="V",
                   help="fly-through: heads may cross weeds at up to V m/s (default 0: stop at each; needs --mode "
                        "csp); reports crossing_speed_err_max_mps from the axes' position samples")
    r.add_argument("--assign", default="joint", choices=["distance", "static", "dynamic", "joint"],
                   help="the controller's assignment (default joint)")
    r.add_argument("--inject", action="append", default=[], metavar="KIND@SECONDS[:AXIS]",
                   help="inject a fault at SECONDS from the start (repeatable): fault, following, remote-off, drop, "
                        "refuse, delay, delay-all; the report gives each one's trip latency and valve openings")
    r.add_argument("--inject-duration", type=float, default=0.3, metavar="S",
                   help="how long each injected fault lasts before it is cleared and the run resets (s, default 0.3)")
    r.add_argument("--chaos", type=int, default=None, metavar="SEED",
                   help="fault campaign: random faults of every kind on random axes for --duration, one at a time "
                        "(1.5-3 s clean between them), each cleared and reset; then the reference (the same field "
                        "without faults, stopped in the fault windows) and the whole field clean, for the hit rate "
                        "between faults; every run streamed (memory bounded)")
    r.add_argument("--no-clean-run", action="store_true",
                   help="with --chaos: skip the fault-free runs (the reference and the whole field)")
    r.add_argument("--no-whole-field-run", action="store_true",
                   help="with --chaos: skip the clean run of the whole field (the reference still runs)")
    r.add_argument("--soak", type=float, default=None, metavar="MINUTES",
                   help="a long run (default λ = 20 weeds/m²) on a lane made as it drives, hits scored and forgotten "
                        "as the robot passes; a row per minute (cycle p95/max, overruns, rss, fds, threads, planned, "
                        "hit) and a verdict: rss growth after minute 1 < 5 MB, no fd or thread growth, p95 of the "
                        "last minute within 20 %% of the first's (exit 1 otherwise); a trip is reset at once and "
                        "counted")
    r.add_argument("--sample-every", type=float, default=None, metavar="S",
                   help="sample the process's rss, open fds and threads every S s (default 5 with --chaos or "
                        "--duration)")
    r.add_argument("--config", type=Path, default=None, metavar="FILE.toml",
                   help="TOML whose [valves] table (open_delay_s, close_delay_s: one calibrated delay per valve, s) "
                        "the simulated valve bank compensates: a slow valve's command goes out earlier; only "
                        "[valves] is read (gpio_pins unused: run's valves are simulated)")
    r.add_argument("--as-applied", type=output_path, default=None, metavar="FILE",
                   help="write the as-applied record: every commanded and every skipped valve pulse and why "
                        "(.geojson: a Point feature per pulse, WGS 84 through the project's datum; .parquet)")
    add_format_argument(r)
    r.set_defaults(func=_run)


# --------------------------------------------------------------------------- profile
def _profile(args: argparse.Namespace) -> int:
    import bonnbot_opt
    from bonnbot_opt.errors import InvalidInputError
    from bonnbot_opt.motion.profile_check import check_profiles
    from bonnbot_opt.motion.profiles import profiles

    for name, val in (("--tolerance", args.tolerance), ("--dt", args.dt), ("--budget", args.budget)):
        if not (math.isfinite(val) and val > 0):
            raise InvalidInputError(name, f"must be > 0, got {val}")
    from bonnbot_opt.validation import number

    number(args.dt, "--dt", lo=1e-4, hi=1.0, unit="s")  # finer grids only grow the QP, never its accuracy
    number(args.tolerance, "--tolerance", hi=1.0, unit="m")
    number(args.budget, "--budget", hi=3600.0, unit="s")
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
        args.plot = str(plot_path(args.plot, "profile.png"))
        from bonnbot_opt import provenance as prov
        from bonnbot_opt.motion.profile_plot import plot_profiles

        record = prov.provenance(instance=args.instance, plan=args.plan, assign=args.assign, solver=plan.solver,
                                 method=args.method, backend=args.backend, control=args.control,
                                 tolerance_m=args.tolerance, dt_s=args.dt)
        path = plot_profiles(inst, profs, args.plot, bang=bang, record=record)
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


# --------------------------------------------------------------------------- run
def _run(args: argparse.Namespace) -> int:
    import gc

    gc.collect()
    gc.freeze()  # a real-time loop: full collections of the start-up heap would stall cycles (ros/_node.spin)
    from bonnbot_opt.errors import InvalidInputError
    from bonnbot_opt.sim.field_run import run_field
    from bonnbot_opt.validation import number

    number(args.period, "--period", lo=1e-3, hi=1.0, unit="s")  # a control cycle between 1 ms and 1 s
    if args.soak is not None:
        if args.emulator is not None:
            raise InvalidInputError("--emulator", "not with --soak: the soak serves its drives from a thread (it "
                                    "reads their trace buffers)")
        if args.qp_worker:
            raise InvalidInputError("--qp-worker", "not with --soak")
        return _soak(args)
    if args.density is None:
        args.density = 10.0
    from bonnbot_opt.sim.fault_campaign import campaign_length_m

    if args.duration is not None:
        if args.length is not None:
            raise InvalidInputError("--duration", "give --length or --duration, not both")
        number(args.duration, "--duration", lo=5.0, hi=86400.0, unit="s")
        number(args.speed, "--speed", unit="m/s")
        args.length = campaign_length_m(args.duration, args.speed)
        number(args.length, "--duration", lo=0.1, unit="m of field")
    elif args.chaos is not None:
        raise InvalidInputError("--chaos", "a campaign needs --duration S")
    if args.length is None:
        args.length = 3.0
    if args.sample_every is None and args.duration is not None:
        args.sample_every = 5.0
    if args.no_clean_run and args.chaos is None:
        raise InvalidInputError("--no-clean-run", "only with --chaos")
    if args.no_whole_field_run and args.chaos is None:
        raise InvalidInputError("--no-whole-field-run", "only with --chaos")
    if args.as_applied is not None and args.as_applied.suffix.lower() not in (".geojson", ".json", ".parquet"):
        raise InvalidInputError("--as-applied",
                                f"must end in .geojson, .json or .parquet, got {str(args.as_applied)!r}")
    vcfg = None
    if args.config is not None:
        from bonnbot_opt.hardware.valve_service import ValveConfig
        from bonnbot_opt.io import read_toml

        table = read_toml(args.config, "--config").get("valves", {})
        if not isinstance(table, dict):
            raise InvalidInputError("valves", "must be a table ([valves] with keys)")
        vcfg = ValveConfig.from_mapping(table)  # each delay's range here; one per head in run_field
    if args.chaos is not None:
        if vcfg is not None:
            raise InvalidInputError("--config", "applies to one run, not a campaign (--chaos)")
        if args.as_applied is not None:
            raise InvalidInputError("--as-applied", "applies to one run, not a campaign (--chaos)")
        if args.pass_speed or args.assign != "joint":
            raise InvalidInputError("--pass-speed" if args.pass_speed else "--assign", "not with --chaos")
        if args.emulator is not None:
            raise InvalidInputError("--emulator", "not with --chaos: the campaign's runs serve their drives from "
                                    "a child process (the default)")
        if args.qp_worker:
            raise InvalidInputError("--qp-worker", "not with --chaos")
        return _campaign(args)
    if args.qp_worker and not (args.emulate and args.method == "qp"):
        raise InvalidInputError("--qp-worker", "needs --emulate and --method qp (it moves the QP off the real-time "
                                "controller's interpreter)")
    bar: Any = None
    on_cycle = None
    if args.emulate and args.format != "json":  # real time: a bar (on stderr) in simulated seconds
        from tqdm import tqdm

        bar = tqdm(total=round(args.length / args.speed, 1), desc="run --emulate", unit="s",
                   bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s", leave=False)

        def on_cycle(_ctl: Any, t: float, _emu: Any = None) -> None:
            bar.update(max(0.0, min(float(t), bar.total) - bar.n))
    try:
        res = run_field(emulate=args.emulate, length=args.length, density=args.density, heads=args.heads,
                        speed=args.speed, seed=args.seed, period_s=args.period, profile_method=args.method,
                        axis_mode=args.mode, footprint=args.footprint, on_cycle=on_cycle,
                        inject=args.inject, inject_duration_s=args.inject_duration,
                        sample_every_s=args.sample_every, pass_speed=args.pass_speed, assign=args.assign,
                        as_applied=args.as_applied is not None, valves_config=vcfg,
                        emulator=args.emulator or "process", qp_worker=args.qp_worker)
    finally:
        if bar is not None:
            bar.close()
    out = res.to_dict()
    if vcfg is not None:
        out["open_delay_s"], out["close_delay_s"] = list(vcfg.open_delay_s), list(vcfg.close_delay_s)
    if args.as_applied is not None:
        from bonnbot_opt.sim import as_applied

        out["as_applied"] = str(as_applied.write(args.as_applied, res.as_applied))
        out["as_applied_pulses"] = sum(r["commanded"] for r in res.as_applied)
        out["as_applied_skipped"] = sum(not r["commanded"] for r in res.as_applied)
    if args.format == "json":
        print(dump_json(out), end="")
    else:
        where = "4 emulated dryve D1 axes on 127.0.0.1" if args.emulate else "in-process kinematic axes"
        where = where.replace("4", str(args.heads), 1)
        print(f"field {args.length:g} m x 1.3 m, {res.weeds} weeds; {where}; {res.cycles} cycles "
              f"(p95 {res.cycle_p95_ms:.1f} ms, {res.overruns} overruns, {res.fallbacks} profile fallbacks)")
        print(f"planned {res.planned}, sprayed within the {args.footprint:g} m footprint {res.hit} "
              f"({res.planned_hit} of the planned), missed {res.missed}")
        print(f"hit rate: {100 * res.hit_rate:.1f} %")
        if args.pass_speed > 0:
            ex = res.extra
            print(f"crossings at up to {args.pass_speed:g} m/s: {ex['crossings']} measured, crossing-speed error max "
                  f"{ex['crossing_speed_err_max_mps']:.4f} m/s, mean {ex['crossing_speed_err_mean_mps']:.4f} m/s")
        if args.as_applied is not None:
            print(f"wrote {out['as_applied']}: {out['as_applied_pulses']} pulses commanded, "
                  f"{out['as_applied_skipped']} skipped")
        for f in res.faults:
            print(f"fault: {f}")
        for row in res.injections:
            lat = row["trip_latency_s"]
            print(f"injected {row['injection']}: {row['action'] or 'NOT CAUGHT'}"
                  + (f" after {lat * 1e3:.1f} ms" if lat is not None else "")
                  + f", valve openings after it {row['opens_after_fault']} (after the valves closed "
                    f"{row['opens_after_trip']})")
    if res.injections:  # faults are expected: the run fails when one was not caught in a cycle or a valve opened
        caught = all(r["within_one_cycle"] and r["opens_after_trip"] == 0 for r in res.injections)
        return 0 if caught else 1
    return 0 if not res.faults else 1


def _campaign(args: argparse.Namespace) -> int:
    """``run --chaos SEED --duration S``: the campaign, the clean run, the report (DESIGN §17)."""
    from bonnbot_opt.sim.fault_campaign import run_campaign

    if args.inject:
        from bonnbot_opt.errors import InvalidInputError

        raise InvalidInputError("--chaos", "a campaign draws its own faults: give no --inject with it")
    if args.emulate and args.format != "json":
        n = 0 if args.no_clean_run else 1 if args.no_whole_field_run else 2
        log.info("fault campaign: %.0f s of faults, then %s", args.duration,
                 f"{n} fault-free run{'s' if n > 1 else ''} of {args.duration:.0f} s" if n else "no fault-free run")
    res = run_campaign(args.chaos, args.duration, emulate=args.emulate, heads=args.heads, density=args.density,
                       speed=args.speed, period_s=args.period, field_seed=args.seed,
                       inject_duration_s=args.inject_duration, sample_every_s=args.sample_every,
                       clean=not args.no_clean_run, whole_field=not args.no_whole_field_run,
                       profile_method=args.method, axis_mode=args.mode, footprint=args.footprint)
    out = res.to_dict()
    if args.format == "json":
        print(dump_json(out), end="")
        return 0 if res.ok else 1
    c, bf = out["checks"], out["between_faults"]
    lat, rec = out["trip_latency_ms"], out["recovery_ms"]
    print(f"fault campaign seed {args.chaos}: {c['faults']} faults in {out['duration_s']:.0f} s "
          f"({', '.join(f'{k} {n}' for k, n in sorted(out['kinds'].items()))})")
    print(f"caught within one cycle: {'all' if c['all_within_one_cycle'] else 'NOT ALL'}; trip latency p50 "
          f"{lat['p50']} ms, p99 {lat['p99']} ms, max {lat['max']} ms")
    print(f"valve openings from a fault until recovered: {c['opens_after_fault']} (after the valves closed: "
          f"{c['opens_after_trip']}); recovered: {'all' if c['all_recovered'] else 'NOT ALL'} (p50 {rec['p50']} ms, "
          f"max {rec['max']} ms)")
    print(f"weeds {out['weeds']} ({out['exposed_weeds']} exposed to a fault), planned {out['planned']}, hit "
          f"{out['hit']}" + (f"; reference (stopped in the fault windows) hit {out['reference_hit']}"
                             if res.reference else "")
          + (f"; whole field clean hit {out['clean_hit']}, lost to faults {out['lost_to_faults']}" if res.clean
             else "") + f"; {out['cycles']} cycles, {out['overruns']} overruns")
    if bf["weeds"]:
        line = (f"between faults: {bf['weeds']} weeds, hit {bf['hit_pct']:.1f} % (of planned "
                f"{_fmt(bf['hit_of_planned_pct'])} %)")
        for key, name in (("reference", "reference"), ("whole_field_clean", "whole field clean")):
            o = bf[key]
            if o is not None:
                line += (f"; {name} {o['hit_pct']:.1f} % (of planned {_fmt(o['hit_of_planned_pct'])} %), "
                         f"{o['delta_points']:+.1f} points")
        print(line)
    if out["gc"]:
        g = out["gc"]
        print(f"garbage collector in the loop: {sum(g['collections'])} collections, max pause per generation "
              f"{', '.join(f'{m:g}' for m in g['max_pause_ms'])} ms, {g['frozen']} objects frozen")
    samples = out["run"]["resources"]
    if samples:
        print(f"process: rss {samples[0]['rss_mb']:.1f} → {samples[-1]['rss_mb']:.1f} MiB, fds {samples[0]['fds']} → "
              f"{samples[-1]['fds']}, threads {samples[0]['threads']} → {samples[-1]['threads']}")
    for r in out["injections"]:
        if not (r["within_one_cycle"] and r["opens_after_fault"] == 0 and r["recovered_after_s"] is not None):
            lat_ms = None if r["trip_latency_s"] is None else round(1e3 * r["trip_latency_s"], 1)
            print(f"  {r['injection']}: {r['action'] or 'NOT CAUGHT'} after {lat_ms} ms, openings "
                  f"{r['opens_after_fault']}, recovered after {r['recovered_after_s']}")
    return 0 if res.ok else 1


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.1f}"


def _soak(args: argparse.Namespace) -> int:
    """``run --soak MINUTES``: the streaming run, a row per minute, the verdict (DESIGN §17, "Long runs")."""
    from bonnbot_opt.errors import InvalidInputError
    from bonnbot_opt.sim.soak import run_soak, soak_table
    from bonnbot_opt.validation import number

    given = [f for f, v in (("--chaos", args.chaos is not None), ("--inject", bool(args.inject)),
                            ("--length", args.length is not None), ("--duration", args.duration is not None),
                            ("--as-applied", args.as_applied is not None), ("--pass-speed", bool(args.pass_speed)),
                            ("--no-clean-run", args.no_clean_run), ("--no-whole-field-run", args.no_whole_field_run),
                            ("--sample-every", args.sample_every is not None))
             if v]
    if given:
        raise InvalidInputError(given[0], "not with --soak (a soak is one clean run of --soak minutes)")
    number(args.soak, "--soak", lo=0.05, hi=24 * 60.0, unit="min")
    number(args.speed, "--speed", unit="m/s")
    density = 20.0 if args.density is None else number(args.density, "--density", lo=0, strict=True, hi=1000.0,
                                                       unit="1/m²")
    from tqdm import tqdm

    total = round(60.0 * args.soak, 1)
    bar = tqdm(total=total, desc="run --soak", unit="s", file=sys.stderr, leave=False,
               bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} s [{elapsed}<{remaining}]")

    def on_cycle(t: float) -> None:
        if t - bar.n >= 1.0 or t >= total:
            bar.update(max(0.0, min(t, total) - bar.n))

    try:
        res = run_soak(duration_s=60.0 * args.soak, emulate=args.emulate, density=density, heads=args.heads,
                       speed=args.speed, seed=args.seed, period_s=args.period, profile_method=args.method,
                       axis_mode=args.mode, footprint=args.footprint, on_cycle=on_cycle,
                       on_row=lambda row: bar.write(f"minute {row['minute']}: p95 {row['cycle_p95_ms']} ms, rss "
                                                    f"{row['rss_mib']} MiB, fds {row['fds']}, threads "
                                                    f"{row['threads']}", file=sys.stderr))
    finally:
        bar.close()
    out = res.to_dict()
    if args.format == "json":
        print(dump_json(out), end="")
    else:
        sys.stdout.write(soak_table(out))
    return 0 if out["verdict"]["ok"] is not False else 1  # trips (reset at once) are counted, not judged
