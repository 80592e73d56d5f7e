"""Bad input: every validation rule gives one ``InvalidInputError`` (a ``ValueError``) naming the field
and the rule at the API, and one line on stderr with exit code 2 at the CLI (never a traceback)."""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

import bonnbot_opt
from bonnbot_opt.errors import InvalidInputError

GOOD = {
    "schema": "bonnbot-opt/instance/v1",
    "robot_speed": 0.5,
    "axis": {"stroke": [0.0, 1.3], "v_max": 5.0, "a_max": 10.0},
    "spray_time": 0.011,
    "heads": [{"id": 0, "y": 0.3, "offset": 0.0, "t_free": 0.0}, {"id": "b", "y": 1.0, "offset": 0.12, "t_free": 0.1}],
    "weeds": [{"id": 1, "x": 0.5, "y": 0.2}, {"id": "w2", "x": 0.7, "y": 1.5}],
}


def mutate(path: str, value, delete: bool = False) -> dict:
    d = copy.deepcopy(GOOD)
    parts = path.replace("]", "").replace("[", ".").split(".")
    node = d
    for p in parts[:-1]:
        node = node[int(p)] if p.isdigit() else node[p]
    last = parts[-1]
    key = int(last) if last.isdigit() else last
    if delete:
        del node[key]
    else:
        node[key] = value
    return d


CASES = [
    # (mutation, expected field in message, expected words of the rule)
    (("robot_speed", 0), "robot_speed", "> 0"),
    (("robot_speed", -1.0), "robot_speed", "> 0"),
    (("robot_speed", "fast"), "robot_speed", "finite number"),
    (("robot_speed", math.nan), "robot_speed", "finite number"),
    (("robot_speed", math.inf), "robot_speed", "finite number"),
    (("robot_speed", True), "robot_speed", "finite number"),
    (("robot_speed", None, True), "robot_speed", "required"),
    (("spray_time", -0.01), "spray_time", ">= 0"),
    (("schema", "other/v9"), "schema", "bonnbot-opt/instance/v1"),
    (("colour", "red"), "colour", "unknown key"),
    (("axis", [1, 2]), "axis", "must be an object"),
    (("axis.stroke", [0.0]), "axis.stroke", "[lo, hi]"),
    (("axis.stroke", "wide"), "axis.stroke", "list"),
    (("axis.stroke", [1.3, 0.0]), "axis.stroke", "lo < hi"),
    (("axis.stroke", [0.0, math.inf]), "axis.stroke[1]", "finite"),
    (("axis.v_max", 0.0), "axis.v_max", "> 0"),
    (("axis.a_max", 0.0), "axis.a_max", "null or a positive number"),
    (("axis.a_max", -2), "axis.a_max", "null or a positive number"),
    (("axis.a_max", "none"), "axis.a_max", "null or a positive number"),
    (("axis.a_max", math.inf), "axis.a_max", "null or a positive number"),
    (("axis.jerk", 3.0), "axis.jerk", "unknown key"),
    (("axis.a_max", None, True), "axis.a_max", "required"),
    (("heads", []), "heads", "at least one head"),
    (("heads", {"id": 0}), "heads", "must be a list"),
    (("heads[0]", 5), "heads[0]", "must be an object"),
    (("heads[0].id", True), "heads[0].id", "string or an integer"),
    (("heads[0].id", 1.5), "heads[0].id", "string or an integer"),
    (("heads[0].id", ""), "heads[0].id", "empty"),
    (("heads[1].id", 0), "heads[1].id", "unique"),
    (("heads[0].y", 1.4), "heads[0].y", "inside the stroke"),
    (("heads[0].y", -0.1), "heads[0].y", "inside the stroke"),
    (("heads[0].y", math.nan), "heads[0].y", "finite"),
    (("heads[0].offset", -0.1), "heads[0].offset", ">= 0"),
    (("heads[1].t_free", -1), "heads[1].t_free", ">= 0"),
    (("heads[0].speed", 1), "heads[0].speed", "unknown key"),
    (("heads[0].t_free", None, True), "heads[0].t_free", "required"),
    (("weeds", "many"), "weeds", "must be a list"),
    (("weeds[0]", [1, 2]), "weeds[0]", "must be an object"),
    (("weeds[1].id", 1), "weeds[1].id", "unique"),
    (("weeds[0].id", None), "weeds[0].id", "string or an integer"),
    (("weeds[0].x", "near"), "weeds[0].x", "finite number"),
    (("weeds[1].y", -math.inf), "weeds[1].y", "finite number"),
    (("weeds[0].size", 0.02), "weeds[0].size", "unknown key"),
    (("weeds[0].x", None, True), "weeds[0].x", "required"),
]


