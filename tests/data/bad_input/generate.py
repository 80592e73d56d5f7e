"""Generate the bad-input corpus: ``python tests/data/bad_input/generate.py`` (rewrites this folder).

Every case is a command line (``argv``, with ``{data}`` for this folder and ``{out}`` for an output file the
test creates beforehand and checks untouched) and the field its error line must name (``field``). Every case
must exit 2 with exactly one stderr line ``bonnbot-opt: error: <field>: <rule>`` and no traceback
(``tests/test_bad_input.py``). ``cases.json`` lists them; the other files are the inputs. The test checks
that the committed corpus is what this script writes, so edit the script, not the files.
"""

from __future__ import annotations

import copy
import json
import sys
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent

INSTANCE: dict[str, Any] = {
    "schema": "bonnbot-opt/instance/v1", "robot_speed": 0.5,
    "axis": {"stroke": [0.0, 1.3], "v_max": 5.0, "a_max": 10.0}, "spray_time": 0.011,
    "heads": [{"id": 0, "y": 0.325, "offset": 0.0, "t_free": 0.0},
              {"id": 1, "y": 0.975, "offset": 0.36, "t_free": 0.0}],
    "weeds": [{"id": "w0", "x": 0.42, "y": 0.31}, {"id": "w1", "x": 0.8, "y": 1.0}, {"id": "w2", "x": 1.1, "y": 0.2}],
}
PLAN: dict[str, Any] = {
    "schema": "bonnbot-opt/plan/v1",
    "routes": [{"head": 0, "weeds": ["w0"], "times": [0.84], "cost": 0.0002, "travel": 0.015},
               {"head": 1, "weeds": [], "times": [], "cost": 0.0, "travel": 0.0}],
    "sprayed": 1, "cost": 0.0002, "travel": 0.015, "assign": "joint", "solver": "flow", "solve_time_s": 0.001,
    "unreachable": [],
}
BIG = "1" * 400  # an integer literal that does not convert to a float
HUGE = "1" * 5000  # over Python's 4300-digit str → int limit


def _instance(edit: Any) -> dict[str, Any]:
    d = copy.deepcopy(INSTANCE)
    edit(d)
    return d


