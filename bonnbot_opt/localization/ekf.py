"""EKF fusion of wheel odometry with GNSS position and dual-antenna heading.

State ``[x, y, yaw, k]``: position (m, world/ENU), heading (rad, counter-clockwise from ``x``) and the
odometry scale ``k`` (true distance = ``k`` × reported distance; ``k < 1`` when the wheels slip).
Motion model: mid-point unicycle driven by the odometry increments ``(ds, dtheta)``; ``k`` is a random
walk, so the filter learns the slip from GNSS and odometry-only drift disappears.

Updates: GNSS position (2-D) and heading (1-D), each gated by its Mahalanobis distance (the normalised
innovation squared, NIS) against the χ² quantile ``gate_prob``; a rejected fix leaves the state alone.
During outages the filter only predicts (its covariance grows).

Two back-ends with the same equations (Joseph-form update): ``filterpy`` (the reference, filterpy's
:class:`~filterpy.kalman.ExtendedKalmanFilter`) and ``fast`` (plain numpy without filterpy's per-call
copies; the back-end of the benchmark's throughput figure). Tests check they agree to 1e-9.

Visual odometry (:mod:`~bonnbot_opt.localization.visual_odometry`) is a *relative* measurement: the robot's motion
``(dx, dy, dyaw)`` between two images, in the robot frame of the earlier one. It is fused by stochastic cloning
(delayed state): at each image the pose is cloned into the state (``[x, y, yaw, k, x_c, y_c, yaw_c]``, the clone's
covariance and cross-covariance copied), odometry and GNSS act on the augmented state, and at the next image
``h(x) = (R(yaw_c)ᵀ (p − p_c), yaw − yaw_c)`` is an ordinary EKF update (gated by its NIS against χ²(3)), after
which the clone is replaced by the new pose. Because odometry moves ``p`` by ``k·ds``, the camera makes the odometry
scale ``k`` observable without GNSS. Cloning needs the ``fast`` back-end (filterpy's filter has a fixed state size).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.stats import chi2

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.localization.sensors import GnssLog, OdometryLog, wrap_angle

if TYPE_CHECKING:
    from bonnbot_opt.localization.visual_odometry import VoLog

log = logging.getLogger(__name__)

_H_POS = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
_H_YAW = np.array([[0.0, 0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class EkfConfig:
    """Noise model (SI units). Odometry noise: ``sigma_ds_frac·|ds| + sigma_ds_min`` per increment and
    ``sigma_dtheta`` rad/sqrt(s); ``scale_rw`` (1/sqrt(s)) is the random walk of ``k``."""

    sigma_ds_frac: float = 0.02
    sigma_ds_min: float = 2e-4
    sigma_dtheta: float = 0.003
    scale_rw: float = 0.025
    sigma_pos: float = 0.04 / math.sqrt(2.0)
    sigma_heading: float = math.radians(0.3)
    gate_prob: float = 0.999
    gating: bool = True
    init_sigma_pos: float = 0.02
    init_sigma_yaw: float = math.radians(0.5)
    init_sigma_scale: float = 0.1
    use_heading: bool = True

    @property
    def gate_vo(self) -> float:
        return float(chi2.ppf(self.gate_prob, 3))

    @property
    def gate_pos(self) -> float:
        return float(chi2.ppf(self.gate_prob, 2))

    @property
    def gate_yaw(self) -> float:
        return float(chi2.ppf(self.gate_prob, 1))


class _FilterpyModel(ExtendedKalmanFilter):
    """filterpy's EKF with the unicycle as its non-linear state transition."""

    def predict_x(self, u: tuple[float, float] = (0.0, 0.0)) -> None:  # type: ignore[override]
        ds, dth = u
        x = self.x
        k = x[3, 0]
        mid = x[2, 0] + 0.5 * dth
        x[0, 0] += k * ds * math.cos(mid)
        x[1, 0] += k * ds * math.sin(mid)
        x[2, 0] = wrap_angle(x[2, 0] + dth)


