"""Plots (matplotlib, Agg backend): one run seen from above, and the loss-vs-density figure."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bonnbot_opt.io import savefig_atomic
from bonnbot_opt.sim.motion import head_positions
from bonnbot_opt.sim.simulator import RunResult

#: Colours of H = 1, 2, 4, 8 as in the paper's figure (yellow, green, purple, blue).
HEAD_COLOURS = {1: "#e6b400", 2: "#2ca02c", 4: "#7b3294", 8: "#1f77b4"}
STYLES = {"distance": ("-", "o"), "static": ("--", "s"), "dynamic": (":", "^"), "joint": ("-.", "D"),
          "bound": ("-", "")}
LABELS = {"distance": "D", "static": "SD", "dynamic": "DD", "joint": "joint", "bound": "bound"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_run(result: RunResult, path: str | Path, *, x_range: tuple[float, float] | None = None) -> Path:
    """The lane from above (lane frame, m): crops, weeds hit and missed, and every nozzle's track on the ground.

    Nozzle ``i`` is over lane point ``(x0 + γt − d_i, y_i(t))`` at time ``t``; its track passes through its targets.
    """
    plt = _plt()
    fld = result.field
    cfg = result.config
    axis, _ = cfg.platform.axis()
    lo, hi = x_range or (0.0, fld.length)
    fig, ax = plt.subplots(figsize=(max(7.0, min(40.0, (hi - lo) * 1.2)), 3.6))
    if len(fld.crops):
        ax.scatter(fld.crops[:, 0], fld.crops[:, 1], s=30, c="#3a9d23", marker="P", label="crop", zorder=2)
    hit = result.weed_hit
    ax.scatter(fld.weeds[hit, 0], fld.weeds[hit, 1], s=8, c="k", label="weed hit", zorder=3)
    ax.scatter(fld.weeds[~hit, 0], fld.weeds[~hit, 1], s=14, c="red", marker="x", label="weed missed", zorder=3)
    gamma = float(cfg.platform.robot_speed)
    t = np.arange(0.0, result.frames / cfg.camera.frame_rate, 0.005)
    cmap = plt.get_cmap("tab10")
    for h in result.heads0:
        y = head_positions(result.moves_of(int(h.id)), h.y, t, axis.v_max, axis.a_max)
        x = result.x0 + gamma * t - h.offset
        keep = (x >= lo - 0.05) & (x <= hi + 0.05)
        ax.plot(x[keep], y[keep], lw=0.8, color=cmap(int(h.id) % 10), label=f"head {h.id}", zorder=1)
    ax.set_xlim(lo, hi)
    ax.set_ylim(fld.y_lo - 0.02, fld.y_hi + 0.02)
    ax.set_xlabel("lane x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{result.assign}, {result.n_heads} heads, {cfg.platform.model} model, "
                 f"{fld.n_weeds} weeds, {100.0 * (1 - hit.mean()) if fld.n_weeds else 0:.1f} % missed")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.22), fontsize=6, ncol=4 + result.n_heads, frameon=False)
    fig.tight_layout()
    try:
        return savefig_atomic(fig, path, dpi=110)
    finally:
        plt.close(fig)


def plot_figure(summary: Sequence[Mapping[str, Any]], path: str | Path, models: Sequence[str]) -> Path:
    """Loss (%) against density, one panel per model, one line per (heads, strategy), like the paper's figure.

    ``summary`` rows carry ``model``, ``heads``, ``assign`` (``bound`` for the bound), ``density``, ``loss_pct``
    and ``loss_std``.
    """
    plt = _plt()
    fig, axes = plt.subplots(1, len(models), figsize=(6.2 * len(models), 4.6), squeeze=False)
    for ax, model in zip(axes[0], models, strict=True):
        rows = [r for r in summary if r["model"] == model]
        for h in sorted({int(r["heads"]) for r in rows}):
            for a in STYLES:
                pts = sorted((float(r["density"]), float(r["loss_pct"]), float(r.get("loss_std") or 0.0))
                             for r in rows if int(r["heads"]) == h and r["assign"] == a)
                if not pts:
                    continue
                xs, ys, es = (np.array(v) for v in zip(*pts, strict=True))
                ls, mk = STYLES[a]
                colour = HEAD_COLOURS.get(h, None)
                ax.plot(xs, ys, linestyle=ls, marker=mk or None, ms=3.5, lw=1.0 if a != "bound" else 4.0,
                        alpha=1.0 if a != "bound" else 0.25, color=colour, label=f"H={h} {LABELS[a]}")
                if a != "bound" and es.any():
                    ax.fill_between(xs, ys - es, ys + es, color=colour, alpha=0.06, lw=0)
        ax.set_xscale("log")
        dens = sorted({float(r["density"]) for r in rows})
        from matplotlib.ticker import NullFormatter

        ax.set_xticks(dens)
        ax.set_xticklabels([f"{d:g}" for d in dens])
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("weed density λ (weeds/m²)")
        ax.set_ylabel("loss (% of weeds not hit)")
        ax.set_title(f"{model} model")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=5.5, ncol=4, loc="upper left")
    fig.tight_layout()
    try:
        return savefig_atomic(fig, path, dpi=120)
    finally:
        plt.close(fig)
