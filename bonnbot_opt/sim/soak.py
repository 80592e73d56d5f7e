"""A long run that forgets: the controller over a lane generated as it drives, hits scored as the robot passes.

:func:`run_soak` is :func:`bonnbot_opt.sim.field_run.run_field`'s loop for runs of any length (``bonnbot-opt run
--soak MINUTES``, DESIGN §17, "Long runs"): memory must not grow with the length, so

* the lane is generated lazily in segments of :data:`SEGMENT_M` m (each its own seed; weed ids run on);
* a weed is *settled* once the last head is past it and every spray interval that could reach it was scored
  (hit: a nozzle within ``footprint/2`` across and along while its valve sprayed, as in ``run_field``): it is
  counted and dropped;
* the valve bank's events are consumed as they are scored, the drives' position traces are bounded deques
  (:data:`TRACE_KEEP` samples, ~8 s at the emulator's 1 ms tick while moving), the controller forgets done targets
  ``FORGET_BEHIND_M`` behind the last head and its logs (holds, resumes, notes, trips, refused opens) keep the newest
  :data:`LOG_KEEP` (their totals are counted);
* a trip (on this shared machine: a starved drive poll) is reset at once on either clock, as an operator would, and
  counted (``trips``; the fault campaign's ``reset_trips``), so that one starved moment does not end a 30-minute run.

``forget=False`` keeps everything, as ``run_field`` does (the leak the tests inject to show the bounds matter).
Every ``row_s`` (a minute for the soak) a row: cycles, cycle p95 and max, overruns, the process's rss, open file
descriptors and threads, targets planned, weeds settled and hit, and the buffers' sizes; :func:`verdict` judges the
rows against issue 23's targets. Positions in the lane frame (m, x along, y across), times in s.
"""

from __future__ import annotations

import gc
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bonnbot_opt.errors import InvalidInputError

#: Lane segment generated at a time (m).
SEGMENT_M = 5.0
#: Drive trace samples kept per axis when forgetting.
TRACE_KEEP = 8000
#: Entries kept of each controller / valve log when forgetting.
LOG_KEEP = 100
#: Done targets this far (m) behind the last head leave the controller's map when forgetting.
FORGET_BEHIND_M = 0.3
#: Valve events are scored once commanded this long (s) ago (a later close may act before an earlier open's
#: latency ran out; the slowest simulated valve acts within 20 ms).
SCORE_LAG_S = 0.1
#: Score and forget this often (s of the run's clock).
SCORE_EVERY_S = 0.5
#: Issue 23's targets: rss growth after the first row (MB = 10^6 B), p95 first vs last row (relative).
TARGET_GROWTH_MB = 5.0
TARGET_P95_RATIO = 0.2


@dataclass
class SoakResult:
    """Rows (one per ``row_s``) and totals of :func:`run_soak`; :meth:`to_dict` adds the :func:`verdict`."""

    rows: list[dict[str, Any]]
    weeds: int
    hit: int
    planned: int
    missed: int
    cycles: int
    overruns: int
    faults: list[str]
    trips: int
    emulated: bool
    duration_s: float
    density: float
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"duration_s": self.duration_s, "density": self.density, "emulated": self.emulated,
                "weeds": self.weeds, "hit": self.hit, "hit_pct": 100.0 * self.hit / self.weeds if self.weeds else None,
                "planned": self.planned, "missed": self.missed, "cycles": self.cycles, "overruns": self.overruns,
                "trips": self.trips, "faults": self.faults, "rows": self.rows, "verdict": verdict(self.rows),
                **self.extra}


