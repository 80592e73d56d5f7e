"""Driver ↔ emulator over real TCP sockets on 127.0.0.1: bring-up, homing, moves, profiles, unit ids."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from dryve_helpers import FAST_HOME, Profile, make_axis, position_at, raw_exchange

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.formulations.axis_profile import ProfileSegment
from bonnbot_opt.hardware.dryve import (
    Axis,
    EmulatorThread,
    NotHomedError,
    Segment,
    State,
    cia402,
    od,
    protocol,
    run_in_thread,
)
from bonnbot_opt.hardware.dryve.trajectory import rest_to_rest_duration


def test_bring_up_walks_the_state_machine(emu: EmulatorThread) -> None:
    with make_axis(emu) as ax:
        st0 = ax.state()
        assert st0.state is State.SWITCH_ON_DISABLED and st0.remote and not st0.homed
        st = ax.enable()
        assert st.state is State.OPERATION_ENABLED and st.enabled and not st.fault
        assert ax.read(od.FEED_CONSTANT_FEED) == 20000 and ax.read(od.FEED_CONSTANT_REVS) == 1
        assert ax.stroke_m == pytest.approx((0.0, 1.3))
        ax.disable()
        assert ax.state().state is State.READY_TO_SWITCH_ON
        assert ax.enable().enabled  # again from "ready to switch on"


def test_motion_needs_homing_then_homes(emu: EmulatorThread) -> None:
    with make_axis(emu) as ax:
        ax.enable()
        with pytest.raises(NotHomedError):
            ax.move_to(0.5, 1.0, 5.0)
        ax.home(**FAST_HOME)
        st = ax.state()
        assert (
            st.homed and st.mode == od.MODE_PROFILE_POSITION and st.position_m == pytest.approx(0.0, abs=1e-5)
        )
        assert ax.read(od.HOMING_STATUS) & od.HOMED_BIT
        assert emu.position(0) == pytest.approx(0.0, abs=1e-5)
    # a new connection (a restarted controller) learns that the drive is homed
    with make_axis(emu) as ax2:
        ax2.enable()
        assert ax2.homed
        ax2.move_to(0.01, 1.0, 5.0)


def test_moves_reach_targets_within_limits(axis: Axis, emu: EmulatorThread) -> None:
    t_start = time.monotonic()
    for target, v, a in ((0.8, 5.0, 10.0), (0.2, 2.0, 8.0), (1.3, 5.0, 10.0), (0.65, 1.0, 10.0)):
        t0 = time.monotonic()
        axis.move_to(target, v, a)
        elapsed = time.monotonic() - t0
        assert axis.position() == pytest.approx(target, abs=1e-5)
        st = axis.state()
        assert st.target_reached and st.velocity_mps == pytest.approx(0.0, abs=1e-6)
        assert elapsed >= 0.9 * rest_to_rest_duration(abs(target - 0.65), v, a) or target == 0.8
    t, p = emu.trace(0, since=t_start)
    assert len(t) > 100
    dt = np.diff(t)
    ok = dt > 5e-4
    v = np.diff(p)[ok] / dt[ok]
    assert np.max(np.abs(v)) <= 5.0 * 1.02  # never faster than 6081h allowed
    assert p.min() >= -1e-9 and p.max() <= 1.3 + 1e-9


def test_infinite_limits_mean_the_drive_maximum(axis: Axis, emu: EmulatorThread) -> None:
    # the paper's model (a_max = null) hands over inf: the drive moves at 607Fh / 60C5h
    t0 = time.monotonic()
    axis.move_to(1.0, float("inf"), float("inf"))
    assert axis.position() == pytest.approx(1.0, abs=1e-5)
    assert axis.read(od.PROFILE_VELOCITY) == 500000 and axis.read(od.PROFILE_ACCELERATION) == 1000000
    assert time.monotonic() - t0 >= 0.9 * rest_to_rest_duration(1.0, 5.0, 10.0)
    axis.follow(Profile(np.zeros(1), np.zeros(1), [Segment(0.0, 0.5, float("inf"), float("inf"))]))
    assert axis.position() == pytest.approx(0.5, abs=1e-5)


def test_move_validation(axis: Axis) -> None:
    with pytest.raises(InvalidInputError, match="stroke"):
        axis.move_to(1.5, 1.0, 1.0)
    with pytest.raises(InvalidInputError):
        axis.move_to(0.5, 0.0, 1.0)
    with pytest.raises(InvalidInputError):
        axis.move_to(float("nan"), 1.0, 1.0)


def test_move_without_wait_then_halt(axis: Axis, emu: EmulatorThread) -> None:
    axis.move_to(1.2, 1.0, 10.0, wait=False)
    time.sleep(0.2)
    axis.halt(wait=True)
    p_halt = axis.position()
    assert 0.05 < p_halt < 1.0
    time.sleep(0.1)
    assert axis.position() == pytest.approx(p_halt, abs=1e-5)  # stays halted
    axis.move_to(0.1, 5.0, 10.0)  # a new set-point clears the halt bit
    assert axis.position() == pytest.approx(0.1, abs=1e-5)


def test_halt_with_its_own_deceleration_brakes_harder(axis: Axis, emu: EmulatorThread) -> None:
    """A set-point with a gentle 1 m/s² deceleration, halted at 20 m/s²: the axis stops within v²/(2·20) (plus the
    poll interval), not the v²/(2·1) of the set-point's own deceleration."""
    axis.move_to(1.2, 1.0, 10.0, d_mps2=1.0, wait=False)
    time.sleep(0.15)  # at about 1 m/s (10 m/s² for 0.1 s), 0.1 m travelled
    p0 = axis.position()
    axis.halt(wait=True, deceleration_mps2=20.0)
    stop = axis.position() - p0
    assert 0.0 < stop < 1.0**2 / (2 * 20.0) + 0.04, stop  # v²/2d = 2.5 cm (+ one 20 ms poll at 1 m/s)
    with pytest.raises(ValueError, match="deceleration_mps2"):
        axis.halt(deceleration_mps2=0.0)


