"""The profile QP off the controller's interpreter: a persistent worker process holding the warm solver.

:class:`ProfileWorker` is a :class:`~bonnbot_opt.motion.profile_solver.ProfileSolver` whose QPs are solved by a
spawned child process that keeps its own warm :class:`~bonnbot_opt.motion.profile_solver.ProfileSolver`: the
controller sends the :class:`~bonnbot_opt.formulations.profile_problem.ProfileProblem` over a pipe and waits for the
:class:`~bonnbot_opt.formulations.axis_profile.AxisProfile` (or the QP's reason for having none). The QP (CasADi/OSQP,
C code that holds the interpreter's lock for milliseconds) then runs on another interpreter, and waiting on the pipe
releases the lock, so the csp writers' threads run meanwhile (results.md, "The csp writer's timing").

The budget is the same as the in-process solver's: the request carries its deadline (``time.monotonic()``, one clock
for both processes), the child solves until then (its QP's own budget rule) and skips a request it reads after it (so
that late requests do not pile up behind each other), and the parent waits ``budget_s + margin_s``; an answer later
than that is not used — the analytic profile is, its reason naming the worker's silence — and is dropped when it
comes. Fail closed: a worker that is gone (killed, crashed)
makes :meth:`ProfileWorker.solve` call ``on_dead(reason)`` once (the controller's ``trip``: valves closed, axes
halted) and raise :class:`ProfileWorkerError` naming its pid and exit code; no profile is made after that.
"""

from __future__ import annotations

import itertools
import logging
import multiprocessing
import threading
import time
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from typing import Any

from bonnbot_opt.errors import BonnbotError
from bonnbot_opt.formulations.axis_profile import AxisProfile
from bonnbot_opt.formulations.profile_problem import ProfileProblem
from bonnbot_opt.motion.analytic import analytic_profile
from bonnbot_opt.motion.profile_solver import ProfileSolver
from bonnbot_opt.solvers.profile_qp import DEFAULT_BACKEND, DEFAULT_BUDGET_S

log = logging.getLogger(__name__)

#: How much longer than the budget (s) the parent waits for an answer: the pipe's round trip and the pickling.
DEFAULT_MARGIN_S = 0.003


class ProfileWorkerError(BonnbotError):
    """The profile worker process is gone (or never started); its pid and exit code say which."""


def _serve(conn: Connection, backend: str, budget_s: float | None) -> None:
    """The child: one warm solver; answers ``(id, kind, args, kwargs)`` with ``(id, "ok" | "error", value)``."""
    solver = ProfileSolver(backend, budget_s=budget_s)
    conn.send((0, "ok", "ready"))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        if msg is None:
            return
        rid, kind, args, kw = msg
        try:
            if kind == "solve_qp":
                deadline = kw.pop("deadline")  # time.monotonic() s (one clock for both processes) or None
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:  # read after its caller gave up: not solved (no backlog)
                    value: Any = "profile worker: the request expired before the worker read it"
                else:
                    value = solver.solve_qp(*args, **{**kw, "budget_s": left})
            elif kind == "warm_up":
                solver.warm_up(*args, **kw)
                value = None
            elif kind == "counters":
                value = dict(solver.counters)
            elif kind == "held":
                value = solver.held()
            else:
                raise ValueError(f"unknown request {kind!r}")
            conn.send((rid, "ok", value))
        except Exception as exc:
            conn.send((rid, "error", f"{type(exc).__name__}: {exc}"))


