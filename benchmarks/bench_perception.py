"""Perception and localisation throughput: exg detector + DR tracker FPS at 640×360 (target ≥ 30),
fcn inference FPS, the stems detector FPS (target ≥ 15, beside exg), visual odometry FPS on one core (target ≥ 100),
synthetic frame rendering FPS, EKF updates per second (target ≥ 10⁴; with the camera's motion update too).

Units are rates (higher is better), so here ``ratio = value / baseline``: the fraction of the
baseline's throughput (the baseline is a trivially cheap operation on the same data, measured in the
same run: a ``cv2.GaussianBlur`` of the frame, a plain ``warpPerspective``, a bare numpy covariance
predict step).
"""

from __future__ import annotations

import cv2
import numpy as np

from benchmarks._harness import Row, median_time


def _frames(n: int) -> tuple[list, object]:
    from bonnbot_opt.perception.synth import RowConfig, generate_row

    row = generate_row(RowConfig(length_m=max(2.0, n / 30 + 0.5), seed=1))
    return [row.render(k) for k in range(min(n, len(row)))], row


def _rate_row(topic: str, case: str, per_item_s: float, base_s: float, base_name: str, unit: str,
              target: float | None = None, extra: str = "") -> Row:
    v, b = 1.0 / per_item_s, 1.0 / base_s
    return Row(topic, case, v, unit, b, base_name, v / b, f">= {target:g}" if target else "",
               (v >= target) if target else None, extra)


