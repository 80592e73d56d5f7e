"""The simulation player: a simulated field's detections, wheel odometry and GNSS at real rate, and the score.

It plays a :class:`~bonnbot_opt.ros.scenario.Scenario` (the simulator's field and camera stand-in, a true
trajectory, the sensor models of :mod:`bonnbot_opt.localization.sensors`) on the topics the two other nodes use,
with each message stamped at its measurement time:

===================  =================================  =============================================
``wheel/odometry``   ``nav_msgs/Odometry``              ``player.odometry_rate`` Hz, frame ``frames.odom``
``gnss/fix``         ``sensor_msgs/NavSatFix``          ``gnss_model.rate_hz``, on the datum's tangent plane
``gnss/heading``     ``sensor_msgs/Imu`` (orientation)  with every fix (``std_msgs/Float64`` yaw: ``gnss.heading_type``)
``weeds``            ``geometry_msgs/PoseArray``        each camera frame with a new batch, frame ``frames.spray``
``vo.image_topic``   ``sensor_msgs/Image`` (``mono8``)  (when set) the rendered nadir camera at each frame time
``vo.depth_topic``   ``sensor_msgs/Image`` (``16UC1``)  (when set) its depth (mm), the same stamp
``sim/ground_truth`` ``nav_msgs/Odometry``              the true pose, with the wheel odometry
``sim/field``        ``visualization_msgs/MarkerArray`` weeds and crops, once (transient local, for RViz)
===================  =================================  =============================================

Images (:class:`~bonnbot_opt.ros.scenario.CameraSim`): the synthetic renderer's row under the true trajectory,
``vo.width`` × ``vo.height`` at ``camera.frame_rate``, from the lead-in on, stamped with the frame time. They are
rendered ahead (up to :data:`PRERENDER_FRAMES` before the run starts, then in the loop's idle time), so that
rendering (10–30 ms a frame on the shared cores) does not compete with the nodes for the CPU while they run.

It listens to ``odometry/filtered`` (to score the localisation) and the pose topic of ``frames.spray``
(``odometry/local`` for ``odom``: to put detections into that frame with the estimate at their capture),
``tool/trajectory`` and ``tool/valves`` (to score the sprays: :func:`~bonnbot_opt.ros.scenario.score`).
At the end it prints one JSON object (and writes it to ``--report``): ``loss_pct``, ``hit``, ``weeds``,
``sprays``, ``crop_hits``, the plain simulator's figures on the same field when asked (``--compare``: ``simulator``
with the true pose, ``simulator_localized`` on the ``frames.spray`` estimate the nodes had —
:func:`~bonnbot_opt.ros.scenario.localized_detections`), the localisation RMSE against the wheel odometry's, and
message counts.

Recording and replay (:mod:`bonnbot_opt.ros.recording`): ``--record BAG`` writes every topic above but the field
markers, and ``odometry/filtered``, ``tool/trajectory``, ``tool/valves``, as a rosbag2 (MCAP) with the player's
configuration and clock origin; ``--replay BAG`` rebuilds the same field from that configuration and plays the
bag's input messages (``weeds``, ``wheel/odometry``, ``gnss/*``, ``sim/ground_truth``) at their recorded times,
stamps moved to this run's clock, into whatever nodes run now, and scores their sprays the same way.

A lossy network (``--lossy loss=0.1,dup=0.05,reorder=0.05,delay=0-0.2,seed=1``, DESIGN §17.3): every input
above that a node subscribes (``weeds``, ``wheel/odometry``, ``gnss/fix``, ``gnss/heading``; not the images) and the
controller's pose, which the player relays from ``frames.spray``'s pose topic to ``lossy/`` + that topic (start the
controller with ``-r controller:odometry/filtered:=lossy/odometry/filtered``; ``ros bringup --lossy`` does), go
through a :class:`~bonnbot_opt.ros.lossy_link.LossyLink` each. The report adds ``lossy`` (per topic ``sent``,
``dropped``, ``duplicated``, ``reordered``, ``delayed``), ``controller_inputs`` (the controller's counts of poses
taken, dropped out of order or repeated, stale on arrival) and ``checks``
(:func:`~bonnbot_opt.ros.lossy_link.pose_checks`: the valve log against the relayed pose stamps).

It waits (``player.wait_s``) until something subscribes to ``weeds`` (and to ``wheel/odometry`` unless
``player.wait_localization`` is false), then drives ``player.lead_in_s`` towards the lane before the first weed
is seen, so that the EKF has started and the measured speed settled.
"""

