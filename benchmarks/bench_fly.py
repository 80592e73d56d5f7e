"""Fly-through (DESIGN §15): exact solvers against brute force on random tiny instances, and the cost of the levels.

* ``agreement``: 1 000 random tiny instances with ``pass_speed > 0`` (H ≤ 3, n ≤ 7, ``pass_levels`` 1 and 2, a third
  of the weeds within 6 cm of a stroke end; ``bonnbot_opt.testing.instances``, seeded): brute force, ``milp-highs``,
  ``milp-ortools`` and, with one head, ``dag-dp`` reach the same ``(count, cost)``, and every plan verifies. The
  value is the number of instances where all agree (target: all of them).
* ``dag-dp per head``: one head's exact route over a 20 m lane at λ = 40 (kinematic, the ``distance`` share of
  head 0 of 4), rest-to-rest against ``pass_speed = 1 m/s`` with ``m = 2`` (ratio = how many times slower), and the
  weeds each sprays.
* ``lagrange``: the joint fly-through plan of a 20 m lane at λ = 40 (kinematic, H = 4, 1 m/s, 2 levels, ≈ 1 040
  weeds; seeds 12–14, not tuned on — 11 was) against the rest-to-rest joint optimum (``ssp``, the same weeds with
  ``pass_speed = 0``) in the same run: whole ``plan()`` times, the weeds each sprays, and the certified gap
  (``bound_count - count``, in % of the candidate weeds), of the default dual (bundle) and, in ``extra``, of the
  earlier one (``dual="subgradient"``) in the same run. Target (issue 22): under 2 s with a gap of at most 1 %. A
  second row per seed: the gap reached with ``time_limit_s = 2``. These rows alone:
  ``python -c "from benchmarks.bench_fly import _lagrange; from benchmarks.__main__ import _print_row as p;
  [p(r) for r in _lagrange(20.0, (12, 13, 14))]"``.
* ``online``: the simulator's per-frame joint plan time (p95 over the frames with a solve) on a 20 m × 3-row lane at
  λ = 40 (kinematic, H = 4, 1 m/s, 2 levels, seed 31, not used for tuning) with ``lagrange``'s warm start from the
  previous frame's routes and multipliers, against the rest-to-rest run of the same lane in the same run (baseline)
  and, in ``extra``, the cold ``lagrange`` per frame (today's default) and the routes-only warm start (no
  multipliers, the controller's), with every loss. Target (issue 22): p95 < 20 ms.
"""

from __future__ import annotations

import time

from benchmarks._harness import Row

TOPIC = "fly"


