"""Gateway telegram, object dictionary, units, CiA 402 decoding, trapezoid planner (no sockets)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bonnbot_opt.hardware.dryve import cia402, od, protocol
from bonnbot_opt.hardware.dryve.cia402 import State
from bonnbot_opt.hardware.dryve.errors import GatewayExceptionError, ProtocolError
from bonnbot_opt.hardware.dryve.protocol import ExceptionCode, Telegram, TelegramError
from bonnbot_opt.hardware.dryve.trajectory import plan_move, rest_to_rest_duration

HYP = settings(deadline=None, database=None, derandomize=True, max_examples=200)

# The igus manual's / sample program's telegrams ("RX/TX telegram example"), byte for byte.
IGUS_READ_STATUSWORD = bytes([0, 0, 0, 0, 0, 13, 0, 43, 13, 0, 0, 0, 96, 65, 0, 0, 0, 0, 2])
IGUS_SHUTDOWN = bytes([0, 0, 0, 0, 0, 15, 0, 43, 13, 1, 0, 0, 96, 64, 0, 0, 0, 0, 2, 6, 0])
IGUS_STATUS_ENABLED = bytes([0, 0, 0, 0, 0, 15, 0, 43, 13, 0, 0, 0, 96, 65, 0, 0, 0, 0, 2, 39, 6])
IGUS_WRITE_ANSWER = bytes([0, 0, 0, 0, 0, 13, 0, 43, 13, 1, 0, 0, 96, 64, 0, 0, 0, 0, 0])
IGUS_SET_MODE_HOMING = bytes([0, 0, 0, 0, 0, 14, 0, 43, 13, 1, 0, 0, 96, 96, 0, 0, 0, 0, 1, 6])
IGUS_PROFILE_VELOCITY_10000 = bytes(
    [0, 0, 0, 0, 0, 17, 0, 43, 13, 1, 0, 0, 96, 129, 0, 0, 0, 0, 4, 16, 39, 0, 0]
)


def test_known_telegrams_byte_for_byte() -> None:
    assert protocol.read_request(0, 0, 0x6041, 0, 2).encode() == IGUS_READ_STATUSWORD
    assert (
        protocol.write_request(0, 0, 0x6040, 0, od.encode_value(od.CONTROLWORD, 6)).encode() == IGUS_SHUTDOWN
    )
    req = protocol.decode_request(IGUS_READ_STATUSWORD)
    assert protocol.read_response(req, od.encode_value(od.STATUSWORD, 0x0627)).encode() == IGUS_STATUS_ENABLED
    wreq = protocol.decode_request(IGUS_SHUTDOWN)
    assert protocol.write_response(wreq).encode() == IGUS_WRITE_ANSWER
    mode = od.encode_value(od.MODES_OF_OPERATION, od.MODE_HOMING)
    assert protocol.write_request(0, 0, 0x6060, 0, mode).encode() == IGUS_SET_MODE_HOMING
    vel = od.encode_value(od.PROFILE_VELOCITY, 10000)
    assert protocol.write_request(0, 0, 0x6081, 0, vel).encode() == IGUS_PROFILE_VELOCITY_10000


def test_layout_fields() -> None:
    frame = protocol.write_request(0x1234, 7, 0x607B, 2, (130000).to_bytes(4, "little", signed=True)).encode()
    assert frame[0:2] == b"\x12\x34" and frame[2:4] == b"\x00\x00"
    assert int.from_bytes(frame[4:6], "big") == 17 == len(frame) - 6
    assert frame[6] == 7 and frame[7] == 0x2B and frame[8] == 0x0D and frame[9] == 1
    assert frame[10] == 0 and frame[11] == 0
    assert frame[12:14] == b"\x60\x7b" and frame[14] == 2 and frame[15:18] == b"\x00\x00\x00"
    assert frame[18] == 4 and frame[19:] == (130000).to_bytes(4, "little")


def test_exception_response_bytes() -> None:
    frame = protocol.exception_response(0x0102, 1, 0x2B, ExceptionCode.ILLEGAL_DATA_ADDRESS).encode()
    assert frame == bytes([1, 2, 0, 0, 0, 3, 1, 0xAB, 0x02])
    decoded = protocol.decode_response(frame)
    assert isinstance(decoded, protocol.ExceptionTelegram) and decoded.code == 2


telegrams = st.builds(
    lambda tid, unit, write, index, sub, data, with_data: Telegram(
        tid, unit, write, index, sub, len(data), data if with_data else b""
    ),
    st.integers(0, 0xFFFF),
    st.integers(0, 255),
    st.booleans(),
    st.integers(0, 0xFFFF),
    st.integers(0, 255),
    st.binary(min_size=1, max_size=4),
    st.booleans(),
)


@HYP
@given(telegrams)
def test_response_round_trip(t: Telegram) -> None:
    frame = t.encode()
    assert len(frame) == 19 + len(t.data)
    assert protocol.decode_response(frame) == t


@HYP
@given(
    st.integers(0, 0xFFFF),
    st.integers(0, 255),
    st.integers(0, 0xFFFF),
    st.integers(0, 255),
    st.binary(min_size=1, max_size=4),
    st.booleans(),
)
def test_request_round_trip(tid: int, unit: int, index: int, sub: int, data: bytes, write: bool) -> None:
    req = (
        protocol.write_request(tid, unit, index, sub, data)
        if write
        else protocol.read_request(tid, unit, index, sub, len(data))
    )
    assert protocol.decode_request(req.encode()) == req
    answer = protocol.write_response(req) if write else protocol.read_response(req, data)
    assert protocol.check_response(req, protocol.decode_response(answer.encode())) == answer


@pytest.mark.parametrize(
    ("mutate", "code"),
    [
        (lambda b: b.__setitem__(7, 0x03), ExceptionCode.ILLEGAL_FUNCTION),  # other function
        (lambda b: b.__setitem__(8, 0x0E), ExceptionCode.ILLEGAL_FUNCTION),  # other MEI type
        (lambda b: b.__setitem__(9, 2), ExceptionCode.ILLEGAL_DATA_VALUE),  # neither read nor write
        (lambda b: b.__setitem__(11, 5), ExceptionCode.ILLEGAL_DATA_ADDRESS),  # node id
        (lambda b: b.__setitem__(16, 1), ExceptionCode.ILLEGAL_DATA_VALUE),  # reserved
        (lambda b: b.__setitem__(18, 0), ExceptionCode.ILLEGAL_DATA_VALUE),  # byte count 0
        (lambda b: b.__setitem__(18, 5), ExceptionCode.ILLEGAL_DATA_VALUE),  # byte count 5
    ],
)
def test_decode_request_errors(mutate, code: int) -> None:
    frame = bytearray(IGUS_READ_STATUSWORD)
    mutate(frame)
    with pytest.raises(TelegramError) as info:
        protocol.decode_request(bytes(frame))
    assert info.value.code == code


def test_decode_request_length_errors() -> None:
    short = bytearray(IGUS_READ_STATUSWORD[:15])
    short[5] = len(short) - 6
    with pytest.raises(TelegramError) as info:
        protocol.decode_request(bytes(short))
    assert info.value.code == ExceptionCode.ILLEGAL_DATA_VALUE
    # write with byte count 2 but 3 data bytes
    bad = bytearray(IGUS_SHUTDOWN + b"\x00")
    bad[5] += 1
    with pytest.raises(TelegramError) as info:
        protocol.decode_request(bytes(bad))
    assert info.value.code == ExceptionCode.ILLEGAL_DATA_VALUE
    # read request carrying data
    bad = bytearray(IGUS_READ_STATUSWORD + b"\x01\x02")
    bad[5] += 2
    with pytest.raises(TelegramError):
        protocol.decode_request(bytes(bad))
    with pytest.raises(ValueError):  # not a Modbus frame: protocol id 1
        protocol.decode_request(b"\x00\x00\x00\x01" + IGUS_READ_STATUSWORD[4:])


def test_check_response_mismatches() -> None:
    req = protocol.read_request(5, 1, 0x6041, 0, 2)
    good = protocol.read_response(req, b"\x27\x06")
    assert protocol.check_response(req, good) == good
    for bad in (
        Telegram(6, 1, False, 0x6041, 0, 2, b"\x27\x06"),  # transaction id
        Telegram(5, 2, False, 0x6041, 0, 2, b"\x27\x06"),  # unit id
        Telegram(5, 1, False, 0x6064, 0, 2, b"\x27\x06"),  # object
        Telegram(5, 1, True, 0x6041, 0, 0),  # direction
        Telegram(5, 1, False, 0x6041, 0, 4, b"\x27\x06\x00\x00"),  # size
    ):
        with pytest.raises(ProtocolError):
            protocol.check_response(req, bad)
    with pytest.raises(GatewayExceptionError) as info:
        protocol.check_response(req, protocol.ExceptionTelegram(5, 1, 0x2B, 3))
    assert info.value.code == 3 and info.value.index == 0x6041
    for junk in (
        b"\x00\x05\x00\x00\x00\x03\x01\x2b",
        IGUS_READ_STATUSWORD[:18],
        b"\x00\x05\x00\x00\x00\x02\x01\x03",
    ):
        with pytest.raises(ProtocolError):
            protocol.decode_response(junk)


@HYP
@given(st.sampled_from(sorted(od.OBJECTS.values(), key=lambda o: o.key)), st.data())
def test_object_values_round_trip(obj: od.ObjectDef, data: st.DataObject) -> None:
    value = data.draw(st.integers(obj.min_value, obj.max_value))
    raw = od.encode_value(obj, value)
    assert len(raw) == obj.size
    assert od.decode_value(obj, raw) == value
    with pytest.raises(ValueError):
        od.encode_value(obj, obj.max_value + 1)


def test_object_dictionary_facts() -> None:
    assert od.encode_value(od.POSITION_ACTUAL, -1) == b"\xff\xff\xff\xff"
    assert od.encode_value(od.CONTROLWORD, 0x1F) == b"\x1f\x00"
    assert od.lookup(0x6041).access == "ro" and od.lookup(0x6040).writable
    assert od.lookup(0x607B, 2).signed and od.lookup(0x607B, 2).size == 4
    assert od.lookup(0x6060).size == 1 and od.lookup(0x6060).signed
    for index in (
        0x6040,
        0x6041,
        0x6060,
        0x6061,
        0x6064,
        0x6067,
        0x607A,
        0x6081,
        0x6083,
        0x6084,
        0x6092,
        0x6098,
        0x6099,
        0x609A,
        0x2014,
    ):
        assert any(k[0] == index for k in od.OBJECTS)
    assert od.si_unit_position_value(1e-5) == 0xFB010000
    assert od.resolution_from_si_unit(0xFB010000) == pytest.approx(1e-5)
    assert od.resolution_from_si_unit(0xFD010000) == pytest.approx(1e-3)


@HYP
@given(st.floats(0.01, 1.0), st.floats(-2.0, 2.0))
def test_units_round_trip(feed_m: float, p_m: float) -> None:
    u = od.Units(feed_constant_m=feed_m, resolution_m=1e-5)
    unit_m = u.to_m(1)  # metres per drive unit, through the (integer) feed constant 6092h
    assert unit_m == pytest.approx(1e-5, rel=1e-3)  # feed >= 1000 units: rounding <= 0.05 %
    assert abs(u.to_m(u.to_units(p_m)) - p_m) <= 0.5 * unit_m * (1 + 1e-9)
    assert u.to_units(1.3) == pytest.approx(130000, rel=1e-3)
    assert u.velocity_to_mps(u.velocity_to_units(5.0)) == pytest.approx(5.0, abs=unit_m)


def test_bonnbot_units() -> None:
    u = od.Units(feed_constant_m=0.2)
    assert u.feed_units == 20000
    assert u.to_units(1.3) == 130000 and u.to_m(1) == pytest.approx(1e-5)
    assert u.acceleration_to_units(10.0) == 1_000_000


@pytest.mark.parametrize(
    ("sw", "state"),
    [
        (0x0621, State.READY_TO_SWITCH_ON),
        (0x0623, State.SWITCHED_ON),
        (0x0627, State.OPERATION_ENABLED),
        (0x1627, State.OPERATION_ENABLED),
        (0x0608, State.FAULT),
        (0x1608, State.FAULT),
        (0x0240, State.SWITCH_ON_DISABLED),
        (0x0007, State.QUICK_STOP_ACTIVE),
        (0x000F, State.FAULT_REACTION_ACTIVE),
        (0x0000, State.NOT_READY_TO_SWITCH_ON),
    ],
)
def test_statusword_states(sw: int, state: State) -> None:
    assert cia402.decode_state(sw) is state
    assert cia402.decode_state(cia402.STATE_BITS[state]) is state


def test_bring_up_path() -> None:
    assert cia402.next_command(State.SWITCH_ON_DISABLED) == 0x06
    assert cia402.next_command(State.READY_TO_SWITCH_ON) == 0x07
    assert cia402.next_command(State.SWITCHED_ON) == 0x0F
    assert cia402.next_command(State.OPERATION_ENABLED) is None
    assert cia402.next_command(State.FAULT) is None


@HYP
@given(
    st.floats(-1.3, 1.3),
    st.floats(-6, 6),
    st.floats(-1.3, 1.3),
    st.floats(0.1, 5),
    st.floats(0.5, 20),
    st.floats(0.5, 20),
)
def test_trapezoid_reaches_target_within_limits(
    p0: float, v0: float, target: float, vmax: float, a: float, d: float
) -> None:
    traj = plan_move(0.0, p0, v0, target, vmax, a, d)
    p_end, v_end = traj.at(traj.t_end + 1.0)
    assert p_end == target and v_end == 0.0
    if traj.phases:
        last = traj.phases[-1]
        p_last, v_last = last.at(last.t1)
        assert p_last == pytest.approx(target, abs=1e-6) and v_last == pytest.approx(0.0, abs=1e-6)
    for ph in traj.phases:
        assert abs(ph.a) <= max(a, d) + 1e-9
        if ph.a == 0.0:
            assert abs(ph.v0) <= vmax + 1e-9


@HYP
@given(st.floats(1e-4, 1.3))
def test_rest_to_rest_duration_matches_design_formula(delta: float) -> None:
    v, a = 5.0, 10.0
    tau = 2 * math.sqrt(delta / a) if delta <= v * v / a else delta / v + v / a
    assert rest_to_rest_duration(delta, v, a) == pytest.approx(tau, rel=1e-9)
