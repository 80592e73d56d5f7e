"""Valve banks: latency compensation, scheduling, simulated events, the optional GPIO back-end."""

from __future__ import annotations

import sys
import time

import pytest

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.hardware.valves import GpioUnavailableError, GpioValveBank, SimulatedValveBank


class FakeClock:
    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def test_latency_compensation_starts_the_spray_on_time() -> None:
    clock = FakeClock()
    bank = SimulatedValveBank(2, latency_s=0.011, clock=clock, threaded=False)
    bank.schedule(1, 100.5, 100.55)
    assert bank.pending() == [(pytest.approx(100.489), 1, True), (pytest.approx(100.55), 1, False)]
    clock.t = 100.488
    assert bank.run_pending() == 0 and not bank.is_open(1)
    clock.t = 100.489
    assert bank.run_pending() == 1 and bank.is_open(1)
    clock.t = 100.55
    bank.run_pending()
    assert not bank.is_open(1)
    ev_open, ev_close = bank.events
    assert ev_open.action == "open" and ev_open.commanded_t == pytest.approx(100.489)
    assert ev_open.effective_t == pytest.approx(100.5)  # the spray starts exactly when asked
    assert ev_close.effective_t == pytest.approx(100.55)
    assert bank.spray_intervals(1) == [(pytest.approx(100.5), pytest.approx(100.55))]
    assert bank.late_commands == 0


def test_uncompensated_valve_is_late_by_its_latency() -> None:
    clock = FakeClock()
    bank = SimulatedValveBank(1, latency_s=0.0, valve_latency_s=0.012, clock=clock, threaded=False)
    bank.schedule(0, 100.5, 100.6)
    clock.t = 100.5
    bank.run_pending()
    assert bank.events[0].effective_t == pytest.approx(100.512)


def test_schedule_too_late_is_issued_at_once_and_counted() -> None:
    clock = FakeClock()
    bank = SimulatedValveBank(1, latency_s=0.011, clock=clock, threaded=False)
    bank.schedule(0, 100.005, 100.05)  # the open command should have gone out at 99.994
    bank.run_pending()
    assert bank.is_open(0) and bank.late_commands == 1
    assert bank.events[0].commanded_t == 100.0


def test_threaded_scheduler_in_real_time() -> None:
    with SimulatedValveBank(3, latency_s=0.011) as bank:
        t0 = time.monotonic()
        for i in range(3):
            bank.schedule(i, t0 + 0.05 + 0.02 * i, t0 + 0.08 + 0.02 * i)
        deadline = time.monotonic() + 2.0
        while len(bank.events) < 6 and time.monotonic() < deadline:
            time.sleep(0.005)
        assert len(bank.events) == 6
        for i in range(3):
            ((start, end),) = bank.spray_intervals(i)
            assert start == pytest.approx(t0 + 0.05 + 0.02 * i, abs=0.02)  # generous: shared CPU
            assert end == pytest.approx(t0 + 0.08 + 0.02 * i, abs=0.02)
            assert start >= t0 + 0.05 + 0.02 * i - 1e-3  # never early
        assert not any(bank.is_open(i) for i in range(3))


def test_cancel_close_stop() -> None:
    clock = FakeClock()
    bank = SimulatedValveBank(3, clock=clock, threaded=False)
    bank.open(0)
    bank.open(2)
    bank.schedule(1, 101.0, 102.0)
    bank.cancel_all()
    assert bank.pending() == [] and bank.is_open(0)
    bank.close_all()
    assert not bank.is_open(0) and not bank.is_open(2)
    bank.open(1)
    bank.schedule(0, 101.0, 102.0)
    bank.stop()
    assert bank.pending() == [] and not bank.is_open(1)
    assert [e.action for e in bank.events] == ["open", "open", "close", "close", "open", "close"]


def test_a_pulse_can_be_taken_back_until_its_valve_opens() -> None:
    """``cancel(ticket)`` removes both commands while the open is pending (a re-timed spray); once the open went out
    the pulse runs to its close and ``cancel`` says so."""
    clock = FakeClock()
    bank = SimulatedValveBank(2, latency_s=0.011, clock=clock, threaded=False)
    clock.t = 100.4
    a = bank.schedule(0, 100.5, 100.55)
    b = bank.schedule(1, 100.6, 100.65)
    assert a != b
    assert bank.cancel(a) is True and bank.cancel(a) is False  # twice: the second finds nothing
    assert [(i, on) for _, i, on in bank.pending()] == [(1, True), (1, False)]
    c = bank.schedule(0, 100.52, 100.57)  # the same spray, re-timed
    issued = 0
    for k in range(1, 301):  # 1 ms steps to 100.7
        clock.t = round(100.4 + k * 0.001, 9)
        issued += bank.run_pending()
        if clock.t >= 100.6:
            assert bank.cancel(b) is False and bank.cancel(c) is False  # b opened at 100.589, c long ago
    assert issued == 4 and bank.late_commands == 0 and not bank.is_open(1)
    assert bank.spray_intervals(0) == [(pytest.approx(100.52), pytest.approx(100.57))]
    assert bank.spray_intervals(1) == [(pytest.approx(100.6), pytest.approx(100.65))]
    assert bank.cancel(12345) is False


def test_invalid_arguments() -> None:
    bank = SimulatedValveBank(2, threaded=False)
    with pytest.raises(InvalidInputError):
        bank.open(2)
    with pytest.raises(InvalidInputError):
        bank.schedule(0, 1.0, 0.5)
    with pytest.raises(InvalidInputError):
        SimulatedValveBank(0, threaded=False)
    with pytest.raises(InvalidInputError):
        SimulatedValveBank(1, latency_s=-0.01, threaded=False)


def test_gpio_bank_without_gpiozero_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "gpiozero", None)  # as if not installed (it is not, here)
    with pytest.raises(GpioUnavailableError) as info:
        GpioValveBank([17, 27])
    text = str(info.value)
    assert "gpiozero" in text and "\n" not in text and isinstance(info.value, ImportError)


def test_gpio_bank_drives_pins(fake_gpiozero: list[tuple[int, str]]) -> None:
    calls = fake_gpiozero
    clock_bank = GpioValveBank([17, 27], threaded=False)
    clock_bank.open(1)
    clock_bank.close(1)
    clock_bank.shutdown()
    assert calls == [(27, "on"), (27, "off"), (17, "close"), (27, "close")]
