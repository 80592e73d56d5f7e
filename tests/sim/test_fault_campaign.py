"""The fault campaign (``run --chaos``, DESIGN §17) on the simulated clock: random faults of every kind, each
caught within one cycle, no valve opening from a fault until the run recovered, every reset recovered, and the
weeds between faults hit as in the clean run of the same field. (The emulated campaign is in
tests/motion/test_motion_emulator.py; the long one is ``make soak``.)"""

from __future__ import annotations

import json
import logging
import math

import pytest

from bonnbot_opt.cli import main
from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.hardware.dryve.injection import KINDS, ChaosDraws
from bonnbot_opt.sim.fault_campaign import run_campaign


@pytest.fixture(autouse=True)
def _quiet():
    logging.disable(logging.ERROR)  # every fault logs its trip: hundreds of lines
    yield
    logging.disable(logging.NOTSET)


def test_draws_give_every_kind_once_per_round_on_valid_axes_and_repeat_from_their_seed():
    a, b = ChaosDraws(7, 4), ChaosDraws(7, 4)
    rows = [a.next() for _ in range(3 * len(KINDS))]
    assert rows == [b.next() for _ in range(3 * len(KINDS))]
    for r in range(3):
        assert sorted(k for _, k, _ in rows[r * len(KINDS):(r + 1) * len(KINDS)]) == sorted(KINDS)
    for gap, kind, axis in rows:
        assert 1.0 <= gap <= 2.0
        assert (axis is None) == (kind == "delay-all") and (axis is None or 0 <= axis < 4)
    assert rows != [ChaosDraws(8, 4).next() for _ in range(3 * len(KINDS))]


@pytest.mark.parametrize(("kwargs", "field"), [({"n_axes": 0}, "n_axes"), ({"kinds": ("melt",)}, "kinds"),
                                               ({"min_gap_s": 2.0, "max_gap_s": 1.0}, "min_gap_s")])
def test_bad_draws_are_refused_in_one_line(kwargs, field):
    args = {"seed": 0, "n_axes": 4} | kwargs
    with pytest.raises(InvalidInputError, match=f"^{field}: "):
        ChaosDraws(**args)


# realtime: on the simulated clock too, a cycle's deadline is on the wall clock (time.perf_counter), so a starved
# run drops plans the clean run kept; run alone, after the parallel part (tests/conftest.py)
@pytest.mark.realtime
def test_a_campaign_catches_every_fault_keeps_valves_shut_recovers_and_hits_as_the_clean_run_between_faults():
    """Fails when the valves are not inhibited on a hold/trip, when the watchdog does not judge between cycles, when
    a reset does not bring the run back, or when the hit rate between faults falls off the clean run's."""
    for _ in range(3):  # the simulated clock still drops a plan whose cycle overran on the wall clock: a starved
        res = run_campaign(5, 30, emulate=False, sample_every_s=1.0)  # run is repeated, like the emulator's
        if res.run.overruns + (res.clean.overruns if res.clean else 0) <= 0.02 * res.run.cycles:
            break
    out = res.to_dict()
    c = out["checks"]
    assert c["faults"] >= 9 and set(out["kinds"]) == set(KINDS), out["kinds"]
    for r in out["injections"]:
        assert r["action"] in ("trip", "hold") and r["within_one_cycle"], r
        assert r["opens_after_trip"] == 0 and r["recovered_after_s"] is not None, r
    # an opening from the fault until the watchdog could know of it (a delayed answer: up to 45 ms) is the only kind
    assert c["opens_after_fault"] <= sum(r["kind"] in ("delay", "delay-all") for r in out["injections"])
    assert res.ok
    bf = out["between_faults"]
    assert bf["weeds"] >= 40, bf
    assert abs(bf["delta_points"]) <= 5.0, bf  # the simulated clock: the same hits but for overrun cycles
    assert out["lost_to_faults"] > 0  # faults do cost weeds: the comparison is not vacuous
    assert len(out["run"]["resources"]) >= 3 and all(s["fds"] > 0 for s in out["run"]["resources"])


