"""The soak's streaming run (``run --soak``, DESIGN §17, "Long runs"): on the simulated clock its buffers stay bounded
as the run lengthens, while the same run without forgetting (the leak) grows with it; the hits it scores as it goes
are the hits ``run_field`` scores at the end; the verdict judges the rows. (The emulated soak is in
tests/motion/test_motion_emulator.py; the 30-minute one is ``make soak``.)"""

from __future__ import annotations

import json

import numpy as np
import pytest

from bonnbot_opt.cli import main
from bonnbot_opt.sim import soak
from bonnbot_opt.sim.soak import LazyLane, run_soak, verdict

BUFFERS = ("lane_weeds", "valve_events", "trace_samples", "targets", "map_cells", "logs")


def _bounded(rows: list[dict]) -> dict[str, bool]:
    """Per buffer: whether its largest size in the last row is within 30 % (+20 entries) of its largest in the second
    (the first fills the deques and the window ahead)."""
    return {k: rows[-1]["buffers"][k] <= 1.3 * rows[1]["buffers"][k] + 20 for k in BUFFERS}


@pytest.fixture(scope="module")
def runs():
    kw = {"duration_s": 48.0, "row_s": 8.0, "density": 20.0, "profile_method": "analytic"}
    return run_soak(**kw), run_soak(forget=False, **kw)


def test_buffers_stay_bounded_as_the_run_lengthens_and_the_leak_grows(runs):
    bounded, leak = runs
    assert len(bounded.rows) == len(leak.rows) == 6
    assert bounded.weeds > 300 and bounded.hit > 0.5 * bounded.weeds
    assert all(_bounded(bounded.rows).values()), [r["buffers"] for r in bounded.rows]
    # without forgetting every buffer but the logs (none in a clean run) grows with the run
    grows = {k: not v for k, v in _bounded(leak.rows).items()}
    assert grows == {**dict.fromkeys(BUFFERS, True), "logs": False}, [r["buffers"] for r in leak.rows]
    # the same lane, the same spray: forgetting changes what is kept, not what is scored
    assert [r["hit"] for r in bounded.rows] == [r["hit"] for r in leak.rows]
    assert bounded.weeds == leak.weeds


