"""Platform config: the paper's defaults, TOML files, CLI overrides, and one clear line for every bad config."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.sim.platform import SimConfig, load_config


def test_defaults_are_the_papers_values():
    c = load_config()
    p, cam, f = c.platform, c.camera, c.field
    assert (p.robot_speed, p.v_max, p.heads, p.workspace_depth, p.footprint, tuple(p.stroke)) == \
        (0.5, 5.0, 4, 0.36, 0.05, (0.0, 1.3))
    assert (cam.length, cam.width, cam.frame_rate) == (0.78, 1.4, 15.0)
    assert (f.rows, f.length, f.kind) == (3, 20.0, "uniform")
    axis, spray = p.axis()
    assert axis.a_max is None and spray == 0.0  # the paper's model
    axis, spray = c.replace(platform={"model": "kinematic"}).platform.axis()
    assert axis.a_max == 10.0 and spray == 0.011
    assert np.allclose(p.offsets(), [0.0, 0.12, 0.24, 0.36])
    assert [h.y for h in p.initial_heads()] == pytest.approx([0.1625, 0.4875, 0.8125, 1.1375])


def test_toml_then_overrides(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text('[platform]\nheads = 2\nmodel = "kinematic"\nhead_offsets = [0.0, 0.3]\n'
                    '[camera]\nlatency = 0.2\n[field]\ndensity = 30\n')
    c = load_config(path)
    assert (c.platform.heads, c.platform.model, c.camera.latency, c.field.density) == (2, "kinematic", 0.2, 30.0)
    assert np.allclose(c.platform.offsets(), [0.0, 0.3])
    c = load_config(path, {"heads": "1", "head_offsets": "[0.1]", "field.length": "5", "run.assign": "static"})
    assert (c.platform.heads, c.field.length, c.run.assign) == (1, 5.0, "static")
    assert isinstance(SimConfig().to_dict()["platform"]["stroke"], list)


@pytest.mark.parametrize("over,field", [
    ({"robot_speed": "-1"}, "platform.robot_speed"),
    ({"platform.colour": "red"}, "platform.colour"),
    ({"colour": "red"}, "colour"),
    ({"heads": "0"}, "platform.heads"),
    ({"heads": "2.5"}, "platform.heads"),
    ({"heads": "12"}, "platform.heads"),  # 12 axes over 0.36 m are closer than 0.04 m
    ({"heads": "2", "head_offsets": "[0.0, 0.5]"}, "platform.head_offsets[1]"),  # outside the work-space
    ({"heads": "2", "head_offsets": "[0.0]"}, "platform.head_offsets"),
    ({"heads": "2", "head_offsets": "[0.1, 0.12]"}, "platform.heads"),
    ({"model": "magic"}, "platform.model"),
    ({"stroke": "[1.0, 0.0]"}, "platform.stroke"),
    ({"frame_rate": "0"}, "camera.frame_rate"),
    ({"detect_prob": "1.5"}, "camera.detect_prob"),
    ({"length": "3"}, "length"),  # ambiguous: camera.length or field.length
    ({"assign": "nearest"}, "run.assign"),
    ({"reuse_plans": "1"}, "run.reuse_plans"),
])
def test_bad_overrides_name_the_field(over, field):
    with pytest.raises(InvalidInputError) as e:
        load_config(None, over)
    assert e.value.field == field
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("text,field", [
    ("[platform]\nrobot_speed = -0.5\n", "platform.robot_speed"),
    ("[platform]\nspeed = 0.5\n", "platform.speed"),
    ("[robot]\nspeed = 0.5\n", "robot"),
    ("heads = 4\n", "heads"),
    ("[platform\n", "config"),
])
def test_bad_files_name_the_field(tmp_path, text, field):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(InvalidInputError) as e:
        load_config(path)
    assert e.value.field == field


@pytest.mark.parametrize("args,needle", [
    (["--set", "robot_speed=-1"], "platform.robot_speed: must be > 0"),
    (["--set", "platform.colour=red"], "platform.colour: unknown key"),
    (["--heads", "0"], "--heads: must be >= 1"),
    (["--heads", "12"], "platform.heads: 12 heads do not fit the 0.36 m work-space"),
    (["--config", "BAD"], "platform.speed: unknown key"),
    (["--config", "missing.toml"], "config: file not found"),
])
def test_cli_bad_configs_print_one_line_and_exit_2(tmp_path, args, needle):
    (tmp_path / "BAD").write_text("[platform]\nspeed = 1\n")
    args = [str(tmp_path / a) if a in ("BAD", "missing.toml") else a for a in args]
    r = subprocess.run([sys.executable, "-m", "bonnbot_opt.cli", "simulate", "--length", "1", *args],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in r.stderr
