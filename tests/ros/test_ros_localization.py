"""The localisation node in its own process: simulated wheel odometry and GNSS in, ``odometry/filtered`` out.

The probe plays a simulated run (:mod:`bonnbot_opt.localization.sensors`: weaving trajectory, wheel slip,
RTK-grade GNSS with outages and outliers) with each message stamped at its measurement time, at twice the real
rate (the node works on stamps). Nothing here asserts how fast anything happened.
"""

from __future__ import annotations

import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TransformStamped
from nav_msgs.msg import Odometry
from ros_probe import latest_diag
from sensor_msgs.msg import Imu, NavSatFix
from std_msgs.msg import Float64

from bonnbot_opt.localization.ekf import EkfConfig, run_ekf
from bonnbot_opt.localization.nmea import LocalTangentPlane
from bonnbot_opt.localization.sensors import (
    GnssConfig,
    OdometryConfig,
    simulate_gnss,
    simulate_odometry,
    simulate_trajectory,
)
from bonnbot_opt.ros import geometry as G
from bonnbot_opt.ros import messages as M

RATE = 50.0
SPEEDUP = 2.0


def _run(seed: int = 7, length_m: float = 6.0):  # noqa: ANN202
    rng = np.random.default_rng(seed)
    traj = simulate_trajectory(length_m, 0.5, rng=rng, weave_m=0.03)
    times = np.arange(0.0, float(traj.t[-1]), 1.0 / RATE)
    odom = simulate_odometry(traj, times, OdometryConfig(slip_std=0.005), rng)
    gnss = simulate_gnss(traj, GnssConfig(), rng, t0=0.05)
    return traj, odom, gnss


def _events(odom, gnss, t0: float):  # noqa: ANN001, ANN202
    ltp = LocalTangentPlane()
    ev = []
    for k, t in enumerate(odom.t.tolist()):
        ev.append((t, 1, M.odometry_msg(t0 + t, "odom", "base_link", (odom.x[k], odom.y[k], odom.yaw[k]),
                                        odom.ds[k] * RATE, odom.dtheta[k] * RATE)))
    for k, t in enumerate(gnss.t.tolist()):
        lat, lon, alt = ltp.to_geodetic(float(gnss.x[k]), float(gnss.y[k]), 0.0)
        ev.append((t, 0, M.navsatfix_msg(t0 + t, "gnss", float(lat), float(lon), float(alt),
                                         GnssConfig().sigma_axis)))
        if math.isfinite(gnss.heading[k]):
            ev.append((t, 0, M.imu_heading_msg(t0 + t, "gnss", float(gnss.heading[k]), math.radians(0.3))))
    ev.sort(key=lambda e: (e[0], e[1]))
    return ev


