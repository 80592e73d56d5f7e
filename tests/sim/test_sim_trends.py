"""The paper model reproduces the paper's trends (its figure): loss rises with λ and falls with H, and with 8
heads at λ = 40 every paper strategy (D, SD, DD) loses less than 20 %. Short lanes, several seeds, same fields
for every H and strategy."""

from __future__ import annotations

import numpy as np
import pytest
from sim_helpers import field_of, small_config

from bonnbot_opt.sim.metrics import run_metrics
from bonnbot_opt.sim.simulator import simulate

PAPER = ("distance", "static", "dynamic")
SEEDS = (0, 1)


def _loss(lam: float, heads: int, assign: str) -> float:
    vals = []
    for seed in SEEDS:
        cfg = small_config({"field.length": 5.0}, model="paper", heads=heads, density=lam, seed=seed)
        vals.append(run_metrics(simulate(cfg, field_of(cfg), assign=assign))["loss_pct"])
    return float(np.mean(vals))


@pytest.fixture(scope="module")
def grid():
    return {(lam, h, a): _loss(lam, h, a) for lam in (3.0, 10.0, 40.0) for h in (1, 2, 8) for a in PAPER}


def test_loss_rises_with_density(grid):
    for h in (1, 2, 8):
        for a in PAPER:
            assert grid[(3.0, h, a)] <= grid[(10.0, h, a)] <= grid[(40.0, h, a)], (h, a)
    for a in PAPER:
        assert grid[(40.0, 1, a)] > grid[(3.0, 1, a)] + 20


def test_loss_falls_with_heads(grid):
    for lam in (10.0, 40.0):
        for a in PAPER:
            assert grid[(lam, 1, a)] > grid[(lam, 2, a)] > grid[(lam, 8, a)], (lam, a)


def test_eight_heads_at_density_40_lose_less_than_20_percent(grid):
    for a in PAPER:
        assert grid[(40.0, 8, a)] < 20.0, a
