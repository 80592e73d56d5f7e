"""Crop clearance while crossing (DESIGN §15/§16, issue 25 with issue 22): a nozzle crossing a spray point ``p`` at
lateral velocity ``v`` sweeps ``[p − (0, |v|·s/2), p + (0, |v|·s/2)]`` during the valve window, and every crop must
stay more than ``footprint/2 + crop_clearance`` from that segment. Checked on random instances (both objectives,
both models) by plain numpy here and by the verifier; a known-answer case for the planner, the verifier, the
controller's guard and the simulator's crop-hit count."""

from __future__ import annotations

import dataclasses

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

import bonnbot_opt
from bonnbot_opt.control.pulse_guard import PulseGuard
from bonnbot_opt.formulations.cover import candidate_states
from bonnbot_opt.model import Crop, Head, Instance, Plan, Weed
from bonnbot_opt.planning.instances import axis_for, default_heads
from bonnbot_opt.sim.simulator import swept_hits

FOOTPRINT = 0.05  # m


@st.composite
def fly_crop_instances(draw, max_weeds: int = 6, max_heads: int = 3) -> Instance:
    """Weeds in 1–2 clusters, 1–4 crops each 1–4 cm from a weed, clearance 0–1 cm, pass_speed 0.5–2 m/s in 1 or 2
    levels; paper or kinematic; H ≤ 3."""
    model = draw(st.sampled_from(["paper", "kinematic"]))
    axis, spray = axis_for(model)
    heads = default_heads(draw(st.integers(1, max_heads)))
    centres = [(draw(st.floats(0.05, 0.4)), draw(st.floats(0.15, 1.15))) for _ in range(draw(st.integers(1, 2)))]
    weeds = []
    for _ in range(draw(st.integers(1, max_weeds))):
        cx, cy = centres[draw(st.integers(0, len(centres) - 1))]
        weeds.append((cx + draw(st.floats(-0.08, 0.08)), min(max(cy + draw(st.floats(-0.06, 0.06)), 0.02), 1.28)))
    crops = []
    for _ in range(draw(st.integers(1, 4))):
        x, y = weeds[draw(st.integers(0, len(weeds) - 1))]
        d = draw(st.floats(0.01, 0.04))
        a = draw(st.sampled_from([np.pi / 2, -np.pi / 2]) | st.floats(0.0, 2 * np.pi))  # along y often
        crops.append((x + d * np.cos(a), y + d * np.sin(a)))
    return Instance(0.5, axis, spray, tuple(heads), tuple(Weed(j, x, y) for j, (x, y) in enumerate(weeds)), FOOTPRINT,
                    pass_speed=draw(st.floats(0.5, 2.0)), pass_levels=draw(st.sampled_from([1, 2])),
                    crops=tuple(Crop(f"c{k}", x, y) for k, (x, y) in enumerate(crops)),
                    crop_clearance=draw(st.sampled_from([0.0, 0.005, 0.01])))


def swept_crossings(plan: Plan, inst: Instance) -> list[tuple[float, float, float]]:
    """``(x, y, v)`` of every spray of the plan: listed sprays with their speed, a targets route's weeds with theirs."""
    by_id = {w.id: (w.x, w.y) for w in inst.weeds}
    out = [(s.x, s.y, s.speed or 0.0) for r in plan.routes for s in r.sprays]
    out += [(*by_id[w], r.speed_of(k)) for r in plan.routes for k, w in enumerate(r.weeds)]
    return out


def assert_swept_clear(plan: Plan, inst: Instance) -> None:
    """The independent check: each crop's distance to each spray's swept segment (numpy, the nearest point clamped on
    the segment) exceeds ``footprint/2 + crop_clearance``."""
    crops = np.array([(c.x, c.y) for c in inst.crops])
    radius = inst.footprint / 2 + inst.crop_clearance
    for x, y, v in swept_crossings(plan, inst):
        half = abs(v) * inst.spray_time / 2
        ny = np.clip(crops[:, 1], y - half, y + half)
        d2 = (crops[:, 0] - x) ** 2 + (crops[:, 1] - ny) ** 2
        assert (d2 > radius ** 2).all(), (x, y, v, float(np.sqrt(d2.min())), radius)


@settings(max_examples=80, deadline=None)
@given(fly_crop_instances(), st.sampled_from(["joint", "distance"]))
def test_no_crossing_sweeps_near_a_crop(inst: Instance, assign: str) -> None:
    """Both objectives: no spray's swept segment comes within the exclusion radius of a crop, and every plan
    verifies (the verifier checks the swept rule from the instance alone)."""
    for objective in ("targets", "hits"):
        p = bonnbot_opt.plan(inst, assign, objective=objective)
        assert_swept_clear(p, inst)  # first, so that a planner fault is caught by this test, not the verifier
        report = bonnbot_opt.verify(inst, p)
        assert report.ok, (objective, report.errors)


def _beside(pass_speed: float = 2.0) -> Instance:
    """One weed, a crop 3 cm beside it along ``y`` (footprint 5 cm, clearance 5 mm: exactly the exclusion radius,
    allowed at rest by the strict rule), kinematic, one level of ``pass_speed``."""
    axis, spray = axis_for("kinematic")
    inst = Instance(0.5, axis, spray, (Head(0, 0.65),), (Weed(0, 0.5, 0.6),), FOOTPRINT, pass_speed=pass_speed,
                    pass_levels=1, crops=(Crop("c", 0.5, 0.63),), crop_clearance=0.005)
    assert (0.63 - 0.6) ** 2 > inst.crop_exclusion ** 2  # the premise: clear at rest, by a rounding hair
    return inst


