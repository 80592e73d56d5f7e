"""``ros controller|localization|detector|play-sim|bringup``: the ROS 2 nodes (needs the ``[ros]`` extra).

Everything after ``--ros-args`` goes to rclpy unchanged (``--params-file FILE.yaml``, ``-p name:=value``,
``-r from:=to``, ``__node:=name``). ``--config FILE.toml`` gives the defaults the ROS parameters start from.
rclpy is imported only when a node actually starts, so ``--help`` and the rest of the CLI work without ROS.
"""

from __future__ import annotations

import argparse

from bonnbot_opt.commands._common import output_file, output_path
from bonnbot_opt.errors import InvalidInputError


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    r = sub.add_parser("ros", help="ROS 2 nodes: controller, localization, detector, play-sim, bringup",
                       description="The intervention controller and the localisation EKF as ROS 2 nodes, and a "
                                   "simulation player. ROS arguments follow --ros-args.")
    rs = r.add_subparsers(dest="ros_command", metavar="NODE", parser_class=type(r))

    c = rs.add_parser("controller", help="the intervention controller node",
                      description="Subscribes weeds (PoseArray, world frame) and odometry/filtered; publishes "
                                  "tool/trajectory, tool/valves, diagnostics and markers.")
    _common(c)
    c.add_argument("--drives", default=None, metavar="emulate|HOST:PORT,...",
                   help="also drive dryve D1 axes: 'emulate' (emulated axes on 127.0.0.1) or one HOST:PORT per head")
    c.add_argument("--valves", default=None, metavar="gpio:PIN,...[,active-low]",
                   help="also switch the spray valves on Raspberry Pi GPIO pins (BCM numbers, one per head; needs "
                        "gpiozero: pip install 'bonnbot-opt[gpio]'); default: a simulated bank")
    c.set_defaults(func=_controller)

    lo = rs.add_parser("localization", help="the EKF localisation node (odometry/filtered like robot_localization)",
                       description="Subscribes gnss/fix (NavSatFix), gnss/heading (Imu orientation; Float64 yaw "
                                   "with -p gnss.heading_type:=float64) and wheel/odometry; publishes "
                                   "odometry/filtered with covariance.")
    _common(lo)
    lo.set_defaults(func=_localization)

    de = rs.add_parser("detector", help="the weed detector node (camera images + odometry -> weeds)",
                       description="Subscribes the nadir camera's RGB images (detector.image_topic, rgb8/bgr8 "
                                   "640x360) and odometry (detector.odometry_topic, default odometry/local); runs "
                                   "the detector (-p detector.name:=stems|exg|fcn, default stems) and the DR "
                                   "tracker; publishes each weed when its track ends on weeds (PoseArray, in the "
                                   "odometry's frame) and /diagnostics.")
    _common(de)
    de.set_defaults(func=_detector)

    aa = rs.add_parser("as-applied", help="write the controller's as_applied topic to a GeoJSON/Parquet file",
                       description="Subscribes as_applied (std_msgs/String JSON, one valve pulse each, from the "
                                   "controller node) and writes the as-applied record (the columns of run "
                                   "--as-applied) to --output, every --flush seconds and at shutdown.")
    _common(aa)
    aa.add_argument("--output", required=True, type=output_path, metavar="FILE",
                    help="the record: .geojson/.json (a Point feature per pulse) or .parquet")
    aa.add_argument("--flush", type=float, default=5.0, metavar="S",
                    help="rewrite the file every S seconds while pulses come in (default 5; 0: only at shutdown)")
    aa.set_defaults(func=_as_applied)

    p = rs.add_parser("play-sim", help="play a simulated field on the nodes' topics and score the sprays",
                      description="Publishes a simulated field's detections, wheel odometry and GNSS at real rate; "
                                  "prints the hit rate of what the controller sprayed as JSON.")
    _common(p)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key (section.key or a bare key unique to one section); repeatable")
    p.add_argument("--report", default=None, type=output_file, help="also write the JSON report to this file")
    p.add_argument("--compare", action="store_true", help="also run the plain simulator on the same field")
    p.add_argument("--record", default=None, metavar="BAG",
                   help="record the run (inputs and the nodes' outputs) as a rosbag2 folder with MCAP storage")
    p.add_argument("--replay", default=None, metavar="BAG",
                   help="play a bag recorded with --record into the nodes (its field and config) instead of a new run")
    p.add_argument("--lossy", default=None, metavar="loss=P,dup=P,reorder=P,delay=LO-HI[,seed=N]",
                   help="a lossy network on the nodes' inputs and the controller's pose (relayed to lossy/TOPIC; "
                        "DESIGN §17.3); the report adds the links' counters and checks")
    p.set_defaults(func=_play)
    b = rs.add_parser("bringup", help="start the localization and controller nodes (and the player) together",
                      description="Starts the localization and controller nodes as child processes with the same "
                                  "--config and parameter files (each node reads its own section of the YAML and "
                                  "/**), optionally the simulation player; Ctrl-C stops the controller first "
                                  "(valves closed), then the others. Example YAMLs: examples/ros/.")
    b.add_argument("--config", default=None, help="platform TOML file for every node")
    b.add_argument("--params", action="append", default=[], metavar="FILE.yaml",
                   help="ROS parameter file for every node (--params-file); repeatable")
    b.add_argument("--player", action="store_true", help="also play a simulated field (ends when it is done)")
    b.add_argument("--detector", action="store_true",
                   help="also start the detector node (weeds from the camera's images instead of another source)")
    b.add_argument("--report", default=None, type=output_file,
                   help="with --player: write its JSON report to this file")
    b.add_argument("--drives", default=None, metavar="emulate|HOST:PORT,...", help="the controller's --drives")
    b.add_argument("--valves", default=None, metavar="gpio:PIN,...[,active-low]", help="the controller's --valves")
    b.add_argument("--as-applied", default=None, type=output_path, metavar="FILE",
                   help="also start the as-applied writer (ros as-applied --output FILE): every valve pulse the "
                        "controller commanded or skipped, .geojson or .parquet; started before the controller, "
                        "stopped after it")
    b.add_argument("--lossy", default=None, metavar="loss=P,dup=P,reorder=P,delay=LO-HI[,seed=N]",
                   help="with --player: its --lossy, the controller's pose remapped to the relay")
    b.add_argument("--compare-clean", action="store_true",
                   help="with --lossy: first the same run without it (fresh nodes); the report gives both hits")
    b.add_argument("--grace", type=float, default=15.0, metavar="S",
                   help="how long each node may take to stop before it is killed (s, default 15)")
    b.add_argument("--ros-args", dest="ros_args", nargs=argparse.REMAINDER, default=None,
                   help="more ROS arguments for every node (e.g. -p name:=value, -r from:=to)")
    b.set_defaults(func=_bringup)
    def _usage(_args: argparse.Namespace) -> int:
        r.print_help()
        return 2

    r.set_defaults(func=_usage)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None, help="platform TOML file (sections: see bonnbot_opt.ros.config)")
    p.add_argument("--ros-args", dest="ros_args", nargs=argparse.REMAINDER, default=None,
                   help="everything after this goes to ROS (e.g. --params-file FILE.yaml, -p name:=value)")


