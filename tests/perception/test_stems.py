"""The ``stems`` detector: decoding, the committed weights' quality on a held-out row (asserted floor, next to exg
and the oracle), and that its training command still trains a working model on a reduced budget."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from bonnbot_opt.perception.stem_quality import held_out_rows, stem_quality
from bonnbot_opt.perception.stems import TRAINING, WEIGHTS, StemNetDetector, decode, stem_targets, train_stems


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


def test_targets_put_each_visible_stem_on_its_class_heatmap():
    from bonnbot_opt.perception.synth import FrameObject

    objs = [FrameObject(0, 2, (10, 10, 30, 30), 300, (20.0, 20.0)),   # sugar beet: crop
            FrameObject(1, 3, (50, 40, 60, 52), 80, (51.0, 41.0)),    # grass: weed, stem off the box centre
            FrameObject(2, 4, (0, 0, 3, 3), 9, (1.0, 1.0))]           # too small: not a target
    heat, reg, mask = stem_targets(objs, 128, 64)
    assert mask.sum() == 2 and heat[0].max() == 1.0 and heat[1].max() == 1.0
    iy, ix = np.unravel_index(np.argmax(heat[1]), heat[1].shape)
    assert (ix * 4 + 1.5, iy * 4 + 1.5) == pytest.approx((51.0, 41.0), abs=2.0)
    assert np.exp(reg[2, iy, ix]) == pytest.approx(2 * (60 - 51.0))  # box centred on the stem holds the plant


@pytest.fixture(scope="module")
def held_out():
    return held_out_rows(2.0, seeds=(7003,))  # sugar beet, a seed neither training nor tuning used


def test_committed_weights_meet_the_quality_floor_on_a_held_out_row(held_out):
    """Committed weights (≤ 5 MB): per class precision and recall ≥ 0.6 with stems within 1.5 cm (measured on seeds
    7001/7002: see the README), and stem errors below exg's and the oracle's (box centres) on the same frames."""
    assert WEIGHTS.stat().st_size <= 5 * 2 ** 20
    q = {(r["detector"], r["class"]): r for r in stem_quality(held_out, ("stems", "exg", "oracle"), stride=4)}
    for c in ("crop", "weed"):
        r = q[("stems", c)]
        assert r["precision"] >= 0.6 and r["recall"] >= 0.6 and r["stem_error_cm"] < 1.5, r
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
