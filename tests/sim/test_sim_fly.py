"""Fly-through in the simulator (DESIGN §15): pass_speed = 0 is today's run bit for bit; with pass_speed > 0 the
committed moves are exact crossing transfers, heads may be moving between frames, the moving nozzle is hit-tested at
both window ends, and the executed plan verifies."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from scipy.spatial import cKDTree
from sim_helpers import field_of, small_config

import bonnbot_opt
from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.model import AxisLimits, Head, Instance, Weed
from bonnbot_opt.phases import evaluate_phases
from bonnbot_opt.planning.planner import build_plan
from bonnbot_opt.sim.fields import Field
from bonnbot_opt.sim.fly_plan import fast_solver, moving_hits, sequential_plan
from bonnbot_opt.sim.metrics import TIMING_KEYS, executed_plan, hits, offline_bound, run_metrics
from bonnbot_opt.sim.motion import head_positions, make_transfer
from bonnbot_opt.sim.simulator import simulate


def _key(r) -> str:
    return hashlib.sha256(repr([(int(h), int(w), round(float(t), 9)) for h, w, t in r.sprays.tolist()]).encode()
                          ).hexdigest()[:16]


@pytest.mark.parametrize("over,n,digest,travel", [
    ({"model": "kinematic", "heads": 4, "density": 20.0, "seed": 3}, 68, "a4c191fe520ebc10", 6.664504791),
    ({"model": "kinematic", "heads": 2, "density": 30.0, "seed": 5, "assign": "dynamic"}, 52, "fa9999a9bd4cd907",
     3.604885728)])
def test_pass_speed_zero_is_todays_run(over, n, digest, travel):
    """Recorded on main (93ff6e2) before fly-through reached the simulator: the sprays (head, weed, time) and the
    travel of two runs. pass_speed = 0 (the default, and set explicitly with other levels) reproduces them, and its
    metrics and moves equal the default run's exactly."""
    base = simulate(small_config(**over))
    zero = simulate(small_config(**over, pass_speed=0.0, pass_levels=5))
    assert (len(base.sprays), _key(base), round(float(base.travel_per_head().sum()), 9)) == (n, digest, travel)
    assert np.array_equal(base.sprays, zero.sprays) and base.moves == zero.moves
    assert not zero.spray_speeds.any()
    strip = lambda m: {k: v for k, v in m.items() if k not in TIMING_KEYS}  # noqa: E731
    assert strip(run_metrics(base)) == strip(run_metrics(zero))


@pytest.fixture(scope="module")
def fly_runs():
    out = {}
    for assign, heads in (("joint", 4), ("distance", 4), ("joint", 1)):
        cfg = small_config(model="kinematic", heads=heads, density=20.0, seed=4, pass_speed=1.0, assign=assign)
        fld = field_of(cfg)
        out[(assign, heads)] = (cfg, fld, simulate(cfg, fld))
    return out


def test_executed_fly_plans_verify_and_cross_weeds(fly_runs):
    """The executed sprays, with their crossing speeds, pass the independent verifier against the whole lane; some
    weeds are crossed moving; fly-through sprays more than rest-to-rest on the same lane."""
    for key, (cfg, fld, r) in fly_runs.items():
        inst, plan = executed_plan(r)
        assert inst.pass_speed == 1.0
        rep = bonnbot_opt.verify(inst, plan)
        assert rep.ok, (key, rep.errors[:3])
        assert (r.spray_speeds != 0).sum() > 5, key
        rest = simulate(cfg.replace(platform={"pass_speed": 0.0}), fld)
        assert len(r.sprays) > len(rest.sprays), key


