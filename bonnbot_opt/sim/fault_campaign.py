"""A fault campaign: minutes of random faults of every kind under the controller, against fault-free runs of the field.

:func:`run_campaign` drives one field up to three times through :func:`~bonnbot_opt.sim.field_run.run_field`, each
streamed (memory bounded whatever the length: sprays scored as the run goes, each weed forgotten once every nozzle
is past it, keeping per weed only hit and planned; DESIGN §17.1): first under a campaign
(:class:`~bonnbot_opt.hardware.dryve.injection.ChaosDraws`: every injection kind in turn, on random axes, one at a
time after a random clean gap, each cleared after ``inject_duration_s`` and the controller reset as an operator
would); then the *reference*: the same field without faults, stopped in the campaign's fault windows (from the
valves' closing to the recovery: tripped, or its valves held, as the fault was first met), so that the weeds
between faults compete for the heads with the same weeds, lost at the same moments, as in the campaign; then the
whole field clean (the earlier, unfair comparison, kept as ``whole_field_clean``). In all, any other trip (a
starved cycle) is reset at once too.

A weed is *between faults* when its passage under the heads (from the first head to the last, widened by ``lead_s``
before — a head starts its move to a weed up to that long before the spray — and ``after_s`` after) lies clear of
every fault, from the injection to the run's recovery; otherwise it is exposed (lost or half-served in the
campaign). Why the stops: at λ = 10 four heads are past capacity, and in a clean run of the whole field the heads
are still busy with the exposed weeds the campaign lost, so the weeds after each reset faced less competition in
the campaign (+6.6 points for the campaign, seed 29, 700 s emulated); a field *without* the exposed weeds frees
the heads before each fault as well (−1.6 to −2.3 points on the simulated clock, where the truth is 0). (The
passage, not the clean run's spray time: under joint assignment the faulted run may give a weed to a later head
than the clean run did.)

The result holds, per fault, the ``--inject`` record (``trip_latency_s``, ``within_one_cycle``,
``opens_after_fault``, ``opens_after_trip``, ``recovered_after_s``), over the run the weeds planned, hit and lost to
faults, cycles, overruns, the process's resources and the garbage collector's pauses, and between faults hit and
hit of planned in each run.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Any

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.hardware.dryve.injection import KINDS, ChaosDraws
from bonnbot_opt.sim.field_run import FieldRunResult, run_field

#: How long before its spray a weed depends on the stack (s): a head's move to it (τ ≤ 0.65 s across the whole
#: 1.3 m stroke, 0.36 s across a head's quarter) starts at most this early.
LEAD_S = 0.6
#: How long after its spray starts a weed still depends on it (s): the pulse and the valve's closing.
AFTER_S = 0.05
#: Of a field run, what lies before the first weed can reach the first head and after the last passes the last (m):
#: the camera's far edge + 0.05 m, the heads' depth 0.36 m, 0.15 m run-out (:func:`run_field`).
_RUN_MARGIN_M = 1.1 + 0.05 + 0.36 + 0.15


@dataclass
class CampaignResult:
    """The campaign's run, the reference (the field stopped in the fault windows) and the whole field clean (each
    ``None`` when skipped), and how they compare."""

    seed: int
    run: FieldRunResult
    reference: FieldRunResult | None
    clean: FieldRunResult | None
    period_s: float
    lead_s: float = LEAD_S
    after_s: float = AFTER_S

    def fault_windows(self) -> list[tuple[float, float]]:
        """``(from, to)`` s from the start: each injection until the run recovered (the end, if it never did)."""
        end = self.run.duration_s
        out = []
        for r in self.run.injections:
            rec = r["recovered_after_s"]
            out.append((r["t_s"], r["t_s"] + rec if rec is not None else end))
        return out

    def _clear(self) -> list[bool]:
        """Per weed of the field: its passage (widened) clear of every fault window (module docstring)."""
        wins = self.fault_windows()
        out = []
        for t_first, t_last in self.run.weed_pass_t:
            a, b = t_first - self.lead_s, t_last + self.after_s
            out.append(all(b < lo or a > hi for lo, hi in wins))
        return out

    def between_faults(self) -> list[int]:
        """Indices of the weeds clear of every fault window (module docstring)."""
        return [j for j, c in enumerate(self._clear()) if c]

    def exposed(self) -> list[int]:
        """Indices of the weeds whose passage overlaps a fault window."""
        return [j for j, c in enumerate(self._clear()) if not c]

    def stops(self) -> list[tuple[float, float, str]]:
        """The reference's stops, ``(from, to, how)`` s from the start: per fault from when the valves closed (the
        injection, when they were closed already or never were) until the run recovered; held where the fault was
        first met by a hold (the controller goes on planning, the valves refuse), else tripped."""
        out = []
        for (lo, hi), r in zip(self.fault_windows(), self.run.injections, strict=True):
            lat = r["trip_latency_s"] if r["action"] in ("trip", "hold") else None
            out.append((lo + (lat or 0.0), hi, "hold" if r["action"] == "hold" else "trip"))
        return out

    def checks(self) -> dict[str, Any]:
        """What the campaign shows: every fault caught within one cycle, the valve openings from a fault until the
        run recovered (``opens_after_fault``: those before the fault could be known, within the watchdog's
        detection bound, included) and from the valves' closing (``opens_after_trip``), every reset recovered."""
        rows = self.run.injections
        return {"faults": len(rows),
                "within_one_cycle": sum(bool(r["within_one_cycle"]) for r in rows),
                "all_within_one_cycle": all(r["within_one_cycle"] for r in rows),
                # the valves were already held or tripped (a starved poll, say) when the fault came: safe, but the
                # fault's own detection was not exercised
                "already_closed": sum(r["action"] == "already-closed" for r in rows),
                "opens_after_fault": sum(r["opens_after_fault"] for r in rows),
                "opens_after_trip": sum(r["opens_after_trip"] for r in rows),
                "recovered": sum(r["recovered_after_s"] is not None for r in rows),
                "all_recovered": all(r["recovered_after_s"] is not None for r in rows)}

    @property
    def ok(self) -> bool:
        """Every fault caught within one cycle, no valve opening once the valves closed, every reset recovered (the
        rule of ``run --inject``'s exit code)."""
        c = self.checks()
        return bool(c["faults"] and c["all_within_one_cycle"] and c["opens_after_trip"] == 0 and c["all_recovered"])

    def between(self) -> dict[str, Any]:
        """Between faults: the weeds, and per run their hit and hit of planned (``hit_of_planned_pct``: hit among
        those the controller planned); ``delta_points``: campaign − reference (the fair comparison; the target is
        ±2 points), ``whole_field_clean.delta_points``: campaign − the clean run of the whole field."""
        sel = self.between_faults()
        out: dict[str, Any] = {"weeds": len(sel), **_rates(self.run, sel), "reference": None,
                               "whole_field_clean": None, "delta_points": None, "within_2_points": None}
        for key, other in (("reference", self.reference), ("whole_field_clean", self.clean)):
            if other is None:
                continue
            r = _rates(other, sel)
            r["delta_points"] = _delta(out["hit_pct"], r["hit_pct"])
            r["delta_hit_of_planned_points"] = _delta(out["hit_of_planned_pct"], r["hit_of_planned_pct"])
            out[key] = r
        if out["reference"] is not None and out["reference"]["delta_points"] is not None:
            out["delta_points"] = out["reference"]["delta_points"]
            out["within_2_points"] = abs(out["delta_points"]) <= 2.0
        return out

    def to_dict(self) -> dict[str, Any]:
        import numpy as np

        rows = self.run.injections
        lat = [r["trip_latency_s"] for r in rows if r["trip_latency_s"] is not None]
        rec = [r["recovered_after_s"] for r in rows if r["recovered_after_s"] is not None]

        def pct(xs: list[float], q: float) -> float | None:
            return float(np.percentile(xs, q)) if xs else None

        lost = None
        if self.clean is not None:
            lost = sum(1 for a, b in zip(self.clean.weed_hit, self.run.weed_hit, strict=True) if a and not b)
        run = self.run.to_dict()
        run.pop("injections")
        return {
            "seed": self.seed, "duration_s": self.run.duration_s, "emulated": self.run.emulated,
            "checks": self.checks(), "ok": self.ok,
            "kinds": dict(Counter(r["kind"] for r in rows)),
            "trip_latency_ms": {"p50": _ms(pct(lat, 50)), "p99": _ms(pct(lat, 99)), "max": _ms(max(lat, default=None))},
            "recovery_ms": {"p50": _ms(pct(rec, 50)), "max": _ms(max(rec, default=None))},
            "weeds": self.run.weeds, "planned": self.run.planned, "hit": self.run.hit,
            "hit_of_planned_pct": _pct(self.run.planned_hit, self.run.planned),
            "exposed_weeds": len(self.run.weed_hit) - len(self.between_faults()),
            "reference_hit": self.reference.hit if self.reference is not None else None,
            "clean_hit": self.clean.hit if self.clean is not None else None, "lost_to_faults": lost,
            "between_faults": self.between(), "cycles": self.run.cycles, "overruns": self.run.overruns,
            "resources": self.run.resources, "gc": self.run.extra.get("gc"),
            "injections": rows, "run": run,
            "reference": self.reference.to_dict() if self.reference is not None else None,
            "clean": self.clean.to_dict() if self.clean is not None else None,
        }


