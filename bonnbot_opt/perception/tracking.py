"""Multi-plant trackers for counting: dynamic radius (DR) and IoU, as in the group's tracker (DESIGN §4).

Each track keeps its last matched box as four ground points in the world frame (back-projected with the
pose estimate of that frame and the camera model). In a new frame the tracks are re-projected with the
new pose estimate — so the pose *change* between frames (odometry alone, or the EKF) moves them — and
matched to the detections by linear assignment (:func:`scipy.optimize.linear_sum_assignment`):

- ``dr``: cost = distance between box centres / radius, radius = min (or max) of the track's box width
  and height; a pair is allowed when the cost is at most ``dr_gate`` (1: the centre lies within the radius);
- ``iou``: cost = 1 − IoU of the re-projected track box and the detection box; allowed when IoU ≥ ``iou_min``.

A track is born tentative, counts once it has been matched in ``min_hits`` frames, and ends after
``max_age`` frames unseen (or at once when its re-projection leaves the image). Its class is the
score-weighted majority of its detections' labels; its world position is the mean of the world box
centres of the detections that did not touch the image border.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.perception.camera import PinholeCamera
from bonnbot_opt.perception.types import Detection

_BIG = 1e6


@dataclass
class Track:
    """A tracked plant. ``corners_w`` (4, 2): world corners (m) of its last box; ``hits``/``misses``
    in frames; ``votes`` label → summed score; ``first``/``last`` frame numbers."""

    id: int
    corners_w: np.ndarray
    first: int
    last: int
    hits: int = 1
    misses: int = 0
    confirmed: bool = False
    ended: bool = False
    votes: dict[str, float] = field(default_factory=dict)
    _centres: list[tuple[float, float]] = field(default_factory=list)
    _interior: list[bool] = field(default_factory=list)
    _obs: list[tuple[int, float, float]] = field(default_factory=list)  # (frame, u, v) of each detection
    _sizes: list[tuple[float, float]] = field(default_factory=list)  # (w, h) px of each detection's box
    _scores: list[float] = field(default_factory=list)  # each detection's score

    @property
    def label(self) -> str:
        return max(self.votes.items(), key=lambda kv: kv[1])[0] if self.votes else "weed"

    @property
    def observations(self) -> list[tuple[int, float, float]]:
        """``(frame, u, v)`` of every detection matched to this track (box centres, pixels)."""
        return list(self._obs)

    @property
    def sizes(self) -> list[tuple[float, float]]:
        """For each of :attr:`observations`: the box's width and height (pixels), the plant's size as seen."""
        return list(self._sizes)

    @property
    def scores(self) -> list[float]:
        """For each of :attr:`observations`: the detection's score."""
        return list(self._scores)

    @property
    def interior(self) -> list[bool]:
        """For each of :attr:`observations`: was the box wholly inside the image (not cut by its edge)?"""
        return list(self._interior)

    @property
    def world_xy(self) -> tuple[float, float]:
        """Estimated plant position (m, world): mean centre of its interior detections."""
        c = np.asarray(self._centres)
        inner = np.asarray(self._interior, bool)
        if inner.any():
            c = c[inner]
        m = c.mean(axis=0)
        return float(m[0]), float(m[1])

    def world_xy_with(self, camera: PinholeCamera, poses: np.ndarray) -> tuple[float, float]:
        """Plant position (m) with other poses ``poses[frame] = (x, y, yaw)`` (e.g. the EKF's absolute
        poses when the tracker ran on relative motion): mean of the interior detections' centres."""
        obs = np.asarray(self._obs, float)
        inner = np.asarray(self._interior, bool)
        if inner.any():
            obs = obs[inner]
        pts = [camera.image_to_world(np.array([[u, v]]), tuple(poses[int(f)]))[0] for f, u, v in obs]
        m = np.mean(pts, axis=0)
        return float(m[0]), float(m[1])


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise IoU of boxes ``a`` (n, 4) and ``b`` (m, 4) in ``(x0, y0, x1, y1)``."""
    ix0 = np.maximum(a[:, None, 0], b[None, :, 0])
    iy0 = np.maximum(a[:, None, 1], b[None, :, 1])
    ix1 = np.minimum(a[:, None, 2], b[None, :, 2])
    iy1 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(ix1 - ix0, 0, None) * np.clip(iy1 - iy0, 0, None)
    aa = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    bb = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / np.maximum(aa[:, None] + bb[None, :] - inter, 1e-9)


class Tracker:
    """DR or IoU tracker over a sequence of frames (see module doc). Poses are ``(x, y, yaw)`` (m, rad)."""

    def __init__(self, camera: PinholeCamera, method: str = "dr", *, min_hits: int = 3, max_age: int = 10,
                 radius: str = "min", dr_gate: float = 1.0, iou_min: float = 0.3) -> None:
        if method not in ("dr", "iou"):
            raise InvalidInputError("tracker", f"expected 'dr' or 'iou', got {method!r}")
        if radius not in ("min", "max"):
            raise InvalidInputError("radius", f"expected 'min' or 'max', got {radius!r}")
        if min_hits < 1 or max_age < 0:
            raise InvalidInputError("min_hits/max_age", "min_hits >= 1 and max_age >= 0")
        self.camera = camera
        self.method = method
        self.min_hits = min_hits
        self.max_age = max_age
        self.radius = radius
        self.dr_gate = dr_gate
        self.iou_min = iou_min
        self.reset()

    def reset(self) -> None:
        self.active: list[Track] = []
        self.finished: list[Track] = []
        self._next_id = 0
        self._frame = -1

    # -- geometry
    def _box_to_world(self, box: Sequence[float], pose: tuple[float, float, float]) -> np.ndarray:
        x0, y0, x1, y1 = box
        return self.camera.image_to_world(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float), pose)

    def predicted_boxes(self, pose: tuple[float, float, float]) -> np.ndarray:
        """Active tracks' boxes re-projected into the frame at ``pose``: ``(n, 4)`` pixels, unclipped."""
        if not self.active:
            return np.zeros((0, 4))
        pts = np.concatenate([t.corners_w for t in self.active])
        uv = self.camera.world_to_image(pts, pose).reshape(-1, 4, 2)
        return np.column_stack([uv[..., 0].min(1), uv[..., 1].min(1), uv[..., 0].max(1), uv[..., 1].max(1)])

    # -- one frame
    def update(self, detections: Sequence[Detection], pose: tuple[float, float, float],
               frame: int | None = None) -> list[Track]:
        """Advance one frame with ``detections`` and the pose estimate; returns the tracks matched now.
        ``frame`` is the caller's frame number (default: a running count), kept with each detection."""
        self._frame += 1
        f = self._frame if frame is None else int(frame)
        W, H = self.camera.width, self.camera.height
        pred = self.predicted_boxes(pose)
        clipped = pred.copy()
        if len(pred):
            clipped[:, [0, 2]] = np.clip(pred[:, [0, 2]], 0, W)
            clipped[:, [1, 3]] = np.clip(pred[:, [1, 3]], 0, H)
            gone = (clipped[:, 2] - clipped[:, 0] < 1) | (clipped[:, 3] - clipped[:, 1] < 1)
            if gone.any():  # re-projected out of the image: ends now
                keep = []
                for t, g in zip(self.active, gone, strict=True):
                    if g:
                        t.ended = True
                        self.finished.append(t)
                    else:
                        keep.append(t)
                self.active = keep
                pred, clipped = pred[~gone], clipped[~gone]
        dets = list(detections)
        db = np.array([d.box for d in dets], float).reshape(-1, 4)
        matches: list[tuple[int, int]] = []
        if len(self.active) and len(dets):
            if self.method == "dr":
                pc = 0.5 * (clipped[:, :2] + clipped[:, 2:])
                dc = 0.5 * (db[:, :2] + db[:, 2:])
                w = pred[:, 2] - pred[:, 0]
                h = pred[:, 3] - pred[:, 1]
                r = np.minimum(w, h) if self.radius == "min" else np.maximum(w, h)
                dist = np.hypot(pc[:, None, 0] - dc[None, :, 0], pc[:, None, 1] - dc[None, :, 1])
                cost = dist / np.maximum(r, 1.0)[:, None]
                ok = cost <= self.dr_gate
            else:
                iou = box_iou(clipped, db)
                cost = 1.0 - iou
                ok = iou >= self.iou_min
            cost = np.where(ok, cost, _BIG)
            rows, cols = linear_sum_assignment(cost)
            matches = [(int(i), int(j)) for i, j in zip(rows, cols, strict=True) if ok[i, j]]
        matched_t = {i for i, _ in matches}
        matched_d = {j for _, j in matches}
        now: list[Track] = []
        for i, j in matches:
            t = self.active[i]
            self._observe(t, dets[j], pose, f)
            t.hits += 1
            t.misses = 0
            if t.hits >= self.min_hits:
                t.confirmed = True
            now.append(t)
        keep = []
        for i, t in enumerate(self.active):
            if i in matched_t:
                keep.append(t)
                continue
            t.misses += 1
            if t.misses > self.max_age:
                t.ended = True
                self.finished.append(t)
            else:
                keep.append(t)
        self.active = keep
        for j, d in enumerate(dets):
            if j in matched_d:
                continue
            t = Track(id=self._next_id, corners_w=np.zeros((4, 2)), first=f, last=f)
            self._next_id += 1
            self._observe(t, d, pose, f)
            t.confirmed = self.min_hits <= 1
            self.active.append(t)
            now.append(t)
        return now

    def _observe(self, t: Track, d: Detection, pose: tuple[float, float, float], f: int) -> None:
        t.corners_w = self._box_to_world(d.box, pose)
        t.last = f
        t.votes[d.label] = t.votes.get(d.label, 0.0) + d.score
        t._centres.append(tuple(t.corners_w.mean(axis=0)))
        x0, y0, x1, y1 = d.box
        t._obs.append((f, 0.5 * (x0 + x1), 0.5 * (y0 + y1)))
        t._sizes.append((x1 - x0, y1 - y0))
        t._scores.append(float(d.score))
        t._interior.append(x0 > 0 and y0 > 0 and x1 < self.camera.width and y1 < self.camera.height)

    # -- results
    def all_tracks(self) -> list[Track]:
        return self.finished + self.active

    def confirmed_tracks(self) -> list[Track]:
        return [t for t in self.all_tracks() if t.confirmed]

    def counts(self, leaf_rule: LeafTrackRule | None = None) -> dict[str, int]:
        """Number of confirmed tracks per class (``crop``, ``weed``); with ``leaf_rule``, less the weed tracks that
        are a stronger track's leaf (:func:`leaf_tracks`: a blade tip counted as a second plant)."""
        tracks = self.confirmed_tracks()
        if leaf_rule is not None and len(tracks) > 1:
            frames = [np.array([o[0] for o in t._obs]) for t in tracks]
            sizes = np.array([visible_size_m(t._sizes, self.camera.gsd) for t in tracks])
            scores = np.array([float(np.mean(t._scores)) for t in tracks])
            owner = leaf_tracks(np.array([t.world_xy for t in tracks]), frames, sizes, scores,
                                [t.label for t in tracks], leaf_rule)
            tracks = [t for t, o in zip(tracks, owner, strict=True) if o < 0]
        out = {"crop": 0, "weed": 0}
        for t in tracks:
            out[t.label] = out.get(t.label, 0) + 1
        return out


