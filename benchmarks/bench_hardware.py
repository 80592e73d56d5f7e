"""Hardware benchmarks (DESIGN §6.8): Modbus round trips to the dryve D1 emulator over loopback TCP.

The emulator runs in its own process (``bonnbot-opt emulator``), as a real drive is its own device;
the client is the full driver stack (:meth:`Axis.read`: telegram encode, transport, decode, checks).
The baseline, measured in the same run, is a raw TCP echo of a telegram-sized frame to an asyncio
echo server in another process on the same loopback: the floor any Python Modbus TCP client and
asyncio server pair can reach here. ``ratio = baseline / value`` (below 1: slower than the floor).
"""

from __future__ import annotations

import os
import re
import socket
import statistics
import subprocess
import sys
import time
from collections.abc import Callable

from benchmarks._harness import Row, percentile

TOPIC = "hardware"

_ECHO_SERVER = r"""
import asyncio, socket, struct, sys
async def serve(reader, writer):
    sock = writer.get_extra_info("socket")
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    try:
        while True:
            head = await reader.readexactly(6)
            body = await reader.readexactly(struct.unpack(">H", head[4:6])[0])
            writer.write(head + body)
            await writer.drain()
    except (asyncio.IncompleteReadError, ConnectionError):
        pass
async def main():
    server = await asyncio.start_server(serve, "127.0.0.1", 0)
    print("port", server.sockets[0].getsockname()[1], flush=True)
    await asyncio.Event().wait()
asyncio.run(main())
"""


def _start(argv: list[str], pattern: str) -> tuple[subprocess.Popen[str], int]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    assert proc.stdout is not None
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        m = re.search(pattern, line)
        if m:
            return proc, int(m.group(1))
    proc.kill()
    raise RuntimeError(f"could not start {argv[:3]}")


def _samples(fn: Callable[[], object], n: int) -> list[float]:
    for _ in range(min(50, n)):  # warm-up
        fn()
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def run(quick: bool) -> list[Row]:
    from bonnbot_opt.hardware.dryve import Axis, od, protocol

    n = 300 if quick else 3000
    emu, emu_port = _start([sys.executable, "-m", "bonnbot_opt.cli", "emulator", "--axes", "1", "--port", "0"],
                           r"axis 0: 127\.0\.0\.1:(\d+)")
    echo, echo_port = _start([sys.executable, "-c", _ECHO_SERVER], r"port (\d+)")
    try:
        frame = protocol.read_request(1, 1, 0x6041, 0, 2).encode()
        sock = socket.create_connection(("127.0.0.1", echo_port), timeout=2.0)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

        def echo_once() -> None:
            sock.sendall(frame)
            got = 0
            while got < len(frame):
                got += len(sock.recv(64))

        raw = socket.create_connection(("127.0.0.1", emu_port), timeout=2.0)
        raw.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

        def raw_once() -> None:
            raw.sendall(frame)
            got = 0
            while got < 21:
                got += len(raw.recv(64))

        with Axis("127.0.0.1", emu_port, timeout_s=1.0) as axis:
            axis.enable()
            axis.home(speed_mps=1.0, acceleration_mps2=10.0)
            base = _samples(echo_once, n)
            rd = _samples(lambda: axis.read(od.STATUSWORD), n)
            wr = _samples(lambda: axis.write(od.PROFILE_VELOCITY, 100000), n)
            rawt = _samples(raw_once, n)
            targets = [0.2, 0.4]
            k = [0]

            def setpoint() -> None:
                k[0] += 1
                axis.move_to(targets[k[0] % 2], 5.0, 10.0, wait=False)

            sp = _samples(setpoint, max(50, n // 10))
            axis.halt()
        sock.close()
        raw.close()
    finally:
        for proc in (emu, echo):
            proc.terminate()
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()

    ms = 1e3
    b_med, b_p95 = statistics.median(base) * ms, percentile(base, 95) * ms
    rows = []
    med = statistics.median(rd) * ms
    rows.append(Row(TOPIC, "modbus read 6041h round trip (Axis.read), median", med, "ms", b_med, "tcp echo",
                    b_med / med, "median < 2 ms", med < 2.0, f"n={n}, emulator in its own process"))
    p95 = percentile(rd, 95) * ms
    rows.append(Row(TOPIC, "modbus read 6041h round trip (Axis.read), p95", p95, "ms", b_p95, "tcp echo p95",
                    b_p95 / p95, "", None))
    wmed = statistics.median(wr) * ms
    rows.append(Row(TOPIC, "modbus write 6081h round trip (Axis.write), median", wmed, "ms", b_med, "tcp echo",
                    b_med / wmed, "median < 2 ms", wmed < 2.0))
    rmed = statistics.median(rawt) * ms
    rows.append(Row(TOPIC, "modbus read 6041h, raw socket client, median", rmed, "ms", b_med, "tcp echo",
                    b_med / rmed, "", None, "emulator cost without the driver"))
    smed = statistics.median(sp) * ms
    rows.append(Row(TOPIC, "PP set-point with bit 4/bit 12 handshake, median", smed, "ms", med, "one read",
                    med / smed, "", None, "move_to(wait=False): 4-5 round trips"))
    return rows
