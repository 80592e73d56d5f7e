"""The online weeding loop (receding horizon), written as explicit steps in the style of do-mpc.

Clocks and frames
-----------------
Simulation time ``t`` (s) starts at 0. The robot drives at ``γ``; its first axis is at lane ``x = x0 + γ·t``
with ``x0 = −camera.gap``, so at ``t = 0`` the camera sees the lane's first segment ``[0, camera.length]``.
Head ``i`` sits ``d_i`` metres behind the first axis, so lane point ``x`` passes it at
``T_i(x) = (x − x0 + d_i) / γ``. Planning runs once per camera frame, at ``t_f = f / frame_rate``.

Each frame (:meth:`Simulator.make_step`) runs five steps in order:

1. :meth:`~Simulator.field_step` — the robot advances; the pose is the lane ``x`` of the first axis.
2. :meth:`~Simulator.detector_step` — the detector stand-in. The camera captures non-overlapping segments
   of ``camera.length`` metres; segment ``k`` (lane ``x ∈ [k·L, (k+1)·L)``) is in view when the first axis is
   at ``k·L − gap``, and its weeds become known ``latency`` seconds later (at the first frame at or after
   that): the paper's "set of detected weeds". A weed is detected with probability ``detect_prob`` (when
   it lies inside the view's width) at its true position plus Gaussian noise ``position_noise`` (drawn once
   per weed, from the run's seed, so every strategy sees the same detections). The stand-in is pluggable: a
   :class:`Detections` passed as ``det`` (e.g. the perception chain's, :mod:`bonnbot_opt.sim.perception_link`)
   gives its own targets and release times instead.
3. :meth:`~Simulator.planner_step` — for the dividing strategies (``distance``, ``static``, ``dynamic``) each
   new batch is divided among the heads once, with the heads' committed positions, and the batch's weeds no
   head can reach are dropped; then every head's route over its own pending weeds is re-planned with the
   exact DAG DP from its committed state. For ``joint`` all pending weeds of all batches are re-planned
   jointly (exact min-cost flow; the DAG DP when there is one head). The planner sees a robot-frame
   :class:`~bonnbot_opt.model.Instance` built at ``t_f``: weed ``x`` = lane ``x`` − first axis, head ``y`` =
   its committed rest position, head ``t_free`` = ``max(0, committed free time − t_f)``.
4. :meth:`~Simulator.heads_step` — a head commits to the first target of its route only when it must start
   moving to it: when the latest start ``T − τ(|Δy|)`` falls before the next frame. Committing starts a
   rest-to-rest move (:mod:`bonnbot_opt.sim.motion`) at ``max(t_f, free time)``; the committed state becomes
   ``(y_target, T + spray_time)``. Several targets can be committed in one frame.
5. :meth:`~Simulator.valves_step` — every committed target whose passing time falls before the next frame
   is sprayed at that time; the footprint (a disc of ``footprint`` diameter centred on the detected position,
   where the nozzle is at that time — :meth:`Detections.aim`, which a source with a pose estimate moves by the
   localisation error) is tested against the true position of every weed and every crop of the
   field (a spray can also hit a neighbour weed, or a crop). A nozzle crossing at ``v`` *hits a weed* that stays
   within the radius through the window, but *wets a crop* that comes within it at any time: the crop's distance
   to the swept segment ``centre ∓ (0, v·s/2)`` is at most the radius (:func:`swept_hits`, DESIGN §16). The
   robot's travel during the valve time (``γ·s`` = 5.5 mm for 11 ms) is not smeared into the footprint.

Replanning only when something changed
--------------------------------------
With ``reuse_plans`` (the default) the planner solves only in frames where a new batch arrived, and otherwise
keeps the previous plan minus what was committed. This is exact, not a heuristic: let ``P`` be optimal at
frame ``f`` and ``C`` the prefixes committed from it. Every plan ``Q`` feasible at frame ``f+1`` (from the
committed states, over the remaining weeds) extended by ``C`` is feasible at ``f`` (a head's later free time
only tightens its first move, and a committed head's first move in ``Q`` is the pair move after its last
commitment), and the objective is additive, so ``value(Q) ≤ value(P) − value(C) = value(P − C)``. ``P − C`` is
itself feasible at ``f+1`` because every first target not committed has its latest start after ``t_{f+1}``.
Hence ``P − C`` is optimal at ``f+1`` and the result equals replanning every frame, up to ties between
equally good plans (and the flow solver's documented cost quantum); ``tests/sim`` runs both and compares.
Set ``run.reuse_plans = false`` to replan every frame.

Objective ``hits``
------------------
With ``run.objective = "hits"`` (DESIGN "Cover-aware planning") the planner step plans spray points with the
coverage solver ``cover-lanes`` (the instance carries the platform's ``footprint``): a route is a list of stops,
each a point and the targets within ``footprint/2`` of it. Committing a stop commits every pending target it
covers; the valve step sprays at the stop's point (moved by the source's aim correction of its first target).
For the dividing strategies each head plans spray points over its own share of the weeds. With ``pass_speed > 0``
each stop also carries its crossing velocity (DESIGN §13/§15) and is committed and sprayed like a ``targets`` crossing
(its covers: the targets within the radius of both window ends). Targets are dropped
once every head has passed them by more than the footprint's radius (a weed outside the stroke can still be hit
from inside it). The reuse argument above assumes an exact solver; with the heuristic ``cover-lanes`` keeping the
previous plan is a choice, not a theorem.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from bonnbot_opt import kinematics
from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.model import OBJECTIVES, Crop, Head, Instance, Weed
from bonnbot_opt.planning import assignment
from bonnbot_opt.planning.planner import plan as core_plan
from bonnbot_opt.sim.fields import Field, make_field
from bonnbot_opt.sim.fly_plan import crossing_joint_plan, moving_hits, warm_mu
from bonnbot_opt.sim.motion import CommittedMove, make_brake, make_move, make_transfer
from bonnbot_opt.sim.platform import Camera, SimConfig
from bonnbot_opt.sim.zones import field_zones, with_field_zones
from bonnbot_opt.solvers.base import available_solvers

log = logging.getLogger(__name__)

#: Options of the online ``hits`` plans: no LP bound per frame (the offline reference gets one where cheap).
ONLINE_COVER_OPTIONS = {"bound": "hittable"}

# Load the solver registry now, under the import lock. solvers/base.py's lazy _load_builtin() sets its "loaded" flag
# before importing the solver modules, so threads that plan concurrently for the first time (Dask thread workers)
# can see an empty registry ("unknown solver 'dag-dp'; known: "). Loading it at import avoids that race.
available_solvers()
_warm = False


def warm_up() -> None:
    """Solve one tiny joint instance once per process, so the first frame's planning time does not include the
    lazy import of OR-Tools' min-cost flow (~40 ms), as a controller would warm up at start-up."""
    global _warm
    if _warm:
        return
    from bonnbot_opt.planning.instances import random_instance

    core_plan(random_instance(6, 2, 40.0, "paper", 0, ahead=0.3), assign="joint")
    _warm = True