@dataclass(frozen=True)
class LeafTrackRule:
    """When a weed track is a stronger weed track's leaf (:func:`leaf_tracks`; DESIGN §12).

    ``hits_ratio``: the weaker track was matched in at most this fraction of the stronger one's frames;
    ``score_ratio``: its mean detection score is below this fraction of the stronger one's; ``overlap``: the
    stronger track was observed in at least this fraction of the weaker one's frames (they were seen together);
    ``reach``: the weaker track's position lies within this multiple of the stronger plant's visible size (the
    larger side of its median box, on the ground) of the stronger track's position."""

    hits_ratio: float = 0.35
    score_ratio: float = 0.8
    overlap: float = 0.8
    reach: float = 2.0

    def validate(self) -> LeafTrackRule:
        for key in ("hits_ratio", "score_ratio", "overlap", "reach"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) or v < 0:
                raise InvalidInputError(f"leaf_rule.{key}", f"must be a finite number >= 0, got {v!r}")
        if self.overlap > 1:
            raise InvalidInputError("leaf_rule.overlap", f"must be at most 1 (a fraction), got {self.overlap!r}")
        return self


def visible_size_m(sizes_px: Sequence[Sequence[float]] | np.ndarray, gsd: float) -> float:
    """A track's plant size for :func:`leaf_tracks` (m): the larger side of its median box, ``sizes_px`` ``(k, 2)``
    = (w, h) pixels of each observation, at ``gsd`` m per pixel (0 without observations)."""
    a = np.asarray(sizes_px, dtype=float).reshape(-1, 2)
    return gsd * float(np.median(a.max(axis=1))) if len(a) else 0.0


