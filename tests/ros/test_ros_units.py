"""The ROS package's parts that need no DDS: configuration, frames, message conversions, scoring, the adapter
on a simulated clock, and the CLI's input errors. Nothing here starts a ROS participant (no network namespace
needed); message classes are imported, which sends nothing."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bonnbot_opt.cli import main as cli_main
from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.ros import config as rcfg
from bonnbot_opt.ros import geometry as G
from bonnbot_opt.ros import node_config as ncfg
from bonnbot_opt.ros import ros_available
from bonnbot_opt.ros import scenario as S

REPO = Path(__file__).resolve().parents[2]
needs_msgs = pytest.mark.skipif(not ros_available(), reason="ROS 2 message packages not installed ([ros] extra)")


# ------------------------------------------------------------------------------------------- rclpy stays here
def test_importing_the_package_and_the_cli_does_not_import_rclpy() -> None:
    code = ("import sys\nimport bonnbot_opt.ros, bonnbot_opt.ros.config, bonnbot_opt.ros.geometry, "
            "bonnbot_opt.ros.scenario, bonnbot_opt.ros.adapter, bonnbot_opt.commands.ros\n"
            "from bonnbot_opt.cli import build_parser\nbuild_parser()\n"
            "assert 'rclpy' not in sys.modules, 'rclpy imported'\n")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO, timeout=120)


def test_nothing_outside_the_ros_package_imports_rclpy() -> None:
    pattern = re.compile(r"^\s*(import rclpy|from rclpy)", re.M)
    offenders = []
    for top in ("bonnbot_opt", "formulations", "solvers", "hardware", "benchmarks"):
        for path in (REPO / top).rglob("*.py"):
            rel = path.relative_to(REPO).as_posix()
            if rel.startswith("bonnbot_opt/ros/") or rel == "benchmarks/bench_ros.py":
                continue
            if pattern.search(path.read_text(encoding="utf-8", errors="replace")):
                offenders.append(rel)
    assert not offenders


# ---------------------------------------------------------------------------------------------- configuration
def test_config_defaults_toml_and_parameters() -> None:
    base = ncfg.load("controller")
    flat = base.flat()
    assert flat["platform.heads"] == 4 and flat["safety.odometry_timeout_s"] == 0.2
    assert flat["controller.profile_method"] == "qp" and flat["platform.head_offsets"] == []
    assert ncfg.unflatten(flat)["tool"] == {"x": 0.0, "y": -0.65}
    again = ncfg.from_parameters("controller", base, {"platform.heads": 2, "safety.odometry_timeout_s": 1,
                                                      "ekf.gating": False, "use_sim_time": False})
    assert again.sim.platform.heads == 2 and again.safety.odometry_timeout_s == 1.0
    assert ncfg.unknown_overrides("controller", ["safety.odometry_timeout", "ekf.x", "qos_overrides.a"],
                                  set(flat)) == ["safety.odometry_timeout"]
    with pytest.raises(InvalidInputError, match="platform.heads: must be an integer >= 1"):
        ncfg.from_parameters("controller", base, {"platform.heads": 0})
    with pytest.raises(InvalidInputError, match="controller.deadline_s: must be shorter"):
        ncfg.from_parameters("controller", base, {"controller.deadline_s": 0.2})


def test_one_toml_file_for_every_node(tmp_path: Path) -> None:
    f = tmp_path / "p.toml"
    f.write_text('[platform]\nheads = 2\nmodel = "kinematic"\n[ekf]\ngating = false\n[gnss]\nheading_type = "float64"\n'
                 "[player]\nlead_in_s = 0.5\n[gnss_model]\noutlier_range_m = [0.5, 2.0]\n")
    c = ncfg.load("controller", f)
    loc = ncfg.load("localization", f)
    pl = ncfg.load("player", f)
    assert c.sim.platform.heads == 2 and loc.ekf.gating is False and loc.gnss.heading_type == "float64"
    assert pl.player.lead_in_s == 0.5 and pl.gnss_model.outlier_range_m == (0.5, 2.0)
    assert pl.gnss.heading_type == "float64"
    f.write_text("[nonsense]\na = 1\n")
    with pytest.raises(InvalidInputError, match="nonsense: unknown section"):
        ncfg.load("controller", f)
    f.write_text("[ekf]\ngatin = false\n")  # a typo in another node's section is caught too
    with pytest.raises(InvalidInputError, match="ekf.gatin: unknown key"):
        ncfg.load("controller", f)
    f.write_text('[gnss]\nheading_type = "compass"\n')
    with pytest.raises(InvalidInputError, match="gnss.heading_type: must be one of imu, float64"):
        ncfg.load("localization", f)


def test_overrides_for_the_player() -> None:
    base = ncfg.load("player")
    c = ncfg.with_overrides("player", base, ["heads=2", "field.length=5", "gnss_model.sigma_horizontal=0.01"])
    assert c.sim.platform.heads == 2 and c.sim.field.length == 5.0 and c.gnss_model.sigma_horizontal == 0.01
    with pytest.raises(InvalidInputError, match="ambiguous"):
        ncfg.with_overrides("player", base, ["length=3"])
    with pytest.raises(InvalidInputError, match="unknown config key"):
        ncfg.with_overrides("player", base, ["nokey=3"])
    with pytest.raises(InvalidInputError, match="expected KEY=VALUE"):
        ncfg.with_overrides("player", base, ["heads"])


# ----------------------------------------------------------------------------------------------------- frames
def test_frames_round_trip() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        pose = (rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-math.pi, math.pi))
        pts = rng.uniform(-3, 3, (7, 2))
        xa, ys = G.world_to_tool(pts, pose, 0.3, -0.65)
        np.testing.assert_allclose(G.tool_to_world(xa, ys, pose, 0.3, -0.65), pts, atol=1e-12)
        q = G.quaternion_from_yaw(pose[2])
        assert abs(G.wrap(G.yaw_from_quaternion(*q) - pose[2])) < 1e-12
        a = tuple(rng.uniform(-2, 2, 3))
        back = G.compose(G.inverse(a), G.compose(a, pose))
        np.testing.assert_allclose(back, pose, atol=1e-9)
    # straight ahead, on the robot's centre line: the middle of a 1.3 m stroke mounted at y = -0.65
    xa, ys = G.world_to_tool(np.array([[2.0, 1.0]]), (1.0, 1.0, 0.0), 0.0, -0.65)
    assert xa[0] == pytest.approx(1.0) and ys[0] == pytest.approx(0.65)
    with pytest.raises(ValueError):
        G.yaw_from_quaternion(0.0, 0.0, 0.0, 0.0)


# --------------------------------------------------------------------------------------------------- messages
@needs_msgs
def test_message_conversions_and_input_checks() -> None:
    from bonnbot_opt.ros import messages as M

    xy = np.array([[1.0, 0.2], [1.5, 0.9]])
    msg = M.pose_array(xy, "map", 12.5)
    np.testing.assert_allclose(M.weeds_from_msg(msg, "map", 10), xy)
    for bad, reason in ((M.pose_array(xy, "odom", 0.0), "frame"), (M.pose_array(np.zeros((0, 2)), "map", 0.0), "empty"),
                        (M.pose_array(np.array([[1.0, math.nan]]), "map", 0.0), "nan")):
        with pytest.raises(M.MalformedMessage) as exc:
            M.weeds_from_msg(bad, "map", 10)
        assert exc.value.reason == reason
    with pytest.raises(M.MalformedMessage, match="too_many"):
        M.weeds_from_msg(msg, "map", 1)
    od = M.odometry_msg(3.25, "map", "base_link", (1.0, 2.0, 0.5), 0.4, 0.1, np.diag([1e-4, 2e-4, 3e-4]))
    t, x, y, yaw, v, w = M.odometry_2d(od, "map")
    assert (t, x, y, v, w) == (3.25, 1.0, 2.0, 0.4, 0.1) and yaw == pytest.approx(0.5)
    cov = np.asarray(od.pose.covariance).reshape(6, 6)
    assert cov[0, 0] == 1e-4 and cov[1, 1] == 2e-4 and cov[5, 5] == 3e-4
    P = np.array([[0.1, 0.2, 0.3], [1.0, 1.1, 1.2]])
    tr = M.joint_trajectory(5.0, "base_link", ["head_0", "head_1"], np.array([0.0, 0.01, 0.02]), P, P * 0, P * 0)
    s, names, t_rel, P2, V2, _ = M.trajectory_arrays(tr)
    assert s == 5.0 and names == ["head_0", "head_1"]
    np.testing.assert_allclose(t_rel, [0, 0.01, 0.02])
    np.testing.assert_allclose(P2, P)
    assert M.stamp_s(M.time_msg(1797106822.7976556)) == pytest.approx(1797106822.7976556, abs=1e-6)


@needs_msgs
def test_image_messages_round_trip_and_input_checks() -> None:
    """mono8 / rgb8 / bgr8 become the same grey image, 16UC1 (mm) and 32FC1 (m) the same depth; a wrong size or
    encoding is a :class:`MalformedMessage` with its reason (the node drops and counts it)."""
    from bonnbot_opt.ros import messages as M

    rng = np.random.default_rng(2)
    rgb = rng.integers(0, 256, (36, 64, 3), dtype=np.uint8)
    grey = (0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2])
    t, g = M.grey_from_msg(M.image_msg(7.5, "camera", rgb, "rgb8"), 64, 36)
    assert t == 7.5 and g.dtype == np.uint8 and g.shape == (36, 64) and np.abs(g - grey).max() <= 1
    _, g2 = M.grey_from_msg(M.image_msg(0.0, "camera", rgb[..., ::-1], "bgr8"), 64, 36)
    np.testing.assert_array_equal(g2, g)
    _, g3 = M.grey_from_msg(M.image_msg(0.0, "camera", g, "mono8"), 64, 36)
    np.testing.assert_array_equal(g3, g)
    depth_mm = rng.integers(500, 900, (36, 64)).astype(np.uint16)
    np.testing.assert_array_equal(M.depth_from_msg(M.image_msg(0.0, "camera", depth_mm, "16UC1"), 64, 36)[1],
                                  depth_mm)
    metres = depth_mm.astype(np.float32) / 1000.0
    np.testing.assert_allclose(M.depth_from_msg(M.image_msg(0.0, "camera", metres, "32FC1"), 64, 36)[1], depth_mm,
                               atol=1)
    for bad, reason in ((lambda: M.grey_from_msg(M.image_msg(0.0, "c", g, "mono8"), 32, 36), "size"),
                        (lambda: M.grey_from_msg(M.image_msg(0.0, "c", depth_mm, "16UC1"), 64, 36), "encoding"),
                        (lambda: M.depth_from_msg(M.image_msg(0.0, "c", g, "mono8"), 64, 36), "encoding")):
        with pytest.raises(M.MalformedMessage) as exc:
            bad()
        assert exc.value.reason == reason
    short = M.image_msg(0.0, "c", g, "mono8")
    short.data = bytes(10)
    with pytest.raises(M.MalformedMessage, match="size"):
        M.grey_from_msg(short, 64, 36)


def test_vo_and_spray_frame_settings() -> None:
    """``[vo]`` and ``frames.spray``: defaults (no camera, spray in ``map``), the rules, and what they select."""
    c = ncfg.resolve("localization", {})
    assert not c.vo.enabled and c.frames.spray == "world" and c.frames.spray_topic == "odometry/filtered"
    c = ncfg.resolve("player", {"frames": {"spray": "odom"}, "vo": {"image_topic": "camera/image"}})
    assert c.frames.spray_frame == "odom" and c.frames.spray_topic == "odometry/local" and c.vo.enabled
    cam = c.vo.camera(rate_hz=15.0)
    assert (cam.width, cam.height, cam.mount_x) == (320, 180, 0.7) and cam.view_m[0] == pytest.approx(1.4)
    assert c.vo.vo_config().patches == 4
    for section, values, field in (
            ("frames", {"spray": "map"}, "frames.spray"), ("frames", {"odom": "map"}, "frames.odom"),
            ("vo", {"depth_topic": "camera/depth"}, "vo.depth_topic"),
            ("vo", {"image_topic": "a b"}, "vo.image_topic"), ("vo", {"width": 8}, "vo.width"),
            ("vo", {"patches": 1}, "vo.patches"), ("vo", {"sigma_xy_m": 0.0}, "vo.sigma_xy_m"),
            ("vo", {"timeout_s": 0.0}, "vo.timeout_s"), ("vo", {"max_delay_s": 2.0}, "vo.max_delay_s")):
        with pytest.raises(InvalidInputError) as exc:
            ncfg.resolve("localization", {section: values})
        assert exc.value.field == field, (values, exc.value)


def test_player_camera_images_give_the_true_motion() -> None:
    """The player's camera (:class:`~bonnbot_opt.ros.scenario.CameraSim`: the synthetic renderer under the player's
    true trajectory) at the ``[vo]`` defaults: the visual odometry of its frames is the true motion to about a
    millimetre per frame (summed over the run: < 0.5 % of the distance) and the covariance says so (mean NIS < 6
    for 3 dof)."""
    from bonnbot_opt.localization.visual_odometry import VisualOdometry, relative_motion

    c = ncfg.resolve("player", {"field": {"length": 1.0, "density": 20.0}, "vo": {"image_topic": "camera/image"}})
    scn = S.build(c.sim, c.tool, c.player, c.odometry_model, c.gnss_model)
    cam = c.vo.camera(rate_hz=float(c.sim.camera.frame_rate))
    sim = S.CameraSim(scn, cam)
    vo = VisualOdometry(cam, c.vo.vo_config())
    ts = np.arange(0, 31) / float(c.sim.camera.frame_rate)
    ms = [vo.step(*sim.render(float(t), k)) for k, t in enumerate(ts)]
    assert ms[0] is None and all(m is not None and m.ok for m in ms[1:])
    z = np.array([[m.dx, m.dy, m.dyaw] for m in ms[1:] if m is not None])
    true = relative_motion(scn.truth_pose(ts))[1:]
    e = z - true
    assert np.sqrt(np.mean(e[:, :2] ** 2)) < 0.0012 and np.sqrt(np.mean(e[:, 2] ** 2)) < 0.002, e
    travelled = float(np.sum(true[:, 0]))
    assert abs(float(np.sum(z[:, 0])) - travelled) < 0.005 * travelled
    R = np.array([m.R for m in ms[1:] if m is not None])
    nis = np.einsum("ij,ij->i", e, np.linalg.solve(R, e[..., None])[..., 0])
    assert float(np.mean(nis)) < 6.0, float(np.mean(nis))


@needs_msgs
def test_valve_schedule_points() -> None:
    from bonnbot_opt.ros import messages as M

    # valve 0 open now until 10.02; valve 1 from 10.5 to 10.511; valve 0 again back to back 11.0-11.01-11.02
    t, st = M.valve_states(2, [(0, 9.9, 10.02), (1, 10.5, 10.511), (0, 11.0, 11.01), (0, 11.01, 11.02),
                               (1, 8.0, 9.0)], now=10.0)
    np.testing.assert_allclose(t, [0.0, 0.02, 0.5, 0.511, 1.0, 1.02], atol=1e-9)
    np.testing.assert_array_equal(st, [[1, 0, 0, 0, 1, 0], [0, 0, 1, 0, 0, 0]])
    t, st = M.valve_states(3, [], now=1.0)
    assert t.tolist() == [0.0] and st.tolist() == [[0.0], [0.0], [0.0]]


# ---------------------------------------------------------------------------------------------------- scoring
def test_timeline_executes_replacing_messages() -> None:
    tl = S.Timeline()
    tl.add(10.0, np.array([0.0, 0.5, 0.6]), np.array([[0.0, 1.0, 0.0]]))  # spray planned at 10.5
    tl.add(10.3, np.array([0.0, 0.3, 0.31]), np.array([[0.0, 1.0, 0.0]]))  # re-timed: 10.6 (replaces it)
    tl.add(11.0, np.array([0.0]), np.array([[0.0]]))
    assert tl.rising_edges(1) == [(0, pytest.approx(10.6))]
    heads = S.Timeline()
    heads.add(0.0, np.array([0.0, 1.0]), np.array([[0.0, 1.0]]))
    heads.add(0.5, np.array([0.0, 1.0]), np.array([[0.2, 0.2]]))
    assert heads.value_at(0, 0.25, 9.0, interpolate=True) == pytest.approx(0.25)
    assert heads.value_at(0, 0.75, 9.0, interpolate=True) == pytest.approx(0.2)
    assert heads.value_at(0, -1.0, 9.0, interpolate=True) == 9.0


def _scenario(**over: object) -> tuple[ncfg.NodeConfig, S.Scenario]:
    items = ["model=kinematic", "field.length=2", "density=20"] + [f"{k}={v}" for k, v in over.items()]
    c = ncfg.with_overrides("player", ncfg.load("player"), items)
    return c, S.build(c.sim, c.tool, c.player, c.odometry_model, c.gnss_model)


def test_scenario_is_the_simulators_field_and_camera() -> None:
    from bonnbot_opt.sim.fields import make_field

    c, scn = _scenario()
    fld = make_field(c.sim.field, tuple(c.sim.platform.stroke), c.sim.run.seed)
    np.testing.assert_array_equal(scn.field.weeds, fld.weeds)
    released = np.concatenate([b for b in scn.batches if len(b)])
    assert sorted(released.tolist()) == np.nonzero(scn.detections.detected)[0].tolist()
    # the robot drives at constant speed through the lead-in; the first axis is at -gap at t = 0
    p0, p1 = scn.truth_pose(-1.0)[0], scn.truth_pose(0.0)[0]
    assert p1[0] - p0[0] == pytest.approx(0.5) and p1[0] + c.tool.x == pytest.approx(-c.sim.camera.gap)
    np.testing.assert_allclose(S.perceived(scn, released[:3], 0.0, None), scn.detections.xy[released[:3]])
    est = tuple(scn.truth_pose(0.0)[0].tolist())
    np.testing.assert_allclose(S.perceived(scn, released[:3], 0.0, est), scn.detections.xy[released[:3]], atol=1e-12)


@needs_msgs
@pytest.mark.parametrize("overruns", [False, True])
def test_adapter_on_a_simulated_clock_hits_like_the_simulator(overruns: bool) -> None:
    """The plug-in controller behind the adapter, fed the player's detections at the simulator's frame times with
    true poses: the executed sprays (scored as the player scores) hit what the plain simulator hits, and every
    commanded sample is inside the stroke and the limits and continuous (no jump a head could not make). With
    ``overruns`` (QP profiles, whose moves start late), every third cycle overruns its deadline (plan dropped, as on
    a starved machine): the commanded motion stays continuous — a dropped cycle's stale plan is not shown as
    motion (it was, before the adapter cut older profiles at the end of what was committed from them)."""
    import dataclasses

    from bonnbot_opt.ros import messages as M
    from bonnbot_opt.ros.adapter import ControllerAdapter
    from bonnbot_opt.sim.metrics import run_metrics
    from bonnbot_opt.sim.simulator import simulate

    c, scn = _scenario()
    cc = ncfg.with_overrides("controller", ncfg.load("controller"),
                             ["model=kinematic", f"controller.profile_method={'qp' if overruns else 'analytic'}"])

    class Clock:
        t = 0.0

        def __call__(self) -> float:
            return self.t

    clk = Clock()
    ad = ControllerAdapter(cc, None, clock=clk, period_s=1 / 15)
    ad.start()
    valves, heads = S.Timeline(), S.Timeline()
    normal = ad.ctl.config
    starved = dataclasses.replace(normal, deadline_s=1e-9)
    try:
        for k, tf in enumerate(scn.frame_times.tolist()):
            clk.t = tf
            if overruns:
                ad.ctl.config = starved if k % 3 == 2 else normal
            dets = S.perceived(scn, scn.batches[k], scn.capture_times[k], None) if len(scn.batches[k]) \
                else np.zeros((0, 2))
            ad.step(dets, tuple(scn.truth_pose(tf)[0].tolist()), 0.5, tf)
            t_rel, st = M.valve_states(ad.n, ad.sprays(tf), tf)
            valves.add(tf, t_rel, st)
            grid = np.arange(0.0, max(ad.horizon_end(tf) - tf, 0.0) + 0.02, 0.005)
            P, V, A = ad.sample(tf + grid)
            heads.add(tf, grid, P)
            assert P.min() >= 0.0 and P.max() <= 1.3
            assert np.abs(V).max() <= 5.0 * (1 + 1e-6) and np.abs(A).max() <= 10.0 * (1 + 1e-6)
            assert np.abs(np.diff(P, axis=1)).max() <= 5.0 * 0.005 + 1e-9  # no jumps
            prev = heads.messages[-2] if len(heads.messages) > 1 else None
            if prev is not None:  # the new message starts where the previous one said the heads are now
                before = np.array([np.interp(tf - prev[0], prev[1], prev[2][i]) for i in range(ad.n)])
                assert np.abs(before - P[:, 0]).max() < 1e-4  # (linear interpolation of 5 ms samples)
    finally:
        ad.shutdown()
    got = S.score(scn, valves, heads, 0.0)
    want = run_metrics(simulate(c.sim, scn.field))
    if overruns:
        assert got["hit"] >= want["hit"] - 0.2 * want["weeds"], (got, want["hit"])
    else:
        assert abs(got["hit"] - want["hit"]) <= 1, (got, want["hit"])


# -------------------------------------------------------------------------------------------------------- CLI
@pytest.mark.parametrize("argv, text", [
    (["ros", "controller", "--drives", "127.0.0.1:502"], "--drives: needs one HOST:PORT per head (4), got 1"),
    (["ros", "controller", "--drives", "localhost"], "--drives: item 1 'localhost' is not HOST:PORT"),
    (["ros", "controller", "--drives", "a:1,b:2,c:x,d:4"], "--drives: item 3 'c:x': port must be an integer"),
    (["ros", "controller", "--config", "/nonexistent.toml"], "config: file not found"),
    (["ros", "play-sim", "--set", "nokey=1"], "nokey: unknown config key"),
    (["ros", "play-sim", "--set", "platform.heads=0"], "platform.heads: must be an integer >= 1"),
    (["ros", "controller", "--valves", "17,27,22,23"], "--valves: expected gpio:PIN,...[,active-low]"),
    (["ros", "controller", "--valves", "gpio:17,27,22"], "--valves: needs one distinct GPIO pin per head (4)"),
    (["ros", "controller", "--valves", "gpio:17,27,22,x"], "--valves: item 4 'x': a pin must be an integer"),
    (["ros", "controller", "--valves", "gpio:17,27,22,40"], "--valves: item 4 '40': BCM pins are 0..27"),
])
def test_cli_input_errors_are_one_line(argv: list[str], text: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"bonnbot-opt: error: {text}"), err


def test_cli_config_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "bad.toml"
    f.write_text("[safety]\nodometry_timeout_s = -1\n")
    assert cli_main(["ros", "localization", "--config", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["bonnbot-opt: error: safety.odometry_timeout_s: must be > 0 s, got -1.0"]
    f.write_text("[platform]\nstroke = [0.2, 1.3]\n")
    assert cli_main(["ros", "controller", "--config", str(f), "--drives", "emulate"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bonnbot-opt: error: platform.stroke: drives count from 0"), err


def test_gpio_valves_need_gpiozero_and_drive_the_pins(monkeypatch: pytest.MonkeyPatch,
                                                      capsys: pytest.CaptureFixture[str],
                                                      request: pytest.FixtureRequest) -> None:
    """``--valves gpio:…`` without gpiozero: one line, exit 2. With it (a stand-in module here), the adapter's valve
    bank switches those pins and closes them at shutdown."""
    import sys

    from bonnbot_opt.commands.ros import parse_valves
    from bonnbot_opt.hardware.valves import GpioValveBank
    from bonnbot_opt.ros.adapter import ControllerAdapter

    monkeypatch.setitem(sys.modules, "gpiozero", None)  # import gpiozero → ImportError
    assert cli_main(["ros", "controller", "--valves", "gpio:17,27,22,23"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["bonnbot-opt: error: --valves: GPIO valves need gpiozero, which is not installed "
                   "(pip install 'bonnbot-opt[gpio]')"]
    calls = request.getfixturevalue("fake_gpiozero")  # now the stand-in module, after the missing one above
    assert parse_valves("gpio:17,27,22,23,active-low", 4) == ([17, 27, 22, 23], False)
    cc = ncfg.with_overrides("controller", ncfg.load("controller"), ["model=kinematic"])
    ad = ControllerAdapter(cc, None, valves=([17, 27, 22, 23], False))
    try:
        assert isinstance(ad.valves, GpioValveBank)
        assert [d.active_high for d in ad.valves._devices] == [False] * 4
        ad.valves.open(2)
    finally:
        ad.shutdown()
    assert calls[0] == (22, "on") and (22, "off") in calls
    assert sorted(p for p, what in calls if what == "close") == [17, 22, 23, 27]


def test_the_simulator_through_a_pose_estimate() -> None:
    """``localized_detections``: with the true pose as the estimate the simulator hits exactly what it hits plain;
    a constant offset of the estimate cancels (the same estimate places the weeds and aims the sprays); an offset
    that appears between detection and spray moves every spray by it and loses weeds. The crop keep-out is off:
    the crops stay at their true places while the estimate moves the weeds, so it would drop other targets."""
    from bonnbot_opt.sim.metrics import run_metrics
    from bonnbot_opt.sim.simulator import simulate

    c, scn = _scenario(**{"platform.crop_keepout": "false"})
    t = scn.odometry.t
    truth = [tuple(p) for p in scn.truth_pose(t).tolist()]
    plain = run_metrics(simulate(c.sim, scn.field))["hit"]
    assert run_metrics(simulate(c.sim, scn.field, det=S.localized_detections(scn, t, truth)))["hit"] == plain
    shifted = [(x + 0.03, y, yaw) for x, y, yaw in truth]
    assert run_metrics(simulate(c.sim, scn.field, det=S.localized_detections(scn, t, shifted)))["hit"] == plain
    jump = [(x + (0.03 if tt > 0.0 else 0.0), y, yaw) for tt, (x, y, yaw) in zip(t.tolist(), truth, strict=True)]
    worse = run_metrics(simulate(c.sim, scn.field, det=S.localized_detections(scn, t, jump)))["hit"]
    assert worse < plain - 5, (worse, plain)


@pytest.mark.parametrize("name", ["controller.yaml", "localization.yaml", "bringup.yaml"])
def test_example_parameter_files_are_valid_for_their_nodes(name: str) -> None:
    """Every example YAML (examples/ros/) resolves through the nodes' own rules: keys known, values valid."""
    import yaml

    from bonnbot_opt.ros import node_config as ncfg

    data = yaml.safe_load((Path(__file__).resolve().parents[2] / "examples" / "ros" / name).read_text())
    used = 0
    for node in ("controller", "localization", "player", "detector"):
        flat: dict[str, object] = {}
        for section in ("/**", node):
            flat.update(ncfg.flatten(data.get(section, {}).get("ros__parameters", {})))
        owned = rcfg.NODE_SECTIONS[node]
        mine = {k: v for k, v in flat.items() if k.split(".", 1)[0] in owned}
        base = ncfg.load(node)
        assert not ncfg.unknown_overrides(node, list(mine), set(base.flat())), mine
        cfg = ncfg.from_parameters(node, base, mine)
        assert all(cfg.flat()[k] == v for k, v in mine.items())
        used += len(mine)
    assert used > 5


