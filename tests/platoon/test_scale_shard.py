"""Sharded runs on Dask: same numbers as unsharded, border exchange, refusals."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from platoon.config import load_scenario
from platoon.monitors import monitors_for
from platoon.shard import check_sharding, shard_platoons, simulate_sharded
from platoon.simulate import simulate

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def client():
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


def test_sharded_summary_equals_unsharded(client):
    cfg = load_scenario("metro", {"airspace.platoons": 40, "duration_s": 3.0})
    ref = simulate(cfg, monitors=monitors_for(cfg))
    a = ref.summary()
    b = simulate_sharded(cfg, client, workers=2)
    assert b["sharding"]["shards"] == 2 and sum(b["sharding"]["agents"]) == cfg.n_agents
    peaks = b["sharding"]["peak_rss_gib"]
    assert len(peaks) == 2 and all(0.05 < p < 8.0 for p in peaks)  # a worker's peak RSS (GiB)
    for key in set(a) - {"wall_time_s", "real_time_factor", "nis_mean"}:
        assert a[key] == b[key], key
    assert_allclose(b["nis_mean"], a["nis_mean"], rtol=1e-12, atol=0)  # a sum over platoons
    reports = {m["monitor"]: m["report"] for m in ref.monitors}
    merged = {m["monitor"]: m["report"] for m in b["monitors"]}
    assert merged == reports


def test_cross_shard_losses_found_by_the_border_exchange(client):
    # Layers with lanes 30 m apart: the two platoons of each layer are in loss of separation,
    # and where the west-east split falls between them, only the border exchange sees it.
    cfg = load_scenario("layers", {"airspace.platoons": 16, "duration_s": 2.0,
                                   "airspace.lane_spacing_m": 30.0, "random_streams": "platoon"})
    ref = simulate(cfg, monitors=monitors_for(cfg))
    sep_ref = [m for m in ref.monitors if m["monitor"] == "SeparationMonitor"][0]["report"]
    b = simulate_sharded(cfg, client, workers=2)
    sep = [m for m in b["monitors"] if m["monitor"] == "SeparationMonitor"][0]["report"]
    assert sep == sep_ref
    assert sep["losses"] > 0
    assert b["sharding"]["border_agents_exchanged"] > 0


def test_shards_are_regions_of_equal_size():
    cfg = load_scenario("metro", {"airspace.platoons": 300})
    parts = shard_platoons(cfg, 3)
    assert sorted(np.concatenate(parts).tolist()) == list(range(300))
    agents = [sum(cfg.platoons[i].agents for i in p) for p in parts]
    assert max(agents) - min(agents) <= 20  # split at platoon boundaries (8-10 agents each)


def test_refusals():
    fleet = load_scenario("layers", {"estimator.scope": "fleet"})
    with pytest.raises(ValueError, match='scope = "fleet".*cannot be sharded'):
        check_sharding(fleet, 2)
    with pytest.raises(ValueError, match="random_streams"):
        check_sharding(load_scenario("layers"), 2)
    with pytest.raises(ValueError, match=">= 1"):
        check_sharding(load_scenario("metro"), 0)


@pytest.mark.parametrize("scenario", ["metro", "layers", "zones"])
@pytest.mark.parametrize("count", [0, -3, 2.5, float("nan"), 1e3, "x", True])
def test_platoon_counts_that_are_not_positive_integers_are_refused(scenario, count):
    # the metro layout's capacity check counts with the value: it is checked first
    with pytest.raises(ValueError, match=r"'airspace\.platoons'.*an integer >= 1"):
        load_scenario(scenario, {"airspace.platoons": count})


@pytest.mark.parametrize("argv, message", [
    (["--workers", "0"], "--workers must be an integer >= 1"),
    (["--scheduler", "tcp://127.0.0.1:9"], "cannot reach a Dask scheduler"),
    (["--workers", "2", "--set", "random_streams=run"], "random_streams"),
    (["--set", "airspace.platoons=0"], "airspace.platoons"),
    (["--set", "recording.interval_s=0.05"], "recording.interval_s"),
])
def test_cli_bad_sharding_input_is_one_line_exit_2(tmp_path, argv, message):
    import os

    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "platoon", "simulate", "metro", "--out", str(out), *argv],
                          capture_output=True, text=True, cwd=ROOT, env=env, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.startswith("platoon:")]
    assert len(lines) == 1 and message in lines[0]
    assert not out.exists()


def test_streamed_shards_equal_unsharded_to_rounding(client, tmp_path):
    # 1,080 agents: records every 1 s, streamed per shard. The filters' batched linear algebra
    # sums in an order that depends on the batch, so agreement is to rounding, not bitwise.
    cfg = load_scenario("metro", {"airspace.platoons": 120, "duration_s": 2.0})
    assert cfg.streamed and cfg.recording_every == 10
    (tmp_path / "one").mkdir()
    a = simulate(cfg, monitors=monitors_for(cfg), stream_to=tmp_path / "one").summary()
    b = simulate_sharded(cfg, client, workers=2, stream_to=tmp_path / "sharded")
    assert sorted(p.name for p in (tmp_path / "sharded").iterdir()) == ["shard-00", "shard-01"]
    for key in ("n_agents", "collisions", "nis_dof_mean", "gated_rows"):
        assert a[key] == b[key], key
    assert set(a) - {"sharding"} == set(b) - {"sharding"}  # the same keys, recording included
    assert b["recording"]["chunks"] == [1, 1] and b["recording"]["samples"] == a["recording"]["samples"]
    assert_allclose([b["min_separation_m"], b["nis_mean"]], [a["min_separation_m"], a["nis_mean"]],
                    rtol=1e-6, atol=0)
    ra = [[r["rmse_x_m"], r["rmse_y_m"], r["nees_xy_mean"]] for r in a["agents"]]
    rb = [[r["rmse_x_m"], r["rmse_y_m"], r["nees_xy_mean"]] for r in b["agents"]]
    assert [(r["platoon"], r["index"]) for r in a["agents"]] == [(r["platoon"], r["index"]) for r in b["agents"]]
    assert_allclose(rb, ra, rtol=1e-6, atol=1e-9)
    # the shards' chunks, joined by platoon, are the unsharded run's records
    from platoon.results import open_chunks

    da, db = open_chunks(tmp_path / "one"), open_chunks(tmp_path / "sharded")
    assert da.sizes == db.sizes and set(da.data_vars) == set(db.data_vars)
    np.testing.assert_array_equal(db.platoon.values, da.platoon.values)
    np.testing.assert_array_equal(db.platoon_name.values, da.platoon_name.values)
    assert db.attrs["n_agents"] == da.attrs["n_agents"] and db.attrs["shards"] == 2
    for name in ("x_true", "x_est", "variance_px", "nees_xy", "nis", "active", "gps_fix"):
        assert_allclose(db[name].values, da[name].values, rtol=1e-6, atol=1e-9, err_msg=name)


def test_joined_shards_pad_fewer_agent_slots_and_sort_by_platoon(tmp_path):
    from platoon.results import _join_shards, open_chunks

    cfg = load_scenario("metro", {"airspace.platoons": 6, "duration_s": 2.0})
    simulate(cfg, stream_to=tmp_path)
    ds = open_chunks(tmp_path)
    n = ds.sizes["agent"]
    odd, even = [1, 3, 5], [0, 2, 4]
    short = ds.isel(platoon=odd, estimator=odd, agent=slice(0, n - 1))  # a shard of fewer slots
    joined = _join_shards([short, ds.isel(platoon=even, estimator=even)])
    np.testing.assert_array_equal(joined.platoon.values, np.arange(6))
    np.testing.assert_array_equal(joined.nis.values, ds.nis.values)
    np.testing.assert_array_equal(joined.x_true.values[:, even], ds.x_true.values[:, even])
    np.testing.assert_array_equal(joined.x_true.values[:, odd, : n - 1], ds.x_true.values[:, odd, : n - 1])
    assert np.isnan(joined.x_true.values[:, odd, n - 1]).all()
    assert (joined.active.values[odd, n - 1] == 0).all()


def test_local_workers_share_the_cores_for_their_kernels(monkeypatch):
    # platoon.kernels.threads() defaults to every core: each of N local workers gets cores // N.
    from platoon.parallel import cores
    from platoon.shard import connect

    monkeypatch.delenv("PLATOON_KERNEL_THREADS", raising=False)
    client = connect(workers=2)
    try:
        got = client.run(lambda: __import__("os").environ.get("PLATOON_KERNEL_THREADS"))
    finally:
        cluster = client.cluster
        client.close()
        cluster.close()
    assert sorted(got.values()) == [str(max(1, cores() // 2))] * 2