UNKNOWN, PENDING, COMMITTED, DROPPED = 0, 1, 2, 3
#: A target is committed when its latest start is less than this (s) after the next frame: the next frame's
#: plan then always has a strictly positive slack for every uncommitted first move.
COMMIT_MARGIN_S = 1e-6


@dataclass(frozen=True, eq=False)
class Detections:
    """What the detector stand-in will report, drawn once per field and seed (lane frame, m and s).

    ``xy``: detected position of every weed (true position + noise; ``y`` clipped to the stroke);
    ``detected``: whether it is ever detected; ``available``: when the planner can first use it (s).
    """

    xy: np.ndarray
    detected: np.ndarray
    available: np.ndarray
    segment: np.ndarray

    #: Field weed behind each target (``-1``: none, e.g. a false positive); ``None``: target ``j`` is weed ``j``
    #: (the built-in stand-in). Other sources of detections (:mod:`bonnbot_opt.sim.perception_link`) set it.
    weed_index: np.ndarray | None = None

    def aim(self, target: int, t: float) -> np.ndarray:
        """Where a spray aimed at ``target`` at time ``t`` (s) lands, lane frame (m). The built-in stand-in knows
        the robot's pose exactly, so it lands on the detected position; a source with a pose estimate overrides
        this so that localisation error shows up in the hit test."""
        return np.asarray(self.xy[target])