def _jacobians(x: np.ndarray, ds: float, dth: float, dt: float, cfg: EkfConfig) -> tuple[np.ndarray, np.ndarray]:
    """State Jacobian ``F`` and process noise ``Q`` of one odometry increment at state ``x``."""
    k = x[3]
    mid = x[2] + 0.5 * dth
    c, s = math.cos(mid), math.sin(mid)
    F = np.array([[1.0, 0.0, -k * ds * s, ds * c],
                  [0.0, 1.0, k * ds * c, ds * s],
                  [0.0, 0.0, 1.0, 0.0],
                  [0.0, 0.0, 0.0, 1.0]])
    sds = cfg.sigma_ds_frac * abs(ds) + (cfg.sigma_ds_min if ds != 0.0 else 0.0)
    sth2 = cfg.sigma_dtheta ** 2 * dt
    vds = sds * sds
    # G = d f / d (ds, dth): columns [k c, k s, 0, 0] and [-k ds s / 2, k ds c / 2, 1, 0]
    g1 = (k * c, k * s)
    g2 = (-0.5 * k * ds * s, 0.5 * k * ds * c)
    Q = np.zeros((4, 4))
    Q[0, 0] = vds * g1[0] ** 2 + sth2 * g2[0] ** 2
    Q[0, 1] = Q[1, 0] = vds * g1[0] * g1[1] + sth2 * g2[0] * g2[1]
    Q[1, 1] = vds * g1[1] ** 2 + sth2 * g2[1] ** 2
    Q[0, 2] = Q[2, 0] = sth2 * g2[0]
    Q[1, 2] = Q[2, 1] = sth2 * g2[1]
    Q[2, 2] = sth2
    Q[3, 3] = cfg.scale_rw ** 2 * dt
    return F, Q


