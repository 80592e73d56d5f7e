"""The weed map of an online loop: every weed seen, in the world frame, with its status and a grid index.

:class:`TargetMap` merges detections (a known id, or within ``merge_radius_m`` of a target, is that target seen
again), finds the nearest target to a point, and forgets targets far behind (counting them on). It knows nothing
of heads, plans or drives: the intervention controller (:mod:`bonnbot_opt.control.controller`) and the simulator's
perception link (:mod:`bonnbot_opt.sim.perception_link`) both keep their weeds in one.

Units: metres, world frame (``x``, ``y`` as the robot's localisation gives them).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.model import HeadId, Weed


class TargetStatus(StrEnum):
    """Where a target stands. ``pending``: known, not committed; ``committed``: its move has started (or starts
    within the commit horizon) and its spray is scheduled; ``sprayed``: its spray window has passed; ``missed``:
    it passed the last head uncommitted; ``aborted``: its commitment was cancelled by a trip (pending again after
    a reset); ``refused``: its spray window passed with the valve's open refused (the head was not where the spray
    needed it, or the valves were held). A :class:`~enum.StrEnum`: it compares equal to its string value."""

    PENDING = "pending"
    COMMITTED = "committed"
    SPRAYED = "sprayed"
    MISSED = "missed"
    ABORTED = "aborted"
    REFUSED = "refused"

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True)
class WeedSighting:
    """One sighting of a weed: where it was seen, in the world frame (m). ``id``: the tracker's id, if it has one."""

    x: float
    y: float
    id: Any = None


@dataclass
class TargetRecord:
    """One weed of the target map. ``x, y``: world frame (m). ``status``: a :class:`TargetStatus`.
    ``head``: the head it was committed to; ``t_spray``: when its spray starts (clock s); ``y_tool``: the
    stroke position aimed at (m); ``v_cross``: the lateral velocity (m/s) its nozzle crosses it at through the
    window (fly-through, DESIGN §15; 0: a stop); ``seen``: how many detections it merged."""

    id: Any
    x: float
    y: float
    status: TargetStatus = TargetStatus.PENDING
    head: HeadId | None = None
    t_spray: float | None = None
    y_tool: float | None = None
    seen: int = 1
    v_cross: float = 0.0


def as_sighting(d: Any) -> WeedSighting:
    """A :class:`WeedSighting` from a ``WeedSighting``, a :class:`~bonnbot_opt.model.Weed`, ``(x, y)``, ``(id, x, y)``
    or anything with ``x``/``y`` (and optionally ``id``) attributes."""
    if isinstance(d, WeedSighting):
        return d
    if isinstance(d, Weed):
        return WeedSighting(d.x, d.y, d.id)
    if isinstance(d, Sequence) and not isinstance(d, str) and len(d) in (2, 3):
        return WeedSighting(float(d[0]), float(d[1])) if len(d) == 2 else WeedSighting(float(d[1]), float(d[2]), d[0])
    if hasattr(d, "x") and hasattr(d, "y"):
        return WeedSighting(float(d.x), float(d.y), getattr(d, "id", None))
    raise InvalidInputError("detections", f"expected WeedSighting, (x, y) or (id, x, y), got {d!r}")