def detections(fld: Field, camera: Camera, stroke: Sequence[float], robot_speed: float, seed: int) -> Detections:
    """The detector stand-in's output for ``fld`` (see the module docstring, step 2)."""
    n = fld.n_weeds
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xDE7EC7]))
    noise = rng.normal(0.0, camera.position_noise, (n, 2)) if camera.position_noise > 0 else np.zeros((n, 2))
    draw = rng.random(n)
    xy = fld.weeds + noise
    xy[:, 1] = np.clip(xy[:, 1], stroke[0], stroke[1])
    centre = 0.5 * (stroke[0] + stroke[1])
    in_view = np.abs(fld.weeds[:, 1] - centre) <= camera.width / 2 + 1e-12
    detected = in_view & (draw < camera.detect_prob)
    segment = np.floor(np.maximum(fld.weeds[:, 0], 0.0) / camera.length).astype(np.int64)
    available = segment * camera.length / robot_speed + camera.latency
    return Detections(xy, detected, available, segment)


@dataclass(frozen=True)
class Stop:
    """One planned spray of a head: the point (lane frame, m) and the targets it covers (target indices)."""

    x: float
    y: float
    targets: tuple[int, ...]
    speed: float = 0.0  # m/s, fly-through: the lateral velocity the nozzle crosses the point at (0: a stop)


@dataclass
class RunResult:
    """Everything a run produced. Times in s (simulation clock), positions in the lane frame (m)."""

    config: SimConfig
    assign: str
    field: Field
    detections: Detections
    heads0: list[Head]
    sprays: np.ndarray  # (k, 3): head, weed (field index), passing time T
    moves: list[CommittedMove]
    weed_hit: np.ndarray  # bool per field weed
    crop_hit: np.ndarray  # bool per crop
    collateral: int  # weeds hit that were not a spray's target
    plan_times: list[float]  # wall time (s) of the planner step in every frame in which it solved
    frames: int
    wall_s: float
    x0: float
    stats: dict[str, Any] = dataclasses.field(default_factory=dict)  # the class has a `field` attribute
    objective: str = "targets"
    spray_xy: np.ndarray | None = None  # (k, 2): each spray's planned point, lane frame (m)
    targeted_weeds: int = 0  # field weeds that some spray aimed to hit (its target, or within its planned footprint)
    spray_targets: list[tuple[int, ...]] | None = None  # the targets each spray covers (its stop's), in spray order
    spray_speeds: np.ndarray | None = None  # (k,): each spray's crossing velocity (m/s; fly-through, 0: a stop)

    @property
    def n_heads(self) -> int:
        return len(self.heads0)

    def travel_per_head(self) -> np.ndarray:
        """``Σ |Δy|`` (m) of every head over the run: between the ends of its moves (for a crossing, the window's
        ``|v|·s`` too)."""
        out = np.zeros(self.n_heads)
        s = float(self.config.platform.axis()[1])
        for m in self.moves:
            out[m.head] += abs(m.y_to - m.y_from) + abs(m.v_to) * s
        return out

    def moves_of(self, head: int) -> list[CommittedMove]:
        return [m for m in self.moves if m.head == head]


