"""Configuration of the ROS nodes: the platform TOML config, mirrored as ROS parameters (no ROS import).

One TOML file can configure every node. Its sections are the simulator's (``[platform]``, ``[camera]``,
``[field]``, ``[run]``; see :mod:`bonnbot_opt.sim.platform`) and the ROS nodes' own:

=================  ======================================================================================
``[tool]``         :class:`ToolMount` — where the tool sits on ``base_link``
``[frames]``       :class:`Frames` — frame ids
``[safety]``       :class:`Safety` — stale-odometry timeout, drive checks
``[controller]``   :class:`~bonnbot_opt.ros.controller_settings.ControllerSettings` — the plug-in controller's
                   options, cycle rate, sampling
``[ekf]``          :class:`EkfSettings` — the EKF's noise model (:class:`~bonnbot_opt.localization.ekf.EkfConfig`)
``[gnss]``         :class:`GnssSettings` — datum of the local tangent plane, heading message type, antenna lever
                   arm and heading offset
``[localization]`` :class:`LocalizationSettings` — the localisation node's output rate
``[vo]``           :class:`VoSettings` — the camera's image topics and model for visual odometry
``[detector]``     :class:`DetectorSettings` — the detector node: detector, camera topic and model, tracking
``[player]``       :class:`PlayerSettings` — rates and options of the simulation player
``[valves]``       :class:`ValveSettings` — per-valve calibrated open/close delays, GPIO pins (the controller)
``[odometry_model]`` / ``[gnss_model]``  the player's sensor error models (:mod:`bonnbot_opt.localization.sensors`)
=================  ======================================================================================

Each node declares one ROS parameter per key of the sections it uses, named ``section.key``
(``platform.heads``, ``safety.odometry_timeout_s``), with the TOML value (or the default) as its default, so
``--ros-args --params-file FILE.yaml`` and ``-p section.key:=value`` override it (nested YAML maps give the
dotted names). Precedence: defaults < ``--config`` TOML < ROS parameters. A parameter override whose section
the node owns but whose key it does not know is an error (a typo must not pass silently); other prefixes are
ignored so that one params file (``/**:``) can serve every node.

A section's keys, defaults and rules are declared once, here (the tables below say which node owns which); every
node, the player and the CLI resolve their configuration through :mod:`bonnbot_opt.ros.node_config`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from bonnbot_opt import platform_facts as facts
from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.localization.ekf import EkfConfig
from bonnbot_opt.localization.nmea import CKA_ALT, CKA_LAT, CKA_LON
from bonnbot_opt.localization.sensors import GnssConfig, OdometryConfig
from bonnbot_opt.ros.controller_settings import CONTROLLER_FROM_PLATFORM as CONTROLLER_FROM_PLATFORM
from bonnbot_opt.ros.controller_settings import CONTROLLER_NODE_KEYS as CONTROLLER_NODE_KEYS
from bonnbot_opt.ros.controller_settings import CONTROLLER_RENAMED, ControllerSettings
from bonnbot_opt.validation import choice, number

SIM_SECTIONS = ("platform", "camera", "field", "run")
#: Event-driven diagnostics (a dropped message, a hold) come at most this often (s) on top of the periodic ones,
#: so that a flood of malformed messages cannot flood ``/diagnostics``.
DIAGNOSTICS_MIN_INTERVAL_S = 0.2


def _frame_id(value: Any, name: str) -> str:
    if not isinstance(value, str) or not value or any(c.isspace() for c in value):
        raise InvalidInputError(name, f"must be a non-empty frame id without spaces, got {value!r}")
    return value


@dataclass(frozen=True)
class ToolMount:
    """The tool on ``base_link`` (m): the first axis at ``x``; stroke coordinate 0 at ``base_link`` ``y``."""

    x: float = facts.TOOL_X
    y: float = facts.TOOL_Y0

    def validate(self) -> ToolMount:
        number(self.x, "tool.x", unit="m")
        number(self.y, "tool.y", unit="m")
        return self


@dataclass(frozen=True)
class Frames:
    """Frame ids (REP 105): ``world`` (``map``: ``odometry/filtered``, with GNSS), ``odom`` (wheel odometry and
    ``odometry/local``, the wheels + camera estimate: continuous, no GNSS), ``base`` (the robot); and ``spray``,
    which of the two (``world`` or ``odom``) the controller takes weeds and the robot's pose in and the player
    places detections in: ``odom`` takes the pose from ``odometry/local`` — a weed carried by the camera's own
    motion, not through a pose that jumps with each GNSS fix (DESIGN §8, §12) —, ``world`` from
    ``odometry/filtered``."""

    world: str = "map"
    odom: str = "odom"
    base: str = "base_link"
    spray: str = "world"

    def validate(self) -> Frames:
        for k in ("world", "odom", "base"):
            _frame_id(getattr(self, k), f"frames.{k}")
        if self.world == self.odom:
            raise InvalidInputError("frames.odom", f"must differ from frames.world ({self.world!r})")
        choice(self.spray, "frames.spray", ("world", "odom"))
        return self

    @property
    def spray_frame(self) -> str:
        """The frame id weeds are placed and sprayed in."""
        return self.odom if self.spray == "odom" else self.world

    @property
    def spray_topic(self) -> str:
        """The pose topic of :attr:`spray_frame`: ``odometry/local`` (odom) or ``odometry/filtered`` (world)."""
        return "odometry/local" if self.spray == "odom" else "odometry/filtered"


def _check_nadir_camera(s: Any, section: str) -> None:
    """The nadir camera's geometry keys (``view_width_m``, ``height_m``, ``mount_x``, ``mount_y``, m) of a section
    that describes one (``vo``, ``detector``), each named ``section.key``."""
    number(s.view_width_m, f"{section}.view_width_m", lo=0.0, strict=True, hi=20.0, unit="m")
    number(s.height_m, f"{section}.height_m", lo=0.0, strict=True, hi=10.0, unit="m")
    number(s.mount_x, f"{section}.mount_x", lo=-10.0, hi=10.0, unit="m")
    number(s.mount_y, f"{section}.mount_y", lo=-10.0, hi=10.0, unit="m")


def _nadir_camera(s: Any, rate_hz: float = facts.CAMERA_RATE_HZ) -> Any:
    """The D455-model :class:`~bonnbot_opt.perception.camera.PinholeCamera` of such a section's keys."""
    from bonnbot_opt.perception.camera import PinholeCamera

    cam = PinholeCamera.d455(s.width, s.height, view_width_m=s.view_width_m, height_m=s.height_m,
                             mount_x=s.mount_x, rate_hz=rate_hz)
    return dataclasses.replace(cam, mount_y=s.mount_y)


