"""Monte Carlo consistency: the band, the ANEES statistics, the JSON, Dask and the command."""
import json

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.stats import binom, chi2

from platoon.consistency import (
    assemble_consistency,
    consistency_band,
    find_consistency,
    write_consistency,
)

#: A short, small case: 3 agents, 20 s (the statistics, not the physics, are under test here).
SMALL = {"duration_s": 20.0, "platoons.agents": 3}


@pytest.mark.parametrize("runs", [2, 10, 30, 100])
def test_band_is_the_chi_square_quantiles(runs):
    lo, hi = consistency_band(runs)
    assert_allclose([lo, hi], chi2.ppf([0.025, 0.975], 2 * runs) / runs, rtol=1e-12, atol=0)
    lo99, hi99 = consistency_band(runs, dof=3, probability=0.99)
    assert_allclose([lo99, hi99], chi2.ppf([0.005, 0.995], 3 * runs) / runs, rtol=1e-12, atol=0)


def test_band_coverage_monte_carlo(rng):
    # The mean of N chi-square(2) samples falls inside the band 95 % of the time.
    runs, trials = 30, 4000
    lo, hi = consistency_band(runs)
    means = rng.chisquare(2, size=(trials, runs)).mean(axis=1)
    inside = np.mean((means >= lo) & (means <= hi))
    k_lo, k_hi = binom.ppf([0.0005, 0.9995], trials, 0.95) / trials
    assert k_lo <= inside <= k_hi


@pytest.mark.parametrize("bad", [{"runs": 0}, {"runs": 2, "probability": 1.0},
                                 {"runs": 2, "probability": 0.0}, {"runs": 2, "dof": 0}])
def test_band_bad_input(bad):
    with pytest.raises(ValueError):
        consistency_band(**bad)


def _linear_gaussian_records(rng, runs, T, P):
    """Records of an exactly consistent filter: x-y errors drawn from N(0, P) of each agent."""
    A = P.shape[0]
    L = np.linalg.cholesky(P)
    Pinv = np.linalg.inv(P)
    records = []
    for _ in range(runs):
        e = np.einsum("aij,taj->tai", L, rng.standard_normal((T, A, 2)))
        nees = np.einsum("tai,aij,taj->ta", e, Pinv, e)
        records.append({"nees": nees, "err2": (e**2).sum(-1).mean(0),
                        "nis": {"gps": nees[:, 0]}, "dof": {"gps": np.full(T, 2.0)},
                        "update_time": np.arange(1, T + 1, dtype=float),
                        "platoon": np.zeros(A, int), "slot": np.arange(A)})
    return records


def test_anees_of_an_exactly_consistent_filter(rng):
    # Linear-Gaussian oracle: e ~ N(0, P), so NEES ~ chi2(2), ANEES ~ chi2(2N)/N, the mean
    # squared error is trace(P) and the band holds the ANEES 95 % of the time.
    runs, T = 20, 250
    P = np.array([[[1.0, 0.3], [0.3, 0.5]], [[4.0, -1.0], [-1.0, 2.0]], [[0.01, 0.0], [0.0, 0.02]]])
    ds = assemble_consistency({"ekf": _linear_gaussian_records(rng, runs, T, P)}, settle_s=0.0)
    se = 2.0 / np.sqrt(runs * T)  # standard error of a mean of runs*T chi2(2) samples (sd 2)
    assert_allclose(ds.anees_mean.values[0], 2.0, rtol=0, atol=5 * se)
    n = T
    k_lo, k_hi = binom.ppf([0.0005, 0.9995], n, 0.95) / n
    frac = ds.fraction_in_band.values[0]
    assert np.all((frac >= k_lo) & (frac <= k_hi)), frac
    trace = np.trace(P, axis1=1, axis2=2)
    assert_allclose(ds.rmse_xy.values[0] ** 2, trace, rtol=0.1, atol=1e-4)
    assert_allclose(ds.nis_mean_per_dof.sel(kind="ekf", measurement="gps").item(), 1.0, rtol=0, atol=0.05)


def test_anees_detects_overconfidence(rng):
    # The same errors judged with half the covariance: ANEES doubles, the band rejects it.
    runs, T = 20, 200
    P = np.tile(np.eye(2), (2, 1, 1))
    recs = _linear_gaussian_records(rng, runs, T, P)
    for r in recs:
        r["nees"] = 2.0 * r["nees"]
    ds = assemble_consistency({"ekf": recs}, settle_s=0.0)
    assert_allclose(ds.anees_mean.values[0], 4.0, rtol=0.05, atol=0)
    assert np.all(ds.fraction_in_band.values[0] < 0.2)


