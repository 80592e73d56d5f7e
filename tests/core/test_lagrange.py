"""``lagrange`` (fly-through at field scale, DESIGN §15): a plan with a proven count bound.

What these tests prove: on random tiny fly-through instances the plan verifies, sprays no more than the exact
optimum and no fewer than the rest-to-rest optimum, and its ``bound_count`` is at least the optimum (the bound is
valid), with an honest status and gap; on a lane of a hundred weeds the same holds against the rest-to-rest
``ssp`` optimum; the planner picks it from ``CROSSING_FIELD_SCALE`` weeds on; bad options are one line.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import bonnbot_opt
from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.formulations.route_graph import RoutingGraph
from bonnbot_opt.model import Instance
from bonnbot_opt.planning.instances import random_instance
from bonnbot_opt.planning.planner import CROSSING_FIELD_SCALE
from bonnbot_opt.planning.verify import verify
from bonnbot_opt.solvers.lagrange import (
    BUNDLE_FROM,
    _Bundle,
    _project_simplex,
    _prox_master,
    _Sweep,
    warm_mu,
    warm_start_option,
)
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


def test_the_dual_by_default_is_the_subgradient_below_bundle_from() -> None:
    few = random_instance(BUNDLE_FROM - 20, 4, 40.0, "kinematic", seed=6).with_pass_speed(1.0)
    plan = bonnbot_opt.plan(few, solver="lagrange")
    assert plan.stats["candidates"] < BUNDLE_FROM and plan.stats["dual"] == "subgradient"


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


# ---------------------------------------------------------------- the dual methods (issue 22 item 4 target)
@settings(max_examples=100, deadline=None)
@given(instances(max_weeds=7, max_heads=3, model="kinematic", pass_speed=st.sampled_from([0.5, 1.0, 2.0])))
def test_the_bundle_dual_bound_is_valid_too(inst: Instance) -> None:
    """The bundle dual (the default from ``BUNDLE_FROM`` weeds; the subgradient below, the test above): rest-to-rest
    <= count <= optimum <= bound."""
    plan = bonnbot_opt.plan(inst, solver="lagrange", solver_options={"dual": "bundle"})
    _check(inst, plan)
    assert plan.stats["dual"] == "bundle"
    rest = exact_optimum(inst.with_pass_speed(0.0))[0]
    assert rest <= plan.sprayed <= exact_optimum(inst)[0] <= plan.stats["bound_count"]


def test_the_bundle_reaches_the_lp_bound_on_a_5_m_lane() -> None:
    """260 weeds (λ = 40, H = 4, 1 m/s, seed 11; the bundle by default from ``BUNDLE_FROM = 200``): the LP
    relaxation of the level-expanded MILP is 176.0 (HiGHS, docs/results.md), so no bound of this relaxation is below
    176; the bundle method reaches it within its 40 iterations, the subgradient does not in 60 (177). Both plans
    verify."""
    inst = random_instance(260, 4, 40.0, "kinematic", seed=11).with_pass_speed(1.0)
    new = bonnbot_opt.plan(inst, solver="lagrange")
    old = bonnbot_opt.plan(inst, solver="lagrange", solver_options={"dual": "subgradient"})
    _check(inst, new)
    _check(inst, old)
    assert new.stats["dual"] == "bundle" and old.stats["dual"] == "subgradient"
    assert new.stats["iterations"] <= 40 < old.stats["iterations"]
    assert new.stats["bound_count"] == 176 < old.stats["bound_count"]


def test_every_cut_the_bundle_keeps_is_below_the_dual_function() -> None:
    """The bundle's cuts (each evaluation's and the aggregates that replace old ones after ``BUNDLE_CUTS``) are
    lower bounds of ``UB(μ)``: checked at every point the method evaluates and at random ``μ >= 0``."""
    inst = random_instance(104, 4, 40.0, "kinematic", seed=3).with_pass_speed(1.0)
    graph = RoutingGraph.build(inst)
    sweep = _Sweep(graph)
    n, h = graph.n, graph.n_heads

    def ub(mu: np.ndarray) -> float:
        values, _ = sweep.longest(np.repeat((1.0 - mu)[:, None], h, axis=1), list(range(h)))
        return float(mu.sum() + values.sum())

    rng = np.random.default_rng(5)
    bundle, mu, seen = _Bundle(), np.zeros(n), []
    for _ in range(30):
        values, routes = sweep.longest(np.repeat((1.0 - mu)[:, None], h, axis=1), list(range(h)))
        visits = np.zeros(n)
        for p in routes:
            visits[p] += 1
        seen.append(mu)
        mu = bundle.step(mu, float(mu.sum() + values.sum()), visits, 60.0)
    assert len(bundle.c) <= 20
    for m in seen + [mu] + [rng.uniform(0.0, 1.0, n) * rng.uniform(0.0, 1.0) for _ in range(10)]:
        assert max(c + g @ m for c, g in zip(bundle.c, bundle.g, strict=True)) <= ub(m) + 1e-9


def test_the_prox_master_minimises_the_cut_model_plus_the_prox_term() -> None:
    """Random cuts in two dimensions: the master's point is in ``μ >= 0`` and its objective
    ``max_j (c_j + g_j·μ) + ‖μ - centre‖²/(2t)`` is the least on a 0.01 grid of [0, 2]² (up to the grid's
    resolution); the returned weights lie on the simplex and the model value is the cuts' maximum there."""
    rng = np.random.default_rng(7)
    axis = np.linspace(0.0, 2.0, 201)
    grid = np.stack(np.meshgrid(axis, axis), -1).reshape(-1, 2)
    for _ in range(30):
        k = int(rng.integers(1, 6))
        c, g = rng.uniform(0.0, 3.0, k), rng.uniform(-1.0, 1.0, (k, 2))
        centre, t = rng.uniform(0.0, 1.0, 2), float(rng.uniform(0.5, 2.0))
        mu, model, a = _prox_master(c, g, centre, t, np.full(k, 1.0 / k), iters=3000)

        def f(m: np.ndarray, c: np.ndarray = c, g: np.ndarray = g, centre: np.ndarray = centre,
              t: float = t) -> np.ndarray:
            out: np.ndarray = (c + m @ g.T).max(axis=-1) + ((m - centre) ** 2).sum(axis=-1) / (2 * t)
            return out

        assert (mu >= 0).all() and (a >= 0).all() and a.sum() == pytest.approx(1.0)
        assert model == pytest.approx(float((c + g @ mu).max()))
        assert float(f(mu)) <= float(f(grid).min()) + 1e-6
        assert float(f(mu)) >= float(f(grid).min()) - 0.05


