"""The emulator on the wire (raw sockets, 127.0.0.1): exception responses, garbage, framing."""

from __future__ import annotations

import socket
import struct
import time

import pytest
from dryve_helpers import LOOPBACK, raw_exchange, recv_frame
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bonnbot_opt.hardware.dryve import EmulatorThread, protocol, run_in_thread

READ_SW = protocol.read_request(7, 1, 0x6041, 0, 2).encode()


def _frame(pdu: bytes, tid: int = 9, unit: int = 1) -> bytes:
    return struct.pack(">HHHB", tid, 0, len(pdu) + 1, unit) + pdu


def _exception(answer: bytes) -> tuple[int, int]:
    assert len(answer) == 9 and answer[2:4] == b"\x00\x00" and answer[4:6] == b"\x00\x03"
    return answer[7], answer[8]


@pytest.mark.parametrize(
    ("frame", "code"),
    [
        (protocol.read_request(9, 1, 0x1234, 0, 2).encode(), 0x02),  # unknown object
        (protocol.read_request(9, 1, 0x6041, 9, 2).encode(), 0x02),  # unknown sub-index
        (protocol.write_request(9, 1, 0x6041, 0, b"\x00\x00").encode(), 0x01),  # read-only
        (protocol.write_request(9, 1, 0x6064, 0, b"\x00\x00\x00\x00").encode(), 0x01),  # read-only
        (protocol.write_request(9, 1, 0x6040, 0, b"\x06\x00\x00\x00").encode(), 0x03),  # wrong size
        (protocol.read_request(9, 1, 0x6041, 0, 4).encode(), 0x03),  # wrong size
        (protocol.write_request(9, 1, 0x6060, 0, b"\x03").encode(), 0x03),  # mode 3 not supported
        (_frame(bytes([0x2B, 0x0D, 0, 0, 0, 0x60, 0x41, 0, 0, 0, 0, 0])), 0x03),  # byte count 0
        (_frame(bytes([0x2B, 0x0D, 0, 0, 0, 0x60, 0x41])), 0x03),  # truncated telegram
        (_frame(bytes([0x2B, 0x0E, 0x01, 0x00])), 0x01),  # MEI 0x0E (device identification)
        (_frame(bytes([0x2B])), 0x03),  # no MEI type
        (_frame(bytes([0x2B, 0x0D, 0, 0, 5, 0x60, 0x41, 0, 0, 0, 0, 2])), 0x02),  # node 5
    ],
)
def test_malformed_telegrams_get_exception_responses(emu: EmulatorThread, frame: bytes, code: int) -> None:
    answer = raw_exchange(emu.ports[0], frame)
    function, got = _exception(answer)
    assert function == 0xAB and got == code
    assert answer[:2] == frame[:2] and answer[6] == frame[6]  # transaction and unit id echoed


def test_other_function_codes_are_illegal_functions(emu: EmulatorThread) -> None:
    for fc in (0x03, 0x06, 0x10, 0x2A, 0x7F):
        answer = raw_exchange(emu.ports[0], _frame(bytes([fc, 0x00, 0x00, 0x00, 0x01]), unit=0))
        assert _exception(answer) == (fc | 0x80, 0x01)


def test_garbage_closes_the_connection_cleanly_and_the_listener_lives(emu: EmulatorThread) -> None:
    port = emu.ports[0]
    for junk in (
        b"GET / HTTP/1.1\r\nHost: x\r\n\r\n",
        b"\x00\x01\x00\x01\x00\x05\x01\x2b\x0d\x00\x00",
        b"\x00\x01\x00\x00\x00\x00",
        b"\x00\x01\x00\x00\xff\xff" + b"\x00" * 40,
    ):
        with socket.create_connection((LOOPBACK, port), timeout=2.0) as s:
            s.sendall(junk)
            assert s.recv(100) == b""  # closed, no answer to something that is not Modbus TCP
    assert raw_exchange(port, READ_SW)[7] == 0x2B


def test_fragmented_and_pipelined_telegrams(emu: EmulatorThread) -> None:
    with socket.create_connection((LOOPBACK, emu.ports[0]), timeout=2.0) as s:
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        for b in READ_SW:  # one byte at a time
            s.sendall(bytes([b]))
            time.sleep(0.001)
        assert recv_frame(s)[:2] == READ_SW[:2]
        frames = [protocol.read_request(tid, 1, 0x6064, 0, 4).encode() for tid in (100, 101, 102)]
        s.sendall(b"".join(frames))  # three requests in one segment: three answers, in order
        assert [int.from_bytes(recv_frame(s)[:2], "big") for _ in frames] == [100, 101, 102]


def test_half_a_telegram_then_hang_up(emu: EmulatorThread) -> None:
    with socket.create_connection((LOOPBACK, emu.ports[0]), timeout=2.0) as s:
        s.sendall(READ_SW[:10])
    assert raw_exchange(emu.ports[0], READ_SW)[7] == 0x2B


@pytest.fixture(scope="module")
def shared_emu():
    with run_in_thread(axes=1) as e:
        yield e


@settings(
    deadline=None,
    database=None,
    derandomize=True,
    max_examples=60,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    st.one_of(
        st.binary(min_size=1, max_size=64),
        st.builds(
            lambda tid, unit, body: _frame(body, tid, unit),
            st.integers(0, 0xFFFF),
            st.integers(0, 255),
            st.binary(min_size=1, max_size=40),
        ),
        st.builds(
            lambda tid, body: _frame(bytes([0x2B, 0x0D]) + body, tid),
            st.integers(0, 0xFFFF),
            st.binary(min_size=0, max_size=30),
        ),
    )
)
def test_random_bytes_never_crash_the_emulator(shared_emu: EmulatorThread, junk: bytes) -> None:
    port = shared_emu.ports[0]
    with socket.create_connection((LOOPBACK, port), timeout=2.0) as s:
        s.sendall(junk)
        s.shutdown(socket.SHUT_WR)
        answer = b""
        while chunk := s.recv(4096):
            answer += chunk
    # whatever came back is a sequence of well-formed Modbus TCP frames
    while answer:
        total = protocol.frame_length(answer[:6])
        frame, answer = answer[:total], answer[total:]
        assert len(frame) == total
        if frame[7] & 0x80:  # exception response: function | 0x80, code
            assert len(frame) == 9 and frame[8] in (1, 2, 3)
        else:
            assert isinstance(protocol.decode_response(frame), protocol.Telegram)
    assert raw_exchange(port, READ_SW)[7] == 0x2B  # and the emulator still serves
