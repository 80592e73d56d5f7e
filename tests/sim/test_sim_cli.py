"""The `simulate`, `experiment figure|table` and `demo` commands end to end (in this process, via cli.main)."""

from __future__ import annotations

import csv
import json

import pytest

from bonnbot_opt.cli import main

REQUIRED = ("weeds", "loss_pct", "bound_loss_pct", "travel_mean_m", "travel_std_m", "sprays", "crop_hits",
            "plan_time_p50_s", "plan_time_p95_s")


def test_simulate_json_has_the_documented_keys_and_a_plot(tmp_path, capsys):
    png = tmp_path / "run.png"
    rc = main(["simulate", "--density", "20", "--heads", "4", "--assign", "joint", "--model", "kinematic",
               "--rows", "3", "--length", "3", "--seed", "2", "--plot", str(png), "--format", "json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    for k in REQUIRED:
        assert k in out, k
    assert out["model"] == "kinematic" and out["heads"] == 4 and out["seed"] == 2
    assert 0 <= out["bound_loss_pct"] <= 100 and 0 <= out["loss_pct"] <= 100
    # the bound is a theorem for targets (the hit-based losses can differ either way by collateral hits)
    assert out["bound_target_loss_pct"] <= out["target_loss_pct"]
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_simulate_table_and_config_file_with_overrides(tmp_path, capsys):
    cfg = tmp_path / "p.toml"
    cfg.write_text("[platform]\nheads = 8\n[field]\nlength = 2.0\ndensity = 5\n")
    assert main(["simulate", "--config", str(cfg), "--set", "run.assign=static", "--heads", "2"]) == 0
    text = capsys.readouterr().out
    assert "loss_pct" in text and "static" in text
    assert " 2\n" in text.split("heads", 1)[1][:40]  # the flag wins over the file


def test_simulate_reads_a_map(tmp_path, capsys):
    m = tmp_path / "m.csv"
    m.write_text("x,y,kind\n1.0,0.2,weed\n1.5,1.1,weed\n1.2,0.65,crop\n")
    assert main(["simulate", "--field", str(m), "--format", "json", "--no-bound"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["weeds"] == 2 and out["loss_pct"] == 0.0 and out["bound_loss_pct"] is None


def test_bad_map_exits_2(tmp_path, capsys):
    assert main(["simulate", "--field", str(tmp_path / "none.csv")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "field.map: file not found" in err[0]


@pytest.mark.parametrize("name", ["figure", "table"])
def test_quick_experiments_write_csv_png_and_print_a_table(tmp_path, capsys, name):
    rc = main(["experiment", name, "--quick", "--out", str(tmp_path), "--no-progress", "--set", "length=2",
               "--set", "workers=1"])
    text = capsys.readouterr().out
    assert rc == 0
    assert (tmp_path / f"{name}.csv").exists() and (tmp_path / f"{name}.png").exists()
    assert (tmp_path / f"{name}_hits.png").exists()
    with (tmp_path / f"{name}.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert {r["assign"] for r in rows} == {"distance", "static", "dynamic", "joint", "bound", "reference"}
    # the offline plan is a bound only where it is proven (targets); under hits (cover-lanes) a reference
    assert {r["objective"] for r in rows if r["assign"] == "bound"} == {"targets"}
    assert {r["objective"] for r in rows if r["assign"] == "reference"} == {"hits"}
    assert {r["model"] for r in rows} == {"paper", "kinematic"}
    assert {r["objective"] for r in rows} == {"targets", "hits"}
    assert "joint" in text and "bound" in text
    # provenance beside every CSV and inside the figures; the figure also as PDF and SVG
    side = json.loads((tmp_path / f"{name}.csv.provenance.json").read_text())
    assert side["experiment"] == name and side["length_m"] == 2.0 and "platform" in side["config"]
    assert "git_revision" in side
    from PIL import Image

    png = json.loads(Image.open(tmp_path / f"{name}.png").text["bonnbot-opt"])
    assert png["experiment"] == name and png["version"] == side["version"]
    if name == "figure":
        assert (tmp_path / "figure.pdf").stat().st_size > 0 and b"<svg" in (tmp_path / "figure.svg").read_bytes()
        # the pass-speed axis (DESIGN §15; --quick: 1 m/s against rest to rest), offline bound at 0, reference at 1
        with (tmp_path / "figure_fly_summary.csv").open() as fh:
            fly = list(csv.DictReader(fh))
        assert {(float(r["pass_speed"]), r["offline"]) for r in fly} == {(0.0, "bound"), (1.0, "reference")}
        assert {float(r["density"]) for r in fly} == {3.0, 40.0} and (tmp_path / "figure_fly.png").exists()
        with (tmp_path / "figure_fly.csv").open() as fh:
            assert len(list(csv.DictReader(fh))) == 4  # one per run: 2 pass speeds × 2 densities × 1 seed
        with (tmp_path / "figure_fly_hits_summary.csv").open() as fh:  # the same axis under hits (issue 22 item 7)
            fly_hits = list(csv.DictReader(fh))
        assert {(float(r["pass_speed"]), r["offline"]) for r in fly_hits} == {(0.0, "reference"), (1.0, "reference")}
        assert (tmp_path / "figure_fly_hits.png").exists()
    else:  # the note says what the χ² test showed on these lanes (issue 26: it claimed non-uniform stand-ins)
        note = next(ln for ln in text.splitlines() if ln.startswith("note: "))
        for r in rows:
            if r["assign"] == "joint" and float(r["chi2_p"]) >= 0.05:
                assert "not on every lane of " in note and f"{r['field']} (" in note.split("not on every lane of ")[1]


def test_figure_json_rows_cover_the_grid(tmp_path, capsys):
    rc = main(["experiment", "figure", "--quick", "--out", str(tmp_path), "--set", "length=2", "--set", "workers=2",
               "--format", "json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    rows = out["results"]
    assert len(rows) == 2 * 2 * 2 * 5  # objectives × models × H ∈ {1, 4} (quick) × (4 strategies + bound)
    assert all(set(r) >= {"objective", "model", "H", "strategy", "λ=3", "λ=40", "sprays/hit λ=40"} for r in rows)
    # with one head all strategies are equal (same planner over the same weeds), under either objective
    for objective in ("targets", "hits"):
        for model in ("paper", "kinematic"):
            h1 = [r for r in rows if (r["objective"], r["model"], r["H"]) == (objective, model, 1)
                  and r["strategy"] not in ("bound", "reference")]
            assert len({(r["λ=3"], r["λ=40"]) for r in h1}) == 1, (objective, model, h1)


def test_experiment_bad_option_exits_2(tmp_path, capsys):
    assert main(["experiment", "figure", "--quick", "--out", str(tmp_path), "--set", "seeds=0"]) == 2
    assert "seeds" in capsys.readouterr().err
    assert main(["experiment", "figure", "--quick", "--out", str(tmp_path), "--set", "pass_speeds=[1, -2]"]) == 2
    assert "--set pass_speeds: must be a list of values > 0" in capsys.readouterr().err


def test_demo_runs_every_strategy_and_the_bound(capsys):
    assert main(["demo", "--length", "3", "--format", "json"]) == 0
    out = json.loads(capsys.readouterr().out)
    names = [r["strategy"] for r in out["results"]]
    assert names == ["distance (D)", "static (SD)", "dynamic (DD)", "joint", "offline bound"]
    assert all(r["verified"] for r in out["results"])
    bound = out["results"][-1]["loss_pct"]  # simulate's key names (issue 26: loss_% / gap_pp were demo's own)
    assert all(r["loss_pct"] >= bound - 1e-9 for r in out["results"][:-1])


def test_demo_solvers_keeps_the_solver_comparison(capsys):
    assert main(["demo", "--solvers", "--weeds", "6", "--heads", "2", "--format", "json"]) == 0
    rows = json.loads(capsys.readouterr().out)["results"]
    assert {r["solver"] for r in rows} >= {"flow", "dag-dp"}