def test_the_simplex_projection_is_the_nearest_point() -> None:
    """``_project_simplex(v)`` is on the simplex and satisfies the projection's optimality condition
    ``(v - p)·(q - p) <= 0`` for points ``q`` of the simplex (its vertices suffice)."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        v = rng.normal(0.0, 2.0, int(rng.integers(1, 8)))
        p = _project_simplex(v)
        assert (p >= 0).all() and p.sum() == pytest.approx(1.0)
        assert ((v - p) @ (np.eye(len(v)) - p).T <= 1e-9).all()


@pytest.mark.parametrize("bad", ["volume", 1, ""])
def test_bad_dual_is_one_line(bad: object) -> None:
    inst = random_instance(5, 2, 40.0, "kinematic", seed=4).with_pass_speed(1.0)
    with pytest.raises(InvalidInputError, match=r"^solver_options.dual: must be one of bundle, subgradient"):
        bonnbot_opt.plan(inst, solver="lagrange", solver_options={"dual": bad})  # type: ignore[dict-item]
    with pytest.raises(InvalidInputError, match=r"^solver_options.warm_start: takes no dual"):
        bonnbot_opt.plan(inst, solver="lagrange", solver_options={"warm_start": "[]", "dual": "bundle"})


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


@settings(max_examples=100, deadline=None)
@given(instances(max_weeds=7, max_heads=3, model="kinematic", pass_speed=st.sampled_from([0.5, 1.0, 2.0])),
       st.lists(st.floats(0.0, 3.0), min_size=9, max_size=9))
def test_warm_start_with_multipliers_verifies_and_bounds_the_count(inst: Instance, mus: list[float]) -> None:
    """A warm start that carries multipliers (any ``μ >= 0``, for weeds of the instance and others): the plan
    verifies, sprays no fewer than its start and no more than the exact optimum, which its ``bound_count`` (from the
    few subgradient steps) bounds; the multipliers it leaves are ``>= 0`` and those of the instance's weeds."""
    cold = bonnbot_opt.plan(inst, solver="lagrange")
    routes = {r.head: [int(w) for w in r.weeds] for r in cold.routes}
    ids = [w.id for w in inst.weeds] + [10_000, 10_001]
    mu = {w: m for w, m in zip(ids, mus, strict=False)}
    for warm in (routes, {h: [] for h in routes}):
        plan = bonnbot_opt.plan(inst, solver="lagrange", solver_options={"warm_start": warm_start_option(warm, mu)})
        rep = verify(inst, plan)
        assert rep.ok, rep.errors
        opt = exact_optimum(inst)[0]
        assert plan.stats["warm_count"] <= plan.sprayed <= opt <= plan.stats["bound_count"]
        assert plan.stats["iterations"] >= 1 or not plan.stats["candidates"]
        left = warm_mu(plan.stats)
        assert all(m > 0 for m in left.values()) and set(left) <= {w.id for w in inst.weeds}
    assert warm_mu(cold.stats) == {}