def test_good_instance_loads_and_weed_outside_the_stroke_is_valid_but_unreachable() -> None:
    inst = bonnbot_opt.load_instance(GOOD)
    plan = bonnbot_opt.plan(inst)
    assert plan.unreachable == ("w2",)


@pytest.mark.parametrize(("mutation", "field", "rule"), CASES, ids=[f"{c[0][0]}={c[0][1]!r}" for c in CASES])
def test_api_rejects_with_field_and_rule(mutation, field, rule) -> None:
    bad = mutate(*mutation)
    with pytest.raises(InvalidInputError) as exc:
        bonnbot_opt.load_instance(bad)
    msg = str(exc.value)
    assert isinstance(exc.value, ValueError)
    assert msg.startswith(f"{field}:"), msg
    assert rule in msg, msg
    assert "\n" not in msg


def test_api_rejects_non_object_instance() -> None:
    with pytest.raises(InvalidInputError, match="must be an object"):
        bonnbot_opt.load_instance([1, 2, 3])  # type: ignore[arg-type]


def test_unknown_solver_and_assignment_and_size_limit() -> None:
    inst = bonnbot_opt.load_instance(GOOD)
    with pytest.raises(InvalidInputError, match="^solver: unknown solver 'gurobi'"):
        bonnbot_opt.plan(inst, solver="gurobi")
    with pytest.raises(InvalidInputError, match="^assign: must be one of"):
        bonnbot_opt.plan(inst, assign="nearest")
    with pytest.raises(InvalidInputError, match="is a route-only solver"):
        bonnbot_opt.plan(inst, assign="joint", solver="dag-dp")
    from bonnbot_opt.planning.instances import random_instance

    big = random_instance(12, 1, 1.0, "paper", 0)
    with pytest.raises(bonnbot_opt.SolverLimitError, match="brute accepts at most 10"):
        bonnbot_opt.plan(big, solver="brute")


# ----------------------------------------------------------------------------- CLI
def run_cli(*args: str, stdin: str | None = None, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bonnbot_opt.cli", *args], capture_output=True, text=True,
                          input=stdin, cwd=cwd, timeout=120)


def assert_one_line_error(proc: subprocess.CompletedProcess, *words: str) -> None:
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    for w in words:
        assert w in lines[0], lines[0]


@pytest.mark.parametrize(("mutation", "field", "rule"), CASES[::4], ids=[f"{c[0][0]}" for c in CASES[::4]])
def test_cli_plan_rejects_bad_instances(tmp_path: Path, mutation, field, rule) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(mutate(*mutation)))  # NaN and Infinity are written as JSON extensions
    assert_one_line_error(run_cli("plan", str(bad)), field, rule)