def test_follow_segments_hits_every_target_at_its_time(axis: Axis, emu: EmulatorThread) -> None:
    # a feasible route: each segment starts ~70 ms after the previous target is reached
    targets = [(0.0, 0.20), (0.35, 0.45), (0.75, 0.15), (1.20, 0.50), (1.65, 0.30)]
    v, a = 5.0, 10.0
    segments = [Segment(ts, p, v, a) for ts, p in targets]
    t0 = time.monotonic() + 0.05
    handle = axis.follow(Profile(np.zeros(1), np.zeros(1), segments), t0=t0)
    assert handle.done() and handle.error is None and len(handle.commands) == len(segments)
    time.sleep(0.06)  # let the trace cover the last target's hold
    t, p = emu.trace(0, since=t0 - 0.01)
    prev, checked = 0.0, 0
    for i, (ts, target) in enumerate(targets):
        t_cmd = handle.commands[i][0]
        assert t_cmd >= t0 + ts - 1e-3  # never early
        arrival = t_cmd + rest_to_rest_duration(abs(target - prev), v, a)
        t_next = handle.commands[i + 1][0] if i + 1 < len(targets) else arrival + 0.05
        prev = target
        if t_next < arrival + 0.01:
            continue  # this machine was too slow to keep the schedule: nothing to check
        # the nozzle sits on the target from its arrival until the next set-point
        hold = np.linspace(arrival + 0.003, t_next, 20)
        assert np.max(np.abs(np.interp(hold, t, p) - target)) < 1e-3, f"segment {i}"
        assert position_at(t, p, arrival + 0.005) == pytest.approx(target, abs=1e-3)
        checked += 1
    assert checked >= 3
    assert axis.position() == pytest.approx(0.30, abs=1e-5)


