"""``ros bringup``: start the localisation and controller nodes (and optionally the detector or the player)
together, stop them in order (no ROS import here: the nodes are child processes).

No launch system installs here (``ros2 launch`` is not on the package index), so this module replaces the launch
file: every node is a ``bonnbot-opt ros NODE`` child process with the same ``--config`` and ``--params-file``
arguments (each node takes its own section of the YAML, by node name, and ``/**``), in its own process group, so
that a Ctrl-C at the terminal reaches only this supervisor. Processes, not one process with several nodes: the
controller's cycle must not wait for the EKF's callbacks (both are single-threaded executors, DESIGN §6.7).

Order. Start: localisation, detector, the as-applied writer (``--as-applied FILE``), controller, then the player once
both subscribed (the player waits for them itself). Stop (SIGINT/SIGTERM, or any node exiting): the **controller
first** — it closes the valves and halts the drives before anything else and publishes the closed state — and only
when it has exited (or after ``grace_s``, then SIGKILL) the as-applied writer (which then has its last pulses), the
player, the detector and the localisation node, whose pose the controller needed until then.
The exit code is the first failing node's, else 130 after SIGINT, else 0 (a player that finished).
"""

from __future__ import annotations

import logging
import signal
import subprocess
import sys
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

log = logging.getLogger(__name__)

#: Start order; the stop order is :data:`STOP_ORDER`.
START_ORDER = ("localization", "detector", "as_applied", "controller", "player")
#: The controller first: its shutdown closes the valves while the pose is still coming; the as-applied writer
#: after it, so that it has the controller's last pulses.
STOP_ORDER = ("controller", "as_applied", "player", "detector", "localization")


@dataclass
class Child:
    """One node process."""

    name: str
    argv: list[str]
    proc: subprocess.Popen[bytes] | None = None
    exit_code: int | None = None


@dataclass
class Bringup:
    """The node processes of one bring-up. ``nodes``: which of :data:`START_ORDER` to start; ``config``: the TOML
    file every node gets; ``params``: YAML parameter files every node gets (``--params-file``); ``extra``: more
    arguments per node (``--drives``, ``--report``); ``ros_args``: more ROS arguments for every node."""

    nodes: Sequence[str] = ("localization", "controller")
    config: str | None = None
    params: Sequence[str] = ()
    extra: Mapping[str, Sequence[str]] = field(default_factory=dict)
    ros_args: Sequence[str] = ()
    grace_s: float = 15.0
    env: Mapping[str, str] | None = None
    stdout: int | None = None  # the children's stdout (``subprocess.DEVNULL``: their reports go to files)
    children: list[Child] = field(default_factory=list)

    def argv(self, name: str) -> list[str]:
        """The command line of node ``name``."""
        cmd = {"player": "play-sim", "as_applied": "as-applied"}.get(name, name)
        argv = [sys.executable, "-m", "bonnbot_opt.cli", "ros", cmd]
        if self.config is not None:
            argv += ["--config", str(self.config)]
        argv += list(self.extra.get(name, ()))
        ros = [a for p in self.params for a in ("--params-file", str(p))] + list(self.ros_args)
        if ros:
            argv += ["--ros-args", *ros]
        return argv

    def start(self) -> None:
        for name in START_ORDER:
            if name in self.nodes:
                child = Child(name, self.argv(name))
                child.proc = subprocess.Popen(child.argv, stdin=subprocess.DEVNULL, start_new_session=True,
                                              stdout=self.stdout, env=None if self.env is None else dict(self.env))
                self.children.append(child)
                log.info("bringup: started %s (pid %d)", name, child.proc.pid)

    def poll(self) -> Child | None:
        """The first child that exited since the last poll (its code recorded), else None."""
        for c in self.children:
            if c.exit_code is None and c.proc is not None and c.proc.poll() is not None:
                c.exit_code = c.proc.returncode
                return c
        return None

    def stop(self) -> None:
        """Stop every running child in :data:`STOP_ORDER`: SIGINT, wait ``grace_s``, then SIGKILL."""
        by_name = {c.name: c for c in self.children}
        for name in STOP_ORDER:
            c = by_name.get(name)
            if c is None or c.proc is None:
                continue
            if c.proc.poll() is None:
                log.info("bringup: stopping %s", name)
                c.proc.send_signal(signal.SIGINT)
                try:
                    c.proc.wait(self.grace_s)
                except subprocess.TimeoutExpired:
                    log.error("bringup: %s did not stop within %g s: killed", name, self.grace_s)
                    c.proc.kill()
                    c.proc.wait(5.0)
            if c.exit_code is None:
                c.exit_code = c.proc.returncode
            log.info("bringup: %s exited (%s)", name, c.exit_code)


def run(b: Bringup, *, poll_s: float = 0.05) -> int:
    """Start ``b``, wait for SIGINT/SIGTERM or a node's exit, stop everything in order; the exit code (module doc).

    A player that finishes (exit 0) ends the bring-up normally; any other node's exit is a failure."""
    stop = threading.Event()
    got: list[int] = []

    def handler(signum: int, _frame: object) -> None:
        got.append(signum)
        stop.set()

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    failed: Child | None = None
    try:
        b.start()
        while not stop.wait(poll_s):
            c = b.poll()
            if c is None:
                continue
            if c.name == "player" and c.exit_code == 0:
                log.info("bringup: the player finished")
            else:
                failed = c
                log.error("bringup: %s exited with %s: stopping the others", c.name, c.exit_code)
            break
    finally:
        b.stop()
        for s, h in old.items():
            signal.signal(s, h)
    if failed is not None:
        return int(failed.exit_code) if failed.exit_code else 1
    if got and got[0] == signal.SIGINT:
        return 130
    bad = [c for c in b.children if c.name == "player" and c.exit_code not in (0, None)]
    return int(bad[0].exit_code or 0) if bad else 0
