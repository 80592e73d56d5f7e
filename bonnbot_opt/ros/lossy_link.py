"""A lossy network link: drops, duplicates, reorders and delays messages with given rates (DESIGN §17.3).

:class:`LossyLink` is the fault layer without ROS in it: :meth:`LossyLink.offer` takes a message at a time (s) and
decides its fate from a seeded generator — lost (``loss``), delivered after a delay drawn uniformly from
``delay_s`` and in order with the messages before it (a delayed message holds back the ones after it, as a queue
does), delivered *out of order* (``reorder``: held back past the next message, which overtakes it), and, when it
is not lost, delivered twice (``duplicate``: the copy a little later). :meth:`LossyLink.due` gives the messages due
by a time, in delivery order. Every decision is logged (:attr:`LossyLink.log`) so that a test can compare what the
receiver did with what it was sent; :attr:`LossyLink.counts` sums them (``sent``, ``dropped``, ``duplicated``,
``reordered``, ``delayed``: delivered more than 1 ms after it was offered, ``delivered``: what left the link).

For the full chain (``ros play-sim --lossy``, DESIGN §17.3): :func:`parse_spec` reads the command line's rates,
:func:`pose_checks` judges the valve log against the poses the controller was sent, and :func:`with_clean` puts a
clean run's figures beside the lossy run's.
"""

from __future__ import annotations

import heapq
import itertools
import json
import math
import random
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bonnbot_opt.errors import InvalidInputError


@dataclass(frozen=True)
class LinkRates:
    """Probabilities per message (``loss``, ``duplicate``, ``reorder``) and the delay range ``delay_s`` (s)."""

    loss: float = 0.10
    duplicate: float = 0.05
    reorder: float = 0.05
    delay_s: tuple[float, float] = (0.0, 0.2)

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            val = getattr(self, name)
            if not (math.isfinite(val) and 0.0 <= val <= 1.0):
                raise InvalidInputError(name, f"must be a probability in [0, 1], got {val}")
        lo, hi = self.delay_s
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi <= 10.0):
            raise InvalidInputError("delay_s", f"need 0 <= low <= high <= 10 s, got {self.delay_s}")


@dataclass
class LossyLink:
    """One direction of one topic through a lossy network (module docstring), reproducible from ``seed``."""

    rates: LinkRates = field(default_factory=LinkRates)
    seed: int = 0
    #: ``(offered at, message key, fate)``: fate ``lost``, ``delivered``, ``reordered`` or ``duplicated``.
    log: list[tuple[float, Any, str]] = field(default_factory=list)
    _rng: random.Random = field(init=False)
    _heap: list[tuple[float, int, Any]] = field(init=False, default_factory=list)
    _seq: itertools.count[int] = field(init=False, default_factory=itertools.count)
    _last_in_order: float = field(init=False, default=-math.inf)
    #: fates summed (module docstring)
    counts: dict[str, int] = field(init=False, default_factory=lambda: dict.fromkeys(
        ("sent", "dropped", "duplicated", "reordered", "delayed", "delivered"), 0))

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed)

    def _push(self, t: float, now: float, msg: Any) -> None:
        heapq.heappush(self._heap, (t, next(self._seq), msg))
        self.counts["delayed"] += int(t - now > 1e-3)

    def offer(self, msg: Any, now: float, key: Any = None) -> None:
        """Send ``msg`` at ``now`` (s); ``key`` names it in :attr:`log` (default: the message)."""
        r, key = self._rng, msg if key is None else key
        lo, hi = self.rates.delay_s
        self.counts["sent"] += 1
        if r.random() < self.rates.loss:
            self.log.append((now, key, "lost"))
            self.counts["dropped"] += 1
            return
        t = now + r.uniform(lo, hi)
        if r.random() < self.rates.reorder:
            # held back past what comes next: at least as late as the next in-order message can be
            t = max(t, self._last_in_order) + hi + 0.02
            self.log.append((now, key, "reordered"))
            self.counts["reordered"] += 1
        else:
            t = max(t, self._last_in_order)  # a queue: a delayed message holds back the ones after it
            self._last_in_order = t
            self.log.append((now, key, "delivered"))
        self._push(t, now, msg)
        if r.random() < self.rates.duplicate:
            self._push(t + r.uniform(0.0, max(hi - lo, 0.01)), now, msg)
            self.log.append((now, key, "duplicated"))
            self.counts["duplicated"] += 1

    def due(self, now: float) -> list[Any]:
        """The messages due by ``now`` (s), in delivery order; they leave the link."""
        out = []
        while self._heap and self._heap[0][0] <= now:
            out.append(heapq.heappop(self._heap)[2])
        self.counts["delivered"] += len(out)
        return out

    def next_due(self) -> float:
        """When the next message is due (s; ``inf`` when none waits)."""
        return self._heap[0][0] if self._heap else math.inf


