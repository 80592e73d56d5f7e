"""``lagrange`` (fly-through at field scale, DESIGN §15): a plan with a proven count bound.

What these tests prove: on random tiny fly-through instances the plan verifies, sprays no more than the exact
optimum and no fewer than the rest-to-rest optimum, and its ``bound_count`` is at least the optimum (the bound is
valid), with an honest status and gap; on a lane of a hundred weeds the same holds against the rest-to-rest
``ssp`` optimum; the planner picks it from ``CROSSING_FIELD_SCALE`` weeds on; bad options are one line.
"""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import bonnbot_opt
from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.model import Instance
from bonnbot_opt.planning.instances import random_instance
from bonnbot_opt.planning.planner import CROSSING_FIELD_SCALE
from bonnbot_opt.planning.verify import verify
from bonnbot_opt.solvers.lagrange import warm_start_option
from bonnbot_opt.testing import exact_optimum, instances


def _check(inst: Instance, plan: bonnbot_opt.Plan) -> None:
    rep = verify(inst, plan)
    assert rep.ok, rep.errors
    assert all(len(r.speeds) == len(r.weeds) for r in plan.routes)
    st_ = plan.stats
    assert plan.status in ("feasible", "time_limit")  # the cost is never certified
    assert st_["gap_count"] == st_["bound_count"] - plan.sprayed >= 0
    assert st_["count_proven"] == (st_["gap_count"] == 0)
    assert plan.sprayed >= st_["floor_count"]


@settings(max_examples=300, deadline=None)
@given(instances(max_weeds=7, max_heads=3, model="kinematic", pass_speed=st.sampled_from([0.5, 1.0, 2.0])))
def test_count_between_rest_to_rest_and_optimum_and_bound_valid(inst: Instance) -> None:
    """rest-to-rest optimum <= count <= exact optimum (brute / milp-highs) <= bound_count; the plan verifies."""
    plan = bonnbot_opt.plan(inst, solver="lagrange")
    _check(inst, plan)
    assert plan.status == "feasible"
    best = exact_optimum(inst)[0]
    rest = exact_optimum(inst.with_pass_speed(0.0))[0]
    assert rest <= plan.sprayed <= best <= plan.stats["bound_count"]
    assert plan.stats["floor_count"] == rest


def test_a_lane_of_a_hundred_weeds() -> None:
    """λ = 40, H = 4, 1 m/s, 2 levels: verifies, at least the rest-to-rest optimum (ssp), a bound within 5 % of the
    weeds (measured: 1–2 %; make bench topic fly has the figures), stats complete."""
    inst = random_instance(104, 4, 40.0, "kinematic", seed=3).with_pass_speed(1.0)
    plan = bonnbot_opt.plan(inst, solver="lagrange")
    _check(inst, plan)
    rest = bonnbot_opt.plan(inst.with_pass_speed(0.0), solver="ssp")
    assert plan.stats["floor_count"] == rest.sprayed <= plan.sprayed
    assert plan.stats["gap_pct"] <= 5.0
    assert plan.stats["iterations"] >= 1 and plan.stats["dp_evaluations"] >= plan.stats["iterations"]


def test_default_from_field_scale_on() -> None:
    few = random_instance(CROSSING_FIELD_SCALE - 10, 2, 40.0, "kinematic", seed=1).with_pass_speed(1.0)
    many = random_instance(CROSSING_FIELD_SCALE + 5, 2, 40.0, "kinematic", seed=1).with_pass_speed(1.0)
    assert bonnbot_opt.plan(many).solver == "lagrange"
    assert bonnbot_opt.plan(few, time_limit_s=30).solver == "milp-highs"


def test_rest_to_rest_is_the_exact_ssp_plan() -> None:
    """pass_speed = 0: no crossing graph, the exact ssp answers (status optimal)."""
    inst = random_instance(60, 3, 40.0, "kinematic", seed=2)
    a = bonnbot_opt.plan(inst, solver="lagrange")
    b = bonnbot_opt.plan(inst, solver="ssp")
    assert a.status == "optimal" and a.objective == b.objective


def test_no_iterations_is_the_floor_improved() -> None:
    """max_iterations = 0: no bound beyond the candidate count; the plan is still at least rest-to-rest."""
    inst = random_instance(50, 2, 40.0, "kinematic", seed=4).with_pass_speed(1.0)
    plan = bonnbot_opt.plan(inst, solver="lagrange", solver_options={"max_iterations": 0})
    _check(inst, plan)
    assert plan.stats["iterations"] == 0 and plan.stats["bound_count"] == plan.stats["candidates"]


