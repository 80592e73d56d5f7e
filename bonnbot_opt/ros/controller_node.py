"""The controller node: weeds and the robot's pose in, head trajectories and valve events out.

Topics (relative names; remap with ``--ros-args -r``):

=====================  =====================================  ===============================================
``weeds``              ``geometry_msgs/PoseArray`` in          weed positions in ``frames.spray`` (``header.frame_id``);
                                                               a weed within ``controller.merge_radius_m`` of a known
                                                               one is the same weed, so a camera may repeat them
``odometry/filtered``  ``nav_msgs/Odometry`` in                the robot's pose in ``frames.spray`` and forward speed
                                                               (``odometry/local`` when ``frames.spray = "odom"``)
``~/reset``            ``std_srvs/Trigger`` service            after a drive fault: the controller's reset (fault reset,
                                                               enable, home if needed), then resume; ``success`` and
                                                               ``message`` say how it went (also a ``std_msgs/Empty``
                                                               topic of that name, deprecated, gone next release)
``tool/trajectory``    ``trajectory_msgs/JointTrajectory``     joints ``head_0 … head_{H-1}``: position (m, stroke
                       out                                     coordinates), velocity, acceleration every
                                                               ``controller.trajectory_dt`` s from ``header.stamp``
                                                               (committed motion, then the current plan's profile);
                                                               sent when it changes, always in the cycle a new weed
                                                               triggers, at least every ``trajectory_keepalive_s``
``tool/valves``        ``trajectory_msgs/JointTrajectory``     joints ``valve_0 …``: 1.0 open / 0.0 closed; the first
                       out                                     point (t = 0) is the state now, then one point per
                                                               event; every cycle; only committed targets are sprayed
``/diagnostics``       ``diagnostic_msgs/DiagnosticArray`` out  planner (cycle time, deadline overruns), safety (state,
                                                               odometry age), input (dropped messages), drives (one
                                                               status per drive, ``hardware_id`` its address);
                                                               absolute, like every ROS diagnostics publisher
``markers``            ``visualization_msgs/MarkerArray`` out  targets by state, planned routes, nozzles (RViz)
``as_applied``         ``std_msgs/String`` out (JSON)          the as-applied record (DESIGN §16): one message per
                                                               valve pulse the bank opened and per pulse skipped
                                                               (refused open, or cancelled by a trip), in time order
                                                               within a cycle: :func:`~bonnbot_opt.ros.messages.
                                                               as_applied_msg` (``t_s`` the spray's start, ROS time;
                                                               the footprint's centre in ``frames.spray`` and the
                                                               lane frame; lat/lon through ``gnss.datum_*`` when
                                                               ``frames.spray = "world"``); reliable, depth 1000;
                                                               ``ros as-applied`` writes it to a file
=====================  =====================================  ===============================================

Inputs are subscribed best effort (which matches reliable and best-effort publishers alike), outputs published
reliable. Both trajectories follow the ``JointTrajectory`` convention: a new message replaces the previous one from its
``header.stamp`` on. Valve times are the times the *spray* starts and stops (at the weed's passing time, for
``controller.spray_duration``); valve opening latency is the valve driver's to compensate
(:class:`~bonnbot_opt.hardware.valves.ValveBank` does it with ``--drives``).

Each cycle (``controller.cycle_rate``, default the camera rate, and at once after a ``weeds`` message with a
new weed) is one :meth:`~bonnbot_opt.control.controller.InterventionController.step` of the plug-in controller (through
:class:`~bonnbot_opt.ros.adapter.ControllerAdapter`) with the new detections and the latest pose extrapolated to
now at the low-pass filtered speed. The controller merges a detection within ``controller.merge_radius_m`` of a
known target into it (a pending one takes the newer position), so a camera may report a weed in every frame
without it being sprayed twice. The cycle a new weed triggers is *quick*: it publishes the trajectory first, with
analytic placeholders for far moves whose QP is not solved yet, which the next timed cycle replaces with the QP's
(every committed move is the QP's; ``controller.quick_lead_s``).

Safety. The node holds — the controller's trip: every valve closed and pending sprays cancelled, every axis
halted, committed targets aborted; a single all-zero point on ``tool/valves`` every cycle and a standstill on
``tool/trajectory`` — while the odometry is older than ``safety.odometry_timeout_s`` (by receipt, or by its stamp:
a pose is never used past ``odometry_timeout_s`` after its stamp, however late it arrived) or slower than
``controller.min_speed``, and after a drive fault or a lost drive (with ``--drives``,
until ``~/reset`` or, with ``safety.drive_auto_reset``, a successful retry). When fresh odometry arrives it
resets the controller and resumes by itself. Odometry whose stamp is not newer than the last one taken (a
network that reorders or repeats messages, DESIGN §17.3) is dropped and counted (``odometry_out_of_order``,
``odometry_duplicate``): the pose never goes back in time.
Malformed messages (non-finite poses, wrong frame, empty or oversized arrays, bad quaternions) are dropped,
counted and reported on ``/diagnostics`` (every ``1/controller.diagnostics_rate`` s, and on an event at most every
:data:`~bonnbot_opt.ros.config.DIAGNOSTICS_MIN_INTERVAL_S`, so a flood of bad input is not echoed one for one).

Parameters: one per ``section.key`` (:mod:`bonnbot_opt.ros.config`); those in
:data:`~bonnbot_opt.ros.config.LIVE_PARAMETERS` (safety limits, speed filter, output rates) are applied by
``ros2 param set`` after the start-up checks (a value that fails them is refused with the rule), every other one
is read-only (refused: the plan, drives and valve bank are built from it at start-up).

On SIGINT/SIGTERM the node closes the valves (and halts the drives)
before anything else, publishes the closed state and only then shuts down.
"""

