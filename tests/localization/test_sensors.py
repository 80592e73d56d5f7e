"""Sensor models: perfect odometry reproduces the truth; slip makes odometry over-report distance; GNSS
noise has the configured horizontal RMS; outages remove fixes."""

from __future__ import annotations

import numpy as np

from bonnbot_opt.localization.sensors import (
    GnssConfig,
    OdometryConfig,
    OdometryLog,
    simulate_gnss,
    simulate_odometry,
    simulate_trajectory,
)


def test_perfect_odometry_follows_truth():
    rng = np.random.default_rng(1)
    traj = simulate_trajectory(5.0, 0.5, rng=rng)
    t = np.arange(0, traj.t[-1], 1 / 15)
    od = simulate_odometry(traj, t, OdometryConfig.perfect(), rng)
    tx, ty, _ = traj.at(t)
    assert np.max(np.hypot(od.x - tx, od.y - ty)) < 2e-3
    back = OdometryLog.from_poses(od.t, od.x, od.y, od.yaw)
    np.testing.assert_allclose(back.ds[1:], od.ds[1:], atol=1e-9)


def test_slip_over_reports_distance():
    rng = np.random.default_rng(2)
    traj = simulate_trajectory(10.0, 0.5, rng=rng)
    t = np.arange(0, traj.t[-1], 1 / 15)
    od = simulate_odometry(traj, t, OdometryConfig(slip_mean=0.08, slip_std=0.0), rng)
    assert od.ds.sum() / 10.0 > 1.05


def test_gnss_noise_and_outages():
    rng = np.random.default_rng(3)
    traj = simulate_trajectory(60.0, 0.5, rng=rng)
    g = simulate_gnss(traj, GnssConfig.clean(), rng)
    x, y, _ = traj.at(g.t)
    rms = np.sqrt(np.mean((g.x - x) ** 2 + (g.y - y) ** 2))
    assert 0.035 < rms < 0.045
    assert np.median(np.diff(g.t)) == np.float64(0.1) or abs(np.median(np.diff(g.t)) - 0.1) < 1e-9
    g2 = simulate_gnss(traj, GnssConfig(outage_rate_per_s=0.1, outage_mean_s=3.0), rng)
    assert len(g2) < 0.9 * len(g)
