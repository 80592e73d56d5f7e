"""Helpers shared by the hardware tests (imported by module name: pytest puts this folder on sys.path)."""

from __future__ import annotations

import socket
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bonnbot_opt.hardware.dryve import Axis, EmulatorThread

#: Homing fast enough for tests (the emulated carriage starts 5 cm from the home switch).
FAST_HOME = {"speed_mps": 1.0, "acceleration_mps2": 10.0}
LOOPBACK = "127.0.0.1"


def make_axis(emu: EmulatorThread, k: int = 0, **kwargs: Any) -> Axis:
    kwargs.setdefault("timeout_s", 1.0)
    return Axis(emu.host, emu.ports[k], **kwargs)


def raw_exchange(port: int, frame: bytes, timeout_s: float = 2.0) -> bytes:
    """Send one frame on a fresh loopback connection and read one MBAP-framed answer (b'' if closed)."""
    with socket.create_connection((LOOPBACK, port), timeout=timeout_s) as s:
        s.sendall(frame)
        return recv_frame(s)


def recv_frame(s: socket.socket) -> bytes:
    head = recv_exactly(s, 6)
    if len(head) < 6:
        return head
    (length,) = struct.unpack(">H", head[4:6])
    return head + recv_exactly(s, length)


def recv_exactly(s: socket.socket, n: int) -> bytes:
    buf = b""
    while len(buf) < n:
        chunk = s.recv(n - len(buf))
        if not chunk:
            break
        buf += chunk
    return buf


@dataclass
class Profile:
    """A stand-in for the solver's AxisProfile: ``t`` (s), ``p`` (m), optional ``segments``."""

    t: np.ndarray
    p: np.ndarray
    segments: list[Any] = field(default_factory=list)


def position_at(t_trace: np.ndarray, p_trace: np.ndarray, t: float) -> float:
    return float(np.interp(t, t_trace, p_trace))
