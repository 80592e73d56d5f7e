"""Detectors: exg precision/recall on synthetic rows above stated floors; the simulated (Mask R-CNN
stand-in) detector; the registry; a tiny FCN trains for a few iterations, saves, loads and detects; bad
images and unknown detectors give clear errors."""

from __future__ import annotations

import numpy as np
import pytest

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.perception.detectors import ExgDetector, SimulatedDetector, available_detectors, make_detector
from bonnbot_opt.perception.pipeline import process_row

# Floors (IoU >= 0.5 one-to-one matching, every 3rd frame of a 3 m row, wind 0.5, lighting changes).
# Measured: sugar beet P 0.90 R 0.80 (crop R 0.90); corn P 0.85 R 0.66 (crop R 0.62: overlapping corn
# plants merge into one component, which the along-row split separates only in part).
FLOORS = {"sugar_beet": (0.80, 0.70, 0.80), "corn": (0.75, 0.55, 0.50)}


@pytest.mark.parametrize("which", ["beet_row", "corn_row"])
def test_exg_precision_recall_above_floors(which, request):
    row = request.getfixturevalue(which)
    run = process_row(row, "exg", localizations=("odometry",), trackers=("dr",), stride=3)
    p_min, r_min, crop_r_min = FLOORS[row.config.crop]
    assert run.detection.precision >= p_min, run.detection
    assert run.detection.recall >= r_min, run.detection
    assert run.detection_by_class["crop"].recall >= crop_r_min
    assert run.detection_by_class["weed"].precision >= 0.65


def test_exg_finds_crop_lines(beet_row):
    det = ExgDetector(beet_row.camera, row_spacing_m=0.5)
    for k in range(0, 30, 3):
        det.detect(beet_row.render(k).rgb)
    lines = det.crop_lines(det.vegetation_mask(beet_row.render(30).rgb))
    cam = beet_row.camera
    expect = cam.world_to_image(np.array([[beet_row.true_pose(30)[0][0] + cam.mount_x, 0.0]]),
                                beet_row.true_pose(30)[0])[0, 0]
    assert np.min(np.abs(lines - expect)) < 12  # within ~3 cm of the true centre line


def test_simulated_detector_error_model(corn_row):
    f = corn_row.render(10)
    objs = [o for o in corn_row.objects(f) if o.area >= 30]
    perfect = SimulatedDetector(miss_small=0, miss_large=0, jitter_frac=0, flip_prob=0, false_per_frame=0)
    d = perfect.detect_objects(objs)
    assert len(d) == len(objs)
    noisy = SimulatedDetector(seed=1)
    assert len(noisy.detect_objects(objs)) <= len(objs) + 3


def test_registry_and_errors(corn_row):
    assert {"exg", "fcn", "maskrcnn"} <= set(available_detectors())
    with pytest.raises(InvalidInputError, match="unknown detector"):
        make_detector("yolo")
    with pytest.raises(InvalidInputError, match="weights"):
        make_detector("fcn")
    try:
        import torchvision  # noqa: F401
    except ImportError:
        with pytest.raises(InvalidInputError, match="torchvision"):
            make_detector("maskrcnn", weights="x.pt")
    det = make_detector("exg", corn_row.camera)
    with pytest.raises(InvalidInputError, match="expected 640x360 pixels"):
        det.detect(np.zeros((100, 100, 3), np.uint8))
    with pytest.raises(InvalidInputError, match="uint8 RGB"):
        det.detect(np.zeros((360, 640), np.uint8))


def test_fcn_trains_saves_loads_and_detects(dataset_dir, tmp_path):
    from bonnbot_opt.perception.fcn import FcnDetector
    from bonnbot_opt.perception.training import train_fcn

    path, row = dataset_dir
    res = train_fcn(path, tmp_path / "fcn.pt", iterations=6, batch=2, crop=64, width=8, max_images=4)
    assert (tmp_path / "fcn.pt").exists() and res["iterations"] == 6
    assert set(res["valid_iou"]) == {"soil", "crop", "weed"}
    det = make_detector("fcn", row.camera, weights=str(tmp_path / "fcn.pt"))
    assert isinstance(det, FcnDetector)
    seg = det.segment(row.render(3).rgb)
    assert seg.shape == (360, 640) and set(np.unique(seg)) <= {0, 1, 2}
    assert isinstance(det.detect(row.render(3).rgb), list)
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    with pytest.raises(InvalidInputError, match="not fcn weights"):
        FcnDetector.load(tmp_path / "junk.pt")