#: The topic prefix of the controller's pose relayed through a lossy link (``ros play-sim --lossy``).
RELAY_PREFIX = "lossy/"
#: ``--lossy`` fields: the spec's name → :class:`LinkRates`' field (``delay`` is ``LO-HI`` or one value, s)
SPEC_FIELDS = {"loss": "loss", "dup": "duplicate", "reorder": "reorder", "delay": "delay_s", "seed": "seed"}


def parse_spec(text: str, flag: str = "--lossy") -> tuple[LinkRates, int]:
    """``(rates, seed)`` from ``loss=0.1,dup=0.05,reorder=0.05,delay=0-0.2[,seed=N]``; a field left out keeps
    :class:`LinkRates`' default (seed 0). A bad field is refused in one line naming it (``--lossy dup``)."""
    vals: dict[str, Any] = {}
    seed = 0
    for item in (s.strip() for s in text.split(",")):
        key, sep, raw = item.partition("=")
        key, raw = key.strip(), raw.strip()
        if not sep or key not in SPEC_FIELDS:
            raise InvalidInputError(flag, f"{item!r} is not one of {'=, '.join(SPEC_FIELDS)}= "
                                          "(e.g. loss=0.1,dup=0.05,reorder=0.05,delay=0-0.2,seed=1)")
        try:
            if key == "seed":
                seed = int(raw)
            elif key == "delay":
                lo, dash, hi = raw.partition("-")
                vals["delay_s"] = (float(lo), float(hi if dash else lo))
            else:
                vals[SPEC_FIELDS[key]] = float(raw)
        except ValueError:
            raise InvalidInputError(f"{flag} {key}", f"{raw!r} is not a number"
                                    + (" (delay: LO-HI in s)" if key == "delay" else "")) from None
    try:
        return LinkRates(**vals), seed
    except InvalidInputError as exc:
        name = {v: k for k, v in SPEC_FIELDS.items()}.get(exc.field, exc.field)
        raise InvalidInputError(f"{flag} {name}", exc.rule) from None


def pose_checks(opens: list[float], delivered: list[tuple[float, float]], timeout_s: float,
                dropped_by_controller: int, received_by_controller: int, slack_s: float = 0.05) -> dict[str, Any]:
    """The valve log against the poses sent to the controller (times: one clock, s).

    ``opens``: the stamps of the valve messages that open a valve; ``delivered``: ``(sent at, pose stamp)`` of every
    pose the link delivered, in order; ``dropped_by_controller``: what the controller counted as out of order or
    repeated; ``received_by_controller``: every pose it counted at all (taken, stale, dropped).

    ``fresh_pose_at_every_opening``: each opening lies within ``timeout_s`` (+ ``slack_s`` for the loopback) of the
    newest pose stamp delivered before it. ``out_of_order_dropped``: the controller dropped (at least) every pose
    that it surely had to: one fresh by ``slack_s`` on delivery (the controller takes it, or drops it as not newer)
    whose stamp is not newer than such a pose delivered before it (``delivered_not_newer``); a pose it never
    received (``not_received``) counts as dropped. A pose near the stale bound may go either way and is left out.
    """
    ages = []
    k, newest = 0, -math.inf
    for t_c in sorted(opens):
        while k < len(delivered) and delivered[k][0] <= t_c:
            newest = max(newest, delivered[k][1])
            k += 1
        ages.append(t_c - newest)  # inf: an opening before any pose
    known = math.isfinite(timeout_s)  # the controller's timeout comes from its diagnostics: none, no pass
    late = [a for a in ages if not known or not a <= timeout_s + slack_s]
    finite = [a for a in ages if math.isfinite(a)]
    last, backwards, borderline = -math.inf, 0, 0
    for t, stamp in delivered:
        if not (known and t - stamp + slack_s <= timeout_s):  # may be stale when the controller reads it
            borderline += 1
            continue
        if stamp <= last:
            backwards += 1
        last = max(last, stamp)
    missed = max(0, len(delivered) - received_by_controller)
    return {
        "fresh_pose_at_every_opening": {
            "ok": bool(opens) and not late, "openings": len(opens), "late": len(late),
            "worst_pose_age_s": max(finite) if finite else None, "bound_s": timeout_s + slack_s if known else None},
        "out_of_order_dropped": {
            "ok": known and dropped_by_controller + missed >= backwards,
            "delivered_not_newer": backwards,
            "controller_dropped": dropped_by_controller, "not_received": missed, "may_be_stale": borderline},
    }