def test_localization_node_tracks_better_than_wheel_odometry(ros) -> None:  # noqa: ANN001
    node = ros.start("localization", "ros", "localization")
    pr = ros.probe
    pubs = {Odometry: pr.publisher(Odometry, "wheel/odometry"), NavSatFix: pr.publisher(NavSatFix, "gnss/fix"),
            Imu: pr.publisher(Imu, "gnss/heading")}
    out = pr.record(Odometry, "odometry/filtered")
    local, map_odom = pr.record(Odometry, "odometry/local"), pr.record(TransformStamped, "map_to_odom")
    diag = pr.record(DiagnosticArray, "diagnostics")
    assert all(pr.wait_matched(p, 40.0) for p in pubs.values()), ros.logs()
    traj, odom, gnss = _run()
    t0 = math.floor(pr.now()) - 100.0  # stamps in the past are fine: the node works on stamps
    wall0 = pr.now()
    for t, _, msg in _events(odom, gnss, t0):
        while pr.now() - wall0 < t / SPEEDUP:
            pr.spin_for(0.002)
        pubs[type(msg)].publish(msg)
    n_expected = int(np.sum(odom.t > gnss.t[0]))  # one per odometry message from the first fix on
    # best-effort subscriptions (sensor QoS, as robot_localization's) may lose a few on a busy machine
    assert pr.spin_until(lambda: len(out) >= 0.9 * n_expected, 20.0), (len(out), n_expected, ros.logs())
    pr.spin_for(1.2)
    assert node.alive(), ros.logs()

    st = np.array([M.stamp_s(m.header.stamp) - t0 for m in out.msgs])
    est = np.array([M.odometry_2d(m, "map")[1:3] for m in out.msgs])
    assert all(m.child_frame_id == "base_link" for m in out.msgs)
    cov = np.array([np.asarray(m.pose.covariance).reshape(6, 6)[[0, 1, 5], [0, 1, 5]] for m in out.msgs])
    assert np.all(cov > 0)
    tx, ty, _ = traj.at(st)
    node_err = np.hypot(est[:, 0] - tx, est[:, 1] - ty)
    ox, oy = np.interp(st, odom.t, odom.x), np.interp(st, odom.t, odom.y)
    odo_err = np.hypot(ox - tx, oy - ty)
    node_rmse, odo_rmse = float(np.sqrt(np.mean(node_err ** 2))), float(np.sqrt(np.mean(odo_err ** 2)))
    offline = run_ekf(odom, gnss, EkfConfig(), backend="fast")
    fx, fy, _ = traj.at(offline.t)
    off_rmse = float(np.sqrt(np.mean((offline.x - fx) ** 2 + (offline.y - fy) ** 2)))
    assert node_rmse < 0.5 * odo_rmse, (node_rmse, odo_rmse)
    assert node_rmse < 0.05, node_rmse
    assert node_rmse < 1.5 * off_rmse + 0.005, (node_rmse, off_rmse)  # the same filter as offline, give or take
    d = latest_diag(diag, "ekf")
    assert d is not None and int(d["fixes_used"]) > 0.6 * len(gnss.t), d  # outliers are gated, a few lost
    # REP 105: map → odom (map_to_odom) composed with odom → base_link (odometry/local) is map → base_link
    # (odometry/filtered) at the same stamp; without a camera the local filter is the wheels' (no GNSS)
    by_stamp = {M.stamp_s(m.header.stamp): m for m in out.msgs}
    loc_by_stamp = {M.stamp_s(m.header.stamp): m for m in local.msgs}
    checked = 0
    for tf in map_odom.msgs[-50:]:
        t = M.stamp_s(tf.header.stamp)
        if t not in by_stamp or t not in loc_by_stamp:
            continue
        assert (tf.header.frame_id, tf.child_frame_id) == ("map", "odom")
        q = tf.transform.rotation
        T = (tf.transform.translation.x, tf.transform.translation.y, G.yaw_from_quaternion(q.x, q.y, q.z, q.w))
        _, lx, ly, lyaw, _, _ = M.odometry_2d(loc_by_stamp[t], "odom")
        _, wx, wy, wyaw, _, _ = M.odometry_2d(by_stamp[t], "map")
        np.testing.assert_allclose(G.compose(T, (lx, ly, lyaw)), (wx, wy, wyaw), atol=1e-6)
        checked += 1
    assert checked > 20, (checked, len(map_odom), len(local))


def test_fixed_frequency_output_carries_the_estimate_to_now_and_goes_silent_when_stale(ros) -> None:  # noqa: ANN001
    """``localization.frequency`` = 10 Hz: ``odometry/filtered`` comes at 10 Hz (not once per 50 Hz wheel message),
    stamped now, the latest estimate carried forward at its twist (so it stays on the true track); once the input
    stops it goes silent after ``MAX_LATE_S`` (1 s) instead of repeating a stale pose."""
    node = ros.start("localization", "ros", "localization", "--ros-args", "-p", "localization.frequency:=10.0")
    pr = ros.probe
    pubs = {Odometry: pr.publisher(Odometry, "wheel/odometry"), NavSatFix: pr.publisher(NavSatFix, "gnss/fix"),
            Imu: pr.publisher(Imu, "gnss/heading")}
    out = pr.record(Odometry, "odometry/filtered")
    assert all(pr.wait_matched(p, 40.0) for p in pubs.values()), ros.logs()
    traj, odom, gnss = _run(length_m=1.5)  # 3 s at 0.5 m/s, played at real rate with stamps on the clock
    t0 = pr.now()
    for t, _, msg in _events(odom, gnss, t0):
        while pr.now() - t0 < t:
            pr.spin_for(0.002)
        pubs[type(msg)].publish(msg)
    t_stop = pr.now()
    pr.spin_for(1.6)
    assert node.alive(), ros.logs()
    st = np.array([M.stamp_s(m.header.stamp) for m in out.msgs])
    running = st[(st > t0 + 1.0) & (st < t_stop)]
    rate = (len(running) - 1) / (running[-1] - running[0])
    assert 7.0 <= rate <= 12.0, (rate, len(out))  # 10 Hz, not the wheels' 50 Hz
    assert np.all(np.diff(st) > 0)
    est = np.array([M.odometry_2d(m, "map")[1:3] for m in out.msgs])
    keep = (st > t0 + 1.0) & (st < t_stop)
    tx, ty, _ = traj.at(st[keep] - t0)
    assert float(np.max(np.hypot(est[keep, 0] - tx, est[keep, 1] - ty))) < 0.05
    assert not np.any(st > t_stop + 1.0 + 0.3), st[st > t_stop]  # silent once the estimate is over 1 s old


