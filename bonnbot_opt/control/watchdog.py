"""The controller's safety half: the drive watchdog's hold and trip, the spray permit, the following rule
(DESIGN §9.3, §9.4).

:class:`DriveWatchdog` owns the :class:`~bonnbot_opt.control.axis_port.DriveMonitor` and the trip lock. The monitor
calls it back — from its own thread with the real clock, inline from the controller's ``step()``/``watch()``
otherwise: *hold* closes the valves and refuses every open while the controller runs on; *clear* releases them;
*trip* closes the valves first, then stops every axis (concurrently) and leaves the trip *pending* until the
controller books it (:meth:`DriveWatchdog.book`: targets aborted, heads held, FAULTED). The valve bank asks
:meth:`DriveWatchdog.permit` before each scheduled open: no spray where the head is not, or not known to be.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from bonnbot_opt.control.axis_port import AxisPort, DriveMonitor
from bonnbot_opt.control.following_guard import FollowingGuard
from bonnbot_opt.control.head_state import HeadState
from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.hardware.valves import ValveBank

if TYPE_CHECKING:
    from bonnbot_opt.control.config import ControllerConfig

log = logging.getLogger(__name__)


class DriveWatchdog:
    """Hold, trip and permit for ``axes`` (axis ``i`` and valve ``i`` are head ``heads[i]``'s). ``running()``: whether
    the controller runs (callbacks act only then); ``threaded``: the monitor polls on threads of its own (real
    clock), else inline in :meth:`check` and :meth:`watch`. Times on ``clock`` (s)."""

    def __init__(self, axes: Sequence[AxisPort], valves: ValveBank, heads: Sequence[HeadState],
                 config: ControllerConfig, *, clock: Callable[[], float], threaded: bool,
                 running: Callable[[], bool]) -> None:
        self.axes, self.valves, self.heads, self.config = list(axes), valves, heads, config
        self.clock, self.threaded, self._running = clock, threaded, running
        self.monitor = DriveMonitor(self.axes, poll_s=config.drive_poll_s, stale_s=config.drive_stale_s,
                                    trip_s=config.drive_trip_s, clock=clock, on_hold=self.on_hold,
                                    on_trip=self.on_trip, on_clear=self.on_clear)
        #: The following-error rule's per-head timers (:class:`~bonnbot_opt.control.following_guard.FollowingGuard`).
        self.following = FollowingGuard(len(self.axes), config.following_trip_m, config.following_persist_s,
                                        config.following_trip_s)
        #: Why the valves are held now (an axis late or just reconnected), ``None`` when they are not.
        self.holding: str | None = None
        #: ``(clock s, reason)`` of every hold (valves closed and opens refused while the controller runs on).
        self.holds: list[tuple[float, str]] = []
        #: ``(clock s, "released" | "reset")``: when the valves were allowed to open again after a hold or a trip.
        self.resumes: list[tuple[float, str]] = []
        #: valve ticket → (head index, target y in m): what each scheduled pulse needs (:meth:`permit`).
        self.spray_targets: dict[Any, tuple[int, float]] = {}
        self._lock = threading.RLock()
        self._pending: tuple[float, str] | None = None  # a trip started here, not yet booked
        self._axes_stopped = threading.Event()  # set once a pending trip has stopped every axis
        valves.permit = self.permit

    # -- lifetime -----------------------------------------------------------------------------------
    def arm(self) -> None:
        """Fresh readings of every axis, valves released, then the monitor judges (and, threaded, polls on its own)."""
        self.monitor.armed = False
        self.monitor.poll_all()
        self._pending = None
        self.holding = None
        self.valves.release()
        self.following.reset()
        self.monitor.armed = True
        if self.threaded:
            self.monitor.start()

    def shutdown(self) -> None:
        """Stop judging, close every valve, stop every axis (best effort), stop the pollers."""
        self.monitor.armed = False
        self.stop_everything()
        self.monitor.stop()

    @property
    def tripping(self) -> bool:
        """A trip was started here and not booked yet: the axes are (being) stopped, send nothing more."""
        return self._pending is not None

    # -- judging ------------------------------------------------------------------------------------
    def check(self, now: float) -> str:
        """Empty when every axis answers in time and reports nothing wrong, no follow ended in an error and no head
        stays off its commanded motion; otherwise why not, per axis. Inline it polls first."""
        if not self.threaded:
            self.monitor.poll_all()
        self.monitor.check(now)
        with self._lock:
            if self._pending is not None:
                return self._pending[1]
        problems = []
        for h in self.heads:
            handle = h.handle
            if handle is not None and handle.done() and handle.error is not None:
                problems.append(f"axis {h.index}: {type(handle.error).__name__}: {handle.error}")
        problems += self.following_errors(now)
        return "; ".join(problems)

    def watch(self, now: float | None = None) -> None:
        """Between cycles: poll (inline) and judge every axis, and trip on a following error."""
        if not self.threaded:
            self.monitor.poll_all()
        self.monitor.check(now)
        why = "; ".join(self.following_errors(self.clock() if now is None else now))
        if why:
            self.on_trip(why)

    def following_errors(self, now: float) -> list[str]:
        """Heads that do not follow their commanded motion (:mod:`bonnbot_opt.control.following_guard`): why, per
        head."""
        ax = self.config.axis
        out = []
        for h in self.heads:
            r = self.monitor.readings[h.index]
            p_meas = self.monitor.position(h.index, now)
            if p_meas is None:
                continue
            t_a = max(r.t - 0.03, h.motion.since)
            try:
                P, V, _ = h.motion.at([t_a, max(t_a, r.t)])
            except InvalidInputError:
                continue
            p_cmd = min(max(float(P[1]), ax.stroke_lo), ax.stroke_hi)
            why = self.following.check(h.index, r.t, p_meas, p_cmd, V[0] == 0.0 and V[1] == 0.0)
            if why is not None:
                out.append(why)
        return out

    def permit(self, i: int, ticket: Any, now: float) -> str | None:
        """Asked by the valve bank before a scheduled open: refuse it (with a reason) when the head is not where the
        spray needs it — both its measured position off the spray's target and off its commanded position at the
        measurement by more than ``spray_guard_m`` — or when no fresh position is known."""
        entry = self.spray_targets.get(ticket)
        if entry is None:
            return None
        _, y = entry
        guard = self.config.spray_guard_m
        if self.threaded:
            p_meas = self.monitor.position(i, now)
            t_meas = self.monitor.readings[i].t
        else:
            try:
                p_meas, t_meas = float(self.axes[i].position()), now
            except Exception:  # noqa: BLE001 - no answer: no spray
                p_meas = None
        if p_meas is None:
            return f"head {i}: no fresh position"
        if abs(p_meas - y) <= guard:
            return None
        try:
            p_cmd = float(self.heads[i].motion.at([t_meas])[0][0])
        except InvalidInputError:
            p_cmd = math.inf
        if abs(p_meas - p_cmd) <= guard:
            return None
        return (f"head {i} at {p_meas:.4f} m, the spray needs {y:.4f} m and it was told {p_cmd:.4f} m "
                f"(guard {guard * 1e3:.0f} mm)")

    # -- the monitor's callbacks (its thread, or inline) ---------------------------------------------
    def on_hold(self, reason: str) -> None:
        # the valves first, then the record: a hold's time is when opens were already refused (logging under
        # load takes milliseconds, and a scheduled open issued meanwhile would lie after the hold it slipped past)
        first = self.holding is None
        self.holding = reason
        self.valves.inhibit(reason)
        if first:
            self.holds.append((self.clock(), reason))
            log.warning("valves held: %s", reason)

    def on_clear(self) -> None:
        if self.holding is None:
            return
        with self._lock:
            if self._pending is not None or not self._running():
                return
            log.info("valves released (was held: %s)", self.holding)
            self.holding = None
            self.resumes.append((self.clock(), "released"))
            self.valves.release()

    def on_trip(self, reason: str) -> None:
        """The fast half of a trip: valves closed and opens refused first, then every axis stopped (concurrently);
        the controller's next cycle books it (:meth:`book`)."""
        if not self._running() or self._pending is not None:
            return
        self.close_valves(reason)
        t = self.clock()  # after the valves closed (on_hold's rule)
        with self._lock:
            if self._pending is not None:
                return
            self.monitor.armed = False
            self._axes_stopped.clear()
            self._pending = (t, reason)
        try:
            notes = self.stop_axes()
            if notes:
                self._pending = (t, reason + f" [{'; '.join(notes)}]")
        finally:
            self._axes_stopped.set()
        log.error("drive watchdog: %s", reason)

    def book(self, reason: str, now: float) -> tuple[float, str]:
        """Finish a trip: the pending one (waiting until its axes are stopped), else one for ``reason`` at ``now``
        (valves closed, axes stopped here). Returns when it happened (clock s) and why, with what failed."""
        if self._pending is not None:
            self._axes_stopped.wait(1.0)  # the monitor's trip is stopping the axes: booked, the trip is complete
        with self._lock:
            pending, self._pending = self._pending, None
            self.monitor.armed = False
        if pending is not None:
            self.close_valves(pending[1])
            return pending
        notes = self.close_valves(reason)
        notes += self.stop_axes()
        return now, reason + (f" [{'; '.join(notes)}]" if notes else "")

    # -- acting -------------------------------------------------------------------------------------
    def close_valves(self, reason: str) -> list[str]:
        """Close every valve and refuse opens until released; what failed."""
        try:
            self.valves.inhibit(reason)
            self.valves.stop()
        except Exception as exc:  # pragma: no cover - a bank that cannot close is reported
            return [f"valves: {exc}"]
        return []

    def stop_everything(self) -> list[str]:
        return self.close_valves("stopped") + self.stop_axes()

    def stop_axes(self) -> list[str]:
        """Cancel every follow and stop every axis at once (threaded: all axes concurrently, so that a late one
        delays no other); what failed."""
        notes: list[str] = []
        for h in self.heads:
            if h.handle is not None:
                try:
                    h.handle.cancel(wait=False)
                except Exception:  # pragma: no cover
                    pass

        def stop_one(i: int) -> None:
            # quick stop (controlword 02h) brakes with the quick-stop deceleration 6085h at once; a halt (bit 8)
            # would brake with the profile deceleration of the last set-point, which a smooth profile keeps low
            try:
                self.axes[i].quick_stop()
            except Exception as exc:
                notes.append(f"axis {i} not stopped: {type(exc).__name__}: {exc}")

        if not self.threaded:
            for i in range(len(self.axes)):
                stop_one(i)
            return notes
        threads = [threading.Thread(target=stop_one, args=(i,), name=f"stop-{i}", daemon=True)
                   for i in range(len(self.axes))]
        for t in threads:
            t.start()
        deadline = time.monotonic() + 0.5
        for i, t in enumerate(threads):
            t.join(max(0.0, deadline - time.monotonic()))
            if t.is_alive():
                notes.append(f"axis {i} not stopped within 0.5 s")
        return notes

    def wait_standstill(self, timeout_s: float = 1.0, poll_s: float = 0.02) -> None:
        """Wait (real time, at most ``timeout_s``) until no axis that answers still moves, so that the heads'
        rest positions read at reset are where they stay (a quick stop takes up to ``v/a_max``)."""
        deadline = time.monotonic() + timeout_s
        last: list[float | None] = []
        for axis in self.axes:
            try:
                last.append(float(axis.position()))
            except Exception:
                last.append(None)
        while time.monotonic() < deadline:
            time.sleep(poll_s)
            moving = False
            for i, axis in enumerate(self.axes):
                prev = last[i]
                if prev is None:
                    continue
                try:
                    p = float(axis.position())
                except Exception:
                    continue
                moving |= abs(p - prev) > 1e-6
                last[i] = p
            if not moving:
                return


__all__ = ["DriveWatchdog"]
