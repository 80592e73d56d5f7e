"""Hypothesis strategies for random planning instances that exercise every corner of DESIGN §1.

Instances mix both models (paper: ``a_max = None, s = 0``; kinematic: finite ``a_max``, ``s > 0``),
1–8 heads with offsets and ``t_free > 0``, weeds on a coarse grid (so equal ``x`` and equal ``y``
happen), weeds behind the first axis but ahead of later ones (``x < 0``), and weeds outside the stroke.
Weeds spread over a few metres so that far pairs (always feasible) and near pairs both occur.
"""

from __future__ import annotations

from hypothesis import strategies as st

from bonnbot_opt.model import AxisLimits, Head, Instance, Weed


@st.composite
def instances(draw, min_weeds: int = 0, max_weeds: int = 8, min_heads: int = 1, max_heads: int = 4,
              model: str | None = None) -> Instance:
    model = model or draw(st.sampled_from(["paper", "kinematic"]))
    lo = draw(st.sampled_from([0.0, -0.65]))
    width = draw(st.sampled_from([1.3, 0.6, 2.0]))
    hi = lo + width
    v_max = draw(st.sampled_from([5.0, 2.0, 8.0]))
    if model == "paper":
        a_max, spray = None, 0.0
    else:
        a_max = draw(st.sampled_from([10.0, 4.0, 50.0]))
        spray = draw(st.sampled_from([0.0, 0.011, 0.05]))
    speed = draw(st.sampled_from([0.5, 0.25, 1.0, 2.0]))
    n_heads = draw(st.integers(min_heads, max_heads))
    heads = []
    for i in range(n_heads):
        heads.append(Head(
            id=draw(st.sampled_from([i, f"h{i}"])),
            y=draw(st.floats(lo, hi, allow_nan=False)),
            offset=draw(st.sampled_from([0.0, 0.12, 0.24, 0.36, 0.05])),
            t_free=draw(st.sampled_from([0.0, 0.0, 0.1, 0.4])),
        ))
    n = draw(st.integers(min_weeds, max_weeds))
    span = draw(st.sampled_from([0.4, 1.0, 3.0]))
    grid = draw(st.sampled_from([0.01, 0.05, 0.1]))
    weeds = []
    for j in range(n):
        x = round(draw(st.floats(-0.1, span)) / grid) * grid
        if draw(st.integers(0, 9)) == 0:  # sometimes outside the stroke
            y = draw(st.sampled_from([lo - 0.05, hi + 0.2]))
        else:
            y = round(draw(st.floats(lo, hi)) / grid) * grid
            y = min(max(y, lo), hi)
        weeds.append(Weed(j, float(x), float(y)))
    return Instance(speed, AxisLimits(lo, hi, v_max, a_max), spray, tuple(heads), tuple(weeds))