def test_moves_are_exact_crossing_transfers_within_the_limits(fly_runs):
    """Sampled profiles: every move ends at its crossing state (y − v·s/2, v) at its window's opening, the window is
    crossed at v, the head's state between moves can be moving (no gap then), and position, speed and acceleration
    stay inside the stroke, v_max and a_max."""
    for key, (cfg, _, r) in fly_runs.items():
        axis, s = cfg.platform.axis()
        chained = False
        for h in r.heads0:
            moves = r.moves_of(int(h.id))
            for a, b in zip(moves, moves[1:], strict=False):
                gap = b.t_start - (a.t_target + (s if a.weed >= 0 else 0.0))
                assert gap >= -1e-9, key
                if a.v_to != 0:  # a moving head continues at once from where its window closed
                    assert abs(gap) <= 1e-9 and b.v_from == a.v_to, key
                    assert b.y_from == pytest.approx(a.y_to + a.v_to * s, abs=1e-12), key
                    chained = True  # a transfer from a moving state: the planner planned from it
            phases = [ph for m in moves for ph in m.profile(axis.v_max, axis.a_max)]
            if not phases:
                continue
            t = np.linspace(0.0, moves[-1].t_end + s + 0.05, 40001)
            y, v, acc = evaluate_phases(phases, h.y, t)
            assert y.min() >= axis.stroke_lo - 1e-9 and y.max() <= axis.stroke_hi + 1e-9, key
            assert np.abs(v).max() <= axis.v_max * (1 + 1e-9) and np.abs(acc).max() <= axis.a_max * (1 + 1e-9), key
            assert np.abs(np.diff(y)).max() <= axis.v_max * (t[1] - t[0]) * (1 + 1e-6), key  # continuous
            for m in moves:
                if m.weed < 0:
                    continue
                p, vel, _ = evaluate_phases(phases, h.y, np.array([m.t_target, m.t_target + s / 2]))
                assert p[0] == pytest.approx(m.y_to, abs=1e-9) and vel[1] == pytest.approx(m.v_to, abs=1e-9), key
                assert head_positions(moves, h.y, np.array([m.t_target]), axis.v_max, axis.a_max)[0] == \
                    pytest.approx(m.y_to, abs=1e-9)
        if key == ("joint", 4):
            assert chained


def test_the_online_hit_test_uses_the_moving_nozzle():
    """The simulator's hits equal the metrics' moving-nozzle hit test over the run's spray points and speeds (two
    implementations), and differ from the still-nozzle test (a 3 cm disc crossed at up to 2 m/s smears ±11 mm;
    dense weeds, so neighbours sit at the disc's edge)."""
    cfg = small_config(model="kinematic", heads=4, density=80.0, seed=4, pass_speed=2.0, pass_levels=2,
                       footprint=0.03, cover_margin=0.001)
    fld = field_of(cfg)
    r = simulate(cfg, fld)
    centres = r.detections.xy[r.sprays[:, 1].astype(int)]
    radius, s = cfg.platform.footprint / 2, cfg.platform.axis()[1]
    assert np.array_equal(r.weed_hit, hits(fld, centres, radius, r.spray_speeds, s)[0])
    assert r.weed_hit.sum() < hits(fld, centres, radius)[0].sum()


def test_transfer_profile_has_the_exact_duration_of_a_blocked_case():
    """Issue 22's example: 1 m/s to 1 m/s over 1 cm at 10 m/s²: 0.01 s works, 0.39 s works by braking, backing up
    and accelerating again; both profiles end at the state exactly when asked."""
    for T in (0.01, 0.39, 1.0):
        m = make_transfer(0, 0, 2.0, 0.5, 1.0, 0.51, 1.0, 2.0 + T, 0.0, 5.0, 10.0)
        p, v, _ = evaluate_phases(list(m.phases), 0.5, np.array([2.0 + T - 1e-12]))
        assert p[0] == pytest.approx(0.51, abs=1e-9) and v[0] == pytest.approx(1.0, abs=1e-8)
        assert sum(ph.dt for ph in m.phases) == pytest.approx(T, abs=1e-12)