def test_run_chaos_prints_the_json_report_and_refuses_what_cannot_work(capsys):
    assert main(["run", "--chaos", "2", "--duration", "12", "--no-clean-run", "--format", "json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["checks"]["faults"] >= 2 and out["clean"] is None and out["reference"] is None and out["ok"]
    assert out["checks"]["within_one_cycle"] == out["checks"]["recovered"] == out["checks"]["faults"]
    assert out["run"]["buffers_peak"]["valve_events"] < 40 and out["resources"] and out["gc"]["collections"]
    assert {"trip_latency_s", "opens_after_fault", "recovered_after_s"} <= set(out["injections"][0])
    for argv, msg in ((["run", "--chaos", "1"], "--chaos: a campaign needs --duration S"),
                      (["run", "--duration", "10", "--length", "3"], "--duration: give --length or --duration"),
                      (["run", "--chaos", "1", "--duration", "2"], "--duration: must be"),
                      (["run", "--chaos", "1", "--duration", "10", "--inject", "fault@1"], "--chaos: a campaign draws"),
                      (["run", "--no-clean-run"], "--no-clean-run: only with --chaos"),
                      (["run", "--no-whole-field-run"], "--no-whole-field-run: only with --chaos")):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert msg in err and "Traceback" not in err, (argv, err)


def _states(log):
    """``on_cycle`` for :func:`run_campaign`: per controller (one per run, in order), after each cycle: t, whether
    it was stopped (tripped, or its valves held)."""
    def on_cycle(ctl, t, _emu=None):
        log.setdefault(id(ctl), []).append((t, str(ctl.state) == "faulted" or ctl.valves.inhibited is not None))
    return on_cycle


@pytest.mark.realtime
def test_the_reference_stops_exactly_in_the_fault_windows_and_judges_the_same_weeds():
    """The reference run has no fault and is stopped (tripped then reset, or its valves held then released, as
    the campaign's fault was met) in the campaign's windows, from the valves' closing to the recovery, each end in
    the first cycle at or after it; the weeds judged are those whose passage is clear of every window. Fails when
    the reference runs without its stops, or stops elsewhere, or when the exposed weeds count as between faults."""
    log: dict[int, list] = {}
    res = run_campaign(3, 20, emulate=False, whole_field=False, sample_every_s=None, on_cycle=_states(log))
    assert res.reference is not None and res.clean is None and len(log) == 2
    rows = res.run.injections
    assert len(rows) >= 5 and len(res.stops()) == len(rows)
    ref = list(log.values())[1]
    # the reference's stopped stretches: from the first cycle of a stop to the first cycle running free after it
    spans, start = [], None
    for t, stopped in ref:
        if stopped and start is None:
            start = t
        elif not stopped and start is not None:
            spans.append((start, t))
            start = None
    # a stop between two cycles (a hold cleared within 5 ms) is not seen by any cycle: not mirrored
    seen = [(s, r) for s, r in zip(res.stops(), rows, strict=True) if math.ceil(s[0] / 0.05 - 1e-9) * 0.05 < s[1]]
    assert len(spans) == len(seen) >= len(rows) - 1, (spans, res.stops())
    assert {how for _, _, how in res.stops()} == {"trip", "hold"}
    for (a, b), ((lo, hi, how), r) in zip(spans, seen, strict=True):
        assert how == ("hold" if r["action"] == "hold" else "trip")
        closed = r["t_s"] + (r["trip_latency_s"] or 0.0)
        assert lo == pytest.approx(closed) and hi == pytest.approx(r["t_s"] + r["recovered_after_s"])
        # applied in the first cycle at or after each end; on_cycle runs before that, so it sees it one cycle on
        assert lo < a <= lo + 0.1 + 1e-9 and hi < b <= hi + 0.1 + 1e-9, ((a, b), (lo, hi))
    assert all("stop" in f for f in res.reference.faults) and not res.reference.injections
    assert len(res.reference.faults) == sum(how == "trip" for (_, _, how), _ in seen)
    # the weeds between faults, recomputed: passage (first head − lead .. last head + after) clear of every window
    wins = [(r["t_s"], r["t_s"] + r["recovered_after_s"]) for r in rows]
    clear = [j for j, (t1, t2) in enumerate(res.run.weed_pass_t)
             if all(t2 + res.after_s < lo or t1 - res.lead_s > hi for lo, hi in wins)]
    assert res.between_faults() == clear and 0 < len(clear) < res.run.weeds
    assert sorted(res.exposed() + clear) == list(range(res.run.weeds))
    assert res.to_dict()["between_faults"]["weeds"] == len(clear)


def test_a_streamed_run_keeps_its_buffers_bounded_and_scores_as_the_full_run():
    """``stream=True`` (every campaign run): drive traces, valve events and targets stay bounded however long
    the run, and the hits are those of the end-of-run score. Fails when the scorer keeps the valve events, the
    trace keeps every sample, or the controller forgets no target."""
    from bonnbot_opt.sim.field_run import run_field
    from bonnbot_opt.sim.soak import TRACE_KEEP

    for _ in range(3):  # a cycle that overran on the wall clock drops a plan: repeat a starved pair
        full = run_field(length=12.0, seed=4)
        streamed = run_field(length=12.0, seed=4, stream=True)
        if full.overruns + streamed.overruns == 0:
            break
    assert streamed.weed_hit == full.weed_hit and streamed.weed_planned == full.weed_planned
    assert streamed.hit == full.hit > 100 and streamed.planned == full.planned
    peak = streamed.extra["buffers_peak"]
    assert full.cycles * 50 > 2 * TRACE_KEEP  # the run is long enough for the bounds to bite
    assert peak["trace_samples"] <= TRACE_KEEP, peak
    assert peak["valve_events"] <= 40 and peak["targets"] <= 80, peak  # a few s of the field, not all 160 weeds
    assert streamed.extra["gc"]["collections"][0] > 0


@pytest.mark.realtime
def test_between_faults_the_campaign_hits_within_2_points_of_its_reference():
    """λ = 20 (four heads past capacity), 40 s on the simulated clock: between faults the campaign hits, and hits
    what it planned, within 2 points of the reference (the same field, stopped in the same windows without the
    faults). Fails when the run does not come back whole after a fault (valves left held after a hold clears)."""
    for _ in range(3):  # a starved cycle drops a plan on the wall clock: repeat a starved pair
        res = run_campaign(6, 40, emulate=False, density=20.0, whole_field=False, sample_every_s=None)
        assert res.reference is not None
        if res.run.overruns + res.reference.overruns <= 5:
            break
    bf = res.between()
    assert bf["weeds"] >= 100 and res.checks()["faults"] >= 12, bf
    assert bf["within_2_points"] and abs(bf["delta_points"]) <= 2.0, bf
    assert abs(bf["reference"]["delta_hit_of_planned_points"]) <= 2.0, bf
    assert bf["whole_field_clean"] is None and res.clean is None