def _require_ros() -> None:
    from bonnbot_opt.ros import ros_available

    if not ros_available():
        raise InvalidInputError("ros", "rclpy and the ROS 2 message packages are not installed "
                                       "(pip install 'bonnbot-opt[ros]')")


def parse_drives(text: str | None, heads: int) -> list[tuple[str, int]] | str | None:
    """``None``, ``"emulate"`` or ``[(host, port), …]`` (one per head) from ``--drives``."""
    if text is None:
        return None
    text = text.strip()
    if text == "emulate":
        return "emulate"
    out: list[tuple[str, int]] = []
    for k, item in enumerate(text.split(",")):
        host, sep, port = item.strip().rpartition(":")
        if not sep or not host:
            raise InvalidInputError("--drives", f"item {k + 1} {item!r} is not HOST:PORT (or use 'emulate')")
        try:
            p = int(port)
        except ValueError:
            raise InvalidInputError("--drives", f"item {k + 1} {item!r}: port must be an integer") from None
        if not 0 < p < 65536:
            raise InvalidInputError("--drives", f"item {k + 1} {item!r}: port must be in 1..65535")
        out.append((host.strip("[]"), p))
    if len(out) != heads:
        raise InvalidInputError("--drives", f"needs one HOST:PORT per head ({heads}), got {len(out)}")
    return out