def test_a_moving_nozzle_hits_what_stays_in_its_footprint_through_the_window():
    """A spray crossing (0, 0) at 4 m/s for 11 ms (window ends 2.2 cm either side) with a 5 cm footprint: a weed at
    the centre is hit, one 1.5 cm sideways (2.5 + 0.7 cm from the far end... outside it) is not, although the disc
    at the centre covers it."""
    fld = Field(1.0, -1.0, 1.0, np.array([[0.0, 0.0], [0.0, 0.015], [0.01, 0.0]]), np.zeros((0, 2)), np.zeros(0),
                "map")
    still = hits(fld, np.array([[0.0, 0.0]]), 0.025)[0]
    moving = hits(fld, np.array([[0.0, 0.0]]), 0.025, np.array([4.0]), 0.011)[0]
    assert still.tolist() == [True, True, True] and moving.tolist() == [True, False, True]
    # the simulator's own test (sim/fly_plan.py): the weed 1.5 cm aside is 0.7 cm from one end, 3.7 cm from the other
    tree = cKDTree(fld.weeds)
    assert moving_hits(tree, np.array([0.0, 0.0]), 4.0, 0.011, 0.025) == [0, 2]
    assert moving_hits(tree, np.array([0.0, 0.0]), -4.0, 0.011, 0.025) == [0, 2]
    assert moving_hits(tree, np.array([0.0, 0.0]), 0.0, 0.011, 0.025) == [0, 1, 2]


def test_moving_heads_plan_and_verify_from_their_state():
    """A planning instance whose head moves (an online committed state): the first move is an exact transfer, the
    planner and the verifier agree, and a moving head is refused without pass_speed or past its braking room."""
    axis = AxisLimits(0.0, 1.3, 5.0, 10.0)
    weeds = (Weed(0, 0.02, 0.6455), Weed(1, 0.3, 0.9))  # weed 0: coasting at 1 m/s opens its window there
    inst = Instance(0.5, axis, 0.011, (Head(0, 0.6, 0.0, 0.0, 1.0),), weeds, pass_speed=1.0)
    p = bonnbot_opt.plan(inst)
    assert p.sprayed == 2 and bonnbot_opt.verify(inst, p).ok
    assert p.routes[0].speeds[0] == 1.0
    # at rest the weed is out of reach in 40 ms (4.5 cm at 10 m/s² takes 135 ms to a stop, 98 ms to 0.5 m/s)
    rest = Instance(0.5, axis, 0.011, (Head(0, 0.6, 0.0, 0.0),), weeds, pass_speed=1.0)
    assert bonnbot_opt.plan(rest).unreachable == (0,)
    with pytest.raises(InvalidInputError, match=r"heads\[0\]\.v"):
        Instance(0.5, axis, 0.011, (Head(0, 0.6, 0.0, 0.0, 1.0),), weeds)
    with pytest.raises(InvalidInputError, match=r"heads\[0\]\.v"):
        Instance(0.5, axis, 0.011, (Head(0, 1.27, 0.0, 0.0, 1.0),), weeds, pass_speed=1.0)
    assert Instance.from_dict(inst.to_dict()) == inst and "v" not in rest.to_dict()["heads"][0]
    # without crossing the moving head rests where it stops braking (5 cm on, 0.1 s later), and a rest-to-rest plan
    # from there is one the moving head can fly (lagrange's floor plans so)
    braked = inst.with_pass_speed(0.0)
    assert braked.heads[0] == Head(0, pytest.approx(0.65), 0.0, pytest.approx(0.1), 0.0)
    p0 = bonnbot_opt.plan(braked)
    paths = {0: [inst.weed_index[w] for w in p0.routes[0].weeds]}
    assert p0.sprayed >= 1 and bonnbot_opt.verify(inst, build_plan(inst, paths, assign="joint", solver="x",
                                                                   speeds={0: [0.0] * len(paths[0])})).ok


