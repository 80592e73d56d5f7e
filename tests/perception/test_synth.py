"""Synthetic rows: frames have the camera's size, the instance map agrees with the ground-truth objects,
generation is deterministic per seed, wind moves leaves, and calm rows are static."""

from __future__ import annotations

import numpy as np
import pytest

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.perception.synth import GroundTruthCounter, RowConfig, generate_row


def test_frame_shapes_and_ground_truth(corn_row):
    f = corn_row.render(20, depth=True)
    assert f.rgb.shape == (360, 640, 3) and f.rgb.dtype == np.uint8
    assert f.depth.shape == (360, 640) and f.depth.dtype == np.uint16
    soil = f.instances == 0
    assert 700 < np.median(f.depth[soil]) < 860  # camera 0.78 m above the ground
    if (~soil).any():
        assert np.median(f.depth[~soil]) < np.median(f.depth[soil])
    objs = corn_row.objects(f)
    assert objs
    for o in objs:
        m = f.instances == o.index + 1
        ys, xs = np.nonzero(m)
        assert (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1) == o.box and m.sum() == o.area
    assert {o.cls for o in objs} <= {"crop", "weed"}
    assert abs(len(corn_row) - corn_row.config.length_m / corn_row.config.speed * 15) < 20


def test_deterministic_and_wind():
    a = generate_row(RowConfig(length_m=1.0, seed=3))
    b = generate_row(RowConfig(length_m=1.0, seed=3))
    np.testing.assert_array_equal(a.render(5).rgb, b.render(5).rgb)
    calm = generate_row(RowConfig.calm(length_m=1.0, seed=3))
    p = next(p for p in calm.plants if p.cls == "crop")
    assert np.allclose(p.polygons(0.0, 0.0, 1.0)[0], p.polygons(1.0, 0.0, 1.0)[0])
    assert not np.allclose(p.polygons(0.0, 1.0, 1.0)[0], p.polygons(0.5, 1.0, 1.0)[0])


def test_ground_truth_counter(corn_row):
    gt = GroundTruthCounter(640, 360)
    for k in range(0, len(corn_row), 3):
        gt.add(corn_row.objects(corn_row.render(k)))
    c = gt.counts()
    assert c["crop"] > 20 and c["weed"] > 10


@pytest.mark.parametrize("kw", [{"crop": "rice"}, {"length_m": -1.0}, {"wind": 5.0}, {"width": 10}])
def test_bad_config(kw):
    with pytest.raises(InvalidInputError):
        generate_row(RowConfig(**kw))