def test_controller_section_is_derived_from_controller_config_and_checked_by_its_rules() -> None:
    """[controller] = ControllerConfig's fields (names, defaults) but the platform's, plus the node's own keys; a
    bad value fails with the core's rule under ``controller.key``; the adapter's ControllerConfig carries each."""
    import dataclasses

    from bonnbot_opt.control.controller import ControllerConfig
    from bonnbot_opt.ros import node_config as ncfg
    from bonnbot_opt.ros.adapter import ControllerAdapter

    core = {f.name: f.default for f in dataclasses.fields(ControllerConfig) if f.name not in
            rcfg.CONTROLLER_FROM_PLATFORM}
    settings = {f.name: f.default for f in dataclasses.fields(rcfg.ControllerSettings)}
    assert set(settings) == set(core) | set(rcfg.CONTROLLER_NODE_KEYS)
    assert all(settings[k] == (v if k != "solver" else "") for k, v in core.items())
    with pytest.raises(InvalidInputError, match=r"^controller\.retime_margin_s: must be in \[0, 0\.5\] s"):
        ncfg.resolve("controller", {"controller": {"retime_margin_s": 0.7}})
    with pytest.raises(InvalidInputError, match=r"^controller\.deadline_s: must be shorter than commit_horizon_s"):
        ncfg.resolve("controller", {"controller": {"deadline_s": 0.2}})
    cfg = ncfg.resolve("controller", {"controller": {"merge_radius": 0.03, "csp_start_tolerance_m": 0.02,
                                                     "solver": "flow"}})  # the old name still read
    ad = ControllerAdapter(cfg)
    try:
        for k in core:
            want = getattr(cfg.controller, k)
            assert getattr(ad.config, k) == (want or None if k == "solver" else want), k
        assert ad.config.merge_radius_m == 0.03 and ad.config.solver == "flow"
    finally:
        ad.shutdown()


