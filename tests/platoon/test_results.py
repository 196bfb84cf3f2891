"""Results: netCDF round trip, provenance, summary keys and values against the arrays."""
import json

import numpy as np
import pytest
from numpy.testing import assert_allclose

from platoon.config import PathSpec, PlatoonSpec, ScenarioConfig, scenario_from_dict
from platoon.results import AGENT_KEYS, SUMMARY_KEYS, load_result
from platoon.simulate import simulate


@pytest.fixture(scope="module")
def result():
    cfg = ScenarioConfig(platoons=(PlatoonSpec(agents=3, path=PathSpec("figure8")),
                                   PlatoonSpec(agents=2, path=PathSpec("circle"))),
                         duration_s=6.0, name="results-test")
    return simulate(cfg, seed=11)


def test_netcdf_round_trip(result, tmp_path):
    path = result.to_netcdf(tmp_path / "r.nc")
    assert not (tmp_path / "r.nc.tmp").exists()
    back = load_result(path)
    for name in result.dataset.data_vars:
        np.testing.assert_array_equal(back.dataset[name].values, result.dataset[name].values,
                                      err_msg=name)
    assert back.dataset.attrs["seed"] == 11
    assert back.summary()["agents"] == result.summary()["agents"]
    assert back.config == result.config
    with pytest.raises(ValueError, match="does not exist"):
        load_result(tmp_path / "missing.nc")


def test_provenance(result):
    a = result.dataset.attrs
    cfg = scenario_from_dict(json.loads(a["scenario_json"]))
    assert cfg.name == "results-test" and cfg.platoons[1].agents == 2
    assert {"numpy", "casadi", "platoon", "xarray"} <= set(json.loads(a["versions"]))
    assert a["functions_key"] != ""
    assert "[[platoons]]" in a["scenario_toml"]


def test_summary_keys_and_values(result):
    s = result.summary()
    assert set(SUMMARY_KEYS) <= set(s)
    assert isinstance(s["collisions"], int) and s["collisions"] == 0
    json.dumps(s)  # serializable
    assert [(a["platoon"], a["index"]) for a in s["agents"]] == [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1)]
    ds = result.dataset
    for a in s["agents"]:
        assert set(AGENT_KEYS) <= set(a)
        b, i = a["platoon"], a["index"]
        e = ds.x_est.values[:, b, i, 0] - ds.x_true.values[:, b, i, 0]
        assert_allclose(a["rmse_x_m"], np.sqrt(np.mean(e**2)), rtol=1e-12, atol=1e-15)
        assert_allclose(a["max_sigma_y_m"], np.sqrt(np.max(ds.variance_py.values[:, b, i])), rtol=1e-12, atol=0)
        assert_allclose(a["nees_xy_mean"], np.mean(ds.nees_xy.values[:, b, i]), rtol=1e-12, atol=0)
    # the smallest separation is the smallest pairwise distance of the true positions
    x = ds.x_true.values[:, 0, :3, :3]
    d = min(np.linalg.norm(x[:, i] - x[:, j], axis=-1).min() for i in range(3) for j in range(i + 1, 3))
    d = min(d, np.linalg.norm(ds.x_true.values[:, 1, 0, :3] - ds.x_true.values[:, 1, 1, :3], axis=-1).min())
    assert_allclose(s["min_separation_m"], d, rtol=1e-12, atol=1e-12)


def test_sigma_and_variance_named_and_consistent(result):
    ds = result.dataset
    assert ds.variance_px.attrs["units"] == "m^2" and ds.sigma_px.attrs["units"] == "m"
    assert_allclose(ds.sigma_px.values ** 2, ds.variance_px.values, rtol=1e-12, atol=1e-15)
    # along + cross = trace of the 2x2 block (rotation invariant)
    assert_allclose(ds.variance_along.values + ds.variance_cross.values,
                    ds.variance_px.values + ds.variance_py.values, rtol=1e-10, atol=1e-12)
