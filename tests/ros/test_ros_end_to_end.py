"""Player + localisation + controller, three processes on loopback, against the plain simulator on the same field.

One TOML file configures all three nodes (each reads the sections it owns). The player plays a 3 m lane at
λ = 20 weeds/m² with 4 heads (kinematic model) at real rate, the localisation node fuses its wheel odometry and
GNSS, the controller plans and sprays, and the player scores the executed valve events against the true field;
``--compare`` runs the plain simulator (:func:`bonnbot_opt.sim.simulator.simulate`) on the same field.

Tolerance: the hit count may differ from the simulator's by at most ``max(3, 8 %)`` of the field's weeds. What
can differ: the detections are put into the world with the EKF's pose (RTK-grade GNSS here, 1 cm) and sprayed
with it, and the controller's cycles run on the wall clock beside the message traffic rather than at the
simulator's frame instants. Offline, with true poses and exact frame timing, the controller hits the simulator's
count to ±1 weed (``test_ros_units``). On a quiet machine the nodes hit 60–62 of the simulator's 61.

The controller runs its defaults (QP profiles, quick cycles on new weeds). One setting keeps what is measured the
message timing rather than the shared machine's load: a 0.5 s odometry timeout — the player, which publishes the
wheel odometry, is a Python process at real rate, and a 0.2 s gap in it holds the controller (the 0.2 s default is
tested in ``test_ros_controller``). A run that the shared CPU starved (the controller reports deadline overruns:
a dropped cycle can lose a weed; 52 of 61 beside a busy loop on the second core) is repeated once.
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

[gnss_model]
sigma_horizontal = 0.01

[odometry_model]
slip_std = 0.005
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
        tol = max(3, round(0.08 * rep["weeds"]))
        if abs(rep["hit"] - sim["hit"]) <= tol or int(planner["deadline_overruns"]) <= STARVED_OVERRUNS:
            break
    assert rep["weeds"] == sim["weeds"] > 30
    assert abs(rep["hit"] - sim["hit"]) <= tol, json.dumps(rep, indent=1)
    # the simulator on the nodes' own pose estimate (RTK-grade here: it costs little)
    assert abs(rep["hit"] - rep["simulator_localized"]["hit"]) <= tol, rep["simulator_localized"]
    # the localisation tracked the run better than the wheel odometry alone
    assert rep["localization_rmse_m"] < rep["odometry_rmse_m"], rep
    assert rep["messages"]["projected_with_truth"] == 0  # every detection went through the estimated pose
    assert int(planner["targets_sprayed"]) > 0
    # the run's rosbag2 (MCAP) reads back with rosbags: every input and output topic, decodable
    bag_path = ros.folder / f"run{attempt}.bag"
    bag = read_bag(bag_path)
    counts = bag.topics()
    assert list(bag_path.glob("*.mcap")) and counts["/weeds"] == rep["messages"]["weeds_msgs"], counts
    assert all(counts.get(t, 0) > 0 for t in ("/wheel/odometry", "/gnss/fix", "/gnss/heading", "/odometry/filtered",
                                               "/tool/trajectory", "/tool/valves")), counts
    first = bag.decode(next(iter_topic(bag, "/weeds")))
    assert first.header.frame_id == "map" and len(first.poses) > 0
    # replayed into fresh nodes: the same field, the same detections, the same hits (within the tolerance above)
    for replay in range(2):  # repeated once, like the run itself, when the shared CPU starved the controller
        again = _play(ros, cfg, 10 + replay, "--replay", str(bag_path))
        if abs(again["hit"] - rep["hit"]) <= tol or _starved(again) == 0:
            break
    assert again["weeds"] == rep["weeds"] and again["messages"]["weeds"] == rep["messages"]["weeds"], again
    assert again["replayed_messages"] == sum(counts[t] for t in ("/weeds", "/wheel/odometry", "/gnss/fix",
                                                                  "/gnss/heading", "/sim/ground_truth"))
    assert again["hit"] > 0
    if _starved(rep) == 0 and _starved(again) == 0:  # hits compared only where neither run was starved
        assert abs(again["hit"] - rep["hit"]) <= tol, (again["hit"], rep["hit"], json.dumps(again["diagnostics"]))


def _starved(rep: dict) -> int:
    """Deadline overruns beyond :data:`STARVED_OVERRUNS` (0: the run measured message timing, not CPU load)."""
    return max(0, int(rep["diagnostics"]["bonnbot_controller: planner"]["deadline_overruns"]) - STARVED_OVERRUNS)