def verdict(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Issue 23's soak targets over ``rows``: rss growth after the first row < 5 MB, no growth in fds or threads
    (last row against the first), cycle p95 of the last row within 20 % of the first's; one ``checks`` row each
    (``check``, ``value``, ``target``, ``ok``). ``ok`` is ``None`` with fewer than two rows (nothing to compare)."""
    if len(rows) < 2:
        return {"rows_judged": len(rows), "ok": None, "why": "fewer than two rows: nothing to compare", "checks": []}
    first, last = rows[0], rows[-1]
    growth_mb = (last["rss_mib"] - first["rss_mib"]) * 2**20 / 1e6
    ratio = last["cycle_p95_ms"] / first["cycle_p95_ms"] if first["cycle_p95_ms"] > 0 else math.inf
    checks = [
        {"check": "rss_growth_mb", "value": round(growth_mb, 3), "target": f"< {TARGET_GROWTH_MB:g}",
         "ok": growth_mb < TARGET_GROWTH_MB},
        {"check": "fds_growth", "value": last["fds"] - first["fds"], "target": "<= 0",
         "ok": last["fds"] <= first["fds"]},
        {"check": "threads_growth", "value": last["threads"] - first["threads"], "target": "<= 0",
         "ok": last["threads"] <= first["threads"]},
        {"check": "p95_last_over_first", "value": round(ratio, 3), "target": f"within 1 ± {TARGET_P95_RATIO:g}",
         "ok": abs(ratio - 1.0) <= TARGET_P95_RATIO},
    ]
    return {"rows_judged": len(rows), "ok": all(c["ok"] for c in checks), "checks": checks}


#: The per-row table's columns (``soak_table``).
COLUMNS = ["minute", "cycles", "cycle_p95_ms", "cycle_max_ms", "overruns", "trips", "rss_mib", "fds", "threads",
           "planned", "hit"]


def soak_table(report: dict[str, Any]) -> str:
    """A report of ``run --soak`` (:meth:`SoakResult.to_dict`) as text: the row table, the totals, the verdict."""
    cells = [COLUMNS] + [[f"{r[c]:g}" if isinstance(r[c], float) else str(r[c]) for c in COLUMNS]
                         for r in report["rows"]]
    widths = [max(len(row[k]) for row in cells) for k in range(len(COLUMNS))]
    out = ["  ".join(v.rjust(w) for v, w in zip(row, widths, strict=True)) for row in cells]
    out.append(f"weeds settled {report['weeds']}, hit {report['hit']}, planned {report['planned']}, cycles "
               f"{report['cycles']}, overruns {report['overruns']}, trips {report['trips']} (each reset at once)")
    v = report["verdict"]
    for c in v["checks"]:
        out.append(f"{c['check']}: {c['value']} (target {c['target']}): {'ok' if c['ok'] else 'FAILED'}")
    out.append(f"verdict: {'n/a (' + v['why'] + ')' if v['ok'] is None else ('ok' if v['ok'] else 'FAILED')}")
    return "\n".join(out) + "\n"


class LazyLane:
    """A uniform lane (``density`` weeds/m² over the stroke) made :data:`SEGMENT_M` m at a time as :meth:`upto`
    asks; holds only the weeds not yet settled (``ids``, ``x``, ``y``, ``hit``;
    ``settled``: counted already, only when not forgetting)."""

    def __init__(self, density: float, stroke: tuple[float, float], seed: int, x0: float = 0.0) -> None:
        self.density, self.stroke, self.seed = density, stroke, seed
        self.end = x0
        self._segment = 0
        self._next_id = 0
        self.ids = np.zeros(0, dtype=np.int64)
        self.x = np.zeros(0)
        self.y = np.zeros(0)
        self.hit = np.zeros(0, dtype=bool)
        self.settled = np.zeros(0, dtype=bool)

    @classmethod
    def of(cls, ids: Any, x: Any, y: Any) -> LazyLane:
        """A lane of the given weeds only (a field made beforehand; nothing generated): ``ids`` (ints), ``x``,
        ``y`` (m) in the lane frame, in the order the camera should report them."""
        lane = cls(1.0, (0.0, 0.0), 0)
        lane.end = math.inf
        lane.ids = np.asarray(ids, dtype=np.int64)
        lane.x, lane.y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        lane.hit = np.zeros(len(lane.ids), dtype=bool)
        lane.settled = np.zeros(len(lane.ids), dtype=bool)
        return lane

    def upto(self, x: float) -> None:
        """Generate segments until the lane reaches ``x``."""
        from bonnbot_opt.sim.fields import FieldSpec, make_field

        while self.end < x:
            fld = make_field(FieldSpec(kind="uniform", density=self.density, length=SEGMENT_M), self.stroke,
                             self.seed * 100_003 + self._segment)
            w = np.asarray(fld.weeds, dtype=float).reshape(-1, 2)
            w = w[(w[:, 0] >= 0) & (w[:, 0] < SEGMENT_M)]
            n = len(w)
            self.ids = np.concatenate([self.ids, np.arange(self._next_id, self._next_id + n)])
            self.x = np.concatenate([self.x, w[:, 0] + self.end])
            self.y = np.concatenate([self.y, w[:, 1]])
            self.hit = np.concatenate([self.hit, np.zeros(n, dtype=bool)])
            self.settled = np.concatenate([self.settled, np.zeros(n, dtype=bool)])
            self._next_id += n
            self._segment += 1
            self.end += SEGMENT_M

    def visible(self, x_robot: float, camera: tuple[float, float]) -> list[tuple[int, float, float]]:
        dx = self.x - x_robot
        idx = np.nonzero((dx >= camera[0]) & (dx <= camera[1]))[0]
        return [(int(self.ids[i]), float(self.x[i]), float(self.y[i])) for i in idx]

    def settle(self, x_behind: float, forget: bool,
               on_settle: Callable[[Any, Any], None] | None = None) -> tuple[int, int]:
        """Weeds with ``x < x_behind``: (how many, how many hit); dropped when ``forget``; ``on_settle(ids, hit)``
        sees them first."""
        done = (self.x < x_behind) & ~self.settled
        n, h = int(done.sum()), int(self.hit[done].sum())
        if on_settle is not None and n:
            on_settle(self.ids[done].copy(), self.hit[done].copy())
        if forget:
            keep = ~done
            self.ids, self.x, self.y, self.hit = self.ids[keep], self.x[keep], self.y[keep], self.hit[keep]
            self.settled = self.settled[keep]
        else:  # the leak: nothing leaves; settled weeds are only marked
            self.settled |= done
        return n, h


class _Scorer:
    """Consumes the valve bank's events into spray intervals and scores them against the lane's weeds."""

    def __init__(self, valves: Any, heads: int, offsets: tuple[float, ...], radius: float,
                 robot_x: Callable[[Any], Any], trace: Callable[[int, float], tuple[Any, Any]], forget: bool) -> None:
        self.valves, self.offsets, self.radius, self.robot_x, self.trace = valves, offsets, radius, robot_x, trace
        self.forget = forget
        self._seen = 0  # events consumed (when not forgetting: index into the kept list)
        self._start: list[float | None] = [None] * heads  # an open spray's start per valve
        self.intervals = 0
        self._cache: dict[int, tuple[Any, Any]] = {}
        #: When a list: each consumed opening's commanded time is appended (a fault campaign counts the openings
        #: after each fault from these, not from the events it forgot).
        self.opens: Any = None

    def score(self, cutoff: float, lane: LazyLane) -> float:
        """Score the events commanded before ``cutoff``; return the time up to which every spray is scored."""
        events = self.valves.events
        k = self._seen
        while k < len(events) and events[k].commanded_t < cutoff:
            k += 1
        batch = events[self._seen:k]
        if self.opens is not None:
            self.opens.extend(e.commanded_t for e in batch if e.action == "open")
        if self.forget:
            del events[:k]  # the valve thread only appends: the prefix is ours
            self._seen = 0
        else:
            self._seen = k
        self._cache = {}  # one read of each drive's trace per scoring
        for i in range(len(self._start)):
            for ev in sorted((e for e in batch if e.valve == i), key=lambda e: e.effective_t):
                if ev.action == "open" and self._start[i] is None:
                    self._start[i] = ev.effective_t
                elif ev.action == "close" and self._start[i] is not None:
                    a = self._start[i]
                    self._start[i] = None
                    assert a is not None
                    self._score(i, a, ev.effective_t, lane)
        opens = [a for a in self._start if a is not None]
        return min([cutoff, *opens])

    def _score(self, i: int, a: float, b: float, lane: LazyLane) -> None:
        self.intervals += 1
        tt = np.arange(a, b + 1e-9, 0.0005)
        if tt.size == 0:  # a close that acts before its open (the open's latency longer): no spray, no hit
            return
        xs = self.robot_x(tt) - self.offsets[i]  # the nozzle along the lane (tool_x = 0)
        if i not in self._cache:
            self._cache[i] = self.trace(i, a - 0.1)
        ts, ps = self._cache[i]
        if len(ts) == 0:
            return
        ys = np.interp(tt, ts, ps)
        cand = np.nonzero((lane.x >= xs.min() - self.radius) & (lane.x <= xs.max() + self.radius))[0]
        if cand.size == 0:
            return
        on = ((np.abs(lane.x[cand][:, None] - xs[None, :]) <= self.radius)
              & (np.abs(lane.y[cand][:, None] - ys[None, :]) <= self.radius))
        lane.hit[cand[on.any(axis=1)]] = True


class _Trace:
    """Position samples of an in-process axis: a bounded deque when forgetting, else a list."""

    def __init__(self, heads: int, forget: bool) -> None:
        self.t: list[Any] = [deque(maxlen=TRACE_KEEP) if forget else [] for _ in range(heads)]
        self.p: list[Any] = [deque(maxlen=TRACE_KEEP) if forget else [] for _ in range(heads)]

    def add(self, i: int, t: float, p: float) -> None:
        self.t[i].append(t)
        self.p[i].append(p)

    def since(self, i: int, t0: float) -> tuple[Any, Any]:
        ts, ps = np.fromiter(self.t[i], float), np.fromiter(self.p[i], float)
        keep = ts >= t0
        return ts[keep], ps[keep]


def _trim(ctl: Any, valves: Any, keep: int) -> int:
    """Keep the newest ``keep`` entries of the controller's logs and the bank's refused opens; how many went."""
    gone = 0
    for log in (ctl.holds, ctl.resumes, ctl.notes, ctl.faults):
        if len(log) > keep:
            n = len(log) - keep
            del log[:n]
            gone += n
    seen = ctl._refused_seen  # the controller reads refused opens from this index on (control/controller._retire)
    if seen > keep:
        n = seen - keep
        del valves.refused[:n]
        ctl._refused_seen -= n
        gone += n
    return gone


class _SimClock:
    """A settable clock (s) for the simulated-time loop."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class GcPauses:
    """The cyclic garbage collector's pauses while started (``gc.callbacks``; s on ``time.perf_counter``)."""

    def __init__(self) -> None:
        self.count = [0, 0, 0]
        self.max_s = [0.0, 0.0, 0.0]
        self.over_10ms = 0
        self.frozen = 0  # objects in the permanent generation (gc.freeze) when the loop started
        self._t = 0.0

    def _cb(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._t = time.perf_counter()
            return
        g, dt = int(info.get("generation", 2)), time.perf_counter() - self._t
        self.count[g] += 1
        self.max_s[g] = max(self.max_s[g], dt)
        self.over_10ms += dt > 0.01

    def start(self) -> None:
        self.frozen = gc.get_freeze_count()
        if self._cb not in gc.callbacks:
            gc.callbacks.append(self._cb)

    def stop(self) -> None:
        if self._cb in gc.callbacks:
            gc.callbacks.remove(self._cb)

    def to_dict(self) -> dict[str, Any]:
        return {"frozen": self.frozen, "collections": list(self.count),
                "max_pause_ms": [round(1e3 * m, 3) for m in self.max_s], "pauses_over_10ms": self.over_10ms}


class FieldStream:
    """``run_field(stream=True)``: the soak's scorer (:class:`_Scorer`) on the field's weeds as the run goes; a weed
    settles (and is forgotten) once every nozzle is past it. Kept: per weed of the field ``hit`` and ``planned``
    (a target's status read as the controller forgets it), per valve opening its commanded time (``opens``), and
    the buffers' peak sizes (``peak``)."""

    def __init__(self, lane: Any, n_field: int, valves: Any, ctl: Any, offsets: tuple[float, ...], radius: float,
                 robot_x: Any, trace: Any, trace_len: Any) -> None:
        self.lane, self.valves, self.ctl, self.robot_x, self.trace_len = lane, valves, ctl, robot_x, trace_len
        self.hit = np.zeros(n_field, dtype=bool)
        self.planned = np.zeros(n_field, dtype=bool)
        self.opens: list[float] = []
        self.scorer = _Scorer(valves, len(offsets), offsets, radius, robot_x, trace, True)
        self.scorer.opens = self.opens
        self.behind = max(offsets) + radius + 0.02  # a weed this far behind the robot is past every nozzle
        self.peak: dict[str, int] = {}
        self._next = 0.0
        ctl.map.on_forget = self._forgotten

    def _forgotten(self, rec: Any) -> None:
        if rec.status == "sprayed":
            self.planned[int(rec.id)] = True

    def _settled(self, ids: Any, hit: Any) -> None:
        self.hit[ids] = hit

    def _score(self, cutoff: float) -> None:
        t = self.scorer.score(cutoff, self.lane)
        self.lane.settle(float(self.robot_x(t)) - self.behind if math.isfinite(t) else math.inf, True, self._settled)

    def after_cycle(self, now: float, t_rel: float) -> None:
        """Every :data:`SCORE_EVERY_S` s: score what the valves did until
        :data:`SCORE_LAG_S` ago (``now``: the run's clock), settle the weeds behind."""
        if t_rel < self._next:
            return
        self._next = t_rel + SCORE_EVERY_S
        self._score(now - SCORE_LAG_S)
        ctl = self.ctl
        sizes = {"trace_samples": int(self.trace_len()), "valve_events": len(self.valves.events),
                 "targets": len(ctl.targets), "lane_weeds": len(self.lane.x), "opens": len(self.opens),
                 "logs": len(ctl.holds) + len(ctl.resumes) + len(ctl.notes) + len(ctl.faults)
                 + len(self.valves.refused)}
        self.peak = {k: max(v, self.peak.get(k, 0)) for k, v in sizes.items()}

    def finish(self) -> None:
        """Score everything left (the run is over)."""
        self._score(math.inf)
        self.lane.settle(math.inf, True, self._settled)


def run_soak(*, duration_s: float, emulate: bool = False, density: float = 20.0, heads: int = 4,
             speed: float = 0.5, seed: int = 0, period_s: float = 0.05, profile_method: str = "qp",
             axis_mode: str = "pp", footprint: float = 0.05, camera: tuple[float, float] = (0.3, 1.1),
             row_s: float = 60.0, forget: bool = True,
             on_row: Callable[[dict[str, Any]], None] | None = None,
             on_cycle: Callable[[float], None] | None = None,
             on_settle: Callable[[Any, Any], None] | None = None) -> SoakResult:
    """Drive a lane of ``density`` weeds/m² for ``duration_s`` at ``speed`` through the intervention controller
    (``emulate``: dryve emulator on 127.0.0.1 in real time; otherwise kinematic axes on a simulated clock), scoring
    and forgetting as it goes (module doc). A row every ``row_s`` s of the run's clock (``on_row(row)`` as each
    ends); ``on_cycle(t)`` after every cycle (``t``: s from the start; a progress bar); ``on_settle(ids, hit)``: the
    weeds (lane ids, in generation order) as they settle, and which were hit."""
    from bonnbot_opt.control.controller import (
        ControllerConfig,
        ControllerFaultError,
        ControllerState,
        InterventionController,
    )
    from bonnbot_opt.control.kinematic_axis import KinematicAxis
    from bonnbot_opt.control.target_map import TargetStatus, WeedSighting
    from bonnbot_opt.hardware.valves import SimulatedValveBank
    from bonnbot_opt.model import AxisLimits
    from bonnbot_opt.planning.instances import default_heads
    from bonnbot_opt.sim.resources import ResourceSampler

    for name, val in (("--soak", duration_s), ("--density", density), ("--speed", speed), ("--period", period_s),
                      ("--footprint", footprint), ("row_s", row_s)):
        if not (math.isfinite(val) and val > 0):
            raise InvalidInputError(name, f"must be > 0, got {val}")
    if not 1 <= heads <= 8:
        raise InvalidInputError("--heads", f"must be 1..8, got {heads}")
    axis = AxisLimits()
    offsets = tuple(h.offset for h in default_heads(heads))
    cfg = ControllerConfig(head_offsets=offsets, axis=axis, robot_speed=speed, tool_x=0.0, tool_y0=0.0,
                           profile_method=profile_method, axis_mode=axis_mode,
                           commit_horizon_s=max(0.15, 2.5 * period_s), deadline_s=min(0.05, 0.8 * period_s),
                           horizon_m=camera[1] + 0.1, forget_behind_m=FORGET_BEHIND_M if forget else math.inf)
    x_start = -camera[1] - 0.05
    lane = LazyLane(density, (axis.stroke_lo, axis.stroke_hi), seed)
    sampler = ResourceSampler(3600.0)
    radius = footprint / 2
    behind = max(offsets) + radius + 0.02  # a weed this far behind the robot is past every nozzle
    planned_done = {TargetStatus.SPRAYED, TargetStatus.COMMITTED}
    rows: list[dict[str, Any]] = []
    state: dict[str, Any] = {"cyc": [], "over": 0, "planned0": 0, "weeds": 0, "hit": 0, "row_weeds": 0,
                             "row_hit": 0, "trimmed": 0, "next_score": SCORE_EVERY_S, "next_row": row_s,
                             "cycles": 0, "overruns": 0, "buf": {}, "trips": 0, "row_trips": 0, "tripped": False}

    def planned_total(ctl: Any) -> int:
        return (sum(1 for r in ctl.targets.values() if r.status in planned_done)
                + int(ctl.forgotten.get("sprayed", 0)) + int(ctl.forgotten.get("refused", 0)))

    def buffers(ctl: Any, valves: Any, trace_len: int) -> dict[str, int]:
        return {"lane_weeds": int(len(lane.x)), "valve_events": len(valves.events), "trace_samples": trace_len,
                "targets": len(ctl.targets), "map_cells": len(ctl.map._index),
                "logs": len(ctl.holds) + len(ctl.resumes) + len(ctl.notes) + len(ctl.faults) + len(valves.refused),
                **{f"qp_{k}": v for k, v in ctl.solver.held().items()}}

    def after_cycle(ctl: Any, valves: Any, scorer: _Scorer, rep: Any, t_rel: float, t_abs: float,
                    trace_len: Callable[[], int]) -> None:
        if ctl.state is ControllerState.FAULTED:  # an operator resets every trip (the campaign's reset_trips)
            if not state["tripped"]:
                state["tripped"] = True
                state["trips"] += 1
                state["row_trips"] += 1
            try:  # (on both clocks: a simulated run left tripped would score nothing for the rest of the run)
                ctl.reset()
                state["tripped"] = False
            except ControllerFaultError:
                pass
        state["cyc"].append(rep.elapsed_s * 1e3)
        state["over"] += int(rep.overrun)
        state["cycles"] += 1
        state["overruns"] += int(rep.overrun)
        lane.upto(x_start + speed * t_rel + camera[1] + SEGMENT_M)
        if t_rel >= state["next_score"]:
            state["next_score"] += SCORE_EVERY_S
            t_scored = scorer.score(t_abs - SCORE_LAG_S, lane)
            n, h = lane.settle(x_start + speed * (t_scored - (t_abs - t_rel)) - behind, forget, on_settle)
            state["weeds"] += n
            state["hit"] += h
            state["row_weeds"] += n
            state["row_hit"] += h
            if forget:
                state["trimmed"] += _trim(ctl, valves, LOG_KEEP)
            b = buffers(ctl, valves, trace_len())
            state["buf"] = {k: max(v, state["buf"].get(k, 0)) for k, v in b.items()}
        if t_rel >= state["next_row"] - period_s:  # (the run's last cycle may fall just short of its end)
            state["next_row"] += row_s
            _, rss, fds, threads = sampler.sample()
            cyc = np.asarray(state["cyc"])
            pt = planned_total(ctl)
            row = {"minute": len(rows) + 1, "t_s": round(t_rel, 2), "cycles": int(cyc.size),
                   "cycle_p95_ms": round(float(np.percentile(cyc, 95)), 3) if cyc.size else 0.0,
                   "cycle_max_ms": round(float(cyc.max()), 3) if cyc.size else 0.0, "overruns": state["over"],
                   "trips": state["row_trips"],
                   "rss_mib": round(rss / 2**20, 2), "fds": fds, "threads": threads,
                   "planned": pt - state["planned0"], "settled": state["row_weeds"], "hit": state["row_hit"],
                   "buffers": state["buf"]}
            rows.append(row)
            state.update(cyc=[], over=0, planned0=pt, row_weeds=0, row_hit=0, buf={}, row_trips=0)
            if on_row is not None:
                on_row(row)
        if on_cycle is not None:
            on_cycle(t_rel)

    def sighting(x_robot: float) -> list[Any]:
        return [WeedSighting(x, y, i) for i, x, y in lane.visible(x_robot, camera)]

    if emulate:
        from bonnbot_opt.hardware.dryve import Axis, run_in_thread
        from bonnbot_opt.hardware.dryve.drive_model import AxisConfig

        keep = TRACE_KEEP if forget else AxisConfig().trace_maxlen
        with run_in_thread(axes=heads, config=AxisConfig(trace_maxlen=keep)) as emu:
            drives = [Axis(emu.host, port, timeout_s=0.25, connect_timeout_s=0.5, name=f"axis{k}")
                      for k, port in enumerate(emu.ports)]
            valves = SimulatedValveBank(heads)
            ctl = InterventionController(drives, valves, cfg)
            try:
                ctl.start(home=True, home_speed_mps=0.5)
                t0 = time.monotonic()
                scorer = _Scorer(valves, heads, offsets, radius, lambda t: x_start + speed * (np.asarray(t) - t0),
                                 lambda i, since: emu.trace(i, since=since), forget)
                k = 0
                while True:
                    now = time.monotonic()
                    t_rel = now - t0
                    if t_rel > duration_s:
                        break
                    rep = ctl.step(sighting(x_start + speed * t_rel), (x_start + speed * t_rel, 0.0, 0.0), now=now)
                    after_cycle(ctl, valves, scorer, rep, t_rel, now,
                                lambda: max(len(m.trace) for m in emu.emulator.models))
                    k += 1
                    time.sleep(max(0.0, t0 + k * period_s - time.monotonic()))
            finally:
                ctl.shutdown()
                for d in drives:
                    d.close()
                valves.shutdown()
    else:
        clock = _SimClock()
        stand_ins = [KinematicAxis(0.0, clock=clock) for _ in range(heads)]
        valves = SimulatedValveBank(heads, clock=clock, threaded=False)
        ctl = InterventionController(stand_ins, valves, cfg, clock=clock)
        ctl.start(home=True)
        trace = _Trace(heads, forget)
        scorer = _Scorer(valves, heads, offsets, radius, lambda t: x_start + speed * np.asarray(t), trace.since,
                         forget)
        tick, per = 0.001, max(1, round(period_s / 0.001))
        for k in range(int(duration_s / tick) + 1):
            clock.t = k * tick
            if k % per == 0:
                rep = ctl.step(sighting(x_start + speed * clock.t), (x_start + speed * clock.t, 0.0, 0.0))
                after_cycle(ctl, valves, scorer, rep, clock.t, clock.t, lambda: max(len(t) for t in trace.t))
            valves.run_pending(clock.t)
            for i, s in enumerate(stand_ins):
                trace.add(i, clock.t, s.position_at(clock.t))
        ctl.shutdown()
    counts = ctl.counts()
    return SoakResult(rows=rows, weeds=state["weeds"], hit=state["hit"], planned=planned_total(ctl),
                      missed=int(counts.get("missed", 0)), cycles=state["cycles"], overruns=state["overruns"],
                      faults=[f for _, f in ctl.faults], trips=state["trips"], emulated=emulate,
                      duration_s=duration_s, density=density,
                      extra={"row_s": row_s, "forget": forget, "spray_intervals": scorer.intervals,
                             "log_entries_trimmed": state["trimmed"], "lane_m": round(lane.end, 1)})


__all__ = ["COLUMNS", "FieldStream", "GcPauses", "LazyLane", "SoakResult", "run_soak", "soak_table",
           "verdict"]
