"""Field generators: seeded and reproducible, the right density, crop rows, χ² uniformity, maps in and out."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.sim.fields import FieldSpec, load_map, make_field, save_map


@pytest.mark.parametrize("kind", ["uniform", "clustered", "rows"])
def test_a_seed_fixes_the_field(kind):
    spec = FieldSpec(kind=kind, density=10.0, length=5.0)
    a, b, c = make_field(spec, seed=3), make_field(spec, seed=3), make_field(spec, seed=4)
    assert np.array_equal(a.weeds, b.weeds) and np.array_equal(a.crops, b.crops)
    assert not np.array_equal(a.weeds, c.weeds)


@pytest.mark.parametrize("kind,extra", [("uniform", {}), ("clustered", {"cluster_mean": 6.0}), ("rows", {})])
def test_mean_density_is_lambda_and_weeds_stay_in_the_lane(kind, extra):
    """Over 60 lanes of 5 m × 1.3 m the mean density is λ within 4 standard errors."""
    spec = FieldSpec(kind=kind, density=8.0, length=5.0, **extra)
    dens = []
    for s in range(60):
        f = make_field(spec, seed=s)
        assert (f.weeds[:, 0] >= 0).all() and (f.weeds[:, 0] <= 5.0).all()
        assert (f.weeds[:, 1] >= 0).all() and (f.weeds[:, 1] <= 1.3).all()
        assert np.all(np.diff(f.weeds[:, 0]) >= 0)  # sorted along the lane
        dens.append(f.observed_density)
    se = np.std(dens) / np.sqrt(len(dens))
    assert abs(np.mean(dens) - 8.0) < 4 * se + 1e-9


def test_crop_rows_are_evenly_spaced_with_the_intra_row_spacing():
    f = make_field(FieldSpec(rows=3, length=2.0, crop_spacing=0.2, crop_jitter=0.0), seed=0)
    assert np.allclose(f.rows, [1.3 / 6, 0.65, 1.3 * 5 / 6])
    assert len(f.crops) == 3 * 10
    assert np.allclose(np.unique(np.round(f.crops[:, 0], 9)), np.arange(0.1, 2.0, 0.2))


def test_chi2_accepts_uniform_and_rejects_clustered_and_row_fields():
    """The paper uses the χ² test to show real rows are not uniform: our non-uniform processes are rejected,
    a uniform field mostly is not (about 5 % false rejections expected)."""
    uni = [make_field(FieldSpec(kind="uniform", density=10.0), seed=s).chi2_uniformity() for s in range(20)]
    assert sum(r.uniform is False for r in uni) <= 4
    for kind in ("clustered", "rows"):
        r = make_field(FieldSpec(kind=kind, density=10.0), seed=0).chi2_uniformity()
        assert r.uniform is False and r.p_value < 1e-3 and r.dof == r.nx * r.ny - 1
    few = make_field(FieldSpec(kind="uniform", density=0.1, length=1.0), seed=0).chi2_uniformity()
    assert np.isnan(few.p_value) and few.uniform is None


def test_map_round_trip_csv_and_json(tmp_path):
    f = make_field(FieldSpec(kind="clustered", density=10.0, length=3.0), seed=1)
    save_map(f, tmp_path / "m.csv")
    g = load_map(tmp_path / "m.csv")
    assert np.array_equal(f.weeds, g.weeds) and np.array_equal(np.sort(f.crops, 0), np.sort(g.crops, 0))
    (tmp_path / "m.json").write_text(json.dumps({"length": 3.0, "weeds": f.weeds.tolist(),
                                                 "crops": [{"x": x, "y": y} for x, y in f.crops.tolist()]}))
    h = make_field(FieldSpec(kind="map", map=str(tmp_path / "m.json")))
    assert h.length == 3.0 and np.array_equal(h.weeds, f.weeds) and len(h.crops) == len(f.crops)


@pytest.mark.parametrize("text,suffix,field", [
    ("x,y\n1.0,2.0\n", "csv", "field.map"),  # y outside the lane
    ("a,b\n1,2\n", "csv", "field.map"),
    ("x,y,kind\n1,0.5,tree\n", "csv", "field.map line 2"),
    ("x,y\n1,abc\n", "csv", "field.map line 2"),
    ('{"weeds": [[1, 0.5]], "colour": 1}', "json", "field.map.colour"),
    ('{"weeds": [[1]]}', "json", "field.map.weeds[0]"),
    ("{not json", "json", "field.map"),
])
def test_bad_maps_name_the_problem(tmp_path, text, suffix, field):
    p = tmp_path / f"bad.{suffix}"
    p.write_text(text)
    with pytest.raises(InvalidInputError) as e:
        load_map(p)
    assert e.value.field == field
    with pytest.raises(InvalidInputError, match="file not found"):
        load_map(tmp_path / "missing.csv")


@pytest.mark.parametrize("kw,field", [({"density": -1.0}, "field.density"), ({"kind": "fractal"}, "field.kind"),
                                      ({"length": 0.0}, "field.length"), ({"rows": -1}, "field.rows"),
                                      ({"kind": "map"}, "field.map"), ({"row_fraction": 1.5}, "field.row_fraction")])
def test_bad_field_specs(kw, field):
    with pytest.raises(InvalidInputError) as e:
        FieldSpec(**kw).validate()
    assert e.value.field == field
