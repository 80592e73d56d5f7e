"""Following a profile on a dryve D1 axis: the handle of a running follow, the checks of a profile against the
axis, and the two runners — profile position (pp, mode 1: one set-point per segment, on the segment's start
time) and cyclic synchronous position (csp, mode 8: 607Ah every period). What a profile may be is
:mod:`.setpoints`' and :mod:`.axis`' module docstring; :meth:`.axis.Axis.follow` is the API that picks the mode,
cancels the follow before it and starts the runner here (in its thread, or in a background one).

The runners write on the axis under its lock, through its set-point and state checks (the one rule of who
writes the controlword stays the :class:`~.axis.Axis`'s); times are ``time.monotonic()`` seconds, positions m.
"""

from __future__ import annotations

import logging
import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from bonnbot_opt.errors import InvalidInputError

from . import od
from .errors import MotionTimeoutError
from .setpoints import Segment, segment_of

if TYPE_CHECKING:
    from .axis import Axis

log = logging.getLogger(__name__)

#: The interpreter's switch interval (s) once a csp stream runs: a woken csp writer waits at most about this long
#: for the interpreter (Python's default is 5 ms; the process-wide setting is lowered, never raised).
CSP_SWITCH_INTERVAL_S = 0.0005


@dataclass
class FollowHandle:
    """A running (or finished) :meth:`~.axis.Axis.follow`.

    ``commands`` lists ``(time.monotonic() when sent, target m)`` for every set-point sent.
    """

    mode: str
    t0: float
    t_end: float
    commands: list[tuple[float, float]] = field(default_factory=list)
    error: BaseException | None = None
    _cancel: threading.Event = field(default_factory=threading.Event)
    _finished: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    def done(self) -> bool:
        return self._finished.is_set()

    @property
    def cancelled(self) -> bool:
        return self._cancel.is_set()

    def cancel(self, wait: bool = True, timeout_s: float = 2.0) -> None:
        """Stop sending set-points (the axis finishes the one it has; use ``Axis.halt`` to stop it)."""
        self._cancel.set()
        if wait and self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)

    def wait(self, timeout_s: float | None = None) -> None:
        """Block until done; re-raise the error that ended the follow, if any."""
        if not self._finished.wait(timeout_s):
            raise MotionTimeoutError(f"follow not finished within {timeout_s} s")
        if self.error is not None:
            raise self.error


def pp_segments(axis: Axis, segments_raw: Sequence[Any]) -> list[Segment]:
    """The profile's set-points as :class:`~.setpoints.Segment` s in time order, each target inside the axis's
    stroke and with finite start, ``v_mps > 0`` and ``a_mps2 > 0`` (one-line :class:`InvalidInputError`)."""
    if not segments_raw:
        raise InvalidInputError("profile.segments", "profile-position mode needs segments")
    segs = sorted((segment_of(s) for s in segments_raw), key=lambda s: s.t_start_s)
    for i, s in enumerate(segs):
        axis._check_target(s.p_target_m, f"profile.segments[{i}].p_target_m")
        if not (s.v_mps > 0 and s.a_mps2 > 0 and math.isfinite(s.t_start_s)):
            raise InvalidInputError(
                f"profile.segments[{i}]",
                "needs finite t_start_s, v_mps > 0, a_mps2 > 0 (inf: drive max)",
            )
    return segs


def csp_samples(axis: Axis, t_raw: Any, p_raw: Any, t0: float, period_s: float,
                start_tolerance_m: float) -> tuple[Any, Any]:
    """``(t, p)`` as float arrays (s from ``t0``, m), checked: 1-d, equal length, finite, ``t`` increasing, inside
    the stroke, ``period_s`` a whole number of ms in 1..255, and starting within ``start_tolerance_m`` of where the
    axis is now."""
    import numpy as np

    t = np.asarray(t_raw, dtype=float)
    p = np.asarray(p_raw, dtype=float)
    if t.ndim != 1 or p.shape != t.shape or t.size < 1:
        raise InvalidInputError("profile", "needs 1-d arrays .t and .p of equal length")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
        raise InvalidInputError("profile", ".t and .p must be finite")
    if t.size > 1 and np.any(np.diff(t) <= 0):
        raise InvalidInputError("profile.t", "must be strictly increasing")
    for i in (int(np.argmin(p)), int(np.argmax(p))):
        axis._check_target(float(p[i]), f"profile.p[{i}]")
    ms = period_s * 1000.0
    if not (1 <= round(ms) <= 255 and abs(ms - round(ms)) < 1e-6):
        raise InvalidInputError("period_s", f"must be a whole number of ms in 1..255, got {period_s}")
    # the axis answers at some instant of the read's round trip: compare with the profile over that interval (a
    # moving axis, re-sent mid-move, must not be judged against the profile at another instant; DESIGN §15)
    t_before = max(0.0, time.monotonic() - t0)
    p_now = axis.position()
    t_after = max(t_before, time.monotonic() - t0)
    inside = p[(t > t_before) & (t < t_after)]
    ends = np.interp([t_before, t_after], t, p)
    lo, hi = float(min(ends.min(), inside.min(initial=np.inf))), float(max(ends.max(), inside.max(initial=-np.inf)))
    if max(lo - p_now, p_now - hi) > start_tolerance_m:
        p_first = float(ends[0]) if abs(ends[0] - p_now) <= abs(ends[1] - p_now) else float(ends[1])
        raise InvalidInputError(
            "profile.p", f"starts at {p_first:.4f} m but the axis is at {p_now:.4f} m"
        )
    return t, p


