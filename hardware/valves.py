"""Spray valves: a bank interface, a simulated bank, a Raspberry Pi GPIO bank.

The solenoid valves take 10–12 ms to open after the command (DESIGN §4). A
:class:`ValveBank` compensates: :meth:`ValveBank.schedule` ``(i, t_open_s, t_close_s)`` takes the
times the *spray* must start and stop (``time.monotonic()`` seconds) and issues the open command
``latency_s`` earlier and the close command ``close_latency_s`` earlier — per valve, when the bank is given
calibrated ``open_delays_s`` / ``close_delays_s`` (a slow valve's command goes out earlier;
:class:`~bonnbot_opt.hardware.valve_service.ValveConfig`, the ``[valves]`` table). A command whose issue time
has already passed is issued at once (and counted in :attr:`ValveBank.late_commands`).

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

A dead controller closes its valves (DESIGN §17.2): :class:`WatchdogValveBank` leaves the outputs to a separate
watchdog process (:mod:`~bonnbot_opt.hardware.valve_watchdog`) that it keeps alive with a heartbeat; the watchdog
closes every valve when the controller's process is gone (its socket reads end-of-file, SIGKILL included), when
the heartbeat stops for ``heartbeat_timeout_s``, and ends every pulse after ``max_open_s`` by itself.

GPIO wiring rule: a valve line the process has released (it exited, was killed, or closed the device) is an input,
and it must read *closed*: a pull-down resistor at an active-high driver's input (pull-up for an active-low one),
and a pin library that releases its lines when the process ends (gpiozero's ``lgpio`` / ``gpiod`` character-device
factories do; register-level access such as ``RPi.GPIO`` leaves the last level driven after the process died).
"""

from __future__ import annotations

