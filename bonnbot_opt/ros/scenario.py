"""What the simulation player plays and how it scores the result (no ROS import).

Frames and clocks. The world frame *is* the simulator's lane frame (``x`` along the lane, ``y`` = stroke
coordinates, metres), so the robot drives along world ``x`` with yaw 0. Simulation time ``t`` (s) is the
simulator's: at ``t = 0`` the first axis is at lane ``x0 = -camera.gap``; the robot drives at ``robot_speed``
throughout, also during the *lead-in* (``-player.lead_in_s <= t < 0``) in which it approaches the lane, so that
the EKF has started and the measured speed has settled when the first weeds are seen (the simulator assumes a
constant speed).
The first axis is at ``base_link`` ``x = tool.x``, so on a straight run the robot's world pose is
``(x0 + γ·t - tool.x, -tool.y, 0)``.

The camera stand-in is the simulator's (:func:`bonnbot_opt.sim.simulator.detections`): the same weeds, noise and
availability times, so the player's detections are exactly the batches the plain simulator's planner sees.

Scoring (:func:`score`): ``tool/valves`` and ``tool/trajectory`` are *executed* as an ideal drive stack would
execute ``trajectory_msgs/JointTrajectory``: a message replaces the previous one from its ``header.stamp`` on,
and between its points the state is that of the last point passed (valves) or linearly interpolated (heads).
Every rising edge of a valve is a spray; its centre is the nozzle's true world position at that instant (the
true robot pose composed with the head's offset and commanded lateral position), tested against every weed and
crop with the footprint's radius — the simulator's hit test (spray at the passing time, disc of the footprint).

The plain simulator knows the robot's pose exactly. :func:`localized_detections` gives it the nodes' view instead:
each weed where the camera pipeline reports it (put into the world with the pose estimate at its capture), and
each spray landing where the estimate's error at the spray puts it — so that the simulator, run on the same
estimate the nodes had, tells what the localisation costs and what is left to message timing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bonnbot_opt.localization.sensors import (
    GnssConfig,
    GnssLog,
    OdometryConfig,
    OdometryLog,
    Trajectory,
    simulate_gnss,
    simulate_odometry,
    simulate_trajectory,
)
from bonnbot_opt.sim.simulator import Detections, detections


@dataclass
class Scenario:
    """Everything the player publishes, precomputed. Times are simulation seconds (see the module docstring)."""

    sim: Any  # SimConfig
    field: Any  # bonnbot_opt.sim.fields.Field
    detections: Any  # bonnbot_opt.sim.simulator.Detections
    truth: Trajectory
    odometry: OdometryLog
    gnss: GnssLog
    frame_times: np.ndarray
    batches: list[np.ndarray]
    capture_times: list[float]
    t_start: float
    t_end: float
    mount_x: float
    mount_y: float
    offsets: np.ndarray
    heads_y0: np.ndarray

    def truth_pose(self, t: np.ndarray | float) -> np.ndarray:
        """True world pose ``(n, 3)`` at simulation times ``t`` (clamped to the run)."""
        x, y, yaw = self.truth.at(np.atleast_1d(np.asarray(t, dtype=float)))
        return np.column_stack([x, y, yaw])


def build(sim: Any, mount: Any, player: Any, odom_model: OdometryConfig, gnss_model: GnssConfig) -> Scenario:
    """The scenario for ``sim`` (a :class:`~bonnbot_opt.sim.platform.SimConfig`) with the tool ``mount``, the
    ``player`` settings and the sensor error models; seeded by ``sim.run.seed``."""
    from bonnbot_opt.sim.fields import make_field

    p, cam = sim.platform, sim.camera
    seed = int(sim.run.seed)
    fld = make_field(sim.field, tuple(p.stroke), seed)
    gamma = float(p.robot_speed)
    det = detections(fld, cam, tuple(p.stroke), gamma, seed)
    heads = p.initial_heads()
    offsets = np.array([h.offset for h in heads], dtype=float)
    x0 = -float(cam.gap)
    t_end = (fld.length - x0 + float(offsets.max())) / gamma + float(player.tail_s)
    t_start = -float(player.lead_in_s)
    start = (x0 - float(mount.x), -float(mount.y), 0.0)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x9A7E]))
    run_len = gamma * (t_end + 1.0) + 1.0
    if player.speed_var == 0 and player.weave_m == 0:
        tt = np.linspace(t_start, t_end + 1.0, int(math.ceil((t_end + 1.0 - t_start) * 200)) + 1)
        truth = Trajectory(t=tt, x=start[0] + gamma * tt, y=np.full(tt.shape, start[1]), yaw=np.zeros(tt.shape))
    else:
        back = (start[0] + gamma * t_start, start[1], start[2])
        tr = simulate_trajectory(run_len - gamma * t_start, gamma, rate_hz=200.0, start=back,
                                 weave_m=float(player.weave_m), speed_var=float(player.speed_var), rng=rng)
        truth = Trajectory(t=tr.t + t_start, x=tr.x, y=tr.y, yaw=tr.yaw, roll=tr.roll, pitch=tr.pitch)
    rate = float(player.odometry_rate)
    times = t_start + np.arange(int(math.floor((t_end - t_start) * rate)) + 1) / rate
    odom = simulate_odometry(truth, times, odom_model, rng)
    gnss = simulate_gnss(truth, gnss_model, rng, t0=t_start, t1=t_end)
    fps = float(cam.frame_rate)
    frame_times = np.arange(int(math.floor(max(t_end, 0.0) * fps)) + 1) / fps
    order = np.nonzero(det.detected)[0]
    released = np.zeros(fld.n_weeds, dtype=bool)
    batches: list[np.ndarray] = []
    captures: list[float] = []
    for tf in frame_times.tolist():
        new = order[(det.available[order] <= tf + 1e-12) & ~released[order]]
        released[new] = True
        batches.append(new)
        captures.append(float(det.available[new].max() - cam.latency) if len(new) else tf)
    return Scenario(sim, fld, det, truth, odom, gnss, frame_times, batches, captures, t_start, t_end,
                    float(mount.x), float(mount.y), offsets, np.array([h.y for h in heads], dtype=float))


class CameraSim:
    """The nadir camera over the player's world: a row of the synthetic renderer (:mod:`bonnbot_opt.perception.synth`:
    soil texture, crops and weeds of its own, wind, light; seeded like the field) laid under the true trajectory, its
    origin at the robot's pose at the run's start, rendered at the true pose (and wobble) of each frame. The images
    drive the visual odometry only: the ``weeds`` topic stays the simulator's detector stand-in (the weeds in the
    image are the row's, not the field's)."""

    def __init__(self, scn: Scenario, camera: Any) -> None:
        from bonnbot_opt.perception.synth import RowConfig, SyntheticRow

        sim = scn.sim
        gamma = float(sim.platform.robot_speed)
        self.origin = tuple(scn.truth_pose(scn.t_start)[0].tolist())
        length = gamma * (scn.t_end - scn.t_start) + 1.0
        rc = RowConfig(length_m=length, speed=gamma, fps=float(camera.rate_hz), width=int(camera.width),
                       height=int(camera.height), weed_density=float(sim.field.density), seed=int(sim.run.seed))
        self.row = SyntheticRow(rc, camera)
        self.scn = scn

    def render(self, t: float, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Grey image (H×W uint8) and depth (H×W uint16, mm) of frame ``k`` at simulation time ``t`` (s)."""
        import cv2

        from bonnbot_opt.ros.geometry import compose, inverse

        pose = tuple(self.scn.truth_pose(t)[0].tolist())
        rel = compose(inverse(self.origin), pose)  # type: ignore[arg-type]
        roll, pitch = (float(np.asarray(v).reshape(-1)[0]) for v in self.scn.truth.wobble_at(t))
        f = self.row.render_at(rel, (roll, pitch), t, k, depth=True)
        assert f.depth is not None
        return cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY), f.depth


