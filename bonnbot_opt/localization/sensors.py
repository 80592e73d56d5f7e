"""Simulated ground truth and localisation sensors: wheel odometry and dual-antenna GNSS.

Frames and units: the world frame is a local tangent plane (ENU: ``x`` east, ``y`` north, metres);
``yaw`` is the robot's heading in radians, counter-clockwise from ``x``. Times are seconds.

The models are deliberately simple but have the error sources that matter for tracking:

- odometry: a slowly varying longitudinal slip (Ornstein–Uhlenbeck around a mean bias; wheels report
  more distance than the ground moved), white noise on each distance increment and on each yaw
  increment (heading random walk);
- GNSS: fixes at ``rate_hz`` with white horizontal noise (``sigma_horizontal`` is the horizontal RMS,
  so each axis has ``sigma_horizontal / sqrt(2)``), dual-antenna heading with ``sigma_heading``, outages
  (no fix) and outliers (multipath jumps, flagged only in the simulation's truth field).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import overload

import numpy as np


@overload
def wrap_angle(a: float) -> float: ...
@overload
def wrap_angle(a: np.ndarray) -> np.ndarray: ...
def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angle(s) to ``[-pi, pi)`` (radians); a scalar in gives a float out."""
    r = (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi
    return float(r) if r.ndim == 0 else r


@dataclass(frozen=True)
class Trajectory:
    """A planar robot trajectory: times ``t`` (s), position ``x, y`` (m, world) and ``yaw`` (rad).

    ``roll``/``pitch`` (rad) are the platform's wobble (zero when not simulated)."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    roll: np.ndarray | None = None
    pitch: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.t)

    def at(self, times: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Linearly interpolated ``(x, y, yaw)`` at ``times`` (yaw interpolated unwrapped)."""
        tt = np.asarray(times, dtype=float)
        yaw_u = np.unwrap(self.yaw)
        return (np.interp(tt, self.t, self.x), np.interp(tt, self.t, self.y),
                wrap_angle(np.interp(tt, self.t, yaw_u)))

    def wobble_at(self, times: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Interpolated ``(roll, pitch)`` (rad) at ``times``; zeros when there is no wobble."""
        tt = np.asarray(times, dtype=float)
        if self.roll is None or self.pitch is None:
            return np.zeros_like(tt), np.zeros_like(tt)
        return np.interp(tt, self.t, self.roll), np.interp(tt, self.t, self.pitch)

    def poses(self) -> np.ndarray:
        """``(n, 3)`` array of ``[x, y, yaw]``."""
        return np.column_stack([self.x, self.y, self.yaw])


def _ou(rng: np.random.Generator, n: int, dt: float, sigma: float, tau: float) -> np.ndarray:
    """Stationary Ornstein–Uhlenbeck samples (std ``sigma``, time constant ``tau`` s) on a grid ``dt``."""
    out = np.empty(n)
    if n == 0:
        return out
    a = math.exp(-dt / tau) if tau > 0 else 0.0
    b = sigma * math.sqrt(max(1.0 - a * a, 0.0))
    out[0] = rng.normal(0.0, sigma)
    w = rng.normal(0.0, 1.0, n)
    for i in range(1, n):
        out[i] = a * out[i - 1] + b * w[i]
    return out


def simulate_trajectory(
    length_m: float,
    speed: float = 0.5,
    *,
    rate_hz: float = 150.0,
    start: tuple[float, float, float] = (0.0, 0.0, 0.0),
    weave_m: float = 0.02,
    speed_var: float = 0.05,
    wobble_deg: float = 0.0,
    rng: np.random.Generator | None = None,
) -> Trajectory:
    """True trajectory of a robot driving ``length_m`` along a row from ``start = (x, y, yaw)``.

    The forward speed (m/s) varies by ``speed_var`` (relative std, OU with 3 s time constant); the
    robot weaves laterally by about ``weave_m`` (steering corrections); ``wobble_deg`` is the std of
    roll and pitch (uneven ground, OU with 0.4 s time constant)."""
    rng = rng or np.random.default_rng()
    if length_m <= 0 or speed <= 0:
        raise ValueError("length_m and speed must be positive")
    dt = 1.0 / rate_hz
    n = int(math.ceil(length_m / speed / dt * 1.3)) + 2
    v = speed * (1.0 + _ou(rng, n, dt, speed_var, 3.0))
    v = np.clip(v, 0.2 * speed, None)
    s = np.concatenate([[0.0], np.cumsum(v[:-1] * dt)])
    n = int(np.searchsorted(s, length_m)) + 1
    s, v = s[:n], v[:n]
    t = np.arange(n) * dt
    lam = 6.0
    phase = rng.uniform(0, 2 * math.pi)
    # heading relative to the row: the derivative of a sinusoidal weave plus a smooth OU wander
    # (steering corrections); lateral position is its integral, so motion and heading agree.
    rel_yaw = np.arctan(weave_m * 2 * math.pi / lam * np.cos(2 * math.pi * s / lam + phase))
    if weave_m > 0:
        rel_yaw = rel_yaw + _ou(rng, n, dt, 0.15 * weave_m / 0.02 * math.pi / 180.0, 2.0)
    ds = np.diff(s, prepend=0.0)
    lat = np.cumsum(ds * np.sin(rel_yaw))
    s = np.cumsum(ds * np.cos(rel_yaw))
    x0, y0, yaw0 = start
    c, si = math.cos(yaw0), math.sin(yaw0)
    x = x0 + c * s - si * lat
    y = y0 + si * s + c * lat
    yaw = wrap_angle(yaw0 + rel_yaw)
    roll = pitch = None
    if wobble_deg > 0:
        roll = _ou(rng, n, dt, math.radians(wobble_deg), 0.4)
        pitch = _ou(rng, n, dt, math.radians(wobble_deg), 0.4)
    return Trajectory(t=t, x=x, y=y, yaw=np.asarray(yaw), roll=roll, pitch=pitch)


# --------------------------------------------------------------------------------------------- odometry


@dataclass(frozen=True)
class OdometryConfig:
    """Wheel-odometry error model (see module doc). Fractions are of the distance increment."""

    slip_mean: float = 0.06
    slip_std: float = 0.04
    slip_tau_s: float = 5.0
    sigma_ds_frac: float = 0.02
    sigma_ds_min: float = 2e-4
    sigma_dtheta: float = 0.003  # rad/sqrt(s): heading random walk

    @classmethod
    def perfect(cls) -> OdometryConfig:
        return cls(slip_mean=0.0, slip_std=0.0, sigma_ds_frac=0.0, sigma_ds_min=0.0, sigma_dtheta=0.0)


@dataclass
class OdometryLog:
    """Odometry at times ``t`` (s): reported increments ``ds`` (m) and ``dtheta`` (rad) from the
    previous sample (the first is 0), and the integrated odometry pose ``x, y, yaw`` in the world
    frame (initialised at the true start pose). ``slip`` is the simulation's truth (NaN when read)."""

    t: np.ndarray
    ds: np.ndarray
    dtheta: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    slip: np.ndarray | None = None

    def poses(self) -> np.ndarray:
        return np.column_stack([self.x, self.y, self.yaw])

    @classmethod
    def from_poses(cls, t: np.ndarray, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> OdometryLog:
        """Recover increments from an odometry pose stream (e.g. a ``poseDict.csv``)."""
        dx, dy = np.diff(x, prepend=x[:1]), np.diff(y, prepend=y[:1])
        heading = np.concatenate([[yaw[0]], yaw[:-1]])
        dth = wrap_angle(np.diff(yaw, prepend=yaw[:1]))
        mid = heading + 0.5 * dth
        ds = dx * np.cos(mid) + dy * np.sin(mid)  # signed distance along the mid heading
        return cls(t=np.asarray(t, float), ds=ds, dtheta=np.asarray(dth), x=np.asarray(x, float),
                   y=np.asarray(y, float), yaw=np.asarray(yaw, float))


def integrate_odometry(ds: np.ndarray, dtheta: np.ndarray, start: tuple[float, float, float]
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dead-reckon increments (mid-point unicycle) from ``start``; returns ``x, y, yaw`` arrays."""
    yaw = start[2] + np.cumsum(dtheta)
    mid = yaw - 0.5 * dtheta
    x = start[0] + np.cumsum(ds * np.cos(mid))
    y = start[1] + np.cumsum(ds * np.sin(mid))
    return x, y, wrap_angle(yaw)


def simulate_odometry(traj: Trajectory, times: np.ndarray, cfg: OdometryConfig = OdometryConfig(),
                      rng: np.random.Generator | None = None) -> OdometryLog:
    """Wheel odometry sampled at ``times`` (s) along ``traj`` with the errors of ``cfg``."""
    rng = rng or np.random.default_rng()
    times = np.asarray(times, dtype=float)
    tx, ty, tyaw = traj.at(times)
    dx, dy = np.diff(tx, prepend=tx[:1]), np.diff(ty, prepend=ty[:1])
    ds_true = np.hypot(dx, dy)
    dth_true = wrap_angle(np.diff(np.unwrap(tyaw), prepend=np.unwrap(tyaw)[:1]))
    dt = np.diff(times, prepend=times[:1])
    step = float(np.median(dt[1:])) if len(dt) > 1 else 1.0
    slip = cfg.slip_mean + (_ou(rng, len(times), step, cfg.slip_std, cfg.slip_tau_s) if cfg.slip_std > 0
                            else np.zeros(len(times)))
    sig = cfg.sigma_ds_frac * ds_true + cfg.sigma_ds_min * (ds_true > 0)
    ds = ds_true * (1.0 + slip) + rng.normal(0.0, 1.0, len(times)) * sig
    dth = dth_true + rng.normal(0.0, 1.0, len(times)) * cfg.sigma_dtheta * np.sqrt(dt)
    ds[0] = dth[0] = 0.0
    x, y, yaw = integrate_odometry(ds, dth, (float(tx[0]), float(ty[0]), float(tyaw[0])))
    return OdometryLog(t=times, ds=ds, dtheta=dth, x=x, y=y, yaw=np.asarray(yaw), slip=slip)


# ------------------------------------------------------------------------------------------------- GNSS


@dataclass(frozen=True)
class GnssConfig:
    """Dual-antenna RTK GNSS model. ``sigma_horizontal`` (m) is the horizontal RMS error."""

    rate_hz: float = 10.0
    sigma_horizontal: float = 0.04
    sigma_heading_deg: float = 0.3
    outage_rate_per_s: float = 1.0 / 40.0
    outage_mean_s: float = 3.0
    outlier_prob: float = 0.02
    outlier_range_m: tuple[float, float] = (0.4, 3.0)
    heading_outlier_prob: float = 0.01
    heading_outlier_range_deg: tuple[float, float] = (5.0, 40.0)

    @property
    def sigma_axis(self) -> float:
        return self.sigma_horizontal / math.sqrt(2.0)

    @classmethod
    def clean(cls, **kw: float) -> GnssConfig:
        """No outages and no outliers."""
        base = dict(outage_rate_per_s=0.0, outlier_prob=0.0, heading_outlier_prob=0.0)
        base.update(kw)
        return cls(**base)  # type: ignore[arg-type]


@dataclass
class GnssLog:
    """GNSS fixes: time ``t`` (s), position ``x, y`` (m, world), ``heading`` (yaw, rad; NaN when the
    epoch has none), fix ``quality`` (NMEA GGA: 0 invalid, 1 GPS, 4 RTK fixed, 5 RTK float).
    ``outlier``/``heading_outlier`` are the simulation's truth flags (all False when read from NMEA)."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    quality: np.ndarray
    hdop: np.ndarray = field(default_factory=lambda: np.zeros(0))
    outlier: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    heading_outlier: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))

    def __post_init__(self) -> None:
        n = len(self.t)
        if len(self.hdop) != n:
            self.hdop = np.full(n, 0.8)
        if len(self.outlier) != n:
            self.outlier = np.zeros(n, bool)
        if len(self.heading_outlier) != n:
            self.heading_outlier = np.zeros(n, bool)

    def __len__(self) -> int:
        return len(self.t)


def simulate_gnss(traj: Trajectory, cfg: GnssConfig = GnssConfig(), rng: np.random.Generator | None = None,
                  t0: float | None = None, t1: float | None = None) -> GnssLog:
    """GNSS fixes along ``traj`` between ``t0`` and ``t1`` (s; default: the whole trajectory)."""
    rng = rng or np.random.default_rng()
    t0 = float(traj.t[0]) if t0 is None else t0
    t1 = float(traj.t[-1]) if t1 is None else t1
    period = 1.0 / cfg.rate_hz
    times = t0 + rng.uniform(0, period) + np.arange(0.0, max(t1 - t0, 0.0), period)
    times = times[times <= t1]
    keep = np.ones(len(times), bool)
    if cfg.outage_rate_per_s > 0:
        t = t0
        while True:
            t += rng.exponential(1.0 / cfg.outage_rate_per_s)
            if t > t1:
                break
            dur = rng.exponential(cfg.outage_mean_s)
            keep &= ~((times >= t) & (times < t + dur))
            t += dur
    times = times[keep]
    x, y, yaw = traj.at(times)
    n = len(times)
    sa = cfg.sigma_axis
    gx = x + rng.normal(0, sa, n)
    gy = y + rng.normal(0, sa, n)
    hd = np.asarray(wrap_angle(yaw + rng.normal(0, math.radians(cfg.sigma_heading_deg), n)))
    out = rng.random(n) < cfg.outlier_prob
    if out.any():
        mag = rng.uniform(*cfg.outlier_range_m, out.sum())
        ang = rng.uniform(0, 2 * math.pi, out.sum())
        gx[out] += mag * np.cos(ang)
        gy[out] += mag * np.sin(ang)
    hout = rng.random(n) < cfg.heading_outlier_prob
    if hout.any():
        mag = np.radians(rng.uniform(*cfg.heading_outlier_range_deg, hout.sum()))
        hd[hout] = wrap_angle(hd[hout] + mag * rng.choice([-1.0, 1.0], hout.sum()))
    return GnssLog(t=times, x=gx, y=gy, heading=hd, quality=np.full(n, 4, dtype=int),
                   hdop=np.full(n, 0.8), outlier=out, heading_outlier=hout)
