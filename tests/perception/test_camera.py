"""Camera model: the D455 footprint matches DESIGN §4, projection and back-projection invert each other,
image top is the direction of travel, params.yaml round-trips."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.perception.camera import PinholeCamera


def test_d455_footprint():
    cam = PinholeCamera.d455()
    w, h = cam.view_m
    assert w == pytest.approx(1.4, rel=1e-6)
    assert h == pytest.approx(0.7875, abs=0.01)  # 1.4 m x 0.78 m at 0.78 m height
    fp = cam.footprint((0.0, 0.0, 0.0))
    assert np.ptp(fp[:, 0]) == pytest.approx(h, rel=1e-3) and np.ptp(fp[:, 1]) == pytest.approx(w, rel=1e-3)


def test_projection_round_trip_with_wobble():
    cam = PinholeCamera.d455()
    pose = (3.0, -1.0, math.radians(30))
    pts = np.array([[3.7, -1.0], [3.9, -0.8], [3.5, -1.3]])
    uv = cam.world_to_image(pts, pose, 0.01, -0.02)
    np.testing.assert_allclose(cam.image_to_world(uv, pose, 0.01, -0.02), pts, atol=1e-9)


def test_image_orientation():
    cam = PinholeCamera.d455()
    pose = (0.0, 0.0, 0.0)
    centre = cam.world_to_image(np.array([[cam.mount_x, 0.0]]), pose)[0]
    ahead = cam.world_to_image(np.array([[cam.mount_x + 0.1, 0.0]]), pose)[0]
    left = cam.world_to_image(np.array([[cam.mount_x, 0.1]]), pose)[0]
    np.testing.assert_allclose(centre, [cam.cx, cam.cy], atol=1e-9)
    assert ahead[1] < centre[1] and left[0] < centre[0]  # forward = up, left = left


def test_params_round_trip_and_errors():
    cam = PinholeCamera.d455(320, 180)
    assert PinholeCamera.from_params(cam.to_params()) == cam
    with pytest.raises(InvalidInputError, match="fx"):
        PinholeCamera.from_params({"camera": {"width": 10}})
