"""The dryve D1 emulator in a child process of its own, as a real drive is hardware of its own.

:class:`EmulatorProcess` starts an :class:`~.emulator.EmulatorThread` in a spawned child process (Modbus TCP on
``host``, one listener per axis) and offers the parent :class:`~.emulator.EmulatorThread`'s fault-injection and trace
methods, each forwarded over a pipe and answered by the child. A master in the parent then shares its interpreter
(and its GIL) with nothing of the emulator: the drives' answers, their models' updates and the traces run on the
child's own interpreter, so they neither delay a csp writer nor are delayed by the planner (results.md, "The csp
writer's timing").

Fail closed: a child that exits (or is killed) closes its listeners, so every connected :class:`~.axis.Axis` fails
its next telegram and the controller trips on that (its own rule); every forwarded call after that raises
:class:`EmulatorProcessError` naming the child's pid and exit code, so a run never reads a trace the drives did not
write. A child whose parent is gone (its end of the pipe closed) stops serving at once.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import threading
from collections.abc import Iterator
from multiprocessing.connection import Connection
from typing import Any

from .errors import DryveError

#: The methods a parent may call on the child's :class:`~.emulator.EmulatorThread` (and nothing else).
FORWARDED = ("drop_connections", "set_delay", "trigger_fault", "clear_fault", "inject_following_error",
             "set_remote", "trace", "position", "stats")


class EmulatorProcessError(DryveError):
    """The emulator's child process is not there (it died, was killed, never started) or did not answer."""


def _serve(conn: Connection, axes: int, host: str, port: int, kwargs: dict[str, Any]) -> None:
    """The child: run the emulator, answer ``(name, args, kwargs)`` requests until ``None`` or the parent's end
    closes. Each answer is ``("ok", value)`` or ``("error", "Type: message")``."""
    from .emulator import EmulatorThread

    emu = EmulatorThread(axes, host=host, port=port, **kwargs)
    try:
        ports = emu.start()
    except BaseException as exc:  # reported to the parent, which raises it
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ok", (emu.host, ports)))
    try:
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):  # the parent is gone
                break
            if msg is None:
                break
            name, args, kw = msg
            try:
                if name not in FORWARDED:
                    raise AttributeError(f"{name!r} is not forwarded to the emulator")
                conn.send(("ok", getattr(emu, name)(*args, **kw)))
            except Exception as exc:
                conn.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        emu.stop()


