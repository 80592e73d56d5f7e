"""ROS 2 benchmarks (DESIGN §6.7, §6.8): weeds → tool/trajectory latency of the controller node, and the
localisation node's sustained update rate, each beside a plain std_msgs echo between two nodes measured in the same run.

Everything runs in a private loopback-only network namespace (:mod:`bonnbot_opt.ros.netns`; DESIGN §5), the nodes
as separate processes (``python -m bonnbot_opt.cli ros …``), the measuring node in this process. Without the
privilege to make the namespace (root or CAP_SYS_ADMIN) the rows say so and carry no figures.

* **latency**: the probe drives ``odometry/filtered`` (0.5 m/s, 50 Hz) and publishes one ``weeds`` message with one
  new weed ahead every ~0.25 s; a sample is the time from publishing it to receiving the next ``tool/trajectory``
  (the node runs a cycle at once on a new weed and publishes a trajectory only when it changes, so that is the one
  the weed caused; trajectories arriving between samples are counted in ``extra``). Controller defaults: QP
  profiles, kinematic model, 4 heads; the cycle a new weed triggers is quick (far moves get an analytic
  placeholder, the next timed cycle publishes their QP: those are most of the trajectories between samples).
  Baseline: the round trip of a ``std_msgs/String`` through an echo node (one hop each way). Ratio = baseline /
  value (as for every time row). The same with analytic profiles shows what the QP costs; ``extra`` gives the
  node's own figure (``weeds`` callback to trajectory published).
* **rate**: the probe floods ``wheel/odometry`` for a few seconds (with GNSS fixes and headings at 10 Hz) and
  counts ``odometry/filtered`` messages per second. Baseline: the echo node's pass-through rate under the same
  flood of ``std_msgs/String``. Here ratio = value / baseline (the node's rate as a fraction of a bare echo).
"""

from __future__ import annotations

import math
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks._harness import Row, percentile

TOPIC = "ros"
REPO = Path(__file__).resolve().parents[1]
LATENCY_TARGET_S = 0.030
RATE_TARGET_HZ = 200.0

ECHO = """
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
rclpy.init()
n = rclpy.create_node('echo')
qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
pub = n.create_publisher(String, 'pong', qos)
n.create_subscription(String, 'ping', pub.publish, qos)
try:
    rclpy.spin(n)
except (KeyboardInterrupt, Exception):
    pass
"""


class _Procs:
    def __init__(self, env: dict[str, str], folder: Path) -> None:
        self.env, self.folder, self.procs = env, folder, []

    def start(self, name: str, args: list[str]) -> subprocess.Popen[bytes]:
        err = open(self.folder / f"{name}.err", "wb")  # noqa: SIM115 - closed with the process
        p = subprocess.Popen(args, cwd=REPO, env=self.env, stdout=subprocess.DEVNULL, stderr=err,
                             stdin=subprocess.DEVNULL)
        self.procs.append((p, err))
        return p

    def stop(self) -> None:
        for p, _ in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p, err in self.procs:
            try:
                p.wait(10.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5.0)
            err.close()
        self.procs = []


