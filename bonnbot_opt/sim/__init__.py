"""The weeding simulator: synthetic lanes, the online (receding-horizon) loop, metrics, experiments, sweeps.

Modules:

* :mod:`~bonnbot_opt.sim.fields` — lanes with crop rows and weeds (uniform Poisson, Thomas-clustered,
  row-correlated, or a CSV/JSON map), χ² uniformity test;
* :mod:`~bonnbot_opt.sim.platform` — the platform/camera/field/run config (TOML + overrides, paper defaults);
* :mod:`~bonnbot_opt.sim.simulator` — the online loop as explicit steps (field → detector stand-in → planner →
  heads → valves), :func:`~bonnbot_opt.sim.simulator.simulate`;
* :mod:`~bonnbot_opt.sim.motion` — rest-to-rest axis profiles;
* :mod:`~bonnbot_opt.sim.metrics` — loss, travel, sprays, crop hits, plan times, the offline bound;
* :mod:`~bonnbot_opt.experiments.planning` — ``figure`` and ``table`` (``bonnbot-opt experiment NAME``);
* :mod:`~bonnbot_opt.sim.sweep` — grids × seeds on local processes or Dask, resumable row by row;
* :mod:`~bonnbot_opt.sim.plots` — a run from above, the loss-vs-density figure.

Typical use::

    from bonnbot_opt.sim import load_config, make_field, simulate, offline_bound, run_metrics
    cfg = load_config(None, {"density": 40, "heads": 4, "assign": "joint"})
    fld = make_field(cfg.field, tuple(cfg.platform.stroke), cfg.run.seed)
    metrics = run_metrics(simulate(cfg, fld), offline_bound(cfg, fld))
"""

from bonnbot_opt.sim.fields import Field, FieldSpec, load_map, make_field
from bonnbot_opt.sim.metrics import offline_bound, run_metrics
from bonnbot_opt.sim.platform import Camera, Platform, RunSpec, SimConfig, load_config
from bonnbot_opt.sim.simulator import RunResult, Simulator, simulate

__all__ = [
    "Camera", "Field", "FieldSpec", "Platform", "RunResult", "RunSpec", "SimConfig", "Simulator", "load_config",
    "load_map", "make_field", "offline_bound", "run_metrics", "simulate",
]
