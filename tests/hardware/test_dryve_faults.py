"""Every injected fault gives its typed error; reconnect and resume after each (127.0.0.1 only)."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest
from dryve_helpers import FAST_HOME, Profile, make_axis

from bonnbot_opt.hardware.dryve import (
    Axis,
    DriveFaultError,
    DryveConnectionError,
    DryveError,
    DryveTimeoutError,
    EmulatorThread,
    FollowingError,
    GatewayExceptionError,
    NotEnabledError,
    ProtocolError,
    Segment,
    State,
    od,
    protocol,
)
from bonnbot_opt.hardware.dryve.od import ObjectDef


def test_drive_fault_during_move_stops_it_and_reset_resumes(axis: Axis, emu: EmulatorThread) -> None:
    axis.move_to(1.2, 1.0, 10.0, wait=False)
    time.sleep(0.15)
    emu.trigger_fault(0, 0x2310)
    with pytest.raises(DriveFaultError) as info:
        axis.wait_target_reached(2.0)
    assert not isinstance(info.value, FollowingError)
    assert info.value.error_code == 0x2310 and info.value.statusword & 0x08
    st = axis.state()
    assert st.fault and st.state is State.FAULT and st.error_code == 0x2310
    time.sleep(0.15)  # the fault reaction ramps 1 m/s down at 10 m/s² (6085h)
    p_stop = emu.position(0)
    assert p_stop < 0.6  # stopped long before the target
    time.sleep(0.05)
    assert emu.position(0) == pytest.approx(p_stop, abs=1e-6)
    with pytest.raises(DriveFaultError):
        axis.move_to(1.0, 1.0, 10.0)
    with pytest.raises(DriveFaultError):
        axis.enable()
    st = axis.fault_reset()
    assert st.state is State.SWITCH_ON_DISABLED and not st.fault
    axis.enable()
    axis.move_to(1.0, 5.0, 10.0)
    assert axis.position() == pytest.approx(1.0, abs=1e-5)


def test_persistent_fault_survives_reset(axis: Axis, emu: EmulatorThread) -> None:
    emu.trigger_fault(0, 0x5000, persistent=True)
    with pytest.raises(DriveFaultError, match="persists"):
        axis.fault_reset(timeout_s=0.2)
    emu.clear_fault(0)
    assert not axis.fault_reset().fault


def test_following_error(axis: Axis, emu: EmulatorThread) -> None:
    emu.inject_following_error(0, 0.003)  # inside the 10 mm window: no fault, decays
    time.sleep(0.05)
    assert not axis.state().fault
    axis.move_to(0.6, 2.0, 10.0, wait=False)
    time.sleep(0.1)
    emu.inject_following_error(0, 0.05)
    with pytest.raises(FollowingError) as info:
        axis.wait_target_reached(2.0)
    assert isinstance(info.value, DriveFaultError) and info.value.error_code == 0x8611
    assert axis.state().following_error
    axis.fault_reset()
    axis.enable()
    axis.move_to(0.6, 2.0, 10.0)
    assert axis.position() == pytest.approx(0.6, abs=1e-5)


def test_fault_during_follow_ends_it_with_the_error(axis: Axis, emu: EmulatorThread) -> None:
    segs = [Segment(0.0, 0.3, 1.0, 10.0), Segment(0.5, 0.6, 1.0, 10.0)]
    handle = axis.follow(Profile(np.zeros(1), np.zeros(1), segs), wait=False)
    time.sleep(0.1)
    emu.trigger_fault(0)
    with pytest.raises(DriveFaultError):
        handle.wait(3.0)
    assert handle.done() and isinstance(handle.error, DriveFaultError)


def test_late_answers_time_out_then_recover(axis: Axis, emu: EmulatorThread) -> None:
    slow = make_axis(emu, timeout_s=0.1)
    assert slow.statusword() & 0x04
    emu.set_delay(0, 0.3)
    t0 = time.monotonic()
    with pytest.raises(DryveTimeoutError):
        slow.statusword()
    assert time.monotonic() - t0 < 0.25
    assert isinstance(DryveTimeoutError("x"), TimeoutError)
    emu.set_delay(0, 0.05)  # late, but within the timeout of `axis` (1 s)
    t0 = time.monotonic()
    assert axis.position() == pytest.approx(0.0, abs=1e-5)
    assert time.monotonic() - t0 >= 0.04
    emu.set_delay(0, 0.0)
    time.sleep(0.35)  # the answer to the timed-out request is discarded with its socket
    assert slow.statusword() & 0x04  # reconnected, transaction ids in step
    assert slow.transport.stats["timeouts"] == 1 and slow.transport.stats["connects"] == 2
    slow.close()


def test_delay_for_a_count_of_answers(emu: EmulatorThread) -> None:
    ax = make_axis(emu, timeout_s=0.1, retries=0)
    emu.set_delay(0, 0.2, count=1)
    with pytest.raises(DryveTimeoutError):
        ax.statusword()
    assert ax.statusword() >= 0  # only one answer was late
    ax.close()


def test_dropped_connection_reconnects_transparently(axis: Axis, emu: EmulatorThread) -> None:
    before = axis.transport.stats["connects"]
    emu.drop_connections(0)
    time.sleep(0.02)
    assert axis.position() == pytest.approx(0.0, abs=1e-5)
    axis.move_to(0.4, 5.0, 10.0)
    assert axis.transport.stats["connects"] == before + 1
    # dropped while the request is in flight: the (idempotent) request is sent again
    emu.drop_connections(0, at_next_request=True)
    axis.move_to(0.2, 5.0, 10.0)
    assert axis.position() == pytest.approx(0.2, abs=1e-5)
    assert axis.transport.stats["connects"] == before + 2


def test_dropped_connection_without_retry_and_refused_reconnect(axis: Axis, emu: EmulatorThread) -> None:
    no_retry = make_axis(emu, retries=0)
    no_retry.statusword()
    emu.drop_connections(0, at_next_request=True)
    with pytest.raises(DryveConnectionError):
        no_retry.statusword()
    emu.drop_connections(0, refuse_s=0.3)
    time.sleep(0.02)
    with pytest.raises(DryveConnectionError):
        axis.statusword()
    assert isinstance(DryveConnectionError("x"), ConnectionError)
    time.sleep(0.35)
    assert axis.state().enabled  # the drive kept its state across the outage
    no_retry.close()


def test_nothing_listening_is_a_connection_error() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # bound, not listening: connections are refused
        with Axis("127.0.0.1", port, connect_timeout_s=0.5) as ax, pytest.raises(DryveConnectionError):
            ax.enable()


def test_remote_input_di7(axis: Axis, emu: EmulatorThread) -> None:
    emu.set_remote(0, False)
    st = axis.state()
    assert not st.remote and st.state is State.SWITCH_ON_DISABLED
    with pytest.raises(NotEnabledError, match="DI7"):
        axis.move_to(0.5, 1.0, 5.0)
    with pytest.raises(NotEnabledError, match="DI7"):
        axis.enable()
    emu.set_remote(0, True)
    axis.enable()
    axis.move_to(0.5, 5.0, 10.0)
    axis.move_to(1.0, 1.0, 10.0, wait=False)
    time.sleep(0.1)
    emu.set_remote(0, False)  # DI7 drops during a move: the axis stops
    with pytest.raises(NotEnabledError):
        axis.wait_target_reached(2.0)
    assert emu.position(0) < 0.8


def test_not_enabled(emu: EmulatorThread) -> None:
    with make_axis(emu, require_homed=False) as ax:
        with pytest.raises(NotEnabledError, match="enable"):
            ax.move_to(0.1, 1.0, 1.0)
        ax.enable()
        ax.move_to(0.1, 1.0, 10.0)  # allowed without homing when require_homed=False


def test_gateway_exceptions_are_typed(emu: EmulatorThread) -> None:
    with make_axis(emu) as ax:
        with pytest.raises(GatewayExceptionError) as info:
            ax.read(ObjectDef(0x5FFF, 0, "no such object", 2, False, "ro"))
        assert info.value.code == 0x02 and info.value.index == 0x5FFF
        with pytest.raises(GatewayExceptionError) as info:
            ax.write(ObjectDef(0x6041, 0, "statusword (forced writable)", 2, False, "rw"), 0)
        assert info.value.code == 0x01
        with pytest.raises(GatewayExceptionError) as info:
            ax.write(od.MODES_OF_OPERATION, 7)
        assert info.value.code == 0x03
        assert ax.statusword() >= 0  # the connection carries on


class _BadGateway(threading.Thread):
    """A loopback server answering each request with ``reply(request)``."""

    def __init__(self, reply) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(1)
        self.port = self.sock.getsockname()[1]
        self.reply = reply

    def run(self) -> None:
        try:
            conn, _ = self.sock.accept()
        except OSError:
            return
        with conn:
            while True:
                try:
                    data = conn.recv(64)
                    if not data:
                        return
                    conn.sendall(self.reply(data))
                except OSError:
                    return

    def close(self) -> None:
        self.sock.close()


@pytest.mark.parametrize(
    "reply",
    [
        lambda req: bytes([req[0] ^ 1, req[1]]) + req[2:] + b"\x00\x00",  # wrong transaction id
        lambda req: req[:2] + b"\x00\x01" + req[4:],  # protocol id 1
        lambda req: req[:4] + b"\x00\x02\x01\x03",  # a "read holding registers" answer
        lambda req: protocol.Telegram(
            int.from_bytes(req[:2], "big"), req[6], False, 0x6064, 0, 2, b"\x00\x00"
        ).encode(),  # answer for another object
    ],
)
def test_mismatched_or_malformed_answers_are_protocol_errors(reply) -> None:
    server = _BadGateway(reply)
    server.start()
    try:
        ax = Axis("127.0.0.1", server.port, timeout_s=0.5, retries=0)
        with pytest.raises(ProtocolError):
            ax.statusword()
        ax.close()
    finally:
        server.close()


def test_every_error_is_a_dryve_error() -> None:
    for cls in (
        DriveFaultError,
        DryveConnectionError,
        DryveTimeoutError,
        FollowingError,
        GatewayExceptionError,
        NotEnabledError,
        ProtocolError,
    ):
        assert issubclass(cls, DryveError)
    assert "illegal data address" in str(GatewayExceptionError(2, index=0x6041, subindex=0))


def test_home_after_fault_reset(emu: EmulatorThread) -> None:
    with make_axis(emu) as ax:
        ax.enable()
        emu.trigger_fault(0)
        with pytest.raises(DriveFaultError):
            ax.home(**FAST_HOME)
        ax.fault_reset()
        ax.enable()
        ax.home(**FAST_HOME)
        assert ax.homed
