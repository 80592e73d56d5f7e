"""Timing helpers and the row type shared by every benchmark module."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any


@dataclass
class Row:
    """One benchmark line. ``value`` and ``baseline`` are in ``unit``; ``ratio = baseline / value``
    for times (how many times faster than the baseline) unless the module says otherwise."""

    topic: str
    case: str
    value: float
    unit: str
    baseline: float | None = None
    baseline_name: str = ""
    ratio: float | None = None
    target: str = ""
    ok: bool | None = None
    extra: str = ""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def median_time(fn: Callable[[], Any], *, repeat: int = 5, min_time: float = 0.2, max_calls: int = 10_000) -> float:
    """Median wall time (s) of ``fn()``, with ``fn`` called in batches lasting at least ``min_time``."""
    t0 = time.perf_counter()
    fn()
    single = time.perf_counter() - t0
    number = max(1, min(max_calls, int(min_time / max(single, 1e-9))))
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        samples.append((time.perf_counter() - t0) / number)
    return statistics.median(samples)


def percentile(values: list[float], q: float) -> float:
    """The ``q``-th percentile (0–100) by linear interpolation."""
    import numpy as np

    return float(np.percentile(np.asarray(values, dtype=float), q))
