"""Spray valves: a bank interface, a simulated bank, a Raspberry Pi GPIO bank.

The solenoid valves take 10–12 ms to open after the command (DESIGN §4). A
:class:`ValveBank` compensates: :meth:`ValveBank.schedule` ``(i, t_open_s, t_close_s)`` takes the
times the *spray* must start and stop (``time.monotonic()`` seconds) and issues the open command
``latency_s`` earlier and the close command ``close_latency_s`` earlier. A command whose issue
time has already passed is issued at once (and counted in :attr:`ValveBank.late_commands`).

:meth:`ValveBank.schedule` returns a ticket; :meth:`ValveBank.cancel` takes a pulse back as long as its open
command has not been issued (a controller re-times a spray that way when a newer pose estimate moves it).

Fail-closed interlocks (DESIGN §9.3): :meth:`ValveBank.inhibit` closes every valve at once and refuses every
open — immediate or scheduled — until :meth:`ValveBank.release`; a ``permit(valve, ticket, now)`` callback, when
set, is asked before each scheduled open is issued and refuses it by returning a reason (e.g. the head is not where
the spray needs it). Refused opens are recorded in :attr:`ValveBank.refused` (their closes still run).

Scheduled commands run on a background thread (``threaded=True``, the default) or, for
deterministic tests, when the caller calls :meth:`ValveBank.run_pending` with its own clock.

Back-ends implement :meth:`ValveBank._set`. :class:`GpioValveBank` imports ``gpiozero`` only when
it is instantiated; without it, it raises :class:`GpioUnavailableError` (one line).
"""

from __future__ import annotations

import heapq
import itertools
import logging
import math
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

from bonnbot_opt.errors import BonnbotError, InvalidInputError

log = logging.getLogger(__name__)

#: Mid-range of the 10–12 ms opening time of BonnBot-I's valves (s).
DEFAULT_OPEN_LATENCY_S = 0.011


class GpioUnavailableError(BonnbotError, ImportError):
    """``gpiozero`` is needed for :class:`GpioValveBank` and is not installed."""


@dataclass(frozen=True)
class ValveEvent:
    """One valve command: ``commanded_t`` when it was issued, ``effective_t`` when the valve acts."""

    valve: int
    action: Literal["open", "close"]
    commanded_t: float
    effective_t: float
    scheduled: bool = False