def test_warm_start_with_multipliers_proves_a_bound_on_a_lane() -> None:
    """On a 104-weed lane the multipliers of one warm solve, carried into the next, give a bound below the candidate
    count (the plain warm start's is the trivial one) and a plan at least as good as the plain warm start's."""
    inst = random_instance(104, 4, 40.0, "kinematic", seed=3).with_pass_speed(1.0)
    cold = bonnbot_opt.plan(inst, solver="lagrange")
    plain = bonnbot_opt.plan(inst, solver="lagrange", solver_options={"warm_start": _warm(cold)})
    routes = {r.head: [int(w) for w in r.weeds] for r in cold.routes}
    first = bonnbot_opt.plan(inst, solver="lagrange", solver_options={"warm_start": warm_start_option(routes, {})})
    again = bonnbot_opt.plan(inst, solver="lagrange",
                             solver_options={"warm_start": warm_start_option(routes, warm_mu(first.stats))})
    assert plain.stats["bound_count"] == plain.stats["candidates"]
    for p in (first, again):
        assert verify(inst, p).ok and p.sprayed >= cold.sprayed
        assert cold.sprayed <= p.stats["bound_count"] < p.stats["candidates"]
    assert again.stats["bound_count"] <= first.stats["bound_count"]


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


@pytest.mark.parametrize("bad", ["0:1", 3, "[[0, 1]]", "{}", '{"routes": []}', '{"routes": [], "mu": [[1, -1]]}',
                                 '{"routes": [], "mu": [[1, true]]}', '{"routes": [], "mu": [[1]]}'])
def test_bad_warm_start_is_one_line(bad: object) -> None:
    inst = random_instance(5, 2, 40.0, "kinematic", seed=4).with_pass_speed(1.0)
    with pytest.raises(InvalidInputError, match=r"^solver_options.warm_start: "):
        bonnbot_opt.plan(inst, solver="lagrange", solver_options={"warm_start": bad})  # type: ignore[dict-item]
    with pytest.raises(InvalidInputError, match=r"^solver_options.warm_start: takes no max_iterations"):
        bonnbot_opt.plan(inst, solver="lagrange", solver_options={"warm_start": "[]", "max_iterations": 3})


def _reference_values(graph: RoutingGraph, reward: np.ndarray, head: int, weight: float) -> float:
    """The best route value of one head, state by state in plain floats straight from the crossing graph's arcs:
    ``V(k, l) = max(start, near arcs V(j, lj) - w·c, far states V(j, lj) - w·(y_k - y_j)²) + reward_k`` (admissible
    states only); the sweep must give it bit for bit (maxima are exact, each candidate one subtraction)."""
    cg = graph.crossing
    assert cg is not None
    n, L = graph.n, cg.n_levels
    y = graph.y.tolist()
    V = [[-np.inf] * L for _ in range(n)]
    near: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for t, tl, k, kl in zip(cg.near_tail.tolist(), cg.near_tail_level.tolist(), cg.near_head.tolist(),
                            cg.near_head_level.tolist(), strict=True):
        near.setdefault((k, kl), []).append((t, tl))
    best = 0.0
    for k in range(n):
        for lv in range(L):
            if not cg.admissible[k, lv] or reward[k] == -np.inf:
                continue
            cands = [0.0 - weight * float(graph.start_cost[head, k])] if cg.start_ok[head, k, lv] else []
            cands += [V[j][lj] - weight * ((y[k] - y[j]) ** 2) for j, lj in near.get((k, lv), [])]
            cands += [V[j][lj] - weight * (y[j] - y[k]) * (y[j] - y[k]) for j in range(int(cg.far[k]))
                      for lj in range(L)]
            top = max(cands, default=-np.inf)
            V[k][lv] = top + float(reward[k])
            best = max(best, V[k][lv])
    return best