def files() -> dict[str, bytes]:
    """File name → bytes of every input of the corpus."""
    ok = json.dumps(INSTANCE, indent=1)
    out: dict[str, bytes] = {"instance_ok.json": ok.encode(), "plan_ok.json": json.dumps(PLAN, indent=1).encode()}

    def inst(name: str, edit: Any) -> None:
        out[name] = json.dumps(_instance(edit), indent=1).encode()

    def text(name: str, s: str) -> None:
        out[name] = s.encode()

    inst("stroke_1e308.json", lambda d: d["axis"].__setitem__("stroke", [0.0, 1e308]))
    inst("robot_speed_1e-320.json", lambda d: d.__setitem__("robot_speed", 1e-320))
    inst("robot_speed_zero.json", lambda d: d.__setitem__("robot_speed", 0))
    inst("offset_1e308.json", lambda d: d["heads"][1].__setitem__("offset", 1e308))
    inst("weed_x_1e308.json", lambda d: d["weeds"][2].__setitem__("x", 1e308))
    inst("v_max_subnormal.json", lambda d: d["axis"].__setitem__("v_max", 5e-324))
    inst("a_max_1e300.json", lambda d: d["axis"].__setitem__("a_max", 1e300))
    inst("head_outside_stroke.json", lambda d: d["heads"][0].__setitem__("y", 1.4))
    inst("duplicate_weed.json", lambda d: d["weeds"][1].__setitem__("id", "w0"))
    inst("unknown_key.json", lambda d: d.__setitem__("colour", "green"))
    inst("no_heads.json", lambda d: d.__setitem__("heads", []))
    inst("speed_string.json", lambda d: d.__setitem__("robot_speed", "fast"))
    inst("pass_speed_negative.json", lambda d: d.__setitem__("pass_speed", -0.5))  # fly-through (DESIGN §15)
    inst("pass_levels_zero.json", lambda d: d.update(pass_speed=1.0, pass_levels=0))
    inst("pass_speed_smears.json", lambda d: d.update(pass_speed=10.0, footprint=0.05))
    text("weed_x_bigint.json", ok.replace('"x": 0.42', f'"x": {BIG}'))
    text("weed_y_hugeint.json", ok.replace('"y": 0.31', f'"y": {HUGE}'))
    text("head_id_bigint.json", ok.replace('"id": 0,', f'"id": {BIG},'))
    text("weed_x_nan.json", ok.replace('"x": 0.42', '"x": NaN'))
    text("spray_time_infinity.json", ok.replace('"spray_time": 0.011', '"spray_time": Infinity'))
    text("x_1e400.json", ok.replace('"x": 0.8', '"x": 1e400'))
    text("nested_3000.json", "[" * 3000 + "]" * 3000)
    text("nested_100.json", '{"robot_speed": ' + "[" * 100 + "]" * 100 + "}")
    text("truncated.json", ok[: len(ok) // 2])
    out["latin1.json"] = ok.replace('"w0"', '"w\u00e9"').encode("latin-1")
    out["plan_cost_1e400.json"] = json.dumps(PLAN).replace('"cost": 0.0002, "travel"', '"cost": 1e400, "travel"',
                                                           1).encode()
    text("plan_nested.json", '{"routes": ' + "[" * 4000 + "]" * 4000 + "}")

    cfg = "[platform]\nheads = 2\n"
    text("config_nested_5000.toml", "[platform]\nstroke = " + "[" * 5000 + "]" * 5000 + "\n")
    text("config_nested_100.toml", "[platform]\nstroke = " + "[" * 100 + "]" * 100 + "\n")
    text("config_bigint.toml", f"[platform]\nrobot_speed = {BIG}\n")
    text("config_hugeint.toml", f"[field]\nrows = {HUGE}\n")
    text("config_seed_bigint.toml", f"[run]\nseed = {BIG}\n")
    text("config_bad_toml.toml", cfg + "heads = = 3\n")
    text("config_unknown_section.toml", cfg + "[engine]\npower = 3\n")
    out["config_latin1.toml"] = '[run]\nassign = "jo\u00efnt"\n'.encode("latin-1")
    text("config_frame_rate_1e300.toml", "[camera]\nframe_rate = 1e300\n")
    text("config_robot_speed_1e-300.toml", "[platform]\nrobot_speed = 1e-300\n")
    text("config_rows_1e9.toml", "[field]\nrows = 1000000000\n")
    text("config_nan.toml", "[platform]\nv_max = nan\n")
    out["map_latin1.csv"] = "x,y,kind\n1.0,0.5,weed\n2.0,0.6,mauvaise herbe \u00e9\n".encode("latin-1")
    text("map_inf.csv", "x,y,kind\n1.0,0.5,weed\ninf,0.6,weed\n")

    text("sweep_seeds_1e8.toml", "[sweep]\nseeds = 100000000\n")
    text("sweep_seeds_bigint.toml", f"[sweep]\nseeds = {BIG}\n")
    text("sweep_runs.toml", "[sweep]\nseeds = 1000\n[sweep.grid]\nfield.length = [" + ", ".join(
        str(5 + k) for k in range(2000)) + "]\n")
    text("sweep_scheduler_port.toml", '[sweep]\nscheduler = "tcp://127.0.0.1:99999"\n')
    text("sweep_workers_bigint.toml", f"[sweep]\nworkers = {BIG}\n")
    text("sweep_grid_speed.toml", "[sweep]\n[sweep.grid]\nplatform.robot_speed = [0.5, 1e-300]\n")
    text("sweep_ok.toml", "[sweep]\nseeds = 1\n")
    return out


def cases() -> list[dict[str, Any]]:
    """The command lines of the corpus and the field each error must name."""
    c: list[dict[str, Any]] = []

    def case(name: str, field: str, *argv: str) -> None:
        c.append({"name": name, "field": field, "argv": list(argv)})

    plan = ("plan",)
    for f, field in [("stroke_1e308", "axis.stroke[1]"), ("robot_speed_1e-320", "robot_speed"),
                     ("robot_speed_zero", "robot_speed"), ("offset_1e308", "heads[1].offset"),
                     ("weed_x_1e308", "weeds[2].x"), ("v_max_subnormal", "axis.v_max"), ("a_max_1e300", "axis.a_max"),
                     ("head_outside_stroke", "heads[0].y"), ("duplicate_weed", "weeds[1].id"),
                     ("unknown_key", "colour"), ("no_heads", "heads"), ("speed_string", "robot_speed"),
                     ("weed_x_bigint", "weeds[0].x"), ("weed_y_hugeint", "weeds[0].y"),
                     ("head_id_bigint", "heads[0].id"),
                     ("weed_x_nan", "weeds[0].x"), ("spray_time_infinity", "spray_time"), ("x_1e400", "weeds[1].x"),
                     ("nested_3000", "instance"), ("nested_100", "instance"), ("truncated", "instance"),
                     ("latin1", "instance"), ("pass_speed_negative", "pass_speed"),
                     ("pass_levels_zero", "pass_levels"), ("pass_speed_smears", "pass_speed")]:
        case(f"plan {f}", field, *plan, f"{{data}}/{f}.json", "-o", "{out}")
    case("plan missing file", "instance", "plan", "{data}/no_such_file.json", "-o", "{out}")
    case("verify plan cost 1e400", "cost", "verify", "{data}/instance_ok.json", "{data}/plan_cost_1e400.json")
    case("verify plan nested", "plan", "verify", "{data}/instance_ok.json", "{data}/plan_nested.json")
    case("profile stroke 1e308", "axis.stroke[1]", "profile", "{data}/stroke_1e308.json", "--plot", "{out}")
    case("profile dt inf", "--dt", "profile", "{data}/instance_ok.json", "--dt", "inf", "--plot", "{out}")
    for f, field in [("config_nested_5000", "config"), ("config_nested_100", "config"),
                     ("config_bigint", "platform.robot_speed"), ("config_hugeint", "config"),
                     ("config_seed_bigint", "run.seed"), ("config_bad_toml", "config"),
                     ("config_unknown_section", "engine"), ("config_latin1", "config"),
                     ("config_frame_rate_1e300", "camera.frame_rate"),
                     ("config_robot_speed_1e-300", "platform.robot_speed"), ("config_rows_1e9", "field.rows"),
                     ("config_nan", "platform.v_max")]:
        case(f"simulate {f}", field, "simulate", "--config", f"{{data}}/{f}.toml", "--plot", "{out}")
    for setting, field in [("platform.robot_speed=1e-300", "platform.robot_speed"),
                           ("camera.frame_rate=1e300", "camera.frame_rate"), ("field.rows=1000000000", "field.rows"),
                           ("camera.frame_rate=1e8", "camera.frame_rate"), ("platform.robot_speed=1e-6",
                                                                             "platform.robot_speed"),
                           ("field.density=1e7", "field.density"), ("platform.heads=5000", "platform.heads"),
                           (f"field.length={BIG}", "field.length"), (f"run.seed={HUGE}", "run.seed"),
                           ("platform.stroke=[0, 1e308]", "platform.stroke[1]"),
                           ("platform.stroke=" + "[" * 5000 + "]" * 5000, "--set")]:
        case(f"simulate --set {setting[:40]}", field, "simulate", "--set", setting, "--plot", "{out}")
    case("simulate map latin1", "field.map", "simulate", "--field", "{data}/map_latin1.csv", "--plot", "{out}")
    case("simulate map inf", "field.map line 3 x", "simulate", "--field", "{data}/map_inf.csv", "--plot", "{out}")
    for f, field in [("sweep_seeds_1e8", "sweep.seeds"), ("sweep_seeds_bigint", "sweep.seeds"),
                     ("sweep_runs", "sweep.seeds × sweep.grid"), ("sweep_scheduler_port", "sweep.scheduler"),
                     ("sweep_workers_bigint", "sweep.workers"), ("sweep_grid_speed", "platform.robot_speed")]:
        case(f"sweep {f}", field, "sweep", f"{{data}}/{f}.toml", "--output", "{out}.csv", "--no-progress")
    for sched in ("tcp://h:notaport", "tcp://h:0", "tcp://:8786", "http://h:8786"):
        case(f"sweep --scheduler {sched}", "--scheduler", "sweep", "{data}/sweep_ok.toml", "--scheduler", sched,
             "--output", "{out}.csv", "--no-progress")
    case("profile --dt subnormal", "--dt", "profile", "{data}/instance_ok.json", "--dt", "1e-320", "--plot", "{out}")
    case("run --period subnormal", "--period", "run", "--period", "1e-320")
    case("emulator --max-connections 0", "--max-connections", "emulator", "--port", "0", "--max-connections", "0")
    case("gen-instance --weeds bigint", "--weeds", "gen-instance", "--weeds", BIG, "-o", "{out}")
    case("gen-instance --heads 1e6", "--heads", "gen-instance", "--heads", "1000000", "-o", "{out}")
    case("gen-instance --density inf", "--density", "gen-instance", "--density", "1e400", "-o", "{out}")
    case("gen-instance --speed subnormal", "--speed", "gen-instance", "--speed", "1e-320", "-o", "{out}")
    case("gen-instance --pass-levels 0", "--pass-levels", "gen-instance", "--pass-speed", "1", "--pass-levels", "0",
         "-o", "{out}")
    case("ros play-sim --lossy dup=2", "--lossy dup", "ros", "play-sim", "--lossy", "loss=0.1,dup=2")
    case("ros bringup --lossy jitter", "--lossy", "ros", "bringup", "--player", "--lossy", "jitter=0.1")
    case("ros bringup --compare-clean --as-applied", "--compare-clean", "ros", "bringup", "--player", "--lossy",
         "loss=0.1", "--compare-clean", "--as-applied", "{out}.geojson")
    return c


def write(folder: Path = HERE) -> None:
    for p in folder.iterdir():
        if p.name not in ("generate.py", "__pycache__") and p.is_file():
            p.unlink()
    for name, data in files().items():
        (folder / name).write_bytes(data)
    (folder / "cases.json").write_text(json.dumps(cases(), indent=1, ensure_ascii=False) + "\n", encoding="utf-8")


if __name__ == "__main__":
    write(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE)
