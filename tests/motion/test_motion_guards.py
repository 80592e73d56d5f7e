"""The controller's small judges on their own: the following-error rule, the speed from the poses, and when the
watchdog records a hold or a trip."""

from __future__ import annotations

import math

import pytest

from bonnbot_opt.control.following_guard import FollowingGuard
from bonnbot_opt.control.speed_estimate import SpeedEstimate


def test_a_deviation_trips_only_once_it_persists_and_a_return_restarts_the_timer():
    g = FollowingGuard(2, trip_m=0.1, persist_s=0.5, rest_s=0.1)
    assert g.check(0, 0.0, 0.25, 0.1, at_rest=False) is None  # 15 cm off mid-move: not yet
    assert g.check(0, 0.49, 0.25, 0.1, at_rest=False) is None
    assert g.check(0, 0.6, 0.15, 0.1, at_rest=False) is None  # back within 10 cm: the timer restarts
    assert g.check(0, 0.7, 0.25, 0.1, at_rest=False) is None
    why = g.check(0, 1.2, 0.25, 0.1, at_rest=False)
    assert why is not None and why.startswith("axis 0: following error") and "500 ms" in why
    assert g.check(1, 1.2, 0.25, 0.1, at_rest=False) is None  # per head


def test_off_a_commanded_rest_trips_sooner_and_reset_forgets():
    g = FollowingGuard(1, trip_m=0.1, persist_s=0.5, rest_s=0.1)
    assert g.check(0, 0.0, 0.3, 0.1, at_rest=True) is None
    why = g.check(0, 0.1, 0.3, 0.1, at_rest=True)
    assert why is not None and "at rest" in why and "200 mm off" in why
    g.reset()
    assert g.check(0, 0.15, 0.3, 0.1, at_rest=True) is None  # a fresh timer


def _drive(est: SpeedEstimate, speed: float, t_end: float, dt: float = 0.05, yaw: float = 0.3) -> None:
    t = 0.0
    while t <= t_end + 1e-9:
        est.remember(t, (speed * t * math.cos(yaw), speed * t * math.sin(yaw), yaw))
        t = round(t + dt, 9)


def test_the_speed_along_the_heading_is_the_median_of_the_window_robust_to_one_bad_pose():
    est = SpeedEstimate(window_s=0.5, flag_ratio=0.2)
    assert est.estimate() is None
    _drive(est, 0.4, 2.0)
    assert est.estimate() == pytest.approx(0.4)
    est.remember(2.05, (5.0, 0.0, 0.3))  # one wild pose
    assert est.estimate() == pytest.approx(0.4)


def test_a_disagreement_is_flagged_once_until_the_poses_agree_again():
    est = SpeedEstimate(window_s=0.5, flag_ratio=0.2)
    _drive(est, 0.38, 1.0)
    first = est.for_cycle(None, configured=0.5)
    assert first.source == "estimated" and first.speed == pytest.approx(0.38) and first.newly_flagged
    assert first.note is not None and "configured 0.500 m/s" in first.note
    again = est.for_cycle(None, configured=0.5)
    assert again.note is not None and not again.newly_flagged
    given = est.for_cycle(0.39, configured=0.5)  # a measured speed the poses agree with: nothing to say
    assert (given.source, given.speed, given.note) == ("given", 0.39, None)
    assert SpeedEstimate(0.5, 0.2).for_cycle(None, configured=0.5).source == "configured"


class _RecordingValves:
    """A valve bank stand-in that notes the clock when opens became refused."""

    def __init__(self, clock) -> None:  # noqa: ANN001
        self.clock, self.inhibited_at, self.permit = clock, None, None

    def inhibit(self, reason: str) -> None:
        if self.inhibited_at is None:
            self.inhibited_at = self.clock()

    def stop(self) -> None:
        pass

    def release(self) -> None:
        self.inhibited_at = None


@pytest.mark.parametrize("callback", ["on_hold", "on_trip"])
def test_a_hold_or_trip_is_timed_after_the_valves_refuse_opens(callback: str) -> None:
    """The campaign counts an open after a hold's (or trip's) recorded time as an opening after the valves closed:
    so the time is taken once opens are refused, never before (a scheduled open issued between the two would
    be charged as one; issue 23's campaign found one such)."""
    import itertools

    from bonnbot_opt.control.config import ControllerConfig
    from bonnbot_opt.control.watchdog import DriveWatchdog

    ticks = itertools.count()
    clock = lambda: float(next(ticks))  # noqa: E731 - every reading a later instant
    valves = _RecordingValves(clock)
    wd = DriveWatchdog([], valves, [], ControllerConfig(), clock=clock, threaded=False,  # type: ignore[arg-type]
                       running=lambda: True)
    getattr(wd, callback)("axis 0: no answer")
    t = wd.holds[-1][0] if callback == "on_hold" else wd.book("axis 0: no answer", clock())[0]
    assert valves.inhibited_at is not None and t > valves.inhibited_at