def leaf_tracks(xy: np.ndarray, frames: Sequence[np.ndarray], sizes_m: np.ndarray, scores: np.ndarray,
                labels: Sequence[str], rule: LeafTrackRule | None = None, classes: Sequence[str] = ("weed",)
                ) -> np.ndarray:
    """Which tracks are a stronger track's leaf: per track, the index of that track (``-1``: none).

    A big weed's blade tip can peak in a few frames although the detector's per-frame leaf rule
    (:func:`~bonnbot_opt.perception.stems.leaf_peaks`) drops it in most: its track is then a short one beside the
    plant's own track, which persists in every frame the plant is in view. Per track: ``xy`` ``(n, 2)`` its
    position (m, world), ``frames[i]`` the frames it was matched in, ``sizes_m`` ``(n,)`` the plant's visible size
    (m), ``scores`` ``(n,)`` its mean detection score. Track ``i`` is a leaf of track ``j`` (same class, in
    ``classes``) when ``j`` was seen in ``rule.overlap`` of ``i``'s frames, ``i`` has at most ``rule.hits_ratio``
    of ``j``'s frames and a mean score below ``rule.score_ratio`` of ``j``'s, and lies within ``rule.reach ×
    sizes_m[j]`` of it; of several such ``j``, the most persistent. Two weeds 3 cm apart that are both in view
    stay two (each persists); a weed seen in a few frames beside a bigger one, scoring lower, is taken for its
    leaf (the measured price, DESIGN §12)."""
    rule = (rule or LeafTrackRule()).validate()
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    n = len(xy)
    owner = np.full(n, -1, dtype=np.int64)
    if n < 2:
        return owner
    sizes = np.asarray(sizes_m, dtype=float).reshape(n)
    sc = np.asarray(scores, dtype=float).reshape(n)
    fsets = [set(np.asarray(f, dtype=np.int64).tolist()) for f in frames]
    hits = np.array([len(f) for f in fsets], dtype=float)
    from scipy.spatial import cKDTree

    tree = cKDTree(xy)
    for i in range(n):
        if labels[i] not in classes:
            continue
        best = -1
        for j in tree.query_ball_point(xy[i], float(rule.reach * sizes.max())):
            if (j != i and labels[j] == labels[i] and hits[i] <= rule.hits_ratio * hits[j]
                    and sc[i] < rule.score_ratio * sc[j]
                    and float(np.hypot(*(xy[i] - xy[j]))) <= rule.reach * sizes[j]
                    and len(fsets[i] & fsets[j]) >= rule.overlap * hits[i]
                    and (best < 0 or hits[j] > hits[best])):
                best = j
        owner[i] = best
    return owner
