"""EKF fusion of odometry + GNSS: consistency (NEES/NIS in chi-square bounds), accuracy vs odometry alone,
outlier gating, outage survival, and agreement of the filterpy and fast back-ends."""

from __future__ import annotations

import numpy as np
import pytest

from bonnbot_opt.localization.ekf import EkfConfig, PoseEKF, chi2_interval, nees, pose_errors, run_ekf
from bonnbot_opt.localization.sensors import (
    GnssConfig,
    OdometryConfig,
    simulate_gnss,
    simulate_odometry,
    simulate_trajectory,
)


def _run(seed: int, gnss_cfg: GnssConfig | None = None, length: float = 15.0, ekf_cfg: EkfConfig | None = None,
         backend: str = "filterpy"):
    gnss_cfg = gnss_cfg or GnssConfig()
    ekf_cfg = ekf_cfg or EkfConfig()
    rng = np.random.default_rng(seed)
    traj = simulate_trajectory(length, 0.5, rng=rng)
    times = np.arange(0.0, traj.t[-1], 1 / 15)
    odom = simulate_odometry(traj, times, OdometryConfig(), rng)
    gnss = simulate_gnss(traj, gnss_cfg, rng)
    res = run_ekf(odom, gnss, ekf_cfg, backend=backend)
    tx, ty, tyaw = traj.at(times)
    return traj, odom, gnss, res, (tx, ty, tyaw)


def test_nees_and_nis_inside_chi2_bounds_over_monte_carlo_runs():
    """Proves the filter is consistent: its covariance matches its actual error (NEES, 3 dof) and its
    innovations match their predicted covariance (NIS, 2 dof) on simulated runs with outages."""
    runs = 12
    nees_runs, nis_runs = [], []
    for seed in range(runs):
        _, _, _, res, (tx, ty, tyaw) = _run(seed, GnssConfig.clean(outage_rate_per_s=1 / 20))
        nees_runs.append(nees(pose_errors(res, tx, ty, tyaw), res.P[:, :3, :3]))
        nis_runs.append(res.nis_pos[res.accepted_pos])
    n = min(len(v) for v in nees_runs)
    avg = np.mean([v[:n] for v in nees_runs], axis=0)[15:]  # skip the first second (initial transient)
    lo, hi = chi2_interval(3, runs, 0.95)
    inside = np.mean((avg >= lo) & (avg <= hi))
    assert inside >= 0.85, f"time-averaged NEES inside the 95% band only {inside:.0%} of the time"
    assert 2.0 < avg.mean() < 4.2
    all_nis = np.concatenate(nis_runs)
    lo2, hi2 = chi2_interval(2, len(all_nis), 0.99)
    assert lo2 <= all_nis.mean() <= hi2 * 1.05, all_nis.mean()


def test_ekf_position_rmse_beats_odometry_alone():
    """Proves fusion helps: over several seeds the EKF position RMSE is a few cm while odometry drifts."""
    for seed in range(3):
        _, odom, _, res, (tx, ty, _) = _run(100 + seed)
        ekf_rmse = np.sqrt(np.mean((res.x - tx) ** 2 + (res.y - ty) ** 2))
        odo_rmse = np.sqrt(np.mean((odom.x - tx) ** 2 + (odom.y - ty) ** 2))
        assert ekf_rmse < 0.05, ekf_rmse
        assert ekf_rmse < 0.25 * odo_rmse, (ekf_rmse, odo_rmse)
        # and it has learned the slip: k ≈ 1 / (1 + slip)
        assert abs(res.k[-1] - 1 / (1 + odom.slip[-1])) < 0.05


def test_gating_rejects_injected_outliers():
    """Proves the Mahalanobis gate: ≥ 95 % of injected multipath jumps (0.4–3 m) are rejected, almost no
    good fix is, and the gated filter stays accurate while an ungated one does not."""
    cfg = GnssConfig(outlier_prob=0.1, outage_rate_per_s=0.0)
    _, _, gnss, res, (tx, ty, _) = _run(7, cfg, length=20.0)
    seen = np.isfinite(res.nis_pos)
    out = gnss.outlier & seen
    assert out.sum() > 20
    assert np.mean(~res.accepted_pos[out]) >= 0.95
    good = ~gnss.outlier & seen
    assert np.mean(~res.accepted_pos[good]) < 0.03
    rmse = np.sqrt(np.mean((res.x - tx) ** 2 + (res.y - ty) ** 2))
    _, _, _, res_ng, _ = _run(7, cfg, length=20.0, ekf_cfg=EkfConfig(gating=False))
    rmse_ng = np.sqrt(np.mean((res_ng.x - tx) ** 2 + (res_ng.y - ty) ** 2))
    assert rmse < 0.05 and rmse_ng > 2 * rmse, (rmse, rmse_ng)