def parse_valves(text: str | None, heads: int) -> tuple[list[int], bool] | None:
    """``None`` or ``(pins, active_high)`` from ``--valves gpio:PIN,...[,active-low]`` (one BCM pin per head)."""
    if text is None:
        return None
    kind, sep, rest = text.strip().partition(":")
    if kind != "gpio" or not sep:
        raise InvalidInputError("--valves", f"expected gpio:PIN,...[,active-low], got {text!r}")
    items = [s.strip() for s in rest.split(",") if s.strip()]
    active_high = True
    if items and items[-1] in ("active-low", "active-high"):
        active_high = items.pop() == "active-high"
    pins: list[int] = []
    for k, item in enumerate(items):
        try:
            pin = int(item)
        except ValueError:
            raise InvalidInputError("--valves", f"item {k + 1} {item!r}: a pin must be an integer") from None
        if not 0 <= pin <= 27:
            raise InvalidInputError("--valves", f"item {k + 1} {item!r}: BCM pins are 0..27")
        pins.append(pin)
    if len(pins) != heads or len(set(pins)) != len(pins):
        raise InvalidInputError("--valves", f"needs one distinct GPIO pin per head ({heads}), got {items}")
    try:
        import gpiozero  # noqa: F401 - only to say now, in one line, that it is missing
    except ImportError:
        raise InvalidInputError("--valves", "GPIO valves need gpiozero, which is not installed "
                                            "(pip install 'bonnbot-opt[gpio]')") from None
    return pins, active_high


def _controller(args: argparse.Namespace) -> int:
    from bonnbot_opt.ros import node_config as ncfg

    base = ncfg.load("controller", args.config)
    assert base.sim is not None  # the controller's config always has the platform sections
    drives = parse_drives(args.drives, int(base.sim.platform.heads))
    valves = parse_valves(args.valves, int(base.sim.platform.heads))
    from bonnbot_opt.hardware.valves import DEFAULT_OPEN_LATENCY_S, per_valve_delays

    vc = base.valves.valve_config()  # one delay per head (checked again after the ROS parameters: the adapter)
    per_valve_delays(vc.open_delay_s, int(base.sim.platform.heads), DEFAULT_OPEN_LATENCY_S, "valves.open_delay_s")
    per_valve_delays(vc.close_delay_s, int(base.sim.platform.heads), 0.0, "valves.close_delay_s")
    lo = float(base.sim.platform.stroke[0])
    if drives is not None and lo != 0.0:  # checked again after the ROS parameters (the adapter)
        raise InvalidInputError("platform.stroke", f"drives count from 0: with --drives the stroke must start at 0, "
                                                   f"got [{lo}, {base.sim.platform.stroke[1]}]")
    _require_ros()
    from bonnbot_opt.ros import controller_node

    return controller_node.main(base, args.ros_args, drives=drives, valves=valves)


def _localization(args: argparse.Namespace) -> int:
    from bonnbot_opt.ros import node_config as ncfg

    base = ncfg.load("localization", args.config)
    _require_ros()
    from bonnbot_opt.ros import localization_node

    return localization_node.main(base, args.ros_args)


def _detector(args: argparse.Namespace) -> int:
    from bonnbot_opt.ros import node_config as ncfg

    base = ncfg.load("detector", args.config)
    _require_ros()
    from bonnbot_opt.ros import detector_node

    return detector_node.main(base, args.ros_args)


def _check_as_applied(path: object, flag: str) -> None:
    from pathlib import Path

    from bonnbot_opt.sim.as_applied import FORMATS

    if Path(str(path)).suffix.lower() not in FORMATS:
        raise InvalidInputError(flag, f"must end in {', '.join(FORMATS)}, got {str(path)!r}")


def _as_applied(args: argparse.Namespace) -> int:
    from bonnbot_opt.validation import number

    _check_as_applied(args.output, "--output")
    number(args.flush, "--flush", lo=0.0, hi=3600.0, unit="s")
    if args.config is not None:
        from bonnbot_opt.ros import node_config as ncfg

        ncfg.load("controller", args.config)  # the same file as the controller's: checked, nothing taken from it
    _require_ros()
    from bonnbot_opt.ros import as_applied_node

    return as_applied_node.main(args.output, args.ros_args, float(args.flush))