class PoseEKF:
    """Odometry + GNSS EKF (see module doc). ``x0 = (x, y, yaw)`` in m/rad, ``k0`` the initial scale."""

    def __init__(self, cfg: EkfConfig = EkfConfig(), x0: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 k0: float = 1.0, backend: str = "filterpy") -> None:
        if backend not in ("filterpy", "fast"):
            raise ValueError(f"backend: expected 'filterpy' or 'fast', got {backend!r}")
        self.backend = backend
        self.set_config(cfg)
        P0 = np.diag([cfg.init_sigma_pos ** 2, cfg.init_sigma_pos ** 2, cfg.init_sigma_yaw ** 2,
                      cfg.init_sigma_scale ** 2])
        x = np.array([x0[0], x0[1], x0[2], k0], dtype=float)
        if backend == "filterpy":
            self._f = _FilterpyModel(dim_x=4, dim_z=2)
            self._f.x = x.reshape(4, 1)
            self._f.P = P0
        else:
            self._x = x
            self._P = P0
        self.last_nis = float("nan")

    def set_config(self, cfg: EkfConfig) -> None:
        """Use ``cfg``'s noise model and gating from the next step on (the state and covariance stay; the
        ``init_*`` values only matter at construction)."""
        self.cfg = cfg
        self._gate_pos = cfg.gate_pos if cfg.gating else math.inf
        self._gate_yaw = cfg.gate_yaw if cfg.gating else math.inf
        self._gate_vo = cfg.gate_vo if cfg.gating else math.inf
        self._R_pos = np.eye(2) * cfg.sigma_pos ** 2
        self._R_yaw = np.array([[cfg.sigma_heading ** 2]])

    # -- state access
    @property
    def x(self) -> np.ndarray:
        """State ``[x, y, yaw, k]`` (a copy)."""
        return self._f.x[:, 0].copy() if self.backend == "filterpy" else self._x[:4].copy()

    @property
    def P(self) -> np.ndarray:
        """State covariance (a copy)."""
        return self._f.P.copy() if self.backend == "filterpy" else self._P[:4, :4].copy()

    # -- time update
    def predict(self, ds: float, dtheta: float, dt: float) -> None:
        """Apply one odometry increment: ``ds`` (m, reported), ``dtheta`` (rad) over ``dt`` (s)."""
        if self.backend == "filterpy":
            F, Q = _jacobians(self._f.x[:, 0], ds, dtheta, dt, self.cfg)
            self._f.F = F
            self._f.Q = Q
            self._f.predict(u=(ds, dtheta))
            return
        x = self._x
        F, Q = _jacobians(x, ds, dtheta, dt, self.cfg)
        k = x[3]
        mid = x[2] + 0.5 * dtheta
        x[0] += k * ds * math.cos(mid)
        x[1] += k * ds * math.sin(mid)
        x[2] = (x[2] + dtheta + math.pi) % (2 * math.pi) - math.pi
        P = self._P
        if len(x) == 4:
            self._P = F @ P @ F.T + Q
            return
        P[:4, :4] = F @ P[:4, :4] @ F.T + Q  # the clone does not move: F = diag(F, I3)
        P[:4, 4:] = F @ P[:4, 4:]
        P[4:, :4] = P[:4, 4:].T

    # -- measurement updates
    def update_position(self, zx: float, zy: float, sigma: float | None = None,
                        lever: tuple[float, float] = (0.0, 0.0)) -> bool:
        """GNSS position update (m, world); returns False (and changes nothing) when gated out. ``lever``: the
        antenna's position in the robot's frame (m, forward and left of the tracked point): the fix measures
        ``(x, y) + R(yaw)·lever``, whose yaw derivative enters the Jacobian, so the offset is removed rotated by
        the estimated heading and a heading error shows up in the position residual."""
        R = self._R_pos if sigma is None else np.eye(2) * sigma ** 2
        x, P = (self._f.x[:, 0], self._f.P) if self.backend == "filterpy" else (self._x, self._P)
        ax, ay = float(lever[0]), float(lever[1])
        if ax == 0.0 and ay == 0.0:
            H, hx = _H_POS, (x[0], x[1])
        else:
            c, s = math.cos(x[2]), math.sin(x[2])
            hx = (x[0] + c * ax - s * ay, x[1] + s * ax + c * ay)
            H = np.array([[1.0, 0.0, -s * ax - c * ay, 0.0], [0.0, 1.0, c * ax - s * ay, 0.0]])
        y = np.array([zx - hx[0], zy - hx[1]])
        S = H @ P[:4, :4] @ H.T + R
        det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        nis = (S[1, 1] * y[0] * y[0] - 2 * S[0, 1] * y[0] * y[1] + S[0, 0] * y[1] * y[1]) / det
        self.last_nis = nis
        if nis > self._gate_pos:
            return False
        if self.backend == "filterpy":
            def h_of(st: np.ndarray) -> np.ndarray:
                c, s = math.cos(st[2, 0]), math.sin(st[2, 0])
                return np.array([[st[0, 0] + c * ax - s * ay], [st[1, 0] + s * ax + c * ay]])

            self._f.update(np.array([[zx], [zy]]), lambda _x: H, h_of, R=R)
            return True
        self._joseph(H, y, S, R)
        return True

    def update_heading(self, z_yaw: float, sigma: float | None = None) -> bool:
        """Dual-antenna heading update (rad); returns False when gated out."""
        R = self._R_yaw if sigma is None else np.array([[sigma ** 2]])
        x, P = (self._f.x[:, 0], self._f.P) if self.backend == "filterpy" else (self._x, self._P)
        y = wrap_angle(z_yaw - x[2])
        S = P[2, 2] + R[0, 0]
        nis = y * y / S
        self.last_nis = nis
        if nis > self._gate_yaw:
            return False
        if self.backend == "filterpy":
            self._f.update(np.array([[z_yaw]]), lambda _x: _H_YAW, lambda s: _H_YAW @ s, R=R,
                           residual=lambda a, b: wrap_angle(a - b))
            self._f.x[2, 0] = wrap_angle(self._f.x[2, 0])
            return True
        self._joseph(_H_YAW, np.array([y]), np.array([[S]]), R)
        self._x[2] = wrap_angle(self._x[2])
        return True

    def _joseph(self, H: np.ndarray, y: np.ndarray, S: np.ndarray, R: np.ndarray) -> None:
        n = len(self._x)
        if H.shape[1] != n:  # a measurement of the pose alone, with a clone in the state
            H = np.hstack([H, np.zeros((H.shape[0], n - H.shape[1]))])
        PHT = self._P @ H.T
        K = PHT @ np.linalg.inv(S)
        self._x = self._x + K @ y
        IKH = np.eye(n) - K @ H
        self._P = IKH @ self._P @ IKH.T + K @ R @ K.T

    # -- visual odometry (stochastic cloning; module docstring)
    @property
    def has_clone(self) -> bool:
        """Whether a pose clone waits for the next relative (visual odometry) measurement."""
        return self.backend == "fast" and len(self._x) == 7

    def clone(self) -> None:
        """Clone the current pose ``(x, y, yaw)`` into the state (replacing an older clone): the anchor of the next
        :meth:`update_motion`."""
        if self.backend != "fast":
            raise ValueError("backend: visual odometry (pose cloning) needs the 'fast' back-end")
        x, P = self._x[:4], self._P[:4, :4]
        J = np.vstack([np.eye(4), np.eye(4)[:3]])
        self._x = np.concatenate([x, x[:3]])
        self._P = J @ P @ J.T

    def drop_clone(self) -> None:
        """Forget the clone (e.g. when the camera lost track)."""
        if self.has_clone:
            self._x = self._x[:4].copy()
            self._P = self._P[:4, :4].copy()

    def update_motion(self, z: np.ndarray, R: np.ndarray) -> bool:
        """Visual odometry update: ``z = (dx, dy, dyaw)`` (m, m, rad), the motion since the clone in the clone's
        robot frame, covariance ``R`` (3×3). Returns False (state unchanged) without a clone or when gated out."""
        if not self.has_clone:
            return False
        x = self._x
        d0, d1 = x[0] - x[4], x[1] - x[5]
        c, s = math.cos(x[6]), math.sin(x[6])
        h1, h2 = c * d0 + s * d1, -s * d0 + c * d1
        H = np.array([[c, s, 0.0, 0.0, -c, -s, h2],
                      [-s, c, 0.0, 0.0, s, -c, -h1],
                      [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0]])
        zz = np.asarray(z, dtype=float).reshape(3)
        y = np.array([zz[0] - h1, zz[1] - h2, wrap_angle(zz[2] - wrap_angle(x[2] - x[6]))])
        R = np.asarray(R, dtype=float).reshape(3, 3)
        S = H @ self._P @ H.T + R
        nis = float(y @ np.linalg.solve(S, y))
        self.last_nis = nis
        if nis > self._gate_vo:
            return False
        self._joseph(H, y, S, R)
        self._x[2] = wrap_angle(self._x[2])
        return True