def test_twist_covariance_comes_from_the_filter() -> None:
    """The published twist variance grows with the scale's variance and the odometry noise model, and falls with
    a longer increment; not a constant."""
    from bonnbot_opt.localization.ekf import EkfConfig
    from bonnbot_opt.ros.localization_node import twist_variance

    cfg = EkfConfig()
    v0, w0 = twist_variance(cfg, 1.0, 0.0, 0.01, 0.02)
    v1, _ = twist_variance(cfg, 1.0, 0.01, 0.01, 0.02)
    sd = cfg.sigma_ds_frac * 0.01 + cfg.sigma_ds_min
    assert v0 == pytest.approx((sd / 0.02) ** 2) and v1 == pytest.approx(v0 + 0.25 * 0.01)
    assert w0 == pytest.approx(cfg.sigma_dtheta ** 2 / 0.02)
    assert twist_variance(cfg, 1.0, 0.0, 0.02, 0.04)[1] < w0


def test_valves_section_reaches_the_controller_valve_bank(tmp_path: Path) -> None:
    """[valves] (TOML and ROS parameters) is the controller's ValveConfig: the adapter's bank compensates each
    valve's calibrated delay; a bad value is refused in one line naming the key (issue 25)."""
    from bonnbot_opt.ros import node_config as ncfg
    from bonnbot_opt.ros.adapter import ControllerAdapter

    toml = tmp_path / "robot.toml"
    toml.write_text("[valves]\nopen_delay_s = [0.011, 0.011, 0.016, 0.011]\nclose_delay_s = [0, 0, 0.004, 0]\n"
                    "gpio_pins = [5, 6, 13, 19]\n", encoding="utf-8")
    base = ncfg.load("controller", toml)
    assert base.valves.valve_config().gpio_pins == (5, 6, 13, 19)
    cfg = ncfg.from_parameters("controller", base, {"valves.gpio_pins": [], "valves.open_delay_s":
                                                    [0.011, 0.02, 0.016, 0.011]})
    ad = ControllerAdapter(cfg)
    try:
        assert ad.valves.open_delays == (0.011, 0.02, 0.016, 0.011)
        assert ad.valves.close_delays == (0.0, 0.0, 0.004, 0.0)
        assert ad.ctl.valves.open_delay(1) == 0.02  # what the controller's crop check and re-timing read
    finally:
        ad.shutdown()
    with pytest.raises(InvalidInputError, match=r"^valves\.open_delay_s\[1\]: must be a delay in \[0, 1\] s"):
        ncfg.from_parameters("controller", base, {"valves.open_delay_s": [0.011, -0.01, 0.016, 0.011]})
    with pytest.raises(InvalidInputError, match=r"^valves\.close_delay_s: must be a list"):
        ncfg.resolve("controller", {"valves": {"close_delay_s": 0.004}})
    short = ncfg.resolve("controller", {"valves": {"open_delay_s": [0.011, 0.011, 0.011]}})
    with pytest.raises(InvalidInputError, match=r"^valves\.open_delay_s: needs one delay per valve \(4\)"):
        ControllerAdapter(short)


