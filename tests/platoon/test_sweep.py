"""The sweep engine: spec parsing, Dask execution, per-case store, restart, failures."""
import json
import math

import numpy as np
import pytest
import xarray as xr
from numpy.testing import assert_allclose

from platoon import sweep as S

BASE = """
name = "tiny"
duration_s = 3.0
dt_s = 0.1
seed = 3
[[platoons]]
agents = 3
[platoons.path]
type = "straight"
[sensors]
gps_interval_s = 1.0
"""

SPEC = """
base = "base.toml"
seeds = [1, 2]
[overrides]
"estimator.substeps" = 5
[grid]
"sensors.gps_interval_s" = [1.0, 2.0]
"sensors.sensing_range_m" = [55.0, -5.0]
"""


@pytest.fixture
def spec_file(tmp_path):
    (tmp_path / "base.toml").write_text(BASE)
    path = tmp_path / "spec.toml"
    path.write_text(SPEC)
    return path


def _same(a, b):
    """Two sweep Datasets agree (wall times aside) exactly: same cases, same numbers."""
    assert a.sizes == b.sizes
    for name in a.data_vars:
        if name in ("wall_time_s",):
            continue
        if a[name].dtype.kind in "US":
            assert (a[name].values == b[name].values).all(), name
        else:
            assert_allclose(a[name].values, b[name].values, rtol=0, atol=0, equal_nan=True,
                            err_msg=name)
    for c in a.coords:
        assert (a[c].values == b[c].values).all(), c


def test_load_sweep_builds_the_product(spec_file):
    spec = S.load_sweep(spec_file)
    assert spec.dims == ("sensors.gps_interval_s", "sensors.sensing_range_m", "seed")
    assert spec.shape == (2, 2, 2)
    cases = spec.cases()
    assert len(cases) == 8 and len({c.key for c in cases}) == 8
    assert cases[5].index == (1, 0, 1)
    assert cases[5].params == {"sensors.gps_interval_s": 2.0, "sensors.sensing_range_m": 55.0}
    assert cases[5].overrides["estimator.substeps"] == 5 and cases[5].seed == 2
    # The key changes with the base scenario's text.
    (spec_file.parent / "base.toml").write_text(BASE.replace("agents = 3", "agents = 4"))
    assert S.load_sweep(spec_file).cases()[0].key != cases[0].key


def test_monte_carlo_samples_are_seeded_and_bounded(tmp_path):
    (tmp_path / "base.toml").write_text(BASE)
    table = {
        "base": "base.toml",
        "monte_carlo": {"n": 200, "seed": 5, "parameters": {
            "guidance.k_target": {"distribution": "uniform", "low": 1.0, "high": 3.0},
            "sensors.radar_azimuth_deg": {"distribution": "loguniform", "low": 0.1, "high": 2.0},
            "guidance.velocity": {"distribution": "choice", "values": ["downstream", "upstream"]},
            "platoons.agents": {"distribution": "integers", "low": 2, "high": 4},
        }},
    }
    a = S.load_sweep(table, base_dir=tmp_path)
    b = S.load_sweep(table, base_dir=tmp_path)
    assert a.samples == b.samples and a.dims == ("sample", "seed")
    k = np.array(a.samples["guidance.k_target"])
    assert (k >= 1.0).all() and (k < 3.0).all()
    # Mean of U(1, 3) is 2 with standard error 0.577 / sqrt(200) = 0.041.
    assert_allclose(k.mean(), 2.0, rtol=0, atol=4 * 0.0409)
    logs = np.log(a.samples["sensors.radar_azimuth_deg"])
    assert_allclose(logs.mean(), 0.5 * (math.log(0.1) + math.log(2.0)), rtol=0, atol=4 * 0.865 / math.sqrt(200))
    assert set(a.samples["guidance.velocity"]) == {"downstream", "upstream"}
    assert set(a.samples["platoons.agents"]) == {2, 3, 4}


