"""Ground-plane visual odometry against the renderer's true motion, and its fusion in the EKF (pose cloning):
consistency (NEES/NIS) with the camera on and off, the odometry scale learned from the camera alone, and the local
frame's drift over the ~1 m from the view to the nozzles."""

from __future__ import annotations

import numpy as np
import pytest

from bonnbot_opt.localization.ekf import EkfConfig, PoseEKF, nees, pose_errors, run_ekf
from bonnbot_opt.localization.visual_odometry import VisualOdometry, VoLog, ground_plane, relative_motion
from bonnbot_opt.perception.synth import RowConfig, generate_row


@pytest.fixture(scope="module")
def vo_row():
    """A 3 m sugar-beet row (wind, wobble, lighting, slipping odometry), VO with and without the depth plane."""
    row = generate_row(RowConfig(length_m=2.5, crop="sugar_beet", seed=11))
    with_d, no_d = VisualOdometry(row.camera), VisualOdometry(row.camera)
    logs = VoLog.empty(row.frame_times), VoLog.empty(row.frame_times)
    tilt = []
    for k in range(len(row)):
        f = row.render(k, depth=True)
        logs[0].set(k, with_d.step(f.rgb, f.depth))
        logs[1].set(k, no_d.step(f.rgb, None))
        tilt.append((*ground_plane(f.depth, row.camera), *f.wobble))
    tx, ty, tyaw = row.trajectory.at(row.frame_times)
    truth = relative_motion(np.column_stack([tx, ty, tyaw]))
    return row, logs[0], logs[1], truth, np.array(tilt)


def _errors(log: VoLog, truth: np.ndarray) -> np.ndarray:
    ok = log.ok
    return np.column_stack([log.dx, log.dy, log.dyaw])[ok] - truth[ok]


def test_vo_matches_the_true_motion_per_frame_and_per_metre(vo_row):
    """Each frame-to-frame motion is within a fraction of a millimetre / milliradian of the truth (measured: 0.3 mm,
    0.35 mrad), and summed over the row the along-track error stays below 0.5 % of the distance (measured 0.3 %)."""
    row, log, _, truth, _ = vo_row
    assert log.ok[1:].all() and not log.ok[0]
    e = _errors(log, truth)
    assert np.std(e[:, 0]) < 0.8e-3 and np.std(e[:, 1]) < 0.8e-3, e.std(axis=0)
    assert np.sqrt(np.mean(e[:, 2] ** 2)) < 0.8e-3
    travelled = truth[log.ok, 0].sum()
    assert travelled > 2.0
    assert abs(e[:, 0].sum()) / travelled < 0.005
    assert abs(e[:, 2].sum()) < 5e-3  # heading change over the row (rad)


def test_depth_plane_removes_the_wobble(vo_row):
    """The depth plane gives the platform's roll/pitch (error < 0.05°) and camera height (< 2 mm); without it the
    wobble (0.3° std) enters each frame's motion: several times the error of the depth-corrected registration."""
    row, log, log_nd, truth, tilt = vo_row
    assert np.sqrt(np.mean((tilt[:, 0] - tilt[:, 3]) ** 2)) < np.radians(0.05)
    assert np.sqrt(np.mean((tilt[:, 1] - tilt[:, 4]) ** 2)) < np.radians(0.05)
    assert np.max(np.abs(tilt[:, 2] - row.camera.height_m)) < 0.002
    e, e_nd = _errors(log, truth), _errors(log_nd, truth)
    assert np.std(e_nd[:, 0]) > 3 * np.std(e[:, 0])


def test_ekf_with_vo_is_consistent_and_learns_the_slip(vo_row):
    """With VO the fused pose's NEES (3 dof) stays within a factor 2.5 of its expectation (measured 2.1 with GNSS,
    0.4 without), the VO NIS averages near its 3 dof (measured 2.1) and hardly any VO update is gated out; without
    GNSS the odometry scale converges to 1/(1 + slip) from the camera alone, and the local frame drifts less than
    2 mm over 1 m (30 frames), where the wheels alone drift ~1 cm."""
    row, log, _, _, _ = vo_row
    tx, ty, tyaw = row.trajectory.at(row.frame_times)
    cfg = EkfConfig()
    off = run_ekf(row.odometry, row.gnss, cfg)  # VO off: the same bound holds (measured 1.9)
    assert nees(pose_errors(off, tx, ty, tyaw), off.P[:, :3, :3])[15:].mean() < 2.5 * 3
    for gnss in (row.gnss, None):
        res = run_ekf(row.odometry, gnss, cfg, vo=log)
        ne = nees(pose_errors(res, tx, ty, tyaw), res.P[:, :3, :3])[15:]
        assert ne.mean() < 2.5 * 3, ne.mean()
        nis = res.nis_vo[np.isfinite(res.nis_vo)]
        assert 1.0 < nis.mean() < 6.0, nis.mean()
        assert res.accepted_vo[1:].mean() > 0.97
    local = run_ekf(row.odometry, None, cfg, vo=log)
    slip = row.odometry.slip
    assert abs(local.k[-1] - 1.0 / (1.0 + slip[-10:].mean())) < 0.02, (local.k[-1], slip[-1])
    drift = (local.x - tx)[30:] - (local.x - tx)[:-30]
    wheels = (row.odometry.x - tx)[30:] - (row.odometry.x - tx)[:-30]
    assert np.std(drift) < 0.002 and np.std(wheels) > 2 * np.std(drift), (np.std(drift), np.std(wheels))


def test_motion_update_needs_a_clone_and_the_fast_backend():
    """Without a clone a VO update changes nothing; the filterpy back-end refuses cloning in one line; a motion
    far outside its covariance is gated out."""
    f = PoseEKF(backend="fast")
    assert f.update_motion(np.zeros(3), np.eye(3) * 1e-6) is False
    f.clone()
    f.predict(0.03, 0.0, 1 / 15)
    assert f.update_motion(np.array([0.03, 0.0, 0.0]), np.diag([1e-7, 1e-7, 1e-7]))
    assert not f.update_motion(np.array([0.5, 0.0, 0.0]), np.diag([1e-7, 1e-7, 1e-7]))
    with pytest.raises(ValueError, match="backend"):
        PoseEKF(backend="filterpy").clone()