def _pct(n: int, d: int) -> float | None:
    return 100.0 * n / d if d else None


def _delta(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None else a - b


def _rates(r: FieldRunResult, sel: list[int]) -> dict[str, Any]:
    """Of run ``r``, over the weeds ``sel`` (field indices): hit, planned, planned and hit, and their rates."""
    hit = sum(r.weed_hit[j] for j in sel)
    planned = sum(r.weed_planned[j] for j in sel)
    planned_hit = sum(r.weed_hit[j] and r.weed_planned[j] for j in sel)
    return {"hit": int(hit), "hit_pct": _pct(hit, len(sel)), "planned": int(planned),
            "planned_hit": int(planned_hit), "hit_of_planned_pct": _pct(planned_hit, planned)}


def _ms(x: float | None) -> float | None:
    return None if x is None else round(1e3 * x, 2)


def campaign_length_m(duration_s: float, speed: float) -> float:
    """The field length (m) whose run lasts ``duration_s`` at ``speed`` (:func:`run_field`'s run-in and run-out)."""
    return speed * duration_s - _RUN_MARGIN_M


def run_campaign(seed: int, duration_s: float, *, emulate: bool = True, heads: int = 4, density: float = 10.0,
                 speed: float = 0.5, period_s: float = 0.05, field_seed: int = 0, min_gap_s: float = 1.5,
                 max_gap_s: float = 3.0, inject_duration_s: float = 0.3, kinds: tuple[str, ...] = KINDS,
                 sample_every_s: float | None = 5.0, clean: bool = True, whole_field: bool = True,
                 **run_kwargs: Any) -> CampaignResult:
    """A campaign of ``duration_s`` s (module docstring) with draws from ``seed`` on the field of ``field_seed``,
    then (``clean``) the reference, the field stopped in the fault windows (:meth:`CampaignResult.stops`), and
    (``clean`` and ``whole_field``) the whole field without faults. ``run_kwargs`` go to :func:`run_field` for
    every run; each is streamed, and with ``emulate`` runs with the heap frozen once its controller started
    (``gc.freeze``)."""
    if not (math.isfinite(duration_s) and 5.0 <= duration_s <= 86400):
        raise InvalidInputError("--duration", f"must be in [5, 86400] s, got {duration_s}")
    if not (math.isfinite(speed) and speed > 0):
        raise InvalidInputError("--speed", f"must be > 0, got {speed}")
    length = campaign_length_m(duration_s, speed)
    if length <= 0.1:
        raise InvalidInputError("--duration", f"too short for a field at {speed:g} m/s: need > "
                                              f"{(_RUN_MARGIN_M + 0.1) / speed:.1f} s")
    draws = ChaosDraws(seed, heads, kinds=kinds, min_gap_s=min_gap_s, max_gap_s=max_gap_s)
    common = dict(emulate=emulate, length=length, density=density, heads=heads, speed=speed, seed=field_seed,
                  period_s=period_s, inject_duration_s=inject_duration_s, reset_trips=True, stream=True,
                  gc_freeze=emulate, sample_every_s=sample_every_s, **run_kwargs)
    res = CampaignResult(seed, run_field(chaos=draws, **common), None, None, period_s)
    if clean:
        res.reference = run_field(stops=res.stops(), **common)
        if whole_field:
            res.clean = run_field(**common)
    return res


__all__ = ["AFTER_S", "LEAD_S", "CampaignResult", "campaign_length_m", "run_campaign"]