from __future__ import annotations

import collections
import logging
import math
import time
from typing import Any

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Empty
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from bonnbot_opt.ros import _node
from bonnbot_opt.ros import messages as M
from bonnbot_opt.ros import node_config as ncfg
from bonnbot_opt.ros.adapter import ControllerAdapter
from bonnbot_opt.ros.geometry import tool_to_world

log = logging.getLogger(__name__)

QOS = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE)
#: The as-applied record: reliable and deep, so that a writer keeps every pulse of a busy second.
AS_APPLIED_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
#: Inputs are subscribed best effort: such a subscription matches reliable and best-effort publishers alike.
INPUT_QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.BEST_EFFORT)
#: A trajectory differs from the last one sent when a head's position differs by more than this (m).
CHANGE_TOL_M = 1e-4
#: The hold reason before the first odometry message: the node waits for its first pose (not an error).
NO_ODOMETRY = "no odometry yet"


class ControllerNode(Node):
    """See the module docstring. ``base``: configuration from defaults and ``--config``; ``drives``: what
    :func:`bonnbot_opt.commands.ros.parse_drives` returned (``None``, ``"emulate"``, ``[(host, port), …]``);
    ``valves``: what :func:`~bonnbot_opt.commands.ros.parse_valves` returned (``None``: a simulated bank)."""

    def __init__(self, base: ncfg.NodeConfig, drives: Any = None, name: str = "controller", *,
                 valves: Any = None) -> None:
        super().__init__(name)
        self.cfg = _node.declare_config(self, "controller", base)
        cfg = self.cfg
        sim = cfg.sim
        assert sim is not None  # the controller's config always has the platform sections (config.load)
        p, cam, s = sim.platform, sim.camera, cfg.controller
        self.frames = cfg.frames
        self.rate = float(s.cycle_rate) or float(cam.frame_rate)
        self.period = 1.0 / self.rate
        self.timeout = float(cfg.safety.odometry_timeout_s)
        self.safety = cfg.safety
        self.settings = s
        self.footprint = float(p.footprint)
        self.merge_r2 = float(s.merge_radius_m) ** 2
        if p.model == "paper":
            self.get_logger().warning("platform.model is 'paper': unlimited acceleration, the head profiles have "
                                      "velocity steps; use platform.model:=kinematic on a robot")
        self.ad = ControllerAdapter(cfg, drives, period_s=self.period, valves=valves)
        self.with_drives = drives is not None
        self.n = self.ad.n
        self.head_names = [f"head_{i}" for i in range(self.n)]
        try:
            self.ad.start(arm=False)  # armed by spin(ready=self.arm), after its garbage collection
        except Exception:
            self.ad.shutdown()
            raise
        # state
        self.mode = "waiting"  # waiting (no odometry yet) | running | hold
        self.hold_kind: str | None = "data"  # data (odometry) | drive (until a reset)
        self.hold_reason = NO_ODOMETRY
        self.odom: tuple[float, float, float, float, float, float] | None = None  # stamp, x, y, yaw, v, receipt
        self.speed = math.nan
        self.cycles = 0
        self.holds = 0
        self.hold_since = math.nan
        self.hold_cycle = -1
        self.last_fresh_receipt = math.nan
        self.overruns = 0
        self.fallbacks = 0
        self.deferred = 0
        self.cycle_times: collections.deque[float] = collections.deque(maxlen=200)
        #: from a ``weeds`` message with a new weed entering the node to its trajectory being published (s)
        self.response_times: collections.deque[float] = collections.deque(maxlen=200)
        self.last_plan_s = 0.0
        self.dropped: dict[str, int] = {}
        self.last_drop = ""
        self.counts = {"weeds_msgs": 0, "weeds_new": 0, "weeds_repeated": 0, "odometry": 0, "stale_on_arrival": 0,
                       "odometry_out_of_order": 0, "odometry_duplicate": 0,
                       "trajectories": 0, "valve_msgs": 0, "cycles_on_weeds": 0, "resets": 0, "rechecks": 0,
                       "as_applied_pulses": 0, "as_applied_skipped": 0}
        self._dets: list[np.ndarray] = []
        self._last_traj: tuple[float, np.ndarray, np.ndarray] | None = None  # (stamp, t_rel, P)
        self._last_revision = -1  # the controller's motion revision last sampled for tool/trajectory
        self._last_markers = -math.inf
        self.diag = _node.EventDiagnostics(s.diagnostics_rate)
        self._last_retry = -math.inf
        self._shut = False
        # ROS interfaces
        self.pub_traj = self.create_publisher(JointTrajectory, "tool/trajectory", QOS)
        self.pub_valves = self.create_publisher(JointTrajectory, "tool/valves", QOS)
        self.pub_diag = self.create_publisher(M.DiagnosticArray, "/diagnostics", QOS)  # absolute (REP 107)
        self.pub_markers = self.create_publisher(MarkerArray, "markers", QOS)
        self.pub_applied = self.create_publisher(M.String, "as_applied", AS_APPLIED_QOS)
        self._lane_pose: tuple[float, float, float] | None = None  # the first pose run on: the lane frame
        self._datum = None
        if self.frames.spray == "world":  # the world frame is the GNSS datum's tangent plane; odom is not
            from bonnbot_opt.localization.nmea import LocalTangentPlane

            g = cfg.gnss
            self._datum = LocalTangentPlane(float(g.datum_latitude), float(g.datum_longitude),
                                            float(g.datum_altitude))
        self.create_subscription(M.PoseArray, "weeds", self._on_weeds, INPUT_QOS)
        self.spray_frame, self.pose_topic = self.frames.spray_frame, self.frames.spray_topic
        self.create_subscription(Odometry, self.pose_topic, self._on_odom, INPUT_QOS)
        self.create_subscription(Empty, "~/reset", self._on_reset_topic, QOS)  # deprecated: the service below
        self.create_service(Trigger, "~/reset", self._on_reset_service)
        _node.watch_config(self, "controller", lambda: self.cfg, self._apply_config)
        self.timer = self.create_timer(self.period, lambda: self._cycle("timer"))
        # A cycle that finds the odometry stale looks again once the executor has taken what arrived meanwhile:
        # the executor serves timers before subscriptions, so after a long callback the timer would otherwise
        # see odometry that is waiting in the queue as stale. Guard conditions come after subscriptions.
        self._recheck = self.create_guard_condition(lambda: self._cycle("recheck"))
        self.get_logger().info(
            f"controller: {self.n} heads, {sim.run.assign}/{p.model}, profiles {s.profile_method}, "
            f"{self.rate:g} Hz, odometry timeout {self.timeout:g} s, frame {self.spray_frame!r} "
            f"(pose from {self.pose_topic})"
            + (f", drives {drives if isinstance(drives, str) else len(drives)}" if drives else ""))

    # ------------------------------------------------------------------ clocks
    def _clocks(self) -> tuple[float, float]:
        """``(ROS time, controller clock)`` read together (s)."""
        mono = time.monotonic()
        return _node.now_s(self), mono

    # ------------------------------------------------------------------ input
    def _drop(self, topic: str, exc: M.MalformedMessage) -> None:
        key = f"{topic}.{exc.reason}"
        self.dropped[key] = self.dropped.get(key, 0) + 1
        self.last_drop = f"{topic}: {exc}"
        self.get_logger().warning(f"dropped {topic} message: {exc}", throttle_duration_sec=1.0)
        self._diagnostics_event(_node.now_s(self))

    def _is_new(self, xy: np.ndarray) -> np.ndarray:
        """Which detections match no target of the controller's map and no detection still waiting for the next
        cycle (within the merge radius): new weeds, which trigger a cycle at once."""
        match = self.ad.ctl.match
        new = np.array([match(float(x), float(y)) is None for x, y in xy.tolist()], dtype=bool)
        if new.any() and self._dets:
            waiting = np.vstack(self._dets)
            d2 = ((xy[new, None, :] - waiting[None, :, :]) ** 2).sum(axis=2)
            new[np.flatnonzero(new)[d2.min(axis=1) <= self.merge_r2]] = False
        return new

    def _on_weeds(self, msg: M.PoseArray) -> None:
        t_in = time.monotonic()
        try:
            xy = M.weeds_from_msg(msg, self.spray_frame, int(self.settings.max_weeds_per_message))
        except M.MalformedMessage as exc:
            self._drop("weeds", exc)
            return
        self.counts["weeds_msgs"] += 1
        new = self._is_new(xy)
        self.counts["weeds_repeated"] += int((~new).sum())
        self.counts["weeds_new"] += int(new.sum())
        if len(xy):  # the controller merges repeated ones (a pending target takes the newer position)
            self._dets.append(xy)
        if new.any() and self.mode == "running":
            self.counts["cycles_on_weeds"] += 1
            self._cycle("weeds")
            self.response_times.append(time.monotonic() - t_in)
            self.timer.reset()  # the next timed cycle a full period from now, not right after this one

    def _on_odom(self, msg: Odometry) -> None:
        try:
            stamp, x, y, yaw, v, _w = M.odometry_2d(msg, self.spray_frame)
        except M.MalformedMessage as exc:
            self._drop(self.pose_topic, exc)
            return
        now = _node.now_s(self)
        if stamp <= 0.0:
            stamp = now
        if now - stamp > self.timeout:
            self.counts["stale_on_arrival"] += 1
            return
        if self.odom is not None and stamp <= self.odom[0]:  # reordered or repeated: never back in time
            self.counts["odometry_duplicate" if stamp == self.odom[0] else "odometry_out_of_order"] += 1
            return
        tau = float(self.settings.speed_filter_s)
        if self.odom is None or not math.isfinite(self.speed) or tau <= 0:
            speed = v
        else:
            dt = max(0.0, stamp - self.odom[0])
            speed = self.speed + (1.0 - math.exp(-dt / tau)) * (v - self.speed)
        self.speed = speed
        self.odom = (stamp, x, y, yaw, v, now)
        self.last_fresh_receipt = now
        self.counts["odometry"] += 1

    def _on_reset_topic(self, _msg: Empty) -> None:
        self.get_logger().warning("the ~/reset topic (std_msgs/Empty) is deprecated and goes in the next release: "
                                  "call the ~/reset service (std_srvs/Trigger)", once=True)
        self._reset()

    def _on_reset_service(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self._reset()
        return response

    def _reset(self) -> tuple[bool, str]:
        """``~/reset``: after a drive fault the controller's reset; ``(success, message)``."""
        if self.hold_kind != "drive":
            text = f"nothing to reset: {self.mode}" + (f" ({self.hold_reason})" if self.hold_reason else "")
            self.get_logger().info(f"reset: {text}")
            return True, text
        ok = self._try_reset()
        return ok, ("drives reset; resuming on fresh odometry" if ok else self.hold_reason)

    def _apply_config(self, new: ncfg.NodeConfig, changed: list[str]) -> None:
        """A live parameter set (:func:`~bonnbot_opt.ros._node.watch_config`): only the live ones change."""
        self.cfg = new
        self.settings = new.controller
        self.safety = new.safety
        self.timeout = float(new.safety.odometry_timeout_s)
        self.diag.rate_hz = float(new.controller.diagnostics_rate)
        self._diagnostics_event(_node.now_s(self))

    def _try_reset(self) -> bool:
        ok, text = self.ad.reset()
        self.counts["resets"] += int(ok)
        self.get_logger().info(text) if ok else self.get_logger().error(text)
        if ok:
            self.hold_kind = "data"  # the next cycle resumes when the odometry is fresh
        else:
            self.hold_reason = text
        self._diagnostics_event(_node.now_s(self))
        return ok

    # ------------------------------------------------------------------ the cycle
    def _pose_now(self, now: float) -> tuple[float, float, float]:
        assert self.odom is not None
        stamp, x, y, yaw, _v, _r = self.odom
        dt = min(max(0.0, now - stamp), self.timeout)
        v = self.speed
        return x + v * dt * math.cos(yaw), y + v * dt * math.sin(yaw), yaw

    def _data_reason(self, now: float) -> str | None:
        if self.odom is None:
            return NO_ODOMETRY
        age = now - self.odom[5]
        if age > self.timeout:
            return f"stale odometry ({age:.3f} s > {self.timeout:g} s)"
        age = now - self.odom[0]
        if age > self.timeout:  # it came late: fresh by receipt, old by its stamp
            return f"stale odometry (stamped {age:.3f} s ago > {self.timeout:g} s)"
        if not (math.isfinite(self.speed) and self.speed >= self.settings.min_speed):
            return f"robot stopped ({self.speed:.3f} m/s < {self.settings.min_speed:g} m/s)"
        return None

    def _cycle(self, trigger: str) -> None:
        if self._shut:
            return
        now, mono = self._clocks()
        self.cycles += 1
        try:
            self._run_cycle(now, mono, trigger)
        finally:
            self._publish_pulses(now, mono)
            elapsed = time.monotonic() - mono
            self.cycle_times.append(elapsed)
            s = self.settings
            if s.markers_rate > 0 and now - self._last_markers >= 1.0 / s.markers_rate:
                self._publish_markers(now, mono)
            if self.diag.due(now):
                self._publish_diagnostics(now)

    def _run_cycle(self, now: float, mono: float, trigger: str) -> None:
        if self.hold_kind == "drive":
            if self.safety.drive_auto_reset and now - self._last_retry >= self.safety.drive_retry_s:
                self._last_retry = now
                self._try_reset()
            if self.hold_kind == "drive":
                self._publish_valves(now, mono, [])
                return
        reason = self._data_reason(now)
        if reason is not None and reason.startswith("stale") and trigger != "recheck" and self.mode == "running":
            self._recheck.trigger()  # decided within this executor round, after the queued odometry
            self.counts["rechecks"] += 1
            return
        if reason is not None:
            self._hold(now, mono, reason, "data")
            return
        if self.mode != "running":
            if self.mode == "hold" and not self.ad.running:
                ok, text = self.ad.reset()
                if not ok:
                    self._hold(now, mono, text, "drive")
                    return
            if self.mode == "hold":
                self.get_logger().info(f"resuming after {now - self.hold_since:.2f} s of hold ({self.hold_reason})")
            self.mode, self.hold_kind, self.hold_reason = "running", None, ""
            if self._lane_pose is None:
                self._lane_pose = self._pose_now(now)
            self._diagnostics_event(now)
        dets = np.vstack(self._dets) if self._dets else np.zeros((0, 2))
        self._dets = []
        # a cycle a new weed triggers is quick: its far moves' QPs wait for the next timed cycle
        rep = self.ad.step(dets, self._pose_now(now), self.speed, mono, quick=trigger == "weeds")
        self.last_plan_s = rep.plan_s
        self.overruns += int(rep.overrun)
        self.fallbacks += int(rep.fallbacks)
        self.deferred += int(rep.deferred)
        if not self.ad.running:  # the controller tripped itself: a drive fault or a lost drive
            self._hold(now, mono, f"drive: {self.ad.fault}", "drive")
            return
        self._maybe_publish_traj(now, mono, force=trigger == "weeds")
        self._publish_valves(now, mono, self.ad.sprays(mono))

    def _hold(self, now: float, mono: float, reason: str, kind: str) -> None:
        first = self.mode != "hold" or (kind == "drive" and self.hold_kind != "drive")
        if first:
            # a hold on data is what the node is for (no pose yet at start, stale odometry when the robot's
            # inputs stop): a warning at most; a drive that fails is an error
            waiting = reason == NO_ODOMETRY
            level = logging.ERROR if kind == "drive" else logging.INFO
            self.ad.trip(reason, mono, level)  # valves closed and axes halted before anything is published
            self._publish_standstill(now, mono)
            self.mode, self.hold_kind = "hold", kind
            self.hold_since = now
            self.hold_cycle = self.cycles
            self.holds += 1
            text = f"hold: valves closed, heads stopped: {reason}"
            if waiting:
                self.get_logger().info(text)
            elif kind == "drive":
                self.get_logger().error(text)
            else:
                self.get_logger().warning(text)
        self.hold_reason = reason
        self._publish_valves(now, mono, [])
        if first:
            self._diagnostics_event(now)

    # ------------------------------------------------------------------ output
    def _pose_at(self, t_ros: float) -> tuple[float, float, float] | None:
        """The robot's world pose at ROS time ``t_ros``: the latest odometry carried there at the filtered speed
        (as :meth:`_pose_now`, at most ``odometry_timeout_s`` either way); ``None`` before the first."""
        if self.odom is None:
            return None
        stamp, x, y, yaw, _v, _r = self.odom
        dt = min(max(-self.timeout, t_ros - stamp), self.timeout)
        v = self.speed if math.isfinite(self.speed) else 0.0
        return x + v * dt * math.cos(yaw), y + v * dt * math.sin(yaw), yaw

    def _publish_pulses(self, now: float, mono: float) -> None:
        """Every pulse the valve bank opened or skipped since the last cycle, one ``as_applied`` message each."""
        off = now - mono
        rows = self.ad.pulses(lambda t: self._pose_at(t + off), self._lane_pose, self._datum)
        for r in rows:
            r["t_s"] = float(r["t_s"]) + off
            self.pub_applied.publish(M.as_applied_msg(r, self.spray_frame))
            self.counts["as_applied_pulses" if r["commanded"] else "as_applied_skipped"] += 1

    def _publish_valves(self, now: float, mono: float, intervals: list[tuple[int, float, float]]) -> None:
        off = now - mono
        ros_iv = [(i, a + off, b + off) for i, a, b in intervals]
        self.pub_valves.publish(M.valves_trajectory(now, self.frames.base, self.n, ros_iv))
        self.counts["valve_msgs"] += 1

    def _maybe_publish_traj(self, now: float, mono: float, force: bool = False) -> None:
        last = self._last_traj
        keepalive_due = last is None or now - last[0] >= self.settings.trajectory_keepalive_s
        if not force and not keepalive_due and self.ad.revision == self._last_revision:
            return  # the commanded motion is the one last published
        dt = float(self.settings.trajectory_dt)
        horizon = min(max(self.ad.horizon_end(mono) - mono, 0.0), 30.0)
        m = int(math.floor(horizon / dt + 1e-9)) + 2
        t_rel = np.arange(m) * dt
        P, V, A = self.ad.sample(mono + t_rel)
        self._last_revision = self.ad.revision
        changed = True
        if not force and last is not None and now - last[0] < self.settings.trajectory_keepalive_s:
            s0, t0, P0 = last
            u = now + t_rel - s0
            if abs((s0 + t0[-1]) - (now + t_rel[-1])) <= dt + 1e-9 and u[0] >= t0[0]:
                old = np.array([np.interp(u, t0, P0[i]) for i in range(self.n)])
                changed = float(np.abs(old - P).max()) > CHANGE_TOL_M
        if changed:
            self._send_traj(now, t_rel, P, V, A)

    def _send_traj(self, now: float, t_rel: np.ndarray, P: np.ndarray, V: np.ndarray, A: np.ndarray) -> None:
        self.pub_traj.publish(M.joint_trajectory(now, self.frames.base, self.head_names, t_rel, P, V, A))
        self._last_traj = (now, t_rel, P)
        self.counts["trajectories"] += 1

    def _publish_standstill(self, now: float, mono: float) -> None:
        P, _, _ = self.ad.sample(np.array([mono]))
        z = np.zeros_like(P)
        self._send_traj(now, np.zeros(1), P, z, z)

    def _publish_markers(self, now: float, mono: float) -> None:
        self._last_markers = now
        if self.odom is None:
            return
        running = self.mode == "running"
        pose = self._pose_now(now) if running else self.odom[1:4]
        xy, st = self.ad.targets()
        P, _, _ = self.ad.sample(np.array([mono]))
        heads_xy = tool_to_world(-self.ad.offsets, P[:, 0], pose, self.ad.mount_x, self.ad.mount_y)
        routes = self.ad.routes(mono, pose, self.speed if running else 0.0)
        self.pub_markers.publish(M.markers(now, self.spray_frame, xy, st, routes, heads_xy, self.footprint))

    def diagnostics(self, now: float) -> list[Any]:
        """The node's diagnostic statuses (planner, safety, input, drives)."""
        ct = np.asarray(self.cycle_times, dtype=float)
        rt = np.asarray(self.response_times, dtype=float)
        counts = self.ad.counts()
        planner = {"cycles": self.cycles, "cycle_rate_hz": self.rate, "deadline_s": self.settings.deadline_s,
                   "deadline_overruns": self.overruns, "profile_fallbacks": self.fallbacks,
                   "profile_deferred_moves": self.deferred,
                   "cycle_time_last_ms": float(ct[-1] * 1e3) if ct.size else 0.0,
                   "cycle_time_p95_ms": float(np.percentile(ct, 95) * 1e3) if ct.size else 0.0,
                   "plan_time_last_ms": self.last_plan_s * 1e3, "controller_state": str(self.ad.ctl.state),
                   "weeds_response_p50_ms": float(np.percentile(rt, 50) * 1e3) if rt.size else 0.0,
                   "weeds_response_p95_ms": float(np.percentile(rt, 95) * 1e3) if rt.size else 0.0,
                   **{f"targets_{k}": v for k, v in counts.items()}, **self.counts}
        msg = f"{counts['pending']} pending, {counts['committed']} committed, {counts['sprayed']} sprayed"
        st = [M.status("bonnbot_controller: planner", "warn" if self.overruns else "ok", msg, planner)]
        age = now - self.odom[5] if self.odom is not None else math.inf
        safety = {"state": self.mode, "hold": self.hold_kind or "", "reason": self.hold_reason,
                  "odometry_age_s": age, "odometry_timeout_s": self.timeout, "holds": self.holds,
                  "hold_since": self.hold_since, "hold_cycle": self.hold_cycle,
                  "last_fresh_odometry": self.last_fresh_receipt, "speed_mps": self.speed}
        lv = {"running": "ok", "waiting": "warn", "hold": "error"}[self.mode]
        text = self.mode + (f": {self.hold_reason}" if self.hold_reason else "")
        st.append(M.status("bonnbot_controller: safety", lv, text, safety))
        inp: dict[str, object] = {f"dropped.{k}": v for k, v in sorted(self.dropped.items())}
        inp["dropped_total"] = sum(self.dropped.values())
        inp["last_drop"] = self.last_drop
        st.append(M.status("bonnbot_controller: input", "warn" if self.dropped else "ok",
                           f"{sum(self.dropped.values())} messages dropped", inp))
        if self.with_drives:
            dv: dict[str, object] = {"fault": self.ad.fault or ""}
            states = self.ad.drive_status()
            dv.update(states)
            faulted = self.hold_kind == "drive"
            st.append(M.status("bonnbot_controller: drives", "error" if faulted else "ok",
                               self.hold_reason if faulted else "ok", dv))
            for i, addr in enumerate(self.ad.drive_addresses()):  # one status per drive: hardware_id its address
                state = str(states.get(f"head_{i}", ""))
                bad = state.startswith("no answer") or f"axis {i}" in (self.ad.fault or "")
                st.append(M.status(f"bonnbot_controller: drive head_{i}", "error" if bad else "ok", state,
                                   {"head": i, "address": addr, "state": state}, hardware_id=addr))
        return st

    def _diagnostics_event(self, now: float) -> None:
        if self.diag.event(now):
            self._publish_diagnostics(now)

    def _publish_diagnostics(self, now: float) -> None:
        self.diag.published(now)
        self.pub_diag.publish(M.diagnostic_array(now, self.diagnostics(now)))

    # ------------------------------------------------------------------ shutdown
    def arm(self) -> None:
        """Arm the drive watchdog: the controller runs (the axes came up in the constructor)."""
        self.ad.arm()

    def shutdown(self) -> None:
        """Close the valves first (the bank, then the controller halts the axes), then publish the closed state
        and a standstill."""
        self._shut = True
        self.timer.cancel()
        now, mono = self._clocks()
        P, _, _ = self.ad.sample(np.array([mono]))
        try:
            self.ad.shutdown()
        except Exception:  # noqa: BLE001 - go on: the published closed state matters too
            self.get_logger().error("controller shutdown failed")
        self._publish_valves(now, mono, [])
        self._publish_pulses(now, mono)  # the pulses since the last cycle, and those the shutdown cancelled
        z = np.zeros_like(P)
        self._send_traj(now, np.zeros(1), P, z, z)
        self.mode, self.hold_kind, self.hold_reason = "hold", "data", "shutdown"
        self._publish_diagnostics(now)
        self.get_logger().info("shutdown: valves closed, heads stopped")


def main(base: ncfg.NodeConfig, ros_args: list[str] | None, *, drives: Any = None, valves: Any = None) -> int:
    """Run the node until SIGINT/SIGTERM (the ``bonnbot-opt ros controller`` command)."""
    return _node.run(ros_args, lambda: ControllerNode(base, drives, valves=valves),
                     shutdown=lambda n: n.shutdown(), ready=lambda n: n.arm())