def run(quick: bool) -> list[Row]:
    from bonnbot_opt.localization.ekf import EkfConfig, PoseEKF, _jacobians
    from bonnbot_opt.perception.detectors import ExgDetector
    from bonnbot_opt.perception.fcn import FcnDetector, SmallFCN
    from bonnbot_opt.perception.tracking import Tracker

    rows: list[Row] = []
    n = 30 if quick else 90
    frames, row = _frames(n)
    cam = row.camera
    rgbs = [f.rgb for f in frames]
    poses = row.odometry.poses()

    def blur_all() -> None:
        for im in rgbs:
            cv2.GaussianBlur(im, (5, 5), 0)

    t_blur = median_time(blur_all, repeat=3, min_time=0.1) / len(rgbs)

    det = ExgDetector(cam)

    def exg_only() -> None:
        det.reset()
        for im in rgbs:
            det.detect(im)

    t_exg = median_time(exg_only, repeat=3, min_time=0.1) / len(rgbs)
    rows.append(_rate_row("perception", "exg detector, 640x360", t_exg, t_blur, "cv2 blur 5x5", "fps"))

    dets = []
    det.reset()
    for im in rgbs:
        dets.append(det.detect(im))

    def exg_dr() -> None:
        det.reset()
        tr = Tracker(cam, "dr")
        for k, im in enumerate(rgbs):
            tr.update(det.detect(im), tuple(poses[k]))

    t_exg_dr = median_time(exg_dr, repeat=3, min_time=0.1) / len(rgbs)
    n_det = np.mean([len(d) for d in dets])
    rows.append(_rate_row("perception", "exg detector + DR tracker, 640x360", t_exg_dr, t_blur, "cv2 blur 5x5", "fps",
                          30.0, f"{n_det:.0f} detections/frame"))

    def dr_only() -> None:
        tr = Tracker(cam, "dr")
        for k, d in enumerate(dets):
            tr.update(d, tuple(poses[k]))

    t_dr = median_time(dr_only, repeat=3, min_time=0.1) / len(dets)
    rows.append(_rate_row("perception", "DR tracker alone (exg detections)", t_dr, t_blur, "cv2 blur 5x5", "fps"))

    fcn = FcnDetector(SmallFCN(), {"scale": 0.5}, cam)
    sub = rgbs[: 8 if quick else 20]

    def fcn_all() -> None:
        for im in sub:
            fcn.detect(im)

    t_fcn = median_time(fcn_all, repeat=3, min_time=0.1) / len(sub)
    rows.append(_rate_row("perception", "fcn inference + components, 640x360 (net at 320x180)", t_fcn, t_blur,
                          "cv2 blur 5x5", "fps", extra=f"torch CPU, {_threads()} threads"))

    from bonnbot_opt.perception.stems import StemNetDetector

    stems = StemNetDetector.load(camera=cam)

    def stems_all() -> None:
        for im in sub:
            stems.detect(im)

    t_stems = median_time(stems_all, repeat=3, min_time=0.1) / len(sub)
    rows.append(_rate_row("perception", "stems detector (keypoints + class), 640x360 (net at 320x180)", t_stems,
                          t_blur, "cv2 blur 5x5", "fps", 15.0, f"torch CPU, {stems.threads} thread; exg above"))

    from bonnbot_opt.perception.weed_reports import LiveWeedReporter

    def stems_live() -> None:  # what the ROS detector node runs per image
        rep = LiveWeedReporter(stems, cam)
        for k, im in enumerate(rgbs):
            rep.step(im, tuple(poses[k]), k / 15.0)

    t_live = median_time(stems_live, repeat=3, min_time=0.1) / len(rgbs)
    rows.append(_rate_row("perception", "stems + live weed reporter (DR tracker, leaf rule, merge): the detector "
                          "node's frame", t_live, t_blur, "cv2 blur 5x5", "fps", 15.0,
                          f"{1e3 * (t_live - t_stems):.1f} ms/frame beyond the detector"))

    import torch

    from bonnbot_opt.localization.visual_odometry import VisualOdometry

    depth_frames = [row.render(k, depth=True) for k in range(len(sub))]
    vo = VisualOdometry(cam)
    threads = torch.get_num_threads()
    cv_threads = cv2.getNumThreads()

    def vo_all() -> None:
        vo.reset()
        for f in depth_frames:
            vo.step(f.rgb, f.depth)

    cv2.setNumThreads(1)
    try:
        t_vo = median_time(vo_all, repeat=3, min_time=0.1) / len(depth_frames)
    finally:
        cv2.setNumThreads(cv_threads)
    rows.append(_rate_row("perception", "visual odometry (depth plane + phase correlation), 640x360, one core",
                          t_vo, t_blur, "cv2 blur 5x5", "fps", 100.0, f"cv2 1 thread (torch {threads})"))

    def render_all() -> None:
        for k in range(len(sub)):
            row.render(k)

    def warp_all() -> None:
        for k in range(len(sub)):
            pose, wob = row.true_pose(k)
            cv2.warpPerspective(row._mosaic, cam.homography(pose, *wob) @ row._mosaic_A, (cam.width, cam.height))

    t_render = median_time(render_all, repeat=3, min_time=0.1) / len(sub)
    t_warp = median_time(warp_all, repeat=3, min_time=0.1) / len(sub)
    rows.append(_rate_row("perception", "synthetic frame render (soil + plants + light)", t_render, t_warp,
                          "warpPerspective", "fps"))

    # EKF: one update = one odometry predict + one gated GNSS position update
    cfg = EkfConfig()
    rng = np.random.default_rng(0)
    m = 2000 if quick else 10000
    ds = 0.033 + 0.001 * rng.standard_normal(m)
    zs = rng.normal(0, 0.03, (m, 2)) + np.cumsum(ds)[:, None] * np.array([1.0, 0.0])

    def ekf_cycles(backend: str) -> float:
        f = PoseEKF(cfg, backend=backend)

        def go() -> None:
            for i in range(m):
                f.predict(float(ds[i]), 0.0, 1 / 15)
                f.update_position(float(zs[i, 0]), float(zs[i, 1]))

        return median_time(go, repeat=3, min_time=0.05) / m

    P = np.eye(4) * 0.01
    x = np.array([0.0, 0.0, 0.0, 1.0])

    def bare() -> None:
        nonlocal P
        for i in range(m):
            F, Q = _jacobians(x, float(ds[i]), 0.0, 1 / 15, cfg)
            P = F @ P @ F.T + Q

    t_bare = median_time(bare, repeat=3, min_time=0.05) / m
    for backend in ("filterpy", "fast"):
        t = ekf_cycles(backend)
        rows.append(_rate_row("localize", f"EKF predict + gated GNSS update ({backend})", t, t_bare,
                              "numpy P predict", "upd/s", 1e4,
                              "reference, used by experiments" if backend == "filterpy" else "same maths, no copies"))
    # EKF with the camera: odometry predict + gated GNSS update + visual-odometry motion update + re-clone
    def ekf_vo_cycles() -> float:
        f = PoseEKF(cfg, backend="fast")
        f.clone()
        Rv = np.diag([4e-4 ** 2, 4e-4 ** 2, 4e-4 ** 2])

        def go() -> None:
            for i in range(m):
                f.predict(float(ds[i]), 0.0, 1 / 15)
                f.update_position(float(zs[i, 0]), float(zs[i, 1]))
                f.update_motion(np.array([float(ds[i]), 0.0, 0.0]), Rv)
                f.clone()

        return median_time(go, repeat=3, min_time=0.05) / m

    rows.append(_rate_row("localize", "EKF predict + GNSS + visual-odometry update (fast, cloned)", ekf_vo_cycles(),
                          t_bare, "numpy P predict", "cycles/s", None,
                          "one cycle = 1 predict + 2 updates + clone (7-state); 15 Hz camera needs 15"))
    return rows


def _threads() -> int:
    import torch

    return int(torch.get_num_threads())


if __name__ == "__main__":  # pragma: no cover
    for r in run(quick=True):
        print(r)