class EmulatorProcess:
    """Emulated dryve D1 axes served by a child process (``multiprocessing``'s ``spawn``: no thread or lock of
    the parent is copied). Use as a context manager or :meth:`start` / :meth:`stop`; ``host``, ``port`` and
    ``kwargs`` as for :class:`~.emulator.DryveEmulator` (``config`` an :class:`~.drive_model.AxisConfig`).
    ``call_timeout_s``: how long a forwarded call may take (s) before it raises :class:`EmulatorProcessError`."""

    def __init__(self, axes: int = 4, *, host: str = "127.0.0.1", port: int = 0, start_timeout_s: float = 60.0,
                 call_timeout_s: float = 10.0, **kwargs: Any) -> None:
        self.axes = axes
        self._args = (axes, host, port, kwargs)
        self._start_timeout_s = start_timeout_s
        self._call_timeout_s = call_timeout_s
        self._proc: Any = None
        self._conn: Connection | None = None
        self._lock = threading.Lock()  # one request and its answer at a time (the campaign calls from a thread)
        self._host = host
        self._ports: list[int] = []

    @property
    def host(self) -> str:
        return self._host

    @property
    def ports(self) -> list[int]:
        return list(self._ports)

    @property
    def pid(self) -> int | None:
        """The child's process id (``None`` before :meth:`start`)."""
        return None if self._proc is None else int(self._proc.pid)

    @property
    def alive(self) -> bool:
        return self._proc is not None and bool(self._proc.is_alive())

    def _gone(self) -> EmulatorProcessError:
        code = None if self._proc is None else self._proc.exitcode
        return EmulatorProcessError(f"the emulator's child process (pid {self.pid}) is gone (exit code {code})")

    def start(self) -> list[int]:
        if self._proc is not None:
            return self.ports
        ctx = multiprocessing.get_context("spawn")
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, *self._args), name="dryve-emulator", daemon=True)
        self._proc.start()
        child.close()  # the child's end lives in the child only: its exit is an EOF here
        self._conn = parent
        status, value = self._answer(self._start_timeout_s)
        if status != "ok":
            self.stop()
            raise EmulatorProcessError(f"the emulator's child process did not start: {value}")
        self._host, self._ports = value[0], list(value[1])
        return self.ports

    def _answer(self, timeout_s: float) -> tuple[str, Any]:
        assert self._conn is not None
        try:
            if not self._conn.poll(timeout_s):
                raise EmulatorProcessError(f"the emulator's child process (pid {self.pid}) did not answer "
                                           f"within {timeout_s:g} s")
            status, value = self._conn.recv()
            return str(status), value
        except (EOFError, OSError) as exc:
            if self._proc is not None:
                self._proc.join(1.0)
            raise self._gone() from exc

    def call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        """``EmulatorThread.<name>(*args, **kwargs)`` in the child; its error re-raised here as
        :class:`EmulatorProcessError` (with the child's type and message)."""
        with self._lock:
            if self._conn is None or not self.alive:
                raise self._gone()
            try:
                self._conn.send((name, args, kwargs))
            except (OSError, ValueError) as exc:
                raise self._gone() from exc
            status, value = self._answer(self._call_timeout_s)
        if status != "ok":
            raise EmulatorProcessError(f"emulator {name}: {value}")
        return value

    def stop(self, timeout_s: float = 5.0) -> None:
        """Ask the child to stop (then terminate it if it does not); idempotent."""
        if self._proc is None:
            return
        with self._lock:
            if self._conn is not None:
                with contextlib.suppress(OSError, ValueError):
                    self._conn.send(None)
            self._proc.join(timeout_s)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(timeout_s)
            if self._conn is not None:
                self._conn.close()
            self._conn = None

    def kill(self) -> None:
        """Kill the child at once (SIGKILL): the drives vanish mid-telegram, as a drive losing power would."""
        if self._proc is not None:
            self._proc.kill()
            self._proc.join(5.0)

    def __enter__(self) -> EmulatorProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def drop_connections(self, axis: int, *, refuse_s: float = 0.0, at_next_request: bool = False) -> None:
        self.call("drop_connections", axis, refuse_s=refuse_s, at_next_request=at_next_request)

    def set_delay(self, axis: int, delay_s: float, count: int | None = None) -> None:
        self.call("set_delay", axis, delay_s, count)

    def trigger_fault(self, axis: int, code: int | None = None, *, persistent: bool = False) -> None:
        if code is None:
            self.call("trigger_fault", axis, persistent=persistent)
        else:
            self.call("trigger_fault", axis, code, persistent=persistent)

    def clear_fault(self, axis: int) -> None:
        self.call("clear_fault", axis)

    def inject_following_error(self, axis: int, offset_m: float) -> None:
        self.call("inject_following_error", axis, offset_m)

    def set_remote(self, axis: int, on: bool) -> None:
        self.call("set_remote", axis, on)

    def trace(self, axis: int, since: float | None = None) -> tuple[Any, Any]:
        """Recorded ``(t, p)`` of an axis (``t``: ``time.monotonic()`` s, the same clock in both processes)."""
        return self.call("trace", axis, since)  # type: ignore[no-any-return]

    def position(self, axis: int) -> float:
        return float(self.call("position", axis))

    def stats(self, axis: int) -> dict[str, Any]:
        return dict(self.call("stats", axis))


@contextlib.contextmanager
def run_in_process(axes: int = 4, **kwargs: Any) -> Iterator[EmulatorProcess]:
    """``with run_in_process(axes=4) as emu:`` → an :class:`EmulatorProcess` (``emu.ports``, ``emu.pid``)."""
    emu = EmulatorProcess(axes, **kwargs)
    emu.start()
    try:
        yield emu
    finally:
        emu.stop()
