"""What :meth:`~bonnbot_opt.hardware.dryve.axis.Axis.follow` accepts: set-points and profiles, as protocols.

The driver knows nothing of planning: it names the shape it needs and any type of that shape will do. The
planner's :class:`~bonnbot_opt.formulations.axis_profile.AxisProfile` and its
:class:`~bonnbot_opt.formulations.axis_profile.ProfileSegment` have it (mypy checks that where they meet).

* :class:`SetPoint`: one profile-position set-point, ``t_start_s`` (s from the follow's ``t0``),
  ``p_target_m`` (m), ``v_mps`` (m/s), ``a_mps2`` (m/s²; ``inf``: the drive's maximum).
* :class:`FollowableProfile`: ``segments`` (set-points, for profile-position mode; empty or ``None`` when
  there are none) and ``t``, ``p`` (s from ``t0``, m; samples for cyclic synchronous position mode).

A set-point may also be given as four numbers ``(t_start_s, p_target_m, v_mps, a_mps2)``: a tuple, a list,
or a row of a numpy ``(n, 4)`` array.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, cast

import numpy as np

from bonnbot_opt.errors import InvalidInputError


class SetPoint(Protocol):
    """One profile-position set-point (SI units): at ``t_start_s`` go to ``p_target_m``."""

    @property
    def t_start_s(self) -> float: ...
    @property
    def p_target_m(self) -> float: ...
    @property
    def v_mps(self) -> float: ...
    @property
    def a_mps2(self) -> float: ...


class FollowableProfile(Protocol):
    """A motion an axis can follow: set-points (``segments``) and/or samples ``t`` (s), ``p`` (m)."""

    @property
    def segments(self) -> Sequence[SetPoint | Sequence[float]] | np.ndarray | None: ...
    @property
    def t(self) -> Any: ...
    @property
    def p(self) -> Any: ...


@dataclass(frozen=True)
class Segment:
    """One profile-position set-point: start at ``t_start_s``, go to ``p_target_m`` (SI); a :class:`SetPoint`."""

    t_start_s: float
    p_target_m: float
    v_mps: float
    a_mps2: float


def segment_of(item: SetPoint | Sequence[float] | np.ndarray) -> Segment:
    """A :class:`Segment` from four numbers (tuple, list, numpy row) or a :class:`SetPoint`."""
    if isinstance(item, Segment):
        return item
    try:
        if isinstance(item, tuple | list | np.ndarray):
            values = [float(x) for x in item]
            if len(values) == 4:
                return Segment(*values)
        else:
            sp = cast(SetPoint, item)  # not four numbers: read it as the protocol says (AttributeError otherwise)
            return Segment(float(sp.t_start_s), float(sp.p_target_m), float(sp.v_mps), float(sp.a_mps2))
    except (AttributeError, TypeError, ValueError):
        pass
    raise InvalidInputError(
        "profile.segments",
        f"item {item!r} is neither (t_start_s, p_target_m, v_mps, a_mps2) nor a SetPoint with those attributes",
    )