def _probe(ctx: Any) -> Any:
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    node = Node("bench_probe", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    return node, ex


def _spin_until(ex: Any, pred: Any, timeout_s: float) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if pred():
            return True
        ex.spin_once(timeout_sec=0.002)
    return bool(pred())


def _spin_for(ex: Any, seconds: float) -> None:
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        ex.spin_once(timeout_sec=max(0.0, min(0.002, t_end - time.monotonic())))


def _echo_rtt(node: Any, ex: Any, n: int) -> list[float]:
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(String, "ping", qos)
    got: dict[str, float] = {}
    node.create_subscription(String, "pong", lambda m: got.setdefault(m.data, time.perf_counter()), qos)
    if not _spin_until(ex, lambda: pub.get_subscription_count() > 0, 40.0):
        raise RuntimeError("echo node did not come up")
    _spin_for(ex, 0.5)
    out = []
    for k in range(n + 5):
        key = f"p{k}"
        t0 = time.perf_counter()
        pub.publish(String(data=key))
        if _spin_until(ex, lambda key=key: key in got, 5.0) and k >= 5:
            out.append(got[key] - t0)
        _spin_for(ex, random.uniform(0.01, 0.03))
    return out


def _publish(pub: Any, msg: Any) -> int:
    """Publish as part of a flood: 1, or 0 when the middleware refuses (its send queue full on a starved CPU)."""
    try:
        pub.publish(msg)
    except Exception:  # noqa: BLE001 - rclpy's RCLError "cannot publish data": the flood outran the transport
        return 0
    return 1


def _echo_rate(node: Any, ex: Any, seconds: float) -> float:
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(String, "flood", qos)
    count = [0]
    node.create_subscription(String, "flood_echo", lambda m: count.__setitem__(0, count[0] + 1), qos)
    # a second echo process (flood → flood_echo), so the round-trip echo is not disturbed
    if not _spin_until(ex, lambda: pub.get_subscription_count() > 0, 40.0):
        raise RuntimeError("flood echo node did not come up")
    _spin_for(ex, 0.5)
    t_end = time.monotonic() + seconds
    msg = String(data="x" * 64)
    n0 = count[0]
    t0 = time.monotonic()
    while time.monotonic() < t_end:
        for _ in range(20):
            _publish(pub, msg)
        ex.spin_once(timeout_sec=0.0)
    _spin_for(ex, 0.5)
    return (count[0] - n0) / (time.monotonic() - t0)


def _latency(ctx: Any, ex: Any, procs: _Procs, n: int, method: str) -> tuple[list[float], int, dict[str, str]]:
    """A controller node with ``controller.profile_method:=method``, a probe node of its own; both go at the end."""
    from rclpy.node import Node

    node = Node(f"bench_latency_{method}", context=ctx)
    ex.add_node(node)
    ctl = _Procs(procs.env, procs.folder)
    try:
        args = ["ros", "controller", "--ros-args", "-p", "platform.model:=kinematic",
                "-p", f"controller.profile_method:={method}"]
        ctl.start(f"controller_{method}", [sys.executable, "-m", "bonnbot_opt.cli", *args])
        return _measure_latency(node, ex, n)
    finally:
        ctl.stop()
        ex.remove_node(node)
        node.destroy_node()


def _measure_latency(node: Any, ex: Any, n: int) -> tuple[list[float], int, dict[str, str]]:
    import numpy as np
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseArray
    from nav_msgs.msg import Odometry
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from trajectory_msgs.msg import JointTrajectory

    from bonnbot_opt.ros import messages as M

    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    pw = node.create_publisher(PoseArray, "weeds", qos)
    po = node.create_publisher(Odometry, "odometry/filtered", qos)
    traj_times: list[float] = []
    node.create_subscription(JointTrajectory, "tool/trajectory", lambda m: traj_times.append(time.perf_counter()),
                             qos)
    inside: dict[str, str] = {}

    def on_diag(msg: Any) -> None:
        for st in msg.status:
            if st.name.endswith("planner"):
                inside.update({kv.key: kv.value for kv in st.values})

    node.create_subscription(DiagnosticArray, "diagnostics", on_diag, qos)
    clock = node.get_clock()
    t_start = clock.now().nanoseconds * 1e-9

    def now() -> float:
        return clock.now().nanoseconds * 1e-9

    def x_at(t: float) -> float:
        return 0.5 * (t - t_start)

    def tick() -> None:
        t = now()
        po.publish(M.odometry_msg(t, "map", "base_link", (x_at(t), 0.65, 0.0), 0.5, 0.0))

    timer = node.create_timer(0.02, tick)
    if not _spin_until(ex, lambda: pw.get_subscription_count() > 0 and po.get_subscription_count() > 0, 60.0):
        raise RuntimeError("controller node did not come up")
    _spin_for(ex, 2.0)  # running, warm
    rng = np.random.default_rng(3)
    samples: list[float] = []
    between = 0
    for k in range(n + 3):
        t = now()
        x = x_at(t) + rng.uniform(1.0, 1.6)
        y = rng.uniform(0.05, 1.25)
        k0 = len(traj_times)
        t0 = time.perf_counter()
        pw.publish(M.pose_array(np.array([[x, y]]), "map", t))
        ok = _spin_until(ex, lambda k0=k0: len(traj_times) > k0, 5.0)
        if ok and k >= 3:
            samples.append(traj_times[k0] - t0)
        k1 = len(traj_times)
        _spin_for(ex, rng.uniform(0.2, 0.3))
        between += len(traj_times) - k1
    _spin_for(ex, 1.2)  # one more diagnostics message
    timer.cancel()
    return samples, between, inside


def _rate(node: Any, ex: Any, procs: _Procs, seconds: float) -> tuple[float, int, int]:
    from nav_msgs.msg import Odometry
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu, NavSatFix

    from bonnbot_opt.localization.nmea import LocalTangentPlane
    from bonnbot_opt.ros import messages as M

    procs.start("localization", [sys.executable, "-m", "bonnbot_opt.cli", "ros", "localization"])
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    po = node.create_publisher(Odometry, "wheel/odometry", qos)
    pf = node.create_publisher(NavSatFix, "gnss/fix", qos)
    ph = node.create_publisher(Imu, "gnss/heading", qos)
    out = [0]
    node.create_subscription(Odometry, "odometry/filtered", lambda m: out.__setitem__(0, out[0] + 1), qos)
    if not _spin_until(ex, lambda: min(p.get_subscription_count() for p in (po, pf, ph)) > 0, 60.0):
        raise RuntimeError("localization node did not come up")
    _spin_for(ex, 0.5)
    ltp = LocalTangentPlane()
    base = 1000.0
    dt = 0.002  # stamps advance 2 ms per message: the node believes 500 Hz odometry
    k = 0
    sent = 0

    def fix(t: float, x: float) -> None:
        lat, lon, alt = ltp.to_geodetic(x, 0.0, 0.0)
        pf.publish(M.navsatfix_msg(t, "gnss", float(lat), float(lon), float(alt), 0.02))
        ph.publish(M.imu_heading_msg(t, "gnss", 0.0, math.radians(0.3)))

    fix(base, 0.0)
    _spin_for(ex, 0.2)
    n0 = out[0]
    t0 = time.monotonic()
    t_end = t0 + seconds
    while time.monotonic() < t_end:
        for _ in range(10):
            t = base + k * dt
            x = 0.5 * k * dt
            sent += _publish(po, M.odometry_msg(t, "odom", "base_link", (x, 0.0, 0.0), 0.5, 0.0))
            if k % 50 == 0:
                fix(t, x)
            k += 1
        ex.spin_once(timeout_sec=0.0)
    wall = time.monotonic() - t0
    _spin_for(ex, 0.5)
    return (out[0] - n0) / wall, out[0] - n0, sent


def run(quick: bool) -> list[Row]:
    from bonnbot_opt.ros import ros_available
    from bonnbot_opt.ros.netns import isolated_environ, private_netns, why_not

    if not ros_available():
        return [Row(TOPIC, "skipped", math.nan, "", extra="rclpy / message packages not installed ([ros] extra)")]
    reason = why_not()
    if reason is not None:
        return [Row(TOPIC, "skipped", math.nan, "", extra=reason)]
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    n_lat = 20 if quick else 50
    flood_s = 2.0 if quick else 4.0
    domain = random.SystemRandom().randint(1, 100)
    rows: list[Row] = []
    with tempfile.TemporaryDirectory(prefix="bench_ros_") as tmp:
        env = isolated_environ(ROS_DOMAIN_ID=str(domain), ROS_LOG_DIR=os.path.join(tmp, "log"), PYTHONUNBUFFERED="1")
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH", "")) if p)
        keys = set(env) | set(os.environ)
        saved = {k: os.environ.get(k) for k in keys}
        for k in keys:
            if k in env:
                os.environ[k] = env[k]
            else:
                os.environ.pop(k, None)
        try:
            with private_netns():
                ctx = Context()
                rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
                node, ex = _probe(ctx)
                procs = _Procs(env, Path(tmp))
                try:
                    procs.start("echo", [sys.executable, "-c", ECHO])
                    procs.start("flood_echo", [sys.executable, "-c", ECHO.replace("'ping'", "'flood'")
                                               .replace("'pong'", "'flood_echo'")])
                    rtt = _echo_rtt(node, ex, n_lat)
                    echo_rate = _echo_rate(node, ex, flood_s)
                    lat, between, inside = _latency(ctx, ex, procs, n_lat, "qp")
                    lat_a, between_a, inside_a = _latency(ctx, ex, procs, n_lat, "analytic")
                    rate, got, sent = _rate(node, ex, procs, flood_s)
                finally:
                    procs.stop()
                    ex.shutdown(timeout_sec=1.0)
                    node.destroy_node()
                    rclpy.shutdown(context=ctx)
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
    b50, b95 = percentile(rtt, 50) * 1e3, percentile(rtt, 95) * 1e3
    for method, lt, btw, ins in (("qp", lat, between, inside), ("analytic", lat_a, between_a, inside_a)):
        p50, p95 = percentile(lt, 50) * 1e3, percentile(lt, 95) * 1e3
        node_p50, node_p95 = ins.get("weeds_response_p50_ms", "?"), ins.get("weeds_response_p95_ms", "?")
        extra = (f"({len(lt)} samples; inside the node p50 {node_p50} / p95 {node_p95} ms, "
                 f"cycle p95 {ins.get('cycle_time_p95_ms', '?')} ms, {ins.get('profile_deferred_moves', '?')} moves "
                 f"deferred; {btw} other trajectories between samples)")
        label = "QP profiles (default)" if method == "qp" else "analytic profiles"
        rows.append(Row(TOPIC, f"weeds -> tool/trajectory p50, {label}", p50, "ms", b50, "echo RTT p50",
                        b50 / p50, extra=extra))
        target = (f"< {LATENCY_TARGET_S * 1e3:g} ms", p95 < LATENCY_TARGET_S * 1e3) if method == "qp" else ("", None)
        rows.append(Row(TOPIC, f"weeds -> tool/trajectory p95, {label}", p95, "ms", b95, "echo RTT p95",
                        b95 / p95, target[0], target[1], extra))
    rows.append(Row(TOPIC, "localization sustained update rate", rate, "Hz", echo_rate, "echo rate",
                    rate / echo_rate if echo_rate > 0 else None, f">= {RATE_TARGET_HZ:g} Hz", rate >= RATE_TARGET_HZ,
                    f"({got} of {sent} flooded odometry messages filtered; ratio = value / baseline)"))
    return rows
