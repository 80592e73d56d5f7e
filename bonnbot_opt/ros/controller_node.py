"""The controller node: weeds and the robot's pose in, head trajectories and valve events out.

Topics (relative names; remap with ``--ros-args -r``):

=====================  =====================================  ===============================================
``weeds``              ``geometry_msgs/PoseArray`` in          weed positions in ``frames.world`` (``header.frame_id``);
                                                               a weed within ``controller.merge_radius`` of a known
                                                               one is the same weed, so a camera may repeat them
``odometry/filtered``  ``nav_msgs/Odometry`` in                the robot's pose in ``frames.world`` and forward speed
``~/reset``            ``std_msgs/Empty`` in                   after a drive fault: fault-reset the drives and resume
``tool/trajectory``    ``trajectory_msgs/JointTrajectory``     joints ``head_0 … head_{H-1}``: position (m, stroke
                       out                                     coordinates), velocity, acceleration every
                                                               ``controller.trajectory_dt`` s from ``header.stamp``;
                                                               sent when the plan changes (at once after new weeds),
                                                               at least every ``controller.trajectory_keepalive_s``
``tool/valves``        ``trajectory_msgs/JointTrajectory``     joints ``valve_0 …``: 1.0 open / 0.0 closed; the first
                       out                                     point (t = 0) is the state now, then one point per
                                                               event; every cycle; only committed targets are sprayed
``diagnostics``        ``diagnostic_msgs/DiagnosticArray`` out  planner (cycle time, deadline overruns), safety (state,
                                                               odometry age), input (dropped messages), drives
``markers``            ``visualization_msgs/MarkerArray`` out  targets by state, planned routes, nozzles (RViz)
=====================  =====================================  ===============================================

Both trajectories follow the ``JointTrajectory`` convention: a new message replaces the previous one from its
``header.stamp`` on. Valve times are the times the *spray* starts and stops (at the weed's passing time, for
``controller.spray_duration``); valve opening latency is the valve driver's to compensate
(:class:`~bonnbot_opt.hardware.valves.ValveBank` does it with ``--drives``).

Each cycle (``controller.cycle_rate``, default the camera rate, and at once after a ``weeds`` message with a
new weed) runs :class:`~bonnbot_opt.ros.engine.Engine` with the latest pose extrapolated to now.

Safety. The node holds — every valve closed (a single all-zero point on ``tool/valves``, every cycle), every
head brought to rest (a stop profile on ``tool/trajectory``), committed targets released — while the odometry
is older than ``safety.odometry_timeout_s`` (by receipt, or by its stamp on arrival), and while a drive is
faulted or unreachable (with ``--drives``; until ``~/reset``). It resumes by itself when fresh odometry arrives.
Malformed messages (non-finite poses, wrong frame, empty or oversized arrays, bad quaternions) are dropped,
counted and reported on ``diagnostics``. On SIGINT/SIGTERM the node closes the valves (and halts the drives)
before anything else, publishes the closed state and only then shuts down.
"""

from __future__ import annotations

import collections
import logging
import math
from typing import Any

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Empty
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from bonnbot_opt.ros import _node
from bonnbot_opt.ros import config as rcfg
from bonnbot_opt.ros import messages as M
from bonnbot_opt.ros.engine import COMMITTED, FORGET_AFTER_S, MISSED, PENDING, SPRAYED, CycleOutput, Engine
from bonnbot_opt.ros.geometry import tool_to_world

log = logging.getLogger(__name__)

QOS = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE)