def perceived(scn: Scenario, weeds: np.ndarray, t_capture: float, est_pose: tuple[float, float, float] | None
              ) -> np.ndarray:
    """World positions ``(n, 2)`` a camera pipeline would report for field weeds ``weeds`` (indices) captured at
    ``t_capture``: the detected position relative to the true pose, put back with the *estimated* pose
    (``None``: the true positions)."""
    from bonnbot_opt.ros.geometry import compose, inverse

    xy = scn.detections.xy[weeds]
    if est_pose is None:
        return xy.copy()
    tp = tuple(scn.truth_pose(t_capture)[0].tolist())
    inv = inverse(tp)  # type: ignore[arg-type]
    out = np.empty_like(xy)
    for k, (x, y) in enumerate(xy.tolist()):
        rel = compose(inv, (x, y, 0.0))
        w = compose(est_pose, rel)
        out[k] = (w[0], w[1])
    return out


@dataclass(frozen=True, eq=False)
class LocalizedDetections(Detections):
    """The detector stand-in's output seen through a pose estimate (made by :func:`localized_detections`):
    ``xy`` has each weed where the camera pipeline reports it; a spray aimed at it at simulation time ``t`` lands
    at the point the estimated pose at ``t`` takes for it, seen from the true pose (:meth:`aim`).
    ``est_t``/``est_pose``: the estimate's history (simulation s; ``(x, y, yaw)`` m, m, rad)."""

    scenario: Any = None
    est_t: Sequence[float] = ()
    est_pose: Sequence[tuple[float, float, float]] = ()

    def aim(self, target: int, t: float) -> np.ndarray:
        from bonnbot_opt.ros.geometry import compose, inverse

        est = interpolate_pose(t, self.est_t, self.est_pose)
        if est is None:  # no estimate then: the nodes would hold; score it as a miss far away
            return np.array([math.inf, math.inf])
        true = tuple(self.scenario.truth_pose(t)[0].tolist())
        x, y = self.xy[target]
        w = compose(true, compose(inverse(est), (float(x), float(y), 0.0)))  # type: ignore[arg-type]
        return np.array([w[0], w[1]])


