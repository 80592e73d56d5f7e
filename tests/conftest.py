"""Fixtures shared by every test folder."""

from __future__ import annotations

import sys
import types

import pytest


@pytest.fixture
def fake_gpiozero(monkeypatch: pytest.MonkeyPatch) -> list[tuple[int, str]]:
    """A stand-in ``gpiozero`` module (``DigitalOutputDevice`` only) in ``sys.modules``; returns the list of
    ``(pin, "on" | "off" | "close")`` calls its devices receive, in order."""
    calls: list[tuple[int, str]] = []

    class Device:
        def __init__(self, pin: int, active_high: bool = True, initial_value: bool = False) -> None:
            self.pin, self.active_high = pin, active_high

        def on(self) -> None:
            calls.append((self.pin, "on"))

        def off(self) -> None:
            calls.append((self.pin, "off"))

        def close(self) -> None:
            calls.append((self.pin, "close"))

    monkeypatch.setitem(sys.modules, "gpiozero", types.SimpleNamespace(DigitalOutputDevice=Device))
    return calls