def test_crossing_toward_a_crop_is_refused_at_rest_allowed() -> None:
    """Known answer: the 2 m/s crossing sweeps 11 mm each way into the 3 cm keep-out; the stop does not. The planner
    crosses at 0 (both objectives), the weed's own point is no crossing candidate at ±2 m/s, and the verifier
    rejects the 2 m/s crossing."""
    inst = _beside()
    p = bonnbot_opt.plan(inst)
    assert p.routes[0].weeds == (0,) and p.routes[0].speeds == (0.0,) and not p.unsafe
    assert bonnbot_opt.verify(inst, p).ok
    pts, spd = candidate_states(inst)
    assert spd is not None
    at_weed = (pts[:, 0] == 0.5) & (pts[:, 1] == 0.6)
    assert not (at_weed & (spd != 0)).any()  # (at rest the candidates keep CLEAR_TOL_M more, so none here either)
    hits = bonnbot_opt.plan(inst, objective="hits")
    assert hits.hits == 1 and bonnbot_opt.verify(inst, hits).ok
    assert_swept_clear(hits, inst)
    for v in (2.0, -2.0):
        bad = dataclasses.replace(p, routes=(dataclasses.replace(p.routes[0], speeds=(v,)),))
        errors = bonnbot_opt.verify(inst, bad).errors
        assert any("sweeps" in e for e in errors), errors
    # the same crossing without the crop is fine: the refusal is the crop's
    free = dataclasses.replace(inst, crops=())
    ok = dataclasses.replace(p, routes=(dataclasses.replace(p.routes[0], speeds=(2.0,)),))
    assert not any("sweeps" in e for e in bonnbot_opt.verify(free, ok).errors)


def test_slower_safe_level_is_kept() -> None:
    """A crop 3.3 cm away: 2 m/s sweeps 11 mm (refused), 1 m/s 5.5 mm (3.3 − 0.55 = 2.75 cm < 3 cm, refused), but
    with pass_speed 1 and 2 levels 0.5 m/s sweeps 2.75 mm (3.025 cm, allowed): the slow level survives."""
    from bonnbot_opt.formulations.crop_safety import crossing_safe
    inst = dataclasses.replace(_beside(1.0), crops=(Crop("c", 0.5, 0.633),), pass_levels=2)
    assert inst.crossing_speeds.tolist() == [-1.0, -0.5, 0.0, 0.5, 1.0]
    assert crossing_safe(inst).tolist() == [[False, True, True, True, False]]


def test_guard_refuses_a_pulse_that_sweeps_into_a_crop() -> None:
    """The controller's guard: at rest the pulse 3 cm beside the crop opens; sweeping 22 mm (2 m/s · 11 ms) toward
    the crop it is refused; sweeping away it opens."""
    g = PulseGuard(footprint_m=FOOTPRINT, clearance_m=0.005)
    g.set_crops([(1.0, 0.63)])
    g.observe(0.0, (0.0, 0.0, 0.0), 0.0)
    assert g.check(0.0, 0, (1.0, 0.6)) is None
    why = g.check(0.0, 0, (1.0, 0.6), 2.0 * 0.011)
    assert why is not None and "swept" in why
    assert g.check(0.0, 0, (1.0, 0.6), -2.0 * 0.011) is None
    assert abs(g.checks[1].crop_distance - (0.03 - 0.022)) < 1e-12


def test_simulator_counts_a_crop_the_nozzle_passes() -> None:
    """The simulator's crop-hit count: a crop 3 cm beside a spray crossed at 2 m/s comes within 2.5 cm + 0 of the
    nozzle (3 − 1.1 = 1.9 cm ≤ 2.5 cm) — wetted — though it is not within the radius of both window ends."""
    tree = cKDTree(np.array([[0.5, 0.63], [0.5, 0.66]]))
    assert swept_hits(tree, np.array([0.5, 0.6]), 0.0, 0.011, 0.025) == []
    assert swept_hits(tree, np.array([0.5, 0.6]), 2.0, 0.011, 0.025) == [0]
    assert swept_hits(tree, np.array([0.5, 0.6]), -2.0, 0.011, 0.025) == [0]


@settings(max_examples=60, deadline=None)
@given(fly_crop_instances(max_weeds=8))
def test_the_crop_sub_instance_start_levels_are_a_fresh_computation(inst: Instance) -> None:
    """``plan()``'s crop path gives the sub-instance of the aimable weeds the columns of the full instance's start
    levels (``kinematics.keep_start_levels``): equal to computing them afresh for the sub-instance, and the plan's
    ``unreachable`` list equals the one from the full instance's own start feasibility."""
    from bonnbot_opt import kinematics
    from bonnbot_opt.formulations import crop_safety

    ok = crop_safety.aimable(inst)
    sub = dataclasses.replace(inst, weeds=tuple(w for w, k in zip(inst.weeds, ok.tolist(), strict=True) if k))
    full = kinematics._crossing_start_levels(inst)
    assert np.array_equal(kinematics._crossing_start_levels(sub), full[:, ok])
    plan = bonnbot_opt.plan(inst, assign="joint", solver="lagrange")
    rep = bonnbot_opt.verify(inst, plan)
    assert rep.ok, rep.errors
    assert plan.sprayed == bonnbot_opt.plan(sub, assign="joint", solver="lagrange").sprayed
    reach = kinematics._crossing_start_levels(inst).any(axis=(0, 2))
    assert set(plan.unreachable) == {inst.weeds[j].id for j in np.flatnonzero(~reach).tolist()}