def localized_detections(scn: Scenario, est_t: Sequence[float], est_pose: Sequence[tuple[float, float, float]]
                         ) -> LocalizedDetections:
    """The scenario's detections through the pose estimate ``est_t``/``est_pose`` (see :class:`LocalizedDetections`):
    each weed put into the world with the estimate at its capture (:func:`perceived`); a weed captured where no
    estimate exists keeps its detected position."""
    det = scn.detections
    cam = scn.sim.camera
    ts = [float(t) for t in est_t]
    poses = [(float(p[0]), float(p[1]), float(p[2])) for p in est_pose]
    xy = det.xy.copy()
    lo, hi = scn.sim.platform.stroke
    for j in np.nonzero(det.detected)[0].tolist():
        tc = float(det.available[j]) - float(cam.latency)
        est = interpolate_pose(tc, ts, poses)  # type: ignore[arg-type]
        if est is not None:
            xy[j] = perceived(scn, np.array([j]), tc, est)[0]
    xy[:, 1] = np.clip(xy[:, 1], lo, hi)
    return LocalizedDetections(xy, det.detected, det.available, det.segment, det.weed_index, scn, ts, poses)


# ----------------------------------------------------------------------------------------------- scoring
@dataclass
class Timeline:
    """JointTrajectory messages as executed: each ``(stamp, t_rel, P)`` replaces the previous from its stamp on."""

    messages: list[tuple[float, np.ndarray, np.ndarray]] = field(default_factory=list)

    def add(self, stamp: float, t_rel: np.ndarray, P: np.ndarray) -> None:
        self.messages.append((float(stamp), np.asarray(t_rel, dtype=float), np.asarray(P, dtype=float)))

    def _sorted(self) -> list[tuple[float, np.ndarray, np.ndarray]]:
        return sorted(self.messages, key=lambda m: m[0])

    def value_at(self, joint: int, t: float, initial: float, interpolate: bool) -> float:
        """Joint ``joint``'s commanded value at clock time ``t``."""
        msgs = self._sorted()
        stamps = [m[0] for m in msgs]
        k = int(np.searchsorted(stamps, t, side="right")) - 1
        if k < 0:
            return initial
        s, tr, P = msgs[k]
        u = t - s
        if interpolate:
            return float(np.interp(u, tr, P[joint]))
        idx = int(np.searchsorted(tr, u + 1e-12, side="right")) - 1
        return float(P[joint, max(idx, 0)])

    def rising_edges(self, n: int) -> list[tuple[int, float]]:
        """``(joint, clock time)`` of every 0 → 1 transition of the executed piecewise-constant signals."""
        msgs = self._sorted()
        seq: list[tuple[float, np.ndarray]] = []
        for k, (s, tr, P) in enumerate(msgs):
            end = msgs[k + 1][0] if k + 1 < len(msgs) else math.inf
            for j, u in enumerate(tr.tolist()):
                if s + u < end:
                    seq.append((s + u, P[:, j]))
        state = np.zeros(n)
        out: list[tuple[int, float]] = []
        for t, vals in seq:
            on = vals > 0.5
            for i in np.nonzero(on & (state <= 0.5))[0].tolist():
                out.append((int(i), float(t)))
            state = vals.astype(float)
        return out