@needs_msgs
def test_adapter_pulses_are_every_open_and_every_skip_at_the_nozzle() -> None:
    """The controller node's as-applied rows (``ControllerAdapter.pulses``, issue 25) on a simulated clock with true
    poses: one commanded row per open the bank issued, each over the target it names (its ticket's); the opens refused
    while the valves were held are rows with the bank's reason; the committed pulses a trip cancelled are rows with
    the trip's reason; rows in time order, lat/lon through the datum back within 1 mm."""
    from bonnbot_opt.localization.nmea import LocalTangentPlane
    from bonnbot_opt.ros.adapter import ControllerAdapter

    c, scn = _scenario()
    cc = ncfg.with_overrides("controller", ncfg.load("controller"), ["model=kinematic",
                                                                    "controller.profile_method=analytic"])

    class Clock:
        t = 0.0

        def __call__(self) -> float:
            return self.t

    clk = Clock()
    ad = ControllerAdapter(cc, None, clock=clk, period_s=1 / 15)
    ad.start()
    datum = LocalTangentPlane()
    frames = scn.frame_times.tolist()
    t_hold, t_trip = frames[len(frames) // 3], frames[2 * len(frames) // 3]
    rows: list[dict[str, object]] = []
    seen: dict[object, tuple[float, float]] = {}
    lane = tuple(scn.truth_pose(frames[0])[0].tolist())

    def pose_at(t: float) -> tuple[float, float, float]:
        return tuple(scn.truth_pose(t)[0].tolist())  # type: ignore[return-value]

    try:
        for k, tf in enumerate(frames):
            while clk.t < tf:  # the bank's commands at their 1 ms ticks
                clk.t = min(tf, round(clk.t + 0.001, 9))
                ad.valves.run_pending(clk.t)
            if abs(tf - t_hold) < 1e-9:
                ad.valves.inhibit("test hold")
            if tf >= t_hold + 0.4 and ad.valves.inhibited is not None:
                ad.valves.release()
            if abs(tf - t_trip) < 1e-9:
                ad.trip("test trip", tf)
            if ad.running:
                dets = S.perceived(scn, scn.batches[k], scn.capture_times[k], None) if len(scn.batches[k]) \
                    else np.zeros((0, 2))
                ad.step(dets, pose_at(tf), 0.5, tf)
            rows += ad.pulses(pose_at, lane, datum)
            seen.update({tid: (rec.x, rec.y) for tid, rec in ad.ctl.targets.items()})  # the map forgets behind
        bank = ad.valves
        on = [r for r in rows if r["commanded"]]
        held = [r for r in rows if str(r["skip_reason"]).startswith("valves held: test hold")]
        cancelled = [r for r in rows if str(r["skip_reason"]).startswith("cancelled by a trip")]
        assert len(on) == len(bank.opened) > 10 and len(held) == len(bank.refused) >= 1 and len(cancelled) >= 1
        assert len(rows) == len(on) + len(held) + len(cancelled)
        r_fp = float(c.sim.platform.footprint) / 2
        worst = 0.0
        for r in on + held:
            (tid,) = r["targets"]  # type: ignore[misc]
            tx, ty = seen[f"t{tid}"]
            d = math.hypot(tx - r["x_world_m"], ty - r["y_world_m"])  # type: ignore[operator]
            assert d <= r_fp, (r, tx, ty)
            worst = max(worst, d)
        print(f"pulses: {len(on)} commanded, {len(held)} held, {len(cancelled)} cancelled; worst {worst * 1e3:.2f} mm")
        assert [r["t_s"] for r in rows] == sorted(r["t_s"] for r in rows)  # type: ignore[type-var]
        e, n, _ = datum.to_enu(np.array([r["lat_deg"] for r in rows]), np.array([r["lon_deg"] for r in rows]))
        assert np.hypot(e - [r["x_world_m"] for r in rows], n - [r["y_world_m"] for r in rows]).max() < 1e-3
    finally:
        ad.shutdown()