LEVER = (0.5, 0.2)  # antenna on base_link (m, forward and left)
HEADING_OFFSET = 0.1  # rad: the dual-antenna heading reads this much more than base_link's yaw


def test_localization_node_survives_malformed_input_and_takes_float64_yaw(ros) -> None:  # noqa: ANN001
    """Also: diagnostics stay rate-bounded under a flood of malformed messages, and the antenna lever arm and the
    heading offset put the estimate at base_link (the fix minus the lever arm rotated by the yaw)."""
    mount = ("-p", f"gnss.antenna_x:={LEVER[0]}", "-p", f"gnss.antenna_y:={LEVER[1]}",
             "-p", f"gnss.heading_offset:={HEADING_OFFSET}")
    node = ros.start("localization", "ros", "localization", "--ros-args", "-p", "gnss.heading_type:=float64", *mount)
    pr = ros.probe
    p_odom, p_fix = pr.publisher(Odometry, "wheel/odometry"), pr.publisher(NavSatFix, "gnss/fix")
    p_yaw = pr.publisher(Float64, "gnss/heading")
    out = pr.record(Odometry, "odometry/filtered")
    diag = pr.record(DiagnosticArray, "diagnostics")
    assert all(pr.wait_matched(p, 40.0) for p in (p_odom, p_fix, p_yaw)), ros.logs()
    ltp = LocalTangentPlane()
    now = pr.now()

    def publish_malformed() -> None:
        """Non-finite fix, no fix, non-finite yaw, wrong odometry frame, non-finite odometry, zero quaternion."""
        p_fix.publish(M.navsatfix_msg(now, "gnss", math.nan, 6.99, 180.0, 0.02))
        no_fix = M.navsatfix_msg(now, "gnss", 50.6245, 6.992, 180.0, 0.02)
        no_fix.status.status = -1
        p_fix.publish(no_fix)
        p_yaw.publish(Float64(data=math.nan))
        p_odom.publish(M.odometry_msg(now, "map", "base_link", (0.0, 0.0, 0.0), 0.0, 0.0))
        p_odom.publish(M.odometry_msg(now, "odom", "base_link", (math.inf, 0.0, 0.0), 0.0, 0.0))
        zq = M.odometry_msg(now, "odom", "base_link", (0.0, 0.0, 0.0), 0.0, 0.0)
        zq.pose.pose.orientation.w = 0.0
        p_odom.publish(zq)

    def dropped() -> dict[str, str]:
        return latest_diag(diag, "ekf") or {}

    keys = ["dropped.gnss/fix.nan", "dropped.gnss/fix.status", "dropped.gnss/heading.nan",
            "dropped.wheel/odometry.frame", "dropped.wheel/odometry.nan", "dropped.wheel/odometry.quaternion"]
    # best effort: the node's subscriptions may match a moment after the probe's publishers saw them; repeat
    for _ in range(40):
        publish_malformed()
        if pr.spin_until(lambda: all(int(dropped().get(k, 0)) >= 1 for k in keys), 0.5):
            break
    assert all(int(dropped().get(k, 0)) >= 1 for k in keys), (dropped(), ros.logs())
    assert len(out) == 0 and dropped().get("odometry") == "0"
    # a flood: 600 malformed messages in about a second give a few diagnostics, not one each
    def total() -> int:
        return sum(int(v) for k, v in dropped().items() if k.startswith("dropped."))

    before, n_diag, t0 = total(), len(diag), pr.now()
    for _ in range(100):
        publish_malformed()
        pr.spin_for(0.01)
    pr.spin_for(0.5)
    span = pr.now() - t0
    arrived = total() - before
    sent = len(diag) - n_diag
    assert arrived >= 100, (arrived, ros.logs())
    assert sent <= span / 0.2 + span * 1.0 + 3, (sent, span, arrived)
    assert node.alive()
    # then good data: a fix of the antenna, a Float64 heading (rad, ENU) and odometry driving along the yaw
    yaw = 0.3
    e, n = 2.0, 1.0  # base_link; the antenna is at base_link + R(yaw)·lever
    ae = e + math.cos(yaw) * LEVER[0] - math.sin(yaw) * LEVER[1]
    an = n + math.sin(yaw) * LEVER[0] + math.cos(yaw) * LEVER[1]
    lat, lon, alt = ltp.to_geodetic(ae, an, 0.0)
    now = pr.now()
    p_fix.publish(M.navsatfix_msg(now, "gnss", float(lat), float(lon), float(alt), 0.01))
    p_yaw.publish(Float64(data=yaw + HEADING_OFFSET))
    pr.spin_for(0.3)
    for k in range(60):
        t = now + 0.02 * k
        d = 0.01 * k
        p_odom.publish(M.odometry_msg(t, "odom", "base_link", (d, 0.0, 0.0), 0.5, 0.0))
        pr.spin_for(0.005)
    # a message whose stamp goes back in time is dropped too
    p_odom.publish(M.odometry_msg(now - 5.0, "odom", "base_link", (0.0, 0.0, 0.0), 0.5, 0.0))
    assert pr.spin_until(lambda: len(out) > 40 and int(dropped().get("dropped.wheel/odometry.time", 0)) >= 1, 20.0), \
        (len(out), dropped(), ros.logs())
    _, x, y, yaw_out, _, _ = M.odometry_2d(out.last(), "map")
    # started at the fix less the rotated lever arm (0.54 m: ignoring it, or not rotating it, is off by 0.54 m
    # or 0.16 m), driven 0.59 m (odometry) along yaw 0.3 rad; the fix covariance said 1 cm
    assert abs(yaw_out - yaw) < math.radians(2)
    assert math.hypot(x - (e + 0.59 * math.cos(yaw)), y - (n + 0.59 * math.sin(yaw))) < 0.03
    assert node.alive(), ros.logs()


