"""The paper's two planning experiments, re-run on the simulator (``bonnbot-opt experiment figure|table``).

``figure`` — the simulated study: λ ∈ {3, 5, 10, 20, 40} weeds/m² × H ∈ {1, 2, 4, 8} × {distance, static,
dynamic, joint} on 3 rows × 20 m uniform lanes, γ = 0.5 m/s, v_max = 5 m/s, for both planning models, plus the
offline bound. Every strategy and every H of one (model, λ, seed) sees the same field. Writes ``figure.csv``
(one row per run), ``figure_summary.csv`` (mean and std over seeds) and ``figure.png`` (loss against density,
one line per H and strategy, one panel per model).

``table`` — H = 4 on three non-uniform 3-row × 20 m lanes standing in for the paper's real rows (we do not have
the CN20/SB20 maps here; these are synthetic stand-ins of low, medium and high density, not the real rows):
``low`` (row-correlated, λ = 4, for CN20), ``medium`` (clustered, λ = 10, for SB20-S1) and ``high`` (clustered,
λ = 25, for SB20-S2). Loss (%) and travel (mean ± std over heads, pooled over seeds) per strategy, plus joint and
the bound, for both models. Writes ``table.csv`` and ``table.png``.

Both experiments run each cell under both planning objectives (``objective`` column): ``targets`` (one spray per
weed) and ``hits`` (spray points that hit the most weeds within the footprint, DESIGN "Cover-aware planning"),
reporting loss and sprays per weed hit for each; ``figure.png``/``table.png`` draw ``targets`` as before and
``figure_hits.png``/``table_hits.png`` the same plots under ``hits``.

``figure`` also runs a **pass-speed axis** (fly-through, DESIGN §15): joint on the kinematic model at H = 4 (the
largest H of the run when 4 is not in it) with heads crossing weeds at up to 0.5, 1 and 2 m/s (``pass_speeds``; the
levels ``pass_speed/pass_step`` apart, 0.25 m/s by default) against rest to rest, each with its offline plan (the
bound at 0 m/s; with crossing ``lagrange``'s, a reference, with its proven count bound): ``figure_fly.csv`` (one
row per run), ``figure_fly_summary.csv`` and ``figure_fly.png``; under ``hits`` the same axis (cover-aware
fly-through, issue 22 item 7; the offline plan is ``cover-lanes``', a reference) in ``figure_fly_hits*``. ``--quick``
runs 1 m/s only.

Options: ``--quick`` (shorter lanes, fewer cells, one seed), ``--seed`` (first seed), ``--config`` (platform
TOML; the experiment's own grid values win), ``--set`` with the experiment keys ``seeds`` (number of seeds,
default 5), ``workers`` (local processes, default all cores), ``length`` (lane length, m), ``objective``
(``targets``, ``hits`` or ``both``, the default), ``pass_speeds`` (a list of m/s, ``[]``: no fly-through axis),
``pass_step`` (m/s) and ``densities`` (a list of weeds/m², ``figure`` only), or any config key.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bonnbot_opt import provenance as prov
from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.experiments import ExperimentOptions, ExperimentResult, experiment
from bonnbot_opt.io import savefig_atomic, write_dict_rows_atomic
from bonnbot_opt.planning.assignment import PAPER_LABELS
from bonnbot_opt.sim.metrics import mean_ci95
from bonnbot_opt.sim.platform import SimConfig, load_config, parse_value
from bonnbot_opt.sim.sweep import map_local, progress_bar

log = logging.getLogger(__name__)

STRATEGIES = ("distance", "static", "dynamic", "joint")
PAPER_NAMES = PAPER_LABELS  # the paper's D / SD / DD (one mapping: bonnbot_opt.planning.assignment.PAPER_LABELS)
DENSITIES = (3.0, 5.0, 10.0, 20.0, 40.0)
HEADS = (1, 2, 4, 8)
MODELS = ("paper", "kinematic")
EXPERIMENT_KEYS = ("seeds", "workers", "length", "objective", "pass_speeds", "pass_step", "densities")
#: The fly-through axis of ``figure`` (DESIGN §15): pass speeds (m/s) on the kinematic model, joint, and the level
#: spacing (m/s): ``pass_levels = max(1, round(pass_speed / step))``, so the speed sets are nested.
PASS_SPEEDS = (0.5, 1.0, 2.0)
PASS_STEP = 0.25
OBJECTIVE_CHOICES = {"targets": ("targets",), "hits": ("hits",), "both": ("targets", "hits")}

#: The table's stand-in fields: name, the paper's row it stands in for, and the [field] keys.
TABLE_FIELDS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("low", "CN20", {"kind": "rows", "density": 4.0, "row_fraction": 0.7, "row_sigma": 0.06}),
    ("medium", "SB20-S1", {"kind": "clustered", "density": 10.0, "cluster_mean": 8.0, "cluster_sigma": 0.12}),
    ("high", "SB20-S2", {"kind": "clustered", "density": 25.0, "cluster_mean": 15.0, "cluster_sigma": 0.1}),
)


def _split_options(options: ExperimentOptions) -> tuple[dict[str, Any], dict[str, Any]]:
    """(experiment keys, config overrides) from ``--set``."""
    exp: dict[str, Any] = {}
    over: dict[str, Any] = {}
    for k, v in options.overrides.items():
        (exp if k in EXPERIMENT_KEYS else over)[k] = v
    out: dict[str, Any] = {}
    for k, v in exp.items():
        val = parse_value(v) if isinstance(v, str) else v
        if k == "objective":
            if val not in OBJECTIVE_CHOICES:
                raise InvalidInputError(f"--set {k}", f"must be one of {', '.join(OBJECTIVE_CHOICES)}, got {v!r}")
        elif k in ("pass_speeds", "densities"):
            ok = isinstance(val, list) and all(isinstance(x, int | float) and not isinstance(x, bool) and x > 0
                                               for x in val)
            if not ok:
                raise InvalidInputError(f"--set {k}", f"must be a list of values > 0, e.g. [0.5, 1, 2], got {v!r}")
            val = tuple(float(x) for x in val)
        elif k in ("seeds", "workers"):
            if isinstance(val, bool) or not isinstance(val, int) or val < 1:
                raise InvalidInputError(f"--set {k}", f"must be an integer >= 1, got {v!r}")
        else:
            if isinstance(val, bool) or not isinstance(val, int | float) or not val > 0:
                raise InvalidInputError(f"--set {k}", f"must be a length > 0 m, got {v!r}")
            val = float(val)
        out[k] = val
    return out, over


def _base(options: ExperimentOptions, over: Mapping[str, Any]) -> SimConfig:
    return load_config(options.config, over)


def _cell(task: dict[str, Any]) -> list[dict[str, Any]]:
    """One (config, seed) cell: the bound and every strategy on the same field. Runs in a worker."""
    from bonnbot_opt.sim.fields import make_field
    from bonnbot_opt.sim.metrics import offline_bound, run_metrics
    from bonnbot_opt.sim.platform import from_dict
    from bonnbot_opt.sim.simulator import simulate

    cfg = from_dict(task["config"])
    fld = make_field(cfg.field, tuple(cfg.platform.stroke), cfg.run.seed)
    bound = offline_bound(cfg, fld)
    chi = fld.chi2_uniformity()
    tag = {k: v for k, v in task.items() if k != "config"}
    rows = []
    for a in task["strategies"]:
        m = run_metrics(simulate(cfg, fld, assign=a), bound)
        rows.append({**tag, **m, "chi2_p": chi.p_value})
    b = bound.to_dict()
    off = bound.name  # "bound" (targets: proven optimal) or "reference" (hits: cover-lanes, not exact)
    rows.append({**tag, "assign": off, "model": cfg.platform.model, "heads": cfg.platform.heads,
                 "weeds": fld.n_weeds, "loss_pct": bound.loss_pct, "target_loss_pct": bound.target_loss_pct,
                 "sprays": bound.plan.sprayed, "sprays_per_hit": b[f"{off}_sprays_per_hit"],
                 "travel_mean_m": b[f"{off}_travel_mean_m"],
                 "travel_std_m": b[f"{off}_travel_std_m"], "travel_per_head_m": [float(t) for t in bound.travel],
                 "crop_hits": bound.crop_hits, "plan_time_max_s": bound.solve_s, "wall_s": bound.solve_s,
                 "chi2_p": chi.p_value,
                 **b})
    for r in rows:
        r.pop("strategies", None)
    return rows


def _run_cells(tasks: list[dict[str, Any]], workers: int | None, progress: bool, desc: str) -> list[dict[str, Any]]:
    # biggest first: better balance across processes
    order = sorted(range(len(tasks)), key=lambda i: -tasks[i]["_cost"])
    sorted_tasks = [tasks[i] for i in order]
    rows: list[dict[str, Any]] = []
    bar = progress_bar(len(tasks), 0, desc, progress)
    try:
        for _, cell_rows in map_local(_cell, sorted_tasks, workers):
            rows.extend(cell_rows)
            bar.update(1)
    finally:
        bar.close()
    for r in rows:
        r.pop("_cost", None)
    return rows


def _write_csv(path: Path, rows: Sequence[Mapping[str, Any]], columns: Sequence[str] | None = None,
               record: Mapping[str, Any] | None = None) -> Path:
    """The CSV, and its provenance beside it (``<file>.provenance.json``)."""
    out = write_dict_rows_atomic(path, rows, columns)
    if record is not None:
        prov.write_sidecar(path, record)
    return out


def _mean_std(vals: Sequence[float]) -> tuple[float, float]:
    a = np.asarray(vals, dtype=float)
    return (float(a.mean()), float(a.std())) if len(a) else (float("nan"), float("nan"))


# --------------------------------------------------------------------------- figure
@experiment("figure", "the paper's simulated study: loss vs weed density per H and strategy, both models, "
            "with the offline bound")
def figure(options: ExperimentOptions) -> ExperimentResult:
    exp, over = _split_options(options)
    base = _base(options, over)
    seeds = [options.seed + k for k in range(int(exp.get("seeds", 1 if options.quick else 5)))]
    densities = exp.get("densities", (3.0, 40.0) if options.quick else DENSITIES)
    heads = (1, 4) if options.quick else HEADS
    length = float(exp.get("length", 5.0 if options.quick else 20.0))
    objectives = OBJECTIVE_CHOICES[exp.get("objective", "both")]
    tasks = []
    for objective in objectives:
        for model in MODELS:
            for lam in densities:
                for h in heads:
                    for seed in seeds:
                        cfg = base.replace(platform={"model": model, "heads": h},
                                           field={"kind": "uniform", "density": lam, "length": length},
                                           run={"seed": seed, "objective": objective})
                        tasks.append({"objective": objective, "model": model, "density": lam, "heads": h,
                                      "seed": seed, "strategies": STRATEGIES, "config": cfg.to_dict(),
                                      "_cost": lam * h ** 0.5 * (3 if objective == "hits" else 1)})
    pass_speeds = exp.get("pass_speeds", (1.0,) if options.quick else PASS_SPEEDS)
    step = float(exp.get("pass_step", PASS_STEP))
    h_fly = 4 if 4 in heads else max(heads)
    for objective in objectives:  # the fly-through axis: joint only, kinematic, each objective (DESIGN §13/§15)
        for ps in pass_speeds:
            for lam in densities:
                for seed in seeds:
                    cfg = base.replace(platform={"model": "kinematic", "heads": h_fly, "pass_speed": ps,
                                                 "pass_levels": max(1, round(ps / step))},
                                       field={"kind": "uniform", "density": lam, "length": length},
                                       run={"seed": seed, "objective": objective})
                    tasks.append({"objective": objective, "model": "kinematic", "density": lam, "heads": h_fly,
                                  "seed": seed, "strategies": ("joint",), "config": cfg.to_dict(), "pass_speed": ps,
                                  "_cost": lam * h_fly ** 0.5 * (2 + ps / step) * (3 if objective == "hits" else 1)})
    rows = _run_cells(tasks, exp.get("workers"), options.progress, "figure")
    fly_rows = [r for r in rows if r.get("pass_speed")]
    rows = [r for r in rows if not r.get("pass_speed")]
    rows.sort(key=lambda r: (objectives.index(r["objective"]), MODELS.index(r["model"]), r["heads"],
                             r["density"], r["assign"], r["seed"]))
    out = Path(options.out)
    record = prov.provenance(config=base.to_dict(), experiment="figure", seeds=seeds, densities=list(densities),
                             heads=list(heads), length_m=length, models=list(MODELS), objectives=list(objectives))
    files = [_write_csv(out / "figure.csv", rows, _FIGURE_COLUMNS, record)]
    summary = _summarise(rows, ("objective", "model", "heads", "assign", "density"))
    files.append(_write_csv(out / "figure_summary.csv", summary, record=record))
    from bonnbot_opt.sim.plots import plot_figure

    for objective in objectives:
        name = "figure.png" if objective == "targets" else f"figure_{objective}.png"
        files.extend(plot_figure([s for s in summary if s["objective"] == objective], out / name, MODELS,
                                 record | {"objective": objective}))
    table = []
    for objective in objectives:
        for model in MODELS:
            for h in heads:
                for a in (*STRATEGIES, offline(objective)):
                    r: dict[str, Any] = {"objective": objective, "model": model, "H": h, "strategy": PAPER_NAMES[a]}
                    for s in summary:
                        if (s["objective"], s["model"], s["heads"], s["assign"]) == (objective, model, h, a):
                            r[f"λ={s['density']:g}"] = round(s["loss_pct"], 2)
                            r[f"sprays/hit λ={s['density']:g}"] = round(s["sprays_per_hit"], 3)
                    table.append(r)
    checks = _figure_checks([s for s in summary if s["objective"] == objectives[0]], heads, densities)
    fly: dict[str, Any] = {}
    for objective in objectives if pass_speeds else ():
        # files: figure_fly*.{csv,png} under targets, figure_fly_hits*.{csv,png} under hits (the offline plan there is
        # cover-lanes', a reference at every pass speed)
        tag = "" if objective == "targets" else f"_{objective}"
        base_rows = [r for r in rows if (r["objective"], r["model"], r["heads"]) == (objective, "kinematic", h_fly)
                     and r["assign"] in ("joint", offline(objective))]
        runs = [{**r, "pass_speed": float(r.get("pass_speed") or 0.0)}
                for r in base_rows + [r for r in fly_rows if r["objective"] == objective]]
        fly_summary = _fly_summary(runs)
        fly_record = record | {"pass_speeds": [0.0, *pass_speeds], "pass_step_mps": step, "fly_heads": h_fly}
        per_run = [{**{k: r.get(k) for k in ("pass_speed", "density", "heads", "seed", "assign", "weeds", "loss_pct",
                                              "target_loss_pct", "plan_frames", "plan_time_p50_s", "plan_time_p95_s",
                                              "plan_time_max_s", "wall_s", "reference_count_bound")},
                    "offline_loss_pct": r.get("bound_loss_pct", r.get("reference_loss_pct"))}
                   for r in runs if r["assign"] == "joint"]
        per_run.sort(key=lambda r: (r["pass_speed"], r["density"], r["seed"]))
        files.append(_write_csv(out / f"figure_fly{tag}.csv", per_run, record=fly_record | {"objective": objective}))
        files.append(_write_csv(out / f"figure_fly{tag}_summary.csv", fly_summary,
                                record=fly_record | {"objective": objective}))
        from bonnbot_opt.sim.plots import plot_fly

        files.append(plot_fly(fly_summary, out / f"figure_fly{tag}.png", fly_record | {"objective": objective},
                              None if objective == "targets" else "offline plan (cover-lanes, a reference)"))
        fly |= {f"{objective + ' ' if tag else ''}{s['pass_speed']:g} m/s, λ={s['density']:g}": {
            "loss_pct": round(s["loss_pct"], 2), f"{s['offline']}_loss_pct": round(s["offline_loss_pct"], 2)}
            for s in fly_summary}
    return ExperimentResult("figure", table, files, {"seeds": seeds, "length_m": length,
                                                      "runs": len(rows) + len(fly_rows),
                                                      "objectives": list(objectives), "checks": checks,
                                                      **({"fly_through": fly} if fly else {})},
                            ["objective", "model", "H", "strategy", *[f"λ={d:g}" for d in densities],
                             *[f"sprays/hit λ={d:g}" for d in densities]])


_FIGURE_COLUMNS = ["objective", "model", "density", "heads", "assign", "seed", "weeds", "loss_pct", "target_loss_pct",
                   "bound_loss_pct", "bound_target_loss_pct", "gap_pct", "target_gap_pct", "reference_loss_pct",
                   "reference_target_loss_pct", "reference_gap_pct", "reference_target_gap_pct", "sprays",
                   "sprays_per_hit",
                   "collateral_hits", "crop_hits", "travel_mean_m", "travel_std_m", "travel_per_head_m",
                   "plan_frames", "plan_time_p50_s", "plan_time_p95_s", "plan_time_max_s", "wall_s", "chi2_p"]


def _fly_summary(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per (pass speed, density): the joint runs' mean loss, its 95 % half-width and range over seeds, the offline
    plan's mean loss (``offline``: ``bound`` at 0 m/s, ``reference`` with crossing), the mean target loss and its
    proven lower bound (``target_loss_bound_pct``: the exact optimum's at 0 m/s, ``lagrange``'s count bound with
    crossing; ``None`` when a run has none)."""
    groups: dict[tuple[float, float], list[Mapping[str, Any]]] = {}
    for r in rows:
        if r["assign"] == "joint":
            groups.setdefault((float(r.get("pass_speed") or 0.0), float(r["density"])), []).append(r)
    out = []
    for (ps, lam), rs in sorted(groups.items()):
        off = "bound" if "bound_loss_pct" in rs[0] else "reference"
        losses = [float(r["loss_pct"]) for r in rs]
        loss, ci = mean_ci95(losses)
        # a proven lower bound on the target loss: the exact optimum's (0 m/s), lagrange's count bound (crossing)
        lbs = [float(r["bound_target_loss_pct"]) if off == "bound" else
               100.0 * (int(r["weeds"]) - int(r["reference_count_bound"])) / int(r["weeds"])
               for r in rs if off == "bound" or r.get("reference_count_bound") is not None]
        out.append({"pass_speed": ps, "density": lam, "heads": rs[0]["heads"], "seeds": len(rs), "loss_pct": loss,
                    "loss_ci95": ci, "loss_min": min(losses), "loss_max": max(losses), "offline": off,
                    "offline_loss_pct": _mean_std([r[f"{off}_loss_pct"] for r in rs])[0],
                    "target_loss_pct": _mean_std([r["target_loss_pct"] for r in rs])[0],
                    "target_loss_bound_pct": _mean_std(lbs)[0] if len(lbs) == len(rs) else None,
                    "plan_time_p95_max_s": max(float(r.get("plan_time_p95_s") or 0.0) for r in rs)})
    return out


