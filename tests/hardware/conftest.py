"""Fixtures for the hardware tests: an emulator on 127.0.0.1 (free ports) and axes connected to it.

Every socket in these tests is on 127.0.0.1. Tolerances are generous: the machines are shared.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from dryve_helpers import FAST_HOME, make_axis

from bonnbot_opt.hardware.dryve import Axis, AxisConfig, EmulatorThread, run_in_thread


@pytest.fixture
def emu() -> Iterator[EmulatorThread]:
    """One emulated axis (stroke 1.3 m, 5 m/s, 10 m/s²)."""
    with run_in_thread(axes=1, config=AxisConfig()) as e:
        yield e


@pytest.fixture
def emu4() -> Iterator[EmulatorThread]:
    """Four emulated axes, one listener each."""
    with run_in_thread(axes=4) as e:
        yield e


@pytest.fixture
def axis(emu: EmulatorThread) -> Iterator[Axis]:
    """An axis on ``emu`` port 0, enabled and homed."""
    ax = make_axis(emu)
    ax.enable()
    ax.home(**FAST_HOME)
    yield ax
    ax.close()
