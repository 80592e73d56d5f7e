"""The thin adapter between the controller node and the plug-in controller (no ROS import).

:class:`ControllerAdapter` owns an :class:`~bonnbot_opt.control.controller.InterventionController`, its axes and its
valve bank, and turns what the controller decided into what the node publishes:

* axes: without drives, in-process :class:`~bonnbot_opt.control.kinematic_axis.KinematicAxis` stand-ins (the node's
output
  is then the command for whatever drive stack follows ``tool/trajectory``); with ``--drives emulate``, a
  :class:`~bonnbot_opt.hardware.dryve.EmulatorThread` on 127.0.0.1 and one dryve
  :class:`~bonnbot_opt.hardware.dryve.Axis` per head; with ``HOST:PORT,...``, real dryve D1 gateways. The valve
  bank is a :class:`~bonnbot_opt.hardware.valves.SimulatedValveBank` (it records what a real bank would do;
  latency compensation included) or, with ``valves=(pins, active_high)``, a
  :class:`~bonnbot_opt.hardware.valves.GpioValveBank` on those Raspberry Pi pins. dryve axes count from 0 at the
  stroke's low end, so drives need
  ``platform.stroke[0] = 0``.
* the commanded head motion (:meth:`ControllerAdapter.sample`): the controller's
  :meth:`~bonnbot_opt.control.controller.InterventionController.commanded` (committed motion, then the current plan);
  its ``revision`` tells the node when that motion changed;
* valve intervals (:meth:`ControllerAdapter.sprays`): the controller's
  :meth:`~bonnbot_opt.control.controller.InterventionController.sprays` — what it scheduled on the valve bank.

Clock: the controller's (``time.monotonic`` unless given), which the dryve driver's follow threads and the
valve bank use; the node converts to ROS time.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from bonnbot_opt.errors import InvalidInputError

log = logging.getLogger(__name__)

STATUS_CODES = {"pending": 1, "committed": 2, "sprayed": 3, "missed": 4, "aborted": 5, "refused": 6}


class ControllerAdapter:
    """See the module docstring. ``cfg``: the controller node's :class:`~bonnbot_opt.ros.config.NodeConfig`;
    ``drives``: ``None``, ``"emulate"`` or ``[(host, port), …]`` (one per head); ``valves``: ``None`` (simulated)
    or ``(pins, active_high)`` (GPIO, BCM numbers, one per head)."""

    def __init__(self, cfg: Any, drives: None | str | Sequence[tuple[str, int]] = None, *,
                 clock: Callable[[], float] = time.monotonic, period_s: float | None = None,
                 valves: tuple[Sequence[int], bool] | None = None) -> None:
        from bonnbot_opt.control.controller import InterventionController
        from bonnbot_opt.control.kinematic_axis import KinematicAxis
        from bonnbot_opt.hardware.valve_service import ValveConfig

        p, c = cfg.sim.platform, cfg.controller
        axis, spray = p.axis()
        self.axis = axis
        self.n = int(p.heads)
        self.offsets = np.asarray(p.offsets(), dtype=float)
        self.mount_x, self.mount_y = float(cfg.tool.x), float(cfg.tool.y)
        self.clock = clock
        if period_s is not None and c.commit_horizon_s <= period_s:
            raise InvalidInputError("controller.commit_horizon_s",
                                    f"must be longer than one cycle ({period_s:.4g} s), got {c.commit_horizon_s}")
        self.config = c.controller_config(
            head_offsets=tuple(float(d) for d in self.offsets), axis=axis, spray_time=spray,
            robot_speed=float(p.robot_speed), tool_x=self.mount_x, tool_y0=self.mount_y, assign=cfg.sim.run.assign)
        self.home_speed = float(c.home_speed_mps)
        self.emulator: Any = None
        self.drives: list[Any] = []
        if drives is None:
            y0 = [h.y for h in p.initial_heads()]
            axes: list[Any] = [KinematicAxis(float(y), clock=clock) for y in y0]
        else:
            if abs(float(axis.stroke_lo)) > 1e-12:
                raise InvalidInputError("platform.stroke", "drives count from 0: with --drives the stroke must "
                                                           f"start at 0, got [{axis.stroke_lo}, {axis.stroke_hi}]")
            axes = self._open_drives(drives, axis)
            self.drives = axes
        vcfg = cfg.sections["valves"].valve_config() if "valves" in cfg.sections else ValveConfig()
        if valves is not None:
            pins, active_high = valves
            if len(pins) != self.n:
                raise InvalidInputError("--valves", f"needs one GPIO pin per head ({self.n}), got {len(pins)}")
            vcfg = dataclasses.replace(vcfg, gpio_pins=tuple(pins), active_high=bool(active_high))
        # the [valves] delays (calibrated per valve, compensated by the bank); GPIO on time.monotonic, as the drives
        self.valves: Any = vcfg.bank(self.n, clock=clock)
        self._seen_opened = self._seen_refused = 0
        self._seen_aborted: set[Any] = set()
        self._ticket_target: dict[int, Any] = {}  # valve ticket → committed target id (pulses())
        self.ctl = InterventionController(axes, self.valves, self.config, clock=clock)
        self.axes = axes

    def _open_drives(self, drives: str | Sequence[tuple[str, int]], axis: Any) -> list[Any]:
        from bonnbot_opt.hardware.dryve import Axis, AxisConfig, EmulatorThread

        if drives == "emulate":
            a_max = float(axis.a_max) if axis.a_max is not None else 10.0
            self.emulator = EmulatorThread(axes=self.n, config=AxisConfig(
                stroke_m=float(axis.stroke_hi - axis.stroke_lo), v_max_mps=float(axis.v_max), a_max_mps2=a_max))
            self.emulator.start()
            endpoints = [(self.emulator.host, port) for port in self.emulator.ports]
        else:
            endpoints = list(drives)  # type: ignore[arg-type]
        self.endpoints = [(str(h), int(p)) for h, p in endpoints]
        return [Axis(host, port, timeout_s=0.25, connect_timeout_s=0.5, name=f"head_{k}")
                for k, (host, port) in enumerate(endpoints)]

    # ------------------------------------------------------------------ lifetime
    def start(self, *, arm: bool = True) -> None:
        """Bring the axes up (enable, home if needed), warm the solvers up; the controller runs (with ``arm=False``
        once :meth:`arm` is called)."""
        self.ctl.start(home=True, home_speed_mps=self.home_speed, arm=arm)

    def arm(self) -> None:
        """Arm the drive watchdog; the controller runs (after ``start(arm=False)``)."""
        self.ctl.arm()

    @property
    def running(self) -> bool:
        return str(self.ctl.state) == "running"

    @property
    def fault(self) -> str | None:
        return self.ctl.fault

    def trip(self, reason: str, now: float, level: int = logging.ERROR) -> None:
        """Close every valve, halt every axis, abort committed targets (the controller's trip, logged at
        ``level``)."""
        if self.running:
            self.ctl.trip(reason, now=now, level=level)

    def reset(self) -> tuple[bool, str]:
        """The controller's reset (fault reset, enable, home if needed); ``(ok, message)``."""
        from bonnbot_opt.control.controller import ControllerFaultError

        was = self.ctl.fault or "not tripped"
        try:
            self.ctl.reset(home_speed_mps=self.home_speed)
        except ControllerFaultError as exc:
            return False, f"reset failed: {exc}"
        return True, f"reset (was: {was})"

    def shutdown(self) -> None:
        """Valves first (stop: cancel pending commands, close all), then the controller (halts the axes), then
        the connections and the emulator."""
        try:
            self.valves.stop()
        finally:
            try:
                self.ctl.shutdown()
            finally:
                self.valves.shutdown()
                for d in self.drives:
                    try:
                        d.close()
                    except Exception:  # noqa: BLE001 - closing a dead connection
                        log.debug("closing %s failed", d, exc_info=True)
                if self.emulator is not None:
                    self.emulator.stop()

    # ------------------------------------------------------------------ the cycle
    def step(self, detections: np.ndarray, pose: tuple[float, float, float], speed: float, now: float, *,
             quick: bool = False) -> Any:
        """One controller cycle with world detections ``(n, 2)`` (m), the pose at ``now`` (controller clock, s)
        and the forward ``speed`` (m/s), quick or full; returns the controller's
        :class:`~bonnbot_opt.control.controller.CycleReport`."""
        dets = [(float(x), float(y)) for x, y in np.asarray(detections, dtype=float).reshape(-1, 2).tolist()]
        return self.ctl.step(dets, pose, now=now, speed=speed, quick=quick)

    @property
    def revision(self) -> int:
        """Changes with the commanded motion
        (:attr:`~bonnbot_opt.control.controller.InterventionController.revision`)."""
        return self.ctl.revision

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Commanded ``(p, v, a)`` (heads × len(t); m, m/s, m/s²) at controller-clock times ``t`` (increasing)."""
        return self.ctl.commanded(t)

    def horizon_end(self, now: float) -> float:
        """The last time any head's commanded motion or spray is defined (controller clock, s)."""
        return self.ctl.motion_end(now)

    def sprays(self, now: float) -> list[tuple[int, float, float]]:
        """``(head index, t_open, t_close)`` (controller clock) of the committed sprays not over by ``now``."""
        return self.ctl.sprays(now)

    def counts(self) -> dict[str, int]:
        return self.ctl.counts()

    def pulses(self, pose_at: Callable[[float], tuple[float, float, float] | None],
               lane_pose: tuple[float, float, float] | None, datum: Any = None) -> list[dict[str, Any]]:
        """The as-applied rows (:data:`bonnbot_opt.sim.as_applied.COLUMNS`) of the pulses since the last call, in
        time order: every open the valve bank issued (``commanded``), every open it refused and every committed pulse
        a trip cancelled before its open (``commanded`` false, ``skip_reason`` the bank's or the trip's reason).

        ``t_s``: the spray's start, controller clock (s): the command's time + the valve's open delay (a cancelled
        pulse: its planned start). The footprint's centre at that time: the nozzle (``tool.x`` − the head's offset
        ahead of ``base_link``, stroke ``tool.y`` + the head's commanded position) placed with ``pose_at(t)`` (the
        robot's world pose at controller time ``t``: the node's odometry extrapolated, as the controller's own), in
        the world (the spray frame) and in the lane frame: the tool frame at ``lane_pose`` (the first pose the node
        ran on: x along the robot's heading from the first axis, y the stroke coordinate). ``datum``: a
        :class:`~bonnbot_opt.localization.nmea.LocalTangentPlane` of the world frame (``None``: no lat/lon).
        ``targets`` (= ``weeds``): the target map's id of the target the pulse was scheduled for (by its valve
        ticket; one re-timed since the last cycle: the head's target whose spray starts within 10 ms of it);
        ``nearest_crop_m``: to the crops the controller's pulse guard knows (``None``: none known)."""
        from bonnbot_opt.ros.geometry import tool_to_world

        bank, ctl = self.valves, self.ctl
        for h in ctl.heads:  # each commitment is seen in a cycle before its open (commit horizon > one cycle)
            for c in h.committed:
                self._ticket_target[c.ticket] = c.target
        opened, refused = bank.opened[self._seen_opened:], bank.refused[self._seen_refused:]
        self._seen_opened += len(opened)
        self._seen_refused += len(refused)
        def rec_of(ticket: Any) -> Any:  # the target the pulse was scheduled for, by its ticket
            tid = self._ticket_target.pop(ticket, None)
            return None if tid is None else ctl.targets.get(tid)

        raw: list[tuple[float, int, bool, str | None, Any]] = [
            (float(t) + bank.open_delay(i), int(i), True, None, rec_of(k)) for t, i, k in opened]
        raw += [(float(t) + bank.open_delay(i), int(i), False, str(why), rec_of(k)) for t, i, k, why in refused]
        index = {h.id: h.index for h in ctl.heads}
        recs: list[Any] = [r for r in ctl.targets.values() if r.t_spray is not None and r.head in index]
        history = [(float(t) + bank.open_delay(i), int(i)) for t, i, _ in bank.opened] + [
            (float(t) + bank.open_delay(i), int(i)) for t, i, _, _ in bank.refused]
        for r in recs:  # a pulse a trip cancelled before its open (one that opened or was refused is a row already)
            key = (r.id, float(r.t_spray))
            if str(r.status) != "aborted" or key in self._seen_aborted:
                continue
            self._seen_aborted.add(key)
            t, i = float(r.t_spray), index[r.head]
            if not any(io == i and abs(t - to) <= 0.01 for to, io in history):
                trip = ctl.faults[-1][1] if ctl.faults else "unknown"
                raw.append((t, i, False, f"cancelled by a trip: {trip}", r))
        raw.sort(key=lambda q: (q[0], q[1]))
        crops = ctl.crop_guard.crops if ctl.crop_guard is not None else np.zeros((0, 2))
        out = []
        for t, i, commanded, why, rec in raw:
            near = [(abs(float(r.t_spray) - t), r) for r in recs if index[r.head] == i]
            best = rec if rec is not None else min(near, key=lambda q: q[0], default=(math.inf, None))[1]
            if rec is None and (best is None or abs(float(best.t_spray) - t) > 0.01):
                best = None
            try:
                y = float(ctl.commanded([t])[0][i, 0])
            except Exception:  # noqa: BLE001 - before the kept history: the stroke position aimed at
                y = float(best.y_tool) if best is not None and best.y_tool is not None else math.nan
            pose = pose_at(t)
            if pose is None:
                x_w = y_w = math.nan
            else:
                w = tool_to_world(-float(self.offsets[i]), y, pose, self.mount_x, self.mount_y)
                x_w, y_w = float(w[0, 0]), float(w[0, 1])
            x_l, y_l = (ctl.to_tool(x_w, y_w, lane_pose) if lane_pose is not None else (math.nan, math.nan))
            lat = lon = None
            if datum is not None and math.isfinite(x_w):
                la, lo, _ = datum.to_geodetic(x_w, y_w, 0.0)
                lat, lon = float(la), float(lo)
            tg = [_target_number(best.id)] if best is not None else []
            nearest = (float(np.sqrt(((crops - (x_w, y_w)) ** 2).sum(axis=1)).min())
                       if len(crops) and math.isfinite(x_w) else None)
            out.append({"t_s": t, "head": i, "x_world_m": x_w, "y_world_m": y_w, "x_lane_m": float(x_l),
                        "y_lane_m": float(y_l), "lat_deg": lat, "lon_deg": lon, "targets": tg, "weeds": tg,
                        "nearest_crop_m": nearest, "commanded": commanded, "skip_reason": why})
        live = {c.ticket for h in ctl.heads for c in h.committed}
        self._ticket_target = {k: v for k, v in self._ticket_target.items() if k in live}  # cancelled ones go
        return out

    def targets(self) -> tuple[np.ndarray, np.ndarray]:
        """World positions ``(n, 2)`` and status codes (:data:`STATUS_CODES`) of the map's targets."""
        recs = list(self.ctl.targets.values())
        if not recs:
            return np.zeros((0, 2)), np.zeros(0, dtype=np.int8)
        xy = np.array([(r.x, r.y) for r in recs], dtype=float)
        st = np.array([STATUS_CODES.get(str(r.status), 0) for r in recs], dtype=np.int8)
        return xy, st

    def routes(self, now: float, pose: tuple[float, float, float], speed: float) -> list[np.ndarray]:
        """Per head, the world positions of its committed targets (by spray time) and then of the targets of
        its current profile's plan (where each weed is: under the head at its passing time)."""
        from bonnbot_opt.ros.geometry import tool_to_world

        out = []
        idx = {hid: i for i, hid in enumerate(self.config.ids)}
        committed: list[list[tuple[float, float, float]]] = [[] for _ in range(self.n)]
        for rec in self.ctl.targets.values():
            if rec.status == "committed" and rec.head in idx and rec.t_spray is not None:
                committed[idx[rec.head]].append((float(rec.t_spray), rec.x, rec.y))
        for i in range(self.n):
            pts = [(x, y) for _, x, y in sorted(committed[i])]
            prof = self.ctl.heads[i].profile
            t_last = max((t for t, _, _ in committed[i]), default=-math.inf)
            if prof is not None and speed > 0:
                for tg in prof.targets:
                    if tg.t > t_last + 1e-9 and tg.t >= now:
                        w = tool_to_world(-self.offsets[i] + speed * (tg.t - now), tg.y, pose, self.mount_x,
                                          self.mount_y)
                        pts.append((float(w[0, 0]), float(w[0, 1])))
            out.append(np.array(pts, dtype=float).reshape(-1, 2))
        return out

    def drive_addresses(self) -> list[str]:
        """Each drive's Modbus TCP address ``host:port`` (empty without drives): its ``hardware_id``."""
        return [f"[{h}]:{p}" if ":" in h else f"{h}:{p}" for h, p in getattr(self, "endpoints", [])]

    def drive_status(self) -> dict[str, object]:
        """Per drive, its state (empty without drives)."""
        out: dict[str, object] = {}
        for i, d in enumerate(self.drives):
            try:
                out[f"head_{i}"] = str(d.state())
            except Exception as exc:  # noqa: BLE001 - a lost drive is a status, not an error here
                out[f"head_{i}"] = f"no answer: {type(exc).__name__}"
        return out


def _target_number(tid: Any) -> int:
    """A target map id as the record's integer: an int as it is, ``"t17"`` (the map's own ids) as 17."""
    if isinstance(tid, int | np.integer):
        return int(tid)
    text = str(tid)
    return int(text[1:]) if text[:1] == "t" and text[1:].isdigit() else -1
