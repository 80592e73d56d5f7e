"""The dryve emulator in a child process (:mod:`bonnbot_opt.hardware.dryve.emulator_process`): a drive served by
another interpreter, its faults and trace forwarded over a pipe, and a dead child refused, never read."""

from __future__ import annotations

import os
import time

import pytest
from dryve_helpers import FAST_HOME

from bonnbot_opt.hardware.dryve import Axis, DryveError
from bonnbot_opt.hardware.dryve.emulator_process import EmulatorProcess, EmulatorProcessError, run_in_process


def test_the_drives_are_served_by_another_process_and_its_faults_and_trace_come_over_the_pipe():
    with run_in_process(axes=2) as emu:
        assert emu.alive and emu.pid is not None and emu.pid != os.getpid()
        assert len(emu.ports) == 2
        with Axis(emu.host, emu.ports[1], timeout_s=1.0) as axis:
            axis.enable()
            axis.home(**FAST_HOME)
            since = time.monotonic()
            axis.move_to(0.3, 2.0, 10.0)
            axis.wait_target_reached(5.0)
            assert abs(axis.position() - 0.3) < 1e-3
            assert abs(emu.position(1) - 0.3) < 1e-3
            t, p = emu.trace(1, since=since)  # the child's time.monotonic() is this process's
            assert len(t) > 5 and since <= t[0] <= time.monotonic() and abs(p[-1] - 0.3) < 1e-3
            emu.trigger_fault(1)
            assert axis.fault() is not None
        assert emu.stats(1)["requests"] > 0
        with pytest.raises(EmulatorProcessError, match="not forwarded"):
            emu.call("models")


def test_a_killed_emulator_child_fails_every_telegram_and_every_call_after_it():
    emu = EmulatorProcess(axes=1)
    emu.start()
    try:
        axis = Axis(emu.host, emu.ports[0], timeout_s=0.25, connect_timeout_s=0.25)
        axis.enable()
        emu.kill()
        assert not emu.alive
        with pytest.raises(DryveError):
            for _ in range(3):  # the first telegram may meet the closed socket, a reconnect then fails
                axis.position()
        with pytest.raises(EmulatorProcessError, match=rf"pid {emu.pid}\) is gone \(exit code -9\)"):
            emu.trace(0)
        axis.close()
    finally:
        emu.stop()
