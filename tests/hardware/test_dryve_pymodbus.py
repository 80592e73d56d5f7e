"""An independent client: pymodbus 3.x with the custom 0x2B/0x0D PDU talks to the emulator (127.0.0.1)."""

from __future__ import annotations

import pytest
from pymodbus.client import ModbusTcpClient

from bonnbot_opt.hardware.dryve import EmulatorThread
from bonnbot_opt.hardware.dryve.pymodbus_pdu import DryveGatewayPDU


def test_pymodbus_client_reads_writes_and_gets_exceptions(emu: EmulatorThread) -> None:
    client = ModbusTcpClient("127.0.0.1", port=emu.ports[0], timeout=2, retries=0)
    client.register(DryveGatewayPDU)
    assert client.connect()
    try:
        sw = client.execute(False, DryveGatewayPDU.read(0x6041, 0, 2, dev_id=1))
        assert isinstance(sw, DryveGatewayPDU) and not sw.isError()
        assert int.from_bytes(sw.data, "little") == 0x0640  # switch on disabled, remote, target reached
        for dev_id, cw in ((0, 0x06), (1, 0x07), (42, 0x0F)):  # every unit id is answered
            ans = client.execute(False, DryveGatewayPDU.write_value(0x6040, 0, cw.to_bytes(2, "little"),
                                                                      dev_id=dev_id))
            assert ans.write and ans.byte_count == 0 and ans.data == b""
        sw = client.execute(False, DryveGatewayPDU.read(0x6041, 0, 2, dev_id=1))
        assert int.from_bytes(sw.data, "little") & 0x6F == 0x27  # operation enabled
        err = client.execute(False, DryveGatewayPDU.read(0x1234, 0, 2, dev_id=1))
        assert err.isError() and err.exception_code == 2
    finally:
        client.close()


def test_pdu_bytes_match_the_gateway_layout() -> None:
    from bonnbot_opt.hardware.dryve import protocol

    pdu = DryveGatewayPDU.write_value(0x607A, 0, (65000).to_bytes(4, "little", signed=True))
    ours = protocol.write_request(0, 1, 0x607A, 0, (65000).to_bytes(4, "little", signed=True)).encode()
    assert bytes([pdu.function_code]) + pdu.encode() == ours[7:]
    back = DryveGatewayPDU()
    back.decode(pdu.encode())
    assert (back.write, back.index, back.subindex, back.byte_count, back.data) == (True, 0x607A, 0, 4, pdu.data)
    with pytest.raises(ValueError):
        back.decode(b"\x0e" + pdu.encode()[1:])
