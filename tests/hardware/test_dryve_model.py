"""The emulator's drive model stepped with explicit time (deterministic, no sockets, no sleeping)."""

from __future__ import annotations

import pytest

from bonnbot_opt.hardware.dryve import cia402
from bonnbot_opt.hardware.dryve import od as o
from bonnbot_opt.hardware.dryve.cia402 import State
from bonnbot_opt.hardware.dryve.drive_model import ERROR_CODE_FOLLOWING, AxisConfig, DriveModel
from bonnbot_opt.hardware.dryve.protocol import ExceptionCode, TelegramError
from bonnbot_opt.hardware.dryve.trajectory import rest_to_rest_duration

R = 1e-5  # m per unit


def w(m: DriveModel, obj: o.ObjectDef, value: int, now: float) -> None:
    m.write(obj.index, obj.subindex, o.encode_value(obj, value), now)


def r(m: DriveModel, obj: o.ObjectDef, now: float) -> int:
    return o.decode_value(obj, m.read(obj.index, obj.subindex, obj.size, now))


def enabled_homed(now: float = 0.0, **cfg: object) -> DriveModel:
    m = DriveModel(AxisConfig(**cfg), now)  # type: ignore[arg-type]
    for cw in (0x06, 0x07, 0x0F):
        w(m, o.CONTROLWORD, cw, now)
    w(m, o.MODES_OF_OPERATION, o.MODE_HOMING, now)
    w(m, o.HOMING_METHOD, 37, now)  # home on the current position
    w(m, o.CONTROLWORD, 0x1F, now)
    w(m, o.CONTROLWORD, 0x0F, now)
    w(m, o.MODES_OF_OPERATION, o.MODE_PROFILE_POSITION, now)
    return m


def setpoint(m: DriveModel, p_m: float, v: float, a: float, now: float, cw_extra: int = 0x20) -> None:
    w(m, o.TARGET_POSITION, round(p_m / R), now)
    w(m, o.PROFILE_VELOCITY, round(v / R), now)
    w(m, o.PROFILE_ACCELERATION, round(a / R), now)
    w(m, o.PROFILE_DECELERATION, round(a / R), now)
    w(m, o.CONTROLWORD, 0x1F | cw_extra, now)
    w(m, o.CONTROLWORD, 0x0F | cw_extra, now)


def test_boot_and_bring_up() -> None:
    m = DriveModel(AxisConfig(), 0.0)
    assert cia402.decode_state(r(m, o.STATUSWORD, 0.0)) is State.SWITCH_ON_DISABLED
    w(m, o.CONTROLWORD, 0x07, 0.0)  # switch on from "switch on disabled" is not a transition
    assert m.state is State.SWITCH_ON_DISABLED
    w(m, o.CONTROLWORD, 0x06, 0.0)
    assert r(m, o.STATUSWORD, 0.0) & 0x6F == 0x21
    w(m, o.CONTROLWORD, 0x07, 0.0)
    assert r(m, o.STATUSWORD, 0.0) & 0x6F == 0x23
    w(m, o.CONTROLWORD, 0x0F, 0.0)
    sw = r(m, o.STATUSWORD, 0.0)
    assert sw == 0x0627  # the igus sample's "operation enabled": remote + target reached
    w(m, o.CONTROLWORD, 0x06, 0.0)
    assert m.state is State.READY_TO_SWITCH_ON


def test_profile_position_move_is_trapezoidal() -> None:
    m = enabled_homed()
    setpoint(m, 0.5, 1.0, 4.0, 1.0)
    sw = r(m, o.STATUSWORD, 1.0)
    assert not sw & cia402.SW_TARGET_REACHED
    duration = rest_to_rest_duration(0.5, 1.0, 4.0)
    mid = r(m, o.POSITION_ACTUAL, 1.0 + duration / 2) * R
    assert mid == pytest.approx(0.25, abs=1e-4)
    assert r(m, o.VELOCITY_ACTUAL, 1.0 + duration / 2) * R == pytest.approx(1.0, abs=1e-4)
    assert r(m, o.POSITION_ACTUAL, 1.0 + duration + 1e-3) * R == pytest.approx(0.5, abs=1e-5)
    assert r(m, o.STATUSWORD, 1.0 + duration + 1e-3) & cia402.SW_TARGET_REACHED


