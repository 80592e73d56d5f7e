"""The test side of the ROS tests: one rclpy node in the test process (inside the test's network namespace).

Imported by module name (pytest puts this folder on ``sys.path``); only the ``ros`` fixture creates it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from bonnbot_opt.ros import messages as M

RELIABLE = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)


@dataclass
class Recorder:
    """Messages received on one topic, with the probe's clock (s) at receipt."""

    msgs: list[Any] = field(default_factory=list)
    times: list[float] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.msgs)

    def last(self) -> Any:
        return self.msgs[-1]


class Probe:
    """Publishers, recorders and a spin loop for the tests."""

    def __init__(self, ctx: Context, name: str = "probe") -> None:
        self.node = Node(name, context=ctx)
        self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(self.node)
        self._timers: list[Any] = []

    def now(self) -> float:
        """ROS time (s) — the same clock the nodes stamp with."""
        return self.node.get_clock().now().nanoseconds * 1e-9

    def publisher(self, msg_type: Any, topic: str, qos: QoSProfile = RELIABLE) -> Any:
        return self.node.create_publisher(msg_type, topic, qos)

    def record(self, msg_type: Any, topic: str, qos: QoSProfile = RELIABLE) -> Recorder:
        rec = Recorder()

        def cb(msg: Any) -> None:
            rec.msgs.append(msg)
            rec.times.append(self.now())

        self.node.create_subscription(msg_type, topic, cb, qos)
        return rec

    def every(self, period_s: float, fn: Callable[[], None]) -> Any:
        t = self.node.create_timer(period_s, fn)
        self._timers.append(t)
        return t

    def spin_for(self, seconds: float) -> None:
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            self.ex.spin_once(timeout_sec=min(0.01, max(0.0, t_end - time.monotonic())))

    def spin_until(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if predicate():
                return True
            self.ex.spin_once(timeout_sec=0.01)
        return predicate()

    def wait_matched(self, pub: Any, timeout_s: float = 30.0) -> bool:
        """Wait until ``pub`` has a subscriber (the node under test is up)."""
        return self.spin_until(lambda: pub.get_subscription_count() > 0, timeout_s)

    def close(self) -> None:
        for t in self._timers:
            t.cancel()
        self.ex.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


def diag_values(msg: Any, name_part: str) -> dict[str, str] | None:
    """``key → value`` of the first status whose name contains ``name_part`` (None when absent)."""
    for st in msg.status:
        if name_part in st.name:
            out = {kv.key: kv.value for kv in st.values}
            out["_message"] = st.message
            out["_level"] = str(int.from_bytes(st.level, "little") if isinstance(st.level, bytes) else st.level)
            return out
    return None


def latest_diag(rec: Recorder, name_part: str) -> dict[str, str] | None:
    for msg in reversed(rec.msgs):
        v = diag_values(msg, name_part)
        if v is not None:
            return v
    return None


class StraightOdometry:
    """Publishes ``odometry/filtered`` for a robot driving along world ``x`` at ``speed`` (m/s) from ``x0`` at
    the moment :meth:`start` is called, at ``rate_hz``; :meth:`stop` / :meth:`resume` for staleness tests."""

    def __init__(self, probe: Probe, speed: float = 0.5, x0: float = 0.0, y0: float = 0.65, rate_hz: float = 50.0,
                 frame_id: str = "map", topic: str = "odometry/filtered") -> None:
        self.probe = probe
        self.speed, self.x0, self.y0 = speed, x0, y0
        self.frame_id = frame_id
        self.pub = probe.publisher(Odometry, topic)
        self.t0 = math.nan
        self.running = False
        self.sent = 0
        self.last_sent = math.nan
        probe.every(1.0 / rate_hz, self._tick)

    def start(self) -> None:
        self.t0 = self.probe.now()
        self.running = True

    def x_at(self, t: float) -> float:
        return self.x0 + self.speed * (t - self.t0)

    def _tick(self) -> None:
        if not self.running:
            return
        now = self.probe.now()
        msg = M.odometry_msg(now, self.frame_id, "base_link", (self.x_at(now), self.y0, 0.0), self.speed, 0.0)
        self.pub.publish(msg)
        self.sent += 1
        self.last_sent = now

    def stop(self) -> None:
        self.running = False

    def resume(self) -> None:
        self.running = True


def call(probe: Probe, srv_type: Any, name: str, request: Any, timeout_s: float = 20.0) -> Any:
    """Call service ``name`` from the probe node and spin until the response (None on timeout)."""
    client = probe.node.create_client(srv_type, name)
    try:
        if not probe.spin_until(client.service_is_ready, timeout_s):
            return None
        future = client.call_async(request)
        probe.spin_until(future.done, timeout_s)
        return future.result() if future.done() else None
    finally:
        probe.node.destroy_client(client)


def set_parameter(probe: Probe, node: str, name: str, value: Any) -> Any:
    """``ros2 param set node name value``: the ``SetParametersResult`` (``successful``, ``reason``)."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    req = SetParameters.Request()
    req.parameters = [Parameter(name, value=value).to_parameter_msg()]
    res = call(probe, SetParameters, f"/{node}/set_parameters", req)
    assert res is not None, f"/{node}/set_parameters did not answer"
    return res.results[0]
