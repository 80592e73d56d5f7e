"""``ros bringup`` with the example YAML: both nodes come up, and SIGINT stops the controller first (valves closed,
published) before the localisation node is stopped."""

from __future__ import annotations

import signal
from pathlib import Path

from geometry_msgs.msg import PoseArray
from nav_msgs.msg import Odometry
from ros_probe import StraightOdometry
from trajectory_msgs.msg import JointTrajectory

REPO = Path(__file__).resolve().parents[2]


def test_bringup_starts_both_nodes_and_sigint_closes_the_valves_first(ros) -> None:  # noqa: ANN001
    params = REPO / "examples" / "ros" / "bringup.yaml"
    up = ros.start("bringup", "ros", "bringup", "--params", str(params),
                   "--ros-args", "-p", "safety.odometry_timeout_s:=1.0")
    pr = ros.probe
    weeds = pr.publisher(PoseArray, "weeds")  # the controller's input
    wheel = pr.publisher(Odometry, "wheel/odometry")  # the localisation node's
    odom = StraightOdometry(pr)
    valves = pr.record(JointTrajectory, "tool/valves")
    assert pr.wait_matched(weeds, 60.0) and pr.wait_matched(wheel, 30.0), ros.logs()
    odom.start()
    assert pr.spin_until(lambda: len(valves) > 3, 20.0), ros.logs()
    def names() -> set[str]:  # the graph's node list arrives after the topics' matching (discovery info)
        return {n for n, _ns in pr.node.get_node_names_and_namespaces()}

    assert pr.spin_until(lambda: {"controller", "localization"} <= names(), 30.0), names()
    up.signal(signal.SIGINT)
    assert up.wait(40.0) == 130, ros.logs()
    pr.spin_for(0.3)
    last = valves.last()
    assert len(last.points) == 1 and not any(last.points[0].positions)  # the closed state, published
    err = up.stderr()
    closed, stopping_loc = err.find("shutdown: valves closed"), err.find("stopping localization")
    assert 0 <= closed < stopping_loc, err[-3000:]
    assert err.find("controller exited (130)") < stopping_loc, err[-3000:]


def test_bringup_as_applied_writes_one_feature_per_pulse_the_player_scored(ros, tmp_path) -> None:  # noqa: ANN001
    """``bringup --player --as-applied FILE``: the writer starts before the controller and stops after it; the file
    (Parquet) has one commanded row per spray the controller published on ``tool/valves`` (the player's count)."""
    import json

    import pyarrow.parquet as pq

    cfg = tmp_path / "run.toml"
    cfg.write_text('[platform]\nmodel = "kinematic"\nheads = 4\n\n[field]\nlength = 2.0\ndensity = 10.0\n',
                   encoding="utf-8")
    out, report = tmp_path / "applied.parquet", tmp_path / "report.json"
    up = ros.start("bringup", "ros", "bringup", "--config", str(cfg), "--params",
                   str(REPO / "examples" / "ros" / "bringup.yaml"), "--player", "--report", str(report),
                   "--as-applied", str(out), "--ros-args", "-p", "safety.odometry_timeout_s:=0.5")
    assert up.wait(240.0) == 0, ros.logs()
    rep = json.loads(report.read_text(encoding="utf-8"))
    rows = pq.read_table(out).to_pylist()
    on = [r for r in rows if r["commanded"]]
    skips = sorted({str(r["skip_reason"])[:60] for r in rows if not r["commanded"]})
    print(f"bringup --as-applied: {len(on)} pulses, {len(rows) - len(on)} skipped, player: {rep['sprays']} sprays, "
          f"{rep['hit']} of {rep['weeds']} hit; skips: {skips}")
    assert len(on) == rep["sprays"] > 5, (len(on), rep["sprays"])
    assert all(r["lat_deg"] is not None and len(r["targets"]) == 1 for r in on)
    stderr = up.stderr()
    assert stderr.find("controller exited") < stderr.find("as_applied exited"), stderr[-3000:]
