"""The ``stems`` detector: decoding, the committed weights' quality on a held-out row (asserted floor, next to exg
and the oracle), and that its training command still trains a working model on a reduced budget."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from bonnbot_opt.perception.stem_quality import held_out_rows, stem_quality
from bonnbot_opt.perception.stems import (
    CROP_RADIUS,
    LEAF_REACH,
    TRAINING,
    WEIGHTS,
    StemNetDetector,
    decode,
    leaf_peaks,
    stem_targets,
    train_stems,
)


def test_decode_finds_each_peak_with_its_class_offset_and_size():
    """Two peaks (a crop and a weed) 3 cells apart come back as two detections centred on their sub-cell stems with
    the predicted sizes; a peak below the threshold and a non-maximum neighbour do not."""
    out = np.zeros((6, 20, 30), np.float32)
    out[0, 5, 5] = 0.9   # crop
    out[0, 5, 6] = 0.8   # its neighbour: not a local maximum
    out[1, 5, 8] = 0.7   # weed, 3 cells away
    out[1, 15, 20] = 0.2  # below the threshold
    out[2, 5, 8], out[3, 5, 8] = 0.25, -0.25
    out[4:, 5, 5] = np.log(20.0)
    out[4:, 5, 8] = np.log(8.0)
    dets = sorted(decode(out, 0.3, 120, 80), key=lambda d: d.centre[0])
    assert [d.label for d in dets] == ["crop", "weed"]
    assert dets[0].centre == pytest.approx((5.5 * 4 - 0.5, 5.5 * 4 - 0.5))
    assert dets[1].centre == pytest.approx(((8.5 + 0.25) * 4 - 0.5, (5.5 - 0.25) * 4 - 0.5))
    assert dets[0].size == pytest.approx((20.0, 20.0)) and dets[1].size == pytest.approx((8.0, 8.0))


def _peaks(*peaks: tuple[int, int, int, float, float]) -> np.ndarray:
    """A net output (heatmaps after the sigmoid) with peaks ``(class, row, col, score, visible size px)``."""
    out = np.zeros((6, 40, 60), np.float32)
    for c, y, x, score, size in peaks:
        out[c, y, x] = score
        out[4:, y, x] = np.log(size)
    return out


def test_a_leaf_peak_inside_the_plant_box_is_dropped():
    """A grass tuft (stem peak 0.8, visible size 40 px = 8.8 cm) whose blade tip also peaks (0.45, 7 cells = 28 px
    = 6 cm from the stem, within the plant's reach): with the leaf rule one detection, at the stem; without it
    two. The same peak beyond the plant's reach (11 cells = 44 px) is another plant. Crop peaks are never
    suppressed (corn plants' leaves reach their neighbours' stems)."""
    out = _peaks((1, 20, 20, 0.8, 40.0), (1, 20, 27, 0.45, 20.0), (0, 5, 20, 0.9, 40.0), (0, 5, 27, 0.5, 20.0))
    assert len(decode(out, 0.3, 240, 160, 5)) == 4
    dets = decode(out, 0.3, 240, 160, 5, leaf_reach=LEAF_REACH)
    weeds = [d for d in dets if d.label == "weed"]
    assert len(weeds) == 1 and weeds[0].centre == pytest.approx((20.5 * 4 - 0.5, 20.5 * 4 - 0.5))
    assert sum(d.label == "crop" for d in dets) == 2
    far = _peaks((1, 20, 20, 0.8, 40.0), (1, 20, 31, 0.45, 20.0))
    assert len(decode(far, 0.3, 240, 160, 5, leaf_reach=LEAF_REACH)) == 2


def test_two_small_weeds_3_cm_apart_both_stay():
    """Stems are generated ≥ 3 cm apart: two small weeds (visible size 12 px = 2.6 cm) 3.43 cells (3 cm) apart are
    two detections under the leaf rule, whichever is stronger; a stronger small weed does not swallow a big
    weed beside it; nor a big weed a small one within its reach that scores alike."""
    gsd = 0.0021875
    cells = 0.03 / (4 * gsd)
    assert 3 < cells < 4
    for a, b in ((0.8, 0.5), (0.5, 0.8)):
        out = _peaks((1, 20, 20, a, 12.0), (1, 20, 23, b, 12.0))
        out[2, 20, 23] = cells - 3  # the second stem's sub-cell offset: 3 cm from the first
        assert len(decode(out, 0.3, 240, 160, 5, leaf_reach=LEAF_REACH)) == 2
    out = _peaks((1, 20, 20, 0.9, 12.0), (1, 20, 24, 0.6, 80.0))
    assert len(decode(out, 0.3, 240, 160, 5, leaf_reach=LEAF_REACH)) == 2
    # a weed inside a big one's reach that scores alike is a plant, not a blade tip (its stem looks like a stem)
    out = _peaks((1, 20, 20, 0.9, 40.0), (1, 20, 24, 0.8, 12.0))
    assert len(decode(out, 0.3, 240, 160, 5, leaf_reach=LEAF_REACH)) == 2


def test_leaf_rule_is_greedy_in_score_order():
    """A suppressed leaf suppresses nothing: three peaks 20 px apart in a line, each 30 px in size (reaching only its
    neighbours' stems): the first and the third stay."""
    stems = np.array([[0.0, 0.0], [20.0, 0.0], [40.0, 0.0]])
    sizes = np.full((3, 2), 30.0)
    leaf = leaf_peaks(stems, sizes, np.array([1, 1, 1]), np.array([0.9, 0.6, 0.3]), reach=1.0)
    assert leaf.tolist() == [False, True, False]


def test_targets_put_each_visible_stem_on_its_class_heatmap():
    from bonnbot_opt.perception.synth import FrameObject

    objs = [FrameObject(0, 2, (10, 10, 30, 30), 300, (20.0, 20.0)),   # sugar beet: crop
            FrameObject(1, 3, (50, 40, 60, 52), 80, (51.0, 41.0)),    # grass: weed, stem off the box centre
            FrameObject(2, 4, (0, 0, 3, 3), 9, (1.0, 1.0))]           # too small: not a target
    heat, reg, mask = stem_targets(objs, 128, 64)
    assert mask.sum() == 2 and reg.shape == (4, 16, 32) and heat[0].max() == 1.0 and heat[1].max() == 1.0
    iy, ix = np.unravel_index(np.argmax(heat[1]), heat[1].shape)
    assert (ix * 4 + 1.5, iy * 4 + 1.5) == pytest.approx((51.0, 41.0), abs=2.0)
    assert np.exp(reg[2:, iy, ix]) == pytest.approx((10.0, 12.0))  # the visible extent's size (truth detector's)


@pytest.fixture(scope="module")
def held_out():
    return held_out_rows(2.0, seeds=(7003,))  # sugar beet, a seed neither training nor tuning used


def test_committed_weights_meet_the_quality_floor_on_a_held_out_row(held_out):
    """Committed weights (≤ 5 MB) with the default decoding (leaf rule on): per class precision ≥ 0.85 and recall
    ≥ 0.8 with stems within 0.33 cm, and stem errors below exg's and the oracle's (box centres) on the same frames.
    Measured on this row: weeds 0.90 / 1.00 / 0.28 cm, crops 0.97 / 1.00 / 0.24 cm. The 1200-step weights fail
    it: with their decoding (no leaf rule) their blade-tip peaks put weed precision at 0.72; with the leaf rule
    their crop stems lie 0.38 cm off (seeds 7001/7002: see the README)."""
    assert WEIGHTS.stat().st_size <= 5 * 2 ** 20
    q = {(r["detector"], r["class"]): r for r in stem_quality(held_out, ("stems", "exg", "oracle"), stride=4)}
    for c in ("crop", "weed"):
        r = q[("stems", c)]
        assert r["precision"] >= 0.85 and r["recall"] >= 0.8 and r["stem_error_cm"] < 0.33, r
        assert r["stem_error_cm"] < min(q[("exg", c)]["stem_error_cm"], q[("oracle", c)]["stem_error_cm"]), q


def test_training_command_still_trains_a_working_model(tmp_path, held_out):
    """The committed recipe on a reduced budget (1 row, 200 steps) still learns: its loss falls by 40 % and it finds
    weeds' stems on the held-out row (recall ≥ 0.3 within 4 cm; measured 0.0 before training)."""
    recipe = replace(TRAINING, rows=1, length_m=2.0, frame_stride=6, iterations=200, batch=8, crop=64)
    meta = train_stems(tmp_path / "s.pt", recipe)
    assert meta["recipe"]["seed"] == TRAINING.seed and meta["frames"] >= 8
    first = meta["loss_history"][:10]
    assert np.mean(meta["loss_history"][-10:]) < 0.6 * np.mean(first)
    q = {(r["detector"], r["class"]): r for r in stem_quality(held_out, ("stems",), stride=6,
                                                             weights=str(tmp_path / "s.pt"))}
    assert q[("stems", "weed")]["recall"] >= 0.3, q
    det = StemNetDetector.load(tmp_path / "s.pt")
    assert det.meta["recipe"]["iterations"] == 200


def test_two_crop_peaks_of_one_plant_are_one_crop():
    """A corn plant's leaf junction peaking 5 cells (20 px, 4.4 cm) from its stem is the same plant: one crop within
    a 6 cm crop radius, at the stronger peak; its neighbour in the row (18 cells, 15.8 cm) stays; weeds that close
    stay two; without the radius all five peaks are detections."""
    out = _peaks((0, 20, 20, 0.9, 60.0), (0, 20, 25, 0.6, 60.0), (0, 20, 38, 0.8, 60.0),
                 (1, 5, 20, 0.8, 12.0), (1, 5, 25, 0.8, 12.0))
    dets = decode(out, 0.3, 240, 160, 5, crop_radius_px=CROP_RADIUS / 0.0021875)
    crops = sorted(d.centre[0] for d in dets if d.label == "crop")
    assert crops == pytest.approx([20.5 * 4 - 0.5, 38.5 * 4 - 0.5])
    assert sum(d.label == "weed" for d in dets) == 2
    assert len(decode(out, 0.3, 240, 160, 5)) == 5