def offline(objective: str) -> str:
    """The offline plan's row label and key prefix: ``bound`` under ``targets`` (exact), ``reference`` under
    ``hits`` (``cover-lanes``, not exact; :mod:`bonnbot_opt.sim.metrics`)."""
    return "bound" if objective == "targets" else "reference"


def _summarise(rows: Sequence[Mapping[str, Any]], by: Sequence[str]) -> list[dict[str, Any]]:
    groups: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in by), []).append(r)
    out = []
    for key, rs in groups.items():
        off = offline(str(rs[0]["objective"]))
        loss, loss_sd = _mean_std([r["loss_pct"] for r in rs])
        _, loss_ci = mean_ci95([r["loss_pct"] for r in rs])
        tl, _ = _mean_std([r["target_loss_pct"] for r in rs])
        bl, _ = _mean_std([r[f"{off}_loss_pct"] for r in rs])
        btl, _ = _mean_std([r[f"{off}_target_loss_pct"] for r in rs])
        pre = "" if off == "bound" else "reference_"
        travel = [t for r in rs for t in r["travel_per_head_m"]]
        tm, ts = _mean_std(travel)
        p95 = max(r.get("plan_time_p95_s") or 0.0 for r in rs)
        sph, _ = _mean_std([r.get("sprays_per_hit") or 0.0 for r in rs])
        out.append({**dict(zip(by, key, strict=True)), "seeds": len(rs),
                    "weeds_mean": _mean_std([r["weeds"] for r in rs])[0],
                    "loss_pct": loss, "loss_std": loss_sd, "loss_ci95": loss_ci, "target_loss_pct": tl,
                    f"{off}_loss_pct": bl, f"{off}_target_loss_pct": btl, f"{pre}gap_pct": loss - bl,
                    f"{pre}target_gap_pct": tl - btl,
                    "travel_mean_m": tm, "travel_std_m": ts, "plan_time_p95_max_s": p95,
                    "sprays_mean": _mean_std([r["sprays"] for r in rs])[0], "sprays_per_hit": sph,
                    "crop_hits_mean": _mean_std([r["crop_hits"] for r in rs])[0]})
    return out