def test_localization_node_fuses_the_camera_into_odometry_local_and_reports_a_silent_camera(ros) -> None:  # noqa: ANN001
    """With ``vo.image_topic``/``vo.depth_topic`` set: no image yet is an error on ``/diagnostics`` and nothing on
    ``odometry/local`` (no silent fall-back to the wheels); then a rendered row (synthetic renderer, 320 × 180 grey +
    depth, weaving and wobbling) with wheel odometry that slips 6 ± 4 % and no GNSS: ``odometry/local`` (frame
    ``odom``) follows the true motion to a small fraction of the wheels' drift (the camera made the odometry scale
    observable), and ``odometry/filtered`` (``map``) never starts without a fix. When the images stop, the error
    comes back and ``odometry/local`` stops."""
    import cv2
    from sensor_msgs.msg import Image

    from bonnbot_opt.perception.synth import RowConfig, SyntheticRow

    node = ros.start("localization", "ros", "localization", "--ros-args", "-p", "vo.image_topic:=camera/image",
                     "-p", "vo.depth_topic:=camera/depth")
    pr = ros.probe
    p_odom = pr.publisher(Odometry, "wheel/odometry")
    p_img, p_depth = pr.publisher(Image, "camera/image"), pr.publisher(Image, "camera/depth")
    local, world = pr.record(Odometry, "odometry/local"), pr.record(Odometry, "odometry/filtered")
    diag = pr.record(DiagnosticArray, "diagnostics")
    row = SyntheticRow(RowConfig(length_m=2.5, width=320, height=180, seed=11))
    rng = np.random.default_rng(3)
    times = np.arange(0.0, float(row.frame_times[-1]), 1.0 / RATE)
    odom = simulate_odometry(row.trajectory, times, OdometryConfig(), rng)
    frames = [row.render(k, depth=True) for k in range(len(row))]
    assert all(pr.wait_matched(p, 40.0) for p in (p_odom, p_img, p_depth)), ros.logs()

    def ekf_diag() -> dict[str, str]:
        return latest_diag(diag, "ekf") or {}

    # wheel odometry, but no image: an error, and no local estimate
    t0 = math.floor(pr.now()) - 100.0
    for k in range(40):
        p_odom.publish(M.odometry_msg(t0 - 1.0 + 0.02 * k, "odom", "base_link", (0.0, 0.0, 0.0), 0.0, 0.0))
        pr.spin_for(0.02)
    assert pr.spin_until(lambda: "no image on camera/image" in ekf_diag().get("_message", ""), 5.0), ekf_diag()
    assert ekf_diag()["_level"] == "2" and len(local) == 0, (ekf_diag(), len(local))
    # the row: odometry and frames in stamp order at twice the real rate
    ev = [(float(t), 1, k) for k, t in enumerate(odom.t.tolist())]
    ev += [(float(t), 0, k) for k, t in enumerate(row.frame_times.tolist())]
    ev.sort()
    wall0 = pr.now()
    for t, kind, k in ev:
        while pr.now() - wall0 < t / SPEEDUP:
            pr.spin_for(0.002)
        if kind == 1:
            p_odom.publish(M.odometry_msg(t0 + t, "odom", "base_link", (odom.x[k], odom.y[k], odom.yaw[k]),
                                          odom.ds[k] * RATE, odom.dtheta[k] * RATE))
        else:
            f = frames[k]
            assert f.depth is not None
            p_img.publish(M.image_msg(t0 + t, "camera", cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY), "mono8"))
            p_depth.publish(M.image_msg(t0 + t, "camera", f.depth, "16UC1"))
    assert pr.spin_until(lambda: len(local) > 0.8 * len(odom.t), 10.0), (len(local), ros.logs())
    pr.spin_for(1.2)
    d = ekf_diag()
    assert int(d["vo_used"]) > 0.8 * len(row), d
    assert len(world) == 0  # no fix: the map estimate never started
    assert all(m.header.frame_id == "odom" and m.child_frame_id == "base_link" for m in local.msgs)
    st = np.array([M.stamp_s(m.header.stamp) - t0 for m in local.msgs])
    est = np.array([M.odometry_2d(m, "odom")[1:3] for m in local.msgs])
    keep = st >= 0.0
    tx, ty, _ = row.trajectory.at(st[keep])
    # the odom frame starts at the first wheel pose (0, 0, 0) at t0 - 1 s, where the robot stood: the truth's frame
    err = np.hypot(est[keep, 0] - tx, est[keep, 1] - ty)
    ox, oy = np.interp(st[keep], odom.t, odom.x), np.interp(st[keep], odom.t, odom.y)
    wheel_err = np.hypot(ox - tx, oy - ty)
    assert err[-1] < 0.1 * wheel_err[-1] and err[-1] < 0.03, (err[-1], wheel_err[-1])
    # the camera stops, the wheels go on: the error comes back and odometry/local stops
    n_local = len(local)
    t_end = float(odom.t[-1])
    for k in range(1, 60):
        p_odom.publish(M.odometry_msg(t0 + t_end + 0.02 * k, "odom", "base_link", (odom.x[-1], odom.y[-1],
                                                                                   odom.yaw[-1]), 0.0, 0.0))
        pr.spin_for(0.02)
    assert pr.spin_until(lambda: "no image on camera/image" in ekf_diag().get("_message", ""), 5.0), ekf_diag()
    assert len(local) < n_local + 0.6 * RATE, (len(local), n_local)  # at most vo.timeout_s more
    assert node.alive(), ros.logs()
