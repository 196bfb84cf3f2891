"""Fleet scenarios end to end: airspace platoons, monitors in the loop, fleet-wide EKF."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from platoon.config import load_scenario
from platoon.fleet import run_fleet
from platoon.monitors import ConformanceMonitor, SeparationMonitor, monitors_for

SHORT = 20.0


@pytest.mark.parametrize("name", ["layers", "zones"])
def test_fleet_scenario_runs_with_monitors(name):
    run = run_fleet(name, duration_s=SHORT)
    s = run.summary
    assert len(s["agents"]) == 108
    assert s["collisions"] == 0
    assert run.separation["losses"] == 0 and run.separation["checks"] == int(SHORT / 0.1)
    assert run.conformance["violations"] == 0
    rm = run.platoon_rmse()
    assert len(rm["x"]) == [8, 9, 10][run.highlight % 3]
    assert np.isfinite(rm["x"]).all() and np.isfinite(rm["y"]).all()
    # The true altitudes are the assigned ones (constant-altitude flight, Eq. 4).
    cfg = load_scenario(name)
    z = run.result.dataset.x_true.sel(state="pz").isel(agent=0).values
    assert_allclose(z, np.broadcast_to([p.altitude_m for p in cfg.platoons], z.shape), rtol=0, atol=1e-9)


def test_monitors_for_builds_conformance_only_with_an_airspace():
    cfg = load_scenario("layers")
    mons = monitors_for(cfg)
    assert isinstance(mons[0], SeparationMonitor) and isinstance(mons[1], ConformanceMonitor)


def test_loss_of_separation_between_platoons_is_reported():
    # Platoons 0 and 8 share the N layer; lanes 30 m apart are a loss (lateral < 50 m).
    run = run_fleet("layers", duration_s=5.0,
                    overrides={"airspace.platoons": 9, "airspace.lane_spacing_m": 30.0})
    ev = run.separation["events"]
    assert ev, "lanes 30 m apart must lose separation"
    assert {(e["agent_a"][0], e["agent_b"][0]) for e in ev} == {(0, 8)}
    assert all(e["start_s"] == 0.1 and e["end_s"] == 5.0 for e in ev)
    assert_allclose([e["min_lateral_m"] for e in ev], 30.0, rtol=0.2, atol=3.0)


def _rows(run):
    ds = run.result.dataset
    return float(ds.nis_dof.values.sum())


def test_fleet_wide_filter_uses_radar_across_platoons():
    # Same estimator code with one fleet-wide filter: lanes 80 m apart (inside the 105 m
    # sensing range, outside the 50 m loss) add radar rows between the two platoons.
    common = {"airspace.platoons": 9, "estimator.scope": "fleet"}
    near = run_fleet("layers", duration_s=5.0, overrides={**common, "airspace.lane_spacing_m": 80.0})
    far = run_fleet("layers", duration_s=5.0, overrides={**common, "airspace.lane_spacing_m": 300.0})
    assert near.result.dataset.sizes["estimator"] == 1
    assert near.separation["losses"] == 0
    assert _rows(near) > _rows(far)
    per = run_fleet("layers", duration_s=5.0, overrides={"airspace.platoons": 9,
                                                         "airspace.lane_spacing_m": 80.0})
    assert per.result.dataset.sizes["estimator"] == 9
    for r in (near, per):
        e = r.result.errors().values
        assert np.isfinite(e[:, r.result.dataset.active.values.astype(bool)]).all()


def test_fleet_plot_handles_have_units():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from platoon.plotting import plot_agent_errors, plot_fleet

    run = run_fleet("zones", duration_s=3.0)
    fa = plot_fleet(run.result, highlight=run.highlight)
    assert fa.top.get_xlabel() == "x (km)" and fa.top.get_ylabel() == "y (km)"
    assert fa.altitude.get_ylabel() == "altitude (m)" and fa.altitude.get_xlabel() == "time (s)"
    assert len(fa.lines) == 12 and fa.lines[run.highlight].get_linewidth() > fa.lines[1].get_linewidth()
    ea = plot_agent_errors(run.result, run.highlight)
    assert "(m)" in ea.rmse.get_ylabel() and "(m)" in ea.sigma_x.get_ylabel()
    assert len(ea.bars[0]) == 8
    assert_allclose([b.get_height() for b in ea.bars[0]], run.platoon_rmse()["x"], rtol=1e-12, atol=0)
    with pytest.raises(ValueError, match="platoon"):
        plot_agent_errors(run.result, 12)
    plt.close("all")