def _figure_checks(summary: Sequence[Mapping[str, Any]], heads: Sequence[int],
                   densities: Sequence[float]) -> dict[str, Any]:
    """Facts worth stating in a report, computed from the summary (nothing is asserted here)."""
    def loss(model: str, h: int, a: str, lam: float) -> float:
        for s in summary:
            if (s["model"], s["heads"], s["assign"], s["density"]) == (model, h, a, lam):
                return float(s["loss_pct"])
        return float("nan")

    out: dict[str, Any] = {}
    hmax, lmax = max(heads), max(densities)
    off = offline(str(summary[0]["objective"])) if summary else "bound"
    pre = "" if off == "bound" else "reference_"
    for model in MODELS:
        out[f"{model}: loss at H={hmax}, λ={lmax:g}"] = {PAPER_NAMES[a]: round(loss(model, hmax, a, lmax), 2)
                                                        for a in (*STRATEGIES, off)}
        out[f"{model}: largest joint − {off} gap (pp)"] = round(max(
            loss(model, h, "joint", lam) - loss(model, h, off, lam) for h in heads for lam in densities), 3)
        out[f"{model}: largest target-level gap of joint (pp)"] = round(max(
            float(s[f"{pre}target_gap_pct"]) for s in summary if s["model"] == model and s["assign"] == "joint"), 3)
    return out


