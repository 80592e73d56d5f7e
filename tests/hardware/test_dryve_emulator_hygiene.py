"""Emulator connection hygiene and the configurable choices where the igus manual is silent (DESIGN §10.4):
a telegram whose header never completes is cut off after ``frame_timeout_s``; at most ``max_connections`` per
axis (one more is closed at once); idle connections close only with ``idle_timeout_s``; ``homing_bit4_fall``,
``homing_status_size`` and ``voltage_enabled_bit`` change what the drive model does, with the defaults the
documented ones."""

from __future__ import annotations

import socket
import time

import pytest
from dryve_helpers import LOOPBACK, raw_exchange, recv_frame

from bonnbot_opt.cli import main
from bonnbot_opt.hardware.dryve import cia402, protocol, run_in_thread
from bonnbot_opt.hardware.dryve import od as o
from bonnbot_opt.hardware.dryve.drive_model import AxisConfig, DriveModel
from bonnbot_opt.hardware.dryve.protocol import TelegramError

READ_SW = protocol.read_request(1, 0, 0x6041, 0, 2).encode()


def _closed_within(s: socket.socket, seconds: float) -> bool:
    """True when the peer closes ``s`` within ``seconds`` (recv gives b'' or a reset)."""
    s.settimeout(seconds)
    try:
        return s.recv(64) == b""
    except ConnectionResetError:
        return True
    except TimeoutError:
        return False


def test_a_header_that_never_completes_is_cut_off_and_200_such_clients_do_not_block_the_axis() -> None:
    with run_in_thread(axes=1, frame_timeout_s=0.3) as emu:
        port = emu.ports[0]
        socks = [socket.create_connection((LOOPBACK, port), timeout=2.0) for _ in range(200)]
        try:
            for s in socks:
                s.sendall(READ_SW[:5])  # 5 of the 7 MBAP header bytes, then nothing
            t0 = time.monotonic()
            assert all(_closed_within(s, 3.0) for s in socks)
            assert time.monotonic() - t0 < 3.0
        finally:
            for s in socks:
                s.close()
        stats = emu.stats(0)
        assert stats["refused"] == 200 - 16 and stats["timeouts"] == 16, stats
        assert raw_exchange(port, READ_SW)[7] == 0x2B  # a well-behaved master is served afterwards


def test_the_connection_limit_refuses_one_more_and_frees_a_place_when_one_closes() -> None:
    with run_in_thread(axes=1, max_connections=3) as emu:
        port = emu.ports[0]
        held = [socket.create_connection((LOOPBACK, port), timeout=2.0) for _ in range(3)]
        try:
            for s in held:  # each is served: it is one of the three
                s.sendall(READ_SW)
                assert recv_frame(s)[7] == 0x2B
            extra = socket.create_connection((LOOPBACK, port), timeout=2.0)
            assert _closed_within(extra, 2.0)
            extra.close()
            assert emu.stats(0)["refused"] == 1
            held.pop().close()
            time.sleep(0.2)
            assert raw_exchange(port, READ_SW)[7] == 0x2B
        finally:
            for s in held:
                s.close()


def test_idle_connections_stay_open_unless_an_idle_timeout_is_given() -> None:
    with run_in_thread(axes=1) as emu, socket.create_connection((LOOPBACK, emu.ports[0]), timeout=2.0) as s:
        assert not _closed_within(s, 0.6)  # the default keeps a master's connection between cycles
    with run_in_thread(axes=1, idle_timeout_s=0.2) as emu, socket.create_connection((LOOPBACK, emu.ports[0])) as s:
        assert _closed_within(s, 2.0)


def _homing_model(**cfg: object) -> DriveModel:
    m = DriveModel(AxisConfig(initial_position_m=0.2, **cfg), 0.0)  # type: ignore[arg-type]
    for cw in (0x06, 0x07, 0x0F):
        m.write(0x6040, 0, o.encode_value(o.CONTROLWORD, cw), 0.0)
    m.write(0x6060, 0, o.encode_value(o.MODES_OF_OPERATION, o.MODE_HOMING), 0.0)
    m.write(0x6040, 0, o.encode_value(o.CONTROLWORD, 0x1F), 0.0)  # bit 4 rising: homing starts
    m.write(0x6040, 0, o.encode_value(o.CONTROLWORD, 0x0F), 0.1)  # bit 4 falling while it runs
    return m


@pytest.mark.parametrize("choice,homed", [("stop", False), ("continue", True)])
def test_bit4_falling_during_homing_follows_the_configured_choice(choice: str, homed: bool) -> None:
    m = _homing_model(homing_bit4_fall=choice)
    m.update(30.0)
    assert m.homed is homed
    assert bool(o.decode_value(o.HOMING_STATUS, m.read(0x2014, 0, 4, 30.0)) & o.HOMED_BIT) is homed


def test_default_choices_are_the_documented_ones() -> None:
    c = AxisConfig()
    assert (c.homing_bit4_fall, c.homing_status_size, c.voltage_enabled_bit) == ("stop", 4, False)


@pytest.mark.parametrize("size", [1, 2, 4])
def test_the_size_of_2014h_is_configurable_and_other_sizes_are_refused(size: int) -> None:
    m = DriveModel(AxisConfig(homing_status_size=size), 0.0)
    assert len(m.read(0x2014, 0, size, 0.0)) == size
    for other in {1, 2, 4} - {size}:
        with pytest.raises(TelegramError):
            m.read(0x2014, 0, other, 0.0)


@pytest.mark.parametrize("bit", [False, True])
def test_statusword_bit_4_is_configurable_and_never_changes_the_decoded_state(bit: bool) -> None:
    m = DriveModel(AxisConfig(voltage_enabled_bit=bit), 0.0)
    seen = []
    for cw in (0x06, 0x07, 0x0F):
        m.write(0x6040, 0, o.encode_value(o.CONTROLWORD, cw), 0.0)
        sw = o.decode_value(o.STATUSWORD, m.read(0x6041, 0, 2, 0.0))
        seen.append((cia402.decode_state(sw), bool(sw & cia402.SW_VOLTAGE_ENABLED)))
    assert [s for s, _ in seen] == [cia402.State.READY_TO_SWITCH_ON, cia402.State.SWITCHED_ON,
                                    cia402.State.OPERATION_ENABLED]
    assert all(v is bit for _, v in seen)
    if not bit:
        assert o.decode_value(o.STATUSWORD, m.read(0x6041, 0, 2, 0.0)) == 0x0627  # the manual's example


@pytest.mark.parametrize("args,field", [(["--max-connections", "0"], "--max-connections"),
                                        (["--frame-timeout", "0"], "--frame-timeout"),
                                        (["--idle-timeout", "nan"], "--idle-timeout")])
def test_emulator_cli_refuses_bad_hygiene_options(args: list[str], field: str, capsys) -> None:
    assert main(["emulator", "--port", "0", "--duration", "0.1", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0]
