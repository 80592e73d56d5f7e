"""SB20-layout writer and loader: a generated data set round-trips (frames, masks, poses, GNSS, splits,
camera), and bad data — missing files, malformed CSV/YAML/JSON, images of the wrong size — gives one
clear line (InvalidInputError; at the CLI exit 2)."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from bonnbot_opt.cli import main
from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.localization.sensors import wrap_angle
from bonnbot_opt.perception.dataset import load_dataset


def test_round_trip(dataset_dir):
    path, row = dataset_dir
    for f in ("beet_s2.json", "beet_s2.yaml", "poseDict.csv", "params.yaml", "gnss.nmea", "plants.csv", "depth"):
        assert (path / f).exists(), f
    ds = load_dataset(path)
    assert len(ds) == 24 and ds.camera == row.camera
    assert sorted(sum(ds.image_sets.values(), [])) == sorted(im["file_name"] for im in ds.images)
    assert len(ds.split("train")) > len(ds.split("eval")) > 0
    assert len(ds.img_mu) == 3 and all(0 < v < 1 for v in ds.img_mu)
    i = 7
    k = ds.images[i]["frame"]
    fr = row.render(k, depth=True)
    np.testing.assert_array_equal(ds.rgb(i), fr.rgb)
    np.testing.assert_array_equal(ds.depth(i), fr.depth)
    anns, masks = ds.annotations(i), ds.masks(i)
    assert len(anns) == len(masks) > 0
    for a, m in zip(anns, masks, strict=True):
        np.testing.assert_array_equal(m, fr.instances == a["plant_id"] + 1)
        x, y, w, h = a["bbox"]
        ys, xs = np.nonzero(m)
        assert (x, y, x + w, y + h) == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
    np.testing.assert_allclose(ds.poses.x, row.odometry.x[: len(ds)], atol=1e-5)
    assert np.max(np.abs(wrap_angle(ds.poses.yaw - row.odometry.yaw[: len(ds)]))) < 1e-5
    # GNSS replays from gnss.nmea onto the frames' time base
    g = ds.gnss
    assert g is not None and len(g) == len(row.gnss)
    np.testing.assert_allclose(g.t - ds.timestamps[0], row.gnss.t, atol=2e-3)
    np.testing.assert_allclose(g.x, row.gnss.x, atol=1e-3)
    assert ds.plants.shape == (len(row.plants), 5)


@pytest.fixture()
def copy(dataset_dir, tmp_path):
    src, _ = dataset_dir
    dst = tmp_path / src.name
    shutil.copytree(src, dst)
    return dst


@pytest.mark.parametrize("missing", ["beet_s2.json", "beet_s2.yaml", "poseDict.csv", "params.yaml"])
def test_missing_file(copy, missing):
    (copy / missing).unlink()
    with pytest.raises(InvalidInputError, match="missing file") as exc:
        load_dataset(copy)
    assert missing in str(exc.value) and "\n" not in str(exc.value)


@pytest.mark.parametrize("text, rule", [
    ("time,x,y\n1,2,3\n", "header"),
    ("ts,tx,ty,tz,qx,qy,qz,qw\n1,2,3,0,0,0,0,1\n2,abc,3,0,0,0,0,1\n", "poseDict.csv:3"),
    ("ts,tx,ty,tz,qx,qy,qz,qw\n1,2,3,0,0,0\n", "expected 8 fields"),
    ("ts,tx,ty,tz,qx,qy,qz,qw\n", "no pose rows"),
    ("ts,tx,ty,tz,qx,qy,qz,qw\n2,0,0,0,0,0,0,1\n1,0,0,0,0,0,0,1\n", "must not decrease"),
])
def test_malformed_pose_csv(copy, text, rule):
    (copy / "poseDict.csv").write_text(text)
    with pytest.raises(InvalidInputError, match=rule):
        load_dataset(copy)


def test_malformed_json_yaml_params(copy):
    (copy / "beet_s2.json").write_text("{not json")
    with pytest.raises(InvalidInputError, match="not valid JSON"):
        load_dataset(copy)


def test_malformed_yaml(copy):
    (copy / "params.yaml").write_text("camera: [unclosed\n")
    with pytest.raises(InvalidInputError, match="not valid YAML"):
        load_dataset(copy)


def test_wrong_image_size_and_missing_image(copy):
    ds = load_dataset(copy)
    name = ds.images[0]["file_name"]
    cv2.imwrite(str(copy / name), np.zeros((100, 200, 3), np.uint8))
    with pytest.raises(InvalidInputError, match="expected 640x360 pixels, got 200x100"):
        ds.rgb(0)
    (copy / ds.images[1]["file_name"]).unlink()
    with pytest.raises(InvalidInputError, match="missing or unreadable"):
        ds.rgb(1)


def test_cli_reports_bad_data_in_one_line(copy, capsys):
    coco = json.loads((copy / "beet_s2.json").read_text())
    coco["images"][0].pop("file_name")
    (copy / "beet_s2.json").write_text(json.dumps(coco))
    assert main(["train-detector", str(copy), "--quick"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("bonnbot-opt: error:") and "file_name" in err and "\n" not in err
    assert main(["train-detector", str(copy / "nope")]) == 2


def test_pipeline_runs_on_a_loaded_data_set(dataset_dir):
    """The same detector + tracker + EKF chain runs on a data set read from disk (as it would on SB20):
    odometry from poseDict.csv, GNSS replayed from gnss.nmea."""
    from bonnbot_opt.perception.pipeline import dataset_poses, process_dataset

    path, row = dataset_dir
    ds = load_dataset(path)
    trs = process_dataset(ds, "exg", trackers=("dr", "iou"))
    assert set(trs) == {(m, loc) for m in ("dr", "iou") for loc in ("odometry", "ekf")}
    assert trs[("dr", "ekf")].counts()["crop"] > 0
    track, world = dataset_poses(ds, "ekf")
    x, y, _ = row.trajectory.at(row.frame_times[: len(ds)])
    assert np.hypot(world[:, 0] - x, world[:, 1] - y).max() < 0.1
