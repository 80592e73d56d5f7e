"""The full chain behind a lossy network (DESIGN §17.3): ``ros bringup --player --lossy … --compare-clean``.

The player plays a 3 m lane (λ = 20, 4 heads, kinematic) twice with fresh nodes: clean, then with 10 % loss, 5 %
duplication, 5 % reordering and 0–200 ms delay on ``weeds``, wheel odometry and GNSS, and on the controller's pose
(relayed by the player to ``lossy/odometry/filtered``, the controller remapped to it). The player's report must pass
its checks — every valve opening within the odometry timeout of the newest pose stamp delivered before it, every
delivered pose not newer than one taken dropped by the controller — and give both runs' hits.

Guard (mutation-checked): a controller that takes an out-of-order pose fails ``out_of_order_dropped`` (exit 3).
The odometry timeout is 0.5 s, as in ``test_ros_end_to_end`` (a Python player at real rate on shared cores), and a
drive trip (a following error when the shared CPU starves a cycle) is reset by the controller itself
(``safety.drive_auto_reset``), so that a starved cycle costs the weeds of that moment, not the rest of the run. Hits
are reported, not compared: on the shared machine the clean run's own hits vary more than the network costs.
"""

from __future__ import annotations

import json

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
drive_auto_reset = true

[player]
wait_s = 90.0
"""

SPEC = "loss=0.1,dup=0.05,reorder=0.05,delay=0-0.2,seed=1"


def test_the_chain_behind_a_lossy_network_never_sprays_on_a_stale_or_out_of_order_pose(ros) -> None:  # noqa: ANN001
    cfg = ros.folder / "platform.toml"
    cfg.write_text(TOML)
    report = ros.folder / "lossy.json"
    up = ros.start("bringup", "ros", "bringup", "--player", "--config", str(cfg), "--lossy", SPEC,
                   "--compare-clean", "--report", str(report))
    rc = up.wait(400.0)
    assert rc == 0, (rc, report.read_text()[-3000:] if report.is_file() else "", ros.logs())
    rep = json.loads(report.read_text())
    assert json.loads(up.stdout()) == rep  # the combined report only: the runs' own go to files
    checks = rep["checks"]
    assert checks["ok"], checks
    assert checks["fresh_pose_at_every_opening"]["openings"] > 0
    assert checks["out_of_order_dropped"]["delivered_not_newer"] > 0, checks  # the link did reorder the poses
    links = rep["lossy"]["links"]
    assert set(links) == {"weeds", "wheel/odometry", "gnss/fix", "gnss/heading", "lossy/odometry/filtered"}
    for topic, c in links.items():
        assert c["sent"] > 0 and c["delayed"] > 0, (topic, c)
    odo = links["wheel/odometry"]
    assert odo["dropped"] > 0 and odo["duplicated"] > 0 and odo["reordered"] > 0, odo
    ci = rep["controller_inputs"]
    assert ci["odometry_out_of_order"] + ci["odometry_duplicate"] > 0 and ci["odometry"] > 0, ci
    vs = rep["hits_lossy_vs_clean"]
    assert vs["clean"] > 0 and vs["lossy"] is not None and rep["clean"]["weeds"] == rep["weeds"] > 30, vs
