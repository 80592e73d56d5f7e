"""A loopback-only network namespace for running ROS 2 in isolation (tests, benchmarks, trying the nodes out).

DDS discovery multicasts on every interface (DESIGN §5). :func:`private_netns` moves the *calling thread* into a
fresh network namespace whose only interface is ``lo`` (brought up here); every thread and process it starts
afterwards (rclpy's DDS threads, ``subprocess`` children) lives there too, so nothing they send can leave the
machine. On exit the thread returns to its original namespace. Needs root or ``CAP_SYS_ADMIN``; Python 3.11 has
no ``os.unshare``, so libc's ``unshare``/``setns`` are called through ``ctypes``. Linux only; no ROS import.

:data:`ISOLATED_ENV` is what to put in the environment as well: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and
``FASTDDS_BUILTIN_TRANSPORTS=UDPv4`` (no shared-memory transport, so every byte goes through the namespace's
loopback).
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import os
import socket
import struct
from collections.abc import Iterator

CLONE_NEWNET = 0x40000000
_SIOCGIFFLAGS, _SIOCSIFFLAGS, _IFF_UP = 0x8913, 0x8914, 0x1

ISOLATED_ENV = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}
#: Variables that could point DDS elsewhere; unset them in an isolated environment.
UNSET_ENV = ("ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY", "FASTRTPS_DEFAULT_PROFILES_FILE",
             "FASTDDS_DEFAULT_PROFILES_FILE", "RMW_IMPLEMENTATION")


def _loopback_up() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        req = struct.pack("16sH14x", b"lo", 0)
        flags = struct.unpack("16sH14x", fcntl.ioctl(s, _SIOCGIFFLAGS, req))[1]
        fcntl.ioctl(s, _SIOCSIFFLAGS, struct.pack("16sH14x", b"lo", flags | _IFF_UP))


@contextlib.contextmanager
def private_netns() -> Iterator[None]:
    """The calling thread in a new network namespace with only ``lo`` (up) for the ``with`` block.

    Raises ``PermissionError`` when unsharing is not allowed, ``RuntimeError`` if the namespace is not
    loopback-only."""
    libc = ctypes.CDLL(None, use_errno=True)
    orig = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
    try:
        if libc.unshare(CLONE_NEWNET) != 0:
            err = ctypes.get_errno()
            raise PermissionError(err, f"unshare(CLONE_NEWNET): {os.strerror(err)}")
        try:
            _loopback_up()
            names = [n for _, n in socket.if_nameindex()]
            if names != ["lo"]:
                raise RuntimeError(f"the private namespace must have only loopback, has {names}")
            yield
        finally:
            if libc.setns(orig, CLONE_NEWNET) != 0:  # pragma: no cover - would leave the thread isolated
                raise OSError(ctypes.get_errno(), "setns back to the original network namespace failed")
    finally:
        os.close(orig)


def why_not() -> str | None:
    """``None`` when a private namespace can be made here, else the reason (for skip messages)."""
    if not os.path.exists("/proc/thread-self/ns/net"):
        return "network namespaces need Linux"
    try:
        with private_netns():
            pass
    except PermissionError as exc:
        return (f"cannot create a network namespace ({exc.strerror}): isolating DDS on loopback needs root or "
                "CAP_SYS_ADMIN (DESIGN §5)")
    except (OSError, RuntimeError) as exc:  # pragma: no cover
        return f"network namespace set-up failed: {exc}"
    return None


def isolated_environ(base: dict[str, str] | None = None, **extra: str) -> dict[str, str]:
    """``base`` (default ``os.environ``) with :data:`ISOLATED_ENV` and ``extra`` set and :data:`UNSET_ENV` removed."""
    env = dict(os.environ if base is None else base)
    for k in UNSET_ENV:
        env.pop(k, None)
    env.update(ISOLATED_ENV)
    env.update(extra)
    return env
