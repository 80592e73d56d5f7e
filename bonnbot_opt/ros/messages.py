"""Conversions between ROS 2 messages and numpy / plain values, with the input checks of every node.

A check that fails raises :class:`MalformedMessage` with a short ``reason`` key (``nan``, ``frame``, ``empty``,
``too_many``, ``quaternion``, ``status``, ``covariance``, ``encoding``, ``size``); the nodes drop such a message,
count it under that reason and report it on ``diagnostics`` — they never crash on input.

Times: ROS ``builtin_interfaces/Time`` ↔ float seconds (``stamp_s`` / ``time_msg``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, Pose, PoseArray, Quaternion, TransformStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Image, Imu, NavSatFix, NavSatStatus
from std_msgs.msg import ColorRGBA, String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from bonnbot_opt.ros.geometry import quaternion_from_yaw, yaw_from_quaternion

__all__ = [
    "MalformedMessage", "stamp_s", "time_msg", "duration_msg", "weeds_from_msg", "pose_array", "odometry_2d",
    "odometry_msg", "navsatfix_msg", "fix_from_msg", "imu_heading_msg", "yaw_from_imu", "joint_trajectory",
    "valves_trajectory", "valve_states", "trajectory_arrays", "diagnostic_array", "status", "LEVELS",
    "image_msg", "grey_from_msg", "rgb_from_msg", "depth_from_msg", "Image", "transform_msg", "TransformStamped",
    "as_applied_msg", "as_applied_from_msg", "AS_APPLIED_SCHEMA", "String",
]

LEVELS = {"ok": DiagnosticStatus.OK, "warn": DiagnosticStatus.WARN, "error": DiagnosticStatus.ERROR,
          "stale": DiagnosticStatus.STALE}


class MalformedMessage(ValueError):
    """A message that breaks an input rule; ``reason`` is a short key used in the diagnostics' counters."""

    def __init__(self, reason: str, detail: str) -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}")


#: The ``schema`` of an ``as_applied`` message's JSON (one pulse: the as-applied record's columns, DESIGN §16).
AS_APPLIED_SCHEMA = "bonnbot-opt/as-applied-pulse/v1"