def test_follow_accepts_tuples_arrays_and_any_set_point(axis: Axis) -> None:
    """Set-points are four numbers or any object with the SetPoint protocol's attributes (the planner's
    ProfileSegment is one); an object of another shape is refused in one line, not guessed at."""

    class Seg:  # a SetPoint of its own kind
        def __init__(self, t_start_s: float, p_target_m: float) -> None:
            self.t_start_s, self.p_target_m, self.v_mps, self.a_mps2 = t_start_s, p_target_m, 5.0, 10.0

    class OtherNames:
        def __init__(self) -> None:
            self.t_start, self.p_target, self.v, self.a = 0.0, 0.4, 5.0, 10.0

    prof = Profile(np.zeros(1), np.zeros(1), [(0.0, 0.3, 5.0, 10.0), Seg(0.4, 0.5)])
    axis.follow(prof)
    assert axis.position() == pytest.approx(0.5, abs=1e-5)
    planned = ProfileSegment(0.0, 0.45, 5.0, 10.0)
    axis.follow(Profile(np.zeros(1), np.zeros(1), [planned]))
    assert axis.position() == pytest.approx(0.45, abs=1e-5)
    with pytest.raises(InvalidInputError, match="SetPoint"):
        axis.follow(Profile(np.zeros(1), np.zeros(1), [OtherNames()]))
    rows = np.array([[0.0, 0.2, 5.0, 10.0], [0.35, 0.25, 5.0, 10.0]])  # an (n, 4) array
    axis.follow(Profile(np.zeros(1), np.zeros(1), rows))  # type: ignore[arg-type]
    assert axis.position() == pytest.approx(0.25, abs=1e-5)
    with pytest.raises(InvalidInputError):
        axis.follow(Profile(np.zeros(1), np.zeros(1), [(0.0, 0.2)]))
    with pytest.raises(InvalidInputError):
        axis.follow(Profile(np.zeros(1), np.zeros(1), [(0.0, 2.0, 5.0, 10.0)]))  # beyond the stroke


def test_follow_with_t0_in_the_past_skips_history(axis: Axis) -> None:
    segs = [Segment(0.0, 0.9, 5.0, 10.0), Segment(0.5, 0.3, 5.0, 10.0), Segment(0.9, 0.4, 5.0, 10.0)]
    handle = axis.follow(Profile(np.zeros(1), np.zeros(1), segs), t0=time.monotonic() - 0.6)
    assert [p for _t, p in handle.commands] == [0.3, 0.4]
    assert axis.position() == pytest.approx(0.4, abs=1e-5)


def test_follow_cyclic_synchronous_tracks_samples(axis: Axis, emu: EmulatorThread) -> None:
    axis.move_to(0.2, 5.0, 10.0)
    ts = np.linspace(0.0, 1.0, 201)
    ps = 0.2 + 0.3 * (1 - np.cos(np.pi * ts)) / 2  # 0.2 → 0.5 m, peak 0.47 m/s
    t0 = time.monotonic() + 0.05
    handle = axis.follow(Profile(ts, ps), t0=t0, period_s=0.01)
    assert handle.mode == "csp" and len(handle.commands) > 20
    t, p = emu.trace(0, since=t0)
    # the drive's position follows p(t) (interpolated one period ahead) within a few mm
    inside = (t >= t0) & (t <= t0 + 1.0)
    err = np.abs(p[inside] - np.interp(t[inside] - t0, ts, ps))
    assert np.median(err) < 2e-3 and np.max(err) < 0.02
    assert axis.position() == pytest.approx(0.5, abs=1e-4)
    axis.move_to(0.3, 5.0, 10.0)  # back to profile position mode
    assert axis.position() == pytest.approx(0.3, abs=1e-5)


