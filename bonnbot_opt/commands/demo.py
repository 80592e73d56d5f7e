"""``bonnbot-opt demo``: the main job on built-in defaults (what ``make demo`` runs).

Until the simulator lands it generates one instance and prints every solver's answer and time side by
side, each plan checked by the independent verifier.
"""

from __future__ import annotations

import argparse
import json
import sys

from bonnbot_opt.commands._common import add_format_argument, format_table


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the main job on built-in defaults")
    p.add_argument("--weeds", type=int, default=10)
    p.add_argument("--heads", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    add_format_argument(p)
    p.set_defaults(func=_demo)


def solver_comparison(n_weeds: int, n_heads: int, seed: int) -> list[dict]:
    """Every exact solver on one random instance (joint and per-head), with times and verification."""
    import bonnbot_opt
    from bonnbot_opt.generate import random_instance
    from bonnbot_opt.solvers import available_solvers

    rows = []
    for model in ("paper", "kinematic"):
        inst = random_instance(n_weeds, n_heads, 40.0, model, seed)
        for info in available_solvers():
            cases = [("joint", None)] if info.joint or n_heads == 1 else []
            cases += [(a, None) for a in ("distance", "static", "dynamic")] if info.route else []
            for assign, _ in cases:
                try:
                    plan = bonnbot_opt.plan(inst, assign=assign, solver=info.name)
                except bonnbot_opt.SolverLimitError as exc:
                    rows.append({"model": model, "assign": assign, "solver": info.name, "note": str(exc)})
                    continue
                ok = bonnbot_opt.verify(inst, plan).ok
                rows.append({"model": model, "assign": assign, "solver": info.name, "sprayed": plan.sprayed,
                             "weeds": n_weeds, "cost_m2": round(plan.cost, 9), "travel_m": round(plan.travel, 6),
                             "time_ms": plan.solve_time_s * 1e3, "verified": ok})
    return rows


def _demo(args: argparse.Namespace) -> int:
    rows = solver_comparison(args.weeds, args.heads, args.seed)
    rows.sort(key=lambda r: (r["model"], r["assign"] != "joint", r["assign"]))
    if args.format == "json":
        print(json.dumps({"results": rows}, indent=2))
    else:
        sys.stdout.write(format_table(rows, ["model", "assign", "solver", "sprayed", "weeds", "cost_m2", "travel_m",
                                             "time_ms", "verified"]))
    return 0