@dataclass
class EkfResult:
    """The fused pose stream at the odometry times ``t`` (s): ``x, y, yaw`` (m, rad), scale ``k``,
    covariance ``P`` (n, 4, 4); per GNSS epoch: position NIS and whether it was accepted (NaN / False
    when the fix came before the first odometry sample), and the same for heading; per odometry sample the
    visual odometry NIS and acceptance (NaN / False without a measurement)."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    k: np.ndarray
    P: np.ndarray
    nis_pos: np.ndarray
    accepted_pos: np.ndarray
    nis_yaw: np.ndarray
    accepted_yaw: np.ndarray
    nis_vo: np.ndarray = field(default_factory=lambda: np.zeros(0))
    accepted_vo: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    def poses(self) -> np.ndarray:
        return np.column_stack([self.x, self.y, self.yaw])


class FusionStream:
    """:func:`run_ekf` one odometry sample at a time, for a causal consumer (a tracker that needs the pose of
    frame ``i`` before frame ``i + 1`` exists): :meth:`advance` predicts to sample ``i`` with the GNSS epochs up to
    it, :meth:`update_motion` applies that sample's visual odometry, and :meth:`pose` is the estimate then."""

    def __init__(self, odom: OdometryLog, gnss: GnssLog | None, cfg: EkfConfig = EkfConfig(), *,
                 backend: str = "filterpy", k0: float = 1.0, clone: bool = False) -> None:
        self.odom, self.gnss, self.cfg = odom, gnss, cfg
        self.ekf = PoseEKF(cfg, (float(odom.x[0]), float(odom.y[0]), float(odom.yaw[0])), k0=k0, backend=backend)
        m = 0 if gnss is None else len(gnss.t)
        self.nis_pos = np.full(m, np.nan)
        self.accepted_pos = np.zeros(m, bool)
        self.nis_yaw = np.full(m, np.nan)
        self.accepted_yaw = np.zeros(m, bool)
        self.nis_vo = np.full(len(odom.t), np.nan)
        self.accepted_vo = np.zeros(len(odom.t), bool)
        self.i = 0
        self._g = 0
        self._gt = gnss.t if gnss is not None else np.zeros(0)
        while self._g < m and self._gt[self._g] <= odom.t[0]:
            self._g += 1
        self._cloning = clone
        if clone:
            self.ekf.clone()

    def advance(self, i: int) -> None:
        """Process odometry samples up to ``i`` (and the GNSS epochs up to its time)."""
        odom, gnss, ekf, cfg = self.odom, self.gnss, self.ekf, self.cfg
        m = len(self._gt)
        gt = self._gt
        while self.i < i:
            j = self.i + 1
            t_prev, t_i = float(odom.t[j - 1]), float(odom.t[j])
            ds, dth = float(odom.ds[j]), float(odom.dtheta[j])
            span = t_i - t_prev
            done = 0.0  # fraction of this increment already applied
            while self._g < m and gt[self._g] <= t_i:
                assert gnss is not None
                g = self._g
                f = (float(gt[g]) - t_prev) / span if span > 0 else 1.0
                if f > done:
                    ekf.predict(ds * (f - done), dth * (f - done), span * (f - done))
                    done = f
                if gnss.quality[g] > 0 and np.isfinite(gnss.x[g]):
                    self.accepted_pos[g] = ekf.update_position(float(gnss.x[g]), float(gnss.y[g]))
                    self.nis_pos[g] = ekf.last_nis
                if cfg.use_heading and np.isfinite(gnss.heading[g]):
                    self.accepted_yaw[g] = ekf.update_heading(float(gnss.heading[g]))
                    self.nis_yaw[g] = ekf.last_nis
                self._g += 1
            if done < 1.0:
                ekf.predict(ds * (1.0 - done), dth * (1.0 - done), span * (1.0 - done))
            self.i = j

    def update_motion(self, z: np.ndarray | None, R: np.ndarray | None) -> None:
        """Apply the visual odometry of the current sample (``None``: none) and clone the pose for the next one."""
        if z is not None and R is not None and np.all(np.isfinite(z)):
            self.accepted_vo[self.i] = self.ekf.update_motion(z, R)
            self.nis_vo[self.i] = self.ekf.last_nis
        self.ekf.clone()

    def pose(self) -> np.ndarray:
        """``[x, y, yaw]`` now (m, rad)."""
        return self.ekf.x[:3]


