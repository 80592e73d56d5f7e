"""Detector quality where a sprayer needs it: precision, recall and stem error per class on held-out rows.

A detection is where its box centre is (where the perception chain aims); it is a true positive of its class when
linear assignment pairs it with a visible plant of that class (≥ 30 px, stem inside the image) whose stem lies
within ``gate_m`` (4 cm) on the ground; the stem error is that distance (m → cm). Every detector sees the same
rendered frames (:func:`stem_quality`). The held-out rows use seeds the ``stems`` training never saw
(:data:`HELD_OUT_SEEDS`; training uses ``seed_base`` 1000 + i).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from bonnbot_opt.perception.detectors import SimulatedDetector
from bonnbot_opt.perception.stems import CLASSES, StemScore, score_stems
from bonnbot_opt.perception.synth import RowConfig, SyntheticRow, generate_row

#: seeds of the held-out evaluation rows (sugar beet, corn alternating)
HELD_OUT_SEEDS = (7001, 7002)


def held_out_rows(length_m: float = 3.0, seeds: Sequence[int] = HELD_OUT_SEEDS) -> list[SyntheticRow]:
    """Held-out rows: crops alternating sugar beet / corn, weed density 10 per m²."""
    return [generate_row(RowConfig(length_m=length_m, crop="sugar_beet" if i % 2 == 0 else "corn",
                                   weed_density=10.0, seed=int(s))) for i, s in enumerate(seeds)]


def stem_quality(rows: Sequence[SyntheticRow], detectors: Sequence[str] = ("stems", "exg", "oracle"), *,
                 stride: int = 3, gate_m: float = 0.04, weights: str | None = None) -> list[dict[str, Any]]:
    """One record per detector and class: ``precision``, ``recall``, ``stem_error_cm`` (mean, true positives),
    counts; every ``stride``-th frame of each row."""
    from bonnbot_opt.perception.pipeline import default_detector
    from bonnbot_opt.perception.stems import StemNetDetector

    scores = {(d, c): StemScore(err_m=[]) for d in detectors for c in CLASSES}
    frames = 0
    for row in rows:
        dets: dict[str, Any] = {}
        for d in detectors:
            dets[d] = (StemNetDetector.load(weights, camera=row.camera) if d == "stems"
                       else default_detector(row, d))
            if hasattr(dets[d], "reset"):
                dets[d].reset()
        for k in range(0, len(row), stride):
            f = row.render(k)
            objs = row.objects(f)
            frames += 1
            for d, det in dets.items():
                found = det.detect_objects(objs) if isinstance(det, SimulatedDetector) else det.detect(f.rgb)
                for c in CLASSES:
                    score_stems(found, objs, row.camera.gsd, c, gate_m=gate_m, width=row.camera.width,
                                height=row.camera.height, into=scores[(d, c)])
    out = []
    for (d, c), s in scores.items():
        out.append({"detector": d, "class": c, "precision": round(s.precision, 4), "recall": round(s.recall, 4),
                    "stem_error_cm": round(s.stem_error_cm, 3), "tp": s.tp, "fp": s.fp, "fn": s.fn,
                    "frames": frames})
    return out
