"""Counting and detection metrics: NAE, R², detection precision/recall."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from bonnbot_opt.perception.tracking import box_iou
from bonnbot_opt.perception.types import Detection


def nae(estimate: float, truth: float) -> float:
    """Normalised absolute error ``|N̂ − N| / N`` (a fraction; NaN when ``N`` is 0)."""
    return abs(float(estimate) - float(truth)) / float(truth) if truth else float("nan")


def r2(estimates: Sequence[float] | np.ndarray, truths: Sequence[float] | np.ndarray) -> float:
    """Coefficient of determination of ``estimates`` against ``truths`` (1 − SS_res / SS_tot)."""
    e, t = np.asarray(estimates, float), np.asarray(truths, float)
    ss_tot = float(np.sum((t - t.mean()) ** 2))
    return 1.0 - float(np.sum((e - t) ** 2)) / ss_tot if ss_tot > 0 else float("nan")


@dataclass
class DetectionScore:
    """True/false positives and false negatives; ``precision``/``recall`` fractions."""

    tp: int = 0
    fp: int = 0
    fn: int = 0

    def __iadd__(self, other: DetectionScore) -> DetectionScore:
        self.tp += other.tp
        self.fp += other.fp
        self.fn += other.fn
        return self

    @property
    def precision(self) -> float:
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else float("nan")

    @property
    def recall(self) -> float:
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else float("nan")


def match_detections(dets: Sequence[Detection], gt_boxes: np.ndarray, gt_labels: Sequence[str], *,
                     iou_min: float = 0.5, class_aware: bool = False, label: str | None = None) -> DetectionScore:
    """Score detections against ground-truth boxes (one-to-one by IoU ≥ ``iou_min``, Hungarian).

    ``label`` restricts the score to one class (detections and ground truth of that class only)."""
    d = [x for x in dets if label is None or x.label == label]
    keep = [i for i, lab in enumerate(gt_labels) if label is None or lab == label]
    g = np.asarray(gt_boxes, float).reshape(-1, 4)[keep]
    gl = [gt_labels[i] for i in keep]
    if not d or not len(g):
        return DetectionScore(0, len(d), len(g))
    iou = box_iou(np.array([x.box for x in d], float), g)
    if class_aware:
        same = np.array([[x.label == lab for lab in gl] for x in d])
        iou = np.where(same, iou, 0.0)
    r, c = linear_sum_assignment(-iou)
    tp = int(np.sum(iou[r, c] >= iou_min))
    return DetectionScore(tp, len(d) - tp, len(g) - tp)
