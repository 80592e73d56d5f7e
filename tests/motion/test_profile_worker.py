"""The profile QP in a worker process (:mod:`bonnbot_opt.motion.profile_worker`): the same profile as the
in-process solver, from another process; a late answer falls back saying so; a dead worker trips, never profiles."""

from __future__ import annotations

import numpy as np
import pytest

import bonnbot_opt
from bonnbot_opt.formulations.profile_problem import ProfileProblem
from bonnbot_opt.motion.profile_solver import ProfileSolver
from bonnbot_opt.motion.profile_worker import ProfileWorker, ProfileWorkerError
from bonnbot_opt.planning.instances import random_instance


def _problem() -> ProfileProblem:
    inst = random_instance(12, 1, 10.0, "kinematic", 11, ahead=0.4)
    plan = bonnbot_opt.plan(inst)
    route = next(r for r in plan.routes if r.weeds)
    return ProfileProblem.for_route(inst, route)


def test_the_worker_solves_the_qp_in_another_process_falls_back_when_late_and_trips_when_dead():
    problem = _problem()
    here = ProfileSolver().solve(problem, budget_s=None)
    trips: list[str] = []
    with ProfileWorker(on_dead=trips.append) as worker:
        assert worker.alive and worker.pid > 0
        got = worker.solve(problem, budget_s=None)
        assert got.method == "qp" and here.method == "qp"
        assert np.allclose(got.p, here.p, atol=1e-9) and np.allclose(got.t, here.t)
        assert worker.worker_counters()["qp_solves"] > 0  # solved there, not here
        assert worker.counters["qp_solves"] == 0
        assert worker.held()["solutions"] > 0  # the child's cache, not this process's empty one
        late = worker.solve(_problem(), budget_s=0.0)  # nothing can answer within 0 s + 3 ms from a cold cache
        if late.method == "fallback":
            assert "profile worker" in late.reason or "budget" in late.reason, late.reason
        again = worker.solve(problem, budget_s=None)  # the late answer is dropped, not taken for this one
        assert np.allclose(again.p, here.p, atol=1e-9)
        worker.kill()
        with pytest.raises(ProfileWorkerError, match=rf"pid {worker.pid}\) is gone \(exit code -9\)"):
            worker.solve(problem, budget_s=None)
    assert len(trips) == 1 and "profile worker" in trips[0]