class ControllerNode(Node):
    """See the module docstring. ``base``: configuration from defaults and ``--config``; ``drives``: an object
    with the :class:`~bonnbot_opt.ros.drives.DriveSet` interface, or ``None``."""

    def __init__(self, base: rcfg.NodeConfig, drives: Any = None, name: str = "controller") -> None:
        super().__init__(name)
        self.cfg = _node.declare_config(self, "controller", base)
        cfg = self.cfg
        p, cam, s = cfg.sim.platform, cfg.sim.camera, cfg.controller
        self.frames = cfg.frames
        self.rate = float(s.cycle_rate) or float(cam.frame_rate)
        self.period = 1.0 / self.rate
        self.deadline = float(s.deadline_s) or self.period
        self.timeout = float(cfg.safety.odometry_timeout_s)
        self.settings = s
        self.footprint = float(p.footprint)
        self.engine = Engine(p, cfg.sim.run.assign, cfg.tool, period_s=self.period, merge_radius=s.merge_radius,
                             trajectory_dt=s.trajectory_dt, min_speed=s.min_speed, spray_duration=s.spray_duration)
        self.n = self.engine.n_heads
        self.head_names = [f"head_{i}" for i in range(self.n)]
        if p.model == "paper":
            self.get_logger().warning("platform.model is 'paper': unlimited acceleration, the head profiles have "
                                      "velocity steps; use platform.model:=kinematic on a robot")
        self.drives = drives
        # state
        self.mode = "waiting"  # waiting (no odometry yet) | running | hold
        self.hold_reason = "no odometry yet"
        self.odom: tuple[float, float, float, float, float, float] | None = None  # stamp, x, y, yaw, v, receipt
        self.speed = math.nan
        self.cycles = 0
        self.holds = 0
        self.hold_since = math.nan
        self.hold_cycle = -1
        self.last_fresh_receipt = math.nan
        self.overruns = 0
        self.cycle_times: collections.deque[float] = collections.deque(maxlen=200)
        self.last_plan_s = 0.0
        self.dropped: dict[str, int] = {}
        self.last_drop = ""
        self.counts = {"weeds_msgs": 0, "weeds_new": 0, "odometry": 0, "stale_on_arrival": 0, "trajectories": 0,
                       "valve_msgs": 0, "cycles_on_weeds": 0}
        self.drive_fault: str | None = None
        self._last_traj = -math.inf
        self._last_markers = -math.inf
        self._last_diag = -math.inf
        self._last_out: CycleOutput | None = None
        self._shut = False
        # ROS interfaces
        self.pub_traj = self.create_publisher(JointTrajectory, "tool/trajectory", QOS)
        self.pub_valves = self.create_publisher(JointTrajectory, "tool/valves", QOS)
        self.pub_diag = self.create_publisher(M.DiagnosticArray, "diagnostics", QOS)
        self.pub_markers = self.create_publisher(MarkerArray, "markers", QOS)
        self.create_subscription(M.PoseArray, "weeds", self._on_weeds, QOS)
        self.create_subscription(Odometry, "odometry/filtered", self._on_odom, QOS)
        self.create_subscription(Empty, "~/reset", self._on_reset, QOS)
        self.timer = self.create_timer(self.period, lambda: self._cycle("timer"))
        self.get_logger().info(
            f"controller: {self.n} heads, {cfg.sim.run.assign}/{p.model}, {self.rate:g} Hz, odometry timeout "
            f"{self.timeout:g} s, world frame {self.frames.world!r}" + (", with drives" if drives else ""))

    # ------------------------------------------------------------------ input
    def _drop(self, topic: str, exc: M.MalformedMessage) -> None:
        key = f"{topic}.{exc.reason}"
        self.dropped[key] = self.dropped.get(key, 0) + 1
        self.last_drop = f"{topic}: {exc}"
        self.get_logger().warning(f"dropped {topic} message: {exc}", throttle_duration_sec=1.0)
        self._publish_diagnostics(_node.now_s(self))

    def _on_weeds(self, msg: M.PoseArray) -> None:
        try:
            xy = M.weeds_from_msg(msg, self.frames.world, int(self.settings.max_weeds_per_message))
        except M.MalformedMessage as exc:
            self._drop("weeds", exc)
            return
        self.counts["weeds_msgs"] += 1
        added = self.engine.add_detections(xy)
        self.counts["weeds_new"] += added
        if added and self.mode == "running":
            self.counts["cycles_on_weeds"] += 1
            self._cycle("weeds")

    def _on_odom(self, msg: Odometry) -> None:
        try:
            stamp, x, y, yaw, v, _w = M.odometry_2d(msg, self.frames.world)
        except M.MalformedMessage as exc:
            self._drop("odometry/filtered", exc)
            return
        now = _node.now_s(self)
        if stamp <= 0.0:
            stamp = now
        if now - stamp > self.timeout:
            self.counts["stale_on_arrival"] += 1
            return
        tau = float(self.settings.speed_filter_s)
        if self.odom is None or not math.isfinite(self.speed) or tau <= 0:
            self.speed = v
        else:
            dt = max(0.0, stamp - self.odom[0])
            k = 1.0 - math.exp(-dt / tau)
            self.speed += k * (v - self.speed)
        self.odom = (stamp, x, y, yaw, v, now)
        self.last_fresh_receipt = now
        self.counts["odometry"] += 1

    def _on_reset(self, _msg: Empty) -> None:
        if self.drives is None:
            self.get_logger().info("reset: no drives to reset")
            return
        ok, text = self.drives.reset()
        self.get_logger().info(f"reset: {text}")
        if ok:
            self.drive_fault = None
            for i, y in enumerate(self.drives.positions()):
                self.engine.set_rest(i, y, _node.now_s(self))
        self._publish_diagnostics(_node.now_s(self))

    # ------------------------------------------------------------------ the cycle
    def _pose_now(self, now: float) -> tuple[float, float, float]:
        assert self.odom is not None
        stamp, x, y, yaw, _v, _r = self.odom
        dt = min(max(0.0, now - stamp), self.timeout)
        v = self.speed
        return x + v * dt * math.cos(yaw), y + v * dt * math.sin(yaw), yaw

    def _cycle(self, trigger: str) -> None:
        if self._shut:
            return
        now = _node.now_s(self)
        self.cycles += 1
        if self.drives is not None and self.drive_fault is None:
            self.drive_fault = self.drives.fault()
        reason = None
        if self.drive_fault is not None:
            reason = f"drive: {self.drive_fault}"
        elif self.odom is None:
            reason = "no odometry yet"
        elif now - self.odom[5] > self.timeout:
            reason = f"stale odometry ({now - self.odom[5]:.3f} s > {self.timeout:g} s)"
        if reason is not None:
            self._hold(now, reason)
        else:
            if self.mode != "running":
                if self.mode == "hold":
                    self.get_logger().info(f"resuming after {now - self.hold_since:.2f} s of hold ({self.hold_reason})")
                self.mode = "running"
                self.hold_reason = ""
                self._publish_diagnostics(now)
            out = self.engine.cycle(now, self._pose_now(now), self.speed)
            self._last_out = out
            self.last_plan_s = out.plan_time_s
            self._publish_valves(now, [(s.head, s.t_open, s.t_close) for s in out.sprays])
            if out.changed or now - self._last_traj >= self.settings.trajectory_keepalive_s:
                self._publish_traj(out)
            if self.drives is not None:
                self.drives.apply(out, now)
            self.engine.forget(now)
        elapsed = _node.now_s(self) - now
        self.cycle_times.append(elapsed)
        if elapsed > self.deadline:
            self.overruns += 1
        if self.settings.markers_rate > 0 and now - self._last_markers >= 1.0 / self.settings.markers_rate:
            self._publish_markers(now)
        if self.settings.diagnostics_rate > 0 and now - self._last_diag >= 1.0 / self.settings.diagnostics_rate:
            self._publish_diagnostics(now)

    def _hold(self, now: float, reason: str) -> None:
        first = self.mode != "hold"
        if first:
            if self.drives is not None:
                self.drives.hold()  # valves closed and axes halted before anything is published
            out = self.engine.hold(now)
            if self.drives is not None:
                for i, y in enumerate(self.drives.positions()):
                    self.engine.set_rest(i, y, now)
            self._publish_traj(out)
            self.mode = "hold"
            self.hold_reason = reason
            self.hold_since = now
            self.hold_cycle = self.cycles
            self.holds += 1
            self.get_logger().warning(f"hold: valves closed, heads stopped: {reason}")
        self.hold_reason = reason
        self._publish_valves(now, [])
        if first:
            self._publish_diagnostics(now)

    # ------------------------------------------------------------------ output
    def _publish_valves(self, now: float, intervals: list[tuple[int, float, float]]) -> None:
        self.pub_valves.publish(M.valves_trajectory(now, self.frames.base, self.n, intervals))
        self.counts["valve_msgs"] += 1

    def _publish_traj(self, out: CycleOutput) -> None:
        self.pub_traj.publish(M.joint_trajectory(out.t0, self.frames.base, self.head_names, out.t, out.p, out.v,
                                                 out.a))
        self._last_traj = out.t0
        self.counts["trajectories"] += 1

    def _publish_markers(self, now: float) -> None:
        self._last_markers = now
        if self.odom is None:
            return
        e = self.engine
        recent = (e.status == PENDING) | (e.status == COMMITTED) | (
            ((e.status == SPRAYED) | (e.status == MISSED)) & (now - e.t_done < FORGET_AFTER_S))
        pose = self._pose_now(now) if self.mode == "running" else self.odom[1:4]
        out = self._last_out
        heads_y = out.heads_now if out is not None else e.base_y
        heads_xy = tool_to_world(-e.offsets, heads_y, pose, e.mount_x, e.mount_y)
        routes = [e.xy[np.asarray(r, dtype=np.int64)] if out is not None and r else np.zeros((0, 2))
                  for r in (out.routes if out is not None else [[]] * self.n)]
        self.pub_markers.publish(M.markers(now, self.frames.world, e.xy[recent], e.status[recent], routes,
                                           heads_xy, self.footprint))

    def diagnostics(self, now: float) -> list[Any]:
        """The node's diagnostic statuses (planner, safety, input, drives)."""
        ct = np.asarray(self.cycle_times, dtype=float)
        counts = self.engine.counts()
        planner = {"cycles": self.cycles, "cycle_rate_hz": self.rate, "deadline_s": self.deadline,
                   "deadline_overruns": self.overruns, "solves": self.engine.solves,
                   "cycle_time_last_ms": float(ct[-1] * 1e3) if ct.size else 0.0,
                   "cycle_time_p95_ms": float(np.percentile(ct, 95) * 1e3) if ct.size else 0.0,
                   "plan_time_last_ms": self.last_plan_s * 1e3, "duplicates": self.engine.duplicates,
                   **{f"targets_{k}": v for k, v in counts.items()}, **self.counts}
        level = "warn" if self.overruns else "ok"
        msg = f"{counts['pending']} pending, {counts['committed']} committed, {counts['sprayed']} sprayed"
        st = [M.status("bonnbot_controller: planner", level, msg, planner, self.get_name())]
        age = now - self.odom[5] if self.odom is not None else math.inf
        safety = {"state": self.mode, "reason": self.hold_reason, "odometry_age_s": age,
                  "odometry_timeout_s": self.timeout, "holds": self.holds, "hold_since": self.hold_since,
                  "hold_cycle": self.hold_cycle, "last_fresh_odometry": self.last_fresh_receipt,
                  "speed_mps": self.speed}
        lv = {"running": "ok", "waiting": "warn", "hold": "error"}[self.mode]
        st.append(M.status("bonnbot_controller: safety", lv, self.mode + (f": {self.hold_reason}"
                                                                           if self.hold_reason else ""),
                           safety, self.get_name()))
        inp: dict[str, object] = {f"dropped.{k}": v for k, v in sorted(self.dropped.items())}
        inp["dropped_total"] = sum(self.dropped.values())
        inp["last_drop"] = self.last_drop
        st.append(M.status("bonnbot_controller: input", "warn" if self.dropped else "ok",
                           f"{sum(self.dropped.values())} messages dropped", inp, self.get_name()))
        if self.drives is not None:
            dv = self.drives.status()
            st.append(M.status("bonnbot_controller: drives", "error" if self.drive_fault else "ok",
                               self.drive_fault or "ok", dv, self.get_name()))
        return st

    def _publish_diagnostics(self, now: float) -> None:
        self._last_diag = now
        self.pub_diag.publish(M.diagnostic_array(now, self.diagnostics(now)))

    # ------------------------------------------------------------------ shutdown
    def shutdown(self) -> None:
        """Close the valves first (drives: the valve bank, then halt the axes), then publish the closed state."""
        self._shut = True
        self.timer.cancel()
        if self.drives is not None:
            try:
                self.drives.shutdown()
            except Exception:  # noqa: BLE001 - go on: the published closed state matters too
                self.get_logger().error("drive shutdown failed", throttle_duration_sec=0.0)
        now = _node.now_s(self)
        self._publish_valves(now, [])
        out = self.engine.hold(now)
        self._publish_traj(out)
        self.mode, self.hold_reason = "hold", "shutdown"
        self._publish_diagnostics(now)
        self.get_logger().info("shutdown: valves closed, heads stopped")


def main(base: rcfg.NodeConfig, ros_args: list[str] | None, *, drives: Any = None) -> int:
    """Run the node until SIGINT/SIGTERM (the ``bonnbot-opt ros controller`` command); ``drives`` is what
    :func:`bonnbot_opt.commands.ros.parse_drives` returned."""
    import rclpy

    _node.init(ros_args)
    drive_set = None
    try:
        node = ControllerNode(base, None)
        if drives is not None:
            from bonnbot_opt.ros.drives import DriveSet

            drive_set = DriveSet.open(drives, node.cfg.sim.platform, node.cfg.safety)
            node.drives = drive_set
            for i, y in enumerate(drive_set.positions()):
                node.engine.set_rest(i, y, _node.now_s(node))
    except BaseException:
        if drive_set is not None:
            drive_set.shutdown()
        if rclpy.ok():
            rclpy.try_shutdown()
        raise
    return _node.spin(node, node.shutdown)