def _play(args: argparse.Namespace) -> int:
    from bonnbot_opt.ros import config as rcfg
    from bonnbot_opt.ros import node_config as ncfg

    replay = None
    if args.record is not None:
        from bonnbot_opt.ros.recording import check_new_bag

        check_new_bag(args.record)
    if args.replay is not None:
        if args.config is not None or args.set:
            raise InvalidInputError("--replay", "takes the field and config from the bag: drop --config and --set")
        from bonnbot_opt.ros.recording import read_bag

        replay = read_bag(args.replay)
        base = ncfg.resolve("player", {k: v for k, v in replay.node_config().items()
                                        if k in rcfg.NODE_SECTIONS["player"]})
        if "bonnbot.t0_clock" not in replay.custom:
            raise InvalidInputError("--replay", f"{args.replay} has no bonnbot.t0_clock (recording cut short?)")
    else:
        base = ncfg.load("player", args.config)
        if args.set:
            base = ncfg.with_overrides("player", base, args.set)
    lossy = None
    if args.lossy is not None:
        from bonnbot_opt.ros.lossy_link import parse_spec

        lossy = parse_spec(args.lossy)
    _require_ros()
    from bonnbot_opt.ros import player

    return player.main(base, args.ros_args, report=args.report, compare=args.compare, record=args.record,
                       replay=replay, lossy=lossy)


def _bringup(args: argparse.Namespace) -> int:
    import logging
    import subprocess
    from pathlib import Path

    from bonnbot_opt.ros import bringup
    from bonnbot_opt.ros import node_config as ncfg

    if args.detector and args.player:
        raise InvalidInputError("--detector", "the player publishes the simulator's weeds itself and no RGB images: "
                                              "use --detector with a camera, --player without it")
    nodes = ["localization", "controller"] + (["detector"] if args.detector else []) + \
        (["player"] if args.player else []) + (["as_applied"] if args.as_applied is not None else [])
    for name in nodes:  # every node's TOML view checked here, in one line, before anything starts
        if name != "as_applied":
            ncfg.load(name, args.config)
    if args.as_applied is not None:
        _check_as_applied(args.as_applied, "--as-applied")
    for p in args.params:
        if not Path(p).is_file():
            raise InvalidInputError("--params", f"no such file: {p}")
    if args.report is not None and not args.player:
        raise InvalidInputError("--report", "needs --player")
    if args.lossy is not None:
        from bonnbot_opt.ros.lossy_link import parse_spec

        parse_spec(args.lossy)
        if not args.player:
            raise InvalidInputError("--lossy", "needs --player (the player runs the lossy links)")
    if args.compare_clean and args.lossy is None:
        raise InvalidInputError("--compare-clean", "needs --lossy")
    if args.compare_clean and args.as_applied is not None:
        raise InvalidInputError("--compare-clean", "plays the field twice: --as-applied would keep only the second "
                                                   "run's pulses; record one run at a time")
    if not (args.grace > 0):
        raise InvalidInputError("--grace", f"must be > 0 s, got {args.grace}")
    _require_ros()
    extra: dict[str, list[str]] = {"controller": [], "player": []}
    if args.as_applied is not None:
        extra["as_applied"] = ["--output", str(args.as_applied)]
    if args.drives is not None:
        extra["controller"] += ["--drives", args.drives]
    if args.valves is not None:
        extra["controller"] += ["--valves", args.valves]
    if args.report is not None:
        extra["player"] += ["--report", args.report]
    logging.getLogger(bringup.__name__).setLevel(logging.INFO)
    ros_args = list(args.ros_args or [])
    if args.lossy is not None:
        from bonnbot_opt.ros import lossy_link

        topic = ncfg.load("controller", args.config).frames.spray_topic
        rc, rep = lossy_link.run_bringup(
            lambda lossy, report: bringup.Bringup(
                nodes=nodes, config=args.config, params=list(args.params), extra={**extra, "player": [
                    *lossy, "--report", report]}, ros_args=ros_args + lossy_link.relay_remap(topic) * bool(lossy),
                grace_s=float(args.grace), stdout=subprocess.DEVNULL),
            args.lossy, args.compare_clean)
        if rep is not None:
            import json

            from bonnbot_opt.io import write_text_atomic

            text = json.dumps(rep, indent=2, allow_nan=False)
            print(text, flush=True)
            if args.report is not None:
                write_text_atomic(args.report, text + "\n")
        return rc
    b = bringup.Bringup(nodes=nodes, config=args.config, params=list(args.params), extra=extra,
                        ros_args=ros_args, grace_s=float(args.grace))
    return bringup.run(b)
