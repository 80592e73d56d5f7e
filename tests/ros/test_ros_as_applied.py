"""The controller node's as-applied record (issue 25, DESIGN §16): every pulse on ``as_applied`` (std_msgs/String
JSON), and ``ros as-applied --output FILE`` writing it as the record of ``run --as-applied``.

Geometry as in test_ros_controller.py: the robot drives along world ``x`` at 0.5 m/s with ``base_link`` at
``y = 0.65``; eight weeds 1.0–1.8 m ahead. The controller's own log is what it reports on ``/diagnostics`` (targets
sprayed, pulses published); the written file must have one feature per pulse, each at the footprint centre the
topic carried (to the micrometre, after the JSON round trip), over its weed.
"""

from __future__ import annotations

import json
import math
import signal

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_probe import StraightOdometry, latest_diag
from std_msgs.msg import String

from bonnbot_opt.localization.nmea import LocalTangentPlane
from bonnbot_opt.ros import messages as M

OFFSETS = np.linspace(0.0, 0.36, 4)


def test_every_pulse_on_the_topic_and_in_the_written_file(ros, tmp_path) -> None:  # noqa: ANN001
    out = tmp_path / "applied.geojson"
    writer = ros.start("as_applied", "ros", "as-applied", "--output", str(out), "--flush", "0")
    node = ros.start("controller", "ros", "controller", "--ros-args", "-p", "platform.model:=kinematic",
                     "-p", "safety.odometry_timeout_s:=1.0")
    pr = ros.probe
    weeds_pub = pr.publisher(PoseArray, "weeds")
    odom = StraightOdometry(pr, speed=0.5)
    topic = pr.record(String, "as_applied", QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    diag = pr.record(DiagnosticArray, "diagnostics")
    assert pr.wait_matched(weeds_pub, 40.0) and pr.wait_matched(odom.pub, 10.0), ros.logs()
    odom.start()
    assert pr.spin_until(lambda: (latest_diag(diag, "safety") or {}).get("state") == "running", 20.0), ros.logs()
    rng = np.random.default_rng(4)
    wx = np.sort(1.0 + rng.uniform(0.0, 0.8, 8))
    wy = rng.uniform(0.1, 1.2, 8)
    weeds = np.column_stack([wx, wy])
    weeds_pub.publish(M.pose_array(weeds, "map", pr.now()))
    t_done = odom.t0 + (float(wx.max()) + OFFSETS[3] - odom.x0) / odom.speed + 0.5
    assert pr.spin_until(lambda: pr.now() > t_done, 30.0)
    node.signal(signal.SIGINT)  # the controller first (as the bring-up): its last pulses reach the writer
    assert node.wait(40.0) == 130, ros.logs()
    pr.spin_for(0.5)
    planner = latest_diag(diag, "planner") or {}
    writer.signal(signal.SIGINT)
    assert writer.wait(30.0) == 130, ros.logs()

    rows = [M.as_applied_from_msg(m) for m in topic.msgs]
    on = [r for r in rows if r["commanded"]]
    # the controller's log: its targets sprayed (8 planned; a loaded machine may miss one), as many pulses published
    assert int(planner["targets_sprayed"]) == len(on) >= 5, (planner, rows)
    assert int(planner["as_applied_pulses"]) == len(on) and int(planner["as_applied_skipped"]) == len(rows) - len(on)
    for r in on:  # each pulse's footprint centre over a weed it was planned for (the nozzle at the spray's start)
        d = np.hypot(weeds[:, 0] - r["x_world_m"], weeds[:, 1] - r["y_world_m"])
        assert d.min() <= 0.025, (r, d.min())
        assert len(r["targets"]) == 1 and r["skip_reason"] is None
    worst = max(float(np.hypot(weeds[:, 0] - r["x_world_m"], weeds[:, 1] - r["y_world_m"]).min()) for r in on)
    print(f"as-applied: {len(on)} pulses commanded, {len(rows) - len(on)} skipped; worst footprint centre "
          f"{worst * 1e3:.2f} mm from its weed")
    hit = [int(np.argmin(np.hypot(weeds[:, 0] - r["x_world_m"], weeds[:, 1] - r["y_world_m"]))) for r in on]
    assert len(set(hit)) == len(hit)  # one pulse per weed
    # the file: one feature per pulse, each the topic's row
    feats = json.loads(out.read_text(encoding="utf-8"))["features"]
    assert len(feats) == len(rows)
    got = sorted((f["properties"] for f in feats), key=lambda p: (p["t_s"], p["head"]))
    want = sorted(rows, key=lambda p: (p["t_s"], p["head"]))
    for g, w in zip(got, want, strict=True):
        assert g["head"] == w["head"] and g["commanded"] == w["commanded"] and g["targets"] == w["targets"]
        for k in ("t_s", "x_world_m", "y_world_m", "x_lane_m", "y_lane_m"):
            assert abs(g[k] - w[k]) <= 1e-6, (k, g, w)
    # lat/lon through the world frame's datum (gnss.datum_*), back to the world position within 1 mm
    lat = np.array([f["geometry"]["coordinates"][1] for f in feats])
    lon = np.array([f["geometry"]["coordinates"][0] for f in feats])
    e, n, _ = LocalTangentPlane().to_enu(lat, lon)
    xw = np.array([f["properties"]["x_world_m"] for f in feats])
    yw = np.array([f["properties"]["y_world_m"] for f in feats])
    assert float(np.hypot(e - xw, n - yw).max()) < 1e-3
    # the lane frame: the first pose's tool frame (x along the run, y the stroke coordinate)
    assert all(math.isfinite(f["properties"]["x_lane_m"]) for f in feats)