@pytest.fixture(scope="module")
def small_ds():
    return find_consistency("figure8", runs=3, seed=5, kinds=["ekf"], overrides=SMALL)


def test_summary_schema(small_ds, tmp_path):
    summary = write_consistency(small_ds, tmp_path / "out")
    assert summary == json.loads((tmp_path / "out" / "consistency.json").read_text())
    assert {"scenario", "runs", "seed", "dof", "band", "default_kind", "kinds"} <= set(summary)
    assert summary["runs"] == 3 and summary["seed"] == 5 and summary["dof"] == 2
    assert_allclose(summary["band"], chi2.ppf([0.025, 0.975], 6) / 3, rtol=1e-12, atol=0)
    agents = summary["kinds"]["ekf"]["agents"]
    assert [a["index"] for a in agents] == [0, 1, 2]
    for a in agents:
        assert {"index", "anees", "fraction_in_band", "rmse_xy_m"} <= set(a)
        assert a["anees"] > 0 and 0 <= a["fraction_in_band"] <= 1 and a["rmse_xy_m"] > 0
    # The figure-8 uses GPS, altimeters and 3-D radar; kinds without rows are left out.
    nis = summary["kinds"]["ekf"]["nis_mean_per_dof"]
    assert set(nis) == {"gps", "alt", "radar"} and all(0.5 < v < 2.0 for v in nis.values()), nis
    import xarray as xr

    back = xr.load_dataset(tmp_path / "out" / "consistency.nc")
    assert_allclose(back.anees.values, small_ds.anees.values, rtol=0, atol=0)
    assert not list((tmp_path / "out").glob("*.tmp"))


def test_anees_is_the_run_average_of_simulated_nees(small_ds):
    # Independent recomputation from the simulations themselves.
    from platoon.config import load_scenario
    from platoon.simulate import simulate

    nees = []
    for r in range(3):
        ds = simulate(load_scenario("figure8", {**SMALL, "estimator.kind": "ekf"}), seed=5 + r).dataset
        t = ds.update_time.values
        nees.append(ds.nees_xy.sel(time=t, method="nearest").values[:, 0, :])
    assert_allclose(small_ds.anees.values[0], np.mean(nees, axis=0), rtol=1e-12, atol=1e-12)


def test_dask_local_cluster_gives_the_same_numbers(small_ds):
    pytest.importorskip("distributed")
    ds = find_consistency("figure8", runs=3, seed=5, kinds=["ekf"], overrides=SMALL, workers=1,
                          processes=False)
    assert_allclose(ds.anees.values, small_ds.anees.values, rtol=0, atol=0)
    assert_allclose(ds.rmse_xy.values, small_ds.rmse_xy.values, rtol=0, atol=0)


def test_plot_handles(small_ds):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from platoon.plotting import plot_consistency

    axes = plot_consistency(small_ds)
    assert len(axes) == 1 and axes[0].get_ylabel().startswith("x-y ANEES")
    assert axes[0].get_xlabel() == "time (s)" and len(axes[0].lines) == 1 + 3
    plt.close(axes[0].figure)


def _cli(capsys, *args):
    from platoon.cli import main

    status = main(["consistency", *map(str, args)])
    out = capsys.readouterr()
    return status, out.out, out.err


@pytest.mark.slow
def test_cli_json(tmp_path, capsys):
    out = tmp_path / "c"
    status, stdout, err = _cli(capsys, "figure8", "--runs", "2", "--seed", "3", "--kinds", "ekf",
                               "--set", "duration_s=12", "--set", "platoons.agents=2", "--out", out,
                               "--json")
    assert status == 0, err
    d = json.loads(stdout)
    assert d["scenario"] == "figure8" and d["runs"] == 2 and list(d["kinds"]) == ["ekf"]
    assert d == json.loads((out / "consistency.json").read_text())
    assert {f.name for f in out.iterdir()} == {"consistency.nc", "consistency.png", "consistency.json",
                                               ".platoon-out.json"}  # the run folder's marker
    # The same command may rerun into its own folder (the earlier outputs are replaced).
    status, _, err = _cli(capsys, "figure8", "--runs", "2", "--seed", "3", "--kinds", "ekf",
                          "--set", "duration_s=12", "--set", "platoons.agents=2", "--out", out, "--json")
    assert status == 0, err


