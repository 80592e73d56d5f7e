"""Trackers: born after min_hits, ended after max_age, re-projected with the pose change; a calm row with
perfect detections and no motion noise is counted exactly or within one; under wind jitter DR's count
error is at most IoU's."""

from __future__ import annotations

import numpy as np
import pytest

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.perception.camera import PinholeCamera
from bonnbot_opt.perception.detectors import Detection
from bonnbot_opt.perception.pipeline import process_row
from bonnbot_opt.perception.synth import RowConfig, generate_row
from bonnbot_opt.perception.tracking import LeafTrackRule, Tracker, box_iou, leaf_tracks

CAM = PinholeCamera.d455()
STILL = (0.0, 0.0, 0.0)


def _det(u: float, v: float, s: float = 20.0, label: str = "weed") -> Detection:
    return Detection((u - s / 2, v - s / 2, u + s / 2, v + s / 2), label)


@pytest.mark.parametrize("method", ["dr", "iou"])
def test_min_hits_and_max_age(method):
    tr = Tracker(CAM, method, min_hits=3, max_age=2)
    tr.update([_det(300, 150)], STILL)
    tr.update([_det(300, 150)], STILL)
    assert tr.counts()["weed"] == 0  # two hits: still tentative
    tr.update([_det(300, 150)], STILL)
    assert tr.counts()["weed"] == 1
    tr.update([], STILL)
    tr.update([], STILL)  # unseen for max_age frames: still alive
    tr.update([_det(301, 151)], STILL)
    assert len(tr.all_tracks()) == 1
    for _ in range(3):
        tr.update([], STILL)  # unseen for more than max_age frames: ended
    tr.update([_det(300, 150)], STILL)
    assert len(tr.all_tracks()) == 2 and tr.counts()["weed"] == 1


@pytest.mark.parametrize("method", ["dr", "iou"])
def test_reprojection_with_the_pose_change(method):
    """A plant that stays put on the ground moves down the image as the robot drives; the track follows it
    only when the pose change is applied."""
    tr = Tracker(CAM, method, min_hits=1, max_age=0)
    step = 0.05  # m per frame: ~23 px, more than the 20 px boxes
    for k in range(6):
        v = 100 + k * step * CAM.fy / CAM.height_m
        tr.update([_det(320, v)], (k * step, 0.0, 0.0))
    assert len(tr.all_tracks()) == 1
    frozen = Tracker(CAM, method, min_hits=1, max_age=0)
    for k in range(6):
        frozen.update([_det(320, 100 + k * step * CAM.fy / CAM.height_m)], STILL)
    assert len(frozen.all_tracks()) == 6


def test_dr_radius_rule_and_class_votes():
    tr = Tracker(CAM, "dr", min_hits=1, radius="min")
    tr.update([Detection((100, 100, 160, 120), "crop")], STILL)  # radius = min(60, 20) = 20 px
    tr.update([Detection((125, 100, 185, 120), "weed", 0.2)], STILL)  # centre moved 25 px > 20: new track
    assert len(tr.all_tracks()) == 2
    tr2 = Tracker(CAM, "dr", min_hits=1, radius="max")  # radius 60 px: same track
    tr2.update([Detection((100, 100, 160, 120), "crop")], STILL)
    tr2.update([Detection((125, 100, 185, 120), "weed", 0.2)], STILL)
    assert len(tr2.all_tracks()) == 1 and tr2.all_tracks()[0].label == "crop"
    with pytest.raises(InvalidInputError):
        Tracker(CAM, "kalman")


def test_box_iou():
    import numpy as np

    a = np.array([[0, 0, 10, 10]], float)
    b = np.array([[5, 0, 15, 10], [20, 20, 30, 30]], float)
    np.testing.assert_allclose(box_iou(a, b), [[1 / 3, 0.0]])


@pytest.mark.parametrize("crop, seed, methods", [
    ("sugar_beet", 1, ("dr", "iou")), ("sugar_beet", 2, ("dr", "iou")), ("corn", 1, ("dr",)), ("corn", 2, ("dr",)),
])
def test_calm_row_counted_exactly_or_within_one(crop, seed, methods):
    """No wind, no wobble, perfect odometry, constant light, perfect detections: the count per class is
    exact or off by one. (IoU on corn is excluded: overlapping corn boxes entering the image can swap
    tracks and over-count by 2–3 even in calm conditions.)"""
    row = generate_row(RowConfig.calm(length_m=3.0, seed=seed, crop=crop))
    run = process_row(row, None, trackers=methods, localizations=("odometry",))
    for m in methods:
        for cls in ("crop", "weed"):
            assert abs(run.counts[(m, "odometry")][cls] - run.truth[cls]) <= 1, (m, cls, run.counts, run.truth)


