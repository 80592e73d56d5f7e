"""Fly-through (DESIGN §15): heads cross weeds at a planned lateral speed.

What these tests prove: the transfer test and its least duration agree with Ruckig (both implementations); the
exact solvers agree with brute force and with each other on random fly-through instances and every plan verifies;
``pass_speed = 0`` leaves plans as they were; the verifier catches each kind of broken crossing; solvers that
cannot plan crossing speeds refuse them in one line; bad fly-through input is refused naming the field.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import bonnbot_opt
from bonnbot_opt import kinematics
from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.formulations.crossing_graph import never_pairs, sure_pairs
from bonnbot_opt.formulations.route_graph import RoutingGraph
from bonnbot_opt.model import AxisLimits, Head, Instance, Plan, Weed, load_plan
from bonnbot_opt.planning import verify as verify_mod
from bonnbot_opt.planning.instances import random_instance
from bonnbot_opt.planning.verify import verify
from bonnbot_opt.testing import instances, same_objective

KIN = AxisLimits(0.0, 1.3, 5.0, 10.0)
TIMING = ("solve_time_s", "build_s", "setup_s", "solve_s", "stats")


def _ruckig_duration(otg, inp, traj, d: float, v0: float, v1: float, vm: float, am: float,
                     min_duration: float | None) -> float:
    inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [v0], [0.0]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [d], [v1], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [vm], [am], [math.inf]
    inp.minimum_duration = min_duration
    res = otg.calculate(inp, traj)
    assert res.name in ("Working", "Finished"), res
    return float(traj.duration)


def _transfer_cases(n: int, seed: int) -> tuple[np.ndarray, ...]:
    """State pairs: half of them with both velocities of one sign and a short distance (blocked intervals)."""
    rng = np.random.default_rng(seed)
    vm = rng.choice([5.0, 2.0, 1.0], n)
    am = rng.choice([10.0, 4.0, 50.0], n)
    v0 = rng.uniform(-1, 1, n) * vm * rng.choice([0.0, 0.2, 0.5, 1.0], n)
    v1 = rng.uniform(-1, 1, n) * vm * rng.choice([0.0, 0.2, 0.5, 1.0], n)
    d = rng.uniform(-1.3, 1.3, n) * rng.choice([0.01, 0.1, 1.0], n)
    same = rng.random(n) < 0.5  # one sign, a short distance the same way: typically blocked
    sign = np.where(rng.random(n) < 0.5, 1.0, -1.0)
    v0 = np.where(same, sign * rng.uniform(0.1, 1.0, n) * vm * 0.5, v0)
    v1 = np.where(same, sign * rng.uniform(0.1, 1.0, n) * vm * 0.5, v1)
    d = np.where(same, sign * rng.uniform(0.0, 1.0, n) * (v0 * v0 + v1 * v1) / (2 * am), d)
    return d, v0, v1, vm, am


def test_transfers_agree_with_ruckig() -> None:
    """10 000 state pairs (about half with a blocked interval) and four durations each: below the least duration,
    between it and the blocked interval, inside it, after it. Both the vectorised test (kinematics) and the plain one
    (verify) say "a transfer of exactly this duration exists" exactly when Ruckig (second order, minimum_duration)
    returns that duration; their least durations and the blocked interval's end equal Ruckig's to 1e-9 s."""
    from ruckig import InputParameter, Ruckig, Trajectory

    otg, inp, traj = Ruckig(1), InputParameter(1), Trajectory(1)
    n = 10_000
    d, v0, v1, vm, am = _transfer_cases(n, seed=22)
    t_min = np.empty(n)
    b_lo, b_hi = np.empty(n), np.empty(n)
    for a_max in np.unique(am):  # vectorised, one call per (v_max, a_max)
        for v_max in np.unique(vm):
            sel = (am == a_max) & (vm == v_max)
            t_min[sel], b_lo[sel], b_hi[sel] = kinematics.transfer_times(d[sel], v0[sel], v1[sel], v_max, a_max)
    rng = np.random.default_rng(7)
    cases: list[tuple[int, float]] = []
    blocked = 0
    worst = 0.0
    for i in range(n):
        args = (float(d[i]), float(v0[i]), float(v1[i]), float(vm[i]), float(am[i]))
        rk = _ruckig_duration(otg, inp, traj, *args, None)
        tm_plain = verify_mod._fly_t_min(*args)
        assert abs(t_min[i] - rk) <= 1e-9 and abs(tm_plain - rk) <= 1e-9, (args, t_min[i], tm_plain, rk)
        worst = max(worst, abs(t_min[i] - rk), abs(tm_plain - rk))
        tm, lo, hi = float(t_min[i]), float(b_lo[i]), float(b_hi[i])
        durations = [tm * rng.uniform(0.3, 0.999) - 1e-7, tm + rng.uniform(1e-7, 0.3)]
        if not math.isnan(lo):
            blocked += 1
            assert lo >= tm - 1e-12
            if lo - tm > 2e-7:
                durations.append(rng.uniform(tm + 1e-7, lo - 1e-7))
            durations += [rng.uniform(lo + 1e-8, hi - 1e-8), hi + rng.uniform(1e-7, 0.2)]
            # inside the blocked interval Ruckig's least duration at or above it is the interval's end
            assert abs(_ruckig_duration(otg, inp, traj, *args, (lo + hi) / 2) - hi) <= 1e-9
        cases += [(i, T) for T in durations if T >= 0]
    idx = np.array([c[0] for c in cases])
    T = np.array([c[1] for c in cases])
    fast = np.zeros(len(cases), dtype=bool)
    for a_max in np.unique(am):
        for v_max in np.unique(vm):
            sel = (am[idx] == a_max) & (vm[idx] == v_max)
            fast[sel] = kinematics.transfer_feasible(d[idx][sel], T[sel], v0[idx][sel], v1[idx][sel], v_max, a_max)
    inside = 0
    for c, (i, t) in enumerate(cases):
        args = (float(d[i]), float(v0[i]), float(v1[i]), float(vm[i]), float(am[i]))
        exact = abs(_ruckig_duration(otg, inp, traj, *args, t) - t) <= 1e-9
        plain = verify_mod._fly_exact(args[0], t, *args[1:])
        assert fast[c] == exact and plain == exact, (args, t, fast[c], plain, exact, t_min[i], b_lo[i], b_hi[i])
        inside += bool(b_lo[i] < t < b_hi[i])
    assert len(cases) >= 20_000 and blocked >= 2_000 and inside >= 2_000, (len(cases), blocked, inside)
    assert worst <= 1e-9  # measured: 2.0e-14 s (2 660 pairs blocked, 27 980 durations, 3 748 inside a blocked one)


def test_issue_example_blocked_interval() -> None:
    """Start and end at 1 m/s, 1 cm apart, a_max 10 m/s²: 0.01 s works, 0.02–0.38 s do not, 0.39 s does."""
    feasible = [bool(kinematics.transfer_feasible(0.01, t, 1.0, 1.0, 5.0, 10.0)) for t in (0.01, 0.02, 0.2, 0.38, 0.39)]
    assert feasible == [True, False, False, False, True]
    assert [verify_mod._fly_exact(0.01, t, 1.0, 1.0, 5.0, 10.0) for t in (0.01, 0.02, 0.2, 0.38, 0.39)] == feasible
    tm, lo, hi = (float(a) for a in kinematics.transfer_times(0.01, 1.0, 1.0, 5.0, 10.0))
    assert tm == pytest.approx(0.0097618, abs=1e-6) and hi == pytest.approx(0.3897367, abs=1e-6)


def test_far_pairs_are_feasible_at_every_level_pair() -> None:
    """The far-pair claim of DESIGN §15 that dag-dp's envelope and the crossing graph rely on: between any two
    admissible crossings whose windows open at least ``crossing_gap`` apart, a transfer of exactly that time exists
    (20 000 random pairs on a 2 m stroke, the extremes of the stroke and of the speeds included), in kinematics and
    in verify."""
    rng = np.random.default_rng(3)
    checked = 0
    for a_max, ps, s in ((4.0, 2.0, 0.05), (10.0, 1.0, 0.011), (50.0, 2.0, 0.0), (4.0, 0.5, 0.011)):
        axis = AxisLimits(0.0, 2.0, 5.0 if ps < 2 else 2.0, a_max)
        inst = Instance(0.5, axis, s, (Head(0, 1.0),), (), pass_speed=ps, pass_levels=2)
        gap = kinematics.crossing_gap(inst) + 1e-6
        v = rng.choice(inst.crossing_speeds, (2, 5000))
        room = np.abs(v) * s / 2 + v * v / (2 * a_max)
        y = rng.uniform(room, 2.0 - room)
        ends = rng.random((2, 5000)) < 0.3  # at the admissible extreme
        y = np.where(ends, np.where(rng.random((2, 5000)) < 0.5, room, 2.0 - room), y)
        dt = gap + np.where(rng.random(5000) < 0.5, 0.0, rng.uniform(0, 1, 5000))
        ok = kinematics.crossing_transfer_feasible(y[0], v[0], y[1], v[1], dt, axis, s)
        assert ok.all(), np.nonzero(~ok)[0][:5]
        for i in range(0, 5000, 10):
            assert verify_mod._next_ok(inst, float(y[0, i]), float(v[0, i]), float(y[1, i]), float(v[1, i]),
                                       float(dt[i]))
        checked += 5000
    assert checked == 20_000


def _assert_built_arcs_are_the_tested_level_pairs(seed: int, rule: Callable[..., np.ndarray]) -> None:
    """A 300-weed lane (λ = 40, 1 m/s): ``rule`` decides between 10 % and 90 % of its near pairs, and the crossing
    graph built with it has exactly the arcs of every admissible near level pair the exact-duration test passes."""
    inst = random_instance(300, 4, 40.0, "kinematic", seed=seed).with_pass_speed(1.0)
    g = RoutingGraph.build(inst)
    cg = g.crossing
    assert cg is not None
    k = np.arange(g.n)
    cnt = k - cg.far
    heads = np.repeat(k, cnt)
    tails = np.repeat(cg.far, cnt) + (np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt))
    assert 0.1 < rule(g.y[heads] - g.y[tails], g.t0[heads] - g.t0[tails], inst).mean() < 0.9
    L = cg.n_levels
    tested = {(j, lj, kk, lk) for j, kk in zip(tails.tolist(), heads.tolist(), strict=True)
              for lj in range(L) for lk in range(L)
              if cg.admissible[j, lj] and cg.admissible[kk, lk]
              and kinematics.crossing_transfer_feasible(g.y[j], cg.speeds[lj], g.y[kk], cg.speeds[lk],
                                                        g.t0[kk] - g.t0[j], inst.axis, inst.spray_time)}
    built = set(zip(cg.near_tail.tolist(), cg.near_tail_level.tolist(), cg.near_head.tolist(),
                    cg.near_head_level.tolist(), strict=True))
    assert built == tested


def test_sure_pairs_are_feasible_at_every_level_pair() -> None:
    """The lateral rule of the crossing graph (``sure_pairs``: a near pair is feasible at every admissible level
    pair once its windows open ``2V/a + τ(|dy| + V·s + V²/a) + s`` apart, so it is not tested level by level):
    20 000 random pairs at and just beyond the rule's threshold, in kinematics and in verify; and a graph built
    with the rule has exactly the arcs of every near level pair tested."""
    rng = np.random.default_rng(5)
    checked = 0
    for a_max, ps, s in ((4.0, 2.0, 0.05), (10.0, 1.0, 0.011), (50.0, 2.0, 0.0), (4.0, 0.5, 0.011)):
        axis = AxisLimits(0.0, 2.0, 5.0 if ps < 2 else 2.0, a_max)
        inst = Instance(0.5, axis, s, (Head(0, 1.0),), (), pass_speed=ps, pass_levels=2)
        v = rng.choice(inst.crossing_speeds, (2, 5000))
        room = np.abs(v) * s / 2 + v * v / (2 * a_max)
        y = rng.uniform(room, 2.0 - room)
        ends = rng.random((2, 5000)) < 0.3  # at the admissible extreme
        y = np.where(ends, np.where(rng.random((2, 5000)) < 0.5, room, 2.0 - room), y)
        dy = y[1] - y[0]
        need = s + 2 * ps / a_max + kinematics.move_time(np.abs(dy) + ps * s + ps * ps / a_max, axis.v_max, a_max)
        dt = need + 1.5e-6 + np.where(rng.random(5000) < 0.7, 0.0, rng.uniform(0, 0.1, 5000))
        assert sure_pairs(dy, dt, inst).all()
        ok = kinematics.crossing_transfer_feasible(y[0], v[0], y[1], v[1], dt, axis, s)
        assert ok.all(), np.nonzero(~ok)[0][:5]
        for i in range(0, 5000, 10):
            assert verify_mod._next_ok(inst, float(y[0, i]), float(v[0, i]), float(y[1, i]), float(v[1, i]),
                                       float(dt[i]))
        checked += 5000
    assert checked == 20_000
    _assert_built_arcs_are_the_tested_level_pairs(7, sure_pairs)


def test_never_pairs_are_infeasible_at_every_level_pair() -> None:
    """The lateral rule that drops near pairs before the level test (``never_pairs``: ``|dy| - V·s`` beyond the
    farthest displacement between two crossings at ``pass_speed`` in ``dt - s``): 20 000 random pairs at and around
    the rule's threshold, each one called never infeasible (random levels) in kinematics and in verify, each one just
    beyond it called never, some inside it feasible; and a 300-weed graph built with it has exactly the arcs of every
    near level pair tested."""
    rng = np.random.default_rng(6)
    checked = 0
    for a_max, ps, s in ((4.0, 2.0, 0.05), (10.0, 1.0, 0.011), (50.0, 2.0, 0.0), (4.0, 0.5, 0.011)):
        axis = AxisLimits(0.0, 2.0, 5.0 if ps < 2 else 2.0, a_max)
        inst = Instance(0.5, axis, s, (Head(0, 1.0),), (), pass_speed=ps, pass_levels=2)
        v = rng.choice(inst.crossing_speeds, (2, 5000))
        dt = s + rng.uniform(0, 0.6, 5000) * np.where(rng.random(5000) < 0.1, 0.0, 1.0)
        t = dt - s + kinematics.FEAS_TOL
        reach = kinematics._peak_distance(t, np.full(5000, ps), np.full(5000, ps), axis.v_max, a_max)
        beyond = rng.random(5000) < 0.6  # just beyond the threshold; the others in a band around it
        dy = reach + ps * s + np.where(beyond, 2e-9, rng.uniform(-0.2, 0.2, 5000))
        dy *= np.where(rng.random(5000) < 0.5, -1.0, 1.0)
        y0 = rng.uniform(0, 2, 5000)
        y1 = y0 + dy
        never = never_pairs(dy, dt, inst)
        assert never[beyond].all() and not never.all()
        ok = kinematics.crossing_transfer_feasible(y0, v[0], y1, v[1], dt, axis, s)
        assert not (ok & never).any(), np.nonzero(ok & never)[0][:5]
        assert ok[~never].any()
        for i in np.flatnonzero(never)[::10].tolist():
            assert not verify_mod._next_ok(inst, float(y0[i]), float(v[0, i]), float(y1[i]), float(v[1, i]),
                                           float(dt[i]))
        checked += int(never.sum())
    assert checked > 12_000
    _assert_built_arcs_are_the_tested_level_pairs(8, never_pairs)


def _reach_example(**kw: object) -> Instance:
    """A weed 0.5 m from the head passing after 0.4 s: at rest it needs 2·sqrt(0.05) = 0.447 s; crossing it at
    1 m/s needs 0.367 s, at 0.5 m/s 0.402 s."""
    return Instance(0.5, KIN, 0.011, (Head("h", 0.0),), (Weed("w", 0.2, 0.5),), **kw)  # type: ignore[arg-type]


def test_crossing_reaches_a_weed_rest_to_rest_cannot() -> None:
    rest = bonnbot_opt.plan(_reach_example())
    assert rest.sprayed == 0 and rest.unreachable == ("w",)
    for solver in ("dag-dp", "brute", "milp-highs", "milp-ortools"):
        fly = bonnbot_opt.plan(_reach_example(pass_speed=1.0), solver=solver)
        assert fly.sprayed == 1 and fly.unreachable == () and fly.routes[0].speeds == (1.0,), solver
        assert verify(_reach_example(pass_speed=1.0), fly).ok
    # one level only (0, ±1 m/s) reaches it too; 0.5 m/s as the top speed does not
    assert bonnbot_opt.plan(_reach_example(pass_speed=1.0, pass_levels=1)).sprayed == 1
    assert bonnbot_opt.plan(_reach_example(pass_speed=0.5)).sprayed == 0
    d = json.loads(bonnbot_opt.plan(_reach_example(pass_speed=1.0)).to_json())
    assert d["routes"][0]["speeds"] == [1.0]
    assert load_plan(d).routes[0].speeds == (1.0,)


def test_a_route_that_changes_speed_between_weeds() -> None:
    """After crossing "w" at 1 m/s (the only way to reach it), "v" 9.5 cm further and 0.2 s later is reached by
    braking to a stop (or to 0.5 m/s), not at 1 m/s (0.189 s lies in that transfer's blocked interval): every exact
    solver sprays both, with speeds (1, 0)."""
    inst = Instance(0.5, KIN, 0.011, (Head("h", 0.0),), (Weed("w", 0.2, 0.5), Weed("v", 0.3, 0.6)), pass_speed=1.0)
    assert not bool(kinematics.crossing_transfer_feasible(0.5, 1.0, 0.6, 1.0, 0.2, KIN, 0.011))
    for solver in ("dag-dp", "brute", "milp-highs", "milp-ortools"):
        plan = bonnbot_opt.plan(inst, solver=solver)
        assert plan.routes[0].weeds == ("w", "v") and plan.routes[0].speeds == (1.0, 0.0), solver
        assert verify(inst, plan).ok


@settings(max_examples=100, deadline=None)
@given(instances(min_weeds=3, max_weeds=8, max_heads=1, model="kinematic",
                 pass_speed=st.sampled_from([0.5, 1.0, 2.0])))
def test_dag_dp_agrees_with_brute_force(inst: Instance) -> None:
    """One head: the level DP (far predecessors through the envelope, near arcs per level pair) equals brute force."""
    a = bonnbot_opt.plan(inst, solver="dag-dp")
    b = bonnbot_opt.plan(inst, solver="brute")
    assert verify(inst, a).ok
    assert same_objective(a.objective, b.objective, inst)


def test_verifier_catches_broken_crossings() -> None:
    inst = _reach_example(pass_speed=1.0)
    good = bonnbot_opt.plan(inst)
    r = good.routes[0]

    def with_speed(v: float, unreachable: tuple = ()) -> Plan:
        return dataclasses.replace(good, routes=(dataclasses.replace(r, speeds=(v,)),), unreachable=unreachable)

    assert verify(inst, with_speed(1.0)).ok
    assert any("crossing speeds" in e for e in verify(inst, with_speed(0.7)).errors)  # not a level
    assert any("first move" in e for e in verify(inst, with_speed(0.5)).errors)  # too slow to get there
    assert any("first move" in e for e in verify(inst, with_speed(0.0)).errors)  # at rest: unreachable
    rest = Instance(0.5, KIN, 0.011, (Head("h", 0.0),), (Weed("w", 0.2, 0.5),))
    assert any("crossing speeds" in e for e in verify(rest, with_speed(1.0)).errors)  # pass_speed 0: stops only
    # a weed 3 cm from the stroke's end: crossing it at 1 m/s brakes 5 cm past it, out of the stroke
    edge = Instance(0.5, KIN, 0.011, (Head("h", 1.0),), (Weed("w", 1.0, 1.27),), pass_speed=1.0)
    p = bonnbot_opt.plan(edge)
    assert p.routes[0].speeds == (0.0,)
    bad = dataclasses.replace(p, routes=(dataclasses.replace(p.routes[0], speeds=(1.0,)),))
    assert any("leaves the stroke" in e for e in verify(edge, bad).errors)
    assert any("leaves the stroke" in e for e in verify(edge, dataclasses.replace(
        p, routes=(dataclasses.replace(p.routes[0], speeds=(-1.0,)),))).errors)


def test_verifier_catches_a_transfer_in_a_blocked_interval() -> None:
    """Two weeds 1 cm + one window apart laterally, 0.2 s apart: crossing both at 1 m/s the transfer would have to
    last 0.2 - s s, inside its blocked interval; stopping at both works (the plan), and the verifier refuses the
    moving version."""
    s = 0.011
    inst = Instance(0.5, KIN, s, (Head("h", 0.5),), (Weed("a", 1.0, 0.5), Weed("b", 1.1, 0.5 + 0.01 + s)),
                    pass_speed=1.0, pass_levels=1)
    plan = bonnbot_opt.plan(inst)
    assert plan.sprayed == 2 and verify(inst, plan).ok
    moving = dataclasses.replace(plan, routes=(dataclasses.replace(plan.routes[0], speeds=(1.0, 1.0)),))
    errs = verify(inst, moving).errors
    assert any("no transfer of exactly" in e for e in errs), errs
    assert not bool(kinematics.crossing_transfer_feasible(0.5, 1.0, 0.5 + 0.01 + s, 1.0, 0.2, KIN, s))


@settings(max_examples=60, deadline=None)
@given(instances(max_weeds=7, max_heads=3, model="kinematic", pass_speed=st.sampled_from([0.5, 1.0, 2.0])))
def test_exact_solvers_agree_with_brute_force(inst: Instance) -> None:
    """Brute force, the MILPs (joint) and dag-dp (one head) reach the same optimum; every plan verifies, lists one
    speed per weed, reports the verifier's unreachable weeds, and is never worse than the rest-to-rest optimum.
    (The 1 000-instance run is ``make bench`` topic ``fly``.)"""
    solvers = ["brute", "milp-highs", "milp-ortools"] + (["dag-dp"] if len(inst.heads) == 1 else [])
    results = {}
    for solver in solvers:
        plan = bonnbot_opt.plan(inst, solver=solver)
        rep = verify(inst, plan)
        assert rep.ok, (solver, rep.errors)
        assert set(plan.unreachable) == set(rep.unreachable)
        assert all(len(r.speeds) == len(r.weeds) for r in plan.routes)
        results[solver] = plan.objective
    ref = results["brute"]
    for solver, obj in results.items():
        assert same_objective(obj, ref, inst), (solver, obj, ref)
    rest = bonnbot_opt.plan(inst.with_pass_speed(0.0), solver="brute")
    assert ref[0] >= rest.sprayed


@settings(max_examples=25, deadline=None)
@given(instances(max_weeds=9, max_heads=3, model="kinematic", pass_speed=st.sampled_from([0.5, 1.0, 2.0])),
       st.sampled_from(["distance", "static", "dynamic"]))
def test_dividing_strategies_route_each_head_exactly(inst: Instance, assign: str) -> None:
    """Per head, dag-dp on the expanded DAG equals brute force over the head's share, and the plan verifies."""
    a = bonnbot_opt.plan(inst, assign=assign, solver="dag-dp")
    b = bonnbot_opt.plan(inst, assign=assign, solver="brute")
    assert verify(inst, a).ok and verify(inst, b).ok
    assert same_objective(a.objective, b.objective, inst)


@settings(max_examples=30, deadline=None)
@given(instances(max_weeds=7, max_heads=3, model="paper", pass_speed=st.sampled_from([0.5, 1.0, 2.0])))
def test_paper_model_gains_nothing(inst: Instance) -> None:
    """a_max = null and s = 0: a crossing's window is a point and the velocity may jump, so every level pair has the
    stops' feasibility: the same optimum as rest-to-rest, exactly."""
    fly = bonnbot_opt.plan(inst, solver="brute")
    rest = bonnbot_opt.plan(inst.with_pass_speed(0.0), solver="brute")
    assert verify(inst, fly).ok
    assert fly.sprayed == rest.sprayed and fly.unreachable == rest.unreachable
    assert same_objective(fly.objective, rest.objective, inst)


def _strip(plan: Plan) -> dict:
    return {k: v for k, v in plan.to_dict().items() if k not in TIMING}


@settings(max_examples=40, deadline=None)
@given(instances(max_weeds=8, max_heads=3), st.sampled_from(["joint", "distance"]), st.integers(1, 5))
def test_pass_speed_zero_leaves_plans_unchanged(inst: Instance, assign: str, levels: int) -> None:
    """The default instance and one with ``pass_speed = 0`` explicitly (any ``pass_levels``) give the same plan, with
    no speeds in it; the instance's JSON carries no fly-through keys by default."""
    for solver in (None, "milp-highs", "brute") if assign == "joint" else (None,):
        a = bonnbot_opt.plan(inst, assign=assign, solver=solver)
        b = bonnbot_opt.plan(dataclasses.replace(inst, pass_speed=0.0, pass_levels=levels), assign=assign,
                             solver=solver)
        assert _strip(a) == _strip(b)
        assert "speeds" not in json.dumps(a.to_dict()) and all(r.speeds == () for r in a.routes)
    assert "pass_" not in inst.to_json()


def test_pass_speed_zero_on_the_hand_made_instances() -> None:
    """The known-answer instances (tests/core/test_known_answers.py) plan the same with pass_speed = 0 explicit."""
    from tests.core import test_known_answers as ka  # noqa: F401  (the same instances)

    cases = [ka.inst([("a", 0.5, 0.0), ("b", 0.65, 1.0)]),
             ka.inst([("a", 0.5, 0.0), ("b", 0.65, 1.0)], axis=ka.KINEMATIC, spray=0.011),
             ka.inst([(1, 1.0, 0.35), (2, 1.0, 0.1)], heads=((0, 0.2, 0.0, 0.0),)),
             ka.inst([("near", 0.2, 0.05), ("far1", 1.0, 1.3), ("far2", 2.0, 0.0)])]
    for inst in cases:
        for solver in ka.EXACT:
            a = bonnbot_opt.plan(inst, solver=solver)
            b = bonnbot_opt.plan(inst.with_pass_speed(0.0, 3), solver=solver)
            assert _strip(a) == _strip(b), solver


@pytest.mark.parametrize("solver", ["flow", "ssp", "subset-dp"])
def test_rest_to_rest_solvers_refuse_crossing_speeds(solver: str) -> None:
    with pytest.raises(InvalidInputError, match=r"^solver: .*rest-to-rest routes only; pass_speed > 0 needs one of"):
        bonnbot_opt.plan(_reach_example(pass_speed=1.0), solver=solver)


def test_canonical_refuses_crossing_speeds_and_hits_plans_them() -> None:
    inst = _reach_example(pass_speed=1.0, footprint=0.05)
    p = bonnbot_opt.plan(inst, objective="hits")  # issue 22 item 7: cover-aware fly-through (tests/core/test_cover_fly)
    assert bonnbot_opt.verify(inst, p).ok and all(s.speed is not None for r in p.routes for s in r.sprays)
    with pytest.raises(InvalidInputError, match=r"^canonical: "):
        bonnbot_opt.plan(inst, canonical=True)


def test_defaults_pick_crossing_solvers() -> None:
    one = bonnbot_opt.plan(_reach_example(pass_speed=1.0))
    assert one.solver == "dag-dp"
    two = bonnbot_opt.plan(_reach_example(pass_speed=1.0).with_heads((Head("h", 0.0), Head("g", 1.0, 0.1))))
    assert two.solver == "milp-highs" and two.sprayed == 1


def test_targets_sprays_carry_speed_and_cover_through_the_window() -> None:
    """With a footprint, a crossing spray carries its speed and covers only what stays within the radius through the
    window: a weed 2.4 cm beside the crossed one (radius 2.5 cm) is hit by a stop, not when the nozzle sweeps past
    (at 0.5 m/s its far window end is 2.675 cm away)."""
    weeds = (Weed("w", 0.2, 0.5), Weed("n", 0.2, 0.476))
    fly = Instance(0.5, KIN, 0.011, (Head("h", 0.0),), weeds, footprint=0.05, pass_speed=1.0)
    plan = bonnbot_opt.plan(fly)
    route = plan.routes[0]
    sp = route.sprays[0]
    assert route.speeds[0] > 0 and sp.speed == route.speeds[0] and sp.covers == route.weeds and plan.hits == 1
    assert verify(fly, plan).ok
    other = ({"w", "n"} - set(route.weeds)).pop()
    wrong = dataclasses.replace(plan, routes=(dataclasses.replace(route, sprays=(
        dataclasses.replace(sp, covers=(*sp.covers, other)),)),), hits=2)
    assert any(f"lists weed {other!r}" in e for e in verify(fly, wrong).errors)
    assert json.loads(plan.to_json())["routes"][0]["sprays"][0]["speed"] == route.speeds[0]
    stop = Instance(0.5, KIN, 0.011, (Head("h", 0.5),), weeds, footprint=0.05, pass_speed=1.0)
    sp0 = bonnbot_opt.plan(stop).routes[0].sprays[0]
    assert sp0.speed == 0.0 and set(sp0.covers) == {"w", "n"}


@pytest.mark.parametrize(("change", "message"), [
    ({"pass_speed": -1.0}, r"^pass_speed: must be >= 0 m/s, got -1.0$"),
    ({"pass_speed": "fast"}, r"^pass_speed: must be a finite number"),
    ({"pass_speed": math.inf}, r"^pass_speed: must be a finite number"),
    ({"pass_levels": 0}, r"^pass_levels: must be an integer >= 1, got 0$"),
    ({"pass_levels": 1.5}, r"^pass_levels: must be an integer, got 1.5$"),
    ({"pass_levels": True}, r"^pass_levels: must be an integer, got True$"),
    ({"pass_levels": 21}, r"^pass_levels: must be an integer <= 20"),
    ({"pass_speed": 5.0, "footprint": 0.05}, r"^pass_speed: pass_speed·spray_time/2 must be < footprint/2"),
])
def test_bad_fly_through_input_is_one_line(change: dict, message: str) -> None:
    d = _reach_example().to_dict()
    d.update(change)
    with pytest.raises(InvalidInputError, match=message):
        Instance.from_dict(d)
    if "footprint" not in change:  # the same rules in Python
        with pytest.raises(InvalidInputError, match=message.split(":")[0]):
            dataclasses.replace(_reach_example(), **change)


def test_fly_through_json_round_trip() -> None:
    inst = _reach_example(pass_speed=1.0, pass_levels=3)
    d = json.loads(inst.to_json())
    assert d["pass_speed"] == 1.0 and d["pass_levels"] == 3
    assert Instance.from_dict(d) == inst
    assert inst.with_weeds(inst.weeds).pass_speed == 1.0  # the with_* copies keep it
    plan_d = bonnbot_opt.plan(inst).to_dict()
    plan_d["routes"][0]["speeds"] = [1.0, 0.0]
    with pytest.raises(InvalidInputError, match=r"^routes\[0\]\.speeds: must have one speed per weed \(1\), got 2$"):
        load_plan(plan_d)


def test_cli_gen_instance_and_plan_with_pass_speed(tmp_path: Path) -> None:
    """``gen-instance --pass-speed`` writes the fields; ``plan`` gives speeds that ``verify`` accepts; a bad value
    exits 2 with one line naming the flag."""
    import subprocess
    import sys

    def cli(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "bonnbot_opt.cli", *args], capture_output=True, text=True,
                              timeout=300)

    path = tmp_path / "inst.json"
    r = cli("gen-instance", "--weeds", "12", "--heads", "2", "--model", "kinematic", "--pass-speed", "1",
            "-o", str(path))
    assert r.returncode == 0, r.stderr
    assert json.loads(path.read_text())["pass_speed"] == 1.0
    plan_path = tmp_path / "plan.json"
    r = cli("plan", str(path), "-o", str(plan_path))
    assert r.returncode == 0, r.stderr
    assert all(len(rt["speeds"]) == len(rt["weeds"]) for rt in json.loads(plan_path.read_text())["routes"])
    assert cli("verify", str(path), str(plan_path)).returncode == 0
    r = cli("gen-instance", "--pass-speed", "-1")
    assert r.returncode == 2 and r.stderr.strip().splitlines()[-1].endswith("--pass-speed: must be >= 0 m/s, got -1.0")