class Simulator:
    """One online run of ``assign`` on ``field`` (made from ``config.field`` and the seed when not given).

    Use :meth:`run`, or drive it frame by frame with :meth:`make_step` (``True`` while frames remain).

    ``det`` replaces the detector stand-in's output (step 2) with another source's targets in the lane frame —
    their positions, when each becomes known, the field weed behind each (``weed_index``) and where a spray aimed
    at one lands (:meth:`Detections.aim`); the perception chain is one (:mod:`bonnbot_opt.sim.perception_link`).
    The platform, the planner and the hit test against the field's true weeds and crops are the same.
    """

    def __init__(self, config: SimConfig, fld: Field | None = None, *, assign: str | None = None,
                 reuse_plans: bool | None = None, det: Detections | None = None, objective: str | None = None,
                 warm_start: bool = False) -> None:
        config.validate()
        #: fly-through, joint: plan each frame from the previous frame's routes and multipliers (``lagrange``'s warm
        #: start: a few subgradient steps and exact per-head re-plans) instead of a cold ``lagrange`` solve (DESIGN §15)
        self.warm_start = bool(warm_start)
        self._warm_mu: dict[int, float] = {}  # the last warm plan's multipliers (lagrange's warm_mu)
        self.config = config
        p, cam = config.platform, config.camera
        self.assign = assignment.check_strategy(assign or config.run.assign)
        self.objective = objective or config.run.objective
        if self.objective not in OBJECTIVES:
            raise InvalidInputError("objective", f"must be one of {', '.join(OBJECTIVES)}, got {self.objective!r}")
        self.reuse = config.run.reuse_plans if reuse_plans is None else bool(reuse_plans)
        self.field = fld if fld is not None else make_field(config.field, tuple(p.stroke), config.run.seed)
        self.axis, self.spray_time = p.axis()
        self.gamma = float(p.robot_speed)
        self.heads0 = p.initial_heads()
        self.n_heads = len(self.heads0)
        self.offsets = np.array([h.offset for h in self.heads0])
        self.x0 = -float(cam.gap)
        self.fps = float(cam.frame_rate)
        # the detector stand-in's output, or (``det``) another source's targets, e.g. the perception chain's
        given = det is not None
        self.det = det if det is not None else detections(self.field, cam, tuple(p.stroke), self.gamma,
                                                          config.run.seed)
        n = len(self.det.xy)  # targets: the field's weeds for the stand-in, the reported ones for another source
        nw = self.field.n_weeds
        self._target_weed = (np.arange(n, dtype=np.int64) if self.det.weed_index is None
                             else np.asarray(self.det.weed_index, dtype=np.int64))
        self.state = np.full(n, UNKNOWN, dtype=np.int8)
        self.owner = np.full(n, -1, dtype=np.int64)
        self.routes: list[list[Stop]] = [[] for _ in range(self.n_heads)]
        self.y_c = np.array([h.y for h in self.heads0], dtype=float)
        self.tfree_c = np.zeros(self.n_heads)
        self.v_c = np.zeros(self.n_heads)  # the committed velocity at tfree_c (fly-through: a crossing's end state)
        self.pass_speed, self.pass_levels = float(p.pass_speed), int(p.pass_levels)
        self.queue: list[deque[tuple[float, Stop]]] = [deque() for _ in range(self.n_heads)]
        self.moves: list[CommittedMove] = []
        self.sprays: list[tuple[int, int, float]] = []
        self.spray_xy: list[tuple[float, float]] = []
        self.spray_targets: list[tuple[int, ...]] = []
        self.spray_speeds: list[float] = []
        self.weed_hit = np.zeros(nw, dtype=bool)
        self.crop_hit = np.zeros(len(self.field.crops), dtype=bool)
        self.targeted = np.zeros(nw, dtype=bool)  # field weeds that were a spray's target
        self.unsafe = np.zeros(n, dtype=bool)  # targets dropped because no crop-safe point hits them (DESIGN §16)
        self.zones = field_zones(config.field.zones)  # no-spray zones, lane frame (DESIGN §16)
        self.in_zone = np.zeros(n, dtype=bool)  # targets dropped because their disc touches a zone
        self.radius = float(p.footprint) / 2
        self._weed_tree = cKDTree(self.field.weeds) if nw else None
        self._crop_tree = cKDTree(self.field.crops) if len(self.field.crops) else None
        det_idx = np.nonzero(self.det.detected)[0]
        self._arrivals = det_idx[np.lexsort((det_idx, self.det.available[det_idx]))]
        self._next_arrival = 0
        self._new = np.zeros(0, dtype=np.int64)
        self.plan_times: list[float] = []
        self.solves = 0
        self.frame = 0
        self.now = 0.0
        self.robot_x = self.x0
        # the last head passes the lane's end at t_end; one frame more lets the valves finish
        x_last = self.field.length
        if given and self.det.detected.any():  # another source's targets may lie past the lane's end (estimates)
            x_last = max(x_last, float(self.det.xy[self.det.detected, 0].max()))
        self.t_end = (x_last - self.x0 + float(self.offsets.max())) / self.gamma
        self._joint_solver = "dag-dp" if self.n_heads == 1 else None
        warm_up()

    # ------------------------------------------------------------------ helpers
    def passing_time(self, weed: int, head: int) -> float:
        """When the detected position of ``weed`` passes head ``head`` (s, simulation clock)."""
        return float((self.det.xy[weed, 0] - self.x0 + self.offsets[head]) / self.gamma)

    def stop_time(self, stop: Stop, head: int) -> float:
        """When the point of ``stop`` passes head ``head`` (s, simulation clock)."""
        return float((stop.x - self.x0 + self.offsets[head]) / self.gamma)

    def target_stop(self, j: int) -> Stop:
        """Target ``j`` as a stop of its own (objective ``targets``)."""
        return Stop(float(self.det.xy[j, 0]), float(self.det.xy[j, 1]), (int(j),))

    def instance(self, weeds: np.ndarray, heads: list[int] | None = None) -> Instance:
        """The robot-frame instance at the current frame: ``weeds`` (field indices, used as ids) and the heads'
        committed states (ids = head indices)."""
        heads = list(range(self.n_heads)) if heads is None else heads
        hs = [Head(i, float(self.y_c[i]), float(self.offsets[i]), max(0.0, float(self.tfree_c[i] - self.now)),
                   float(self.v_c[i])) for i in heads]
        xs = self.det.xy[weeds, 0] - self.robot_x
        ys = self.det.xy[weeds, 1]
        ws = [Weed(int(j), float(x), float(y)) for j, x, y in zip(weeds.tolist(), xs.tolist(), ys.tolist(),
                                                                  strict=True)]
        footprint = self.config.platform.planning_footprint() if self.objective == "hits" else None
        inst = Instance(self.gamma, self.axis, self.spray_time, tuple(hs), tuple(ws), footprint, self.pass_speed,
                        self.pass_levels)
        inst = with_field_crops(inst, self.field.crops, self.robot_x, self.config.platform.crop_exclusion())
        return with_field_zones(inst, self.zones, self.robot_x, self.radius + self.config.field.zone_clearance)

    @property
    def done(self) -> bool:
        return self.now > self.t_end and not any(self.queue)

    # ------------------------------------------------------------------ the steps
    def field_step(self) -> None:
        """Advance the robot: the first axis is at lane ``x = x0 + γ·t``."""
        self.now = self.frame / self.fps
        self.robot_x = self.x0 + self.gamma * self.now

    def detector_step(self) -> np.ndarray:
        """Release every batch whose detections are available by now; returns the new weeds' indices."""
        start = self._next_arrival
        arr, avail = self._arrivals, self.det.available
        k = start
        while k < len(arr) and avail[arr[k]] <= self.now + 1e-12:
            k += 1
        self._next_arrival = k
        self._new = arr[start:k]
        self.state[self._new] = PENDING
        return self._new

    def planner_step(self) -> None:
        """Assign the new batch (dividing strategies) and re-plan the routes (see the module docstring)."""
        new = self._new
        pending = self.state == PENDING
        if not pending.any():
            self.routes = [[] for _ in range(self.n_heads)]
            return
        if self.reuse and new.size == 0:
            return
        t0 = time.perf_counter()
        if self.assign == "joint":
            self._plan_joint(np.nonzero(pending)[0])
        else:
            if new.size:
                self._assign_batch(new)
            self._plan_divided()
        self.plan_times.append(time.perf_counter() - t0)
        self.solves += 1

    def heads_step(self) -> None:
        """Commit every first target whose move must start before the next frame, and start its move.

        Fly-through: a head moving at its committed state (a crossing's end) cannot wait, so its next target is
        committed in the frame before that state's time, and a moving head with nothing planned brakes then."""
        nxt = (self.frame + 1) / self.fps
        v, a = self.axis.v_max, self.axis.a_max
        for i in range(self.n_heads):
            route = self.routes[i]
            while True:
                moving = self.v_c[i] != 0
                if not route:
                    if moving and self.tfree_c[i] < nxt + COMMIT_MARGIN_S:
                        self.moves.append(make_brake(i, float(self.tfree_c[i]), float(self.y_c[i]),
                                                     float(self.v_c[i]), a))
                        self.y_c[i], self.tfree_c[i], self.v_c[i] = self.moves[-1].y_to, self.moves[-1].t_end, 0.0
                    break
                stop = route[0]
                j = stop.targets[0]
                t_target = self.stop_time(stop, i)
                y, vj = stop.y, stop.speed
                y_in = y - vj * self.spray_time / 2  # where the window opens
                if moving:  # no waiting: the transfer starts at the committed state's time
                    latest = float(self.tfree_c[i])
                elif vj == 0:
                    latest = t_target - kinematics.move_time_scalar(y - self.y_c[i], v, a)
                else:
                    t_min = kinematics.transfer_times(y_in - self.y_c[i], 0.0, vj, v, a)[0]
                    latest = t_target - float(t_min)
                if latest >= nxt + COMMIT_MARGIN_S:
                    break
                start = max(self.now, float(self.tfree_c[i]))
                if start > latest + kinematics.FEAS_TOL:  # cannot happen for a plan from the core; keep honest
                    raise RuntimeError(f"head {i}: target {j} committed {start - latest:.3g} s too late")
                if not moving and vj == 0:  # rest to rest, as without fly-through
                    self.moves.append(make_move(i, j, min(start, latest), float(self.y_c[i]), y, t_target, v, a))
                    self.y_c[i] = y
                else:
                    self.moves.append(make_transfer(i, j, start, float(self.y_c[i]), float(self.v_c[i]), y_in, vj,
                                                    t_target, self.spray_time, v, a))
                    self.y_c[i] = y + vj * self.spray_time / 2  # where the window closes
                self.v_c[i] = vj
                self.tfree_c[i] = t_target + self.spray_time
                covered = np.asarray(stop.targets, dtype=np.int64)
                self.state[covered[self.state[covered] == PENDING]] = COMMITTED
                self.queue[i].append((t_target, stop))
                route.pop(0)

    def valves_step(self) -> None:
        """Spray every committed target passing before the next frame and test the footprint."""
        nxt = (self.frame + 1) / self.fps
        for i in range(self.n_heads):
            q = self.queue[i]
            while q and q[0][0] < nxt:
                t_target, stop = q.popleft()
                j = stop.targets[0]
                self.sprays.append((i, j, t_target))
                self.spray_xy.append((stop.x, stop.y))
                self.spray_targets.append(tuple(int(k) for k in stop.targets))
                self.spray_speeds.append(stop.speed)
                for k in stop.targets:
                    if self._target_weed[k] >= 0:
                        self.targeted[self._target_weed[k]] = True
                # the source's aim correction of the first target, applied to the stop's point
                centre = self.det.aim(j, t_target) + (np.array([stop.x, stop.y]) - self.det.xy[j])
                # a moving nozzle hits what stays within the radius through the window (both window ends)
                if self._weed_tree is not None:
                    self.weed_hit[moving_hits(self._weed_tree, centre, stop.speed, self.spray_time, self.radius)] = True
                if self._crop_tree is not None:  # a crop is wet by any moment of the window (DESIGN §16)
                    self.crop_hit[swept_hits(self._crop_tree, centre, stop.speed, self.spray_time, self.radius)] = True

    def make_step(self) -> bool:
        """Run one frame (all five steps); ``False`` once the run is over."""
        if self.done:
            return False
        self.field_step()
        self.detector_step()
        self.planner_step()
        self.heads_step()
        self.valves_step()
        self.frame += 1
        return True

    def run(self) -> RunResult:
        """Run every frame to the end of the lane and return the record."""
        t0 = time.perf_counter()
        while self.make_step():
            pass
        wall = time.perf_counter() - t0
        sprays = np.array(self.sprays, dtype=float).reshape(-1, 3)
        log.info("%s: %d frames, %d solves, %d sprays in %.3f s", self.assign, self.frame, self.solves,
                 len(sprays), wall)
        return RunResult(self.config, self.assign, self.field, self.det, self.heads0, sprays, self.moves,
                         self.weed_hit.copy(), self.crop_hit.copy(), int((self.weed_hit & ~self.targeted).sum()),
                         list(self.plan_times),
                         self.frame, wall, self.x0, {"solves": self.solves, "reuse_plans": self.reuse,
                                                     "unsafe_targets": int(self.unsafe.sum()),
                                                     "in_zone": np.nonzero(self.in_zone)[0].tolist()},
                         self.objective, np.array(self.spray_xy, dtype=float).reshape(-1, 2),
                         int(self.targeted.sum()), list(self.spray_targets), np.array(self.spray_speeds, dtype=float))

    # ------------------------------------------------------------------ planning
    def _routes_of(self, p: Any) -> list[list[Stop]]:
        """A core plan's routes as stops (lane frame)."""
        if self.objective == "hits":
            return [[Stop(sp.x + self.robot_x, sp.y, tuple(int(w) for w in sp.covers), sp.speed or 0.0)
                     for sp in r.sprays] for r in p.routes]
        if self.pass_speed > 0:
            return [[dataclasses.replace(self.target_stop(int(j)), speed=r.speed_of(k)) for k, j in enumerate(r.weeds)]
                    for r in p.routes]
        return [[self.target_stop(int(j)) for j in r.weeds] for r in p.routes]

    def _drop(self, p: Any, weeds: np.ndarray) -> None:
        """Drop targets that can no longer be sprayed: unreachable ones (``targets``; reachability only shrinks
        as committed states advance), or, for ``hits``, those every head has passed by more than the radius."""
        if self.objective == "hits":
            x = self.det.xy[weeds, 0] - self.robot_x
            gone = weeds[x + float(self.offsets.max()) < -self.radius]
            self.state[gone] = DROPPED
        elif p.unreachable:
            self.state[np.asarray(p.unreachable, dtype=np.int64)] = DROPPED
        if p.unsafe:  # no allowed spray point can hit them (DESIGN §16); the crops do not move
            unsafe = np.asarray(p.unsafe, dtype=np.int64)
            self.unsafe[unsafe[self.state[unsafe] == PENDING]] = True
            self.state[unsafe] = DROPPED
        if p.in_zone:  # their spray disc touches a no-spray zone (DESIGN §16); zones do not move
            in_zone = np.asarray(p.in_zone, dtype=np.int64)
            self.in_zone[in_zone[self.state[in_zone] == PENDING]] = True
            self.state[in_zone] = DROPPED

    def _plan_joint(self, pending: np.ndarray) -> None:
        inst = self.instance(pending)
        if self.objective == "hits":
            p = core_plan(inst, assign="joint", objective="hits", solver_options=ONLINE_COVER_OPTIONS)
        elif self.pass_speed > 0:  # fly-through: the fast joint solver when registered, else heads in order
            warm = {i: [s.targets[0] for s in r] for i, r in enumerate(self.routes)} if self.warm_start else None
            p = crossing_joint_plan(inst, warm, self._warm_mu if self.warm_start else None)
            if self.warm_start:  # the multipliers the next frame starts from (weeds gone are left out there)
                self._warm_mu = warm_mu(p.stats)
        else:
            p = core_plan(inst, assign="joint", solver=self._joint_solver)
        self.routes = self._routes_of(p)
        self._drop(p, pending)

    def _assign_batch(self, new: np.ndarray) -> None:
        inst = self.instance(new)
        reach = kinematics.start_feasibility(inst).any(axis=0)
        groups = assignment.divide(inst, self.assign, np.nonzero(reach)[0])
        for i, g in enumerate(groups):
            self.owner[new[g]] = i
        if self.objective == "hits":  # a spray nearby may still hit it: to the laterally closest head
            far = np.nonzero(~reach)[0]
            if far.size:
                self.owner[new[far]] = np.argmin(np.abs(inst.weed_y[far, None] - inst.head_y[None, :]), axis=1)
        else:
            self.state[new[~reach]] = DROPPED

    def _plan_divided(self) -> None:
        pending = self.state == PENDING
        for i in range(self.n_heads):
            mine = np.nonzero(pending & (self.owner == i))[0]
            if mine.size == 0:
                self.routes[i] = []
                continue
            inst = self.instance(mine, [i])
            if self.objective == "hits":
                p = core_plan(inst, assign="joint", objective="hits", solver_options=ONLINE_COVER_OPTIONS)
            else:
                p = core_plan(inst, assign="joint", solver="dag-dp")
            self.routes[i] = self._routes_of(p)[0]
            self._drop(p, mine)