import heapq
import itertools
import logging
import math
import os
import socket
import subprocess
import sys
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
    time compensated likewise (default 0); ``open_delays_s`` / ``close_delays_s``: the same per valve (``n``
    calibrated values, s, in ``[0, 1]``), in place of the two; ``clock``: a monotonic clock (s).
    """

    def __init__(
        self,
        n: int,
        *,
        latency_s: float = DEFAULT_OPEN_LATENCY_S,
        close_latency_s: float = 0.0,
        clock: Callable[[], float] = time.monotonic,
        threaded: bool = True,
        open_delays_s: Sequence[float] | None = None,
        close_delays_s: Sequence[float] | None = None,
    ) -> None:
        if n < 1:
            raise InvalidInputError("n", f"need at least one valve, got {n}")
        for name, val in (("latency_s", latency_s), ("close_latency_s", close_latency_s)):
            if not (math.isfinite(val) and val >= 0):
                raise InvalidInputError(name, f"must be >= 0, got {val}")
        self.n = n
        self.latency_s = float(latency_s)
        self.close_latency_s = float(close_latency_s)
        #: the open / close delay (s) each valve's commands are issued ahead by (:meth:`schedule`)
        self.open_delays = per_valve_delays(open_delays_s, n, self.latency_s, "open_delays_s")
        self.close_delays = per_valve_delays(close_delays_s, n, self.close_latency_s, "close_delays_s")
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
        #: ``(clock s, valve, ticket)`` of every scheduled open issued (past the interlocks), in order: with
        #: :attr:`refused`, the record of every pulse commanded and skipped (the as-applied record, DESIGN §16).
        self.opened: list[tuple[float, int, int]] = []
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
        are issued the valve's open / close delay earlier (:attr:`open_delays`, :attr:`close_delays`). Returns a
        ticket for :meth:`cancel`."""
        self._check(i)
        if not (math.isfinite(t_open_s) and math.isfinite(t_close_s)):
            raise InvalidInputError("t_open_s", "times must be finite")
        if t_close_s <= t_open_s:
            raise InvalidInputError("t_close_s", f"must be after t_open_s ({t_close_s} <= {t_open_s})")
        with self._cond:
            s_open, s_close = next(self._seq), next(self._seq)
            heapq.heappush(self._heap, (t_open_s - self.open_delays[i], s_open, i, True))
            heapq.heappush(self._heap, (t_close_s - self.close_delays[i], s_close, i, False))
            self._tickets[s_open] = s_close
            self._cond.notify_all()
            return s_open

    @property
    def threaded(self) -> bool:
        """Whether scheduled commands run on the bank's own thread (else the caller calls :meth:`run_pending`)."""
        return self._thread is not None

    def open_delay(self, i: int) -> float:
        """How long (s) valve ``i`` takes to open after its command: what :meth:`schedule` compensates."""
        return self.open_delays[i]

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
                if on:
                    self.opened.append((now, i, seq))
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
    ``valve_latency_s`` (default: the bank's open delay) after an open command, ``valve_close_latency_s``
    (default: its close delay) after a close — one value for all valves or one per valve (a slow valve)."""

    def __init__(
        self,
        n: int,
        *,
        latency_s: float = DEFAULT_OPEN_LATENCY_S,
        close_latency_s: float = 0.0,
        valve_latency_s: float | Sequence[float] | None = None,
        valve_close_latency_s: float | Sequence[float] | None = None,
        clock: Callable[[], float] = time.monotonic,
        threaded: bool = True,
        open_delays_s: Sequence[float] | None = None,
        close_delays_s: Sequence[float] | None = None,
    ) -> None:
        self.events: list[ValveEvent] = []
        super().__init__(
            n, latency_s=latency_s, close_latency_s=close_latency_s, clock=clock, threaded=threaded,
            open_delays_s=open_delays_s, close_delays_s=close_delays_s,
        )
        #: the simulated valves' own open / close times (s), per valve
        self.valve_latencies = self.open_delays if valve_latency_s is None else per_valve_delays(
            [valve_latency_s] * n if isinstance(valve_latency_s, int | float) else valve_latency_s, n, 0.0,
            "valve_latency_s")
        self.valve_close_latencies = self.close_delays if valve_close_latency_s is None else per_valve_delays(
            [valve_close_latency_s] * n if isinstance(valve_close_latency_s, int | float) else
            valve_close_latency_s, n, 0.0, "valve_close_latency_s")
        self.valve_latency_s = self.valve_latencies[0]
        self.valve_close_latency_s = self.valve_close_latencies[0]

    def _set(self, i: int, on: bool, now: float, scheduled: bool) -> None:
        lat = self.valve_latencies[i] if on else self.valve_close_latencies[i]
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

    ``check_wiring`` (default): before it drives them, each line is read released (an input without an internal
    pull), and a line that reads *open* so is refused in one line: the wiring rule of the module docstring (a
    released line must read closed) is broken, and a controller that dies would leave that valve spraying.
    """

    def __init__(
        self,
        pins: Sequence[int],
        *,
        active_high: bool = True,
        latency_s: float = DEFAULT_OPEN_LATENCY_S,
        close_latency_s: float = 0.0,
        threaded: bool = True,
        check_wiring: bool = True,
        open_delays_s: Sequence[float] | None = None,
        close_delays_s: Sequence[float] | None = None,
    ) -> None:
        try:
            import gpiozero
        except ImportError:
            raise GpioUnavailableError(
                "GpioValveBank needs gpiozero, which is not installed (pip install 'bonnbot-opt[gpio]')"
            ) from None
        if not pins:
            raise InvalidInputError("pins", "need at least one GPIO pin")
        if check_wiring:
            bad = released_lines_open(pins, active_high=active_high)
            if bad:
                pull = "pull-down" if active_high else "pull-up"
                raise InvalidInputError("pins", f"GPIO {', '.join(map(str, bad))} read open when released: wire a "
                                                f"{pull} at the valve driver's input (DESIGN §17.2)")
        self._devices = [
            gpiozero.DigitalOutputDevice(p, active_high=active_high, initial_value=False) for p in pins
        ]
        super().__init__(
            len(self._devices), latency_s=latency_s, close_latency_s=close_latency_s, threaded=threaded,
            open_delays_s=open_delays_s, close_delays_s=close_delays_s,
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


#: The most delay (s) a valve may be calibrated to: a slower valve is broken, not slow.
MAX_VALVE_DELAY_S = 1.0


def per_valve_delays(values: Sequence[float] | None, n: int, default: float, name: str) -> tuple[float, ...]:
    """``n`` delays (s, each in ``[0, MAX_VALVE_DELAY_S]``) from ``values`` (``None`` or empty: ``default`` for every
    valve); a wrong count or value is refused naming ``name``."""
    if values is None or len(values) == 0:
        return (float(default),) * n
    if isinstance(values, str | bytes) or len(values) != n:
        raise InvalidInputError(name, f"needs one delay per valve ({n}), got {values!r}")
    out = []
    for k, v in enumerate(values):
        if isinstance(v, bool) or not isinstance(v, int | float) or not (math.isfinite(v) and
                                                                         0 <= v <= MAX_VALVE_DELAY_S):
            raise InvalidInputError(f"{name}[{k}]", f"must be a delay in [0, {MAX_VALVE_DELAY_S:g}] s, got {v!r}")
        out.append(float(v))
    return tuple(out)


def released_lines_open(pins: Sequence[int], *, active_high: bool = True) -> list[int]:
    """The ``pins`` that read *open* (active) while released: read as inputs without an internal pull resistor, so
    that only the wiring decides (gpiozero ``InputDevice(pull_up=None)``)."""
    import gpiozero

    out = []
    for p in pins:
        dev = gpiozero.InputDevice(p, pull_up=None, active_state=active_high)
        try:
            if dev.is_active:
                out.append(int(p))
        finally:
            dev.close()
    return out


class WatchdogUnavailableError(BonnbotError, RuntimeError):
    """The valve watchdog process did not start or is gone."""


class WatchdogValveBank(ValveBank):
    """Valves whose outputs a separate watchdog process owns (module docstring; DESIGN §17.2).

    ``outputs``: ``"sim"`` (the watchdog appends every change to ``log_path``, see :meth:`log`) or ``"gpio"``
    (``pins``, ``active_high``, as :class:`GpioValveBank`, driven in the watchdog). A thread of this process sends
    a heartbeat every ``heartbeat_s``; the watchdog closes every valve and exits when it reads end-of-file (this
    process died), closes every valve when no line came for ``heartbeat_timeout_s`` (the next open opens again), and
    closes a valve open longer than ``max_open_s``. ``realtime``: the watchdog asks for ``SCHED_FIFO``
    (:attr:`realtime` says whether it got it).
    """

    def __init__(
        self,
        n: int,
        *,
        outputs: Literal["sim", "gpio"] = "sim",
        log_path: str | os.PathLike[str] | None = None,
        pins: Sequence[int] = (),
        active_high: bool = True,
        heartbeat_s: float = 0.01,
        heartbeat_timeout_s: float = 0.05,
        max_open_s: float = 0.5,
        realtime: bool = True,
        latency_s: float = DEFAULT_OPEN_LATENCY_S,
        close_latency_s: float = 0.0,
        threaded: bool = True,
        start_timeout_s: float = 5.0,
    ) -> None:
        for name, val in (("heartbeat_s", heartbeat_s), ("heartbeat_timeout_s", heartbeat_timeout_s),
                          ("max_open_s", max_open_s)):
            if not (math.isfinite(val) and 0.001 <= val <= 60):
                raise InvalidInputError(name, f"must be in [0.001, 60] s, got {val}")
        if heartbeat_timeout_s < 2 * heartbeat_s:
            raise InvalidInputError("heartbeat_timeout_s", f"must be at least twice heartbeat_s ({heartbeat_s} s), "
                                                           f"got {heartbeat_timeout_s}")
        if outputs not in ("sim", "gpio"):
            raise InvalidInputError("outputs", f"must be sim or gpio, got {outputs!r}")
        if outputs == "gpio" and len(pins) != n:
            raise InvalidInputError("pins", f"need one GPIO pin per valve ({n}), got {len(pins)}")
        if outputs == "sim" and log_path is None:
            raise InvalidInputError("log_path", "the simulated outputs need a log file")
        self.heartbeat_s, self.heartbeat_timeout_s, self.max_open_s = heartbeat_s, heartbeat_timeout_s, max_open_s
        self.log_path = None if log_path is None else os.fspath(log_path)
        #: Why the watchdog is gone (its socket failed), ``None`` while it runs.
        self.lost: str | None = None
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        from bonnbot_opt.hardware import valve_watchdog

        cmd = [sys.executable, "-I", os.path.abspath(valve_watchdog.__file__), "--fd", str(theirs.fileno()),
               "--valves", str(n), "--outputs", outputs, "--heartbeat-timeout", repr(heartbeat_timeout_s),
               "--max-open", repr(max_open_s)]
        if self.log_path is not None:
            cmd += ["--log", self.log_path]
        if outputs == "gpio":
            cmd += ["--pins", ",".join(str(int(p)) for p in pins)] + ([] if active_high else ["--active-low"])
        if realtime:
            cmd.append("--realtime")
        # its own session: a Ctrl-C or a signal to this process group does not reach the watchdog
        self._proc = subprocess.Popen(cmd, pass_fds=(theirs.fileno(),), start_new_session=True,
                                      stdin=subprocess.DEVNULL)
        theirs.close()
        self._sock = ours
        self._send_lock = threading.Lock()
        ours.settimeout(start_timeout_s)
        try:
            ready = ours.recv(3)
        except OSError:
            ready = b""
        #: Whether the watchdog runs under ``SCHED_FIFO``.
        self.realtime = ready == b"R1\n"
        if ready not in (b"R0\n", b"R1\n"):
            self._proc.kill()
            raise WatchdogUnavailableError(f"valve watchdog did not start (exit code {self._proc.poll()})")
        ours.settimeout(0.05)
        self._beat_stop = threading.Event()
        super().__init__(n, latency_s=latency_s, close_latency_s=close_latency_s, threaded=threaded)
        self._beat = threading.Thread(target=self._heartbeat, name="valve-heartbeat", daemon=True)
        self._beat.start()

    @property
    def pid(self) -> int:
        """The watchdog process's id."""
        return int(self._proc.pid)

    def _send(self, line: bytes) -> None:
        with self._send_lock:
            if self.lost is not None:
                return
            try:
                self._sock.sendall(line)
            except OSError as exc:
                self.lost = f"valve watchdog gone: {type(exc).__name__}: {exc}"
                log.error("%s (its valves are closed)", self.lost)

    def _heartbeat(self) -> None:
        while not self._beat_stop.wait(self.heartbeat_s):
            self._send(b"H\n")

    def _set(self, i: int, on: bool, now: float, scheduled: bool) -> None:
        self._send(b"O%d\n" % i if on else b"C%d\n" % i)

    def log(self) -> list[tuple[float, int, bool, str]]:
        """The simulated outputs' changes ``(time.monotonic() s, valve, open?, why)`` (``why``: ``command``,
        ``eof``, ``heartbeat``, ``max-open``, ``quit``, ``exit``)."""
        if self.log_path is None:
            return []
        return read_watchdog_log(self.log_path)

    def shutdown(self) -> None:
        super().shutdown()
        self._beat_stop.set()
        self._send(b"Q\n")
        try:
            self._proc.wait(2.0)
        except subprocess.TimeoutExpired:  # pragma: no cover - a watchdog that does not quit is killed
            self._proc.kill()
            self._proc.wait(2.0)
        self._sock.close()


def read_watchdog_log(path: str | os.PathLike[str]) -> list[tuple[float, int, bool, str]]:
    """The lines of a valve watchdog's ``--log``: ``(time.monotonic() s, valve, open?, why)``."""
    out = []
    with open(path, encoding="ascii") as fh:
        for line in fh:
            t, i, on, why = line.split()
            out.append((float(t), int(i), on == "1", why))
    return out