def test_heading_outliers_are_gated():
    cfg = GnssConfig(heading_outlier_prob=0.1, outage_rate_per_s=0.0, outlier_prob=0.0)
    _, _, gnss, res, _ = _run(8, cfg)
    seen = np.isfinite(res.nis_yaw)
    assert np.mean(~res.accepted_yaw[gnss.heading_outlier & seen]) >= 0.95


def test_survives_outage_and_reconverges():
    """Proves outage handling: with no GNSS for 8 s the covariance grows but the error stays bounded and
    it falls back to the GNSS level once fixes return."""
    rng = np.random.default_rng(3)
    traj = simulate_trajectory(15.0, 0.5, rng=rng)
    times = np.arange(0.0, traj.t[-1], 1 / 15)
    odom = simulate_odometry(traj, times, OdometryConfig(), rng)
    gnss = simulate_gnss(traj, GnssConfig.clean(), rng)
    keep = (gnss.t < 10) | (gnss.t > 18)
    for name in ("t", "x", "y", "heading", "quality", "hdop", "outlier", "heading_outlier"):
        setattr(gnss, name, getattr(gnss, name)[keep])
    res = run_ekf(odom, gnss)
    tx, ty, _ = traj.at(times)
    err = np.hypot(res.x - tx, res.y - ty)
    sig = np.sqrt(res.P[:, 0, 0] + res.P[:, 1, 1])
    i_before, i_end, i_after = np.searchsorted(times, [9.9, 17.9, 23.0])
    assert sig[i_end] > 2 * sig[i_before]
    assert err[i_before:i_end].max() < 0.15
    assert err[i_after:].max() < 0.06


def test_filterpy_and_fast_backends_agree():
    _, _, _, a, _ = _run(11)
    _, _, _, b, _ = _run(11, backend="fast")
    np.testing.assert_allclose(a.poses(), b.poses(), atol=1e-9)
    np.testing.assert_allclose(a.P, b.P, atol=1e-12)


def test_bad_backend_is_an_error():
    with pytest.raises(ValueError):
        PoseEKF(backend="nope")


def test_antenna_lever_arm_is_removed_rotated_by_the_heading_and_both_backends_agree():
    """Fixes of an antenna 0.5 m ahead / 0.2 m left of the tracked point, robot at yaw 1.2 rad: the estimate
    converges on the point, not on the antenna; the yaw column of the Jacobian (lever arm) lets a heading error
    show in the position residual; the fast and the filterpy back-ends give the same state."""
    lever, yaw, base = (0.5, 0.2), 1.2, np.array([3.0, -1.0])
    c, s = np.cos(yaw), np.sin(yaw)
    antenna = base + np.array([c * lever[0] - s * lever[1], s * lever[0] + c * lever[1]])
    out = []
    for backend in ("fast", "filterpy"):
        f = PoseEKF(EkfConfig(init_sigma_pos=1.0), (0.0, 0.0, yaw), backend=backend)
        for _ in range(50):
            f.predict(0.0, 0.0, 0.1)
            assert f.update_position(*antenna, sigma=0.02, lever=lever)
        out.append(f.x)
        assert np.hypot(*(f.x[:2] - base)) < 1e-3, f.x
    np.testing.assert_allclose(out[0], out[1], atol=1e-9)
    # with the lever arm, the position fix informs the yaw (its covariance shrinks); without, it cannot
    f0, f1 = (PoseEKF(EkfConfig(init_sigma_yaw=0.2), (0.0, 0.0, 0.0), backend="fast") for _ in range(2))
    f0.update_position(0.0, 0.0, 0.02)
    f1.update_position(0.5, 0.0, 0.02, lever=(0.5, 0.0))
    assert f1.P[2, 2] < 0.5 * f0.P[2, 2] and abs(f0.P[2, 2] - 0.04) < 1e-12
