"""The intervention loop that the controller node runs every cycle, in the world frame (no ROS import).

This is the receding-horizon loop of :mod:`bonnbot_opt.sim.simulator` on a real clock: weeds arrive as world
points, the robot's pose and speed come from the localisation each cycle, and the output is what the
drives and valves need — head profiles sampled in time and valve intervals at the weeds' passing times.

Clock: ``now`` is any monotonic time in seconds (the node uses ROS time). Each :meth:`Engine.cycle`:

1. maps every live target into the tool frame (:mod:`bonnbot_opt.ros.geometry`) with the current pose; the
   passing time of target ``j`` under head ``i`` is ``now + (x_j + d_i) / v`` with the measured speed ``v``
   (committed targets are re-timed every cycle, so speed changes and pose corrections are followed);
2. marks committed targets whose spray has ended as sprayed and pending targets behind the last head as missed;
3. plans the pending targets from the heads' committed states with the formal core
   (:func:`bonnbot_opt.planner.plan`: ``joint`` replans everything jointly; the dividing strategies assign
   each new batch once, as the simulator does, then route every head with the DAG DP);
4. commits a head to the first target of its route when its latest start ``T - τ`` falls within the next two
   cycles (one cycle of margin for timing jitter) and starts that rest-to-rest move at once;
5. returns the profiles (committed moves, then the planned ones at their latest start) and the valve
   intervals of the committed targets only, so a valve never opens over a target a head is not bound to.

Head profiles are the analytic rest-to-rest moves of :mod:`bonnbot_opt.sim.motion` (time-optimal, within
``v_max`` and ``a_max`` by construction; with the ``paper`` model, acceleration is unlimited and the profile
has velocity steps). :meth:`Engine.hold` stops everything: valves closed, each head decelerates at ``a_max`` to
rest where it is, and committed targets become pending again for when the data is fresh.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bonnbot_opt import assignment, kinematics
from bonnbot_opt.model import Head, Instance, Weed
from bonnbot_opt.planner import plan as core_plan
from bonnbot_opt.ros.geometry import world_to_tool

log = logging.getLogger(__name__)

PENDING, COMMITTED, SPRAYED, MISSED = 1, 2, 3, 4
STATUS_NAMES = {PENDING: "pending", COMMITTED: "committed", SPRAYED: "sprayed", MISSED: "missed"}
#: Valve opening used when neither ``controller.spray_duration`` nor ``platform.spray_time`` is set (s).
DEFAULT_SPRAY_S = 0.011
#: A target passed the last head by this much (m) is missed.
MISS_MARGIN_M = 0.05
#: Sprayed and missed targets are forgotten this long after (s), except for merging new detections.
FORGET_AFTER_S = 5.0


@dataclass(frozen=True)
class Move:
    """A rest-to-rest move of ``head`` to ``target`` (an engine target index): from ``y_from`` to ``y_to`` (m,
    stroke) starting at ``t_start`` (s, clock), lasting ``duration`` (s); the target passes at ``t_target``."""

    head: int
    target: int
    t_start: float
    y_from: float
    y_to: float
    duration: float
    t_target: float

    @property
    def t_end(self) -> float:
        return self.t_start + self.duration


def move_kinematics(u: np.ndarray, dist: float, duration: float, v_max: float, a_max: float | None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distance (m), speed (m/s) and acceleration (m/s²) along a rest-to-rest move of ``dist`` m lasting
    ``duration`` s, ``u`` s after its start (clipped to the move)."""
    u = np.asarray(u, dtype=float)
    inside = (u >= 0.0) & (u < duration)
    uc = np.clip(u, 0.0, duration)
    if dist <= 0 or duration <= 0:
        z = np.zeros_like(u)
        return z, z.copy(), z.copy()
    if a_max is None:
        s = np.minimum(v_max * uc, dist)
        return s, np.where(inside, v_max, 0.0), np.zeros_like(u)
    if dist * a_max <= v_max * v_max:  # triangular
        half = duration / 2
        first = uc <= half
        s = np.where(first, 0.5 * a_max * uc * uc, dist - 0.5 * a_max * (duration - uc) ** 2)
        v = np.where(first, a_max * uc, a_max * (duration - uc))
        a = np.where(first, a_max, -a_max)
    else:
        ta = v_max / a_max
        acc, dec = uc <= ta, uc >= duration - ta
        cruise = 0.5 * a_max * ta * ta + v_max * (uc - ta)
        s = np.where(acc, 0.5 * a_max * uc * uc, np.where(dec, dist - 0.5 * a_max * (duration - uc) ** 2, cruise))
        v = np.where(acc, a_max * uc, np.where(dec, a_max * (duration - uc), v_max))
        a = np.where(acc, a_max, np.where(dec, -a_max, 0.0))
    return s, np.where(inside, v, 0.0), np.where(inside, a, 0.0)