def _agreement(n_instances: int) -> Row:
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    import bonnbot_opt
    from bonnbot_opt.testing import instances, same_objective

    seen = {"n": 0, "agree": 0, "gain": 0, "worse": 0, "bad": []}

    @settings(max_examples=n_instances, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(instances(max_weeds=7, max_heads=3, model="kinematic", pass_speed=st.sampled_from([0.5, 1.0, 2.0])))
    def check(inst: bonnbot_opt.Instance) -> None:
        seen["n"] += 1
        solvers = ["brute", "milp-highs", "milp-ortools"] + (["dag-dp"] if len(inst.heads) == 1 else [])
        objs = {}
        for s in solvers:
            p = bonnbot_opt.plan(inst, solver=s)
            if not bonnbot_opt.verify(inst, p).ok:
                seen["bad"].append((s, "verify"))
                return
            objs[s] = p.objective
        if all(same_objective(o, objs["brute"], inst) for o in objs.values()):
            seen["agree"] += 1
        else:
            seen["bad"].append(objs)
        rest = bonnbot_opt.plan(inst.with_pass_speed(0.0), solver="brute")
        seen["gain"] += objs["brute"][0] > rest.sprayed
        seen["worse"] += objs["brute"][0] < rest.sprayed

    check()
    n = int(seen["n"])  # type: ignore[call-overload]
    return Row(TOPIC, f"agreement on {n} tiny instances", float(seen["agree"]), "instances", target=f"= {n}",
               ok=seen["agree"] == n and seen["worse"] == 0,
               extra=f"{seen['gain']} spray more than rest-to-rest, {seen['worse']} fewer; "
                     f"disagreements: {seen['bad'][:3]}")


def _per_head(length_m: float) -> list[Row]:
    import numpy as np

    import bonnbot_opt
    from bonnbot_opt.planning.instances import random_instance

    density, width = 40.0, 1.3
    n = int(round(density * width * length_m))
    inst = random_instance(n, 4, density, "kinematic", seed=11)
    rows = []
    times = {}
    sprayed = {}
    for ps in (0.0, 1.0):
        case = inst.with_pass_speed(ps)
        bonnbot_opt.plan(case, "distance", "dag-dp")  # warm-up
        samples = []
        for _ in range(3):
            t0 = time.perf_counter()
            p = bonnbot_opt.plan(case, "distance", "dag-dp")
            samples.append(time.perf_counter() - t0)
        times[ps] = float(np.median(samples))
        sprayed[ps] = p.sprayed
    rows.append(Row(TOPIC, f"dag-dp distance, {length_m:g} m lane λ=40 ({n} weeds, H=4), pass 1 m/s",
                    times[1.0], "s", baseline=times[0.0], baseline_name="rest-to-rest",
                    ratio=times[0.0] / times[1.0],
                    extra=f"sprayed {sprayed[1.0]} vs {sprayed[0.0]} rest-to-rest (shared machine)"))
    return rows


def _lagrange(length_m: float, seeds: tuple[int, ...]) -> list[Row]:
    import bonnbot_opt
    from bonnbot_opt.planning.instances import random_instance

    density, width = 40.0, 1.3
    n = int(round(density * width * length_m))
    rows = []
    for seed in seeds:
        inst = random_instance(n, 4, density, "kinematic", seed=seed)
        t0 = time.perf_counter()
        rest = bonnbot_opt.plan(inst, solver="ssp")
        t_rest = time.perf_counter() - t0
        fly = inst.with_pass_speed(1.0)
        t0 = time.perf_counter()
        old = bonnbot_opt.plan(fly, solver="lagrange", solver_options={"dual": "subgradient"})
        t_old = time.perf_counter() - t0
        t0 = time.perf_counter()
        p = bonnbot_opt.plan(fly, solver="lagrange")
        t_fly = time.perf_counter() - t0
        st, so = p.stats, old.stats
        ok = bonnbot_opt.verify(fly, p).ok and bonnbot_opt.verify(fly, old).ok
        rows.append(Row(TOPIC, f"lagrange joint, {length_m:g} m lane λ=40 ({n} weeds, H=4), 1 m/s, seed {seed}",
                        t_fly, "s", baseline=t_rest, baseline_name="ssp rest-to-rest", ratio=t_rest / t_fly,
                        target="< 2 s, gap <= 1 %", ok=ok and t_fly < 2.0 and st["gap_pct"] <= 1.0,
                        extra=f"bundle: sprayed {p.sprayed} (rest-to-rest {rest.sprayed}), bound {st['bound_count']}, "
                              f"gap {st['gap_count']} = {st['gap_pct']:.2f} %, {st['iterations']} iterations; "
                              f"subgradient (old) {t_old:.2f} s: sprayed {old.sprayed}, bound {so['bound_count']}, "
                              f"gap {so['gap_pct']:.2f} %, {so['iterations']} iterations; "
                              f"verify {'ok' if ok else 'FAILED'} (shared machine)"))
        t0 = time.perf_counter()
        q = bonnbot_opt.plan(fly, solver="lagrange", time_limit_s=2.0)  # the budget: what gap fits in it
        t_q = time.perf_counter() - t0
        ok = bonnbot_opt.verify(fly, q).ok
        rows.append(Row(TOPIC, f"lagrange joint within time_limit_s=2, seed {seed}", q.stats["gap_pct"], "%",
                        target="gap <= 1 %", ok=ok and q.stats["gap_pct"] <= 1.0,
                        extra=f"sprayed {q.sprayed}, bound {q.stats['bound_count']}, {q.stats['iterations']} "
                              f"iterations, status {q.status}, whole plan() {t_q:.2f} s (the final re-plan runs "
                              f"after the limit), verify {'ok' if ok else 'FAILED'}"))
    return rows


def _online(length_m: float) -> list[Row]:
    import bonnbot_opt.sim.simulator as sim_mod
    from bonnbot_opt.sim.fields import make_field
    from bonnbot_opt.sim.metrics import run_metrics
    from bonnbot_opt.sim.platform import load_config
    from bonnbot_opt.sim.simulator import simulate

    joint = sim_mod.crossing_joint_plan
    out = {}
    for name, ps, warm in (("rest", 0.0, False), ("cold", 1.0, False), ("routes", 1.0, True), ("warm", 1.0, True)):
        cfg = load_config(None, {"density": 40, "heads": 4, "field.length": length_m, "run.bound": False,
                                 "model": "kinematic", "pass_speed": ps, "pass_levels": 2, "seed": 31})
        fld = make_field(cfg.field, tuple(cfg.platform.stroke), 31)
        if name == "routes":  # the warm start from the routes only (no multipliers): the controller's
            sim_mod.crossing_joint_plan = lambda inst, w=None, mu=None: joint(inst, w, None)  # type: ignore[assignment]
        try:
            out[name] = run_metrics(simulate(cfg, fld, warm_start=warm))
        finally:
            sim_mod.crossing_joint_plan = joint
    p95 = {k: m["plan_time_p95_s"] * 1e3 for k, m in out.items()}
    loss = {k: m["loss_pct"] for k, m in out.items()}
    return [Row(TOPIC, f"online per-frame plan p95, {length_m:g} m × 3 rows λ=40 H=4, 1 m/s, warm start", p95["warm"],
                "ms", baseline=p95["rest"], baseline_name="rest-to-rest per frame", ratio=p95["rest"] / p95["warm"],
                target="< 20 ms", ok=p95["warm"] < 20.0,
                extra=f"cold lagrange per frame p95 {p95['cold']:.1f} ms, routes-only warm {p95['routes']:.1f} ms; "
                      f"loss warm (with μ) {loss['warm']:.1f} %, routes-only {loss['routes']:.1f} %, cold "
                      f"{loss['cold']:.1f} %, rest-to-rest {loss['rest']:.1f} %; {out['warm']['plan_frames']} solves "
                      "(shared machine)")]


def run(quick: bool = False) -> list[Row]:
    return [_agreement(100 if quick else 1000), *_per_head(5.0 if quick else 20.0),
            *_lagrange(5.0 if quick else 20.0, (11,) if quick else (12, 13, 14)), *_online(5.0 if quick else 20.0)]