from __future__ import annotations

import json
import logging
import math
import time
from typing import Any

import numpy as np
from geometry_msgs.msg import Point
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image, Imu, NavSatFix
from std_msgs.msg import ColorRGBA, Float64
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import Marker, MarkerArray

from bonnbot_opt.localization.nmea import LocalTangentPlane
from bonnbot_opt.ros import _node
from bonnbot_opt.ros import messages as M
from bonnbot_opt.ros import node_config as ncfg
from bonnbot_opt.ros import scenario as S
from bonnbot_opt.ros.geometry import wrap
from bonnbot_opt.ros.lossy_link import RELAY_PREFIX, LinkRates, LossyLink, pose_checks

log = logging.getLogger(__name__)

QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
#: How long the end of a lossy run waits for the links to empty and the controller's diagnostics to follow (s).
LOSSY_DRAIN_S = 3.0
#: The controller's input counters a lossy run reports (its ``planner`` diagnostics).
CONTROLLER_INPUTS = ("odometry", "odometry_out_of_order", "odometry_duplicate", "stale_on_arrival", "weeds_msgs")
#: Camera frames rendered before the run starts (60 s at 15 Hz, 150 MB of grey + depth at 320 × 180); the rest
#: are rendered in the play loop's idle time, a frame ahead of need.
PRERENDER_FRAMES = 900
IMAGE_QOS = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


