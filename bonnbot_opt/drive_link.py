"""What the intervention controller needs from a drive, and what it hands one.

:class:`AxisPort` is the controller's whole view of an axis: ``fault()`` says in words why the drive cannot follow
(``None`` when it can) — decoding a drive's status (CiA 402 statuswords for the igus dryve D1) is the driver's
business (:meth:`bonnbot_opt.hardware.dryve.Axis.fault`), not the controller's. ``fault()`` and ``position()``
raise when the drive does not answer. :class:`bonnbot_opt.hardware.dryve.Axis` and the in-process
:class:`bonnbot_opt.kinematic_axis.KinematicAxis` both are ports.

:class:`FollowRequest` is what :meth:`AxisPort.follow` is given: profile-position segments or cyclic-synchronous
samples (clock times, s; stroke metres).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from bonnbot_opt.formulations.axis_profile import ProfileSegment
from bonnbot_opt.hardware.dryve.setpoints import FollowableProfile


@runtime_checkable
class FollowHandleLike(Protocol):
    """A running (or finished) follow: ``error`` set when it ended in one."""

    error: BaseException | None

    def done(self) -> bool: ...
    def cancel(self, wait: bool = True, timeout_s: float = 2.0) -> None: ...


class AxisPort(Protocol):
    """One axis as the controller drives it (module docstring). Positions in stroke metres."""

    @property
    def homed(self) -> bool: ...
    def fault(self) -> str | None: ...
    def position(self) -> float: ...
    def follow(self, profile: FollowableProfile, *, t0: float | None = None, mode: str | None = None, wait: bool = True,
               start_tolerance_m: float = ...) -> FollowHandleLike: ...
    def halt(self) -> None: ...
    def quick_stop(self) -> None: ...
    def enable(self) -> Any: ...
    def fault_reset(self) -> Any: ...
    def home(self, *, speed_mps: float = ..., acceleration_mps2: float = ...) -> None: ...


@dataclass
class FollowRequest:
    """Segments (profile position: ``segments``) or samples (cyclic synchronous: ``t`` clock s, ``p`` m)."""

    segments: Sequence[ProfileSegment] | None = None
    t: np.ndarray | None = None
    p: np.ndarray | None = None


__all__ = ["AxisPort", "FollowHandleLike", "FollowRequest"]