def with_clean(lossy: dict[str, Any], clean: dict[str, Any]) -> dict[str, Any]:
    """The lossy run's report with the clean run's figures beside it (``clean``, ``hits_lossy_vs_clean``)."""
    keys = ("weeds", "hit", "loss_pct", "sprays", "planned", "crop_hits", "spray_error", "localization_rmse_m")
    out = dict(lossy)
    out["clean"] = {k: clean.get(k) for k in keys} | {"controller": run_health(clean)}
    out["controller"] = run_health(lossy)
    out["hits_lossy_vs_clean"] = {"lossy": lossy.get("hit"), "clean": clean.get("hit"),
                                  "difference": (lossy.get("hit") or 0) - (clean.get("hit") or 0)}
    return out


def run_health(rep: dict[str, Any]) -> dict[str, Any]:
    """What the shared CPU did to a run: the controller's deadline overruns, holds and the last hold's reason."""
    diag = rep.get("diagnostics", {})
    planner, safety = diag.get("bonnbot_controller: planner", {}), diag.get("bonnbot_controller: safety", {})
    return {"deadline_overruns": int(planner.get("deadline_overruns", 0)), "holds": int(safety.get("holds", 0)),
            "resets": int(planner.get("resets", 0)), "last_reason": safety.get("reason", "")}


def relay_remap(topic: str) -> list[str]:
    """The ROS arguments that point the controller node's pose subscription at the player's relay of ``topic``."""
    return ["-r", f"controller:{topic}:={RELAY_PREFIX}{topic}"]


def run_bringup(build: Callable[[list[str], str], Any], spec: str, compare_clean: bool) -> tuple[int, Any]:
    """``ros bringup --player --lossy SPEC [--compare-clean]``: ``(exit code, report or None)``.

    ``build(player_args, report_path)`` makes the :class:`~bonnbot_opt.ros.bringup.Bringup` of one run (fresh
    nodes: a controller that had seen the field would not spray its weeds again). With ``compare_clean`` the clean
    run comes first and the lossy run's report gets its figures (:func:`with_clean`)."""
    from bonnbot_opt.ros import bringup

    with tempfile.TemporaryDirectory(prefix="bonnbot-lossy-") as tmp:
        clean = None
        if compare_clean:
            path = Path(tmp) / "clean.json"
            rc = bringup.run(build([], str(path)))
            if rc != 0 or not path.is_file():
                return rc or 1, None
            clean = json.loads(path.read_text())
        path = Path(tmp) / "lossy.json"
        rc = bringup.run(build(["--lossy", spec], str(path)))
        if not path.is_file():
            return rc or 1, None
        rep = json.loads(path.read_text())
    return rc, with_clean(rep, clean) if clean is not None else rep


__all__ = ["RELAY_PREFIX", "LinkRates", "LossyLink", "parse_spec", "pose_checks", "relay_remap", "run_bringup",
           "run_health", "with_clean"]
