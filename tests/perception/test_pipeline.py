"""Perception for the planner (item 7 hand-over): detect_weeds_world places tracked weeds in the world
frame with the EKF pose; the positions match the true weeds, and the EKF places them better than
odometry alone. Also the EKF-vs-odometry tracking poses."""

from __future__ import annotations

import numpy as np
import pytest

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.perception.pipeline import detect_weeds_world, row_poses
from bonnbot_opt.perception.synth import RowConfig, generate_row


@pytest.fixture(scope="module")
def row():
    return generate_row(RowConfig(length_m=4.0, seed=4, crop="sugar_beet", wind=0.3))


def _errors(row, plants):
    true_w = np.array([[p.x, p.y] for p in row.plants if p.cls == "weed"])
    found = np.array([[p.x, p.y] for p in plants])
    d = np.hypot(found[:, None, 0] - true_w[None, :, 0], found[:, None, 1] - true_w[None, :, 1])
    return d.min(axis=1)


def test_weeds_in_world_frame_with_ekf(row):
    weeds = detect_weeds_world(row, "oracle")
    assert len(weeds) > 20 and all(p.label == "weed" for p in weeds)
    assert [p.x for p in weeds] == sorted(p.x for p in weeds)
    err = _errors(row, weeds)
    assert np.median(err) < 0.03 and np.mean(err < 0.05) > 0.8, np.percentile(err, [50, 90])
    odo = detect_weeds_world(row, "oracle", localization="odometry")
    assert np.median(_errors(row, odo)) > np.median(err)
    with_crops = detect_weeds_world(row, "oracle", include_crops=True)
    assert len(with_crops) > len(weeds)


def test_row_poses(row):
    track, world = row_poses(row, "ekf")
    assert track.shape == world.shape == (len(row), 3)
    x, y, _ = row.trajectory.at(row.frame_times)
    odo, _ = row_poses(row, "odometry")
    # the EKF's between-frame motion is closer to the true motion than raw odometry's
    true_step = np.hypot(np.diff(x), np.diff(y))
    e_ekf = np.abs(np.hypot(*np.diff(track[:, :2], axis=0).T) - true_step)[30:].mean()
    e_odo = np.abs(np.hypot(*np.diff(odo[:, :2], axis=0).T) - true_step)[30:].mean()
    assert e_ekf < e_odo
    assert np.hypot(world[:, 0] - x, world[:, 1] - y).mean() < 0.05
    with pytest.raises(InvalidInputError):
        row_poses(row, "lidar")