def swept_hits(tree: cKDTree, centre: np.ndarray, v: float, spray_time: float, radius: float) -> list[int]:
    """Indices of the points of ``tree`` (lane frame, m) that a nozzle crossing ``centre`` laterally at ``v`` (m/s)
    for ``spray_time`` (s) comes within ``radius`` (m) of at *some* time of the window: their distance to the segment
    ``centre ∓ (0, |v|·s/2)`` is at most ``radius`` (``v = 0``: the disc at ``centre``). What a crop must fear."""
    if v == 0:
        return sorted(tree.query_ball_point(centre, radius))
    half = abs(v) * spray_time / 2
    near = tree.query_ball_point(centre, radius + half)
    if not near:
        return []
    d = tree.data[near] - np.asarray(centre, dtype=float)
    dy = d[:, 1] - np.clip(d[:, 1], -half, half)
    return sorted(np.asarray(near)[d[:, 0] * d[:, 0] + dy * dy <= radius * radius].tolist())


def with_field_crops(inst: Instance, crops: np.ndarray, robot_x: float, exclusion: float | None) -> Instance:
    """``inst`` (robot frame, first axis at lane ``robot_x``) with the lane's ``crops`` ((c, 2), lane frame, m) that
    can matter to its weeds, and the clearance that makes the planner's exclusion radius ``exclusion`` (m; the
    true ``footprint/2 + crop_clearance``, whatever footprint the instance plans with). ``exclusion = None``: no
    crops (the keep-out is off)."""
    if exclusion is None or not len(crops) or not inst.weeds:
        return inst
    r_plan = (inst.footprint or 0.0) / 2
    reach = r_plan + exclusion + 1e-3
    xs = inst.weed_x + robot_x
    near = (crops[:, 0] >= xs.min() - reach) & (crops[:, 0] <= xs.max() + reach)
    idx = np.nonzero(near)[0]
    return inst.with_crops([Crop(int(k), float(crops[k, 0] - robot_x), float(crops[k, 1])) for k in idx.tolist()],
                           max(0.0, exclusion - r_plan))


def simulate(config: SimConfig, fld: Field | None = None, *, assign: str | None = None,
             reuse_plans: bool | None = None, det: Detections | None = None, objective: str | None = None,
             warm_start: bool = False) -> RunResult:
    """Run one online simulation (see :class:`Simulator`); ``det`` replaces the detector stand-in's output."""
    return Simulator(config, fld, assign=assign, reuse_plans=reuse_plans, det=det, objective=objective,
                     warm_start=warm_start).run()