class TargetMap:
    """Targets by id, with a grid index of cell ``max(merge_radius_m, 1 mm)`` for :meth:`match`.

    ``records``: ``id → TargetRecord`` (insertion order); ``forgotten``: how many targets :meth:`forget` removed,
    by their last status. Only a pending target moves with a new detection (a committed one keeps the position it
    is aimed at); :meth:`move` re-indexes it.
    """

    def __init__(self, merge_radius_m: float = 0.01) -> None:
        if not (math.isfinite(merge_radius_m) and merge_radius_m >= 0):
            raise InvalidInputError("merge_radius_m", f"must be >= 0 m, got {merge_radius_m!r}")
        self.merge_radius_m = float(merge_radius_m)
        self.records: dict[Any, TargetRecord] = {}
        self.forgotten: dict[str, int] = {s.value: 0 for s in (TargetStatus.SPRAYED, TargetStatus.MISSED,
                                                                TargetStatus.REFUSED)}
        #: Called with each record :meth:`forget` removes, before it goes (a run that forgets as it drives keeps
        #: what it needs of it: ``run_field(stream=True)``'s per-weed "planned").
        self.on_forget: Callable[[TargetRecord], None] | None = None
        self._cell = max(self.merge_radius_m, 1e-3)
        self._index: dict[tuple[int, int], list[Any]] = {}
        self._next_id = 0

    # -- reading ------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.records)

    def __iter__(self) -> Iterator[TargetRecord]:
        return iter(self.records.values())

    def __getitem__(self, tid: Any) -> TargetRecord:
        return self.records[tid]

    def get(self, tid: Any) -> TargetRecord | None:
        return self.records.get(tid)

    def with_status(self, *statuses: TargetStatus) -> list[TargetRecord]:
        """The records in any of ``statuses``, in insertion order."""
        return [rec for rec in self.records.values() if rec.status in statuses]

    def counts(self) -> dict[str, int]:
        """How many targets there were in each status (those forgotten included)."""
        out = {s.value: 0 for s in TargetStatus}
        for k, v in self.forgotten.items():
            out[k] += v
        for rec in self.records.values():
            out[str(rec.status)] = out.get(str(rec.status), 0) + 1
        return out

    def match(self, x: float, y: float) -> TargetRecord | None:
        """The target nearest to world ``(x, y)`` (m) within ``merge_radius_m``, or ``None``."""
        r2 = self.merge_radius_m ** 2
        cx, cy = int(math.floor(x / self._cell)), int(math.floor(y / self._cell))
        best, best_d2 = None, math.inf
        for i in (cx - 1, cx, cx + 1):
            for j in (cy - 1, cy, cy + 1):
                for tid in self._index.get((i, j), ()):
                    rec = self.records[tid]
                    d2 = (rec.x - x) ** 2 + (rec.y - y) ** 2
                    if d2 <= r2 and d2 < best_d2:
                        best, best_d2 = rec, d2
        return best

    # -- changing -----------------------------------------------------------------------------------
    def add(self, detections: Iterable[Any]) -> list[TargetRecord]:
        """Merge detections (anything :func:`as_sighting` takes; world frame, m): one with a known id, or without
        an id within ``merge_radius_m`` of a target (the nearest), is that target seen again — a pending target
        takes its position, any other keeps its own; the rest become new pending targets (returned)."""
        new: list[TargetRecord] = []
        for det in detections:
            d = as_sighting(det)
            rec = self.records.get(d.id) if d.id is not None else self.match(d.x, d.y)
            if rec is not None:
                if rec.status == TargetStatus.PENDING:
                    self.move(rec, d.x, d.y)
                rec.seen += 1
                continue
            tid = d.id
            if tid is None:
                tid = f"t{self._next_id}"
                self._next_id += 1
            rec = TargetRecord(tid, float(d.x), float(d.y))
            self.records[tid] = rec
            self._index.setdefault(self._key(rec), []).append(tid)
            new.append(rec)
        return new

    def move(self, rec: TargetRecord, x: float, y: float) -> None:
        """Give ``rec`` a new world position (m), keeping the index right."""
        self._unindex(rec)
        rec.x, rec.y = float(x), float(y)
        self._index.setdefault(self._key(rec), []).append(rec.id)

    def forget(self, rec: TargetRecord) -> None:
        """Remove a sprayed, missed or refused target from the map; :meth:`counts` still counts it."""
        if rec.status not in (TargetStatus.SPRAYED, TargetStatus.MISSED, TargetStatus.REFUSED):
            raise InvalidInputError("status", f"only sprayed, missed or refused targets go, got {rec.status}")
        if self.on_forget is not None:
            self.on_forget(rec)
        self._unindex(rec)
        del self.records[rec.id]
        self.forgotten[str(rec.status)] += 1

    def _key(self, rec: TargetRecord) -> tuple[int, int]:
        return int(math.floor(rec.x / self._cell)), int(math.floor(rec.y / self._cell))

    def _unindex(self, rec: TargetRecord) -> None:
        key = self._key(rec)
        cell = self._index.get(key)
        if cell is not None and rec.id in cell:
            cell.remove(rec.id)
            if not cell:  # an empty cell goes too: on a long lane the cells behind would grow with its length
                del self._index[key]


__all__ = ["WeedSighting", "TargetMap", "TargetRecord", "TargetStatus", "as_sighting"]