class ProfileWorker(ProfileSolver):
    """A :class:`ProfileSolver` (same answers, same fallback and budget) whose QPs a child process solves.

    ``backend``, ``budget_s``: the child's solver's; ``margin_s``: the wait beyond the budget (s);
    ``start_timeout_s``: how long the child may take to start (it imports CasADi); ``on_dead(reason)``: called once
    when the worker is found gone (the controller's ``trip``). Use :meth:`close` (or ``with``) to stop the child."""

    def __init__(self, backend: str = DEFAULT_BACKEND, *, budget_s: float | None = DEFAULT_BUDGET_S,
                 margin_s: float = DEFAULT_MARGIN_S, start_timeout_s: float = 120.0,
                 on_dead: Callable[[str], Any] | None = None) -> None:
        super().__init__(backend, budget_s=budget_s, cache_size=0, rescue=None)  # validates; solves nothing here
        self.margin_s = float(margin_s)
        self.on_dead = on_dead
        self._ids = itertools.count(1)
        self._pipe_lock = threading.Lock()
        self._dead_reported = False
        ctx = multiprocessing.get_context("spawn")
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, backend, budget_s), name="profile-worker", daemon=True)
        self._proc.start()
        child.close()
        self._conn: Connection | None = parent
        #: Requests answered too late: their answers are read and dropped.
        self.late = 0
        if self._wait(0, start_timeout_s) is _LATE:
            self.close()
            raise ProfileWorkerError(f"the profile worker (pid {self.pid}) did not start within {start_timeout_s:g} s")

    @property
    def pid(self) -> int:
        return int(self._proc.pid or 0)

    @property
    def alive(self) -> bool:
        return self._conn is not None and bool(self._proc.is_alive())

    def _gone(self) -> ProfileWorkerError:
        self._proc.join(0.5)
        why = f"the profile worker (pid {self.pid}) is gone (exit code {self._proc.exitcode}): no profile is made"
        if not self._dead_reported:
            self._dead_reported = True
            log.error(why)
            if self.on_dead is not None:
                self.on_dead(why)
        return ProfileWorkerError(why)

    def _wait(self, rid: int, timeout_s: float | None) -> Any:
        """The answer to request ``rid`` (answers to earlier, late requests are dropped); ``_LATE`` when none came
        within ``timeout_s``."""
        assert self._conn is not None
        deadline = None if timeout_s is None else time.perf_counter() + timeout_s
        while True:
            left = None if deadline is None else max(0.0, deadline - time.perf_counter())
            try:
                if not self._conn.poll(left):
                    return _LATE
                got, status, value = self._conn.recv()
            except (EOFError, OSError) as exc:
                raise self._gone() from exc
            if got != rid:
                continue  # a late answer to an earlier request
            if status != "ok":
                raise ProfileWorkerError(f"profile worker: {value}")
            return value

    def _request(self, kind: str, args: tuple[Any, ...], kw: dict[str, Any], timeout_s: float | None) -> Any:
        with self._pipe_lock:
            if not self.alive:
                raise self._gone()
            rid = next(self._ids)
            try:
                assert self._conn is not None
                self._conn.send((rid, kind, args, kw))
            except (OSError, ValueError) as exc:
                raise self._gone() from exc
            value = self._wait(rid, timeout_s)
            if value is _LATE:
                self.late += 1
                if not self._proc.is_alive():
                    raise self._gone()
            return value

    def solve_qp(self, problem: ProfileProblem, *, budget_s: float | None = -1.0,
                 defer_after: float | None = None, defer_budget_s: float = 0.0) -> AxisProfile | str:
        """:meth:`~bonnbot_opt.solvers.profile_qp.QPProfileSolver.solve_qp` in the child; waits ``budget + margin_s``
        (``None``: unlimited) and says so when no answer came by then."""
        budget = self.budget_s if budget_s == -1.0 else budget_s
        wait = None if budget is None else budget + self.margin_s
        deadline = None if budget is None else time.monotonic() + budget  # the child solves until then, or skips
        value = self._request("solve_qp", (problem,),
                              {"deadline": deadline, "defer_after": defer_after, "defer_budget_s": defer_budget_s},
                              wait)
        if value is _LATE:
            return f"profile worker: no answer within its budget ({1e3 * (wait or 0.0):.1f} ms)"
        return value  # type: ignore[no-any-return]

    def solve(self, problem: ProfileProblem, *, budget_s: float | None = -1.0,
              defer_after: float | None = None, defer_budget_s: float = 0.0) -> AxisProfile:
        """As :meth:`ProfileSolver.solve`: the worker's QP profile, else the analytic fallback with the reason."""
        t_clock = time.perf_counter()
        res = self.solve_qp(problem, budget_s=budget_s, defer_after=defer_after, defer_budget_s=defer_budget_s)
        if isinstance(res, AxisProfile):
            return res
        self.counters["fallbacks"] += 1
        fb = analytic_profile(problem, res)
        fb.backend = self.backend
        fb.solve_time_s = time.perf_counter() - t_clock
        return fb

    def warm_up(self, sizes: Sequence[int], control: str = "acceleration", a_ref: float = 10.0,
                spray_steps: int = 3, *, crossing: bool = False) -> None:
        """The child's solver builds these problems (blocking; minutes at most)."""
        self._request("warm_up", (list(sizes), control, a_ref, spray_steps), {"crossing": crossing}, 300.0)

    def worker_counters(self) -> dict[str, int]:
        """The child's solver's counters (QP solves, cache hits, ...)."""
        value = self._request("counters", (), {}, 10.0)
        return {} if value is _LATE else dict(value)

    def held(self) -> dict[str, int]:
        """What the child's solver keeps (:meth:`~bonnbot_opt.solvers.profile_qp.QPProfileSolver.held`)."""
        value = self._request("held", (), {}, 10.0)
        return {} if value is _LATE else dict(value)

    def close(self) -> None:
        """Stop the child (idempotent)."""
        with self._pipe_lock:
            if self._conn is not None:
                try:
                    self._conn.send(None)
                except (OSError, ValueError):
                    pass
                self._proc.join(5.0)
                if self._proc.is_alive():
                    self._proc.terminate()
                    self._proc.join(5.0)
                self._conn.close()
                self._conn = None

    def kill(self) -> None:
        """Kill the child at once (SIGKILL; tests)."""
        self._proc.kill()
        self._proc.join(5.0)

    def __enter__(self) -> ProfileWorker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


#: "No answer in time" (distinct from any answer the child can send).
_LATE: Any = object()
