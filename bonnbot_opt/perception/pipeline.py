"""Detector + tracker over a row, with poses from odometry alone or the EKF; world-frame weed map.

:func:`process_row` renders (or reads) every frame once, runs the detector once per frame and feeds
every requested (tracker, localisation) pair, so the comparison sees identical detections.

:func:`detect_weeds_world` is the hand-over to the planner and simulator (DESIGN §6.6): given a
generated row (frames + poses) it returns the detected plants as world-frame ``(x, y)`` positions,
placed with the EKF pose (fusing the row's odometry and GNSS).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.localization.ekf import EkfConfig, FusionStream, run_ekf
from bonnbot_opt.localization.sensors import integrate_odometry
from bonnbot_opt.localization.visual_odometry import VisualOdometry, VoConfig, VoLog
from bonnbot_opt.perception.detectors import (
    Detection,
    Detector,
    ExgDetector,
    SimulatedDetector,
    make_detector,
    oracle_detections,
)
from bonnbot_opt.perception.metrics import DetectionScore, match_detections
from bonnbot_opt.perception.synth import GroundTruthCounter, SyntheticRow
from bonnbot_opt.perception.tracking import LeafTrackRule, Track, Tracker

log = logging.getLogger(__name__)

LOCALIZATIONS = ("odometry", "ekf", "ekf-posterior", "vo", "truth")
#: the counts' leaf rule (:func:`~bonnbot_opt.perception.tracking.leaf_tracks`): a blade tip's track is no plant
LEAF_RULE = LeafTrackRule()


def row_visual_odometry(row: SyntheticRow, config: VoConfig | None = None) -> VoLog:
    """Visual odometry over every frame of ``row`` (rendered with depth: tilt and height from the depth plane)."""
    vo = VisualOdometry(row.camera, config)
    out = VoLog.empty(row.frame_times)
    for k in range(len(row)):
        f = row.render(k, depth=True)
        out.set(k, vo.step(f.rgb, f.depth))
    return out


class VoFusion:
    """The ``vo`` localisation, causal, one frame at a time: :meth:`step` registers frame ``k`` (visual odometry,
    :mod:`~bonnbot_opt.localization.visual_odometry`) and fuses it into two EKFs — *local* (wheel odometry + camera,
    no GNSS: continuous and smooth, REP 105's ``odom`` frame; the tracker's and the sprayer's frame) and *world*
    (+ GNSS: the ``map`` frame, absolute but jumping by each fix's correction). Returns both poses ``[x, y, yaw]``."""

    def __init__(self, row: SyntheticRow, ekf_config: EkfConfig | None = None, vo_config: VoConfig | None = None
                 ) -> None:
        cfg = ekf_config or EkfConfig()
        self.vo = VisualOdometry(row.camera, vo_config)
        self.local = FusionStream(row.odometry, None, cfg, backend="fast", clone=True)
        self.world = FusionStream(row.odometry, row.gnss, cfg, backend="fast", clone=True)

    def step(self, k: int, rgb: np.ndarray, depth: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        m = self.vo.step(rgb, depth)
        ok = m is not None and m.ok
        for st in (self.local, self.world):
            st.advance(k)
            if k > 0:
                st.update_motion(m.z if ok and m is not None else None, m.R if ok and m is not None else None)
        return self.local.pose(), self.world.pose()


def row_poses(row: SyntheticRow, localization: str, *, ekf_config: EkfConfig | None = None,
              backend: str = "filterpy") -> tuple[np.ndarray, np.ndarray]:
    """Poses ``(tracking, world)``, each ``(n_frames, 3)`` = ``[x, y, yaw]`` (m, rad, world frame).

    The tracker re-projects with the *tracking* poses (only their change between frames matters);
    plant positions are placed with the *world* poses.

    - ``odometry``: wheel odometry alone (as in ``poseDict.csv``) for both;
    - ``ekf``: tracking with the EKF's motion between frames — the odometry increments scaled by the
      filter's slip estimate ``k`` (causal: the estimate before each increment) — and world positions
      from the EKF's absolute (GNSS-fused) poses;
    - ``vo``: wheel odometry, GNSS and the camera's visual odometry (:class:`VoFusion`): tracking with the local
      EKF (odometry + camera), world positions from the one with GNSS as well (renders the row once more, with
      depth; :func:`process_row` does it in its own pass instead);
    - ``ekf-posterior``: the EKF's absolute posterior poses for both (their GNSS corrections jump by a
      few millimetres per frame, which the tracker then sees as motion);
    - ``truth``: the simulator's true pose (a reference)."""
    if localization == "odometry":
        p = row.odometry.poses()
        return p, p
    if localization in ("ekf", "ekf-posterior"):
        res = run_ekf(row.odometry, row.gnss, ekf_config or EkfConfig(), backend=backend)
        world = res.poses()
        if localization == "ekf-posterior":
            return world, world
        ds = row.odometry.ds.copy()
        ds[1:] *= res.k[:-1]
        x, y, yaw = integrate_odometry(ds, row.odometry.dtheta, (res.x[0], res.y[0], res.yaw[0]))
        return np.column_stack([x, y, yaw]), world
    if localization == "vo":
        vlog = row_visual_odometry(row)
        cfg = ekf_config or EkfConfig()
        local = run_ekf(row.odometry, None, cfg, vo=vlog).poses()
        return local, run_ekf(row.odometry, row.gnss, cfg, vo=vlog).poses()
    if localization == "truth":
        x, y, yaw = row.trajectory.at(row.frame_times)
        p = np.column_stack([x, y, yaw])
        return p, p
    raise InvalidInputError("localization", f"expected one of {', '.join(LOCALIZATIONS)}, got {localization!r}")


def default_detector(row: SyntheticRow, name: str = "exg", **kw: Any) -> Detector:
    """A detector set up for ``row`` (its camera; for ``exg`` the row's crop-line spacing; ``oracle`` is
    the :class:`SimulatedDetector` seeded from the row)."""
    if name == "oracle":
        return SimulatedDetector(width=row.camera.width, height=row.camera.height,  # type: ignore[return-value]
                                 seed=row.config.seed + 7919, **kw)
    if name == "exg":
        spacing = float(np.median(np.diff(row.crop_rows_y))) if len(row.crop_rows_y) > 1 else 0.75
        in_row = row.config.crop_spacing_m or (0.16 if row.config.crop == "corn" else 0.20)
        kw.setdefault("crop_spacing_m", in_row)
        return ExgDetector(row.camera, row_spacing_m=kw.pop("row_spacing_m", spacing), **kw)
    return make_detector(name, row.camera, **kw)


@dataclass
class RowRun:
    """Results of :func:`process_row`: ground-truth counts per class, tracker counts per
    ``(tracker, localization)`` (less the weed tracks the leaf rule calls a stronger track's leaf), the trackers
    themselves and the detector's score (IoU ≥ 0.5)."""

    truth: dict[str, int]
    counts: dict[tuple[str, str], dict[str, int]]
    trackers: dict[tuple[str, str], Tracker]
    detection: DetectionScore = field(default_factory=DetectionScore)
    detection_by_class: dict[str, DetectionScore] = field(default_factory=dict)
    frames: int = 0
    ground_truth: GroundTruthCounter | None = None
    world_poses: dict[str, np.ndarray] = field(default_factory=dict)
    tracking_poses: dict[str, np.ndarray] = field(default_factory=dict)


def process_row(row: SyntheticRow, detector: Detector | str | None = "exg", *,
                trackers: Sequence[str] = ("dr", "iou"), localizations: Sequence[str] = ("odometry", "ekf"),
                tracker_kw: dict[str, Any] | None = None, stride: int = 1,
                on_frame: Callable[[int, Any, list[Detection], dict[tuple[str, str], Tracker]], None] | None = None,
                progress: Callable[[Iterable[Any]], Iterable[Any]] | None = None,
                leaf_rule: LeafTrackRule | None = LEAF_RULE) -> RowRun:
    """Run detector and trackers over ``row`` (see module doc). ``detector=None`` uses the ground truth
    (oracle detections); ``stride`` processes every ``stride``-th frame (the trackers, the visual odometry and the
    ground-truth counter see only those). ``on_frame(k, frame, dets, trackers)`` is called after each frame (used
    to draw the figure). ``leaf_rule`` (``None``: off) takes blade-tip tracks out of the counts."""
    if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
        raise InvalidInputError("stride", f"must be an integer >= 1 (every stride-th frame), got {stride!r}")
    if isinstance(detector, str):
        detector = default_detector(row, detector)
    if isinstance(detector, ExgDetector):
        detector.reset()
    fusion = VoFusion(row) if "vo" in localizations else None
    poses = {loc: row_poses(row, loc) for loc in localizations if loc != "vo"}
    if fusion is not None:
        poses["vo"] = (np.full((len(row), 3), np.nan), np.full((len(row), 3), np.nan))
    tk = dict(tracker_kw or {})
    trs = {(m, loc): Tracker(row.camera, m, **tk) for m in trackers for loc in localizations}
    gt = GroundTruthCounter(row.camera.width, row.camera.height)
    score = DetectionScore()
    by_class = {"crop": DetectionScore(), "weed": DetectionScore()}
    ks: Iterable[int] = range(0, len(row), stride)
    if progress is not None:
        ks = progress(ks)
    n = 0
    for k in ks:
        frame = row.render(k, depth=fusion is not None)
        if fusion is not None:
            loc_pose, world_pose = fusion.step(k, frame.rgb, frame.depth)
            poses["vo"][0][k], poses["vo"][1][k] = loc_pose, world_pose
        objs = row.objects(frame)
        gt.add(objs)
        if detector is None:
            dets = oracle_detections(objs)
        elif isinstance(detector, SimulatedDetector):
            dets = detector.detect_objects(objs)
        else:
            dets = detector.detect(frame.rgb)
        vis = [o for o in objs if o.area >= gt.min_area_px]
        boxes = np.array([o.box for o in vis], float).reshape(-1, 4)
        labels = [o.cls for o in vis]
        score += match_detections(dets, boxes, labels, iou_min=0.5)
        for c in by_class:
            by_class[c] += match_detections(dets, boxes, labels, iou_min=0.5, label=c)
        for (_m, loc), tr in trs.items():
            p = poses[loc][0][k]
            tr.update(dets, (float(p[0]), float(p[1]), float(p[2])), frame=k)
        if on_frame is not None:
            on_frame(k, frame, dets, trs)
        n += 1
    return RowRun(truth=gt.counts(), counts={key: tr.counts(leaf_rule) for key, tr in trs.items()}, trackers=trs,
                  detection=score, detection_by_class=by_class, frames=n, ground_truth=gt,
                  world_poses={loc: p[1] for loc, p in poses.items()},
                  tracking_poses={loc: p[0] for loc, p in poses.items()})


@dataclass(frozen=True)
class WorldPlant:
    """A plant found by detector + tracker: world position ``x, y`` (m), ``label`` (crop/weed), the
    track id and in how many frames it was seen."""

    x: float
    y: float
    label: str
    track_id: int
    hits: int


def detect_weeds_world(row: SyntheticRow, detector: Detector | str | None = "exg", *, tracker: str = "dr",
                       localization: str = "ekf", include_crops: bool = False,
                       tracker_kw: dict[str, Any] | None = None) -> list[WorldPlant]:
    """Weeds of a generated ``row`` as world-frame positions (m), placed with the EKF pose.

    Runs ``detector`` on every frame of ``row`` (``None``: ground-truth detections), tracks with
    ``tracker`` (``dr``/``iou``) re-projected with ``localization`` poses (``ekf`` fuses the row's wheel
    odometry and GNSS; ``odometry`` or ``truth`` for comparison), and returns one :class:`WorldPlant` per
    confirmed track labelled ``weed`` (with ``include_crops`` also crops), sorted by ``x``. The positions
    are in the row's world frame (ENU, the frame of ``row.plants``), so the simulator can score hits
    against the true positions and localisation error shows up as loss."""
    run = process_row(row, detector, trackers=(tracker,), localizations=(localization,), tracker_kw=tracker_kw)
    tr = run.trackers[(tracker, localization)]
    world = run.world_poses[localization]
    out = [WorldPlant(*t.world_xy_with(row.camera, world), label=t.label, track_id=t.id, hits=t.hits)
           for t in tr.confirmed_tracks() if include_crops or t.label == "weed"]
    return sorted(out, key=lambda p: (p.x, p.y))


def track_summary(tracks: Sequence[Track]) -> list[dict[str, Any]]:
    """Plain dicts (id, label, x, y, hits, first, last) for CSV/JSON output."""
    return [{"id": t.id, "label": t.label, "x": round(t.world_xy[0], 4), "y": round(t.world_xy[1], 4),
             "hits": t.hits, "first": t.first, "last": t.last} for t in tracks]


def dataset_poses(ds: Any, localization: str, *, ekf_config: EkfConfig | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Like :func:`row_poses` for a loaded SB20-layout data set (``poseDict.csv`` odometry, and for
    ``ekf`` the set's ``gnss.nmea``), sampled at the image time stamps."""
    ts = ds.timestamps
    od = ds.poses
    idx = np.clip(np.searchsorted(od.t, ts), 0, len(od.t) - 1)
    if localization == "odometry":
        p = od.poses()[idx]
        return p, p
    if localization in ("ekf", "ekf-posterior"):
        if ds.gnss is None:
            raise InvalidInputError("localization", f"ekf needs GNSS (gnss.nmea) in {ds.root}")
        res = run_ekf(od, ds.gnss, ekf_config or EkfConfig())
        world = res.poses()[idx]
        if localization == "ekf-posterior":
            return world, world
        ds_corr = od.ds.copy()
        ds_corr[1:] *= res.k[:-1]
        x, y, yaw = integrate_odometry(ds_corr, od.dtheta, (res.x[0], res.y[0], res.yaw[0]))
        return np.column_stack([x, y, yaw])[idx], world
    raise InvalidInputError("localization", f"expected odometry, ekf or ekf-posterior, got {localization!r}")


def process_dataset(ds: Any, detector: Detector | str = "exg", *, trackers: Sequence[str] = ("dr",),
                    localizations: Sequence[str] = ("odometry", "ekf"), tracker_kw: dict[str, Any] | None = None,
                    images: Sequence[int] | None = None, row_spacing_m: float | None = None
                    ) -> dict[tuple[str, str], Tracker]:
    """Run detector + trackers over a loaded SB20-layout data set (synthetic or real) in time order.

    Returns the trackers per ``(tracker, localization)``; ``tracker.counts()`` gives the counts and
    ``track.world_xy_with(ds.camera, world_poses)`` the plant positions. ``row_spacing_m`` (for ``exg``)
    defaults to the set's ``params.yaml`` ``row.crop_lines_y`` spacing, else 0.75 m."""
    if isinstance(detector, str):
        if detector == "exg":
            info = ds.params.get("row") or {}
            lines = info.get("crop_lines_y") or []
            spacing = row_spacing_m or (float(np.median(np.diff(lines))) if len(lines) > 1 else 0.75)
            detector = ExgDetector(ds.camera, row_spacing_m=spacing,
                                   crop_spacing_m=0.20 if info.get("crop") == "sugar_beet" else 0.16)
        else:
            detector = make_detector(detector, ds.camera)
    poses = {loc: dataset_poses(ds, loc) for loc in localizations}
    trs = {(m, loc): Tracker(ds.camera, m, **dict(tracker_kw or {})) for m in trackers for loc in localizations}
    for i in images if images is not None else range(len(ds)):
        dets = detector.detect(ds.rgb(i))
        for (_m, loc), tr in trs.items():
            p = poses[loc][0][i]
            tr.update(dets, (float(p[0]), float(p[1]), float(p[2])), frame=i)
    return trs
