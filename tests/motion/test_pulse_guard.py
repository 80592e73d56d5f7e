"""The controller's crop keep-out (DESIGN §16): plans keep clear of the crops the guard knows, and a pulse whose
footprint would wet a crop known only at valve-open time is refused and reported."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bonnbot_opt.control.controller import ControllerConfig, InterventionController
from bonnbot_opt.control.kinematic_axis import KinematicAxis
from bonnbot_opt.control.pulse_guard import PulseGuard
from bonnbot_opt.control.target_map import TargetStatus, WeedSighting
from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.hardware.valves import SimulatedValveBank
from bonnbot_opt.model import Zone


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _rig(guard: PulseGuard, n: int = 2):
    clock = Clock()
    axes = [KinematicAxis(0.3, clock=clock) for _ in range(n)]
    valves = SimulatedValveBank(n, clock=clock, threaded=False)
    config = ControllerConfig(head_offsets=tuple(np.linspace(0, 0.36, n)), tool_y0=0.0, forget_behind_m=math.inf)
    ctl = InterventionController(axes, valves, config, clock=clock, crop_guard=guard)
    ctl.start()
    return clock, valves, ctl


def _drive(ctl, clock, valves, weeds, seconds, *, on_cycle=None):
    """Robot along world x at 0.5 m/s from x = -1 (yaw 0, tool frame = world y); weeds detected 0.2–1.2 m ahead."""
    t_end, next_cycle = clock.t + seconds, clock.t
    while clock.t < t_end:
        if clock.t >= next_cycle - 1e-12:
            pose = (-1.0 + 0.5 * (clock.t - 100.0), 0.0, 0.0)
            ctl.step([WeedSighting(x, y, k) for k, (x, y) in enumerate(weeds) if 0.2 <= x - pose[0] <= 1.2], pose)
            if on_cycle is not None:
                on_cycle(clock.t)
            next_cycle += 0.05
        valves.run_pending(clock.t)
        clock.t = round(clock.t + 0.001, 9)


WEEDS = [(0.5, 0.30), (0.9, 0.80), (1.3, 0.50)]


def test_a_crop_known_before_planning_keeps_its_weed_out_of_the_plan():
    """A crop 1 cm from the second weed (keep-out 3 cm): that weed is never committed (it ends missed), the others
    are sprayed, and every checked pulse was more than 3 cm from the crop."""
    guard = PulseGuard(0.05, 0.005)
    guard.set_crops([(0.9, 0.81)])
    clock, valves, ctl = _rig(guard)
    _drive(ctl, clock, valves, WEEDS, 6.0)
    status = {rec.id: rec.status for rec in ctl.targets.values()}
    assert status[1] == TargetStatus.MISSED and status[0] == status[2] == TargetStatus.SPRAYED, status
    assert len(guard.checks) == 2 and not guard.skipped
    assert min(c.crop_distance for c in guard.checks) > 0.03


def test_a_crop_reported_after_commitment_refuses_the_pulse_and_says_why():
    """The crop appears once the second weed is committed: its valve open is refused at open time (the target ends
    refused, the reason names the crop distance), the other pulses open. Without the guard the same run sprays it."""
    guard = PulseGuard(0.05, 0.005)
    clock, valves, ctl = _rig(guard)
    added = []

    def add_crop(t: float) -> None:
        rec = ctl.targets.get(1)
        if not added and rec is not None and rec.status == TargetStatus.COMMITTED:
            guard.add_crops([(0.9, 0.81)])
            added.append(t)

    _drive(ctl, clock, valves, WEEDS, 6.0, on_cycle=add_crop)
    assert added
    status = {rec.id: rec.status for rec in ctl.targets.values()}
    assert status[1] == TargetStatus.REFUSED and status[0] == status[2] == TargetStatus.SPRAYED, status
    (skip,) = guard.skipped
    assert skip.head in (0, 1) and skip.crop_distance < 0.03
    assert skip.x == pytest.approx(0.9, abs=0.01) and skip.y == pytest.approx(0.80, abs=1e-3)
    assert any("mm from a crop" in why for _, _, _, why in valves.refused)
    assert sum(len(valves.spray_intervals(i)) for i in range(2)) == 2


def test_without_the_guard_the_late_crop_is_wetted():
    """The control for the test above: no guard, the same weeds, all three pulses open (so the refusal is the
    guard's)."""
    clock = Clock()
    axes = [KinematicAxis(0.3, clock=clock) for _ in range(2)]
    valves = SimulatedValveBank(2, clock=clock, threaded=False)
    config = ControllerConfig(head_offsets=(0.0, 0.36), tool_y0=0.0, forget_behind_m=math.inf)
    ctl = InterventionController(axes, valves, config, clock=clock)
    ctl.start()
    _drive(ctl, clock, valves, WEEDS, 6.0)
    assert sum(len(valves.spray_intervals(i)) for i in range(2)) == 3


def test_the_guard_fails_closed_and_checks_its_input():
    """Crops known but no pose yet: refused. Bad footprint, clearance or crop positions: one line naming them."""
    g = PulseGuard()
    assert g.check(0.0, 0, (0.0, 0.0)) is None  # no crops: nothing to check
    g.set_crops([(1.0, 1.0)])
    assert "no pose yet" in g.check(0.0, 0, (0.0, 0.0))
    g.observe(0.0, (0.0, 0.0, math.pi / 2), 0.5)  # heading world +y at 0.5 m/s
    assert g.centre(2.0, (0.0, 0.0)) == pytest.approx((0.0, 1.0))
    assert g.check(2.0, 0, (0.0, -1.0)) is not None  # robot-frame right (-y) of a +y heading is world +x
    assert g.check(2.0, 0, (0.0, -1.031)) is None
    for kw, msg in [({"footprint_m": 0.0}, "crop_guard.footprint_m"),
                    ({"clearance_m": -1e-3}, "crop_guard.clearance_m")]:
        with pytest.raises(InvalidInputError, match=msg):
            PulseGuard(**kw)
    with pytest.raises(InvalidInputError, match="crops: positions must be finite"):
        g.add_crops([(math.nan, 0.0)])


# -------------------------------------------------------------- no-spray zones and the field boundary (DESIGN §16)
STRIP = Zone("buffer", ((0.85, -1.0), (0.95, -1.0), (0.95, 2.0), (0.85, 2.0)))  # world x ∈ [0.85, 0.95], the lane


def _opened_centres(guard: PulseGuard) -> np.ndarray:
    return np.array([(c.x, c.y) for c in guard.checks if c.reason is None]).reshape(-1, 2)


def test_a_zone_known_before_planning_keeps_its_weeds_out_and_no_pulse_touches_it():
    """The strip holds the second weed: it is never committed (missed), the others are sprayed, and every opened
    pulse's disc (2.5 cm + 5 mm) keeps off the strip (numpy on the checked centres)."""
    guard = PulseGuard(0.05, 0.005, 0.005)
    guard.set_zones([STRIP])
    clock, valves, ctl = _rig(guard)
    _drive(ctl, clock, valves, WEEDS, 6.0)
    status = {rec.id: rec.status for rec in ctl.targets.values()}
    assert status[1] == TargetStatus.MISSED and status[0] == status[2] == TargetStatus.SPRAYED, status
    c = _opened_centres(guard)
    assert len(c) == 2 and not guard.skipped
    assert ((c[:, 0] + 0.03 < 0.85) | (c[:, 0] - 0.03 > 0.95)).all()
    assert min(k.zone_distance for k in guard.checks) > 0.03


def test_a_zone_reported_after_commitment_refuses_the_pulse_with_its_reason():
    """The zone arrives once the second weed is committed: its open is refused at open time, the target ends
    refused, the valve bank and the guard record why (inside the named zone)."""
    guard = PulseGuard(0.05, 0.005, 0.005)
    clock, valves, ctl = _rig(guard)
    added = []

    def add_zone(t: float) -> None:
        rec = ctl.targets.get(1)
        if not added and rec is not None and rec.status == TargetStatus.COMMITTED:
            guard.set_zones([STRIP])
            added.append(t)

    _drive(ctl, clock, valves, WEEDS, 6.0, on_cycle=add_zone)
    assert added
    status = {rec.id: rec.status for rec in ctl.targets.values()}
    assert status[1] == TargetStatus.REFUSED and status[0] == status[2] == TargetStatus.SPRAYED, status
    (skip,) = guard.skipped
    assert "inside no-spray zone 'buffer'" in skip.reason and skip.zone_distance == 0.0
    assert any("no-spray zone 'buffer'" in why for _, _, _, why in valves.refused)
    assert sum(len(valves.spray_intervals(i)) for i in range(2)) == 2


def test_the_field_boundary_refuses_a_disc_that_reaches_outside():
    """Boundary with its lower edge at world y = 0.32: the first weed (y = 0.30) is outside and is never sprayed;
    the guard alone (a known pose) refuses a disc whose edge crosses the boundary and allows one 1 mm inside."""
    field = Zone("field", ((-5.0, 0.32), (5.0, 0.32), (5.0, 2.0), (-5.0, 2.0)))
    guard = PulseGuard(0.05, 0.005, 0.005)
    guard.set_zones([], field)
    clock, valves, ctl = _rig(guard)
    _drive(ctl, clock, valves, WEEDS, 6.0)
    status = {rec.id: rec.status for rec in ctl.targets.values()}
    assert status[0] == TargetStatus.MISSED and status[1] == status[2] == TargetStatus.SPRAYED, status
    g = PulseGuard(0.05, 0.005, 0.005)
    g.set_zones([], field)
    assert "no pose yet" in g.check(0.0, 0, (0.0, 0.5))
    g.observe(0.0, (0.0, 0.0, 0.0), 0.0)
    assert "from the field boundary" in g.check(0.0, 0, (0.0, 0.349))
    assert "outside the field boundary" in g.check(0.0, 0, (0.0, 0.1))
    assert g.check(0.0, 0, (0.0, 0.351)) is None
    with pytest.raises(InvalidInputError, match="not a valid polygon"):
        g.set_zones([Zone("bow", ((0, 0), (3, 1), (3, 0), (0, 2)))])


def test_a_crossing_pulse_is_checked_along_its_swept_segment():
    """Fly-through (csp, pass_speed 1 m/s, levels 0.5 m/s): a crop reported after a crossing is committed, 3.15 cm
    beside its weed along the crossing's direction — clear of the point (keep-out 3 cm) and of where the nozzle is when
    the valve opens, not of where it is when it closes (0.5 m/s · 11 ms = 5.5 mm later): the pulse is refused, the
    reason names the sweep (DESIGN §16)."""
    guard = PulseGuard(0.05, 0.005)
    clock = Clock()
    axes = [KinematicAxis(0.3, clock=clock)]
    valves = SimulatedValveBank(1, clock=clock, threaded=False)
    config = ControllerConfig(head_offsets=(0.0,), tool_y0=0.0, forget_behind_m=math.inf, pass_speed=1.0,
                              axis_mode="csp")
    ctl = InterventionController(axes, valves, config, clock=clock, crop_guard=guard)
    ctl.start()
    weeds = [(0.5 + 0.03 * k, 0.3 + 0.03 * (k % 2)) for k in range(8)]
    added: list[tuple[int, float]] = []

    def add_crop(t: float) -> None:
        for rec in ctl.targets.values():
            if not added and rec.status == TargetStatus.COMMITTED and rec.v_cross != 0.0:
                x, y = weeds[rec.id]
                guard.add_crops([(x, y + math.copysign(0.0315, rec.v_cross))])
                added.append((rec.id, rec.v_cross))

    _drive(ctl, clock, valves, weeds, 5.0, on_cycle=add_crop)
    assert added
    tid, v = added[0]
    assert ctl.targets[tid].status == TargetStatus.REFUSED
    (mine,) = [c for c in guard.skipped if c.x == pytest.approx(weeds[tid][0], abs=0.01)
               and c.y == pytest.approx(weeds[tid][1], abs=0.01)]
    assert "swept 5.5 mm" in (mine.reason or "") and 0.0255 < mine.crop_distance < 0.03
