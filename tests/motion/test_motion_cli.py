"""``bonnbot-opt profile`` and ``bonnbot-opt run``."""

from __future__ import annotations

import json

import pytest

import bonnbot_opt
from bonnbot_opt.cli import main
from bonnbot_opt.planning.instances import random_instance


@pytest.fixture
def instance_file(tmp_path):
    inst = random_instance(14, 2, 10.0, "kinematic", 4)
    path = tmp_path / "inst.json"
    path.write_text(inst.to_json())
    return path, inst


def test_profile_table_and_plot(instance_file, tmp_path, capsys):
    path, _ = instance_file
    png = tmp_path / "out" / "profile.png"
    png.parent.mkdir()  # an output file's folder must exist (issue 26: it was created silently)
    assert main(["profile", str(path), "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "check: ok" in out and "bang_int_a2" in out and "qp" in out
    assert png.exists() and png.stat().st_size > 10_000


def test_profile_json_with_a_given_plan(instance_file, tmp_path, capsys):
    path, inst = instance_file
    plan = bonnbot_opt.plan(inst, assign="static")
    plan_path = tmp_path / "plan.json"
    plan_path.write_text(plan.to_json())
    assert main(["profile", str(path), "--plan", str(plan_path), "--format", "json", "--samples",
                 "--backend", "osqp"]) == 0
    data = json.loads(capsys.readouterr().out)  # stdout is clean JSON (no solver banner)
    assert data["check"]["ok"] is True
    prof = data["profiles"]["0"]
    assert prof["method"] in ("qp", "fallback") and len(prof["t"]) == len(prof["p"]) > 10
    assert all(r["int_a2"] <= r["bang_int_a2"] * 1.05 + 1e-9 for r in data["rows"])


def test_profile_analytic_method(instance_file, capsys):
    path, _ = instance_file
    assert main(["profile", str(path), "--method", "analytic"]) == 0
    assert "fallback" in capsys.readouterr().out


def test_profile_bad_input_is_one_line(tmp_path, instance_file, capsys):
    path, inst = instance_file
    assert main(["profile", str(tmp_path / "missing.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not found" in err
    assert main(["profile", str(path), "--tolerance", "-1"]) == 2
    assert "--tolerance" in capsys.readouterr().err
    other = random_instance(5, 1, 10.0, "kinematic", 9)
    bad_plan = tmp_path / "bad.json"
    bad_plan.write_text(bonnbot_opt.plan(other).to_json())
    assert main(["profile", str(path), "--plan", str(bad_plan)]) == 2
    assert "plan" in capsys.readouterr().err


def test_run_in_simulated_time_prints_the_hit_rate(capsys):
    assert main(["run", "--length", "1.0", "--density", "8", "--seed", "1"]) == 0
    out = capsys.readouterr().out
    assert "hit rate:" in out and "kinematic" in out
    assert main(["run", "--length", "1.0", "--density", "8", "--format", "json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["planned_hit"] == data["planned"] and 0 <= data["hit_pct"] <= 100
    assert "hit_rate" not in data  # one key per meaning: hit_pct
    assert main(["run", "--length", "-1"]) == 2


@pytest.mark.parametrize(("args", "field"), [
    (["--emulate", "--soak", "1", "--emulator", "thread"], "--emulator"),
    (["--emulate", "--chaos", "1", "--duration", "20", "--emulator", "process"], "--emulator"),
    (["--emulate", "--soak", "1", "--qp-worker"], "--qp-worker"),
    (["--qp-worker"], "--qp-worker"),  # no real-time controller to take the QP off
    (["--emulate", "--method", "analytic", "--qp-worker"], "--qp-worker"),
])
def test_run_refuses_an_emulator_or_qp_worker_choice_it_cannot_honour_in_one_line(args, field, capsys):
    assert main(["run", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and field in err, err