# ------------------------------------------------------------------------------------------------ time
def stamp_s(stamp: Time) -> float:
    """``builtin_interfaces/Time`` → seconds."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def _sec_nsec(t: float) -> tuple[int, int]:
    """Seconds (>= 0) → whole seconds and nanoseconds, rounded to the nanosecond (``nsec < 10⁹``)."""
    sec = math.floor(t)
    nsec = int(round((t - sec) * 1e9))
    if nsec >= 1_000_000_000:
        sec, nsec = sec + 1, nsec - 1_000_000_000
    return int(sec), nsec


def time_msg(t: float) -> Time:
    """Seconds (>= 0) → ``builtin_interfaces/Time``."""
    sec, nsec = _sec_nsec(t)
    return Time(sec=sec, nanosec=nsec)


def duration_msg(dt: float) -> Duration:
    """Seconds (>= 0) → ``builtin_interfaces/Duration``."""
    sec, nsec = _sec_nsec(dt)
    return Duration(sec=sec, nanosec=nsec)


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


# ----------------------------------------------------------------------------------------------- weeds
def weeds_from_msg(msg: PoseArray, world_frame: str, max_poses: int) -> np.ndarray:
    """World positions ``(n, 2)`` (m) of a ``weeds`` message; raises :class:`MalformedMessage` for a wrong
    frame, no poses, more than ``max_poses``, or any non-finite coordinate (the whole message is dropped)."""
    if msg.header.frame_id != world_frame:
        raise MalformedMessage("frame", f"weeds in frame {msg.header.frame_id!r}, expected {world_frame!r}")
    n = len(msg.poses)
    if n == 0:
        raise MalformedMessage("empty", "weeds message without poses")
    if n > max_poses:
        raise MalformedMessage("too_many", f"{n} weeds in one message (limit {max_poses})")
    xy = np.array([(p.position.x, p.position.y) for p in msg.poses], dtype=float)
    if not np.isfinite(xy).all() or not all(math.isfinite(p.position.z) for p in msg.poses):
        raise MalformedMessage("nan", "weed position is not finite")
    return xy


def pose_array(xy: np.ndarray, frame_id: str, stamp: float) -> PoseArray:
    """World points ``(n, 2)`` (m) → ``geometry_msgs/PoseArray`` (identity orientations)."""
    msg = PoseArray()
    msg.header.frame_id = frame_id
    msg.header.stamp = time_msg(stamp)
    for x, y in np.asarray(xy, dtype=float).reshape(-1, 2).tolist():
        p = Pose()
        p.position.x, p.position.y = float(x), float(y)
        p.orientation.w = 1.0
        msg.poses.append(p)
    return msg


# -------------------------------------------------------------------------------------------- odometry
def odometry_2d(msg: Odometry, frame_id: str | None) -> tuple[float, float, float, float, float, float]:
    """``(stamp s, x m, y m, yaw rad, forward speed m/s, yaw rate rad/s)`` of an odometry message; raises
    :class:`MalformedMessage` on a wrong ``header.frame_id`` (when ``frame_id`` is given), non-finite values or
    an orientation that is not a rotation."""
    if frame_id is not None and msg.header.frame_id != frame_id:
        raise MalformedMessage("frame", f"odometry in frame {msg.header.frame_id!r}, expected {frame_id!r}")
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    tw = msg.twist.twist
    if not _finite(p.x, p.y, p.z, q.x, q.y, q.z, q.w, tw.linear.x, tw.linear.y, tw.angular.z):
        raise MalformedMessage("nan", "odometry pose or twist is not finite")
    try:
        yaw = yaw_from_quaternion(q.x, q.y, q.z, q.w)
    except ValueError as exc:
        raise MalformedMessage("quaternion", str(exc)) from None
    return stamp_s(msg.header.stamp), float(p.x), float(p.y), yaw, float(tw.linear.x), float(tw.angular.z)


def odometry_msg(stamp: float, frame_id: str, child_frame_id: str, pose: tuple[float, float, float],
                 speed: float, yaw_rate: float, cov_xy_yaw: np.ndarray | None = None,
                 twist_var: tuple[float, float] = (1e-4, 1e-4)) -> Odometry:
    """A planar ``nav_msgs/Odometry``: ``pose = (x, y, yaw)`` in ``frame_id``; ``cov_xy_yaw`` the 3×3 covariance of
    ``(x, y, yaw)`` (m², rad²; z, roll and pitch get 1e-6); twist in ``child_frame_id``."""
    msg = Odometry()
    msg.header.frame_id = frame_id
    msg.header.stamp = time_msg(stamp)
    msg.child_frame_id = child_frame_id
    msg.pose.pose.position.x, msg.pose.pose.position.y = float(pose[0]), float(pose[1])
    qx, qy, qz, qw = quaternion_from_yaw(pose[2])
    msg.pose.pose.orientation = Quaternion(x=qx, y=qy, z=qz, w=qw)
    cov = np.zeros((6, 6))
    cov[2, 2] = cov[3, 3] = cov[4, 4] = 1e-6
    if cov_xy_yaw is not None:
        idx = [0, 1, 5]
        c = np.asarray(cov_xy_yaw, dtype=float)
        for a in range(3):
            for b in range(3):
                cov[idx[a], idx[b]] = c[a, b]
    else:
        cov[0, 0] = cov[1, 1] = cov[5, 5] = 1e-6
    msg.pose.covariance = cov.ravel().tolist()
    msg.twist.twist.linear.x = float(speed)
    msg.twist.twist.angular.z = float(yaw_rate)
    tc = np.zeros((6, 6))
    tc[0, 0], tc[5, 5] = twist_var
    tc[1, 1] = tc[2, 2] = tc[3, 3] = tc[4, 4] = 1e-6
    msg.twist.covariance = tc.ravel().tolist()
    return msg


def transform_msg(stamp: float, frame_id: str, child_frame_id: str, pose: tuple[float, float, float]
                  ) -> TransformStamped:
    """A planar ``geometry_msgs/TransformStamped``: ``child_frame_id``'s pose ``(x, y, yaw)`` (m, rad) in
    ``frame_id`` (what a TF broadcaster would send; no TF here, DESIGN §8)."""
    msg = TransformStamped()
    msg.header.frame_id = frame_id
    msg.header.stamp = time_msg(stamp)
    msg.child_frame_id = child_frame_id
    msg.transform.translation.x, msg.transform.translation.y = float(pose[0]), float(pose[1])
    qx, qy, qz, qw = quaternion_from_yaw(float(pose[2]))
    msg.transform.rotation = Quaternion(x=qx, y=qy, z=qz, w=qw)
    return msg


# ---------------------------------------------------------------------------------------------- images
#: ``sensor_msgs/Image`` encodings: bytes per pixel and numpy dtype.
_ENCODINGS = {"mono8": (1, np.uint8), "rgb8": (3, np.uint8), "bgr8": (3, np.uint8), "16UC1": (1, np.uint16),
              "mono16": (1, np.uint16), "32FC1": (1, np.float32)}


def image_msg(stamp: float, frame_id: str, img: np.ndarray, encoding: str) -> Image:
    """A ``sensor_msgs/Image`` of ``img`` (H×W, or H×W×3 for ``rgb8``/``bgr8``; little-endian, dense rows)."""
    img = np.ascontiguousarray(img)
    msg = Image()
    msg.header.frame_id = frame_id
    msg.header.stamp = time_msg(stamp)
    msg.height, msg.width = int(img.shape[0]), int(img.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = int(img.shape[1] * img.itemsize * (img.shape[2] if img.ndim == 3 else 1))
    msg.data = img.tobytes()
    return msg


def _image_array(msg: Image, width: int, height: int, allowed: tuple[str, ...], section: str = "vo"
                 ) -> np.ndarray:
    if msg.encoding not in allowed:
        raise MalformedMessage("encoding", f"{msg.encoding!r} is not one of {', '.join(allowed)}")
    if (msg.width, msg.height) != (width, height):
        raise MalformedMessage("size", f"{msg.width}x{msg.height}, the camera model ({section}.width, "
                               f"{section}.height) is {width}x{height}")
    ch, dtype = _ENCODINGS[msg.encoding]
    row = width * ch * np.dtype(dtype).itemsize
    if msg.step < row or len(msg.data) < msg.step * height or msg.is_bigendian:
        raise MalformedMessage("size", f"step {msg.step} / {len(msg.data)} bytes / big-endian {msg.is_bigendian} "
                               f"do not hold {width}x{height} {msg.encoding}")
    buf = np.frombuffer(msg.data, dtype=np.uint8, count=msg.step * height).reshape(height, msg.step)[:, :row]
    arr = np.ascontiguousarray(buf).view(dtype)
    return arr.reshape(height, width, ch) if ch > 1 else arr.reshape(height, width)


def grey_from_msg(msg: Image, width: int, height: int) -> tuple[float, np.ndarray]:
    """``(stamp s, H×W uint8 grey)`` of a ``mono8``, ``rgb8`` or ``bgr8`` image of the expected size."""
    import cv2

    arr = _image_array(msg, width, height, ("mono8", "rgb8", "bgr8"))
    if arr.ndim == 3:
        arr = cv2.cvtColor(arr, cv2.COLOR_RGB2GRAY if msg.encoding == "rgb8" else cv2.COLOR_BGR2GRAY)
    return stamp_s(msg.header.stamp), arr


def rgb_from_msg(msg: Image, width: int, height: int, section: str = "detector") -> tuple[float, np.ndarray]:
    """``(stamp s, H×W×3 uint8 RGB)`` of an ``rgb8`` or ``bgr8`` image of the expected size (``section`` names the
    keys of the size in the error)."""
    arr = _image_array(msg, width, height, ("rgb8", "bgr8"), section)
    if msg.encoding == "bgr8":
        arr = np.ascontiguousarray(arr[:, :, ::-1])
    return stamp_s(msg.header.stamp), arr


def depth_from_msg(msg: Image, width: int, height: int) -> tuple[float, np.ndarray]:
    """``(stamp s, H×W uint16 depth in mm, 0 = no return)`` of a ``16UC1``/``mono16`` (mm) or ``32FC1`` (m) image."""
    arr = _image_array(msg, width, height, ("16UC1", "mono16", "32FC1"))
    if arr.dtype == np.float32:
        arr = np.clip(np.nan_to_num(arr * 1000.0, nan=0.0, posinf=0.0, neginf=0.0), 0, 65535).astype(np.uint16)
    return stamp_s(msg.header.stamp), arr


# ------------------------------------------------------------------------------------------------ GNSS
def navsatfix_msg(stamp: float, frame_id: str, lat: float, lon: float, alt: float, sigma_axis: float,
                  status: int = NavSatStatus.STATUS_GBAS_FIX) -> NavSatFix:
    """A ``sensor_msgs/NavSatFix`` (deg, deg, m) with a diagonal known covariance (``sigma_axis`` m per axis)."""
    msg = NavSatFix()
    msg.header.frame_id = frame_id
    msg.header.stamp = time_msg(stamp)
    msg.status.status = int(status)
    msg.status.service = NavSatStatus.SERVICE_GPS
    msg.latitude, msg.longitude, msg.altitude = float(lat), float(lon), float(alt)
    v = float(sigma_axis) ** 2
    msg.position_covariance = [v, 0.0, 0.0, 0.0, v, 0.0, 0.0, 0.0, 4 * v]
    msg.position_covariance_type = NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN
    return msg


def fix_from_msg(msg: NavSatFix, min_status: int, use_covariance: bool
                 ) -> tuple[float, float, float, float, float | None]:
    """``(stamp s, lat deg, lon deg, alt m, sigma m or None)`` of a fix; raises :class:`MalformedMessage` below
    ``min_status``, for non-finite coordinates or a negative / non-finite covariance."""
    if msg.status.status < min_status:
        raise MalformedMessage("status", f"fix status {msg.status.status} < {min_status}")
    if not _finite(msg.latitude, msg.longitude) or abs(msg.latitude) > 90 or abs(msg.longitude) > 180:
        raise MalformedMessage("nan", f"fix position ({msg.latitude}, {msg.longitude}) is not valid")
    alt = float(msg.altitude) if math.isfinite(msg.altitude) else math.nan
    sigma = None
    if use_covariance and msg.position_covariance_type != NavSatFix.COVARIANCE_TYPE_UNKNOWN:
        cxx, cyy = float(msg.position_covariance[0]), float(msg.position_covariance[4])
        if not _finite(cxx, cyy) or cxx <= 0 or cyy <= 0:
            raise MalformedMessage("covariance", f"fix covariance ({cxx}, {cyy}) is not positive")
        sigma = math.sqrt(0.5 * (cxx + cyy))
    return stamp_s(msg.header.stamp), float(msg.latitude), float(msg.longitude), alt, sigma


def imu_heading_msg(stamp: float, frame_id: str, yaw: float, sigma: float) -> Imu:
    """A ``sensor_msgs/Imu`` that carries only an orientation (yaw, rad, ENU) with yaw variance ``sigma²``;
    angular velocity and linear acceleration are marked absent (covariance[0] = -1)."""
    msg = Imu()
    msg.header.frame_id = frame_id
    msg.header.stamp = time_msg(stamp)
    qx, qy, qz, qw = quaternion_from_yaw(yaw)
    msg.orientation = Quaternion(x=qx, y=qy, z=qz, w=qw)
    msg.orientation_covariance = [1e-6, 0.0, 0.0, 0.0, 1e-6, 0.0, 0.0, 0.0, float(sigma) ** 2]
    msg.angular_velocity_covariance = [-1.0] + [0.0] * 8
    msg.linear_acceleration_covariance = [-1.0] + [0.0] * 8
    return msg


def yaw_from_imu(msg: Imu) -> tuple[float, float, float | None]:
    """``(stamp s, yaw rad, sigma rad or None)`` of an Imu's orientation; raises :class:`MalformedMessage` when
    the orientation is absent (covariance[0] = -1), not finite or not a rotation."""
    c = msg.orientation_covariance
    if c[0] == -1.0:
        raise MalformedMessage("empty", "imu message without orientation")
    q = msg.orientation
    if not _finite(q.x, q.y, q.z, q.w):
        raise MalformedMessage("nan", "imu orientation is not finite")
    try:
        yaw = yaw_from_quaternion(q.x, q.y, q.z, q.w)
    except ValueError as exc:
        raise MalformedMessage("quaternion", str(exc)) from None
    var = float(c[8])
    sigma = math.sqrt(var) if math.isfinite(var) and var > 0 else None
    return stamp_s(msg.header.stamp), yaw, sigma


# ----------------------------------------------------------------------------------------- trajectories
def joint_trajectory(stamp: float, frame_id: str, names: Sequence[str], t_rel: np.ndarray, p: np.ndarray,
                     v: np.ndarray | None = None, a: np.ndarray | None = None) -> JointTrajectory:
    """``trajectory_msgs/JointTrajectory`` from samples: ``t_rel`` (m,) seconds after ``stamp``; ``p, v, a``
    (joints, m) arrays (m, m/s, m/s² for the heads; 1.0 / 0.0 for valves)."""
    msg = JointTrajectory()
    msg.header.frame_id = frame_id
    msg.header.stamp = time_msg(stamp)
    msg.joint_names = list(names)
    t = np.asarray(t_rel, dtype=float)
    sec = np.floor(t)
    nsec = np.rint((t - sec) * 1e9).astype(np.int64)
    carry = nsec >= 1_000_000_000
    sec, nsec = (sec + carry).astype(np.int64).tolist(), np.where(carry, nsec - 1_000_000_000, nsec).tolist()
    rows_p = np.asarray(p, dtype=float).T.tolist()
    rows_v = None if v is None else np.asarray(v, dtype=float).T.tolist()
    rows_a = None if a is None else np.asarray(a, dtype=float).T.tolist()
    points = []
    for k in range(len(rows_p)):
        pt = JointTrajectoryPoint(positions=rows_p[k], time_from_start=Duration(sec=sec[k], nanosec=nsec[k]))
        if rows_v is not None:
            pt.velocities = rows_v[k]
        if rows_a is not None:
            pt.accelerations = rows_a[k]
        points.append(pt)
    msg.points = points
    return msg


def valve_states(n: int, intervals: Sequence[tuple[int, float, float]], now: float) -> tuple[np.ndarray, np.ndarray]:
    """Valve schedule as ``(t_rel (m,), states (n, m))`` from ``(valve, t_open, t_close)`` clock intervals: the
    first point (``t_rel = 0``) is the state at ``now``, then one point per distinct event time."""
    state = np.zeros(n)
    events: dict[float, list[tuple[int, float]]] = {}
    for i, t_open, t_close in intervals:
        if t_close <= now:
            continue
        if t_open <= now:
            state[i] = 1.0
        else:
            events.setdefault(round(t_open - now, 9), []).append((i, 1.0))
        events.setdefault(round(t_close - now, 9), []).append((i, 0.0))
    times = [0.0]
    cols = [state.copy()]
    cur = state.copy()
    for t in sorted(events):
        # closes first, then opens: back-to-back intervals of one valve leave it open
        for i, val in sorted(events[t], key=lambda e: e[1]):
            cur[i] = val
        if t <= 0.0:
            cols[0] = cur.copy()
            continue
        if np.array_equal(cur, cols[-1]):  # nothing changes (back-to-back pulses of one valve)
            continue
        times.append(t)
        cols.append(cur.copy())
    return np.array(times), np.column_stack(cols)


def valves_trajectory(stamp: float, frame_id: str, n: int, intervals: Sequence[tuple[int, float, float]]
                      ) -> JointTrajectory:
    """The ``tool/valves`` message: joints ``valve_0 …``, positions 1.0 open / 0.0 closed at their times."""
    t_rel, states = valve_states(n, intervals, stamp)
    return joint_trajectory(stamp, frame_id, [f"valve_{i}" for i in range(n)], t_rel, states)


def trajectory_arrays(msg: JointTrajectory) -> tuple[float, list[str], np.ndarray, np.ndarray, np.ndarray,
                                                      np.ndarray]:
    """``(stamp s, names, t_rel (m,), p, v, a (joints, m))`` of a JointTrajectory (NaN where a field is absent)."""
    m = len(msg.points)
    k = len(msg.joint_names)
    t = np.array([stamp_s(pt.time_from_start) for pt in msg.points]) if m else np.zeros(0)
    P = np.full((k, m), np.nan)
    V = np.full((k, m), np.nan)
    A = np.full((k, m), np.nan)
    for j, pt in enumerate(msg.points):
        if len(pt.positions) == k:
            P[:, j] = pt.positions
        if len(pt.velocities) == k:
            V[:, j] = pt.velocities
        if len(pt.accelerations) == k:
            A[:, j] = pt.accelerations
    return stamp_s(msg.header.stamp), list(msg.joint_names), t, P, V, A


# ------------------------------------------------------------------------------------------ diagnostics
def status(name: str, level: str, message: str, values: dict[str, object], hardware_id: str = "") -> DiagnosticStatus:
    """One ``diagnostic_msgs/DiagnosticStatus`` (``level``: ``ok``, ``warn``, ``error``, ``stale``)."""
    st = DiagnosticStatus()
    st.level = LEVELS[level]
    st.name = name
    st.message = message
    st.hardware_id = hardware_id
    st.values = [KeyValue(key=str(k), value=_kv(v)) for k, v in values.items()]
    return st


def _kv(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.6f}" if math.isfinite(v) and abs(v) >= 1e6 else f"{v:.6g}"  # stamps keep their µs
    return str(v)


def diagnostic_array(stamp: float, statuses: Sequence[DiagnosticStatus]) -> DiagnosticArray:
    msg = DiagnosticArray()
    msg.header.stamp = time_msg(stamp)
    msg.status = list(statuses)
    return msg


# ----------------------------------------------------------------------------------------------- markers
def _color(r: float, g: float, b: float, a: float = 1.0) -> ColorRGBA:
    return ColorRGBA(r=r, g=g, b=b, a=a)


STATUS_COLORS = {1: _color(1.0, 0.8, 0.0), 2: _color(1.0, 0.3, 0.0), 3: _color(0.1, 0.8, 0.1),
                 4: _color(0.6, 0.0, 0.0)}


def markers(stamp: float, frame_id: str, targets_xy: np.ndarray, targets_status: np.ndarray,
            routes_xy: Sequence[np.ndarray], heads_xy: np.ndarray, footprint: float, ns: str = "bonnbot"
            ) -> MarkerArray:
    """RViz markers in the world frame: targets (a sphere list coloured by state: pending yellow, committed
    orange, sprayed green, missed red), each head's planned route (a line strip from the nozzle) and the
    nozzles (cubes)."""
    t = time_msg(stamp)
    out = MarkerArray()
    tm = Marker()
    tm.header.frame_id, tm.header.stamp, tm.ns, tm.id = frame_id, t, f"{ns}/targets", 0
    tm.type, tm.action = Marker.SPHERE_LIST, Marker.ADD
    tm.pose.orientation.w = 1.0
    tm.scale.x = tm.scale.y = tm.scale.z = float(footprint)
    for (x, y), s in zip(np.asarray(targets_xy).reshape(-1, 2).tolist(), np.asarray(targets_status).tolist(),
                         strict=True):
        tm.points.append(Point(x=float(x), y=float(y), z=0.0))
        tm.colors.append(STATUS_COLORS.get(int(s), _color(0.5, 0.5, 0.5)))
    tm.color = _color(1.0, 1.0, 1.0)
    out.markers.append(tm)
    for i, (route, head) in enumerate(zip(routes_xy, np.asarray(heads_xy).reshape(-1, 2).tolist(), strict=True)):
        lm = Marker()
        lm.header.frame_id, lm.header.stamp, lm.ns, lm.id = frame_id, t, f"{ns}/routes", i
        lm.type, lm.action = Marker.LINE_STRIP, Marker.ADD
        lm.pose.orientation.w = 1.0
        lm.scale.x = 0.01
        hue = i / max(1, len(routes_xy))
        lm.color = _color(0.2 + 0.8 * hue, 0.4, 1.0 - 0.8 * hue)
        lm.points.append(Point(x=float(head[0]), y=float(head[1]), z=0.02))
        for x, y in np.asarray(route).reshape(-1, 2).tolist():
            lm.points.append(Point(x=float(x), y=float(y), z=0.02))
        if len(lm.points) < 2:
            lm.points.append(lm.points[0])
        out.markers.append(lm)
        hm = Marker()
        hm.header.frame_id, hm.header.stamp, hm.ns, hm.id = frame_id, t, f"{ns}/heads", i
        hm.type, hm.action = Marker.CUBE, Marker.ADD
        hm.pose.position.x, hm.pose.position.y, hm.pose.position.z = float(head[0]), float(head[1]), 0.05
        hm.pose.orientation.w = 1.0
        hm.scale.x, hm.scale.y, hm.scale.z = 0.04, 0.04, 0.04
        hm.color = lm.color
        out.markers.append(hm)
    return out


# ------------------------------------------------------------------------------------------------ as-applied
def as_applied_msg(row: dict[str, Any], frame_id: str) -> String:
    """One pulse of the as-applied record as a ``std_msgs/String``: a JSON object with ``schema``
    (:data:`AS_APPLIED_SCHEMA`), ``frame_id`` (the world frame of ``x_world_m``/``y_world_m``) and every column of
    :data:`bonnbot_opt.sim.as_applied.COLUMNS` (``t_s``: ROS time of the spray's start, s; non-finite numbers as
    ``null``)."""
    from bonnbot_opt.sim.as_applied import COLUMNS

    body: dict[str, Any] = {"schema": AS_APPLIED_SCHEMA, "frame_id": frame_id}
    for k in COLUMNS:
        v = row[k]
        body[k] = None if isinstance(v, float) and not math.isfinite(v) else v
    return String(data=json.dumps(body, allow_nan=False, separators=(",", ":")))


def as_applied_from_msg(msg: String) -> dict[str, Any]:
    """The row of an ``as_applied`` message (:func:`as_applied_msg`); :class:`MalformedMessage` (``json``,
    ``schema``, ``columns``) when it is not one."""
    from bonnbot_opt.sim.as_applied import COLUMNS

    try:
        body = json.loads(msg.data)
    except ValueError as exc:
        raise MalformedMessage("json", str(exc).splitlines()[0]) from None
    if not isinstance(body, dict) or body.get("schema") != AS_APPLIED_SCHEMA:
        raise MalformedMessage("schema", f"expected schema {AS_APPLIED_SCHEMA!r}")
    missing = [k for k in COLUMNS if k not in body]
    if missing:
        raise MalformedMessage("columns", f"missing {', '.join(missing)}")
    if not isinstance(body["targets"], list) or not isinstance(body["weeds"], list) or not isinstance(
            body["commanded"], bool) or not isinstance(body["head"], int):
        raise MalformedMessage("columns", "targets/weeds must be lists, commanded a bool, head an integer")
    return {k: body[k] for k in COLUMNS}
