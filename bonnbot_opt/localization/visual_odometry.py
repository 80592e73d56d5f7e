"""Ground-plane visual odometry from the nadir camera: the robot's motion between consecutive frames.

The camera looks straight down at soil that moves under it (DESIGN §2.4, §12: image ``u`` = robot ``−y``, ``v`` =
robot ``−x``). Per frame:

1. **Tilt and height from depth** (when a depth image is given): a plane fitted to the depth points (camera
   frame, every ``depth_step``-th pixel, points more than ``plant_gap_m`` above the first fit dropped as plants)
   gives the camera's height over the ground and the platform's roll and pitch. Without depth the mount's
   nominal height and a level platform are assumed; the wobble then enters the measurement (±2 mm per frame at
   0.3° roll/pitch std) and the covariance says so (``sigma_xy_nodepth_m``).
2. **Registration**: the grey image, downscaled ``downscale``×, is split into ``patches`` (columns) side by
   side; each patch is registered against the same patch of the previous frame by phase correlation
   (:func:`cv2.phaseCorrelate`, Hanning window; sub-pixel). Its response (0..1) says how sure the peak is.
3. **Motion**: each patch centre of the previous frame and its shifted position in this frame are
   back-projected onto the ground in the robot frame with that frame's tilt and height
   (:meth:`PinholeCamera.image_to_world` at pose ``(0, 0, 0)``), and a 2-D rigid transform (Kabsch) between the
   two point sets gives the motion ``(dx, dy, dyaw)`` of the robot expressed in its frame at the previous image:
   a ground point ``p`` of the previous robot frame is ``R(dyaw)ᵀ (p − (dx, dy))`` in the new one.

A frame whose weakest patch response is below ``min_response`` (motion blur, a featureless view, a jump) gives
no measurement (``ok = False``). The covariance is diagonal: ``sigma_xy_m`` per axis (the depth-corrected
registration noise, measured on the synthetic rows: ``tests/localization/test_visual_odometry.py``) and
``sigma_yaw_rad`` for the yaw change, both scaled by ``(min_response_ref / response)`` for weak peaks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.perception.camera import PinholeCamera


@dataclass(frozen=True)
class VoConfig:
    """Visual odometry settings (m, rad, pixels). ``sigma_*`` are the 1-σ errors of one frame-to-frame motion."""

    downscale: int = 2
    patches: int = 2
    min_response: float = 0.05
    min_response_ref: float = 0.3
    depth_step: int = 8
    plant_gap_m: float = 0.01
    sigma_xy_m: float = 0.0004
    sigma_xy_nodepth_m: float = 0.0025
    sigma_yaw_rad: float = 0.0004

    def validate(self) -> VoConfig:
        if not isinstance(self.downscale, int) or not 1 <= self.downscale <= 8:
            raise InvalidInputError("vo.downscale", f"must be an integer in [1, 8], got {self.downscale!r}")
        if not isinstance(self.patches, int) or not 2 <= self.patches <= 8:
            raise InvalidInputError("vo.patches", f"must be an integer in [2, 8], got {self.patches!r}")
        for k in ("min_response", "min_response_ref", "plant_gap_m", "sigma_xy_m", "sigma_xy_nodepth_m",
                  "sigma_yaw_rad"):
            v = getattr(self, k)
            if not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise InvalidInputError(f"vo.{k}", f"must be a finite number > 0, got {v!r}")
        return self


@dataclass(frozen=True)
class VoMeasurement:
    """One frame-to-frame motion: ``dx, dy`` (m) and ``dyaw`` (rad) in the robot frame of the previous image,
    its covariance ``R`` (3×3), the weakest patch ``response`` and the tilt/height used (rad, rad, m)."""

    ok: bool
    dx: float
    dy: float
    dyaw: float
    R: np.ndarray
    response: float
    roll: float
    pitch: float
    height_m: float

    @property
    def z(self) -> np.ndarray:
        return np.array([self.dx, self.dy, self.dyaw])


def ground_plane(depth_mm: np.ndarray, camera: PinholeCamera, step: int = 8, plant_gap_m: float = 0.01
                 ) -> tuple[float, float, float] | None:
    """Roll, pitch (rad) and camera height (m) from a depth image (mm, 0 = no return): a least-squares plane
    through the camera-frame depth points, refitted without points ``plant_gap_m`` above it (plants).
    ``None`` when fewer than 50 valid points remain."""
    d = depth_mm[::step, ::step].astype(np.float32) * 1e-3
    vs, us = np.mgrid[0:depth_mm.shape[0]:step, 0:depth_mm.shape[1]:step]
    x = (us.astype(np.float32) - camera.cx) / camera.fx * d
    y = (vs.astype(np.float32) - camera.cy) / camera.fy * d
    pts = np.column_stack((x.ravel(), y.ravel(), d.ravel()))
    pts = pts[pts[:, 2] > 0.05]
    abc = None
    for _ in range(2):
        if len(pts) < 50:
            return None
        abc, *_ = np.linalg.lstsq(pts, np.ones(len(pts), dtype=np.float32), rcond=None)
        h = 1.0 / float(np.linalg.norm(abc))
        m = -abc * h  # unit normal: m · X = −h for ground points X (camera frame)
        above = pts @ m + h  # > 0: nearer the camera than the plane
        pts = pts[above < plant_gap_m]
    assert abc is not None
    h = 1.0 / float(np.linalg.norm(abc))
    m = -abc * h
    pitch = math.asin(max(-1.0, min(1.0, float(m[1]))))
    roll = math.atan2(-float(m[0]), -float(m[2]))
    return roll, pitch, h


def _kabsch_2d(p_new: np.ndarray, p_old: np.ndarray) -> tuple[float, float, float]:
    """Rigid ``(dx, dy, dyaw)`` with ``p_old ≈ R(dyaw) p_new + (dx, dy)`` (least squares)."""
    ca, cb = p_new.mean(axis=0), p_old.mean(axis=0)
    a, b = p_new - ca, p_old - cb
    s = float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
    c = float(np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]))
    th = math.atan2(s, c)
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    t = cb - R @ ca
    return float(t[0]), float(t[1]), th


class VisualOdometry:
    """Frame-to-frame ground-plane visual odometry (module docstring). Feed frames in time order with
    :meth:`step`; the first frame (and the one after a rejected frame) gives no measurement."""

    def __init__(self, camera: PinholeCamera, config: VoConfig | None = None) -> None:
        self.camera = camera
        self.config = (config or VoConfig()).validate()
        s = self.config.downscale
        self._size = (camera.width // s, camera.height // s)
        w, h = self._size
        n = self.config.patches
        self._cols = [(i * w // n, (i + 1) * w // n) for i in range(n)]
        pw = self._cols[0][1] - self._cols[0][0]
        self._window = cv2.createHanningWindow((pw, h), cv2.CV_32F)
        # patch centres in full-resolution pixels
        self._centres = np.array([[s * (0.5 * (a + b) - 0.5) + 0.5 * (s - 1), s * (0.5 * h - 0.5) + 0.5 * (s - 1)]
                                  for a, b in self._cols])
        self.reset()

    def reset(self) -> None:
        self._prev: list[np.ndarray] | None = None
        self._prev_tilt: tuple[float, float, float] | None = None
        self._prev_depth = False

    def _patches(self, rgb: np.ndarray) -> list[np.ndarray]:
        g = rgb if rgb.ndim == 2 else cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        if self.config.downscale > 1:
            g = cv2.resize(g, self._size, interpolation=cv2.INTER_AREA)
        g = g.astype(np.float32)
        pw = self._cols[0][1] - self._cols[0][0]
        return [np.ascontiguousarray(g[:, a:a + pw]) for a, _b in self._cols]

    def step(self, rgb: np.ndarray, depth_mm: np.ndarray | None = None) -> VoMeasurement | None:
        """Register ``rgb`` (H×W×3 uint8, RGB, or H×W grey) against the previous frame; ``depth_mm`` (H×W, mm)
        gives tilt and height. Returns the motion since the previous frame, or ``None`` for the first frame."""
        cfg, cam = self.config, self.camera
        if rgb.shape[:2] != (cam.height, cam.width):
            raise InvalidInputError("image", f"expected {cam.width}x{cam.height}, got {rgb.shape[1]}x{rgb.shape[0]}")
        tilt = ground_plane(depth_mm, cam, cfg.depth_step, cfg.plant_gap_m) if depth_mm is not None else None
        have_depth = tilt is not None
        if tilt is None:
            tilt = (0.0, 0.0, cam.height_m)
        cur = self._patches(rgb)
        prev, prev_tilt = self._prev, self._prev_tilt
        self._prev, self._prev_tilt = cur, tilt
        prev_depth, self._prev_depth = self._prev_depth, have_depth
        if prev is None or prev_tilt is None:
            return None
        shifts, resp = [], []
        for a, b in zip(prev, cur, strict=True):
            (sx, sy), r = cv2.phaseCorrelate(a, b, self._window)
            shifts.append((sx, sy))
            resp.append(r)
        response = float(min(resp))
        s = cfg.downscale
        uv_old = self._centres
        uv_new = uv_old + s * np.asarray(shifts)
        p_old = replace(cam, height_m=prev_tilt[2]).image_to_world(uv_old, (0.0, 0.0, 0.0), prev_tilt[0],
                                                                   prev_tilt[1])
        p_new = replace(cam, height_m=tilt[2]).image_to_world(uv_new, (0.0, 0.0, 0.0), tilt[0], tilt[1])
        dx, dy, dth = _kabsch_2d(p_new, p_old)
        infl = max(1.0, cfg.min_response_ref / max(response, 1e-6))
        sxy = (cfg.sigma_xy_m if have_depth and prev_depth else cfg.sigma_xy_nodepth_m) * infl
        R = np.diag([sxy ** 2, sxy ** 2, (cfg.sigma_yaw_rad * infl) ** 2])
        ok = response >= cfg.min_response
        if not ok:
            self._prev = None  # register the next frame against this one only if it is trusted
        return VoMeasurement(ok, dx, dy, dth, R, response, tilt[0], tilt[1], tilt[2])


@dataclass
class VoLog:
    """Visual odometry of a frame sequence: per frame ``t`` (s), motion since the previous frame ``dx, dy, dyaw``
    (robot frame of the previous image; NaN for the first frame and rejected ones), covariance ``R`` (n, 3, 3),
    ``ok`` and the weakest patch ``response``."""

    t: np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    dyaw: np.ndarray
    R: np.ndarray
    ok: np.ndarray
    response: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    @classmethod
    def empty(cls, t: np.ndarray) -> VoLog:
        n = len(t)
        nan = np.full(n, np.nan)
        return cls(np.asarray(t, dtype=float), nan.copy(), nan.copy(), nan.copy(), np.zeros((n, 3, 3)),
                   np.zeros(n, dtype=bool), np.zeros(n))

    def set(self, k: int, m: VoMeasurement | None) -> None:
        if m is None:
            return
        self.dx[k], self.dy[k], self.dyaw[k] = m.dx, m.dy, m.dyaw
        self.R[k] = m.R
        self.ok[k] = m.ok
        self.response[k] = m.response


def relative_motion(poses: np.ndarray) -> np.ndarray:
    """``(n, 3)`` motion between consecutive poses ``(x, y, yaw)`` in the frame of the earlier one (row 0: 0)."""
    p = np.asarray(poses, dtype=float)
    out = np.zeros_like(p)
    d = p[1:, :2] - p[:-1, :2]
    c, s = np.cos(p[:-1, 2]), np.sin(p[:-1, 2])
    out[1:, 0] = c * d[:, 0] + s * d[:, 1]
    out[1:, 1] = -s * d[:, 0] + c * d[:, 1]
    out[1:, 2] = (p[1:, 2] - p[:-1, 2] + math.pi) % (2 * math.pi) - math.pi
    return out
