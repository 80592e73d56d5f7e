"""Simulator benchmarks (DESIGN §6.3, §6.8): one 20 m × 3-row lane at λ = 40, H = 4 with ``joint``, and the
whole ``figure``.

* ``lane`` rows: wall time of one online run (field, detector, planner, heads, valves; the bound not included),
  median of 3, against the same run with ``distance``; and the per-frame planning time (p95 over the frames in
  which the planner solved) against the same run solving in every frame (``reuse_plans = false``), with the
  66 ms frame period (15 Hz) as the yardstick.
* ``figure`` row: wall time of ``bonnbot-opt experiment figure`` (5 λ × 4 H × 4 strategies × 2 models × its
  default seeds, each cell with its offline bound) on 2 worker processes, against the serial work it contains
  (the sum of every run's and every bound's own wall time, measured inside the workers): ratio = speed-up.
"""

from __future__ import annotations

import csv
import statistics
import tempfile
import time
from pathlib import Path

from benchmarks._harness import Row
from bonnbot_opt.experiments import ExperimentOptions
from bonnbot_opt.sim.fields import make_field
from bonnbot_opt.sim.metrics import run_metrics
from bonnbot_opt.sim.platform import load_config
from bonnbot_opt.sim.simulator import simulate

TOPIC = "sim"
FRAME_S = 1.0 / 15.0


def _lane(quick: bool) -> list[Row]:
    cfg = load_config(None, {"density": 40, "heads": 4, "field.length": 5.0 if quick else 20.0, "run.bound": False})
    fld = make_field(cfg.field, tuple(cfg.platform.stroke), 0)
    times: dict[str, list[float]] = {"joint": [], "distance": []}
    metrics = {}
    for _ in range(3):
        for a in times:
            t0 = time.perf_counter()
            r = simulate(cfg, fld, assign=a)
            times[a].append(time.perf_counter() - t0)
            metrics[a] = run_metrics(r)
    joint, dist = statistics.median(times["joint"]), statistics.median(times["distance"])
    lane = f"{cfg.field.length:g} m × 3 rows λ=40 H=4"
    rows = [Row(TOPIC, f"{lane}: joint run", joint, "s", dist, "distance", dist / joint, "< 3 s", joint < 3.0,
                f"{metrics['joint']['weeds']} weeds, {metrics['joint']['frames']} frames, "
                f"{metrics['joint']['plan_frames']} solves")]
    every = run_metrics(simulate(cfg, fld, assign="joint", reuse_plans=False))
    p95 = metrics["joint"]["plan_time_p95_s"]
    rows.append(Row(TOPIC, f"{lane}: joint per-frame plan p95", p95 * 1e3, "ms", every["plan_time_p95_s"] * 1e3,
                    "every frame", every["plan_time_p95_s"] / p95, f"<< {FRAME_S * 1e3:.1f} ms",
                    p95 < FRAME_S / 10, f"max {metrics['joint']['plan_time_max_s'] * 1e3:.2f} ms; solving every "
                    f"frame: max {every['plan_time_max_s'] * 1e3:.2f} ms over {every['plan_frames']} frames"))
    return rows


def _figure(quick: bool) -> list[Row]:
    from bonnbot_opt.experiments.planning import figure

    with tempfile.TemporaryDirectory() as tmp:
        opts = ExperimentOptions(out=Path(tmp), quick=quick, overrides={"workers": "2"}, progress=False)
        t0 = time.perf_counter()
        res = figure(opts)
        wall = time.perf_counter() - t0
        with (Path(tmp) / "figure.csv").open() as fh:
            serial = sum(float(r["wall_s"] or 0.0) for r in csv.DictReader(fh))
    name = "figure --quick" if quick else "figure (5 λ × 4 H × 4 strategies × 2 models)"
    return [Row(TOPIC, f"{name}, 2 processes", wall, "s", serial, "serial work", serial / wall, "< 300 s",
                wall < 300.0, f"{res.summary['runs']} rows, {len(res.summary['seeds'])} seed(s)")]


def run(quick: bool) -> list[Row]:
    return _lane(quick) + _figure(quick)