def test_setpoint_handshake_and_buffer() -> None:
    m = enabled_homed()
    w(m, o.TARGET_POSITION, 20000, 0.0)
    w(m, o.CONTROLWORD, 0x1F, 0.0)  # bit 5 = 0: not immediate
    assert r(m, o.STATUSWORD, 0.0) & cia402.SW_SETPOINT_ACK
    w(m, o.CONTROLWORD, 0x0F, 0.0)
    assert not r(m, o.STATUSWORD, 0.0) & cia402.SW_SETPOINT_ACK
    w(m, o.TARGET_POSITION, 40000, 0.01)
    w(m, o.CONTROLWORD, 0x1F, 0.01)  # queued behind the running move
    w(m, o.CONTROLWORD, 0x0F, 0.01)
    assert r(m, o.STATUSWORD, 0.01) & cia402.SW_SETPOINT_ACK  # buffer busy until the first move ends
    end = rest_to_rest_duration(0.2, 0.1, 1.0) + rest_to_rest_duration(0.2, 0.1, 1.0) + 0.02
    assert r(m, o.POSITION_ACTUAL, end) == 40000
    assert not r(m, o.STATUSWORD, end) & cia402.SW_SETPOINT_ACK


def test_halt_stops_and_release_resumes() -> None:
    m = enabled_homed()
    setpoint(m, 1.0, 1.0, 10.0, 0.0)
    w(m, o.CONTROLWORD, 0x12F & ~0x10, 0.3)  # halt
    stopped = r(m, o.POSITION_ACTUAL, 1.0)
    assert stopped * R == pytest.approx(0.3 - 0.05 + 0.05, abs=0.01)  # 0.3 m reached at 0.35 s, stop 5 cm
    assert r(m, o.STATUSWORD, 1.0) & cia402.SW_TARGET_REACHED  # halted: velocity 0
    w(m, o.CONTROLWORD, 0x2F, 1.0)  # release
    assert r(m, o.POSITION_ACTUAL, 3.0) == 100000


def test_fault_stops_motion_and_reset() -> None:
    m = enabled_homed()
    setpoint(m, 1.0, 1.0, 10.0, 0.0)
    m.fault(0.3, 0x2310)
    sw = r(m, o.STATUSWORD, 0.3)
    assert sw & cia402.SW_FAULT and cia402.decode_state(sw) is State.FAULT
    assert r(m, o.ERROR_CODE, 0.3) == 0x2310
    p_stop = r(m, o.POSITION_ACTUAL, 2.0)
    assert p_stop < 40000
    w(m, o.CONTROLWORD, 0x80, 2.0)
    assert m.state is State.SWITCH_ON_DISABLED and r(m, o.ERROR_CODE, 2.0) == 0


def test_following_error_faults_beyond_window() -> None:
    m = enabled_homed(following_error_window_m=0.01)
    m.inject_following_error(0.0, 0.002)
    assert m.state is State.OPERATION_ENABLED
    m.inject_following_error(0.1, 0.05)
    sw = r(m, o.STATUSWORD, 0.1)
    assert m.state is State.FAULT and sw & cia402.SW_FOLLOWING_ERROR
    assert r(m, o.ERROR_CODE, 0.1) == ERROR_CODE_FOLLOWING


