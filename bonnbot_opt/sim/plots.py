"""Plots (matplotlib, Agg backend): one run seen from above, and the loss-vs-density figure."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bonnbot_opt import provenance as prov
from bonnbot_opt.io import savefig_atomic
from bonnbot_opt.planning.assignment import PAPER_LABELS
from bonnbot_opt.sim.motion import head_positions
from bonnbot_opt.sim.simulator import RunResult

#: Colours of H = 1, 2, 4, 8 as in the paper's figure (yellow, green, purple, blue).
HEAD_COLOURS = {1: "#e6b400", 2: "#2ca02c", 4: "#7b3294", 8: "#1f77b4"}
#: One colour, line style and marker per strategy (colour-blind-safe Okabe–Ito colours; within a panel, H is
#: fixed, so the strategy is what the eye must tell apart).
STRATEGY_STYLES = {"distance": ("#E69F00", "-", "o"), "static": ("#56B4E9", "--", "s"),
                   "dynamic": ("#009E73", ":", "^"), "joint": ("#CC79A7", "-.", "D")}
STYLES = {a: (ls, mk) for a, (_c, ls, mk) in STRATEGY_STYLES.items()} | {"bound": ("-", "")}
LABELS = PAPER_LABELS
#: Extra files written beside a figure's PNG (vector formats for a paper).
VECTOR_FORMATS = (".pdf", ".svg")


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_run(result: RunResult, path: str | Path, *, x_range: tuple[float, float] | None = None,
             segment_m: float = 5.0) -> Path:
    """The lane from above (lane frame, m): crops, weeds hit and missed, and every nozzle's track on the ground.

    The lane is cut into stacked panels of at most ``segment_m`` metres (a 20 m × 1.3 m lane in one panel is a
    sliver), with equal x and y scales; missed weeds are large red crosses over small grey hit weeds.
    Nozzle ``i`` is over lane point ``(x0 + γt − d_i, y_i(t))`` at time ``t``; its track passes through its targets.
    """
    plt = _plt()
    fld = result.field
    cfg = result.config
    axis, _ = cfg.platform.axis()
    lo, hi = x_range or (0.0, fld.length)
    n_seg = max(1, int(np.ceil((hi - lo) / segment_m - 1e-9)))
    seg = (hi - lo) / n_seg
    y0, y1 = fld.y_lo - 0.03, fld.y_hi + 0.03
    width = 11.0
    panel_h = max(1.2, width * (y1 - y0) / seg * 0.9)
    fig, axes = plt.subplots(n_seg, 1, figsize=(width, panel_h * n_seg + 1.1), squeeze=False)
    hit = result.weed_hit
    gamma = float(cfg.platform.robot_speed)
    t = np.arange(0.0, result.frames / cfg.camera.frame_rate, 0.005)
    cmap = plt.get_cmap("tab10")
    tracks = []
    for h in result.heads0:
        y = head_positions(result.moves_of(int(h.id)), h.y, t, axis.v_max, axis.a_max)
        tracks.append((int(h.id), result.x0 + gamma * t - h.offset, y))
    for k, ax in enumerate(axes[:, 0]):
        a, b = lo + k * seg, lo + (k + 1) * seg
        for hid, x, y in tracks:
            keep = (x >= a - 0.05) & (x <= b + 0.05)
            ax.plot(x[keep], y[keep], lw=0.9, color=cmap(hid % 10), label=f"head {hid} nozzle track", zorder=1)
        if len(fld.crops):
            ax.scatter(fld.crops[:, 0], fld.crops[:, 1], s=40, c="#3a9d23", marker="P", label="crop", zorder=2,
                       alpha=0.8)
        ax.scatter(fld.weeds[hit, 0], fld.weeds[hit, 1], s=7, c="#555555", label="weed hit", zorder=3)
        ax.scatter(fld.weeds[~hit, 0], fld.weeds[~hit, 1], s=60, c="#d62728", marker="x", linewidths=2.0,
                   label="weed missed", zorder=4)
        ax.set_xlim(a, b)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.set_ylabel("y (m)")
        ax.grid(alpha=0.2)
    axes[-1, 0].set_xlabel("lane x (m)")
    missed = int((~hit).sum())
    fig.suptitle(f"{result.assign}, {result.n_heads} heads, {cfg.platform.model} model: {fld.n_weeds} weeds, "
                 f"{missed} missed ({100.0 * missed / fld.n_weeds if fld.n_weeds else 0:.1f} %)", fontsize=11)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 4 + result.n_heads), fontsize=8,
               frameon=False)
    fig.tight_layout(rect=(0, 0.08 if n_seg > 1 else 0.14, 1, 0.96))
    try:
        return savefig_atomic(fig, path, dpi=130, metadata=prov.figure_metadata(path, prov.provenance(
            config=cfg.to_dict())))
    finally:
        plt.close(fig)


def plot_figure(summary: Sequence[Mapping[str, Any]], path: str | Path, models: Sequence[str],
                provenance: Mapping[str, Any] | None = None) -> list[Path]:
    """Loss (%) against density like the paper's figure, one panel per (model, H): a line per strategy with its
    95 % confidence band over the seeds, the offline bound as a grey band; one legend below all panels. At H = 1
    every dividing strategy gives the lone head every weed, so D, SD and DD coincide: their markers are drawn
    side by side (a small offset along the log density axis) and the panel says so. Written as PNG and, beside
    it, PDF and SVG (:data:`VECTOR_FORMATS`), each with ``provenance`` in its metadata; returns the paths.

    ``summary`` rows carry ``model``, ``heads``, ``assign`` (``bound`` for the bound, ``reference`` for the offline
    reference of objective ``hits``), ``density``, ``loss_pct``
    and ``loss_ci95`` (or ``loss_std``, drawn as given).
    """
    plt = _plt()
    from matplotlib.ticker import NullFormatter

    heads = sorted({int(r["heads"]) for r in summary})
    fig, axes = plt.subplots(len(models), len(heads), figsize=(3.2 * len(heads) + 0.6, 3.0 * len(models) + 1.0),
                             squeeze=False, sharex=True, sharey=True)
    dodge = {a: k - 1.5 for k, a in enumerate(STRATEGY_STYLES)}
    for i, model in enumerate(models):
        for j, h in enumerate(heads):
            ax = axes[i, j]
            rows = [r for r in summary if r["model"] == model and int(r["heads"]) == h]
            for a in ("bound", "reference", *STRATEGY_STYLES):
                pts = sorted((float(r["density"]), float(r["loss_pct"]),
                              float(r.get("loss_ci95", r.get("loss_std")) or 0.0)) for r in rows if r["assign"] == a)
                if not pts:
                    continue
                xs, ys, es = (np.array(v) for v in zip(*pts, strict=True))
                if a in ("bound", "reference"):  # the reference (objective hits) is not a proven bound
                    ax.fill_between(xs, np.maximum(ys - es, 0), ys + es, color="0.6", alpha=0.35, lw=0)
                    ax.plot(xs, ys, color="0.45", lw=2.5, alpha=0.6, label=f"offline {a}", zorder=1)
                    continue
                colour, ls, mk = STRATEGY_STYLES[a]
                xd = xs * 10 ** (0.018 * dodge[a]) if h == 1 else xs
                ax.fill_between(xs, np.maximum(ys - es, 0), ys + es, color=colour, alpha=0.18, lw=0)
                ax.plot(xd, ys, linestyle=ls, marker=mk, ms=4, lw=1.3, color=colour, label=PAPER_LABELS[a],
                        zorder=3, markeredgecolor="white", markeredgewidth=0.4)
            if h == 1:
                ax.text(0.03, 0.97, "H = 1: D = SD = DD\n(one head, every weed)", transform=ax.transAxes,
                        va="top", fontsize=7, color="0.3")
            ax.set_xscale("log")
            dens = sorted({float(r["density"]) for r in rows})
            if dens:
                ax.set_xticks(dens)
                ax.set_xticklabels([f"{d:g}" for d in dens])
            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.grid(alpha=0.3)
            ax.set_title(f"{model} model, H = {h}", fontsize=9)
            if i == len(models) - 1:
                ax.set_xlabel("weed density λ (weeds/m²)")
            if j == 0:
                ax.set_ylabel("loss (% of weeds not hit)")
    handles, labels = [], []
    for ax in axes.ravel():
        for hd, lb in zip(*ax.get_legend_handles_labels(), strict=True):
            if lb not in labels:
                handles.append(hd)
                labels.append(lb)
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), frameon=False, fontsize=9,
               title="strategy (lines: mean over seeds; bands: 95 % confidence interval of the mean)",
               title_fontsize=8)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    path = Path(path)
    record = dict(provenance) if provenance is not None else prov.provenance()
    out = []
    try:
        for p in (path, *(path.with_suffix(sfx) for sfx in VECTOR_FORMATS)):
            out.append(savefig_atomic(fig, p, dpi=150, metadata=prov.figure_metadata(p, record)))
    finally:
        plt.close(fig)
    return out


#: Colours of the pass speeds of the fly-through figure (0 m/s = rest to rest first).
PASS_COLOURS = ("#000000", "#E69F00", "#56B4E9", "#009E73", "#CC79A7", "#D55E00")


def plot_fly(summary: Sequence[Mapping[str, Any]], path: str | Path,
             provenance: Mapping[str, Any] | None = None, offline_label: str | None = None) -> Path:
    """Loss (%) of the joint online runs against density, one line per pass speed (``pass_speed`` m/s; 0: rest to
    rest; the mean over seeds) with the range over the seeds as a band, and the offline plan of the same pass speed
    dashed (the bound at 0 m/s, a reference with crossing; DESIGN §15) and the proven lower bound on the target loss
    dotted (``target_loss_bound_pct``, where every run has one). ``summary`` rows carry ``pass_speed``, ``density``,
    ``loss_pct``, ``loss_min``, ``loss_max``, ``offline_loss_pct``, ``offline``, ``heads`` and ``seeds``."""
    plt = _plt()
    from matplotlib.ticker import NullFormatter

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for k, ps in enumerate(sorted({float(r["pass_speed"]) for r in summary})):
        rows = sorted((r for r in summary if float(r["pass_speed"]) == ps), key=lambda r: float(r["density"]))
        xs = np.array([float(r["density"]) for r in rows])
        ys = np.array([float(r["loss_pct"]) for r in rows])
        colour = PASS_COLOURS[k % len(PASS_COLOURS)]
        name = "rest to rest" if ps == 0 else f"up to {ps:g} m/s"
        ax.fill_between(xs, [float(r["loss_min"]) for r in rows], [float(r["loss_max"]) for r in rows], color=colour,
                        alpha=0.15, lw=0)
        ax.plot(xs, ys, marker="o", ms=4, lw=1.5, color=colour, label=f"{name}, online joint (loss)")
        ax.plot(xs, [float(r["offline_loss_pct"]) for r in rows], ls="--", lw=1.1, color=colour)
        lbs = [r.get("target_loss_bound_pct") for r in rows]
        if all(v not in (None, "") for v in lbs):
            ax.plot(xs, [float(v) for v in lbs], ls=":", lw=1.2, color=colour)  # type: ignore[arg-type]
    ax.plot([], [], ls="--", color="0.4",
            label=offline_label or "offline plan (the bound at 0 m/s; else lagrange's, a reference)")
    ax.plot([], [], ls=":", color="0.4", label="proven lower bound on the target loss")
    ax.set_xscale("log")
    dens = sorted({float(r["density"]) for r in summary})
    ax.set_xticks(dens)
    ax.set_xticklabels([f"{d:g}" for d in dens])
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("weed density λ (weeds/m²)")
    ax.set_ylabel("loss (% of weeds not hit)")
    heads = sorted({int(r["heads"]) for r in summary})
    seeds = max(int(r["seeds"]) for r in summary)
    ax.set_title(f"fly-through: kinematic model, H = {', '.join(map(str, heads))}, joint ({seeds} seeds: mean, "
                 f"band = range)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=1, frameon=False)
    fig.tight_layout()
    record = dict(provenance) if provenance is not None else prov.provenance()
    try:
        return savefig_atomic(fig, Path(path), dpi=150, metadata=prov.figure_metadata(Path(path), record))
    finally:
        plt.close(fig)
