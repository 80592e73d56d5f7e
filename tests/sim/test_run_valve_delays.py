"""``run --config`` with a ``[valves]`` table (issue 25, DESIGN §16): the controller's valve bank in ``run``
compensates each valve's calibrated open delay, so a slow valve's open command goes out earlier by its delay and
every spray still starts when the controller asked; a bad value is refused in one line naming the field."""

from __future__ import annotations

import json

import pytest

from bonnbot_opt.cli import main
from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.hardware.valve_service import ValveConfig
from bonnbot_opt.sim.field_run import run_field

SLOW = (0.011, 0.011, 0.019, 0.011)  # valve 2 takes 8 ms longer to open


def _opens(valves_config: ValveConfig | None) -> dict[int, list[tuple[float, float]]]:
    """Per valve, ``(command time, spray start)`` of every scheduled open of a 2 m run (simulated clock)."""
    banks = []

    def grab(ctl, _t, _emu):  # noqa: ANN001 - the run's controller, every cycle
        if not banks:
            banks.append(ctl.valves)

    run_field(length=2.0, valves_config=valves_config, on_cycle=grab)
    out: dict[int, list[tuple[float, float]]] = {i: [] for i in range(4)}
    for e in banks[0].events:
        if e.action == "open" and e.scheduled:
            out[e.valve].append((e.commanded_t, e.effective_t))
    return out


def test_a_slow_valve_fires_earlier_by_its_delay_and_sprays_on_time():
    plain, slow = _opens(None), _opens(ValveConfig(open_delay_s=SLOW))
    assert len(slow[2]) >= 3 and [len(v) for v in plain.values()] == [len(v) for v in slow.values()]
    for i in range(4):
        lead = SLOW[i] - 0.011
        for (c0, s0), (c1, s1) in zip(plain[i], slow[i], strict=True):
            assert c1 == pytest.approx(c0 - lead, abs=1e-6)  # the command earlier by the extra delay (8 ms)
            assert s1 == pytest.approx(s0, abs=1e-6)  # the spray at the same time
            assert s1 - c1 == pytest.approx(SLOW[i], abs=1e-6)


def test_run_config_passes_the_valves_table_and_refuses_a_bad_delay(tmp_path, capsys):
    good = tmp_path / "valves.toml"
    good.write_text("[valves]\nopen_delay_s = [0.011, 0.011, 0.019, 0.011]\nclose_delay_s = [0, 0, 0.004, 0]\n")
    assert main(["run", "--length", "1.0", "--config", str(good), "--format", "json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["open_delay_s"] == list(SLOW) and rep["close_delay_s"] == [0, 0, 0.004, 0] and rep["hit"] > 0
    bad = tmp_path / "bad.toml"
    bad.write_text("[valves]\nopen_delay_s = [0.011, -0.002, 0.011, 0.011]\n")
    assert main(["run", "--length", "1.0", "--config", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "valves.open_delay_s" in err[0], err
    three = tmp_path / "three.toml"
    three.write_text("[valves]\nopen_delay_s = [0.011, 0.011, 0.011]\n")
    with pytest.raises(InvalidInputError, match=r"^valves\.open_delay_s: needs one delay per valve \(4\)"):
        run_field(length=1.0, valves_config=ValveConfig(open_delay_s=(0.011, 0.011, 0.011)))
    assert main(["run", "--length", "1.0", "--config", str(three)]) == 2
    assert "valves.open_delay_s" in capsys.readouterr().err