def test_offline_reference_and_bound_names():
    """With pass_speed > 0 the offline plan is lagrange's (else the heads-in-order DP; feasible, not proven): a
    reference."""
    cfg = small_config(model="kinematic", heads=4, density=20.0, seed=4, pass_speed=1.0)
    b = offline_bound(cfg, field_of(cfg))
    assert b.name == "reference" and b.plan.solver == (fast_solver() or "dag-dp-sequential")
    if fast_solver():  # lagrange's certificate: a proven upper bound on the count
        assert b.to_dict()["reference_count_bound"] >= b.plan.sprayed
    m = run_metrics(simulate(cfg), b)
    assert "reference_gap_pct" in m and "bound_loss_pct" not in m


def test_sequential_plan_is_feasible_and_never_below_rest_to_rest_per_head():
    cfg = small_config(model="kinematic", heads=3, density=30.0, seed=9, pass_speed=2.0, pass_levels=4)
    from bonnbot_opt.sim.metrics import full_instance
    inst = full_instance(cfg, field_of(cfg))
    p = sequential_plan(inst)
    assert bonnbot_opt.verify(inst, p).ok and p.status == "feasible"
    assert p.sprayed >= sequential_plan(inst.with_pass_speed(0.0)).sprayed


@pytest.mark.parametrize("over,match", [
    ({"pass_speed": -1.0}, "platform.pass_speed"), ({"pass_levels": 0}, "platform.pass_levels"),
    ({"pass_speed": 5.0, "model": "kinematic"}, "platform.pass_speed: pass_speed·spray_time/2 must be < footprint/2")])
def test_bad_fly_settings_are_refused_in_one_line(over, match):
    with pytest.raises(InvalidInputError, match=match) as e:
        small_config(**over)
    assert "\n" not in str(e.value)


def test_simulate_cli_takes_pass_speed(capsys):
    """``simulate --pass-speed V --pass-levels M``: the offline figures are the reference's; a speed that smears the
    nozzle past its own disc exits 2 with one line."""
    import json

    from bonnbot_opt.cli import main

    assert main(["simulate", "--model", "kinematic", "--length", "2", "--pass-speed", "1", "--pass-levels", "4",
                 "--format", "json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert "reference_loss_pct" in json.dumps(out) and "bound_loss_pct" not in json.dumps(out)
    assert main(["simulate", "--model", "kinematic", "--length", "2", "--pass-speed", "5", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "platform.pass_speed" in err[0]


def test_online_warm_start_plans_from_the_previous_routes_and_verifies(monkeypatch):
    """``warm_start=True``: after the first solve every frame's joint plan starts from the routes still planned and
    the last plan's multipliers (the fast solver's warm start); the executed plan verifies against the whole lane
    and sprays within 10 % of the cold online run (measured: issue 22's speed figures in docs/results.md)."""
    import bonnbot_opt.sim.simulator as sim_mod

    cfg = small_config(model="kinematic", heads=4, density=20.0, seed=4, pass_speed=1.0, assign="joint")
    fld = field_of(cfg)
    warms, mus = [], []
    orig = sim_mod.crossing_joint_plan

    def spy(inst, warm=None, mu=None):
        warms.append(warm)
        mus.append(mu)
        return orig(inst, warm, mu)

    monkeypatch.setattr(sim_mod, "crossing_joint_plan", spy)
    r = simulate(cfg, fld, warm_start=True)
    assert len(warms) > 3 and all(w is not None for w in warms)
    assert sum(len(ws) for w in warms for ws in w.values()) > 0  # routes were carried over
    assert mus[0] == {} and all(m is not None for m in mus) and any(mus[1:])  # and multipliers
    inst, plan = executed_plan(r)
    rep = bonnbot_opt.verify(inst, plan)
    assert rep.ok, rep.errors[:3]
    warms.clear()
    cold = simulate(cfg, fld)
    assert all(w is None for w in warms)
    assert len(r.sprays) >= 0.9 * len(cold.sprays)