@pytest.mark.parametrize("bad", [-1, 1.5, True, "10"])
def test_bad_max_iterations_is_one_line(bad: object) -> None:
    inst = random_instance(5, 2, 40.0, "kinematic", seed=4).with_pass_speed(1.0)
    with pytest.raises(InvalidInputError, match=r"^solver_options.max_iterations: "):
        bonnbot_opt.plan(inst, solver="lagrange", solver_options={"max_iterations": bad})  # type: ignore[dict-item]


def test_a_time_limit_stops_the_subgradient_with_a_valid_plan() -> None:
    """A limit that has passed before the first iteration: status time_limit, the trivial bound, a plan that still
    verifies and sprays at least the rest-to-rest optimum."""
    inst = random_instance(60, 3, 40.0, "kinematic", seed=5).with_pass_speed(1.0)
    plan = bonnbot_opt.plan(inst, solver="lagrange", time_limit_s=1e-4)
    assert plan.status == "time_limit" and plan.stats["iterations"] == 0
    assert plan.stats["bound_count"] == plan.stats["candidates"]
    assert verify(inst, plan).ok and plan.sprayed >= plan.stats["floor_count"]


# ---------------------------------------------------------------- warm start (online planning, issue 22 targets)
def _warm(plan: bonnbot_opt.Plan) -> str:
    return warm_start_option({r.head: [int(w) for w in r.weeds] for r in plan.routes})


@settings(max_examples=150, deadline=None)
@given(instances(max_weeds=7, max_heads=3, model="kinematic", pass_speed=st.sampled_from([0.5, 1.0, 2.0])),
       st.randoms(use_true_random=False))
def test_warm_start_verifies_and_never_sprays_fewer_than_its_start(inst: Instance, rnd: object) -> None:
    """From any warm start (the cold plan's routes, shuffled between heads, reversed, with repeats): the plan verifies,
    sprays no fewer than the crossable prefixes of the start and no more than the exact optimum."""
    cold = bonnbot_opt.plan(inst, solver="lagrange")
    routes = {r.head: [int(w) for w in r.weeds] for r in cold.routes}
    ids = [h.id for h in inst.heads]
    rnd.shuffle(ids)  # type: ignore[attr-defined]
    scrambled = {h: routes[g] for h, g in zip(ids, routes, strict=True)}
    for warm in (routes, scrambled, {h: ws[::-1] + ws for h, ws in routes.items()}):
        plan = bonnbot_opt.plan(inst, solver="lagrange", solver_options={"warm_start": warm_start_option(warm)})
        rep = verify(inst, plan)
        assert rep.ok, rep.errors
        assert plan.stats["warm_count"] <= plan.sprayed <= exact_optimum(inst)[0] <= plan.stats["bound_count"]
    own = bonnbot_opt.plan(inst, solver="lagrange", solver_options={"warm_start": _warm(cold)})
    assert own.stats["warm_count"] == cold.sprayed <= own.sprayed


def test_warm_start_cuts_a_route_at_its_first_uncrossable_weed() -> None:
    """A warm route whose head cannot make it past some weed keeps only its crossable prefix; a lane of a hundred
    weeds started from one head's whole lane still gives a verified plan at least as good as that prefix."""
    inst = random_instance(104, 4, 40.0, "kinematic", seed=3).with_pass_speed(1.0)
    cold = bonnbot_opt.plan(inst, solver="lagrange")
    first = [int(w) for w in cold.routes[0].weeds]
    x = {w.id: w.x for w in inst.weeds}
    every = first + [int(w.id) for w in sorted(inst.weeds, key=lambda w: w.x) if w.x > x[first[-1]]]
    plan = bonnbot_opt.plan(inst, solver="lagrange",
                            solver_options={"warm_start": warm_start_option({inst.heads[0].id: every})})
    assert verify(inst, plan).ok
    assert len(first) <= plan.stats["warm_count"] < len(every) and plan.sprayed >= plan.stats["warm_count"]
    again = bonnbot_opt.plan(inst, solver="lagrange", solver_options={"warm_start": _warm(cold)})
    assert verify(inst, again).ok and again.sprayed >= cold.sprayed


@pytest.mark.parametrize("bad", ["0:1", 3, "[[0, 1]]", "{}"])
def test_bad_warm_start_is_one_line(bad: object) -> None:
    inst = random_instance(5, 2, 40.0, "kinematic", seed=4).with_pass_speed(1.0)
    with pytest.raises(InvalidInputError, match=r"^solver_options.warm_start: "):
        bonnbot_opt.plan(inst, solver="lagrange", solver_options={"warm_start": bad})  # type: ignore[dict-item]
    with pytest.raises(InvalidInputError, match=r"^solver_options.warm_start: takes no max_iterations"):
        bonnbot_opt.plan(inst, solver="lagrange", solver_options={"warm_start": "[]", "max_iterations": 3})
