"""Crop clearance while crossing (docs/results.md "Crop safety (issue 25)", "Crop clearance while crossing"): crop
hits and weed loss of fly-through runs, 3 x 20 m lanes, kinematic, H = 4, joint, the default crop keep-out, both
objectives. One JSON line per run. Runs on any checkout (it uses only what main had before the swept rule):
``crop_hits_sim`` is the simulator's own count (main: a crop within the radius of both window ends; after:
within the radius of the swept segment), ``crop_hits_swept`` recounts every spray's planned point and speed here
with the swept rule, the same code on both trees, and ``keepout_sprays`` counts the sprays whose swept segment comes
within ``footprint/2 + crop_clearance`` of a crop (what the keep-out forbids).

    python scripts/crop_sweep_figures.py --density 20 --pass-speed 1 2 --seeds 41 42
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from bonnbot_opt.planning.verify import verify
from bonnbot_opt.sim.metrics import executed_plan, run_metrics
from bonnbot_opt.sim.platform import load_config
from bonnbot_opt.sim.simulator import simulate


def swept_crop_hits(crops: np.ndarray, xy: np.ndarray, speeds: np.ndarray, s: float, radius: float
                    ) -> tuple[int, int]:
    """(crops within ``radius`` (m) of some spray's swept segment ``xy ∓ (0, |v|·s/2)``, sprays whose segment comes
    within ``radius`` of some crop); lane frame."""
    if not len(crops) or not len(xy):
        return 0, 0
    hit = np.zeros(len(crops), dtype=bool)
    sprays = 0
    for (x, y), v in zip(xy.tolist(), speeds.tolist(), strict=True):
        h = abs(v) * s / 2
        ny = np.clip(crops[:, 1], y - h, y + h)
        near = (crops[:, 0] - x) ** 2 + (crops[:, 1] - ny) ** 2 <= radius * radius
        hit |= near
        sprays += bool(near.any())
    return int(hit.sum()), sprays


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--density", type=float, nargs="+", default=[20.0])
    ap.add_argument("--pass-speed", type=float, nargs="+", default=[1.0, 2.0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[41, 42])
    ap.add_argument("--objectives", nargs="+", default=["targets", "hits"])
    args = ap.parse_args()
    for lam in args.density:
        for v in args.pass_speed:
            for seed in args.seeds:
                for obj in args.objectives:
                    cfg = load_config(None, {"platform.model": "kinematic", "platform.pass_speed": v,
                                             "field.density": lam, "run.seed": seed, "run.bound": False,
                                             "run.objective": obj})
                    t0 = time.perf_counter()
                    r = simulate(cfg)
                    m = run_metrics(r)
                    s = float(cfg.platform.axis()[1])
                    speeds = r.spray_speeds if r.spray_speeds is not None else np.zeros(len(r.spray_xy))
                    inst, plan = executed_plan(r)
                    crops, r_fp = np.asarray(r.field.crops), float(cfg.platform.footprint) / 2
                    wet, _ = swept_crop_hits(crops, r.spray_xy, speeds, s, r_fp)
                    _, close = swept_crop_hits(crops, r.spray_xy, speeds, s, r_fp + float(cfg.platform.crop_clearance))
                    row = {"density": lam, "pass_speed": v, "seed": seed, "objective": obj, "weeds": m["weeds"],
                           "crops": len(r.field.crops), "loss_pct": round(m["loss_pct"], 2),
                           "crop_hits_sim": m["crop_hits"],
                           "crop_hits_swept": wet, "keepout_sprays": close,
                           "sprays": m["sprays"], "moving_sprays": int((speeds != 0).sum()),
                           "unsafe_targets": r.stats["unsafe_targets"],
                           "verify_errors": len(verify(inst, plan).errors),
                           "wall_s": round(time.perf_counter() - t0, 1)}
                    print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