def launch(handle: FollowHandle, body: Callable[[], None], name: str, wait: bool) -> None:
    """Run ``body`` for ``handle``: here (``wait``) or in a daemon thread; an error it raises is kept in
    ``handle.error`` (for :meth:`FollowHandle.wait`) and logged, and the handle is marked finished either way."""

    def runner() -> None:
        try:
            body()
        except BaseException as exc:  # recorded for handle.wait()
            handle.error = exc
            log.warning("%s: follow ended: %s", name, exc)
        finally:
            handle._finished.set()

    if wait:
        runner()
        return
    thread = threading.Thread(target=runner, name=f"follow-{name}", daemon=True)
    handle._thread = thread
    thread.start()


def sleep_until(axis: Axis, t_target: float, handle: FollowHandle, check_every_s: float = 0.05) -> bool:
    """Sleep until ``t_target`` (monotonic), checking the drive every ``check_every_s``.

    Returns False if the follow was cancelled meanwhile."""
    last_check = time.monotonic()
    while True:
        now = time.monotonic()
        remaining = t_target - now
        if handle.cancelled:
            return False
        if remaining <= 0:
            return True
        if now - last_check >= check_every_s and remaining > 0.01:
            with axis._lock:
                axis._check_ready(axis.statusword(), motion=False)
            last_check = time.monotonic()
            continue
        handle._cancel.wait(min(remaining, check_every_s))


def run_pp(axis: Axis, handle: FollowHandle, segs: list[Segment]) -> None:
    """Profile position: each segment's set-point at ``t0 + t_start_s``, then wait for target reached."""
    # segments whose successor has already started are history (t0 in the past: a replan)
    now_rel = time.monotonic() - handle.t0
    first = max([i for i, s in enumerate(segs) if s.t_start_s <= now_rel], default=0)
    kin = (1, 1, 1)
    for seg in segs[first:]:
        if not sleep_until(axis, handle.t0 + seg.t_start_s, handle):
            return
        target_u = axis.units.to_units(seg.p_target_m)
        with axis._lock:
            if handle.cancelled:
                return
            kin = axis._move(target_u, seg.v_mps, seg.a_mps2, seg.a_mps2, immediate=True)
        handle.commands.append((time.monotonic(), seg.p_target_m))
    # budget: the longest possible move over the stroke at the last segment's limits
    span = 1.5 if axis.stroke_m is None else axis.stroke_m[1] - axis.stroke_m[0]
    axis.wait_target_reached(axis._duration_budget(span, *kin), cancel=handle._cancel)


def run_csp(axis: Axis, handle: FollowHandle, t: Any, p: Any, period_s: float) -> None:
    """Cyclic synchronous position: 607Ah = p(t + period) every ``period_s`` (60C2h set to it; ``t`` the write's own
    instant), then wait for target reached."""
    import numpy as np

    if sys.getswitchinterval() > CSP_SWITCH_INTERVAL_S:
        # a busy thread (the planner, the emulator) holds the interpreter for up to the switch interval (5 ms by
        # default) before a woken writer runs: half a 10 ms period late is a 50 % speed error for that period
        sys.setswitchinterval(CSP_SWITCH_INTERVAL_S)
    with axis._lock:
        sw = axis.statusword()
        axis._check_ready(sw)
        axis._write_cached(od.INTERPOLATION_PERIOD_VALUE, round(period_s * 1000))
        axis._write_cached(od.INTERPOLATION_PERIOD_INDEX, -3)
        axis._ensure_mode(od.MODE_CYCLIC_SYNC_POSITION)
    t_last = float(t[-1])
    k = max(0, math.ceil((time.monotonic() - handle.t0) / period_s))
    last_check = time.monotonic()
    while True:
        if not sleep_until(axis, handle.t0 + k * period_s, handle, check_every_s=1e9):
            return
        with axis._lock:
            # the set-point for one period after the write's own instant, not the period's: a write woken late
            # (a loaded machine, another thread holding the interpreter) keeps the drive on the profile instead of
            # a period behind it (a late index-based target is a speed error of lateness/period; DESIGN §15)
            target = float(np.interp(time.monotonic() - handle.t0 + period_s, t, p))
            axis.write(od.TARGET_POSITION, axis.units.to_units(target))
            if time.monotonic() - last_check > 0.05:
                axis._check_ready(axis.statusword(), motion=False)
                last_check = time.monotonic()
        handle.commands.append((time.monotonic(), target))
        if k * period_s >= t_last:
            break
        # skip the periods already missed (late wake-up on a loaded machine)
        k = max(k + 1, math.floor((time.monotonic() - handle.t0) / period_s))
    axis.wait_target_reached(1.0 + 10 * period_s, cancel=handle._cancel)
