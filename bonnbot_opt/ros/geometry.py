"""Planar frames shared by the ROS nodes (no ROS import).

Frames (REP 103): the **world** frame (``map``; ENU, metres) and the robot's ``base_link`` (``x`` forward,
``y`` left). A pose is ``(x, y, yaw)``: the position of ``base_link`` in the world (m) and its heading (rad,
counter-clockwise from world ``x``).

The **tool** frame is DESIGN §1's robot frame: ``x`` = distance (m) of a point *ahead of the first axis* along
the direction of travel, ``y`` = lateral position in stroke coordinates (m). It is fixed on ``base_link`` by a
:class:`~bonnbot_opt.ros.config.ToolMount`: the first axis sits at ``base_link`` ``x = mount.x`` and stroke
coordinate ``y_s`` lies at ``base_link`` ``y = mount.y + y_s`` (so ``mount.y = -0.65`` centres a 1.3 m stroke).
"""

from __future__ import annotations

import bisect
import math

import numpy as np


def wrap(a: float) -> float:
    """Angle wrapped to ``[-pi, pi)`` (rad)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rad, about ``z``) of a quaternion; raises ``ValueError`` when it is not finite or has zero norm."""
    n = x * x + y * y + z * z + w * w
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion ({x}, {y}, {z}, {w}) is not a rotation")
    return math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)


def quaternion_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of a rotation by ``yaw`` (rad) about ``z``."""
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)


def world_to_tool(points: np.ndarray, pose: tuple[float, float, float], mount_x: float, mount_y: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """World points ``(n, 2)`` (m) → tool frame ``(x ahead of the first axis, y in stroke coordinates)`` (m)."""
    px, py, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    d = np.asarray(points, dtype=float).reshape(-1, 2) - np.array([px, py])
    fwd = c * d[:, 0] + s * d[:, 1]
    left = -s * d[:, 0] + c * d[:, 1]
    return fwd - mount_x, left - mount_y


def tool_to_world(x_ahead: np.ndarray | float, y_stroke: np.ndarray | float, pose: tuple[float, float, float],
                  mount_x: float, mount_y: float) -> np.ndarray:
    """Tool-frame points → world ``(n, 2)`` (m); the inverse of :func:`world_to_tool`."""
    px, py, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    fwd = np.asarray(x_ahead, dtype=float) + mount_x
    left = np.asarray(y_stroke, dtype=float) + mount_y
    fwd, left = np.broadcast_arrays(fwd, left)
    return np.column_stack([px + c * fwd.ravel() - s * left.ravel(), py + s * fwd.ravel() + c * left.ravel()])


def compose(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    """Pose ``a ∘ b``: ``b`` expressed in ``a``'s frame, returned in ``a``'s parent frame."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap(a[2] + b[2])


def inverse(a: tuple[float, float, float]) -> tuple[float, float, float]:
    """The inverse pose of ``a``."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return -c * a[0] - s * a[1], s * a[0] - c * a[1], wrap(-a[2])


class PoseHistory:
    """The last ``keep_s`` seconds of a stamped pose stream (odometry: stamp s, ``(x, y, yaw)`` m, rad, forward speed
    m/s, yaw rate rad/s), to place a camera image at its own stamp (:meth:`at`)."""

    def __init__(self, keep_s: float = 2.0) -> None:
        self.keep_s = float(keep_s)
        self.t: list[float] = []
        self.poses: list[tuple[float, float, float, float, float]] = []

    def add(self, t: float, x: float, y: float, yaw: float, v: float = 0.0, w: float = 0.0) -> bool:
        """Append a sample; ``False`` (nothing kept) when its stamp is not after the last one."""
        if self.t and t <= self.t[-1]:
            return False
        self.t.append(float(t))
        self.poses.append((float(x), float(y), float(yaw), float(v), float(w)))
        cut = 0
        while cut < len(self.t) - 2 and self.t[cut] < t - self.keep_s:
            cut += 1
        if cut:
            del self.t[:cut], self.poses[:cut]
        return True

    @property
    def latest(self) -> float:
        """The last sample's stamp (s; ``-inf`` before any)."""
        return self.t[-1] if self.t else -math.inf

    def at(self, t: float, tolerance_s: float, *, carry: bool = False) -> tuple[tuple[float, float, float] | None,
                                                                             str]:
        """The pose at stamp ``t`` (s) and why not: interpolated between the samples around ``t`` when both lie
        within ``tolerance_s`` of it (``"ok"``); ``"ahead"`` when no sample is past ``t`` yet, none at all included
        (with ``carry``: the last one carried to ``t`` at its twist, when within ``tolerance_s``); else ``"no pose"``
        (no sample within ``tolerance_s`` on either side; none at all, with ``carry``)."""
        ts = self.t
        if not ts:
            return None, "no pose" if carry else "ahead"
        j = bisect.bisect_left(ts, t)
        if j < len(ts) and ts[j] == t:
            x, y, yaw, _, _ = self.poses[j]
            return (x, y, yaw), "ok"
        if j == len(ts):  # after the last sample
            if not carry:
                return None, "ahead"
            dt = t - ts[-1]
            if dt > tolerance_s:
                return None, "no pose"
            x, y, yaw, v, w = self.poses[-1]
            mid = yaw + 0.5 * w * dt
            return (x + v * dt * math.cos(mid), y + v * dt * math.sin(mid), wrap(yaw + w * dt)), "ok"
        if j == 0 or t - ts[j - 1] > tolerance_s or ts[j] - t > tolerance_s:
            return None, "no pose"
        a, b = self.poses[j - 1], self.poses[j]
        f = (t - ts[j - 1]) / (ts[j] - ts[j - 1])
        yaw = a[2] + f * wrap(b[2] - a[2])
        return (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), wrap(yaw)), "ok"