def test_remote_off_blocks_enable() -> None:
    m = enabled_homed()
    m.set_remote(0.0, False)
    assert m.state is State.SWITCH_ON_DISABLED
    assert not r(m, o.STATUSWORD, 0.0) & cia402.SW_REMOTE
    for cw in (0x06, 0x07, 0x0F):
        w(m, o.CONTROLWORD, cw, 0.0)
    assert m.state is State.SWITCHED_ON  # cannot enter operation enabled without DI7
    m.set_remote(0.0, True)
    w(m, o.CONTROLWORD, 0x0F, 0.0)
    assert m.state is State.OPERATION_ENABLED


def test_cyclic_synchronous_interpolates_over_the_period() -> None:
    m = enabled_homed()
    w(m, o.MODES_OF_OPERATION, o.MODE_CYCLIC_SYNC_POSITION, 0.0)
    w(m, o.TARGET_POSITION, 100, 0.0)  # 1 mm in one 10 ms period
    assert r(m, o.POSITION_ACTUAL, 0.005) == 50
    assert r(m, o.POSITION_ACTUAL, 0.011) == 100


def test_homing_to_switch_and_limits() -> None:
    m = DriveModel(AxisConfig(initial_position_m=0.2), 0.0)
    for cw in (0x06, 0x07, 0x0F):
        w(m, o.CONTROLWORD, cw, 0.0)
    assert r(m, o.POSITION_ACTUAL, 0.0) == 0  # incremental: reads 0 at power-up
    w(m, o.MODES_OF_OPERATION, o.MODE_HOMING, 0.0)
    w(m, o.HOMING_SPEED_SWITCH, 50000, 0.0)
    w(m, o.HOMING_ACCELERATION, 500000, 0.0)
    w(m, o.CONTROLWORD, 0x1F, 0.0)
    assert not r(m, o.HOMING_STATUS, 0.0) & 1
    t_end = rest_to_rest_duration(0.2, 0.5, 5.0) + 0.01
    sw = r(m, o.STATUSWORD, t_end)
    assert sw & cia402.SW_HOMING_ATTAINED and sw & cia402.SW_TARGET_REACHED
    assert r(m, o.HOMING_STATUS, t_end) & 1 and r(m, o.POSITION_ACTUAL, t_end) == 0
    w(m, o.MODES_OF_OPERATION, o.MODE_PROFILE_POSITION, t_end)
    w(m, o.CONTROLWORD, 0x0F, t_end)
    setpoint(m, 2.0, 5.0, 10.0, t_end)  # beyond 607Bh: clamped, internal limit bit
    assert r(m, o.STATUSWORD, t_end) & cia402.SW_INTERNAL_LIMIT
    assert r(m, o.POSITION_ACTUAL, t_end + 2.0) == 130000


def test_object_access_errors() -> None:
    m = DriveModel(AxisConfig(), 0.0)
    with pytest.raises(TelegramError) as e:
        m.read(0x1234, 0, 2, 0.0)
    assert e.value.code == ExceptionCode.ILLEGAL_DATA_ADDRESS
    with pytest.raises(TelegramError) as e:
        m.write(0x6041, 0, b"\x00\x00", 0.0)
    assert e.value.code == ExceptionCode.ILLEGAL_FUNCTION
    with pytest.raises(TelegramError) as e:
        m.write(0x6040, 0, b"\x00\x00\x00\x00", 0.0)
    assert e.value.code == ExceptionCode.ILLEGAL_DATA_VALUE
    with pytest.raises(TelegramError) as e:
        m.read(0x6041, 0, 4, 0.0)
    assert e.value.code == ExceptionCode.ILLEGAL_DATA_VALUE
    with pytest.raises(TelegramError) as e:
        m.write(0x6060, 0, b"\x07", 0.0)  # mode 7 (interpolated position) not supported
    assert e.value.code == ExceptionCode.ILLEGAL_DATA_VALUE
    with pytest.raises(TelegramError) as e:
        m.write(0x6081, 0, b"\x00\x00\x00\x00", 0.0)
    assert e.value.code == ExceptionCode.ILLEGAL_DATA_VALUE