def score(scn: Scenario, valves: Timeline, heads: Timeline, t0_clock: float) -> dict[str, Any]:
    """Hit statistics of the executed sprays (see the module docstring). ``t0_clock`` is the clock time of
    simulation time 0."""
    from bonnbot_opt.sim.metrics import hits

    n_heads = len(scn.offsets)
    sprays = valves.rising_edges(n_heads)
    centres = np.zeros((len(sprays), 2))
    for k, (i, tc) in enumerate(sprays):
        y = heads.value_at(i, tc, float(scn.heads_y0[i]), interpolate=True)
        pose = scn.truth_pose(tc - t0_clock)[0]
        fwd = scn.mount_x - float(scn.offsets[i])
        left = scn.mount_y + y
        c, s = math.cos(pose[2]), math.sin(pose[2])
        centres[k] = (pose[0] + c * fwd - s * left, pose[1] + s * fwd + c * left)
    wh, ch = hits(scn.field, centres, float(scn.sim.platform.footprint) / 2)
    n = scn.field.n_weeds
    hit = int(wh.sum())
    per_head = [sum(1 for i, _ in sprays if i == h) for h in range(n_heads)]
    err = np.zeros((0, 2))
    if len(centres) and n:
        from scipy.spatial import cKDTree

        _, idx = cKDTree(scn.field.weeds).query(centres)
        err = centres - scn.field.weeds[idx]
    spray_err = {"along_p50_m": float(np.median(np.abs(err[:, 0]))) if len(err) else None,
                 "across_p50_m": float(np.median(np.abs(err[:, 1]))) if len(err) else None,
                 "along_mean_m": float(np.mean(err[:, 0])) if len(err) else None}
    return {"weeds": n, "hit": hit, "loss_pct": 100.0 * (n - hit) / n if n else 0.0, "sprays": len(sprays),
            "crop_hits": int(ch.sum()), "sprays_per_head": per_head, "spray_error": spray_err}


def position_rmse(t: np.ndarray, xy: np.ndarray, scn: Scenario, t_from: float = 0.0) -> float:
    """RMS horizontal error (m) of positions ``xy`` (n, 2) at simulation times ``t`` against the truth,
    over ``t >= t_from``."""
    t = np.asarray(t, dtype=float)
    keep = t >= t_from
    if not keep.any():
        return math.nan
    truth = scn.truth_pose(t[keep])
    d = np.asarray(xy, dtype=float)[keep] - truth[:, :2]
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def interpolate_pose(t: float, times: Sequence[float], poses: Sequence[tuple[float, float, float]]
                     ) -> tuple[float, float, float] | None:
    """Pose at time ``t`` interpolated from a history (times increasing); ``None`` when it is empty or ``t``
    lies more than 0.5 s outside it."""
    if not times or t < times[0] - 0.5 or t > times[-1] + 0.5:
        return None
    arr = np.asarray(poses, dtype=float)
    ts = np.asarray(times, dtype=float)
    yaw = np.unwrap(arr[:, 2])
    return (float(np.interp(t, ts, arr[:, 0])), float(np.interp(t, ts, arr[:, 1])),
            float((np.interp(t, ts, yaw) + math.pi) % (2 * math.pi) - math.pi))
