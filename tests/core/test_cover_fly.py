"""Cover-aware fly-through (issue 22 item 7, DESIGN §13/§15): spray points crossed at a speed.

The level-expanded candidate set has its covering property against a 1 mm grid search (lens covers, with and without
crop exclusions); the exact coverage solvers (``cover-milp``, ``cover-dp``) agree with each other and with a brute
force written here (explicit routes, the verifier's own plain-Python transfer tests) on random tiny instances; every
plan verifies; ``pass_speed = 0`` hits plans are unchanged; the verifier catches a wrong speed or a disc-only cover."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import bonnbot_opt
from bonnbot_opt.formulations.cover import CoverProblem, candidate_points, covered_moving
from bonnbot_opt.formulations.crop_safety import CLEAR_TOL_M
from bonnbot_opt.model import Crop, Head, Instance, Plan, Weed
from bonnbot_opt.planning import verify as vf
from bonnbot_opt.planning.instances import axis_for, default_heads

FOOTPRINT = 0.0625  # m
R = FOOTPRINT / 2


def _lens_sets(xy: np.ndarray, grid: np.ndarray, half: float, crops: np.ndarray, excl: float) -> set[frozenset[int]]:
    """The weed sets that grid points (allowed ones: every crop more than ``excl + CLEAR_TOL_M`` from the swept
    segment, DESIGN §16) cover when the nozzle crosses them at ``half = v·s/2``: within ``R`` of both window ends."""
    lo = grid - [0.0, half]
    hi = grid + [0.0, half]
    d_lo = ((lo[:, None, :] - xy[None, :, :]) ** 2).sum(axis=2) <= R * R
    d_hi = ((hi[:, None, :] - xy[None, :, :]) ** 2).sum(axis=2) <= R * R
    cov = d_lo & d_hi
    if len(crops):
        dy = crops[None, :, 1] - grid[:, None, 1]
        dy = dy - np.clip(dy, -half, half)  # to the nearest point of the swept segment
        ok = ((crops[None, :, 0] - grid[:, None, 0]) ** 2 + dy * dy > (excl + CLEAR_TOL_M) ** 2).all(axis=1)
        cov = cov[ok]
    return {frozenset(np.nonzero(row)[0].tolist()) for row in cov if row.any()}


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.integers(-30, 30), st.integers(-30, 30)), min_size=1, max_size=4),
       st.sampled_from([0.0, 1.0, 2.5, 5.0]), st.booleans(), st.lists(st.tuples(st.integers(-40, 40),
                                                                                 st.integers(-40, 40)), max_size=2))
@example(mm=[(15, 1), (-12, -25)], v=1.0, with_crops=True, crop_mm=[(39, -38), (6, -4)])  # needs the round ends
def test_level_candidates_cover_every_set_a_grid_point_covers(mm, v, with_crops, crop_mm):
    """Covering claim with speeds (and exclusions): every weed set that some point of a 1 mm grid covers through
    the whole window (and, with crops, whose swept segment is clear of them) is covered by one candidate of that
    level. The example needs the offset points on the circles about the crops ∓ δ (the swept rule's round ends)."""
    axis, spray = axis_for("kinematic")
    xy = np.array([(0.5 + a / 1000, 0.6 + b / 1000) for a, b in mm], dtype=float)
    crops = (np.array([(0.5 + a / 1000, 0.6 + b / 1000) for a, b in crop_mm], dtype=float) if with_crops
             else np.zeros((0, 2)))
    inst = Instance(0.5, axis, spray, tuple(default_heads(1)),
                    tuple(Weed(j, float(x), float(y)) for j, (x, y) in enumerate(xy)), FOOTPRINT)
    clearance = 0.005
    if len(crops):
        inst = inst.with_crops([Crop(k, float(x), float(y)) for k, (x, y) in enumerate(crops)], clearance)
    half = v * spray / 2
    assert half < R
    g = np.arange(-0.07, 0.0705, 0.001)
    gx, gy = np.meshgrid(0.5 + g, 0.6 + g)
    grid = np.column_stack((gx.ravel(), gy.ravel()))
    want = _lens_sets(xy, grid, half, crops, inst.crop_exclusion)
    cands = candidate_points(inst, in_stroke=False, speed=v)
    got = [frozenset(c.tolist()) for c in covered_moving(cands, np.full(len(cands), v), xy, R, spray)]
    for s in want:
        assert any(s <= c for c in got), (sorted(s), v)


def test_lens_corners_and_a_weed_only_a_crossing_cannot_cover():
    """At speed a lone weed's candidates include its lens corners; two weeds exactly a footprint apart along y are
    covered together at rest (the midpoint) and never while crossing (the lens shrinks along y)."""
    axis, spray = axis_for("kinematic")
    w = [Weed(0, 0.5, 0.6), Weed(1, 0.5, 0.6 + FOOTPRINT)]
    inst = Instance(0.5, axis, spray, tuple(default_heads(1)), tuple(w), FOOTPRINT)
    xy = np.array([[0.5, 0.6], [0.5, 0.6 + FOOTPRINT]])
    half = 2.0 * spray / 2
    c = candidate_points(inst, [0], speed=2.0)
    h = math.sqrt(R * R - half * half)
    assert np.isclose(c, [0.5 + h, 0.6]).all(axis=1).any() and np.isclose(c, [0.5 - h, 0.6]).all(axis=1).any()
    at_rest = candidate_points(inst)
    assert max(len(k) for k in covered_moving(at_rest, None, xy, R, spray)) == 2
    moving = candidate_points(inst, speed=2.0)
    assert max(len(k) for k in covered_moving(moving, np.full(len(moving), 2.0), xy, R, spray)) == 1
    # within r of the point, not of both window ends: the disc would hit it, the crossing does not
    near = np.array([[0.5, 0.6 + R - 0.005]])
    assert covered_moving(np.array([[0.5, 0.6]]), None, near, R, spray)[0].tolist() == [0]
    assert covered_moving(np.array([[0.5, 0.6]]), np.array([2.0]), near, R, spray)[0].tolist() == []


@st.composite
def fly_cover_instances(draw, max_weeds: int = 7, max_heads: int = 3) -> Instance:
    """Tiny kinematic instances whose weeds pass within 0.05–0.3 m (crossings matter), clustered within a few
    footprints, some near the stroke's ends; 1–3 heads; pass_speed 0.5–2 m/s in 1 or 2 levels; crops sometimes."""
    axis, spray = axis_for("kinematic")
    n_heads = draw(st.integers(1, max_heads))
    heads = [dataclasses.replace(h, t_free=draw(st.sampled_from([0.0, 0.05]))) for h in default_heads(n_heads)]
    n = draw(st.integers(1, max_weeds))
    span = draw(st.sampled_from([0.05, 0.15, 0.3]))
    ends = draw(st.booleans())
    cy = draw(st.sampled_from([0.03, 1.27] if ends else [0.3, 0.65, 1.0]))
    weeds = []
    for j in range(n):
        x = round(draw(st.floats(0.0, span)) / 0.005) * 0.005
        y = min(max(round((cy + draw(st.floats(-0.08, 0.08))) / 0.005) * 0.005, 0.0), 1.3)
        weeds.append(Weed(j, float(x), float(y)))
    inst = Instance(0.5, axis, spray, tuple(heads), tuple(weeds), FOOTPRINT,
                    pass_speed=draw(st.sampled_from([0.5, 1.0, 2.0])), pass_levels=draw(st.sampled_from([1, 2])))
    if draw(st.booleans()):
        k = draw(st.integers(1, 2))
        crops = [Crop(c, weeds[draw(st.integers(0, n - 1))].x + draw(st.floats(-0.04, 0.04)),
                      weeds[draw(st.integers(0, n - 1))].y + draw(st.floats(-0.04, 0.04))) for c in range(k)]
        inst = inst.with_crops(crops, draw(st.sampled_from([0.0, 0.005])))
    return inst


def _brute(inst: Instance) -> tuple[int, int, float]:
    """(hits, sprays, cost) of the best plan over the instance's level-expanded candidates, by explicit routes: per
    head every route (in time order, each spray adding a weed its route has not hit — a spray that adds none is
    removable, and removing a crossing keeps the route feasible: the motion through it is itself a transfer), its
    arcs tested with the verifier's own plain-Python transfer tests; then every combination of one route per head."""
    prob = CoverProblem.build(inst)
    xy, v = prob.node_xy().tolist(), prob.node_speed()
    assert v is not None
    v = v.tolist()
    covers = [frozenset(c.tolist()) for c in prob.covers]
    best_per_head = []
    for hh in range(len(inst.heads)):
        head = inst.heads[hh]
        t = [(x + head.offset) / inst.robot_speed for x, _ in xy]
        table: dict[frozenset[int], tuple[int, float]] = {frozenset(): (0, 0.0)}
        order = sorted(range(len(xy)), key=lambda k: t[k])

        def extend(last: int, hit: frozenset[int], sprays: int, cost: float, start: int,
                   table=table, order=order, t=t, head=head) -> None:
            old = table.get(hit)
            if old is None or (sprays, cost) < old:
                table[hit] = (sprays, cost)
            for q in range(start, len(order)):
                k = order[q]
                if not (covers[k] - hit):
                    continue
                y = xy[k][1]
                if last < 0:
                    ok = vf._fly_room(inst, y, v[k]) and vf._first_ok(inst, head.y, y, v[k], t[k] - head.t_free,
                                                                       head.v)
                    dy = y - head.y
                else:
                    ok = vf._fly_room(inst, y, v[k]) and vf._next_ok(inst, xy[last][1], v[last], y, v[k],
                                                                      t[k] - t[last])
                    dy = y - xy[last][1]
                if ok:
                    extend(k, hit | covers[k], sprays + 1, cost + dy * dy, q + 1)

        extend(-1, frozenset(), 0, 0.0, 0)
        best_per_head.append(table)
    total: dict[frozenset[int], tuple[int, float]] = {frozenset(): (0, 0.0)}
    for table in best_per_head:
        nxt: dict[frozenset[int], tuple[int, float]] = {}
        for m1, (s1, c1) in total.items():
            for m2, (s2, c2) in table.items():
                m, val = m1 | m2, (s1 + s2, c1 + c2)
                if m not in nxt or val < nxt[m]:
                    nxt[m] = val
        total = nxt
    m = max(total, key=lambda k: (len(k), -total[k][0], -total[k][1]))
    return len(m), total[m][0], total[m][1]


def _checked(inst: Instance, solver: str, assign: str = "joint") -> Plan:
    plan = bonnbot_opt.plan(inst, assign=assign, solver=solver, objective="hits")
    report = bonnbot_opt.verify(inst, plan)
    assert report.ok, (solver, report.errors)
    assert all(s.speed is not None for r in plan.routes for s in r.sprays)
    return plan


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(fly_cover_instances())
def test_exact_cover_solvers_agree_with_brute_force_at_speed(inst: Instance) -> None:
    """cover-milp, cover-dp and the brute force reach the same (hits, sprays, cost); every plan verifies; crossing
    is never worse than rest-to-rest (0 is a level); cover-lanes verifies and never beats the optimum."""
    a = _checked(inst, "cover-milp")
    b = _checked(inst, "cover-dp")
    hits, sprays, cost = _brute(inst)
    assert (a.hits, a.sprayed) == (b.hits, b.sprayed) == (hits, sprays), ((a.hits, a.sprayed), (b.hits, b.sprayed),
                                                                           (hits, sprays))
    assert math.isclose(a.cost, cost, rel_tol=1e-7, abs_tol=1e-9) and math.isclose(b.cost, cost, rel_tol=1e-7,
                                                                                   abs_tol=1e-9)
    rest = bonnbot_opt.plan(inst.with_pass_speed(0.0), solver="cover-milp", objective="hits")
    assert (a.hits, -a.sprayed) >= (rest.hits, -rest.sprayed)
    fast = _checked(inst, "cover-lanes")
    assert (fast.hits, -fast.sprayed) <= (a.hits, -a.sprayed)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(fly_cover_instances(max_weeds=6), st.sampled_from(["distance", "static", "dynamic"]))
def test_dividing_strategies_hits_at_speed_verify(inst: Instance, assign: str) -> None:
    a = _checked(inst, "cover-milp", assign)
    b = _checked(inst, "cover-dp", assign)
    assert (a.hits, a.sprayed) == (b.hits, b.sprayed) and math.isclose(a.cost, b.cost, rel_tol=1e-7, abs_tol=1e-9)


def test_pass_speed_zero_hits_plans_are_unchanged() -> None:
    """pass_speed = 0: the hits plans (every cover solver, joint and divided) are those of an instance without the
    fly-through keys, bit for bit, and their sprays carry no speed."""
    from bonnbot_opt.planning.instances import random_instance

    for seed in range(3):
        inst = random_instance(9, 2, 60.0, "kinematic", seed).with_footprint(0.05)
        zero = Instance.from_dict(dict(inst.to_dict(), pass_speed=0.0, pass_levels=2))
        for solver, assign in (("cover-milp", "joint"), ("cover-lanes", "joint"), ("cover-lanes", "static")):
            p = bonnbot_opt.plan(inst, assign, solver, objective="hits").to_dict()
            q = bonnbot_opt.plan(zero, assign, solver, objective="hits").to_dict()
            for d in (p, q):
                d.pop("solve_time_s"), d.pop("build_s"), d.pop("solve_s"), d.pop("setup_s")
                d["stats"] = {k: v for k, v in d["stats"].items() if not k.endswith("_s")}
            assert p == q and all("speed" not in s for r in p["routes"] for s in r.get("sprays", []))


def test_verifier_checks_speeds_and_lens_covers_of_a_hits_plan() -> None:
    """A hits plan at speed verifies; a spray whose speed is changed to one that no transfer allows, or that lists
    a weed within the radius of its centre but not of both window ends, is caught."""
    axis, spray = axis_for("kinematic")
    r = FOOTPRINT / 2
    # weed 1 is r - 5 mm above the centre line of weed 0's spray: inside the disc, outside the 2 m/s lens
    weeds = (Weed(0, 0.2, 0.6), Weed(1, 0.2, 0.6 + r - 0.005), Weed(2, 0.23, 0.75))
    inst = Instance(0.5, axis, spray, (Head(0, 0.6, 0.0, 0.0),), weeds, FOOTPRINT, pass_speed=2.0, pass_levels=1)
    row = dataclasses.replace(inst, weeds=_dense_row(), pass_levels=2)
    plan = bonnbot_opt.plan(row, "joint", "cover-milp", objective="hits")
    assert bonnbot_opt.verify(row, plan).ok
    assert any(s.speed for r_ in plan.routes for s in r_.sprays)
    d = plan.to_dict()
    moving = next(k for k, s in enumerate(d["routes"][0]["sprays"]) if s["speed"])
    bad = dict(d, routes=[dict(d["routes"][0], sprays=[dict(s, speed=0.0) if k == moving else s
                                                       for k, s in enumerate(d["routes"][0]["sprays"])])])
    errs = bonnbot_opt.verify(row, bonnbot_opt.load_plan(bad)).errors
    assert errs and any("transfer" in e or "needs" in e or "first move" in e for e in errs), errs
    # a hand-made spray over weed 0 at 2 m/s listing weed 1 (in its disc, not its lens)
    sp = bonnbot_opt.model.Spray(0.2, 0.6, 0.4, (0, 1), 2.0)
    route = bonnbot_opt.model.Route(0, (), (), 0.0, 0.0, (sp,))
    wrong = Plan((route,), 1, 0.0, 0.0, "joint", "hand", hits=2, objective_name="hits")
    errs = bonnbot_opt.verify(inst, wrong).errors
    assert any("lists weed 1" in e for e in errs), errs


def _dense_row() -> tuple[Weed, ...]:
    """Weeds alternating 10 cm across the row, 8 cm apart along it (0.16 s at 0.5 m/s): too close in time for a
    rest-to-rest move between the lines (0.2 s + the window)."""
    return tuple(Weed(j, 0.1 + 0.08 * j, 0.55 + (0.1 if j % 2 else 0.0)) for j in range(6))


def test_a_crossing_hits_plan_beats_rest_to_rest_on_a_dense_row() -> None:
    """Weeds alternating across the row, too close in time for rest-to-rest moves: crossing hits more."""
    axis, spray = axis_for("kinematic")
    weeds = _dense_row()
    inst = Instance(0.5, axis, spray, (Head(0, 0.6, 0.0, 0.0),), weeds, FOOTPRINT, pass_speed=2.0, pass_levels=2)
    fly = _checked(inst, "cover-milp")
    rest = bonnbot_opt.plan(inst.with_pass_speed(0.0), solver="cover-milp", objective="hits")
    assert fly.hits > rest.hits, (fly.hits, rest.hits)


def test_simulate_hits_at_pass_speed_runs_and_verifies() -> None:
    """The simulator plans hits at speed (the refusal is gone); the executed plan verifies against the lane."""
    from bonnbot_opt.sim.metrics import executed_plan
    from bonnbot_opt.sim.platform import SimConfig
    from bonnbot_opt.sim.simulator import simulate

    cfg = SimConfig().replace(platform={"model": "kinematic", "heads": 2, "pass_speed": 1.0, "pass_levels": 2},
                              field={"kind": "uniform", "density": 20.0, "length": 1.0},
                              run={"seed": 3, "objective": "hits"})
    res = simulate(cfg.validate())
    assert res.weed_hit.any() and len(res.spray_speeds) and np.any(res.spray_speeds != 0)
    inst, plan = executed_plan(res)
    report = bonnbot_opt.verify(inst, plan)
    assert report.ok, report.errors[:3]


@pytest.mark.parametrize("solver", ["cover-milp", "cover-dp", "cover-lanes"])
def test_cover_solvers_declare_crossing(solver: str) -> None:
    from bonnbot_opt.solvers.base import get_solver

    assert get_solver(solver).info.crossing


def test_cover_lanes_at_speed_never_below_its_stops_and_gains_on_dense_lanes() -> None:
    """cover-lanes with crossing speeds: its stops' plan is the rest-to-rest one and a level round is kept only when
    better, so it never hits fewer (at equal hits, sprays no more); on the dense row and λ = 40 lanes it hits more."""
    from bonnbot_opt.planning.instances import random_instance

    axis, spray = axis_for("kinematic")
    row = Instance(0.5, axis, spray, (Head(0, 0.6, 0.0, 0.0),), _dense_row(), FOOTPRINT, pass_speed=2.0,
                   pass_levels=2)
    assert _checked(row, "cover-lanes").hits > bonnbot_opt.plan(row.with_pass_speed(0.0), objective="hits").hits
    gained = 0
    for seed in range(3):
        inst = random_instance(60, 4, 40.0, "kinematic", seed).with_footprint(0.05)
        rest = bonnbot_opt.plan(inst, objective="hits")
        fly = _checked(inst.with_pass_speed(1.0, 2), "cover-lanes")
        assert (fly.hits, -fly.sprayed) >= (rest.hits, -rest.sprayed), seed
        gained += fly.hits > rest.hits
    assert gained