def test_a_late_csp_write_sends_the_set_point_of_its_own_instant(axis: Axis, emu: EmulatorThread,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """A csp writer woken late (every third period 6 ms late here) sends p(its own instant + period), not the late
    period's p((k + 1)·period): at 1 m/s the latter is 6 mm behind the profile, a 60 % speed error for the period
    (DESIGN §15). A csp stream also lowers the interpreter's switch interval, so a busy thread lets the writer run."""
    import sys

    from bonnbot_opt.hardware.dryve import follow

    wakes = [0]
    real_sleep_until = follow.sleep_until

    def late_sleep_until(ax: Axis, t_target: float, handle: object, check_every_s: float = 0.05) -> bool:
        wakes[0] += 1
        return real_sleep_until(ax, t_target + (0.006 if wakes[0] % 3 == 0 else 0.0), handle, check_every_s)

    monkeypatch.setattr(follow, "sleep_until", late_sleep_until)
    before = sys.getswitchinterval()
    try:
        axis.move_to(0.2, 5.0, 10.0)
        ts = np.array([0.0, 0.05, 0.35, 0.4])
        ps = np.array([0.2, 0.2, 0.5, 0.5])  # 1 m/s from 0.05 to 0.35 s
        t0 = time.monotonic() + 0.05
        handle = axis.follow(Profile(ts, ps), t0=t0, period_s=0.01)
        assert sys.getswitchinterval() <= follow.CSP_SWITCH_INTERVAL_S
    finally:
        sys.setswitchinterval(before)
    sent = np.array([(t - t0, p) for t, p in handle.commands if 0.06 <= t - t0 <= 0.33])
    behind = np.interp(sent[:, 0] + 0.01, ts, ps) - sent[:, 1]  # m behind p(sent + period); the write's round trip
    assert len(sent) >= 15
    assert float(np.quantile(behind, 0.8)) < 3e-3, behind  # index-based: a third of the writes 6 mm behind


def test_follow_csp_must_start_at_the_axis(axis: Axis) -> None:
    with pytest.raises(InvalidInputError, match="starts at"):
        axis.follow(Profile(np.array([0.0, 1.0]), np.array([0.5, 0.6])))


def test_follow_in_background_is_cancelled_by_halt(axis: Axis, emu: EmulatorThread) -> None:
    segments = [Segment(0.0, 0.3, 2.0, 10.0), Segment(0.5, 1.2, 0.5, 10.0), Segment(5.0, 0.1, 2.0, 10.0)]
    handle = axis.follow(Profile(np.zeros(1), np.zeros(1), segments), wait=False)
    time.sleep(0.8)
    assert not handle.done()
    axis.halt(wait=True)
    assert handle.done() and handle.cancelled and len(handle.commands) == 2
    p = axis.position()
    assert 0.3 < p < 1.2
    time.sleep(0.1)
    assert axis.position() == pytest.approx(p, abs=1e-5)


def test_unit_ids_0_and_1_and_others_are_answered(emu: EmulatorThread) -> None:
    port = emu.ports[0]
    for unit in (0, 1, 17, 255):
        ans = raw_exchange(port, protocol.read_request(0x4242, unit, 0x6041, 0, 2).encode())
        assert ans[:2] == b"\x42\x42" and ans[6] == unit and ans[7] == 0x2B and len(ans) == 21
    for unit in (0, 1):
        with Axis(emu.host, port, unit_id=unit) as ax:
            assert ax.enable().enabled


def test_four_axes_on_four_listeners(emu4: EmulatorThread) -> None:
    assert len(set(emu4.ports)) == 4
    axes = [make_axis(emu4, k) for k in range(4)]
    targets = [0.2, 0.5, 0.9, 1.2]

    def run(k: int) -> None:
        axes[k].enable()
        axes[k].home(**FAST_HOME)
        axes[k].move_to(targets[k], 5.0, 10.0)

    threads = [threading.Thread(target=run, args=(k,)) for k in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(20)
    for k in range(4):
        assert axes[k].position() == pytest.approx(targets[k], abs=1e-5)
        assert emu4.position(k) == pytest.approx(targets[k], abs=1e-5)
        axes[k].close()


def test_consecutive_ports_from_a_base_port() -> None:
    import socket

    for _ in range(10):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base > 65000:
            continue
        try:
            emu = run_in_thread(axes=3, port=base)
            with emu as e:
                assert e.ports == [base, base + 1, base + 2]
                with Axis(e.host, base + 2) as ax:
                    assert cia402.decode_state(ax.statusword()) is State.SWITCH_ON_DISABLED
            return
        except OSError:
            continue
    pytest.skip("no free run of 3 consecutive ports on 127.0.0.1")


def test_state_snapshot(axis: Axis) -> None:
    axis.move_to(0.25, 5.0, 10.0)
    st = axis.state()
    assert st.state is State.OPERATION_ENABLED and st.mode == 1 and st.homed and st.remote
    assert st.target_reached and not st.fault and not st.following_error and st.error_code is None
    assert st.position_m == pytest.approx(0.25, abs=1e-5)
    assert "operation enabled" in str(st)
