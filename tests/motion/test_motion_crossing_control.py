"""Fly-through in the controller (issue 22 item 6, DESIGN §15): profile position refuses ``pass_speed > 0`` in one
line; in csp mode the controller streams the crossing profile, commits through crossings to a rest, and the run's
crossing speed, measured from the axes' position samples, is the plan's."""

from __future__ import annotations

import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from bonnbot_opt.control.config import ControllerConfig
from bonnbot_opt.control.crossing import CYCLE_CROSSING_SOLVER, commit_count, cycle_solver, rest_after
from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.formulations.profile_problem import ProfileProblem, Target
from bonnbot_opt.model import AxisLimits
from bonnbot_opt.motion.analytic import analytic_profile
from bonnbot_opt.ros import node_config as ncfg
from bonnbot_opt.sim.crossing_speed import crossing_speed_errors
from bonnbot_opt.sim.field_run import run_field


@pytest.mark.parametrize(("kw", "words"), [
    ({"pass_speed": 1.0}, "axis_mode 'csp'"),  # the default mode is pp
    ({"pass_speed": 1.0, "axis_mode": "csp", "retime_margin_s": 0.01}, "retime_margin_s"),
    ({"pass_speed": -0.5, "axis_mode": "csp"}, "pass_speed"),
    ({"pass_speed": 6.0, "axis_mode": "csp"}, "v_max"),
])
def test_what_cannot_cross_is_refused_in_one_line_naming_pass_speed(kw, words):
    with pytest.raises(InvalidInputError) as err:
        ControllerConfig(**kw)
    assert err.value.field == "pass_speed" and words in str(err.value) and "\n" not in str(err.value)
    assert ControllerConfig(pass_speed=1.0, axis_mode="csp").pass_speed == 1.0


def test_the_ros_parameter_controller_pass_speed():
    cfg = ncfg.with_overrides("controller", ncfg.load("controller"),
                              ["controller.pass_speed=1.0", 'controller.axis_mode="csp"'])
    assert cfg.sections["controller"].pass_speed == 1.0
    assert "controller.pass_speed" in cfg.flat()
    with pytest.raises(InvalidInputError) as err:
        ncfg.with_overrides("controller", ncfg.load("controller"), ["controller.pass_speed=1.0"])
    assert err.value.field == "controller.pass_speed"