@pytest.mark.parametrize("weight", [0.0, 1e-3])
def test_the_grouped_sweep_equals_a_state_by_state_longest_path(weight: float) -> None:
    """``_Sweep.longest`` (nodes in groups, a state's start and far term folded into its arcs) against the plain
    recursion on a 150-weed lane at λ = 40 with crops off, 1 m/s, ``m = 2``: the same value for every head, to the
    bit, with random rewards (30 % or 85 % of the weeds unavailable), count and cost-weighted; each route it returns is
    crossable and avoids the unavailable weeds."""
    inst = random_instance(150, 4, 40.0, "kinematic", seed=7).with_pass_speed(1.0)
    graph = RoutingGraph.build(inst)
    sweep = _Sweep(graph)
    rng = np.random.default_rng(2)
    assert graph.crossing is not None
    for unavailable in (0.3, 0.85):  # with few weeds left a far predecessor is often the best one
        reward = np.where(rng.uniform(size=graph.n) < unavailable, -np.inf, rng.choice([0.2, 1.0, 5.0], graph.n))
        values, routes = sweep.longest(np.repeat(reward[:, None], graph.n_heads, axis=1),
                                       list(range(graph.n_heads)), weight)
        for h in range(graph.n_heads):
            assert values[h] == _reference_values(graph, reward, h, weight)
            assert routes[h] and graph.crossing.route_levels(h, routes[h]) is not None
            assert np.isfinite(reward[routes[h]]).all()


def _plain_count_backtrack(graph: RoutingGraph, V: np.ndarray, start: np.ndarray) -> list[int]:
    """One column's route recovered from the count sweep's state values ``V`` (n, L) and start-arc values ``start``
    (n, L) alone, every candidate recomputed from the crossing graph's arcs: at a state the start arc if it gives
    the state's best predecessor value, else the first node ``j < far[k]`` whose best level reaches it (that level,
    the first of them), else the first near arc in the graph's order."""
    cg = graph.crossing
    assert cg is not None
    L = cg.n_levels
    near: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for t, tl, k, kl in zip(cg.near_tail.tolist(), cg.near_tail_level.tolist(), cg.near_head.tolist(),
                            cg.near_head_level.tolist(), strict=True):
        near.setdefault((k, kl), []).append((t, tl))
    flat = V.ravel().tolist()
    u = flat.index(max(flat))
    k, lv = divmod(u, L)
    path = [k]
    while True:
        node_best = [max(V[j].tolist()) for j in range(int(cg.far[k]))]
        near_vals = [float(V[j, lj]) for j, lj in near.get((k, lv), [])]
        top = max([float(start[k, lv]), *node_best, *near_vals])
        assert top > -np.inf
        if start[k, lv] == top:
            return path[::-1]
        if top in node_best:
            k = node_best.index(top)
            lv = V[k].tolist().index(top)
        else:
            k, lv = near[(k, lv)][near_vals.index(top)]
        path.append(k)


def test_the_count_backtrack_equals_a_plain_recomputing_one() -> None:
    """The count sweep's backtrack (each state's best predecessor value kept by the sweep, only the search left)
    against :func:`_plain_count_backtrack` on a 150-weed lane at λ = 40, 1 m/s, ``m = 2``: the same route to the
    node for every head, with all-equal rewards (ties everywhere: the tie rule decides), random ones, and 85 % of the
    weeds unavailable (far predecessors decide); each route is worth the sweep's value."""
    inst = random_instance(150, 4, 40.0, "kinematic", seed=7).with_pass_speed(1.0)
    graph = RoutingGraph.build(inst)
    sweep = _Sweep(graph)
    n, L, H = graph.n, sweep.L, graph.n_heads
    seen: list[tuple[np.ndarray, int]] = []
    count_backtrack = sweep._backtrack_count

    def spy(W: np.ndarray, top: np.ndarray, c: int) -> list[int]:
        seen.append((W[:, c].copy(), c))
        return count_backtrack(W, top, c)

    sweep._backtrack_count = spy  # type: ignore[method-assign]
    rng = np.random.default_rng(3)
    rewards = [np.ones(n), rng.choice([0.2, 1.0, 5.0], n), rng.choice([-0.5, 0.0, 0.0, 1.0], n),
               np.where(rng.uniform(size=n) < 0.85, -np.inf, 1.0), np.where(rng.uniform(size=n) < 0.3, -np.inf, 1.0),
               np.where(rng.uniform(size=n) < 0.6, -np.inf, rng.choice([0.0, 1.0], n))]
    checked = 0
    for reward in rewards:
        for heads in (list(range(H)), [2]):
            seen.clear()
            values, routes = sweep.longest(np.repeat(reward[:, None], len(heads), axis=1), heads)
            assert len(seen) == sum(1 for r in routes if r)
            for w, c in seen:
                V = w[:n * L].reshape(n, L)
                start = w[sweep.s0:sweep.p0].reshape(n, L)
                assert routes[c] == _plain_count_backtrack(graph, V, start)
                assert float(np.sum(reward[routes[c]])) == pytest.approx(values[c])
                checked += 1
    assert checked == len(rewards) * (H + 1)  # every column has a route
