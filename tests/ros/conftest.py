"""Fixtures for the ROS 2 tests: every test that starts ROS runs in its own loopback-only network namespace.

DDS discovery multicasts on every interface (DESIGN §5), so no ROS participant of these tests may see a real
network. The ``ros`` fixture, before anything of ROS starts:

1. moves pytest's main thread into a fresh network namespace (:func:`bonnbot_opt.ros.netns.private_netns`:
   ``unshare(CLONE_NEWNET)`` through libc — Python 3.11 has no ``os.unshare``) in which the only interface is
   ``lo``, brings ``lo`` up and checks that ``lo`` is indeed the only interface;
2. sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4`` (no shared-memory
   transport, so every byte goes through this namespace's loopback) and a fresh ``ROS_DOMAIN_ID``;
3. starts an rclpy context and a probe node in this process; node processes started with
   :meth:`RosHarness.start` inherit the namespace and the environment.

At teardown the nodes get SIGINT (then SIGKILL after a grace period), the context is shut down and the thread
returns to the original namespace, so later tests are untouched. Without the privilege to unshare (not root,
no CAP_SYS_ADMIN) the ROS tests are skipped with that reason; CI runs as root.
"""

from __future__ import annotations

import contextlib
import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from bonnbot_opt.ros.netns import isolated_environ, private_netns, why_not

REPO = Path(__file__).resolve().parents[2]


class NodeProcess:
    """A ``bonnbot-opt ros …`` process; output goes to ``log`` (stdout) and ``err`` (stderr)."""

    def __init__(self, name: str, args: list[str], env: dict[str, str], folder: Path) -> None:
        self.name = name
        self.args = args
        self.out_path = folder / f"{name}.out"
        self.err_path = folder / f"{name}.err"
        self._out = open(self.out_path, "wb")  # noqa: SIM115 - closed in stop()
        self._err = open(self.err_path, "wb")  # noqa: SIM115
        self.proc = subprocess.Popen([sys.executable, "-m", "bonnbot_opt.cli", *args], cwd=REPO, env=env,
                                     stdout=self._out, stderr=self._err, stdin=subprocess.DEVNULL)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def signal(self, sig: int) -> None:
        if self.alive():
            self.proc.send_signal(sig)

    def wait(self, timeout_s: float) -> int | None:
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, grace_s: float = 10.0) -> int | None:
        """SIGINT, then SIGKILL after ``grace_s``; returns the exit code."""
        if self.alive():
            self.proc.send_signal(signal.SIGINT)
            if self.wait(grace_s) is None:
                self.proc.kill()
                self.proc.wait(5.0)
        for fh in (self._out, self._err):
            if not fh.closed:
                fh.close()
        return self.proc.returncode

    def stdout(self) -> str:
        self._out.flush()
        return self.out_path.read_text(errors="replace")

    def stderr(self) -> str:
        self._err.flush()
        return self.err_path.read_text(errors="replace")

    def describe(self) -> str:
        return f"--- {self.name} {' '.join(self.args)}\n{self.stderr()[-4000:]}"


class RosHarness:
    """What a ROS test gets: the environment, node processes and the in-process probe node."""

    def __init__(self, env: dict[str, str], folder: Path, probe: object) -> None:
        self.env = env
        self.folder = folder
        self.probe = probe
        self.procs: list[NodeProcess] = []

    def start(self, name: str, *args: str) -> NodeProcess:
        p = NodeProcess(name, list(args), self.env, self.folder)
        self.procs.append(p)
        return p

    def logs(self) -> str:
        return "\n".join(p.describe() for p in self.procs)

    def stop_all(self) -> None:
        for p in self.procs:
            p.signal(signal.SIGINT)
        for p in self.procs:
            p.stop()


@pytest.fixture(scope="session")
def netns_reason() -> str | None:
    return why_not()


@pytest.fixture
def ros(tmp_path: Path, netns_reason: str | None, monkeypatch: pytest.MonkeyPatch) -> Iterator[RosHarness]:
    """A private loopback-only network namespace, the ROS environment, a probe node (see the module doc)."""
    from bonnbot_opt.ros import ros_available

    if not ros_available():
        pytest.skip("rclpy and the ROS 2 message packages are not installed (the [ros] extra)")
    if netns_reason is not None:
        pytest.skip(netns_reason)
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions
    from ros_probe import Probe

    domain = random.SystemRandom().randint(1, 100)
    extra = {"ROS_DOMAIN_ID": str(domain), "ROS_LOG_DIR": str(tmp_path / "roslog"), "PYTHONUNBUFFERED": "1",
             "RCUTILS_COLORIZED_OUTPUT": "0"}
    env = isolated_environ(**extra)
    for k, v in env.items():
        if os.environ.get(k) != v:
            monkeypatch.setenv(k, v)
    for k in list(os.environ):
        if k not in env:
            monkeypatch.delenv(k)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH", "")) if p)
    with private_netns():
        ctx = Context()
        rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        probe = Probe(ctx)
        harness = RosHarness(env, tmp_path, probe)
        try:
            yield harness
        finally:
            harness.stop_all()
            probe.close()
            with contextlib.suppress(Exception):
                rclpy.shutdown(context=ctx)
            time.sleep(0.05)