def test_run_refuses_pass_speed_in_pp_mode_with_exit_2():
    out = subprocess.run([sys.executable, "-m", "bonnbot_opt.cli", "run", "--pass-speed", "1", "--mode", "pp"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "pass_speed" in out.stderr and "csp" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr


# --------------------------------------------------------------------------- commit through crossings to a rest
AX = AxisLimits()
S = 0.011


def _prof(vs: list[float]) -> object:
    ts = [0.3 + 0.25 * k for k in range(len(vs))]
    ys = [0.3 + 0.1 * k for k in range(len(vs))]
    targets = tuple(Target(t, y, k, v) for k, (t, y, v) in enumerate(zip(ts, ys, vs, strict=True)))
    pr = ProfileProblem(0.0, 0.2, targets, AX, S)
    return analytic_profile(pr)


def test_commits_run_through_crossings_to_the_next_stop_or_the_routes_end():
    prof = _prof([0.0, 1.0, 1.0, 0.0, 1.0])
    starts = [mv.t_start for mv in prof.moves]
    assert commit_count(prof, starts[0] + 1e-6) == 1  # a stop: as before
    assert commit_count(prof, starts[1] + 1e-6) == 4  # a crossing commits what follows it, up to the stop
    assert commit_count(prof, starts[4] + 1e-6) == 5  # ... or the route's end
    assert commit_count(prof, starts[0] - 1e-6) == 0
    assert rest_after(prof, 3) == (None, None) and rest_after(prof, 1) == (None, None)
    t_rest, y_rest = rest_after(prof, 4)
    assert t_rest == pytest.approx(prof.moves[4].t_end + 1.0 / AX.a_max)
    assert y_rest == pytest.approx(prof.moves[4].p_end + 0.5 / AX.a_max)  # v²/(2a) past the window's end
    assert prof.v[-1] == 0.0 and prof.p[-1] == pytest.approx(y_rest)


def test_crossing_speed_is_measured_from_samples_alone():
    t = np.arange(0.0, 2.0, 0.001)
    p = 0.5 + 0.4 * np.sin(2.0 * t)  # a drive that moves at 0.8·cos(2t) m/s
    recs = [SimpleNamespace(id=1, head=0, status="sprayed", t_spray=0.5, v_cross=0.8 * np.cos(1.0)),
            SimpleNamespace(id=2, head=0, status="sprayed", t_spray=1.0, v_cross=1.0),  # planned 1, moves 0.8 cos 2
            SimpleNamespace(id=3, head=0, status="sprayed", t_spray=1.2, v_cross=0.0),  # a stop: not a crossing
            SimpleNamespace(id=4, head=0, status="missed", t_spray=None, v_cross=0.0)]
    out = crossing_speed_errors(recs, lambda i: (t, p), {0: 0}, S)
    assert out["crossings"] == 2 and out["crossings_unmeasured"] == 0
    assert out["crossing_speed_err_max_mps"] == pytest.approx(1.0 - 0.8 * np.cos(2.0 + S), abs=0.01)
    assert out["crossing_worst"]["target"] == "2"
    ok = crossing_speed_errors(recs[:1], lambda i: (t, p), {0: 0}, S)
    assert ok["crossing_speed_err_max_mps"] < 0.01


# --------------------------------------------------------------------------- the run on kinematic axes
@pytest.fixture(scope="module")
def kinematic_runs() -> dict[float, object]:
    return {v: run_field(length=3.0, density=10.0, seed=3, axis_mode="csp", pass_speed=v, assign="static")
            for v in (0.0, 1.0)}


def test_at_one_metre_per_second_every_planned_weed_is_hit_at_its_planned_crossing_speed(kinematic_runs):
    res = kinematic_runs[1.0]
    assert not res.faults and res.planned >= 15
    assert res.planned_hit == res.planned, res.unhit_planned
    assert res.extra["crossings"] >= 3 and res.extra["crossings_unmeasured"] == 0
    assert res.extra["crossing_speed_err_max_mps"] <= 1e-6, res.extra["crossing_worst"]


def test_pass_speed_zero_runs_cross_nothing(kinematic_runs):
    res = kinematic_runs[0.0]
    assert res.extra["crossings"] == 0 and res.planned_hit == res.planned and not res.faults


def test_the_csp_start_check_meets_a_moving_axis_over_the_reads_round_trip():
    """A re-send meets a moving axis (a crossing head is always moving): the axis answers at some instant of the
    position read, and is compared with the profile over that interval, not at the instant before the read."""
    import time

    from bonnbot_opt.hardware.dryve.follow import csp_samples

    class SlowAxis:  # answers where it is halfway through a 20 ms read, moving at 2 m/s along the profile
        def __init__(self, t0: float, offset: float = 0.0) -> None:
            self.t0, self.offset = t0, offset

        def _check_target(self, p: float, name: str) -> None:
            pass

        def position(self) -> float:
            time.sleep(0.01)
            p = 2.0 * (time.monotonic() - self.t0) + self.offset
            time.sleep(0.01)
            return p

    t = np.linspace(0.0, 2.0, 401)
    t0 = time.monotonic()
    csp_samples(SlowAxis(t0), t, 2.0 * t, t0, 0.01, 0.005)  # 1 cm ahead of the profile at the read's start: fine
    with pytest.raises(InvalidInputError, match="starts at"):
        csp_samples(SlowAxis(t0, offset=0.03), t, 2.0 * t, t0, 0.01, 0.005)


def test_a_csp_stream_is_not_re_sent_when_only_its_history_or_its_final_rest_changed():
    """Re-sending cancels the stream under way and meets the axis mid-move: only a change of the motion re-sends."""
    from bonnbot_opt.control.head_state import HeadState

    h = HeadState(0, 0, 0.0)
    h.committed_t = np.array([0.0, 0.1, 0.2, 0.3, 0.4])
    h.committed_p = np.array([0.2, 0.2, 0.3, 0.4, 0.4])
    key, _ = h.follow_request(0.05, "csp")
    h.sent_key = key
    h.committed_t, h.committed_p = h.committed_t[1:], h.committed_p[1:]  # history trimmed
    assert h.follow_request(0.15, "csp") is None
    h.committed_t = np.append(h.committed_t, 0.6)  # the rest at the end extended
    h.committed_p = np.append(h.committed_p, 0.4)
    assert h.follow_request(0.15, "csp") is None
    h.committed_t = np.append(h.committed_t, 0.8)  # a new move
    h.committed_p = np.append(h.committed_p, 0.7)
    assert h.follow_request(0.15, "csp") is not None


def test_a_re_send_waits_while_a_committed_crossing_is_due():
    """A re-send restarts the stream (the drive holds its last target meanwhile): not while a committed crossing's
    window is about to open and the stream under way covers it; sent a cycle later, or at once when it runs out."""
    from bonnbot_opt.control.head_state import Commitment, HeadState

    h = HeadState(0, 0, 0.0)
    h.committed_t = np.array([0.0, 0.1, 0.2, 0.5])
    h.committed_p = np.array([0.2, 0.25, 0.3, 0.4])
    key, _ = h.follow_request(0.0, "csp")
    h.sent_key = key  # the motion sent ends at 0.5 s
    h.committed.append(Commitment(1, 0.3, 0.1, 0.21, 0.221, 0.21, 0.21, None, True))  # a crossing at 0.21 s
    h.committed_t = np.append(h.committed_t, 0.8)
    h.committed_p = np.append(h.committed_p, 0.7)
    assert h.follow_request(0.19, "csp") is None  # its window opens in 20 ms
    assert h.follow_request(0.23, "csp") is not None  # it is over
    assert h.follow_request(0.10, "csp") is not None  # not yet due
    h.sent_key = (0.25, 0.4)  # the stream under way ends soon: sent at once
    assert h.follow_request(0.19, "csp") is not None


# --------------------------------------------------------------------------- joint planning with crossing (issue 22)
def test_a_joint_crossing_cycle_plans_with_the_warm_started_fast_solver():
    """No solver configured, joint, pass_speed > 0: ``lagrange`` from the last cycle's routes, translated from map
    ids to this cycle's weed names (a weed no longer pending drops out); otherwise the configured solver as is."""
    from bonnbot_opt.solvers.lagrange import _parse_warm

    cfg = SimpleNamespace(solver=None, assign="joint", pass_speed=1.0)
    last = SimpleNamespace(routes=[SimpleNamespace(head="a", weeds=(0, 2)), SimpleNamespace(head="b", weeds=(1,))])
    kw = cycle_solver(cfg, last, ["w0", "w1", "w2"], ["w2", "w9", "w1"])  # w0 was committed since
    assert kw["solver"] == CYCLE_CROSSING_SOLVER == "lagrange"
    assert _parse_warm(kw["solver_options"]["warm_start"]) == {"a": [0], "b": [2]}
    assert _parse_warm(cycle_solver(cfg, None, [], ["w1"])["solver_options"]["warm_start"]) == {}
    for other in ({"solver": "milp-highs"}, {"assign": "static"}, {"pass_speed": 0.0}):
        c = SimpleNamespace(**{**vars(cfg), **other})
        assert cycle_solver(c, last, ["w0", "w1", "w2"], ["w2"]) == {"solver": c.solver}


def test_joint_assignment_at_one_metre_per_second_hits_every_planned_weed():
    """``--assign joint`` in csp mode at 1 m/s on kinematic axes (before: the MILP, every cycle overran, nothing
    planned): the weeds are planned, every planned weed is hit at its planned crossing speed."""
    res = run_field(length=3.0, density=10.0, seed=3, axis_mode="csp", pass_speed=1.0, assign="joint")
    assert not res.faults and res.planned >= 15
    assert res.planned_hit == res.planned, res.unhit_planned
    assert res.extra["crossings"] >= 3 and res.extra["crossing_speed_err_max_mps"] <= 1e-6