# --------------------------------------------------------------------------- table
@experiment("table", "H = 4 on three stand-in fields (row-correlated / clustered, low/medium/high density; a χ² "
            "test per lane says whether it is non-uniform): loss and travel per strategy and the offline bound "
            "(targets) or reference (hits), both models")
def table(options: ExperimentOptions) -> ExperimentResult:
    exp, over = _split_options(options)
    base = _base(options, over)
    seeds = [options.seed + k for k in range(int(exp.get("seeds", 1 if options.quick else 5)))]
    length = float(exp.get("length", 5.0 if options.quick else 20.0))
    objectives = OBJECTIVE_CHOICES[exp.get("objective", "both")]
    tasks = []
    for objective in objectives:
        for model in MODELS:
            for name, paper_row, fkeys in TABLE_FIELDS:
                for seed in seeds:
                    cfg = base.replace(platform={"model": model, "heads": 4}, field={**fkeys, "length": length},
                                       run={"seed": seed, "objective": objective})
                    tasks.append({"objective": objective, "model": model, "field": name, "stands_in_for": paper_row,
                                  "seed": seed, "strategies": STRATEGIES, "config": cfg.to_dict(),
                                  "_cost": fkeys["density"] * (3 if objective == "hits" else 1)})
    rows = _run_cells(tasks, exp.get("workers"), options.progress, "table")
    rows.sort(key=lambda r: (objectives.index(r["objective"]), MODELS.index(r["model"]),
                             [f[0] for f in TABLE_FIELDS].index(r["field"]), r["assign"], r["seed"]))
    out = Path(options.out)
    record = prov.provenance(config=base.to_dict(), experiment="table", seeds=seeds, length_m=length,
                             fields=[list(f[:2]) + [f[2]] for f in TABLE_FIELDS], models=list(MODELS),
                             objectives=list(objectives))
    files = [_write_csv(out / "table.csv", rows, ["objective", "model", "field", "stands_in_for", "assign", "seed",
                                                   *_FIGURE_COLUMNS[6:]], record)]
    summary = _summarise(rows, ("objective", "model", "field", "assign"))
    width = float(base.platform.stroke[1] - base.platform.stroke[0])
    table_rows = []
    uniformity: dict[str, dict[int, float]] = {}
    for objective in objectives:
        for model in MODELS:
            for name, paper_row, _ in TABLE_FIELDS:
                rs = [r for r in rows if (r["objective"], r["model"], r["field"], r["assign"]) ==
                      (objective, model, name, "joint")]
                ps = [float(r["chi2_p"]) for r in rs]
                rejected = sum(p < 0.05 for p in ps)
                row: dict[str, Any] = {"objective": objective, "model": model, "field": f"{name} ({paper_row})",
                                       "λ": round(float(np.mean([r["weeds"] for r in rs])) / (length * width), 1),
                                       "chi2 p (median)": f"{float(np.median(ps)):.1e}" if ps else "",
                                       "non-uniform": f"{rejected}/{len(ps)}"}
                for a in ("static", "distance", "dynamic", "joint", offline(objective)):
                    s = next(s for s in summary if (s["objective"], s["model"], s["field"], s["assign"]) ==
                             (objective, model, name, a))
                    row[f"{PAPER_NAMES[a]} %"] = round(s["loss_pct"], 1)
                    row[f"{PAPER_NAMES[a]} m"] = f"{s['travel_mean_m']:.1f}±{s['travel_std_m']:.1f}"
                    if a in ("joint", offline(objective)):
                        row[f"{PAPER_NAMES[a]} sprays/hit"] = round(s["sprays_per_hit"], 3)
                table_rows.append(row)
                # one lane per (stand-in, seed): every model and objective runs on the same field
                uniformity.setdefault(f"{name} ({paper_row})", {}).update(
                    {int(r["seed"]): float(r["chi2_p"]) for r in rs})
    files.append(_write_csv(out / "table_summary.csv", summary, record=record))
    for objective in objectives:
        name = "table.png" if objective == "targets" else f"table_{objective}.png"
        files.append(_plot_table([s for s in summary if s["objective"] == objective], out / name, objective,
                                 record | {"objective": objective}))
    offs = [offline(o) for o in objectives]
    cols = ["objective", "model", "field", "λ", "chi2 p (median)", "non-uniform"] + [
        f"{PAPER_NAMES[a]} {u}" for a in ("static", "distance", "dynamic", "joint", *offs) for u in ("%", "m")] + [
        "joint sprays/hit", *[f"{o} sprays/hit" for o in offs]]
    # what the χ² test showed, per stand-in (a short quick lane may hold too few weeds to reject uniformity)
    n_rejected = {f: sum(p < 0.05 for p in ps.values()) for f, ps in uniformity.items()}
    shown = [f for f, ps in uniformity.items() if n_rejected[f] == len(ps)]
    missed = [f for f in uniformity if f not in shown]
    note = (f"synthetic stand-ins, not the CN20/SB20 rows; χ² (5 %) rejects uniformity on every lane of "
            f"{', '.join(shown) or 'none'}" + (f"; not on every lane of {', '.join(missed)}" if missed else ""))
    return ExperimentResult("table", table_rows, files, {"seeds": seeds, "length_m": length, "runs": len(rows),
                                                          "note": note, "non_uniform": {
                                                              f: f"{n_rejected[f]}/{len(ps)}" for f, ps in
                                                              uniformity.items()}}, cols)


