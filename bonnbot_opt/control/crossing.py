"""Fly-through in the controller (DESIGN §15, §9): which targets a cycle commits, and where a head rests after them.

A head that crosses a weed at ``v != 0`` leaves its window moving; the planner starts every head from rest
(``Head(y, t_free)``), so the controller never leaves a head's committed motion ending in motion:

* :func:`commit_count`: the targets whose move starts within the commit horizon, and after a committed crossing
  the targets after it, up to the next stop or the route's end (whose profile brakes to rest after a last
  crossing). The committed motion thus always ends at rest, and the next cycle plans from there;
* :func:`rest_after`: that rest, ``(clock s, m)`` — a stop's ``(t_end, y)``, or the brake's end after a last
  crossing — for :class:`~bonnbot_opt.control.head_state.Commitment`'s ``t_rest``/``y_rest``.

A crossing's spray is never re-timed (its nozzle is over the weed at the window's middle only): its commitment is
``fixed``. Profile position stops at each set-point, so ``pass_speed > 0`` needs ``axis_mode="csp"``
(:func:`check_mode`, called by :class:`~bonnbot_opt.control.config.ControllerConfig`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.formulations.axis_profile import AxisProfile
from bonnbot_opt.solvers.lagrange import warm_start_option

#: The joint solver of a cycle with ``pass_speed > 0`` when none is configured: ``lagrange`` from the previous
#: cycle's routes (its warm start: a few exact per-head re-plans, milliseconds; the MILP the planner would pick
#: below 40 candidates takes seconds, DESIGN §15).
CYCLE_CROSSING_SOLVER = "lagrange"


def cycle_solver(config: Any, last_plan: Any, last_ids: Sequence[Any], ids: Sequence[Any]) -> dict[str, Any]:
    """``solver`` and ``solver_options`` (keyword arguments of :func:`bonnbot_opt.plan`) for one cycle's plan under
    ``config`` (a :class:`~bonnbot_opt.control.config.ControllerConfig`): its solver, or the planner's default,
    except joint planning with ``pass_speed > 0`` and no solver configured: :data:`CYCLE_CROSSING_SOLVER`
    warm-started from ``last_plan`` (the previous cycle's plan, its weeds named by their index into ``last_ids``,
    map ids), translated to this cycle's names (indices into ``ids``); weeds no longer pending drop out."""
    if config.solver is not None or config.assign != "joint" or config.pass_speed <= 0:
        return {"solver": config.solver}
    now = {tid: k for k, tid in enumerate(ids)}
    routes: dict[Any, list[int]] = {}
    for r in (last_plan.routes if last_plan is not None else ()):
        routes[r.head] = [now[last_ids[int(w)]] for w in r.weeds if last_ids[int(w)] in now]
    return {"solver": CYCLE_CROSSING_SOLVER, "solver_options": {"warm_start": warm_start_option(routes)}}


def check_mode(pass_speed: float, axis_mode: str, retime_margin_s: float) -> None:
    """Refuse, in one line naming ``pass_speed``, what cannot cross a weed at speed: profile-position drives (they
    stop at every set-point) and re-timing margins (a crossing nozzle is over its weed only mid-window)."""
    if pass_speed > 0 and axis_mode != "csp":
        raise InvalidInputError("pass_speed", f"> 0 needs axis_mode 'csp' (profile position stops at each "
                                f"set-point, it cannot cross a weed at speed), got axis_mode {axis_mode!r}")
    if pass_speed > 0 and retime_margin_s > 0:
        raise InvalidInputError("pass_speed", "> 0 needs retime_margin_s = 0 (a crossing nozzle is over its weed "
                                f"only at the window's middle: its spray cannot move), got {retime_margin_s} s")


def commit_count(prof: AxisProfile, horizon: float) -> int:
    """How many of ``prof``'s targets (clock times) to commit: those whose move starts before ``horizon`` (s), then
    every one after a committed crossing, up to and including the next stop (or the route's last target)."""
    n = 0
    for mv in prof.moves:
        if mv.t_start >= horizon and (n == 0 or prof.moves[n - 1].v_to == 0.0):
            break
        n += 1
    return n


def rest_after(prof: AxisProfile, k: int) -> tuple[float | None, float | None]:
    """``(t_rest, y_rest)`` (clock s, m): where the head rests after target ``k`` of ``prof`` when that target is a
    crossing at the route's end (the end of its brake: the profile's last sample); ``(None, None)`` for a stop (it
    rests at its target from its window's end) or a crossing with a move after it (it does not rest)."""
    if prof.moves[k].v_to == 0.0 or k + 1 < len(prof.moves):
        return None, None
    return float(prof.t[-1]), float(prof.p[-1])


__all__ = ["CYCLE_CROSSING_SOLVER", "check_mode", "commit_count", "cycle_solver", "rest_after"]