class PlayerNode(Node):
    """See the module docstring."""

    def __init__(self, base: ncfg.NodeConfig, name: str = "player", *, record: str | None = None,
                 replay: Any = None, lossy: tuple[LinkRates, int] | None = None) -> None:
        super().__init__(name)
        self.cfg = _node.declare_config(self, "player", base)
        c = self.cfg
        self.frames = c.frames
        self.settings = c.player
        self.scn = S.build(c.sim, c.tool, c.player, c.odometry_model, c.gnss_model)
        g = c.gnss
        self.ltp = LocalTangentPlane(g.datum_latitude, g.datum_longitude, g.datum_altitude)
        self.heading_float = g.heading_type == "float64"
        self.est_t: list[float] = []
        self.est_pose: list[tuple[float, float, float]] = []
        self.pub_odom = self.create_publisher(Odometry, "wheel/odometry", QOS)
        self.pub_fix = self.create_publisher(NavSatFix, "gnss/fix", QOS)
        self.pub_heading = self.create_publisher(Float64 if self.heading_float else Imu, "gnss/heading", QOS)
        self.pub_weeds = self.create_publisher(M.PoseArray, "weeds", QOS)
        self.pub_truth = self.create_publisher(Odometry, "sim/ground_truth", QOS)
        self.pub_field = self.create_publisher(MarkerArray, "sim/field", LATCHED)
        self.vo = c.vo
        self.spray_frame = c.frames.spray_frame
        self.camera_sim: S.CameraSim | None = None
        self.image_times = np.zeros(0)
        self.render_s = 0.0
        self.publish_s = 0.0
        self._rendered: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._next_render = 0
        if self.vo.enabled:
            self.pub_image = self.create_publisher(Image, self.vo.image_topic, IMAGE_QOS)
            self.pub_depth = (self.create_publisher(Image, self.vo.depth_topic, IMAGE_QOS) if self.vo.depth_topic
                              else None)
            if replay is None:
                fps = float(c.sim.camera.frame_rate)
                self.camera_sim = S.CameraSim(self.scn, self.vo.camera(rate_hz=fps))
                k0 = math.ceil(self.scn.t_start * fps - 1e-9)
                self.image_times = np.arange(k0, math.floor(self.scn.t_end * fps) + 1) / fps
        self.create_subscription(Odometry, "odometry/filtered", self._on_estimate, QOS)
        #: the estimate detections are placed with (``frames.spray``'s pose topic): times (simulation s) and poses
        self.spray_t: list[float] = self.est_t if c.frames.spray_topic == "odometry/filtered" else []
        self.spray_pose: list[tuple[float, float, float]] = (
            self.est_pose if c.frames.spray_topic == "odometry/filtered" else [])
        if c.frames.spray_topic != "odometry/filtered":
            self.create_subscription(Odometry, c.frames.spray_topic, self._on_spray_estimate, QOS)
        self.create_subscription(JointTrajectory, "tool/trajectory", self._on_traj, QOS)
        self.create_subscription(JointTrajectory, "tool/valves", self._on_valves, QOS)
        self.create_subscription(M.DiagnosticArray, "diagnostics", self._on_diag, QOS)
        self.diag: dict[str, dict[str, str]] = {}
        self.valves = S.Timeline()
        self.heads = S.Timeline()
        self.counts = {"trajectory": 0, "valves": 0, "estimate": 0, "spray_estimate": 0, "weeds_msgs": 0, "weeds": 0,
                       "projected_with_truth": 0, "late_publish": 0, "images": 0, "rendered": 0}
        self.t0_clock = math.nan
        self._events: list[tuple[float, int, int]] = []
        self.finished = False
        self.report: dict[str, Any] = {}
        #: a :class:`~bonnbot_opt.ros.recording.Bag` whose input messages are played instead of the scenario's
        self.replay = replay
        self._replayed: list[Any] = []
        self._replay_pubs = {self.resolve_topic_name(t): (pub, cls) for t, pub, cls in (
            ("weeds", self.pub_weeds, M.PoseArray), ("wheel/odometry", self.pub_odom, Odometry),
            ("gnss/fix", self.pub_fix, NavSatFix), ("gnss/heading", self.pub_heading, Float64 if self.heading_float
                                                    else Imu), ("sim/ground_truth", self.pub_truth, Odometry))}
        if self.vo.enabled:  # images are recorded and replayed like every other input (DESIGN §8)
            self._replay_pubs[self.resolve_topic_name(self.vo.image_topic)] = (self.pub_image, Image)
            if self.pub_depth is not None:
                self._replay_pubs[self.resolve_topic_name(self.vo.depth_topic)] = (self.pub_depth, Image)
        #: per topic its lossy link and publisher (``--lossy``); the delivered poses ``(sent at, stamp)`` (clock s)
        self.links: dict[str, tuple[LossyLink, Any]] = {}
        self.lossy = lossy
        self.delivered_poses: list[tuple[float, float]] = []
        self.opens: list[float] = []
        self._diag_at = -math.inf
        self.relaying = False
        if lossy is not None:
            rates, seed = lossy
            self.relay_topic = RELAY_PREFIX + c.frames.spray_topic
            pubs = [("weeds", self.pub_weeds), ("wheel/odometry", self.pub_odom), ("gnss/fix", self.pub_fix),
                    ("gnss/heading", self.pub_heading),
                    (self.relay_topic, self.create_publisher(Odometry, self.relay_topic, QOS))]
            self.links = {t: (LossyLink(rates, seed * 101 + k), pub) for k, (t, pub) in enumerate(pubs)}
            self.create_subscription(Odometry, c.frames.spray_topic, self._relay_pose, QOS)
        self.recorder = None
        if record is not None:
            from bonnbot_opt.ros.recording import BagRecorder

            topics = {t: cls for t, (_pub, cls) in self._replay_pubs.items()}
            topics.update({"odometry/filtered": Odometry, "tool/trajectory": JointTrajectory,
                           "tool/valves": JointTrajectory, c.frames.spray_topic: Odometry})
            self.recorder = BagRecorder(self, record, topics, QOS)
            self.recorder.set_metadata("bonnbot.node_config", json.dumps(ncfg.unflatten(c.flat()), sort_keys=True))
            from bonnbot_opt import __version__

            self.recorder.set_metadata("bonnbot.version", str(__version__))

    # ------------------------------------------------------------------ listening
    def _sim_t(self, clock: float) -> float:
        return clock - self.t0_clock

    def _on_estimate(self, msg: Odometry) -> None:
        try:
            t, x, y, yaw, _, _ = M.odometry_2d(msg, None)
        except M.MalformedMessage:
            return
        if math.isfinite(self.t0_clock):
            self.est_t.append(self._sim_t(t))
            self.est_pose.append((x, y, yaw))
            self.counts["estimate"] += 1

    def _on_spray_estimate(self, msg: Odometry) -> None:
        try:
            t, x, y, yaw, _, _ = M.odometry_2d(msg, self.spray_frame)
        except M.MalformedMessage:
            return
        if math.isfinite(self.t0_clock):
            self.spray_t.append(self._sim_t(t))
            self.spray_pose.append((x, y, yaw))
            self.counts["spray_estimate"] += 1

    def _on_traj(self, msg: JointTrajectory) -> None:
        stamp, _names, t, P, _, _ = M.trajectory_arrays(msg)
        if len(t):
            self.heads.add(stamp, t, P)
            self.counts["trajectory"] += 1

    def _on_diag(self, msg: M.DiagnosticArray) -> None:
        for st in msg.status:
            self.diag[st.name] = {kv.key: kv.value for kv in st.values}
            if st.name == "bonnbot_controller: planner":
                self._diag_at = _node.now_s(self)

    def _relay_pose(self, msg: Odometry) -> None:
        if self.relaying:
            self._send(self.relay_topic, msg)

    def _on_valves(self, msg: JointTrajectory) -> None:
        stamp, _names, t, P, _, _ = M.trajectory_arrays(msg)
        if len(t) and self.links and bool((P > 0.5).any()):
            self.opens.append(stamp)
        if len(t):
            self.valves.add(stamp, t, P)
            self.counts["valves"] += 1

    # ------------------------------------------------------------------ playing
    def wait_for_peers(self) -> bool:
        """Wait until the controller (and the localisation) subscribed; False after ``player.wait_s``."""
        need_loc = self.settings.wait_localization

        relay = self.links[self.relay_topic][1] if self.links else None

        def ready() -> bool:
            return self.pub_weeds.get_subscription_count() > 0 and (
                not need_loc or self.pub_odom.get_subscription_count() > 0) and (
                relay is None or relay.get_subscription_count() > 0)

        return _node.wait_for(ready, self, float(self.settings.wait_s))

    def start(self) -> None:
        """Fix the clock (simulation time 0 is ``lead_in_s`` from now) and schedule every message."""
        scn = self.scn
        self.t0_clock = _node.now_s(self) - scn.t_start + 0.05
        ev: list[tuple[float, int, int]] = []
        if self.replay is not None:  # the bag's input messages at their recorded times (simulation time)
            t0_old = float(self.replay.custom["bonnbot.t0_clock"])
            self._shift = self.t0_clock - t0_old
            self._replayed = [m for m in self.replay.messages if m.topic in self._replay_pubs]
            ev += [(m.log_ns * 1e-9 - t0_old, 3, k) for k, m in enumerate(self._replayed)]
        else:
            ev += [(float(t), 0, k) for k, t in enumerate(scn.odometry.t.tolist())]
            ev += [(float(t), 1, k) for k, t in enumerate(scn.gnss.t.tolist())]
            ev += [(float(t), 2, k) for k, t in enumerate(scn.frame_times.tolist()) if len(scn.batches[k])]
            ev += [(float(t), 4, k) for k, t in enumerate(self.image_times.tolist())]
        if self.recorder is not None:
            self.recorder.set_metadata("bonnbot.t0_clock", repr(self.t0_clock))
        ev.sort()
        self._events = ev
        self._next = 0
        self.relaying = bool(self.links)
        self.pub_field.publish(self._field_markers())

    def step(self) -> bool:
        """Publish every message that is due; False once the run is over."""
        self.flush()
        now = self._sim_t(_node.now_s(self))
        ev = self._events
        while self._next < len(ev) and ev[self._next][0] <= now:
            t, kind, k = ev[self._next]
            if now - t > 0.05:
                self.counts["late_publish"] += 1
            self._publish(kind, k, t)
            self._next += 1
        return now <= self.scn.t_end

    def time_to_next(self) -> float:
        link_due = min((link.next_due() for link, _ in self.links.values()), default=math.inf) - _node.now_s(self)
        if self._next >= len(self._events):
            return max(0.0, min(0.01, link_due))
        return max(0.0, min(self._events[self._next][0] - self._sim_t(_node.now_s(self)), link_due))

    def _send(self, topic: str, msg: Any) -> None:
        """Publish ``msg`` on ``topic``, through its lossy link if it has one."""
        link, pub = self.links[topic]
        stamp = getattr(msg, "header", None)
        link.offer(msg, _node.now_s(self), key=M.stamp_s(stamp.stamp) if stamp is not None else None)

    def flush(self) -> None:
        """Publish what the lossy links deliver by now."""
        if not self.links:
            return
        now = _node.now_s(self)
        for topic, (link, pub) in self.links.items():
            for msg in link.due(now):
                pub.publish(msg)
                if topic == self.relay_topic:
                    self.delivered_poses.append((now, M.stamp_s(msg.header.stamp)))

    def draining(self, since: float) -> bool:
        """After the run (``since``: its end, clock s): whether a lossy link still holds messages or the
        controller's diagnostics have not followed the last delivered pose yet (at most :data:`LOSSY_DRAIN_S`)."""
        if not self.links or _node.now_s(self) - since > LOSSY_DRAIN_S:
            return False
        self.relaying = False
        last = self.delivered_poses[-1][0] if self.delivered_poses else -math.inf
        return any(math.isfinite(link.next_due()) for link, _ in self.links.values()) or self._diag_at <= last + 0.05

    def _out(self, topic: str, pub: Any, msg: Any) -> None:
        if self.links:
            self._send(topic, msg)
        else:
            pub.publish(msg)

    def _publish(self, kind: int, k: int, t: float) -> None:
        scn = self.scn
        stamp = self.t0_clock + t
        if kind == 3:
            self._publish_recorded(self._replayed[k])
        elif kind == 4:
            grey, depth = self._rendered.pop(k) if k in self._rendered else self._render(k)
            t_p = time.perf_counter()
            self.pub_image.publish(M.image_msg(stamp, "camera", grey, "mono8"))
            if self.pub_depth is not None:
                self.pub_depth.publish(M.image_msg(stamp, "camera", depth, "16UC1"))
            self.publish_s += time.perf_counter() - t_p
            self.counts["images"] += 1
        elif kind == 0:
            o = scn.odometry
            dt = 1.0 / float(self.settings.odometry_rate)
            v = float(o.ds[k]) / dt if k > 0 else 0.0
            w = float(o.dtheta[k]) / dt if k > 0 else 0.0
            self._out("wheel/odometry", self.pub_odom, M.odometry_msg(
                stamp, self.frames.odom, self.frames.base, (float(o.x[k]), float(o.y[k]), float(o.yaw[k])), v, w))
            tp = scn.truth_pose(t)[0]
            self.pub_truth.publish(M.odometry_msg(stamp, self.frames.world, self.frames.base,
                                                  (float(tp[0]), float(tp[1]), float(tp[2])), 0.0, 0.0))
        elif kind == 1:
            g = scn.gnss
            sa = float(self.cfg.gnss_model.sigma_axis)
            # the antenna sits at gnss.antenna_x/y on base_link and its heading reads gnss.heading_offset more
            yaw_true = float(scn.truth_pose(t)[0][2])
            ax, ay = float(self.cfg.gnss.antenna_x), float(self.cfg.gnss.antenna_y)
            ex = float(g.x[k]) + math.cos(yaw_true) * ax - math.sin(yaw_true) * ay
            ny = float(g.y[k]) + math.sin(yaw_true) * ax + math.cos(yaw_true) * ay
            lat, lon, alt = self.ltp.to_geodetic(ex, ny, 0.0)
            self._out("gnss/fix", self.pub_fix, M.navsatfix_msg(stamp, "gnss", float(lat), float(lon), float(alt), sa))
            if math.isfinite(float(g.heading[k])):
                sig = math.radians(float(self.cfg.gnss_model.sigma_heading_deg))
                hd = wrap(float(g.heading[k]) + float(self.cfg.gnss.heading_offset))
                self._out("gnss/heading", self.pub_heading,
                          Float64(data=hd) if self.heading_float else M.imu_heading_msg(stamp, "gnss", hd, sig))
        else:
            weeds = scn.batches[k]
            tc = scn.capture_times[k]
            est = None
            if self.settings.project == "estimate":
                est = S.interpolate_pose(tc, self.spray_t, self.spray_pose)
                if est is None:
                    self.counts["projected_with_truth"] += len(weeds)
            xy = S.perceived(scn, weeds, tc, est)
            self._out("weeds", self.pub_weeds, M.pose_array(xy, self.spray_frame, stamp))
            self.counts["weeds_msgs"] += 1
            self.counts["weeds"] += len(weeds)

    def _render(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        assert self.camera_sim is not None
        t_r = time.perf_counter()
        out = self.camera_sim.render(float(self.image_times[k]), k)
        self.render_s += time.perf_counter() - t_r
        self.counts["rendered"] += 1
        return out

    def render_ahead(self, n: int = 1) -> None:
        """Render the next ``n`` camera frames not rendered yet (kept until they are due)."""
        while n > 0 and self.camera_sim is not None and self._next_render < len(self.image_times):
            k = self._next_render
            self._rendered[k] = self._render(k)
            self._next_render += 1
            n -= 1

    def _publish_recorded(self, m: Any) -> None:
        """A recorded input message, its stamp moved by as much as this run's clock is from the recording's."""
        from rclpy.serialization import deserialize_message

        pub, cls = self._replay_pubs[m.topic]
        msg = deserialize_message(m.raw, cls)
        header = getattr(msg, "header", None)
        if header is not None:
            old = header.stamp.sec + header.stamp.nanosec * 1e-9
            header.stamp = M.time_msg(old + self._shift)
        pub.publish(msg)
        if cls is M.PoseArray:
            self.counts["weeds_msgs"] += 1
            self.counts["weeds"] += len(msg.poses)

    def _field_markers(self) -> MarkerArray:
        out = MarkerArray()
        stamp = M.time_msg(_node.now_s(self))
        for mid, (pts, color) in enumerate(((self.scn.field.weeds, (0.9, 0.1, 0.1)),
                                            (self.scn.field.crops, (0.1, 0.6, 0.1)))):
            m = Marker()
            m.header.frame_id, m.header.stamp, m.ns, m.id = self.frames.world, stamp, "sim/field", mid
            m.type, m.action = Marker.SPHERE_LIST, Marker.ADD
            m.pose.orientation.w = 1.0
            m.scale.x = m.scale.y = m.scale.z = 0.02
            m.color = ColorRGBA(r=color[0], g=color[1], b=color[2], a=1.0)
            for x, y in np.asarray(pts).reshape(-1, 2).tolist():
                m.points.append(Point(x=float(x), y=float(y), z=0.0))
            out.markers.append(m)
        return out

    # ------------------------------------------------------------------ the result
    def finish(self, compare: bool) -> dict[str, Any]:
        """Score the run (and the plain simulator on the same field with ``compare``)."""
        scn = self.scn
        rep: dict[str, Any] = S.score(scn, self.valves, self.heads, self.t0_clock)
        o = scn.odometry
        rep["odometry_rmse_m"] = S.position_rmse(o.t, np.column_stack([o.x, o.y]), scn)
        if self.est_t:
            rep["localization_rmse_m"] = S.position_rmse(np.array(self.est_t), np.array(self.est_pose)[:, :2], scn)
        else:
            rep["localization_rmse_m"] = None
        rep["messages"] = dict(self.counts)
        rep["spray_frame"] = self.spray_frame
        if self.counts["rendered"]:
            rep["render_ms_per_frame"] = 1e3 * self.render_s / self.counts["rendered"]
        if self.counts["images"]:  # the per-frame cost inside the play loop: message and publish
            rep["image_publish_ms_per_frame"] = 1e3 * self.publish_s / self.counts["images"]
        rep["diagnostics"] = {k: v for k, v in sorted(self.diag.items()) if not k.endswith(": input")}
        rep["duration_s"] = scn.t_end - scn.t_start
        rep["config"] = {"assign": scn.sim.run.assign, "model": scn.sim.platform.model,
                         "heads": scn.sim.platform.heads, "density": scn.sim.field.density,
                         "length": scn.sim.field.length, "seed": scn.sim.run.seed}
        if compare:
            from bonnbot_opt.sim.metrics import run_metrics
            from bonnbot_opt.sim.simulator import simulate

            keys = ("weeds", "hit", "loss_pct", "sprays", "crop_hits")
            m = run_metrics(simulate(scn.sim, scn.field))
            rep["simulator"] = {k: m[k] for k in keys}
            if self.spray_t:  # the simulator on the estimate the nodes sprayed with: what the localisation costs
                det = S.localized_detections(scn, self.spray_t, self.spray_pose)
                m = run_metrics(simulate(scn.sim, scn.field, det=det))  # type: ignore[arg-type]
                rep["simulator_localized"] = {k: m[k] for k in keys}
        planner = self.diag.get("bonnbot_controller: planner", {})
        rep["planned"] = sum(int(planner.get(f"targets_{k}", 0)) for k in ("committed", "sprayed", "refused"))
        if self.lossy is not None:
            self._lossy_report(rep, planner)
        if self.replay is not None:
            rep["replayed_messages"] = len(self._replayed)
        if self.recorder is not None:
            rep["recorded"] = {"bag": str(self.recorder.path), "messages": dict(self.recorder.counts)}
        self.report = rep
        return rep


    def _lossy_report(self, rep: dict[str, Any], planner: dict[str, str]) -> None:
        assert self.lossy is not None
        rates, seed = self.lossy
        rep["lossy"] = {"rates": {"loss": rates.loss, "dup": rates.duplicate, "reorder": rates.reorder,
                                  "delay_s": list(rates.delay_s)}, "seed": seed, "relay_topic": self.relay_topic,
                        "links": {t: dict(link.counts) for t, (link, _) in self.links.items()}}
        ci = {k: int(planner.get(k, 0)) for k in CONTROLLER_INPUTS}
        rep["controller_inputs"] = ci
        timeout = float(self.diag.get("bonnbot_controller: safety", {}).get("odometry_timeout_s", "nan"))
        rep["checks"] = pose_checks(self.opens, self.delivered_poses, timeout,
                                    ci["odometry_out_of_order"] + ci["odometry_duplicate"],
                                    sum(ci[k] for k in CONTROLLER_INPUTS[:4]))
        rep["checks"]["ok"] = all(v["ok"] for v in rep["checks"].values())


def main(base: ncfg.NodeConfig, ros_args: list[str] | None, *, report: str | None = None,
         compare: bool = False, record: str | None = None, replay: Any = None,
         lossy: tuple[LinkRates, int] | None = None) -> int:
    """Play the run, print the report (the ``bonnbot-opt ros play-sim`` command). Exit 1 when no controller
    subscribed within ``player.wait_s``; with ``lossy``, exit 3 when a check of the report failed."""
    import rclpy

    node = _node.build_node(ros_args, lambda: PlayerNode(base, record=record, replay=replay, lossy=lossy))
    rc = 0
    try:
        node.render_ahead(PRERENDER_FRAMES)  # while the other nodes start
        if not node.wait_for_peers():
            relay = (f" (and {node.relay_topic}: start the controller with -r controller:"
                     f"{node.frames.spray_topic}:={node.relay_topic})") if node.links else ""
            node.get_logger().error(f"no subscriber to weeds (and wheel/odometry){relay} within "
                                    f"{node.settings.wait_s:g} s: start the controller and localization nodes")
            rc = 1
        else:
            node.start()
            node.get_logger().info(f"playing {node.scn.field.n_weeds} weeds over {node.scn.field.length:g} m, "
                                   f"{node.scn.t_end - node.scn.t_start:.1f} s")
            while rclpy.ok() and node.step():
                if node.time_to_next() > 0.03:
                    node.render_ahead(1)
                rclpy.spin_once(node, timeout_sec=min(node.time_to_next(), 0.01))
            t_drain, t_end = time.monotonic() + 0.3, _node.now_s(node)
            while time.monotonic() < t_drain or node.draining(t_end):
                node.flush()
                rclpy.spin_once(node, timeout_sec=0.01)
            rep = node.finish(compare)
            text = json.dumps(rep, indent=2, allow_nan=False, default=float)
            print(text, flush=True)
            if report:
                from bonnbot_opt.io import write_text_atomic

                write_text_atomic(report, text + "\n")
            if lossy is not None and not rep["checks"]["ok"]:
                node.get_logger().error(f"lossy run: a check failed: {json.dumps(rep['checks'])}")
                rc = 3
    except KeyboardInterrupt:
        rc = 130
    finally:
        if node.recorder is not None:
            node.recorder.close()
        node.destroy_node()
        if rclpy.ok():
            rclpy.try_shutdown()
    return rc