def test_cli_bad_files(tmp_path: Path) -> None:
    assert_one_line_error(run_cli("plan", str(tmp_path / "missing.json")), "file not found")
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    assert_one_line_error(run_cli("plan", str(broken)), "not valid JSON")
    good = tmp_path / "good.json"
    good.write_text(json.dumps(GOOD))
    assert_one_line_error(run_cli("plan", str(good), "--solver", "gurobi"), "solver", "unknown solver")
    assert_one_line_error(run_cli("plan", str(good), "--assign", "nearest"), "invalid choice")
    assert_one_line_error(run_cli("verify", str(good), str(broken)), "plan", "not valid JSON")
    assert_one_line_error(run_cli("gen-instance", "--heads", "0"), "--heads", ">= 1")
    assert_one_line_error(run_cli("gen-instance", "--density", "-3"), "density", "> 0")
    assert_one_line_error(run_cli("gen-instance", "--weeds", "many"), "invalid int value")


def test_cli_keeps_existing_output_when_input_is_bad(tmp_path: Path) -> None:
    out = tmp_path / "plan.json"
    out.write_text("precious")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(mutate("robot_speed", -1)))
    assert_one_line_error(run_cli("plan", str(bad), "-o", str(out)), "robot_speed")
    assert out.read_text() == "precious"


@pytest.mark.parametrize("solver", ["flow", "milp-highs", "brute"])
def test_values_at_the_stated_bounds_plan_and_verify_without_overflow(solver):
    """The bounds (|x| <= 1e9, positive >= 1e-9; bonnbot_opt.validation) are safe: an instance that sits on them
    plans, verifies and serialises without a numpy warning or a non-finite figure."""
    import warnings

    d = copy.deepcopy(GOOD)
    d["axis"]["stroke"] = [-1e9, 1e9]
    d["robot_speed"] = 1e-9
    d["heads"][1]["offset"] = 1e9
    d["weeds"][0]["x"] = 1e9
    d["weeds"][1]["y"] = -1e9
    inst = bonnbot_opt.load_instance(d)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plan = bonnbot_opt.plan(inst, solver=solver)
        rep = bonnbot_opt.verify(inst, plan)
    assert rep.ok, rep.errors
    assert all(math.isfinite(v) for v in (plan.cost, plan.travel, rep.cost, rep.travel))
    json.loads(plan.to_json())
    for bad, field in [(1e9 * (1 + 1e-15), "robot_speed"), (1e-9 * (1 - 1e-12), "robot_speed")]:
        with pytest.raises(InvalidInputError, match=f"^{field}: "):
            bonnbot_opt.load_instance({**d, "robot_speed": bad})


@pytest.mark.parametrize(("weed", "crop", "field"), [
    ((1, math.nan, 0.2), None, "weeds[1].x"),
    ((1, 0.5, math.inf), None, "weeds[1].y"),
    ((1, 2e9, 0.2), None, "weeds[1].x"),
    ((True, 0.5, 0.2), None, "weeds[1].id"),
    (("", 0.5, 0.2), None, "weeds[1].id"),
    ((0, 0.5, 0.2), None, "weeds[1].id"),
    (None, ("d", -math.inf, 0.2), "crops[1].x"),
    (None, ("c", 0.5, 0.2), "crops[1].id"),
])
def test_points_built_in_python_are_checked_like_parsed_ones(weed, crop, field) -> None:
    """An instance built in Python (the simulator's way) runs the point rules too, whether its fields are plain
    floats (the fast check) or not: a bad second weed or crop is one line naming it; numpy floats and integer
    positions are accepted."""
    from bonnbot_opt.model import Crop, Instance, Weed

    base = Instance.from_dict({**GOOD, "weeds": [{"id": 0, "x": 0.5, "y": 0.2}]})
    weeds = (Weed(0, 0.5, 0.2),) + ((Weed(*weed),) if weed else (Weed(1, 0.6, 0.3),))
    crops = (Crop("c", 0.4, 0.9),) + ((Crop(*crop),) if crop else ())
    with pytest.raises(InvalidInputError) as e:
        base.with_weeds(weeds).with_crops(crops)
    assert e.value.field == field
    import numpy as np

    ok = base.with_weeds((Weed(0, np.float64(0.5), 0.2), Weed(1, 1, 0))).with_crops((Crop("c", 0.4, 0.9),))
    assert len(ok.weeds) == 2