def _plot_table(summary: Sequence[Mapping[str, Any]], path: Path, objective: str = "targets",
                record: Mapping[str, Any] | None = None) -> Path:
    from bonnbot_opt.sim.plots import _plt

    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), squeeze=False)
    names = [f[0] for f in TABLE_FIELDS]
    strategies = ("static", "distance", "dynamic", "joint", offline(objective))
    for ax, model in zip(axes[0], MODELS, strict=True):
        for k, a in enumerate(strategies):
            vals = [next(float(s["loss_pct"]) for s in summary if (s["model"], s["field"], s["assign"]) ==
                         (model, n, a)) for n in names]
            ax.bar(np.arange(len(names)) + (k - 2) * 0.16, vals, width=0.16, label=PAPER_NAMES[a])
        ax.set_xticks(np.arange(len(names)))
        ax.set_xticklabels([f"{n} ({p})" for n, p, _ in TABLE_FIELDS])
        ax.set_ylabel("loss (%)")
        what = "" if objective == "targets" else f", objective {objective}"
        ax.set_title(f"H = 4, {model} model{what} (synthetic stand-ins)")
        ax.legend(fontsize=7)
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    try:
        return savefig_atomic(fig, path, dpi=120, metadata=prov.figure_metadata(path, record or prov.provenance()))
    finally:
        plt.close(fig)
