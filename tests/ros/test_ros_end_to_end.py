"""Player + localisation + controller, three processes on loopback, against the plain simulator on the same field.

One TOML file configures all three nodes (each reads the sections it owns). The player plays a 3 m lane at
λ = 20 weeds/m² with 4 heads (kinematic model) at real rate, the localisation node fuses its wheel odometry and
GNSS, the controller plans and sprays, and the player scores the executed valve events against the true field;
``--compare`` runs the plain simulator (:func:`bonnbot_opt.sim.simulator.simulate`) on the same field.

The sensors are the default models (GNSS 4 cm, wheels slipping 6 ± 4 %) and the player renders the nadir camera
(320 × 180 grey + depth, ``[vo]``), from which the localisation node's visual odometry runs; weeds are placed and
sprayed in ``odom`` (``frames.spray``), the local wheels + camera estimate (DESIGN §8, §12).

Tolerance: the hit count may differ from the simulator's by at most ``max(3, 5 %)`` of the field's weeds (4 of 82).
What can differ: the detections are put into ``odom`` with the local estimate and sprayed with it, and the
controller's cycles run on the wall clock beside the message traffic rather than at the simulator's frame instants.
Offline, with true poses and exact frame timing, the controller hits the simulator's count to ±1 weed
(``test_ros_units``). Measured (DESIGN §8): 60 of the simulator's 61, also beside a busy loop on the second core
(the player renders its frames before the run: rendered in the play loop, a starved controller hit 15 and 39); on
``map`` with the EKF's pose and no camera (before) 36–50.

The controller runs its defaults (QP profiles, quick cycles on new weeds). One setting keeps what is measured the
message timing rather than the shared machine's load: a 0.5 s odometry timeout — the player, which publishes the
wheel odometry, is a Python process at real rate, and a 0.2 s gap in it holds the controller (the 0.2 s default is
tested in ``test_ros_controller``). A run that the shared CPU starved (the controller reports deadline overruns,
or holds mid-run on a following error: a dropped cycle can lose a weed) is repeated once.
"""

from __future__ import annotations

import json

from bonnbot_opt.ros.recording import iter_topic, read_bag

TOML = """
[platform]
model = "kinematic"
heads = 4

[field]
length = 3.0
density = 20.0

[run]
seed = 0

[safety]
odometry_timeout_s = 0.5

[frames]
spray = "odom"

[vo]
image_topic = "camera/image"
depth_topic = "camera/depth"
"""


#: More deadline overruns than this in a run: the shared CPU starved the controller (the run is repeated once).
STARVED_OVERRUNS = 5


def _play(ros, cfg, attempt: int, *player_args: str) -> dict:  # noqa: ANN001
    report = ros.folder / f"report{attempt}.json"
    ctl = ros.start(f"controller{attempt}", "ros", "controller", "--config", str(cfg))
    loc = ros.start(f"localization{attempt}", "ros", "localization", "--config", str(cfg))
    source = player_args or ("--config", str(cfg), "--compare", "--record", str(ros.folder / f"run{attempt}.bag"))
    player = ros.start(f"player{attempt}", "ros", "play-sim", *source, "--report", str(report))
    rc = player.wait(150.0)
    assert rc == 0, ros.logs()
    assert ctl.alive() and loc.alive(), ros.logs()
    for proc in (ctl, loc):
        proc.stop()
    return json.loads(report.read_text())


def test_player_and_both_nodes_hit_like_the_plain_simulator(ros) -> None:  # noqa: ANN001
    cfg = ros.folder / "platform.toml"
    cfg.write_text(TOML)
    for attempt in range(2):
        rep = _play(ros, cfg, attempt)
        sim = rep["simulator"]
        planner = rep["diagnostics"]["bonnbot_controller: planner"]
        tol = max(3, round(0.05 * rep["weeds"]))
        if abs(rep["hit"] - sim["hit"]) <= tol or _starved(rep) == 0:
            break
    assert rep["weeds"] == sim["weeds"] > 30
    assert abs(rep["hit"] - sim["hit"]) <= tol, json.dumps(rep, indent=1)[-6000:]
    # the simulator on the nodes' own pose estimate (the local one: it costs little)
    assert abs(rep["hit"] - rep["simulator_localized"]["hit"]) <= tol, rep["simulator_localized"]
    # the localisation tracked the run better than the wheel odometry alone
    assert rep["localization_rmse_m"] < rep["odometry_rmse_m"], rep
    assert rep["messages"]["projected_with_truth"] == 0  # every detection went through the estimated pose
    assert rep["spray_frame"] == "odom" and rep["messages"]["spray_estimate"] > 0
    loc = rep["diagnostics"]["bonnbot_localization: ekf"]  # the camera was fused, frame after frame
    assert int(loc["vo_used"]) > 0.5 * rep["messages"]["images"], loc  # 85–95 % on a quiet machine
    assert int(planner["targets_sprayed"]) > 0
    # the run's rosbag2 (MCAP) reads back with rosbags: every input and output topic, decodable
    bag_path = ros.folder / f"run{attempt}.bag"
    bag = read_bag(bag_path)
    counts = bag.topics()
    assert list(bag_path.glob("*.mcap")) and counts["/weeds"] == rep["messages"]["weeds_msgs"], counts
    assert all(counts.get(t, 0) > 0 for t in ("/wheel/odometry", "/gnss/fix", "/gnss/heading", "/odometry/filtered",
                                               "/odometry/local", "/tool/trajectory", "/tool/valves")), counts
    # images are recorded (a bag is the record of every input; 10 MB for this run): the replay plays them
    assert counts["/camera/image"] == counts["/camera/depth"] == rep["messages"]["images"] > 100, counts
    first = bag.decode(next(iter_topic(bag, "/weeds")))
    assert first.header.frame_id == "odom" and len(first.poses) > 0
    # replayed into fresh nodes: the same field, the same detections, the same hits (within the tolerance above)
    for replay in range(2):  # repeated once, like the run itself, when the shared CPU starved the controller
        again = _play(ros, cfg, 10 + replay, "--replay", str(bag_path))
        if abs(again["hit"] - rep["hit"]) <= tol or _starved(again) == 0:
            break
    assert again["weeds"] == rep["weeds"] and again["messages"]["weeds"] == rep["messages"]["weeds"], again
    assert again["replayed_messages"] == sum(counts[t] for t in ("/weeds", "/wheel/odometry", "/gnss/fix",
                                                                  "/gnss/heading", "/sim/ground_truth",
                                                                  "/camera/image", "/camera/depth"))
    assert again["hit"] > 0
    if _starved(rep) == 0 and _starved(again) == 0:  # hits compared only where neither run was starved
        assert abs(again["hit"] - rep["hit"]) <= tol, (again["hit"], rep["hit"], json.dumps(again["diagnostics"]))


def _starved(rep: dict) -> int:
    """Deadline overruns beyond :data:`STARVED_OVERRUNS`, plus the controller's holds after the one at its start (a
    starved cycle lets the simulated drives' following error trip the controller: measured beside a busy loop,
    3 overruns, 2 holds, 15 of 61 hit); 0: the run measured message timing, not CPU load."""
    diag = rep["diagnostics"]
    overruns = int(diag["bonnbot_controller: planner"]["deadline_overruns"]) - STARVED_OVERRUNS
    return max(0, overruns) + max(0, int(diag["bonnbot_controller: safety"]["holds"]) - 1)