@pytest.mark.parametrize("table, match", [
    ({}, "missing 'base'"),
    ({"base": "base.toml", "colour": 1}, "unknown key"),
    ({"base": "nowhere.toml"}, "not found"),
    ({"base": "no_such_scenario"}, "unknown base scenario"),
    ({"base": "base.toml", "grid": {"a": []}}, "non-empty list"),
    ({"base": "base.toml", "grid": {"a": [1, 1]}}, "repeated"),
    ({"base": "base.toml", "grid": {"seed": [1, 2]}}, "reserved"),
    ({"base": "base.toml", "seeds": [1, 1]}, "distinct"),
    ({"base": "base.toml", "seeds": [1, 2**64]}, r"seeds\[1\] must be an integer from 0 to 2\*\*64 - 1"),
    ({"base": "base.toml", "seeds": [-1]}, r"seeds\[0\] must be an integer from 0"),
    ({"base": "base.toml", "seeds": [True]}, r"seeds\[0\] must be an integer"),
    ({"base": "base.toml", "monte_carlo": {"n": 2, "seed": 2**64, "parameters": {
        "a": {"distribution": "uniform", "low": 1.0, "high": 2.0}}}}, "monte_carlo.seed must be"),
    ({"base": "base.toml", "metrics": ["speed"]}, "metrics"),
    ({"base": "base.toml", "grid": {"a": [1]}, "overrides": {"a": 2}}, "more than one"),
    ({"base": "base.toml", "monte_carlo": {"n": 3, "parameters": {"a": {"distribution": "beta"}}}},
     "distribution must be one of"),
    ({"base": "base.toml", "monte_carlo": {"n": 3, "parameters": {
        "a": {"distribution": "uniform", "low": 2.0}}}}, "takes keys"),
])
def test_spec_errors(tmp_path, table, match):
    (tmp_path / "base.toml").write_text(BASE)
    with pytest.raises((ValueError, TypeError), match=match):
        S.load_sweep(table, base_dir=tmp_path)


def test_case_metrics_aggregates_agents():
    summary = {"collisions": [{"t_s": 1.0}], "min_separation_m": 12.0, "wall_time_s": 0.5,
               "agents": [{"platoon": 0, "index": 0, "rmse_x_m": 1.0, "rmse_y_m": 4.0,
                           "max_sigma_x_m": 2.0, "max_sigma_y_m": 1.0, "nees_xy_mean": 2.0},
                          {"platoon": 1, "index": 0, "rmse_x_m": 3.0, "rmse_y_m": 2.0,
                           "max_sigma_x_m": 1.0, "max_sigma_y_m": 5.0, "nees_xy_mean": 4.0}]}
    m = S.case_metrics(summary)
    assert_allclose([m["collisions"], m["rmse_x_m_max"], m["rmse_y_m_max"], m["max_sigma_x_m"],
                     m["max_sigma_y_m"], m["nees_xy_mean"]], [1, 3, 4, 2, 5, 3], rtol=0, atol=0)
    assert m["agents"]["platoon"] == [0, 1]


def test_sweep_on_local_cluster_records_failures_and_resumes(spec_file, tmp_path):
    full = tmp_path / "full.nc"
    ref = S.run_sweep(spec_file, full, workers=2, processes=False, progress=False)
    ds = xr.load_dataset(full)
    assert ref.complete and ref.total == 8 and ref.computed == 8 and ref.failed == 4
    assert list(ds["sensors.sensing_range_m"].values) == [55.0, -5.0]
    ok = ds["status"].sel({"sensors.sensing_range_m": 55.0})
    assert (ok.values == "ok").all()
    bad = ds.sel({"sensors.sensing_range_m": -5.0})
    assert (bad["status"].values == "error").all()
    assert all("sensing_range_m" in e for e in bad["error"].values.ravel())
    assert np.isnan(bad["rmse_x_m_max"].values).all()
    good = ds.sel({"sensors.sensing_range_m": 55.0})
    assert np.isfinite(good["rmse_x_m_max"].values).all()
    # The per-agent table agrees with the scalar aggregate.
    assert_allclose(good["agent_rmse_x_m"].max("agent").values, good["rmse_x_m_max"].values,
                    rtol=0, atol=0)
    assert ds.sizes["agent"] == 3

    # "Killed half way": only 3 cases computed, then the same command again.
    part = tmp_path / "part.nc"
    first = S.run_sweep(spec_file, part, workers=2, processes=False, progress=False, max_cases=3)
    assert first.computed == 3 and not first.complete
    assert (xr.load_dataset(part)["status"].values == "not run").sum() == 5
    stored = [json.loads(p.read_text()) for p in first.parts.glob("*.json")]
    n_ok = sum(r["status"] == "ok" for r in stored)
    second = S.run_sweep(spec_file, part, workers=2, processes=False, progress=False)
    # Only the missing cases (and the failed ones, retried) are computed again.
    assert second.skipped == n_ok and second.computed == 8 - n_ok and second.complete
    _same(xr.load_dataset(full), xr.load_dataset(part))

    # A lost record is recomputed alone; failures are kept with --keep-failed.
    victim = next(p for p in second.parts.glob("*.json") if json.loads(p.read_text())["status"] == "ok")
    victim.unlink()
    third = S.run_sweep(spec_file, part, workers=1, processes=False, progress=False,
                        retry_failed=False)
    assert third.computed == 1 and third.skipped == 7
    _same(xr.load_dataset(full), xr.load_dataset(part))