class ValveBank(ABC):
    """``n`` valves with opening-latency compensation.

    ``latency_s``: opening time compensated by :meth:`schedule` (s); ``close_latency_s``: closing
    time compensated likewise (default 0); ``clock``: a monotonic clock (s).
    """

    def __init__(
        self,
        n: int,
        *,
        latency_s: float = DEFAULT_OPEN_LATENCY_S,
        close_latency_s: float = 0.0,
        clock: Callable[[], float] = time.monotonic,
        threaded: bool = True,
    ) -> None:
        if n < 1:
            raise InvalidInputError("n", f"need at least one valve, got {n}")
        for name, val in (("latency_s", latency_s), ("close_latency_s", close_latency_s)):
            if not (math.isfinite(val) and val >= 0):
                raise InvalidInputError(name, f"must be >= 0, got {val}")
        self.n = n
        self.latency_s = float(latency_s)
        self.close_latency_s = float(close_latency_s)
        self.clock = clock
        self._open = [False] * n
        self._heap: list[tuple[float, int, int, bool]] = []
        self._seq = itertools.count()
        self._tickets: dict[int, int] = {}  # ticket (= the open command's seq) → close seq, while the open is pending
        self._dropped: set[int] = set()  # seqs of cancelled commands still in the heap
        self._cond = threading.Condition()
        self._closed = False
        #: Scheduled commands issued after their compensated time (the schedule came too late).
        self.late_commands = 0
        #: Why opens are refused now (:meth:`inhibit`), ``None`` when they are not.
        self.inhibited: str | None = None
        #: ``permit(valve, ticket, now) -> reason | None``, asked before each scheduled open (``None``: no check).
        self.permit: Callable[[int, int, float], str | None] | None = None
        #: ``(clock s, valve, ticket or None, reason)`` of every open refused (inhibited or not permitted).
        self.refused: list[tuple[float, int, int | None, str]] = []
        self._thread: threading.Thread | None = None
        if threaded:
            self._thread = threading.Thread(target=self._worker, name=type(self).__name__, daemon=True)
            self._thread.start()

    # -- back-end ---------------------------------------------------------------------------------

    @abstractmethod
    def _set(self, i: int, on: bool, now: float, scheduled: bool) -> None:
        """Drive valve ``i`` open (``on``) or closed; ``now`` is the clock reading."""

    # -- commands ---------------------------------------------------------------------------------

    def _check(self, i: int) -> None:
        if not 0 <= i < self.n:
            raise InvalidInputError("valve", f"index {i} outside 0..{self.n - 1}")

    def _command(self, i: int, on: bool, scheduled: bool = False) -> None:
        with self._cond:
            self._open[i] = on
            self._set(i, on, self.clock(), scheduled)

    def open(self, i: int) -> None:
        """Open valve ``i`` now (no compensation: the spray starts ``latency_s`` later); refused while
        :meth:`inhibit` holds."""
        self._check(i)
        with self._cond:
            if self.inhibited is not None:
                self.refused.append((self.clock(), i, None, f"valves held: {self.inhibited}"))
                return
            self._command(i, True)

    def inhibit(self, reason: str) -> None:
        """Close every valve now and refuse every open (immediate or scheduled) until :meth:`release`; pending
        scheduled commands stay (their opens are refused when due, their closes run)."""
        with self._cond:
            self.inhibited = str(reason)
            for i in range(self.n):  # close even valves believed closed: the command is what counts
                if self._open[i]:
                    self._command(i, False)

    def release(self) -> None:
        """Allow opens again (after :meth:`inhibit`)."""
        with self._cond:
            self.inhibited = None

    def close(self, i: int) -> None:
        """Close valve ``i`` now."""
        self._check(i)
        self._command(i, False)

    def close_all(self) -> None:
        """Close every valve now (pending scheduled commands stay; see :meth:`stop`)."""
        with self._cond:
            for i in range(self.n):
                if self._open[i]:
                    self._command(i, False)

    def cancel_all(self) -> None:
        """Drop every pending scheduled command (valves keep their state)."""
        with self._cond:
            self._heap.clear()
            self._tickets.clear()
            self._dropped.clear()
            self._cond.notify_all()

    def stop(self) -> None:
        """Emergency stop: cancel pending commands and close every valve."""
        with self._cond:
            self.cancel_all()
            self.close_all()

    def is_open(self, i: int) -> bool:
        """Whether valve ``i`` was last commanded open."""
        self._check(i)
        return self._open[i]

    def schedule(self, i: int, t_open_s: float, t_close_s: float) -> int:
        """Spray with valve ``i`` from ``t_open_s`` to ``t_close_s`` (clock seconds); the commands
        are issued ``latency_s`` / ``close_latency_s`` earlier. Returns a ticket for :meth:`cancel`."""
        self._check(i)
        if not (math.isfinite(t_open_s) and math.isfinite(t_close_s)):
            raise InvalidInputError("t_open_s", "times must be finite")
        if t_close_s <= t_open_s:
            raise InvalidInputError("t_close_s", f"must be after t_open_s ({t_close_s} <= {t_open_s})")
        with self._cond:
            s_open, s_close = next(self._seq), next(self._seq)
            heapq.heappush(self._heap, (t_open_s - self.latency_s, s_open, i, True))
            heapq.heappush(self._heap, (t_close_s - self.close_latency_s, s_close, i, False))
            self._tickets[s_open] = s_close
            self._cond.notify_all()
            return s_open

    def cancel(self, ticket: int) -> bool:
        """Take back the pulse of ``ticket`` if its open command has not been issued yet (both commands go);
        ``False`` when it has (the pulse runs as scheduled) or the ticket is unknown."""
        with self._cond:
            s_close = self._tickets.pop(ticket, None)
            if s_close is None:
                return False
            self._dropped.update((ticket, s_close))
            self._cond.notify_all()
            return True

    def pending(self) -> list[tuple[float, int, bool]]:
        """Pending commands ``(issue time, valve, open?)`` in issue order."""
        with self._cond:
            return [(t, i, on) for t, s, i, on in sorted(self._heap) if s not in self._dropped]

    def run_pending(self, now: float | None = None) -> int:
        """Issue every scheduled command due at ``now`` (default: the clock); returns how many."""
        count = 0
        with self._cond:
            now = self.clock() if now is None else now
            while self._heap and self._heap[0][0] <= now:
                t_cmd, seq, i, on = heapq.heappop(self._heap)
                if seq in self._dropped:
                    self._dropped.discard(seq)
                    continue
                self._tickets.pop(seq, None)  # an open issued: its pulse can no longer be cancelled
                if on:
                    why = (f"valves held: {self.inhibited}" if self.inhibited is not None
                           else self.permit(i, seq, now) if self.permit is not None else None)
                    if why is not None:
                        self.refused.append((now, i, seq, why))
                        continue
                if now - t_cmd > 0.002:
                    self.late_commands += 1
                self._open[i] = on
                self._set(i, on, now, True)
                count += 1
        return count

    def _worker(self) -> None:
        with self._cond:
            while not self._closed:
                if not self._heap:
                    self._cond.wait()
                    continue
                wait = self._heap[0][0] - self.clock()
                if wait > 0:
                    self._cond.wait(wait)
                    continue
                self.run_pending()

    def shutdown(self) -> None:
        """Close every valve and stop the scheduler thread."""
        with self._cond:
            self.stop()
            self._closed = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(1.0)

    def __enter__(self) -> ValveBank:
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()