@pytest.mark.parametrize("args, message", [
    (["--runs", "1"], "runs must be"),
    (["--runs", "3", "--kinds", "ekf,kalman"], "unknown estimator kind 'kalman'"),
    (["--runs", "3", "--kinds", "ekf/rk4"], "unknown estimator kind 'ekf/rk4'"),
    (["--runs", "3", "--kinds", "ekf/euler", "--set", "estimator.prediction=exact"], "set both"),
    (["--runs", "3", "--set", "estimator.gate_probability=1.5"], "gate_probability"),
    (["--runs", "3", "--set", "estimator.no_such_key=1"], "no_such_key"),
    (["--runs", "3", "--workers", "0"], "--workers"),
    (["--runs", "3", "--seed", str(2**64)], "--seed must be an integer from 0 to 2**64 - 1"),
    (["--runs", "3", "--seed", "-1"], "--seed must be an integer from 0 to 2**64 - 1"),
    (["--runs", "3", "--seed", str(2**64 - 2)], "the last run's seed (seed + runs - 1"),
])
def test_cli_bad_input_one_line_nothing_written(tmp_path, capsys, args, message):
    out = tmp_path / "never"
    status, _, err = _cli(capsys, "figure8", *args, "--out", out)
    assert status == 2, err
    assert err.count("\n") == 1 and message in err, err
    assert not out.exists()


def test_cli_out_is_a_file(tmp_path, capsys):
    f = tmp_path / "file.txt"
    f.write_text("x")
    status, _, err = _cli(capsys, "figure8", "--runs", "2", "--out", f)
    assert status == 2 and "existing file" in err
    assert f.read_text() == "x"


def test_cli_out_holding_another_commands_run_is_refused(tmp_path, capsys):
    # The rule of every run folder (analysis.files.check_output_dir): never mix two runs.
    out = tmp_path / "run"
    out.mkdir()
    (out / ".platoon-out.json").write_text(json.dumps({"command": "platoon simulate"}))
    (out / "result.nc").write_text("a simulate run")
    status, _, err = _cli(capsys, "figure8", "--runs", "2", "--out", out)
    assert status == 2 and err.count("\n") == 1, err
    assert "already holds the outputs of `platoon simulate`" in err and "result.nc" in err
    assert (out / "result.nc").read_text() == "a simulate run"
    assert sorted(p.name for p in out.iterdir()) == [".platoon-out.json", "result.nc"]


def test_cli_out_with_a_users_file_is_refused(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep")
    status, _, err = _cli(capsys, "figure8", "--runs", "2", "--out", out)
    assert status == 2 and "notes.txt" in err and (out / "notes.txt").read_text() == "keep"


@pytest.mark.slow
def test_unreachable_scheduler_one_line(tmp_path, capsys):
    pytest.importorskip("distributed")
    status, _, err = _cli(capsys, "figure8", "--runs", "2", "--set", "duration_s=2",
                          "--scheduler", "tcp://127.0.0.1:9", "--out", tmp_path / "s")
    assert status == 2 and "cannot reach the Dask scheduler" in err and err.count("\n") == 1
    # --out is prepared before the scheduler is contacted: it holds no output, only the marker.
    assert [p.name for p in (tmp_path / "s").iterdir()] == [".platoon-out.json"]


def test_kind_with_prediction_runs_the_paper_filter(monkeypatch):
    """``ekf/euler`` runs kind ekf with Eq. 2's Euler prediction, beside the bare kind."""
    import platoon.consistency as pc

    seen = []
    real = pc.run_case

    def spy(scenario, overrides, seed):
        seen.append((overrides["estimator.kind"], overrides.get("estimator.prediction")))
        return real(scenario, overrides, seed)

    monkeypatch.setattr(pc, "run_case", spy)
    ds = find_consistency("figure8", runs=2, seed=5, kinds="ekf/euler,ekf", overrides=dict(SMALL))
    assert list(ds["kind"].values) == ["ekf/euler", "ekf"]
    assert set(seen) == {("ekf", "euler"), ("ekf", None)}
    # same truths and noises, different filters: the statistics differ
    assert not np.allclose(ds["anees_mean"].sel(kind="ekf/euler"), ds["anees_mean"].sel(kind="ekf"))