def test_the_report_names_each_quantity_once(runs):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("json_keys", Path(__file__).parents[1] / "test_json_keys.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    doc = runs[0].to_dict()
    assert doc["verdict"]["checks"] and mod.duplicate_meanings(doc) == []


def test_the_streaming_score_is_run_fields_score_on_the_same_lane(monkeypatch):
    """Two segments of the lane, scored as the run goes, against ``run_field``'s end-of-run score of the same weeds
    (the same controller on the same clock; only what is kept differs)."""
    import bonnbot_opt.sim.fields as fields
    from bonnbot_opt.sim.field_run import run_field

    lane = LazyLane(20.0, (0.0, 1.3), 3)
    lane.upto(2 * soak.SEGMENT_M)
    weeds = np.c_[lane.x, lane.y]
    monkeypatch.setattr(fields, "make_field", lambda spec, stroke, seed: fields.Field(
        2 * soak.SEGMENT_M, 0.0, 1.3, weeds, np.zeros((0, 2)), np.zeros(0)))
    ref = run_field(length=2 * soak.SEGMENT_M, density=20.0, seed=3, profile_method="analytic")
    monkeypatch.undo()
    got: dict[int, bool] = {}
    run_soak(duration_s=ref.duration_s, row_s=100.0, density=20.0, seed=3, profile_method="analytic",
             on_settle=lambda ids, hit: got.update(zip(ids.tolist(), hit.tolist(), strict=True)))
    settled = [i for i in range(len(weeds)) if i in got]
    assert len(settled) > 0.9 * len(weeds)  # all but the last ~0.9 m, not yet behind every nozzle at the end
    agree = sum(got[i] == ref.weed_hit[i] for i in settled)
    assert agree >= 0.98 * len(settled), (agree, len(settled))
    assert sum(got[i] for i in settled) > 0.6 * len(settled)


def test_the_logs_keep_their_newest_entries_and_the_controller_still_reads_refused_opens_from_its_index():
    from types import SimpleNamespace

    ctl = SimpleNamespace(holds=[(t, "h") for t in range(500)], resumes=[], notes=[(t, "n") for t in range(50)],
                          faults=[], _refused_seen=300)
    valves = SimpleNamespace(refused=[(t, 0, t, "r") for t in range(320)])
    gone = soak._trim(ctl, valves, 100)
    assert gone == 400 + 200 and len(ctl.holds) == 100 and ctl.holds[0] == (400, "h") and len(ctl.notes) == 50
    assert ctl._refused_seen == 100 and valves.refused[ctl._refused_seen] == (300, 0, 300, "r")


def test_a_close_that_acts_before_its_open_scores_no_hit_and_does_not_stop_the_run():
    """Under load an open's latency can outlast the close's (their effective times in the wrong order): an interval
    that ends before it starts sprays nothing (it once raised in ``min`` of no samples and ended an emulated soak)."""
    lane = LazyLane(20.0, (0.0, 1.2), 0)
    lane.upto(5.0)
    sc = soak._Scorer(None, 1, (0.0,), 0.025, lambda t: np.asarray(t) * 0.5,
                      lambda i, t0: (np.array([0.0, 10.0]), np.array([0.6, 0.6])), True)
    sc._score(0, 2.0, 1.99, lane)
    assert sc.intervals == 1 and not lane.hit.any()


def test_the_weed_map_keeps_no_empty_cells_of_forgotten_targets():
    """A long lane's map: forgetting the targets behind must forget their index cells too (else one per weed)."""
    from bonnbot_opt.control.target_map import TargetMap, TargetStatus, WeedSighting

    m = TargetMap(0.01)
    for k in range(1000):
        (rec,) = m.add([WeedSighting(0.05 * k, 0.3, k)])
        rec.status = TargetStatus.SPRAYED
        if k >= 10:
            m.forget(m[k - 10])
    assert len(m) == 10 and len(m._index) == 10 and m.forgotten["sprayed"] == 990


def test_the_verdict_judges_growth_fds_threads_and_p95():
    row = {"cycle_p95_ms": 10.0, "rss_mib": 100.0, "fds": 20, "threads": 8}
    def failed(*rows):
        v = verdict(list(rows))
        return v["ok"], [c["check"] for c in v["checks"] if not c["ok"]]

    assert verdict([row])["ok"] is None
    assert failed(row, dict(row, rss_mib=104.0, cycle_p95_ms=11.9)) == (True, [])
    assert failed(row, dict(row, rss_mib=105.0)) == (False, ["rss_growth_mb"])  # 5 MiB = 5.24 MB
    assert failed(row, dict(row, fds=21)) == (False, ["fds_growth"])
    assert failed(row, dict(row, threads=9)) == (False, ["threads_growth"])
    assert failed(row, dict(row, cycle_p95_ms=7.9)) == (False, ["p95_last_over_first"])
    rows = [dict(row, minute=k + 1, cycles=1200, cycle_max_ms=20.0, overruns=0, trips=0, planned=9, hit=8)
            for k in range(2)]
    text = soak.soak_table({"rows": rows, "weeds": 9, "hit": 8, "planned": 9, "cycles": 2400, "overruns": 0,
                            "trips": 0, "verdict": verdict(rows)})
    assert text.splitlines()[0].split() == soak.COLUMNS and text.endswith("verdict: ok\n")


def test_run_soak_prints_rows_and_a_verdict_and_refuses_what_cannot_work(capsys):
    assert main(["run", "--soak", "0.3", "--method", "analytic", "--format", "json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["density"] == 20.0 and len(out["rows"]) == 0 and out["verdict"]["ok"] is None
    for bad in (["--soak", "0"], ["--soak", "1", "--chaos", "1"], ["--soak", "1", "--duration", "60"],
                ["--soak", "1", "--density", "-1"], ["--soak", "1", "--inject", "fault@1"]):
        assert main(["run", *bad]) == 2
        assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_a_trip_on_the_simulated_clock_is_reset_and_the_run_goes_on_spraying(monkeypatch):
    """A drive fault 10 s into a simulated soak: counted once, reset at once (an operator), and the rows after it
    still plan and hit weeds (a run left tripped would settle every later weed as missed)."""
    from bonnbot_opt.control import kinematic_axis

    made: list = []
    real_init = kinematic_axis.KinematicAxis.__init__

    def init(self, *a, **kw):  # noqa: ANN001, ANN002, ANN003
        real_init(self, *a, **kw)
        made.append(self)

    monkeypatch.setattr(kinematic_axis.KinematicAxis, "__init__", init)
    fired = []

    def on_cycle(t: float) -> None:
        if t >= 10.0 and not fired:
            fired.append(t)
            made[0].inject("fault")

    res = run_soak(duration_s=24.0, row_s=8.0, density=20.0, profile_method="analytic", on_cycle=on_cycle)
    assert fired and res.trips == 1, res.faults
    assert res.rows[-1]["planned"] > 0 and res.rows[-1]["hit"] > 0, res.rows
