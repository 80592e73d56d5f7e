"""The localisation node: the project's EKF (:mod:`bonnbot_opt.localization.ekf`) on wheel odometry, a GNSS fix
and a dual-antenna heading, publishing ``odometry/filtered``.

What it shares with robot_localization's ``ekf_node`` + ``navsat_transform_node`` pair, and what not (so it is
*not* a drop-in): the output is compatible — ``nav_msgs/Odometry`` on ``odometry/filtered`` with the world frame
in ``header.frame_id``, ``base_link`` in ``child_frame_id``, pose and twist covariances, REP 103/105 frames, a
fixed output ``frequency`` on request — so a consumer of robot_localization's output can take it. The input side
differs: the topics are ``wheel/odometry``, ``gnss/fix`` and ``gnss/heading`` (not ``odometry/wheel``,
``gps/fix``, ``imu/data``; remap with ``-r``), the parameters are this project's (``ekf.*``, ``gnss.*``, see
:mod:`bonnbot_opt.ros.config`; no ``odom0_config`` vectors, no ``process_noise_covariance``), the state is planar
``[x, y, yaw, odometry scale]``, the datum is a parameter (no ``datum`` service, no ``fromLL``), and **no TF is
broadcast** (``tf2_msgs`` is not among the installable message packages), so nothing here replaces ``map →
odom → base_link`` transforms.

Topics (relative names; remap with ``--ros-args -r``):

==================  ==========================  =======================================================
``wheel/odometry``  ``nav_msgs/Odometry`` in     wheel odometry in ``frames.odom``; consecutive poses give the
                                                 increments ``(ds, dθ)`` that drive the prediction
``gnss/fix``        ``sensor_msgs/NavSatFix`` in  position; turned into ENU metres on the tangent plane at
                                                 ``gnss.datum_*``; ``position_covariance`` used when its type is
                                                 known (``gnss.use_fix_covariance``)
``gnss/heading``    ``sensor_msgs/Imu`` in        dual-antenna heading as the Imu *orientation* (yaw, ENU, REP 103;
                                                 ``orientation_covariance[8]`` its variance) — the default; with
                                                 ``gnss.heading_type:=float64`` a ``std_msgs/Float64`` yaw (rad, ENU,
                                                 counter-clockwise from east; no stamp, so the receipt time is used)
``odometry/filtered`` ``nav_msgs/Odometry`` out  pose of ``frames.base`` in ``frames.world`` with the EKF's covariance,
                                                 twist = wheel speed × learnt odometry scale with its variance from the
                                                 filter (scale variance and the odometry noise model); one per wheel
                                                 odometry message, stamped with its time, or at
                                                 ``localization.frequency`` Hz carried to now
``/diagnostics``    ``diagnostic_msgs/DiagnosticArray`` out  counters, gating, state (``localization.diagnostics_rate``,
                                                 and on a dropped message at most every 0.2 s); absolute
==================  ==========================  =======================================================

Time alignment is that of :func:`~bonnbot_opt.localization.ekf.run_ekf`: GNSS measurements wait in a queue until
wheel odometry passes their stamp; the increment is then split at the measurement's time, so online and
offline filtering give the same result. A measurement older than the last odometry sample is applied at once
(counted as ``late``). The filter starts at the first fix (position) and heading (yaw; the wheel odometry's
yaw when ``ekf.use_heading`` is false). Malformed input (non-finite values, wrong frame, no fix, bad
quaternion, time going backwards) is dropped and counted, never fatal.

Mounting (``gnss.antenna_x``, ``gnss.antenna_y``, ``gnss.heading_offset``): the fix is the antenna's position, so
the filter's measurement model is ``base + R(yaw)·lever``
(:meth:`~bonnbot_opt.localization.ekf.PoseEKF.update_position`), and the estimate is ``base_link``'s; the
measured heading minus ``heading_offset`` is ``base_link``'s yaw.
Parameters in :data:`~bonnbot_opt.ros.config.LIVE_PARAMETERS` (noise model, gating, mounting) are applied by
``ros2 param set`` after the start-up checks; the others are read-only.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import math
from typing import Any

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, NavSatFix
from std_msgs.msg import Float64

from bonnbot_opt.localization.ekf import EkfConfig, PoseEKF
from bonnbot_opt.localization.nmea import LocalTangentPlane
from bonnbot_opt.ros import _node
from bonnbot_opt.ros import config as rcfg
from bonnbot_opt.ros import messages as M
from bonnbot_opt.ros.geometry import wrap

log = logging.getLogger(__name__)

SENSOR_QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.BEST_EFFORT)
OUT_QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
#: Measurements older than this behind the filter (s) are dropped rather than applied.
MAX_LATE_S = 1.0


class LocalizationNode(Node):
    """See the module docstring. ``base`` is the configuration from defaults and ``--config``."""

    def __init__(self, base: rcfg.NodeConfig, name: str = "localization") -> None:
        super().__init__(name)
        self.cfg = _node.declare_config(self, "localization", base)
        f, g = self.cfg.frames, self.cfg.gnss
        self.frames = f
        self.ekf_cfg = self.cfg.ekf.ekf_config()
        self.backend = self.cfg.ekf.backend
        self.ltp = LocalTangentPlane(g.datum_latitude, g.datum_longitude, g.datum_altitude)
        self._set_gnss(g)
        self.frequency = float(self.cfg.localization.frequency)
        self.diag = _node.EventDiagnostics(self.cfg.localization.diagnostics_rate)
        #: the last published estimate: stamp, pose, twist, pose covariance (3×3), twist variances
        self._latest: tuple[float, float, float, float, float, float, Any, tuple[float, float]] | None = None
        self.ekf: PoseEKF | None = None
        self._prev: tuple[float, float, float, float] | None = None
        self._queue: list[tuple[float, int, str, tuple[Any, ...]]] = []
        self._seq = itertools.count()
        self._last_fix: tuple[float, float, float, float | None] | None = None
        self._last_heading: tuple[float, float, float | None] | None = None
        self.counts: dict[str, int] = {k: 0 for k in (
            "odometry", "fixes_used", "fixes_gated", "headings_used", "headings_gated", "late", "published",
            "stale_skipped")}
        self.dropped: dict[str, int] = {}
        self.last_drop = ""
        self.pub = self.create_publisher(Odometry, "odometry/filtered", OUT_QOS)
        self.diag_pub = self.create_publisher(M.DiagnosticArray, "/diagnostics", OUT_QOS)  # absolute (REP 107)
        self.create_subscription(Odometry, "wheel/odometry", self._on_odom, SENSOR_QOS)
        self.create_subscription(NavSatFix, "gnss/fix", self._on_fix, SENSOR_QOS)
        if g.heading_type == "imu":
            self.create_subscription(Imu, "gnss/heading", self._on_imu, SENSOR_QOS)
        else:
            self.create_subscription(Float64, "gnss/heading", self._on_yaw, SENSOR_QOS)
        self.create_timer(0.05, self._diagnostics_tick)
        if self.frequency > 0:
            self.create_timer(1.0 / self.frequency, self._publish_at_rate)
        _node.watch_config(self, "localization", lambda: self.cfg, self._apply_config)
        self.get_logger().info(f"localization: EKF ({self.backend}) on wheel/odometry + gnss/fix + gnss/heading "
                               f"({g.heading_type}), datum {g.datum_latitude:.6f} {g.datum_longitude:.6f}")

    # ------------------------------------------------------------------ input
    def _drop(self, topic: str, exc: M.MalformedMessage) -> None:
        key = f"{topic}.{exc.reason}"
        self.dropped[key] = self.dropped.get(key, 0) + 1
        self.last_drop = f"{topic}: {exc}"
        self.get_logger().warning(f"dropped {topic} message: {exc}", throttle_duration_sec=1.0)
        if self.diag.event(_node.now_s(self)):
            self._publish_diagnostics()

    def _set_gnss(self, g: rcfg.GnssSettings) -> None:
        self.min_status = int(g.min_status)
        self.use_cov = bool(g.use_fix_covariance)
        self.lever = (float(g.antenna_x), float(g.antenna_y))
        self.heading_offset = float(g.heading_offset)

    def _apply_config(self, new: rcfg.NodeConfig, changed: list[str]) -> None:
        """A live parameter set (:func:`~bonnbot_opt.ros._node.watch_config`): noise model, gating, mounting."""
        self.cfg = new
        self.ekf_cfg = new.ekf.ekf_config()
        if self.ekf is not None:
            self.ekf.set_config(self.ekf_cfg)
        self._set_gnss(new.gnss)
        self.diag.rate_hz = float(new.localization.diagnostics_rate)

    def _stamp(self, t: float) -> float:
        return t if t > 0 else _node.now_s(self)

    def _on_fix(self, msg: NavSatFix) -> None:
        try:
            t, lat, lon, alt, sigma = M.fix_from_msg(msg, self.min_status, self.use_cov)
            e_arr, n_arr, _ = self.ltp.to_enu(lat, lon, alt if math.isfinite(alt) else None)
            e, n = float(e_arr), float(n_arr)
            if not (math.isfinite(e) and math.isfinite(n)):
                raise M.MalformedMessage("nan", "fix does not map to the tangent plane")
        except M.MalformedMessage as exc:
            self._drop("gnss/fix", exc)
            return
        t = self._stamp(t)
        self._last_fix = (t, e, n, sigma)
        self._enqueue(t, "pos", (e, n, sigma))

    def _on_imu(self, msg: Imu) -> None:
        try:
            t, yaw, sigma = M.yaw_from_imu(msg)
        except M.MalformedMessage as exc:
            self._drop("gnss/heading", exc)
            return
        self._heading(self._stamp(t), yaw, sigma)

    def _on_yaw(self, msg: Float64) -> None:
        if not math.isfinite(msg.data):
            self._drop("gnss/heading", M.MalformedMessage("nan", "yaw is not finite"))
            return
        self._heading(_node.now_s(self), wrap(float(msg.data)), None)

    def _heading(self, t: float, yaw: float, sigma: float | None) -> None:
        yaw = wrap(yaw - self.heading_offset)  # base_link's yaw
        self._last_heading = (t, yaw, sigma)
        if self.ekf_cfg.use_heading:
            self._enqueue(t, "yaw", (yaw, sigma))

    def _enqueue(self, t: float, kind: str, value: tuple[Any, ...]) -> None:
        if self.ekf is None:
            return  # before the start only the latest fix and heading matter (kept above)
        heapq.heappush(self._queue, (t, next(self._seq), kind, value))

    def _apply(self, kind: str, value: tuple[Any, ...]) -> None:
        assert self.ekf is not None
        if kind == "pos":
            ok = self.ekf.update_position(value[0], value[1], value[2], lever=self.lever)
            self.counts["fixes_used" if ok else "fixes_gated"] += 1
        else:
            ok = self.ekf.update_heading(value[0], value[1])
            self.counts["headings_used" if ok else "headings_gated"] += 1

    def _try_start(self, t: float, odom_yaw: float) -> bool:
        if self._last_fix is None:
            return False
        if self.ekf_cfg.use_heading:
            if self._last_heading is None:
                return False
            yaw = self._last_heading[1]
        else:
            yaw = odom_yaw
        _, e, n, _ = self._last_fix
        ax, ay = self.lever  # the fix is the antenna's: base_link = antenna − R(yaw)·lever
        e, n = e - (math.cos(yaw) * ax - math.sin(yaw) * ay), n - (math.sin(yaw) * ax + math.cos(yaw) * ay)
        self.ekf = PoseEKF(self.ekf_cfg, (e, n, yaw), backend=self.backend)
        self.get_logger().info(f"EKF started at ({e:.3f}, {n:.3f}) m, yaw {math.degrees(yaw):.2f} deg")
        return True

    def _on_odom(self, msg: Odometry) -> None:
        try:
            t, x, y, yaw, _v, _w = M.odometry_2d(msg, self.frames.odom)
        except M.MalformedMessage as exc:
            self._drop("wheel/odometry", exc)
            return
        t = self._stamp(t)
        self.counts["odometry"] += 1
        prev = self._prev
        if prev is None:
            self._prev = (t, x, y, yaw)
            if self.ekf is None:
                self._try_start(t, yaw)
            return
        t0, x0, y0, yaw0 = prev
        span = t - t0
        if span <= 0.0:
            if span < -MAX_LATE_S:  # the clock jumped back (a restarted driver or bag): start over from here
                self._prev = (t, x, y, yaw)
            self._drop("wheel/odometry", M.MalformedMessage("time", f"stamp {t:.3f} s not after {t0:.3f} s"))
            return
        self._prev = (t, x, y, yaw)
        dth = wrap(yaw - yaw0)
        mid = yaw0 + 0.5 * dth
        ds = (x - x0) * math.cos(mid) + (y - y0) * math.sin(mid)
        if self.ekf is None:
            self._try_start(t, yaw)
            return
        ekf = self.ekf
        done = 0.0
        while self._queue and self._queue[0][0] <= t:
            tm, _, kind, value = heapq.heappop(self._queue)
            if tm < t0 - MAX_LATE_S:
                self.counts["late"] += 1
                continue
            frac = (tm - t0) / span
            if frac > done:
                ekf.predict(ds * (frac - done), dth * (frac - done), span * (frac - done))
                done = frac
            elif frac < 0:
                self.counts["late"] += 1
            self._apply(kind, value)
        if done < 1.0:
            ekf.predict(ds * (1.0 - done), dth * (1.0 - done), span * (1.0 - done))
        xs = ekf.x
        P = ekf.P
        pose = (float(xs[0]), float(xs[1]), float(xs[2]))
        speed, yaw_rate = float(xs[3]) * ds / span, dth / span
        tv = twist_variance(self.ekf_cfg, float(xs[3]), float(P[3, 3]), ds, span)
        self._latest = (t, *pose, speed, yaw_rate, P[:3, :3], tv)
        if self.frequency <= 0:
            self.pub.publish(M.odometry_msg(t, self.frames.world, self.frames.base, pose, speed, yaw_rate, P[:3, :3],
                                            twist_var=tv))
            self.counts["published"] += 1

    def _publish_at_rate(self) -> None:
        """``localization.frequency``: the latest estimate carried to now at its twist (covariance grown by the
        twist's over that time); nothing when the estimate is older than :data:`MAX_LATE_S` (stale: say so by
        silence, the controller then holds)."""
        if self._latest is None:
            return
        now = _node.now_s(self)
        t, x, y, yaw, v, w, cov, tv = self._latest
        dt = now - t
        if dt > MAX_LATE_S:
            self.counts["stale_skipped"] += 1
            return
        dt = max(dt, 0.0)
        mid = yaw + 0.5 * w * dt
        pose = (x + v * dt * math.cos(mid), y + v * dt * math.sin(mid), wrap(yaw + w * dt))
        c = np.array(cov, dtype=float)
        c[0, 0] += tv[0] * dt * dt * math.cos(mid) ** 2
        c[1, 1] += tv[0] * dt * dt * math.sin(mid) ** 2
        c[2, 2] += tv[1] * dt * dt
        self.pub.publish(M.odometry_msg(now, self.frames.world, self.frames.base, pose, v, w, c, twist_var=tv))
        self.counts["published"] += 1

    # ------------------------------------------------------------------ output
    def _diagnostics_tick(self) -> None:
        if self.diag.due(_node.now_s(self)):
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        self.diag.published(_node.now_s(self))
        values: dict[str, object] = dict(self.counts)
        values.update({f"dropped.{k}": v for k, v in sorted(self.dropped.items())})
        values["last_drop"] = self.last_drop
        if self.ekf is not None:
            x, P = self.ekf.x, self.ekf.P
            values.update(scale_k=float(x[3]), sigma_x_m=math.sqrt(P[0, 0]), sigma_y_m=math.sqrt(P[1, 1]),
                          sigma_yaw_deg=math.degrees(math.sqrt(P[2, 2])), last_nis=float(self.ekf.last_nis))
            level, text = ("warn", "input dropped") if self.dropped else ("ok", "running")
        else:
            level, text = "warn", "waiting for the first fix" + (" and heading" if self.ekf_cfg.use_heading else "")
        st = M.status("bonnbot_localization: ekf", level, text, values)
        self.diag_pub.publish(M.diagnostic_array(_node.now_s(self), [st]))


def twist_variance(cfg: EkfConfig, k: float, var_k: float, ds: float, span: float) -> tuple[float, float]:
    """Variances of the published twist ``(v, ω)`` ((m/s)², (rad/s)²) for one wheel increment ``ds`` (m) over
    ``span`` (s): ``v = k·ds/span`` with the scale's variance from the filter and the increment's from the noise
    model (``sigma_ds_frac·|ds| + sigma_ds_min``), ``ω = dθ/span`` with ``sigma_dtheta²·span``."""
    sd = cfg.sigma_ds_frac * abs(ds) + cfg.sigma_ds_min
    var_v = ((ds / span) ** 2 * var_k + (k * sd / span) ** 2)
    var_w = cfg.sigma_dtheta ** 2 / span
    return float(var_v), float(var_w)


def main(base: rcfg.NodeConfig, ros_args: list[str] | None) -> int:
    """Run the node until SIGINT/SIGTERM (the ``bonnbot-opt ros localization`` command)."""
    _node.init(ros_args)
    try:
        node = LocalizationNode(base)
    except BaseException:
        _shutdown_quietly()
        raise
    return _node.spin(node, lambda: None)


def _shutdown_quietly() -> None:
    import rclpy

    if rclpy.ok():
        rclpy.try_shutdown()
