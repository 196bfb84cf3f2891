"""The estimator settings through the simulation: config, recorded variables, refusals."""
import json

import numpy as np
import pytest

from platoon.cli import main
from platoon.config import ConfigError, EstimatorConfig, load_scenario
from platoon.ekf import (
    DEFAULT_GATE_PROBABILITY,
    DEFAULT_KIND,
    DEFAULT_PREDICTION,
    MEASUREMENT_KINDS,
    CovarianceError,
)
from platoon.simulate import simulate


def test_config_defaults_are_the_estimator_defaults_and_validated():
    ec = EstimatorConfig()
    assert (ec.kind, ec.prediction, ec.gate_probability) == (
        DEFAULT_KIND, DEFAULT_PREDICTION, DEFAULT_GATE_PROBABILITY)
    cfg = load_scenario("figure8", {"estimator.kind": "oc-ekf", "estimator.prediction": "euler",
                                    "estimator.gate_probability": "off"})
    assert (cfg.estimator.kind, cfg.estimator.prediction, cfg.estimator.gate_probability) == (
        "oc-ekf", "euler", "off")
    assert load_scenario("figure8", {"estimator.gate_probability": "0.99"}).estimator.gate_probability == 0.99
    for key, value in (("kind", "ukf"), ("prediction", "rk4"), ("gate_probability", "1.0"),
                       ("gate_probability", "0"), ("gate_probability", "yes")):
        with pytest.raises(ConfigError, match=f"estimator.{key}"):
            load_scenario("figure8", {f"estimator.{key}": value})


def test_simulation_records_nis_rows_and_gates_per_kind():
    cfg = load_scenario("figure8", {"duration_s": 20.0, "estimator.gate_probability": 0.9})
    res = simulate(cfg, seed=2)
    ds = res.dataset
    for kind in MEASUREMENT_KINDS:
        for name in (f"nis_{kind}", f"dof_{kind}", f"gated_{kind}"):
            assert ds[name].dims == ("update_time", "estimator"), name
    # Every update has altimeters and radars; GPS every second.
    assert (ds.dof_alt.values == 9 - ds.gated_alt.values).all()
    assert (ds.dof_radar.values > 0).all() and (ds.dof_landmark.values == 0).all()
    total = sum(int(ds[f"dof_{k}"].values.sum()) for k in MEASUREMENT_KINDS)
    assert total == int(ds.nis_dof.values.sum())
    assert np.isfinite(ds.loglik.values).all()
    summary = res.summary()
    assert summary["gated_rows"] == {k: int(ds[f"gated_{k}"].values.sum()) for k in MEASUREMENT_KINDS}
    # A 90 % gate rejects about a tenth of consistent measurements.
    assert 0.03 < summary["gated_rows"]["radar"] / (ds.dof_radar.values.sum() / 3) < 0.3
    assert (summary["estimator_kind"], summary["estimator_prediction"]) == (DEFAULT_KIND, DEFAULT_PREDICTION)
    off = simulate(load_scenario("figure8", {"duration_s": 20.0, "estimator.gate_probability": "off"}), seed=2)
    assert all(v == 0 for v in off.summary()["gated_rows"].values())


@pytest.mark.parametrize("kind", ["ekf", "oc-ekf", "invariant"])
def test_large_initial_heading_sigma_keeps_positive_variances_with_exact_prediction(kind):
    cfg = load_scenario("figure8", {"duration_s": 30.0, "estimator.initial_sigma_heading_deg": 10.0,
                                    "estimator.kind": kind})
    ds = simulate(cfg, seed=1).dataset
    active = ds.active.values.astype(bool)
    det = ds.variance_px * ds.variance_py - ds.covariance_pxpy**2
    for v in (ds.variance_px, ds.variance_py, det):
        assert (v.values[:, active] > 0).all()
    assert (ds.nees_xy.values[:, active] >= 0).all()


def test_lost_positive_definiteness_is_one_line_and_nothing_written(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["simulate", "figure8", "--set", "duration_s=60", "--set", "estimator.initial_sigma_heading_deg=10",
            "--set", "estimator.kind=ekf", "--set", "estimator.prediction=euler", "--out", str(out)]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not positive definite" in err[0] and "exact" in err[0]
    assert not (out / "result.nc").exists() and not (out / "summary.json").exists()
    with pytest.raises(CovarianceError):
        simulate(load_scenario("figure8", {"duration_s": 60.0, "estimator.initial_sigma_heading_deg": 10.0,
                                           "estimator.kind": "ekf", "estimator.prediction": "euler"}), seed=1)


def test_summary_json_has_gated_rows(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", "gps-gap", "--set", "duration_s=10", "--out", str(out), "--json"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["gated_rows"]) == set(MEASUREMENT_KINDS)