def sample_moves(moves: list[Move], y0: float, t: np.ndarray, v_max: float, a_max: float | None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity, acceleration of one head at clock times ``t`` from ``moves`` (sorted, disjoint),
    starting at rest at ``y0``."""
    t = np.asarray(t, dtype=float)
    p = np.full(t.shape, float(y0))
    v = np.zeros(t.shape)
    a = np.zeros(t.shape)
    for m in moves:
        after = t >= m.t_start
        if not after.any():
            continue
        sign = 1.0 if m.y_to >= m.y_from else -1.0
        s, sv, sa = move_kinematics(t[after] - m.t_start, abs(m.y_to - m.y_from), m.duration, v_max, a_max)
        p[after] = m.y_from + sign * s
        v[after] = sign * sv
        a[after] = sign * sa
    return p, v, a


@dataclass(frozen=True)
class Spray:
    """A valve interval: head (= valve) ``head`` opens at ``t_open`` and closes at ``t_close`` (s, clock) over
    engine target ``target``."""

    head: int
    target: int
    t_open: float
    t_close: float


@dataclass
class CycleOutput:
    """One cycle's result. ``t0`` is the clock time the profiles start at; ``t`` (s from ``t0``) the sample
    times; ``p, v, a`` (H, m) in m, m/s, m/s² (stroke coordinates). ``sprays``: the committed valve intervals
    not yet over. ``routes``: the planned target order per head (committed first). ``changed``: whether
    targets, commitments or times (beyond ``retime_tol_s``) differ from the previous output."""

    t0: float
    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    sprays: list[Spray]
    routes: list[list[int]]
    heads_now: np.ndarray
    plan_time_s: float
    changed: bool
    hold: bool = False
    stats: dict[str, Any] = field(default_factory=dict)


class Engine:
    """The world-frame intervention loop (see the module docstring).

    ``platform``: a :class:`~bonnbot_opt.sim.platform.Platform`; ``assign``: the strategy; ``mount``: a
    :class:`~bonnbot_opt.ros.config.ToolMount`; ``period_s``: the cycle period (s); ``merge_radius`` (m),
    ``trajectory_dt`` (s), ``min_speed`` (m/s), ``spray_duration`` (s; 0: the platform's spray time).
    """

    def __init__(self, platform: Any, assign: str, mount: Any, *, period_s: float, merge_radius: float = 0.025,
                 trajectory_dt: float = 0.01, min_speed: float = 0.05, spray_duration: float = 0.0,
                 retime_tol_s: float = 0.002) -> None:
        self.platform = platform
        self.assign = assignment.check_strategy(assign)
        self.axis, self.spray_time = platform.axis()
        self.lo, self.hi = float(self.axis.stroke_lo), float(self.axis.stroke_hi)
        self.v_max, self.a_max = float(self.axis.v_max), self.axis.a_max
        heads = platform.initial_heads()
        self.n_heads = len(heads)
        self.offsets = np.array([h.offset for h in heads], dtype=float)
        self.mount_x, self.mount_y = float(mount.x), float(mount.y)
        self.period = float(period_s)
        self.merge_radius = float(merge_radius)
        self.dt = float(trajectory_dt)
        self.min_speed = float(min_speed)
        self.spray_s = float(spray_duration) or float(platform.spray_time) or DEFAULT_SPRAY_S
        self.retime_tol = float(retime_tol_s)
        self._joint_solver = "dag-dp" if self.n_heads == 1 else None
        # targets (grow-only arrays; ``live`` indexes the ones still in play)
        self.xy = np.zeros((0, 2))
        self.status = np.zeros(0, dtype=np.int8)
        self.owner = np.zeros(0, dtype=np.int64)
        self.t_target = np.zeros(0)
        self.t_done = np.zeros(0)
        self._new: list[int] = []
        # heads: where each rests after its committed moves, from when it is free, the moves themselves
        self.base_y = np.array([h.y for h in heads], dtype=float)
        self.y_c = self.base_y.copy()
        self.tfree_c = np.full(self.n_heads, -math.inf)
        self.moves: list[list[Move]] = [[] for _ in range(self.n_heads)]
        self.routes: list[list[int]] = [[] for _ in range(self.n_heads)]
        self._last_sig: tuple[Any, ...] | None = None
        self._last_times: np.ndarray = np.zeros(0)
        self.solves = 0
        self.duplicates = 0

    # ------------------------------------------------------------------ targets
    @property
    def n_targets(self) -> int:
        return len(self.status)

    def counts(self) -> dict[str, int]:
        """How many targets are in each state."""
        return {name: int((self.status == code).sum()) for code, name in STATUS_NAMES.items()}

    def add_detections(self, xy: np.ndarray, now: float | None = None) -> int:
        """Add world points ``(n, 2)`` (m); a point within ``merge_radius`` of a known target (or of an earlier
        point of the same call) is the same weed. Returns how many new targets were added."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        known = self.xy
        fresh: list[np.ndarray] = []
        r2 = self.merge_radius ** 2
        for p in xy:
            if len(known) and float(np.min(np.sum((known - p) ** 2, axis=1))) <= r2:
                self.duplicates += 1
                continue
            if fresh and float(np.min(np.sum((np.array(fresh) - p) ** 2, axis=1))) <= r2:
                self.duplicates += 1
                continue
            fresh.append(p)
        if not fresh:
            return 0
        k0 = self.n_targets
        new = np.array(fresh)
        self.xy = np.vstack([self.xy, new])
        n = len(new)
        self.status = np.concatenate([self.status, np.full(n, PENDING, dtype=np.int8)])
        self.owner = np.concatenate([self.owner, np.full(n, -1, dtype=np.int64)])
        self.t_target = np.concatenate([self.t_target, np.full(n, math.nan)])
        self.t_done = np.concatenate([self.t_done, np.full(n, math.nan)])
        self._new.extend(range(k0, k0 + n))
        return n

    # ------------------------------------------------------------------ the cycle
    def _tool(self, idx: np.ndarray, pose: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
        return world_to_tool(self.xy[idx], pose, self.mount_x, self.mount_y)

    def _instance(self, idx: np.ndarray, xs: np.ndarray, ys: np.ndarray, speed: float, now: float,
                  heads: list[int] | None = None) -> Instance:
        heads = list(range(self.n_heads)) if heads is None else heads
        hs = tuple(Head(i, float(self.y_c[i]), float(self.offsets[i]), max(0.0, float(self.tfree_c[i] - now)))
                   for i in heads)
        ws = tuple(Weed(int(j), float(x), float(y)) for j, x, y in zip(idx.tolist(), xs.tolist(), ys.tolist(),
                                                                       strict=True))
        return Instance(float(speed), self.axis, self.spray_time, hs, ws)

    def _prune(self, now: float) -> None:
        """Fold moves that ended into each head's rest position."""
        for i in range(self.n_heads):
            keep = []
            for m in self.moves[i]:
                if m.t_end <= now and m.t_target + self.spray_s <= now:
                    self.base_y[i] = m.y_to
                else:
                    keep.append(m)
            self.moves[i] = keep

    def cycle(self, now: float, pose: tuple[float, float, float], speed: float) -> CycleOutput:
        """Run one cycle at clock time ``now`` (s) with the robot's world ``pose`` (m, m, rad) and forward
        ``speed`` (m/s). See the module docstring."""
        t_start = time.perf_counter()
        moving = math.isfinite(speed) and speed >= self.min_speed
        live = np.nonzero((self.status == PENDING) | (self.status == COMMITTED))[0]
        xs, ys = self._tool(live, pose)
        pos = {int(j): k for k, j in enumerate(live.tolist())}
        d_max = float(self.offsets.max())
        # 1-2: re-time committed targets, retire sprayed ones, miss the passed ones
        if moving:
            for i in range(self.n_heads):
                for m_k, m in enumerate(self.moves[i]):
                    j = m.target
                    if self.status[j] != COMMITTED:
                        continue
                    t_new = now + (xs[pos[j]] + self.offsets[i]) / speed
                    if abs(t_new - m.t_target) > 1e-9:
                        self.moves[i][m_k] = Move(m.head, m.target, m.t_start, m.y_from, m.y_to, m.duration, t_new)
                    self.t_target[j] = t_new
                last = [m for m in self.moves[i] if self.status[m.target] == COMMITTED]
                if last:
                    self.tfree_c[i] = last[-1].t_target + self.spray_time
        for j in live.tolist() if moving else []:  # a stopped robot passes nothing
            if self.status[j] == COMMITTED and self.t_target[j] + self.spray_s <= now:
                self.status[j] = SPRAYED
                self.t_done[j] = now
            elif self.status[j] == PENDING and xs[pos[j]] + d_max < -MISS_MARGIN_M:
                self.status[j] = MISSED
                self.t_done[j] = now
        self._prune(now)
        # 3: plan
        plan_s = 0.0
        pending = np.array([j for j in live.tolist() if self.status[j] == PENDING], dtype=np.int64)
        if moving and pending.size:
            k = np.array([pos[j] for j in pending.tolist()], dtype=np.int64)
            px, py = xs[k], ys[k]
            t0 = time.perf_counter()
            self._plan(pending, px, py, speed, now)
            plan_s = time.perf_counter() - t0
            self.solves += 1
            # 4: commit
            self._commit(pending, px, py, speed, now)
        else:
            self.routes = [[] for _ in range(self.n_heads)]
        self._new = [] if moving else self._new
        out = self._output(now, pending, xs, ys, pos, speed if moving else 0.0)
        out.plan_time_s = plan_s
        out.stats.update(self.counts())
        out.stats.update(cycle_s=time.perf_counter() - t_start, moving=moving, solves=self.solves,
                         duplicates=self.duplicates)
        return out

    def _plan(self, pending: np.ndarray, px: np.ndarray, py: np.ndarray, speed: float, now: float) -> None:
        if self.assign == "joint":
            p = core_plan(self._instance(pending, px, py, speed, now), assign="joint", solver=self._joint_solver)
            self.routes = [list(r.weeds) for r in p.routes]
            return
        new = [j for j in self._new if self.status[j] == PENDING and self.owner[j] < 0]
        if new:
            sel = np.isin(pending, new)
            inst = self._instance(pending[sel], px[sel], py[sel], speed, now)
            reach = kinematics.start_feasibility(inst).any(axis=0)
            groups = assignment.divide(inst, self.assign, np.nonzero(reach)[0])
            for i, g in enumerate(groups):
                self.owner[pending[sel][g]] = i
        self.routes = [[] for _ in range(self.n_heads)]
        for i in range(self.n_heads):
            mine = self.owner[pending] == i
            if not mine.any():
                continue
            p = core_plan(self._instance(pending[mine], px[mine], py[mine], speed, now, [i]), assign="joint",
                          solver="dag-dp")
            self.routes[i] = list(p.routes[0].weeds)

    def _commit(self, pending: np.ndarray, px: np.ndarray, py: np.ndarray, speed: float, now: float) -> None:
        where = {int(j): k for k, j in enumerate(pending.tolist())}
        horizon = now + 2.0 * self.period
        for i in range(self.n_heads):
            route = self.routes[i]
            while route:
                j = route[0]
                k = where[j]
                t_target = now + (px[k] + self.offsets[i]) / speed
                y = float(py[k])
                tau = kinematics.move_time_scalar(y - self.y_c[i], self.v_max, self.a_max)
                latest = t_target - tau
                if latest >= horizon:
                    break
                start = max(now, float(self.tfree_c[i]))
                if start > latest + 1e-6:  # the plan said feasible at ``now``: only rounding gets here
                    log.warning("head %d: target %d is %.3g s too late; left for the next plan", i, j, start - latest)
                    break
                self.moves[i].append(Move(i, j, min(start, latest), float(self.y_c[i]), y, tau, t_target))
                self.y_c[i] = y
                self.tfree_c[i] = t_target + self.spray_time
                self.status[j] = COMMITTED
                self.owner[j] = i
                self.t_target[j] = t_target
                route.pop(0)

    def _planned_moves(self, i: int, xs: np.ndarray, ys: np.ndarray, pos: dict[int, int], speed: float,
                       now: float) -> list[Move]:
        """The uncommitted rest of head ``i``'s route, each move at its latest start."""
        out: list[Move] = []
        y_prev, free = float(self.y_c[i]), float(self.tfree_c[i])
        for j in self.routes[i]:
            k = pos[j]
            t_target = now + (xs[k] + self.offsets[i]) / speed
            y = float(ys[k])
            tau = kinematics.move_time_scalar(y - y_prev, self.v_max, self.a_max)
            start = max(t_target - tau, free, now)
            out.append(Move(i, j, start, y_prev, y, tau, t_target))
            y_prev, free = y, t_target + self.spray_time
        return out

    def _output(self, now: float, pending: np.ndarray, xs: np.ndarray, ys: np.ndarray, pos: dict[int, int],
                speed: float) -> CycleOutput:
        all_moves = []
        t_last = now
        for i in range(self.n_heads):
            planned = self._planned_moves(i, xs, ys, pos, speed, now) if speed > 0 else []
            ms = self.moves[i] + planned
            all_moves.append(ms)
            for m in ms:
                t_last = max(t_last, m.t_end, m.t_target + self.spray_s)
        horizon = min(max(t_last - now, 0.0), 30.0)
        m_pts = int(math.floor(horizon / self.dt + 1e-9)) + 2
        t_rel = np.arange(m_pts) * self.dt
        P = np.empty((self.n_heads, m_pts))
        V = np.empty_like(P)
        A = np.empty_like(P)
        now_y = np.empty(self.n_heads)
        for i, ms in enumerate(all_moves):
            P[i], V[i], A[i] = sample_moves(ms, self.base_y[i], now + t_rel, self.v_max, self.a_max)
            now_y[i] = P[i, 0]
        sprays = [Spray(i, m.target, m.t_target, m.t_target + self.spray_s)
                  for i in range(self.n_heads) for m in self.moves[i]
                  if speed > 0 and self.status[m.target] == COMMITTED and m.t_target + self.spray_s > now]
        routes = [[m.target for m in ms] for ms in all_moves]
        sig = tuple((m.head, m.target) for ms in all_moves for m in ms)
        times = np.array([x for ms in all_moves for m in ms for x in (m.t_start, m.t_target)])
        changed = (sig != self._last_sig or len(times) != len(self._last_times)
                   or (len(times) > 0 and float(np.max(np.abs(times - self._last_times))) > self.retime_tol))
        if changed:
            self._last_sig, self._last_times = sig, times
        return CycleOutput(now, t_rel, P, V, A, sprays, routes, now_y, 0.0, bool(changed))

    # ------------------------------------------------------------------ safety
    def hold(self, now: float) -> CycleOutput:
        """Stop at ``now``: no sprays; every head decelerates at ``a_max`` to rest; committed targets go back to
        pending. The output's profile is that stop (two samples per head: now and at rest)."""
        p_now = np.empty(self.n_heads)
        v_now = np.empty(self.n_heads)
        for i in range(self.n_heads):
            p, v, _ = sample_moves(self.moves[i], self.base_y[i], np.array([now]), self.v_max, self.a_max)
            p_now[i], v_now[i] = float(p[0]), float(v[0])
        if self.a_max is None:  # unlimited deceleration: the head stops where it is
            a = 0.0
            t_stop = np.zeros(self.n_heads)
            p_stop = p_now.copy()
        else:
            a = float(self.a_max)
            t_stop = np.abs(v_now) / a
            p_stop = np.clip(p_now + np.sign(v_now) * v_now ** 2 / (2 * a), self.lo, self.hi)
        for i in range(self.n_heads):
            for m in self.moves[i]:
                if self.status[m.target] == COMMITTED:
                    self.status[m.target] = PENDING
                    self.owner[m.target] = -1 if self.assign == "joint" else self.owner[m.target]
            self.moves[i] = []
            self.base_y[i] = self.y_c[i] = float(p_stop[i])
            self.tfree_c[i] = now + float(t_stop[i])
        self.routes = [[] for _ in range(self.n_heads)]
        ts = float(t_stop.max())
        if ts > 0:
            t_rel = np.array([0.0, ts])
            acc = -np.sign(v_now) * a
            P = np.column_stack([p_now, p_stop])
            V = np.column_stack([v_now, np.zeros(self.n_heads)])
            A = np.column_stack([acc, np.zeros(self.n_heads)])
        else:
            t_rel = np.array([0.0])
            P, V, A = p_stop[:, None].copy(), np.zeros((self.n_heads, 1)), np.zeros((self.n_heads, 1))
        self._last_sig, self._last_times = None, np.zeros(0)
        out = CycleOutput(now, t_rel, P, V, A, [], [[] for _ in range(self.n_heads)], p_now, 0.0, True, hold=True)
        out.stats.update(self.counts())
        return out

    def set_rest(self, head: int, y: float, now: float) -> None:
        """Head ``head`` is at rest at ``y`` (m, stroke; e.g. as read from its drive) from ``now`` on; its
        committed moves are dropped (call after :meth:`hold`)."""
        for m in self.moves[head]:
            if self.status[m.target] == COMMITTED:
                self.status[m.target] = PENDING
        self.moves[head] = []
        self.base_y[head] = self.y_c[head] = float(np.clip(y, self.lo, self.hi))
        self.tfree_c[head] = float(now)
        self._last_sig = None

    def forget(self, now: float) -> None:
        """Drop sprayed and missed targets older than :data:`FORGET_AFTER_S` (keeps long runs bounded)."""
        old = ((self.status == SPRAYED) | (self.status == MISSED)) & (now - self.t_done > FORGET_AFTER_S)
        if old.sum() < 256:
            return
        keep = ~old
        for ms in self.moves:  # a move still referencing a target keeps it
            for m in ms:
                keep[m.target] = True
        remap = np.cumsum(keep) - 1
        self.moves = [[Move(m.head, int(remap[m.target]), m.t_start, m.y_from, m.y_to, m.duration, m.t_target)
                       for m in ms] for ms in self.moves]
        self.xy, self.status, self.owner = self.xy[keep], self.status[keep], self.owner[keep]
        self.t_target, self.t_done = self.t_target[keep], self.t_done[keep]
        self._new = [int(remap[j]) for j in self._new if keep[j]]
        self.routes = [[] for _ in range(self.n_heads)]
        self._last_sig = None