class SimulatedValveBank(ValveBank):
    """Records every command as a :class:`ValveEvent`; the simulated valve acts
    ``valve_latency_s`` (default: ``latency_s``) after an open command, ``valve_close_latency_s``
    (default ``close_latency_s``) after a close."""

    def __init__(
        self,
        n: int,
        *,
        latency_s: float = DEFAULT_OPEN_LATENCY_S,
        close_latency_s: float = 0.0,
        valve_latency_s: float | None = None,
        valve_close_latency_s: float | None = None,
        clock: Callable[[], float] = time.monotonic,
        threaded: bool = True,
    ) -> None:
        self.valve_latency_s = latency_s if valve_latency_s is None else float(valve_latency_s)
        self.valve_close_latency_s = (
            close_latency_s if valve_close_latency_s is None else float(valve_close_latency_s)
        )
        self.events: list[ValveEvent] = []
        super().__init__(
            n, latency_s=latency_s, close_latency_s=close_latency_s, clock=clock, threaded=threaded
        )

    def _set(self, i: int, on: bool, now: float, scheduled: bool) -> None:
        lat = self.valve_latency_s if on else self.valve_close_latency_s
        self.events.append(ValveEvent(i, "open" if on else "close", now, now + lat, scheduled))

    def spray_intervals(self, i: int) -> list[tuple[float, float]]:
        """``(start, end)`` of each effective spray of valve ``i`` (end ``inf`` if still open)."""
        out: list[tuple[float, float]] = []
        start: float | None = None
        for ev in sorted((e for e in self.events if e.valve == i), key=lambda e: e.effective_t):
            if ev.action == "open" and start is None:
                start = ev.effective_t
            elif ev.action == "close" and start is not None:
                out.append((start, ev.effective_t))
                start = None
        if start is not None:
            out.append((start, math.inf))
        return out


class GpioValveBank(ValveBank):
    """Valves on Raspberry Pi GPIO pins via ``gpiozero.DigitalOutputDevice`` (BCM numbering).

    ``pins[i]`` drives valve ``i``; ``active_high=False`` for low-active driver boards.
    ``gpiozero`` (extra ``bonnbot-opt[gpio]``) is imported here, not at module import.
    """

    def __init__(
        self,
        pins: Sequence[int],
        *,
        active_high: bool = True,
        latency_s: float = DEFAULT_OPEN_LATENCY_S,
        close_latency_s: float = 0.0,
        threaded: bool = True,
    ) -> None:
        try:
            import gpiozero
        except ImportError:
            raise GpioUnavailableError(
                "GpioValveBank needs gpiozero, which is not installed (pip install 'bonnbot-opt[gpio]')"
            ) from None
        if not pins:
            raise InvalidInputError("pins", "need at least one GPIO pin")
        self._devices = [
            gpiozero.DigitalOutputDevice(p, active_high=active_high, initial_value=False) for p in pins
        ]
        super().__init__(
            len(self._devices), latency_s=latency_s, close_latency_s=close_latency_s, threaded=threaded
        )

    def _set(self, i: int, on: bool, now: float, scheduled: bool) -> None:
        dev = self._devices[i]
        if on:
            dev.on()
        else:
            dev.off()

    def shutdown(self) -> None:
        super().shutdown()
        for dev in self._devices:
            try:
                dev.close()
            except Exception:  # pragma: no cover - hardware specific
                log.warning("could not release GPIO %s", dev)
