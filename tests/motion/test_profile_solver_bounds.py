"""What the QP profile solver keeps between calls is bounded by design (DESIGN §17, "Long runs"): every step count a
move can have is in :func:`move_sizes` (built before a control loop starts), the solved-move cache keeps its bound
over many distinct moves, and a soak on the simulated clock builds no QP problem after its start."""

from __future__ import annotations

import numpy as np

from bonnbot_opt.control.config import ControllerConfig
from bonnbot_opt.formulations.profile_problem import (
    ProfileProblem,
    Target,
    move_grid,
    move_sizes,
    moves,
    window_rows,
)
from bonnbot_opt.model import AxisLimits
from bonnbot_opt.motion.profile_solver import ProfileSolver
from bonnbot_opt.sim.soak import run_soak


def test_every_move_a_problem_can_have_is_one_of_the_warm_up_sizes_and_rows():
    """Moves of every duration, from none (a second target at the same place and time) to longer than ``max_steps``
    steps, for a few spray times and caps: the grid's step count is in ``move_sizes`` and its relaxation's rows are
    the ones ``warm_up`` builds for it."""
    rng = np.random.default_rng(23)
    ax = AxisLimits()
    for spray, cap in ((0.011, 64), (0.015, 64), (0.0, 64), (0.02, 30)):
        sizes = set(move_sizes(spray, max_steps=cap))
        w = int(np.ceil(spray / 0.005 - 1e-9)) if spray > 1e-12 else 0
        seen = set()
        for gap in [0.0, 1e-4, *rng.uniform(0.0, 0.7, 300)]:
            y = float(rng.uniform(ax.stroke_lo, ax.stroke_hi))
            pr = ProfileProblem(0.0, y, (Target(0.1, y), Target(0.1 + spray + gap, float(rng.uniform(0.0, 1.2)))),
                                ax, spray, max_steps=cap)
            for mv in moves(pr):
                g = move_grid(pr, mv)
                if g.n == 0:
                    continue
                seen.add(g.n)
                assert g.n in sizes, (spray, cap, gap, g.n, sorted(sizes))
                ww = min(w, g.n - 1)
                assert window_rows(g) == (tuple(range(g.n - ww - 1, g.n)), (g.n - 1,))
        assert min(sizes) in seen and max(sizes) in seen  # a move in no time; one past the cap


def test_the_solved_move_cache_keeps_its_bound_over_many_distinct_moves():
    """600 distinct moves (a target at a new place each time): the cache holds at most its 256 (the default, chosen
    from the soak's hit rate: ``DEFAULT_CACHE_SIZE``) and no QP problem is built after the warm-up."""
    ax = AxisLimits()
    spray = 0.015
    solver = ProfileSolver(budget_s=None)
    solver.warm_up(move_sizes(spray), a_ref=float(ax.a_max or 10.0))
    built = solver.held()["structures"]
    for k in range(600):
        y = ax.stroke_lo + (ax.stroke_hi - ax.stroke_lo) * (k + 0.5) / 600
        prof = solver.solve(ProfileProblem(0.0, ax.stroke_lo, (Target(0.8 + 0.1 * (k % 7), y),), ax, spray))
        assert prof.method == "qp", prof.reason
    held = solver.held()
    assert held["solutions"] <= 256 and solver.counters["qp_solves"] >= 600
    assert held["structures"] == built and held["late_structures"] == 0


def test_a_soak_on_the_simulated_clock_builds_every_qp_problem_before_its_first_row():
    """A fixed-seed soak with QP profiles: the problems are all built (and solved once) at start-up, so the
    count is the same in every row and is the warm-up's; the cache stays within its bound."""
    res = run_soak(duration_s=24.0, row_s=6.0, density=20.0, profile_method="qp", seed=3)
    built = [r["buffers"]["qp_structures"] for r in res.rows]
    late = [r["buffers"]["qp_late_structures"] for r in res.rows]
    assert len(built) == 4 and res.weeds > 100
    assert built == [len(move_sizes(ControllerConfig().plan_spray_time))] * 4, built  # no crossings: one per size
    assert late == [0] * 4, late
    assert max(r["buffers"]["qp_solutions"] for r in res.rows) <= 256