@dataclass(frozen=True)
class VoSettings:
    """Visual odometry from the nadir camera (DESIGN §8, §12). ``image_topic`` (``sensor_msgs/Image``, ``mono8``;
    ``rgb8``/``bgr8`` are converted) and ``depth_topic`` (``16UC1`` mm or ``32FC1`` m, aligned to the image,
    paired by exact ``header.stamp``; ``""``: no depth, the VO assumes a level camera at ``height_m`` and says so
    in its covariance); ``image_topic = ""``: no camera, the localisation fuses wheels and GNSS only and the
    player publishes no images. The camera: ``width`` × ``height`` pixels seeing ``view_width_m`` across at
    ``height_m`` (square pixels, centred principal point: the D455 model of
    :meth:`~bonnbot_opt.perception.camera.PinholeCamera.d455`), mounted ``mount_x`` ahead of ``base_link``
    (``mount_y`` left); 320 × 180 by default: the VO is as accurate there as at 640 × 360 with its 2× downscale
    (measured, §8) at a quarter of the bytes. ``downscale``, ``patches``: the VO's
    (:class:`~bonnbot_opt.localization.visual_odometry.VoConfig`; 4 patches halve the yaw error of 2 on the
    player's rows), ``sigma_xy_m``, ``sigma_yaw_rad``: the 1-σ error of one frame-to-frame motion with depth
    (measured there at 320 × 180: 0.34 / 0.56 mm, 0.73 mrad; DESIGN §8). ``timeout_s``: no
    registered frame for this long (from the node's start, or since the last) is an error on ``/diagnostics``
    and stops ``odometry/local`` (the frame the controller may spray in: fail closed); ``max_delay_s``: how long
    wheel odometry waits for an image that is due (a camera is later than the wheels)."""

    image_topic: str = ""
    depth_topic: str = ""
    width: int = 320
    height: int = 180
    view_width_m: float = facts.CAMERA_VIEW_WIDTH_M
    height_m: float = facts.CAMERA_HEIGHT_M
    mount_x: float = facts.CAMERA_MOUNT_X
    mount_y: float = facts.CAMERA_MOUNT_Y
    downscale: int = 1
    patches: int = 4
    sigma_xy_m: float = 0.0005
    sigma_yaw_rad: float = 0.0008
    timeout_s: float = 0.5
    max_delay_s: float = 0.1

    def validate(self) -> VoSettings:
        for k in ("image_topic", "depth_topic"):
            v = getattr(self, k)
            if not isinstance(v, str) or any(c.isspace() for c in v):
                raise InvalidInputError(f"vo.{k}", f"must be a topic name without spaces or empty, got {v!r}")
        if self.depth_topic and not self.image_topic:
            raise InvalidInputError("vo.depth_topic", "needs vo.image_topic (depth alone gives no motion)")
        if self.depth_topic and self.depth_topic == self.image_topic:
            raise InvalidInputError("vo.depth_topic", "must differ from vo.image_topic")
        for k in ("width", "height"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or not 32 <= v <= 4096:
                raise InvalidInputError(f"vo.{k}", f"must be an integer in [32, 4096] pixels, got {v!r}")
        _check_nadir_camera(self, "vo")
        self.vo_config()  # downscale, patches, sigmas: the VO's own rules (named vo.key)
        number(self.timeout_s, "vo.timeout_s", lo=0.0, strict=True, unit="s")
        number(self.max_delay_s, "vo.max_delay_s", lo=0.0, hi=1.0, unit="s")
        return self

    @property
    def enabled(self) -> bool:
        return bool(self.image_topic)

    def camera(self, rate_hz: float = facts.CAMERA_RATE_HZ) -> Any:
        """The :class:`~bonnbot_opt.perception.camera.PinholeCamera` these settings describe."""
        return _nadir_camera(self, rate_hz)

    def vo_config(self) -> Any:
        from bonnbot_opt.localization.visual_odometry import VoConfig

        return VoConfig(downscale=self.downscale, patches=self.patches, sigma_xy_m=self.sigma_xy_m,
                        sigma_yaw_rad=self.sigma_yaw_rad).validate()


@dataclass(frozen=True)
class DetectorSettings:
    """The detector node (DESIGN §8): ``name`` the detector (``stems``: the learned stem detector with its committed
    weights; ``exg``; ``fcn``, which needs ``weights``; :func:`~bonnbot_opt.perception.detectors.make_detector`),
    ``weights`` a weights file (``""``: the detector's default), ``threads`` torch threads; ``image_topic``
    (``sensor_msgs/Image``, ``rgb8``/``bgr8``) of ``width`` × ``height`` pixels seeing ``view_width_m`` across at
    ``height_m``, mounted ``mount_x`` ahead of ``base_link`` (``mount_y`` left; the D455 model, square pixels,
    centred principal point: :meth:`~bonnbot_opt.perception.camera.PinholeCamera.d455`; ``camera_info`` is not
    read); ``odometry_topic`` (``nav_msgs/Odometry``) the pose the tracker re-projects with and the weeds are
    placed in (its frame is the weeds' frame). An image is placed with the odometry interpolated to its stamp;
    with no odometry sample within ``pose_tolerance_s`` of it (after waiting ``pose_wait_s`` for one past it) it
    is dropped: no pose, no weeds. ``row_spacing_m``, ``crop_spacing_m``: the crop lines' and plants' spacing
    (``exg`` only); ``min_hits``, ``max_age``: the DR tracker's (frames); ``leaf_rule``: drop a short weed track
    beside a persistent one (its blade tip; :class:`~bonnbot_opt.perception.tracking.LeafTrackRule`);
    ``merge_radius_m``: a weed this close to one already reported is not reported again; ``max_queue``: images
    waiting for their pose or for the detector (older ones are dropped); ``timeout_s``: no image for this long is
    an error on ``/diagnostics``; ``diagnostics_rate`` (Hz)."""

    name: str = "stems"
    weights: str = ""
    threads: int = 1
    image_topic: str = "camera/color/image_raw"
    odometry_topic: str = "odometry/local"
    width: int = facts.CAMERA_WIDTH_PX
    height: int = facts.CAMERA_HEIGHT_PX
    view_width_m: float = facts.CAMERA_VIEW_WIDTH_M
    height_m: float = facts.CAMERA_HEIGHT_M
    mount_x: float = facts.CAMERA_MOUNT_X
    mount_y: float = facts.CAMERA_MOUNT_Y
    pose_tolerance_s: float = 0.1
    pose_wait_s: float = 0.2
    row_spacing_m: float = 0.75
    crop_spacing_m: float = 0.16
    min_hits: int = 3
    max_age: int = 10
    leaf_rule: bool = True
    merge_radius_m: float = 0.02
    max_queue: int = 5
    timeout_s: float = 1.0
    diagnostics_rate: float = 1.0

    def validate(self) -> DetectorSettings:
        choice(self.name, "detector.name", DETECTOR_NAMES)
        if not isinstance(self.weights, str):
            raise InvalidInputError("detector.weights", f"must be a file name or empty, got {self.weights!r}")
        if self.name == "fcn" and not self.weights:
            raise InvalidInputError("detector.weights", "the fcn detector needs a weights file (bonnbot-opt "
                                    "train-detector)")
        for k in ("image_topic", "odometry_topic"):
            v = getattr(self, k)
            if not isinstance(v, str) or not v or any(c.isspace() for c in v):
                raise InvalidInputError(f"detector.{k}", f"must be a topic name without spaces, got {v!r}")
        if self.image_topic == self.odometry_topic:
            raise InvalidInputError("detector.odometry_topic", "must differ from detector.image_topic")
        for k, lo, hi in (("width", 32, 4096), ("height", 32, 4096), ("threads", 1, 64), ("min_hits", 1, 100),
                          ("max_age", 0, 1000), ("max_queue", 1, 100)):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise InvalidInputError(f"detector.{k}", f"must be an integer in [{lo}, {hi}], got {v!r}")
        _check_nadir_camera(self, "detector")
        number(self.pose_tolerance_s, "detector.pose_tolerance_s", lo=0.0, strict=True, hi=1.0, unit="s")
        number(self.pose_wait_s, "detector.pose_wait_s", lo=0.0, hi=2.0, unit="s")
        number(self.row_spacing_m, "detector.row_spacing_m", lo=0.0, strict=True, hi=5.0, unit="m")
        number(self.crop_spacing_m, "detector.crop_spacing_m", lo=0.0, strict=True, hi=5.0, unit="m")
        if not isinstance(self.leaf_rule, bool):
            raise InvalidInputError("detector.leaf_rule", f"must be true or false, got {self.leaf_rule!r}")
        number(self.merge_radius_m, "detector.merge_radius_m", lo=0.0, hi=1.0, unit="m")
        number(self.timeout_s, "detector.timeout_s", lo=0.0, strict=True, unit="s")
        number(self.diagnostics_rate, "detector.diagnostics_rate", lo=0.0, hi=100.0, unit="Hz")
        return self

    def camera(self) -> Any:
        """The :class:`~bonnbot_opt.perception.camera.PinholeCamera` these settings describe."""
        return _nadir_camera(self)

    def report_settings(self) -> Any:
        """The :class:`~bonnbot_opt.perception.weed_reports.ReportSettings` of the tracking keys."""
        from bonnbot_opt.perception.tracking import LeafTrackRule
        from bonnbot_opt.perception.weed_reports import ReportSettings

        return ReportSettings(leaf_rule=LeafTrackRule() if self.leaf_rule else None,
                              merge_radius_m=float(self.merge_radius_m), min_hits=self.min_hits,
                              max_age=self.max_age).validate()

    def detector(self, camera: Any) -> Any:
        """The detector (:func:`~bonnbot_opt.perception.detectors.make_detector`); a missing or bad weights file is
        an ``InvalidInputError`` naming ``detector.weights``."""
        from bonnbot_opt.perception.detectors import make_detector

        kw: dict[str, Any] = {}
        if self.weights:
            kw["weights"] = self.weights
        if self.name == "exg":
            kw.update(row_spacing_m=float(self.row_spacing_m), crop_spacing_m=float(self.crop_spacing_m))
        elif self.name == "stems":
            kw["threads"] = self.threads
        try:
            return make_detector(self.name, camera, **kw)
        except InvalidInputError as exc:
            raise InvalidInputError("detector.weights", f"{exc.field}: {exc.rule}") from None


#: The detectors the detector node runs (``detector.name``).
DETECTOR_NAMES = ("stems", "exg", "fcn")


@dataclass(frozen=True)
class Safety:
    """Safety limits: odometry older than ``odometry_timeout_s`` (s) closes every valve and holds the heads
    until fresh odometry arrives; after a drive fault or a lost drive the node holds until ``~/reset``, or, with
    ``drive_auto_reset``, retries the controller's reset every ``drive_retry_s`` (s)."""

    odometry_timeout_s: float = 0.2
    drive_auto_reset: bool = False
    drive_retry_s: float = 1.0

    def validate(self) -> Safety:
        number(self.odometry_timeout_s, "safety.odometry_timeout_s", lo=0.0, strict=True, unit="s")
        if not isinstance(self.drive_auto_reset, bool):
            raise InvalidInputError("safety.drive_auto_reset", f"must be true or false, got {self.drive_auto_reset!r}")
        number(self.drive_retry_s, "safety.drive_retry_s", lo=0.0, strict=True, unit="s")
        return self


@dataclass(frozen=True)
class ValveSettings:
    """The valve bank (the ``[valves]`` table of ``valves test|flush`` and ``run --config``, DESIGN §16): per-valve
    calibrated ``open_delay_s`` / ``close_delay_s`` (s, one per head; empty: 11 ms and 0 for every valve), which the
    bank compensates (a slow valve's command goes out earlier); ``gpio_pins`` (BCM, one per head; empty: a simulated
    bank; ``--valves gpio:…`` overrides) and ``active_high``. Checked by
    :meth:`~bonnbot_opt.hardware.valve_service.ValveConfig.from_mapping`'s rules, named ``valves.key``."""

    open_delay_s: tuple[float, ...] = ()
    close_delay_s: tuple[float, ...] = ()
    gpio_pins: tuple[float, ...] = ()  # a ROS integer array and a TOML list alike; whole numbers (checked)
    active_high: bool = True

    def validate(self) -> ValveSettings:
        self.valve_config()
        return self

    def valve_config(self) -> Any:
        """The :class:`~bonnbot_opt.hardware.valve_service.ValveConfig` of these keys."""
        from bonnbot_opt.hardware.valve_service import ValveConfig

        pins = [int(p) if isinstance(p, float) and p.is_integer() else p for p in self.gpio_pins]
        return ValveConfig.from_mapping({"open_delay_s": list(self.open_delay_s),
                                         "close_delay_s": list(self.close_delay_s), "gpio_pins": pins,
                                         "active_high": self.active_high})


#: Variable-length list keys (an empty default): any number of items, each a number.
VARIABLE_LISTS = frozenset({"valves.open_delay_s", "valves.close_delay_s", "valves.gpio_pins"})


#: Renamed keys as ROS parameter names, per node (the old name is still read, with a warning).
RENAMED_PARAMETERS: dict[str, dict[str, str]] = {
    "controller": {f"controller.{o}": f"controller.{n}" for o, n in CONTROLLER_RENAMED.items()},
    "localization": {}, "player": {}, "detector": {},
}


@dataclass(frozen=True)
class EkfSettings:
    """The EKF's noise model (see :class:`~bonnbot_opt.localization.ekf.EkfConfig`, SI units) and back-end."""

    # defaults are EkfConfig's own, so the two cannot drift apart
    sigma_ds_frac: float = EkfConfig.sigma_ds_frac
    sigma_ds_min: float = EkfConfig.sigma_ds_min
    sigma_dtheta: float = EkfConfig.sigma_dtheta
    scale_rw: float = EkfConfig.scale_rw
    sigma_pos: float = EkfConfig.sigma_pos
    sigma_heading: float = EkfConfig.sigma_heading
    gate_prob: float = EkfConfig.gate_prob
    gating: bool = EkfConfig.gating
    init_sigma_pos: float = EkfConfig.init_sigma_pos
    init_sigma_yaw: float = EkfConfig.init_sigma_yaw
    init_sigma_scale: float = EkfConfig.init_sigma_scale
    use_heading: bool = EkfConfig.use_heading
    backend: str = "fast"

    def validate(self) -> EkfSettings:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(f.default, bool):
                if not isinstance(v, bool):
                    raise InvalidInputError(f"ekf.{f.name}", f"must be true or false, got {v!r}")
            elif isinstance(f.default, float):
                number(v, f"ekf.{f.name}", lo=0.0, strict=f.name != "sigma_ds_min")
        number(self.gate_prob, "ekf.gate_prob", lo=0.0, hi=1.0 - 1e-12, strict=True)
        choice(self.backend, "ekf.backend", ("fast", "filterpy"))
        return self

    def ekf_config(self) -> Any:
        kw = {f.name: getattr(self, f.name) for f in dataclasses.fields(EkfConfig)}
        return EkfConfig(**kw)


@dataclass(frozen=True)
class GnssSettings:
    """GNSS input: the datum (deg, deg, m) of the world frame's local tangent plane (ENU), the heading message
    type (``imu``: ``sensor_msgs/Imu`` orientation, yaw ENU; ``float64``: ``std_msgs/Float64`` yaw in rad, ENU,
    counter-clockwise from east), whether a fix's ``position_covariance`` is used (when its type is known), and
    the lowest ``status.status`` accepted (0 ``STATUS_FIX``), the (position) antenna's lever arm on ``base_link``
    (``antenna_x`` forward, ``antenna_y`` left, m; the fix is the antenna's, the estimate ``base_link``'s) and the
    heading offset (rad): the measured heading minus ``base_link``'s yaw (a dual-antenna baseline mounted at an
    angle; ``+pi/2`` for antennas side by side, the secondary on the left)."""

    datum_latitude: float = CKA_LAT
    datum_longitude: float = CKA_LON
    datum_altitude: float = CKA_ALT
    heading_type: str = "imu"
    use_fix_covariance: bool = True
    min_status: int = 0
    antenna_x: float = 0.0
    antenna_y: float = 0.0
    heading_offset: float = 0.0

    def validate(self) -> GnssSettings:
        number(self.datum_latitude, "gnss.datum_latitude", lo=-90.0, hi=90.0, unit="deg")
        number(self.datum_longitude, "gnss.datum_longitude", lo=-180.0, hi=180.0, unit="deg")
        number(self.datum_altitude, "gnss.datum_altitude", unit="m")
        choice(self.heading_type, "gnss.heading_type", ("imu", "float64"))
        if not isinstance(self.use_fix_covariance, bool):
            raise InvalidInputError("gnss.use_fix_covariance",
                                    f"must be true or false, got {self.use_fix_covariance!r}")
        if isinstance(self.min_status, bool) or not isinstance(self.min_status, int) or not -1 <= self.min_status <= 2:
            raise InvalidInputError("gnss.min_status", f"must be an integer in -1..2, got {self.min_status!r}")
        number(self.antenna_x, "gnss.antenna_x", lo=-10.0, hi=10.0, unit="m")
        number(self.antenna_y, "gnss.antenna_y", lo=-10.0, hi=10.0, unit="m")
        number(self.heading_offset, "gnss.heading_offset", lo=-math.pi, hi=math.pi, unit="rad")
        return self


@dataclass(frozen=True)
class LocalizationSettings:
    """The localisation node's output: ``frequency`` (Hz; 0: one ``odometry/filtered`` per wheel odometry message,
    stamped with its time; > 0: at this fixed rate, the latest estimate carried to now at its twist, like
    robot_localization's ``frequency``) and ``diagnostics_rate`` (Hz; dropped input adds at most one more
    diagnostics message per :data:`DIAGNOSTICS_MIN_INTERVAL_S`)."""

    frequency: float = 0.0
    diagnostics_rate: float = 1.0

    def validate(self) -> LocalizationSettings:
        number(self.frequency, "localization.frequency", lo=0.0, hi=1000.0, unit="Hz")
        number(self.diagnostics_rate, "localization.diagnostics_rate", lo=0.0, hi=100.0, unit="Hz")
        return self


@dataclass(frozen=True)
class PlayerSettings:
    """The simulation player: sensor rates (Hz), the stationary lead-in before the robot starts and the tail
    after the last head passed the lane's end (s), how long to wait for the other nodes (s), how detections
    are put into the world frame (``estimate``: with the ``odometry/filtered`` pose at capture time, like a
    camera pipeline; ``truth``: true positions), the true motion's speed variation (relative std) and lateral
    weave (m), and whether to wait for the localisation node (``wait_localization``)."""

    odometry_rate: float = 50.0
    lead_in_s: float = 1.5
    tail_s: float = 1.0
    wait_s: float = 20.0
    project: str = "estimate"
    speed_var: float = 0.0
    weave_m: float = 0.0
    wait_localization: bool = True

    def validate(self) -> PlayerSettings:
        number(self.odometry_rate, "player.odometry_rate", lo=1.0, hi=1000.0, unit="Hz")
        number(self.lead_in_s, "player.lead_in_s", lo=0.0, unit="s")
        number(self.tail_s, "player.tail_s", lo=0.0, unit="s")
        number(self.wait_s, "player.wait_s", lo=0.0, unit="s")
        choice(self.project, "player.project", ("estimate", "truth"))
        number(self.speed_var, "player.speed_var", lo=0.0, hi=0.5)
        number(self.weave_m, "player.weave_m", lo=0.0, hi=0.5, unit="m")
        if not isinstance(self.wait_localization, bool):
            raise InvalidInputError("player.wait_localization",
                                    f"must be true or false, got {self.wait_localization!r}")
        return self


def validate_plain(obj: Any, section: str) -> Any:
    """Generic checks for the sensor models: numbers finite and >= 0."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, tuple):
            for k, item in enumerate(v):
                number(item, f"{section}.{f.name}[{k}]", lo=0.0)
        else:
            number(v, f"{section}.{f.name}", lo=0.0)
    if section == "gnss_model":
        number(obj.rate_hz, "gnss_model.rate_hz", lo=0.0, strict=True, hi=100.0, unit="Hz")
        number(obj.outlier_prob, "gnss_model.outlier_prob", hi=1.0)
        number(obj.heading_outlier_prob, "gnss_model.heading_outlier_prob", hi=1.0)
    return obj


#: The ROS nodes' own sections (the simulator's are :data:`SIM_SECTIONS`).
ROS_SECTIONS: dict[str, type] = {
    "tool": ToolMount, "frames": Frames, "safety": Safety, "controller": ControllerSettings,
    "ekf": EkfSettings, "gnss": GnssSettings, "localization": LocalizationSettings, "player": PlayerSettings,
    "odometry_model": OdometryConfig, "gnss_model": GnssConfig, "vo": VoSettings, "detector": DetectorSettings,
    "valves": ValveSettings,
}

#: The sections each node declares as ROS parameters.
NODE_SECTIONS: dict[str, tuple[str, ...]] = {
    "controller": (*SIM_SECTIONS, "tool", "frames", "safety", "controller", "valves", "gnss"),
    "localization": ("frames", "ekf", "gnss", "localization", "vo"),
    "player": (*SIM_SECTIONS, "tool", "frames", "gnss", "player", "odometry_model", "gnss_model", "vo"),
    "detector": ("detector",),
}


#: The parameters each node applies while it runs (``ros2 param set``); every other one is declared read-only
#: (set at start-up: ``--config``, ``--params-file``, ``-p``) and a set is refused with that reason. A set of a
#: live parameter is checked by the same rules as at start-up and refused with the rule's one line when it fails.
LIVE_PARAMETERS: dict[str, frozenset[str]] = {
    "controller": frozenset({
        "safety.odometry_timeout_s", "safety.drive_auto_reset", "safety.drive_retry_s",
        "controller.min_speed", "controller.speed_filter_s", "controller.trajectory_dt",
        "controller.trajectory_keepalive_s", "controller.max_weeds_per_message", "controller.markers_rate",
        "controller.diagnostics_rate"}),
    "localization": frozenset({
        "ekf.sigma_ds_frac", "ekf.sigma_ds_min", "ekf.sigma_dtheta", "ekf.scale_rw", "ekf.sigma_pos",
        "ekf.sigma_heading", "ekf.gate_prob", "ekf.gating", "gnss.use_fix_covariance", "gnss.min_status",
        "gnss.antenna_x", "gnss.antenna_y", "gnss.heading_offset", "localization.diagnostics_rate"}),
    "player": frozenset(),
    "detector": frozenset({"detector.diagnostics_rate"}),
}