def test_dr_at_least_as_good_as_iou_under_wind_jitter():
    """Strong wind swings corn leaves (boxes change shape frame to frame): IoU loses tracks and
    over-counts, DR keeps them. Summed over two rows, with the simulated detector and odometry poses."""
    err = {"dr": 0, "iou": 0}
    for seed in (1, 2):
        row = generate_row(RowConfig(length_m=3.0, seed=seed, wind=1.0))
        run = process_row(row, "oracle", localizations=("odometry",))
        for m in err:
            c = run.counts[(m, "odometry")]
            err[m] += abs(c["crop"] - run.truth["crop"]) + abs(c["weed"] - run.truth["weed"])
    assert err["dr"] <= err["iou"], err


def _tracks(*specs):
    """Tracks as leaf_tracks takes them: per track (x, y, first frame, hits, size m, score)."""
    xy = np.array([[s[0], s[1]] for s in specs])
    frames = [np.arange(s[2], s[2] + s[3]) for s in specs]
    return xy, frames, np.array([s[4] for s in specs]), np.array([s[5] for s in specs])


def test_a_blade_tip_track_beside_its_plant_is_that_plants_leaf():
    """Measured shape (sugar-beet lanes, seeds 0–2): a grass tuft's track persists ~24 frames at score ~0.9; its
    blade tip, 8 cm off, peaks in 3–7 of those frames at ~0.5. The tip is the tuft's leaf; the tuft is nobody's."""
    xy, frames, size, score = _tracks((1.0, 0.0, 0, 24, 0.07, 0.9), (1.08, 0.0, 10, 4, 0.05, 0.5))
    owner = leaf_tracks(xy, frames, size, score, ["weed", "weed"])
    assert list(owner) == [-1, 0]


@pytest.mark.parametrize("change", ["persistent", "as_strong", "far", "not_together", "crop"])
def test_a_track_that_is_no_leaf_stays(change):
    """Each condition of the rule on its own keeps the short track: two weeds 3 cm apart both in view for as long
    (persistent), a short track scoring like its neighbour, one beyond the reach of the plant's size, one seen
    while the big one was not, and crops (whose leaves reach their neighbours' stems)."""
    tip = {"persistent": (1.03, 0.0, 0, 22, 0.05, 0.5), "as_strong": (1.08, 0.0, 10, 4, 0.05, 0.85),
           "far": (1.16, 0.0, 10, 4, 0.1, 0.5), "not_together": (1.08, 0.0, 30, 4, 0.05, 0.5),
           "crop": (1.08, 0.0, 10, 4, 0.05, 0.5)}[change]
    xy, frames, size, score = _tracks((1.0, 0.0, 0, 24, 0.07, 0.9), tip)
    labels = ["crop", "crop"] if change == "crop" else ["weed", "weed"]
    assert list(leaf_tracks(xy, frames, size, score, labels)) == [-1, -1]


def test_two_weeds_3_cm_apart_stay_two_even_when_one_is_a_tip_shape():
    """Two persistent weeds 3 cm apart, each with a tip: four tracks, two leaves, each owned by its own plant."""
    xy, frames, size, score = _tracks((1.0, 0.0, 0, 24, 0.04, 0.9), (1.03, 0.0, 0, 23, 0.04, 0.88),
                                      (0.95, 0.0, 5, 3, 0.03, 0.4), (1.09, 0.0, 5, 3, 0.03, 0.4))
    owner = leaf_tracks(xy, frames, size, score, ["weed"] * 4)
    assert list(owner[:2]) == [-1, -1] and list(owner[2:]) == [0, 1]


def test_leaf_rule_bad_values_name_the_field():
    with pytest.raises(InvalidInputError, match="leaf_rule.reach"):
        LeafTrackRule(reach=-1.0).validate()
    with pytest.raises(InvalidInputError, match="leaf_rule.overlap"):
        LeafTrackRule(overlap=1.5).validate()


@pytest.mark.parametrize("method", ["dr", "iou"])
def test_counts_take_a_blade_tip_track_out(method):
    """A weed seen in 20 frames at score 0.9 and its blade tip, 30 px (~6.6 cm) off, in 4 of them at 0.5: two
    confirmed tracks, one plant counted with the leaf rule (and two without it)."""
    tr = Tracker(CAM, method, min_hits=3)
    for k in range(20):
        dets = [Detection((270, 130, 300, 160), "weed", 0.9)]
        if 8 <= k < 12:
            dets.append(Detection((305, 130, 325, 150), "weed", 0.5))
        tr.update(dets, STILL)
    assert tr.counts() == {"crop": 0, "weed": 2}
    assert tr.counts(LeafTrackRule()) == {"crop": 0, "weed": 1}


def test_process_row_refuses_a_bad_stride():
    row = generate_row(RowConfig(length_m=0.5, seed=1))
    with pytest.raises(InvalidInputError, match="stride"):
        process_row(row, None, stride=0)
