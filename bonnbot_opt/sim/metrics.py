"""Per-run metrics and the offline bound.

Two losses are reported, because a spray's footprint can hit more than its target:

* ``loss_pct`` — the field's truth: % of the lane's weeds that no spray footprint covered (hit test of a
  disc of ``footprint`` diameter at every spray against every weed's true position);
* ``target_loss_pct`` — the planner's objective: % of the lane's weeds that were not a spray's target.

The **offline bound** is the joint optimum (:func:`bonnbot_opt.plan`, ``assign="joint"``) over the whole lane
with every weed known from ``t = 0`` at its detected position, for the same platform and the same initial head
states. Every online run's sprays form a feasible plan of that same instance (each commitment is a feasible
move from the previous one), so ``target_loss_pct ≥ bound_target_loss_pct`` holds as a theorem, and the tests
check it. For the hit-based loss the bound's plan is put through the same hit test (``bound_loss_pct``); that
comparison is not a theorem (collateral hits differ between plans) and is reported as measured.

Under ``run.objective = "hits"`` the offline plan is the joint ``hits`` plan of the same instance (with the
platform's footprint) by ``cover-lanes``, a fast solver that is not exact (status ``feasible``), so it is the offline
**reference** under the same objective, not a proven bound, and is called so: its figures are ``reference_*`` and
the gaps to it ``reference_gap_pct`` and ``reference_target_gap_pct`` (an online run can beat it: a negative gap);
``reference_hits_bound`` is what is proven (an upper bound on the weeds any plan of the lane hits, see
:func:`bonnbot_opt.solvers.cover.hits_bound`). ``target_loss_pct`` then counts weeds that no spray planned to hit
(at their detected positions). ``sprays_per_hit`` is sprays per weed hit (the herbicide per weed).

With crossing speeds (``platform.pass_speed > 0``, DESIGN §15) the offline plan is ``lagrange``'s (or, without it,
the heads-in-order plan), also a reference; ``reference_count_bound`` is ``lagrange``'s proven upper bound on the
weeds any plan of the lane sprays.

Travel is ``Σ |Δy|`` per head over the run (m); ``travel_mean_m`` and ``travel_std_m`` are the mean and the
population standard deviation over the heads (the paper's table reports them so).

Planning time (``plan_time_p50_s``, ``_p95_s``, ``_max_s``, ``_mean_s``) is the wall time of the planner step
(instance building, batch assignment and solving) over the ``plan_frames`` frames in which it solved; in the other
frames it only checks that nothing new arrived (see :mod:`bonnbot_opt.sim.simulator`). With
``run.reuse_plans = false`` it solves, and is timed, in every frame.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from bonnbot_opt.formulations import crop_safety, zones
from bonnbot_opt.formulations.cover import safely_hittable
from bonnbot_opt.model import Instance, Plan, Weed
from bonnbot_opt.planning.planner import build_plan, build_spray_plan
from bonnbot_opt.planning.planner import plan as core_plan
from bonnbot_opt.sim.fields import Field
from bonnbot_opt.sim.fly_plan import crossing_joint_plan
from bonnbot_opt.sim.platform import SimConfig
from bonnbot_opt.sim.simulator import RunResult, detections, swept_hits, with_field_crops
from bonnbot_opt.sim.zones import field_zones, pulses_in_zones, with_field_zones

#: Metric keys that are wall-clock measurements (they differ between identical runs).
TIMING_KEYS = ("plan_time_p50_s", "plan_time_p95_s", "plan_time_max_s", "plan_time_mean_s", "wall_s",
               "bound_solve_s", "reference_solve_s")


def full_instance(config: SimConfig, fld: Field, objective: str = "targets") -> Instance:
    """Every weed of ``fld`` at its detected position, robot-frame at ``t = 0`` (ids = field indices); with the
    platform's footprint for objective ``hits``."""
    p = config.platform
    axis, spray = p.axis()
    det = detections(fld, config.camera, tuple(p.stroke), float(p.robot_speed), config.run.seed)
    x0 = -float(config.camera.gap)
    weeds = tuple(Weed(j, float(x - x0), float(y)) for j, (x, y) in enumerate(det.xy.tolist()))
    footprint = p.planning_footprint() if objective == "hits" else None
    inst = Instance(float(p.robot_speed), axis, spray, tuple(p.initial_heads()), weeds, footprint,
                    float(p.pass_speed), int(p.pass_levels))
    inst = with_field_crops(inst, fld.crops, x0, p.crop_exclusion())  # the crops, as the online runs see them
    return with_field_zones(inst, field_zones(config.field.zones), x0,  # and the zones (DESIGN §16)
                            float(p.footprint) / 2 + float(config.field.zone_clearance))