@pytest.mark.slow
def test_cli_against_a_running_scheduler(spec_file, tmp_path, capsys):
    from distributed import LocalCluster

    from platoon.cli import main

    out = tmp_path / "sched.nc"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        status = main(["sweep", str(spec_file), "--out", str(out), "--scheduler",
                       cluster.scheduler_address, "--no-progress"])
    assert status == 1  # the spec's four cases with a negative sensing range fail
    captured = capsys.readouterr()
    assert "8 cases, 8 computed now" in captured.out
    assert "4 of 8 cases failed" in captured.err
    ds = xr.load_dataset(out)
    assert (ds["status"].values == "ok").sum() == 4


def test_cli_user_errors(spec_file, tmp_path, capsys):
    from platoon.cli import main

    assert main(["sweep", str(spec_file), "--out", str(tmp_path / "x.txt")]) == 2
    assert "ending in .nc" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text('base = "base.toml"\n[grid]\n"sensors.bogus" = [1, 2]\n')
    assert main(["sweep", str(bad), "--out", str(tmp_path / "x.nc")]) == 2
    assert "sensors.bogus" in capsys.readouterr().err
    assert not (tmp_path / "x.nc.parts").exists()


def test_unreachable_scheduler_is_one_line_before_any_work(spec_file, tmp_path, capsys):
    import socket

    from platoon.cli import main

    with socket.socket() as sock:  # a port that was free a moment ago: nothing listens there
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    out = tmp_path / "runs" / "x.nc"
    for address in (f"tcp://127.0.0.1:{port}", f"127.0.0.1:{port}", "tcp://127.0.0.1:notaport"):
        assert main(["sweep", str(spec_file), "--out", str(out), "--scheduler", address]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"platoon: error: --scheduler {address}") and "\n" not in err
    assert not (tmp_path / "runs").exists()
    with pytest.raises(ValueError, match="no Dask scheduler reachable"):
        S.run_sweep(spec_file, out, scheduler=f"tcp://127.0.0.1:{port}")


def test_all_cases_ok_exits_zero(tmp_path, capsys):
    from platoon.cli import main

    (tmp_path / "base.toml").write_text(BASE)
    spec = tmp_path / "ok.toml"
    spec.write_text('base = "base.toml"\nseeds = [1]\n[grid]\n"sensors.gps_interval_s" = [1.0]\n')
    assert main(["sweep", str(spec), "--out", str(tmp_path / "ok.nc"), "--workers", "1",
                 "--no-progress"]) == 0
    assert "failed" not in capsys.readouterr().err


@pytest.mark.parametrize("make, expect", [
    (lambda p: p.mkdir(parents=True), "is a folder"),
    (lambda p: p.write_text("not mine"), "is not the result of a sweep"),
    (lambda p: p.with_name(p.name + ".parts").write_text("x"), "is a file, not a folder"),
    (lambda p: p.parent.with_name("file").write_text("x"), "is a file, not a folder"),
])
def test_bad_out_is_refused_before_any_work(spec_file, tmp_path, capsys, make, expect):
    from platoon.cli import main

    out = tmp_path / "o" / "r.nc"
    (tmp_path / "o").mkdir()
    make(out)
    under_a_file = (tmp_path / "file").is_file()  # the last case: a path below a file
    target = tmp_path / "file" / "r.nc" if under_a_file else out
    assert main(["sweep", str(spec_file), "--out", str(target)]) == 2
    err = capsys.readouterr().err
    assert expect in err and err.count("\n") == 1
    assert not list(tmp_path.rglob("*.tmp*"))