def run_ekf(odom: OdometryLog, gnss: GnssLog | None, cfg: EkfConfig = EkfConfig(), *,
            backend: str | None = None, k0: float = 1.0, vo: VoLog | None = None) -> EkfResult:
    """Fuse ``odom``, ``gnss`` and visual odometry ``vo`` in time order; returns the pose at every odometry time.

    The filter starts at the first odometry pose. A GNSS epoch between two odometry samples is applied
    after predicting with the matching fraction of that odometry increment (linear in time). ``vo`` holds one
    motion per odometry sample (the camera's frames are the odometry's times; motion since the previous sample):
    it is applied at its sample, and the pose is cloned at every sample. ``backend``: ``filterpy`` (default without
    ``vo``) or ``fast`` (default with it; cloning needs it)."""
    n = len(odom.t)
    if backend is None:
        backend = "filterpy" if vo is None else "fast"
    if vo is not None:
        if backend != "fast":
            raise ValueError("backend: visual odometry (pose cloning) needs the 'fast' back-end")
        if len(vo.t) != n or not np.allclose(vo.t, odom.t, atol=1e-6):
            raise InvalidInputError("vo.t", f"must be the odometry's {n} sample times")
    st = FusionStream(odom, gnss, cfg, backend=backend, k0=k0, clone=vo is not None)
    out_x = np.empty((n, 4))
    out_P = np.empty((n, 4, 4))
    out_x[0], out_P[0] = st.ekf.x, st.ekf.P
    for i in range(1, n):
        st.advance(i)
        if vo is not None:
            ok = bool(vo.ok[i])
            st.update_motion(np.array([vo.dx[i], vo.dy[i], vo.dyaw[i]]) if ok else None, vo.R[i] if ok else None)
        out_x[i], out_P[i] = st.ekf.x, st.ekf.P
    rej = int(np.sum(~st.accepted_pos & np.isfinite(st.nis_pos)))
    if rej:
        log.info("EKF gated out %d of %d GNSS position fixes", rej, int(np.isfinite(st.nis_pos).sum()))
    return EkfResult(t=np.asarray(odom.t, float), x=out_x[:, 0], y=out_x[:, 1], yaw=out_x[:, 2], k=out_x[:, 3],
                     P=out_P, nis_pos=st.nis_pos, accepted_pos=st.accepted_pos, nis_yaw=st.nis_yaw,
                     accepted_yaw=st.accepted_yaw, nis_vo=st.nis_vo, accepted_vo=st.accepted_vo)


# ------------------------------------------------------------------------------------------ consistency


def nees(err: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Normalised estimation error squared per sample: ``err`` (n, d), ``P`` (n, d, d)."""
    sol = np.linalg.solve(P, err[..., None])[..., 0]
    return np.einsum("ij,ij->i", err, sol)


def pose_errors(res: EkfResult, tx: np.ndarray, ty: np.ndarray, tyaw: np.ndarray) -> np.ndarray:
    """``(n, 3)`` estimate − truth in ``x, y, yaw`` (yaw wrapped)."""
    return np.column_stack([res.x - tx, res.y - ty, wrap_angle(res.yaw - tyaw)])


def chi2_interval(dof: int, runs: int, conf: float = 0.95) -> tuple[float, float]:
    """Two-sided ``conf`` interval of the average of ``runs`` independent χ²(``dof``) samples."""
    a = (1.0 - conf) / 2.0
    return float(chi2.ppf(a, dof * runs) / runs), float(chi2.ppf(1 - a, dof * runs) / runs)