def hits(fld: Field, centres: np.ndarray, radius: float, speeds: np.ndarray | None = None,
         spray_time: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Boolean masks (weeds hit, crops hit) of discs of ``radius`` (m) at ``centres`` ((k, 2), lane frame); with
    ``speeds`` (m/s, fly-through) a nozzle crossing its centre at that lateral speed for ``spray_time`` (s) hits what
    stays within the radius through the window: within it from both window ends ``centre ∓ (0, v·s/2)``; a crop is
    wet when it comes within the radius at any time of the window (:func:`~bonnbot_opt.sim.simulator.swept_hits`,
    DESIGN §16: its distance to the swept segment)."""
    if speeds is not None and np.any(speeds != 0):
        half = np.column_stack((np.zeros(len(centres)), np.asarray(speeds, dtype=float) * spray_time / 2))
        ch = np.zeros(len(fld.crops), dtype=bool)
        if len(fld.crops) and len(centres):
            tree = cKDTree(fld.crops)
            for c, v in zip(np.asarray(centres, dtype=float), np.asarray(speeds, dtype=float).tolist(), strict=True):
                ch[swept_hits(tree, c, v, spray_time, radius)] = True
        return _segment_hits(fld.weeds, centres, half, radius), ch
    wh = np.zeros(fld.n_weeds, dtype=bool)
    ch = np.zeros(len(fld.crops), dtype=bool)
    if len(centres):
        tree = cKDTree(centres)
        if fld.n_weeds:
            wh = np.array([bool(x) for x in tree.query_ball_point(fld.weeds, radius, return_length=True)])
        if len(fld.crops):
            ch = np.array([bool(x) for x in tree.query_ball_point(fld.crops, radius, return_length=True)])
    return wh.astype(bool).reshape(fld.n_weeds), ch.astype(bool).reshape(len(fld.crops))


def _segment_hits(points: np.ndarray, centres: np.ndarray, half: np.ndarray, radius: float) -> np.ndarray:
    """Which ``points`` ((p, 2), m) some spray holds within ``radius`` from both of its window ends
    ``centres ∓ half``."""
    out = np.zeros(len(points), dtype=bool)
    if not len(points) or not len(centres):
        return out
    tree = cKDTree(points)
    for a, b in zip(tree.query_ball_point(centres - half, radius), tree.query_ball_point(centres + half, radius),
                    strict=True):
        both = sorted(set(a) & set(b))
        out[both] = True
    return out


def offline_name(proven: bool) -> str:
    """The name of the offline plan's figures: ``bound`` when its plan is proven optimal, else ``reference``."""
    return "bound" if proven else "reference"


@dataclass(frozen=True)
class Bound:
    """The offline plan and its figures (see the module docstring): a bound when ``proven`` (its plan is
    optimal), else the offline reference."""

    plan: Plan
    weeds: int
    loss_pct: float
    target_loss_pct: float
    travel: np.ndarray
    crop_hits: int
    solve_s: float

    @property
    def proven(self) -> bool:
        """Whether the offline plan is optimal (a bound), not only feasible (a reference)."""
        return self.plan.status == "optimal"

    @property
    def name(self) -> str:
        """``bound`` or ``reference`` (:func:`offline_name`): the prefix of its figures."""
        return offline_name(self.proven)

    def to_dict(self) -> dict[str, Any]:
        hit = self.weeds * (1 - self.loss_pct / 100)
        b = self.name
        out = {f"{b}_sprays": self.plan.sprayed, f"{b}_loss_pct": self.loss_pct,
               f"{b}_sprays_per_hit": self.plan.sprayed / hit if hit > 0 else 0.0,
               f"{b}_target_loss_pct": self.target_loss_pct, f"{b}_travel_mean_m": float(self.travel.mean()),
               f"{b}_travel_std_m": float(self.travel.std()), f"{b}_crop_hits": self.crop_hits,
               f"{b}_solve_s": self.solve_s}
        if not self.proven and self.plan.stats.get("bound_hits") is not None:
            out["reference_hits_bound"] = int(self.plan.stats["bound_hits"])
        if not self.proven and self.plan.stats.get("bound_count") is not None:  # fly-through: lagrange's certificate
            out["reference_count_bound"] = int(self.plan.stats["bound_count"])
        return out

    def gaps(self, loss_pct: float, target_loss_pct: float) -> dict[str, float]:
        """A run's gaps to this plan (percentage points): ``gap_pct`` and ``target_gap_pct`` to a bound,
        ``reference_gap_pct`` and ``reference_target_gap_pct`` to a reference."""
        pre = "" if self.proven else "reference_"
        return {f"{pre}gap_pct": loss_pct - self.loss_pct,
                f"{pre}target_gap_pct": target_loss_pct - self.target_loss_pct}


def offline_bound(config: SimConfig, fld: Field, objective: str | None = None) -> Bound:
    """The joint optimum with every weed known from the start (exact: the default joint solver, ``ssp`` at field
    scale, see :func:`bonnbot_opt.planning.planner.default_solver`; the DAG DP for one head); under objective
    ``hits`` the
    joint ``cover-lanes`` plan (see the module docstring)."""
    objective = objective or config.run.objective
    inst = full_instance(config, fld, objective)
    t0 = time.perf_counter()
    gap = float(config.camera.gap)
    if objective == "hits":
        p = core_plan(inst, assign="joint", objective="hits")
        pts = [(sp.x - gap, sp.y) for r in p.routes for sp in r.sprays]
        centres = np.array(pts, dtype=float).reshape(-1, 2)
        speeds = np.array([sp.speed or 0.0 for r in p.routes for sp in r.sprays], dtype=float)  # fly-through
        planned = p.hits if p.hits is not None else p.sprayed
    else:
        if inst.pass_speed > 0:  # fly-through: the fast joint solver, else heads in order (a reference, not a bound)
            p = crossing_joint_plan(inst)
        else:
            p = core_plan(inst, assign="joint", solver="dag-dp" if len(inst.heads) == 1 else None)
        ids = [w for r in p.routes for w in r.weeds]
        speeds = np.array([r.speed_of(k) for r in p.routes for k in range(len(r.weeds))], dtype=float)
        # lane positions of the targets: back from the robot frame at t = 0 (first axis at lane x0 = -gap)
        det_xy = np.column_stack((inst.weed_x - gap, inst.weed_y))
        centres = det_xy[np.asarray(ids, dtype=np.int64)] if ids else np.zeros((0, 2))
        planned = p.sprayed
    solve = time.perf_counter() - t0
    wh, ch = hits(fld, centres, float(config.platform.footprint) / 2, speeds if inst.pass_speed > 0 else None,
                  inst.spray_time)
    n = fld.n_weeds
    return Bound(p, n, _pct(n - int(wh.sum()), n), _pct(n - planned, n), np.array([r.travel for r in p.routes]),
                 int(ch.sum()), solve)


def _pct(k: int, n: int) -> float:
    return 100.0 * k / n if n else 0.0


def executed_plan(result: RunResult) -> tuple[Instance, Plan]:
    """The run's sprays as a :class:`~bonnbot_opt.model.Plan` of :func:`full_instance`, for the verifier."""
    inst = full_instance(result.config, result.field, result.objective)
    if result.objective == "hits":
        gap = float(result.config.camera.gap)
        pts: dict[int, list[tuple[float, float]]] = {i: [] for i in range(result.n_heads)}
        sv: dict[int, list[float]] = {i: [] for i in range(result.n_heads)}
        when = np.lexsort((result.sprays[:, 0], result.sprays[:, 2])) if len(result.sprays) else np.zeros(0, int)
        assert result.spray_xy is not None
        hv = result.spray_speeds if result.spray_speeds is not None else np.zeros(len(result.sprays))
        for k in when.tolist():
            x, y = result.spray_xy[k]
            pts[int(result.sprays[k, 0])].append((float(x) + gap, float(y)))
            sv[int(result.sprays[k, 0])].append(float(hv[k]))
        return inst, _with_unsafe(inst, build_spray_plan(inst, pts, assign=result.assign, solver="online",
                                                         unreachable=None,
                                                         speeds=sv if inst.pass_speed > 0 else None))
    paths: dict[int, list[int]] = {i: [] for i in range(result.n_heads)}
    speeds: dict[int, list[float]] = {i: [] for i in range(result.n_heads)}
    order: Any = np.lexsort((result.sprays[:, 1], result.sprays[:, 2])) if len(result.sprays) else []
    vs = result.spray_speeds if result.spray_speeds is not None else np.zeros(len(result.sprays))
    for k in order:
        paths[int(result.sprays[k, 0])].append(int(result.sprays[k, 1]))
        speeds[int(result.sprays[k, 0])].append(float(vs[k]))
    crossing = speeds if inst.pass_speed > 0 else None  # fly-through: each spray's crossing speed (DESIGN §15)
    return inst, _with_unsafe(inst, build_plan(inst, paths, assign=result.assign, solver="online", unreachable=None,
                                               speeds=crossing))


def _with_unsafe(inst: Instance, plan: Plan) -> Plan:
    """``plan`` listing the weeds of ``inst`` that no crop-safe point can hit (its objective's rule) and those whose
    spray disc touches a no-spray zone (DESIGN §16)."""
    if inst.has_zones:
        plan = dataclasses.replace(plan, in_zone=tuple(inst.weeds[j].id for j in
                                                       np.nonzero(zones.in_zone(inst))[0].tolist()))
    if not inst.crops:
        return plan
    ok = safely_hittable(inst) if plan.objective_name == "hits" else crop_safety.aimable(inst)
    return dataclasses.replace(plan, unsafe=tuple(inst.weeds[j].id for j in np.nonzero(~ok)[0].tolist()))


def run_metrics(result: RunResult, bound: Bound | None = None) -> dict[str, Any]:
    """The figures of one run (names carry their units); with ``bound``, also the bound and the gaps."""
    n = result.field.n_weeds
    hit = int(result.weed_hit.sum())
    sprays = len(result.sprays)
    travel = result.travel_per_head()
    pt = np.asarray(result.plan_times, dtype=float)
    out: dict[str, Any] = {
        "assign": result.assign,
        "model": result.config.platform.model,
        "heads": result.n_heads,
        "weeds": n,
        "hit": hit,
        "loss_pct": _pct(n - hit, n),
        "sprays": sprays,
        "sprays_per_hit": sprays / hit if hit else 0.0,
        "objective": result.objective,
        "target_loss_pct": _pct(n - (result.targeted_weeds if result.objective == "hits" else sprays), n),
        "collateral_hits": result.collateral,
        "crop_hits": int(result.crop_hit.sum()),
        "travel_mean_m": float(travel.mean()),
        "travel_std_m": float(travel.std()),
        "travel_per_head_m": [float(t) for t in travel],
        "frames": result.frames,
        "plan_frames": len(pt),
        "plan_time_p50_s": float(np.percentile(pt, 50)) if len(pt) else 0.0,
        "plan_time_p95_s": float(np.percentile(pt, 95)) if len(pt) else 0.0,
        "plan_time_max_s": float(pt.max()) if len(pt) else 0.0,
        "plan_time_mean_s": float(pt.mean()) if len(pt) else 0.0,
        "wall_s": result.wall_s,
    }
    if result.config.field.zones:  # no-spray zones (DESIGN §16): the targets dropped, the pulses that touch one
        dropped = [int(j) for j in result.stats.get("in_zone", [])]
        out["in_zone_targets"] = len(dropped)
        out["in_zone"] = dropped
        xy = result.spray_xy if result.spray_xy is not None else np.zeros((0, 2))
        out["pulses_in_zones"] = int(pulses_in_zones(xy, field_zones(result.config.field.zones),
                                                     float(result.config.platform.footprint) / 2).sum())
    if bound is not None:
        out.update(bound.to_dict())
        out.update(bound.gaps(out["loss_pct"], out["target_loss_pct"]))
    return out


def mean_ci95(values: Sequence[float]) -> tuple[float, float]:
    """Mean and half-width of its 95 % confidence interval (Student's t, n − 1 degrees of freedom; 0 for n < 2)."""
    from scipy.stats import t as student_t

    v = np.asarray(values, dtype=float)
    if len(v) < 2:
        return (float(v.mean()) if len(v) else float("nan")), 0.0
    return float(v.mean()), float(student_t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / np.sqrt(len(v)))
