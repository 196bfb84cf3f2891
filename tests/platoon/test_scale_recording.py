"""Recording at an interval, results streamed to chunk files, a killed run still readable."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from platoon.config import ConfigError, load_scenario
from platoon.monitors import monitors_for
from platoon.results import chunk_files, open_chunks
from platoon.simulate import simulate

ROOT = Path(__file__).resolve().parents[2]
SMALL = {"airspace.platoons": 3, "duration_s": 4.0}


def _run(overrides, **kw):
    cfg = load_scenario("layers", overrides=overrides)
    return simulate(cfg, monitors=monitors_for(cfg), **kw)


def test_streamed_chunks_read_back_equal_to_in_memory(tmp_path):
    ref = _run(SMALL)
    streamed = _run(dict(SMALL, **{"recording.chunk_s": 1.5}), stream_to=tmp_path)
    assert len(chunk_files(tmp_path)) == 3  # 41 samples in chunks of 15
    ds, rd = open_chunks(tmp_path), ref.dataset
    assert set(rd.data_vars) <= set(ds.data_vars)
    for name in rd.data_vars:
        np.testing.assert_array_equal(ds[name].values, rd[name].values, err_msg=name)
    np.testing.assert_array_equal(ds.time.values, rd.time.values)
    np.testing.assert_array_equal(ds.update_time.values, rd.update_time.values)
    a, b = ref.summary(), streamed.summary()
    for key in ("n_agents", "duration_s", "collisions", "min_separation_m", "nis_dof_mean", "gated_rows"):
        assert a[key] == b[key], key
    assert_allclose(b["nis_mean"], a["nis_mean"], rtol=1e-12, atol=0)
    for ra, rb in zip(a["agents"], b["agents"]):
        for key, value in ra.items():
            assert_allclose(rb[key], value, rtol=1e-12, atol=1e-14, err_msg=key)
    assert [m["monitor"] for m in b["monitors"]] == ["SeparationMonitor", "ConformanceMonitor"]


def test_damaged_chunk_and_sharded_folder_are_one_line_errors(tmp_path):
    (tmp_path / "run").mkdir()
    _run(dict(SMALL, **{"recording.chunk_s": 1.5}), stream_to=tmp_path / "run")
    files = chunk_files(tmp_path / "run")
    data = files[1].read_bytes()
    files[1].write_bytes(data[: len(data) // 2])  # damaged after it was written
    with pytest.raises(ValueError, match=r"chunk-000001\.nc .* is damaged or not a chunk file") as exc:
        open_chunks(tmp_path / "run")
    assert "\n" not in str(exc.value)
    with pytest.raises(ValueError, match="is not a folder"):
        open_chunks(files[0])
    (tmp_path / "sharded" / "shard-00").mkdir(parents=True)
    (tmp_path / "sharded" / "shard-01").mkdir()
    with pytest.raises(ValueError, match=r"no finished chunk .*sharded run's folder, with no chunk in shard-00, shard-01$"):
        open_chunks(tmp_path / "sharded")


def test_recording_interval_samples_the_every_step_run():
    every_step = _run(SMALL).dataset
    sampled = _run(dict(SMALL, **{"recording.interval_s": 1.0})).dataset
    np.testing.assert_array_equal(sampled.time.values, [0.0, 1.0, 2.0, 3.0, 4.0])
    ref = every_step.sel(time=sampled.time.values, method="nearest", tolerance=1e-9)
    # The covariance is propagated once per interval (composed transitions): equal to rounding
    # (the truth too: the controller flies on the estimates).
    for name in ("x_true", "x_est", "variance_px", "variance_py", "nees_xy", "v_cmd", "min_separation"):
        assert_allclose(sampled[name].values, ref[name].values, rtol=1e-8, atol=1e-8, err_msg=name)
    assert_allclose(sampled.nis.values, every_step.nis.values, rtol=1e-8, atol=1e-8)


def test_recording_interval_not_a_multiple_of_dt_is_refused():
    with pytest.raises(ConfigError, match="recording.interval_s.*multiple of dt_s"):
        load_scenario("layers", overrides={"recording.interval_s": 0.25})
    with pytest.raises(ConfigError, match="recording.chunk_s"):
        load_scenario("layers", overrides={"recording.interval_s": 1.0, "recording.chunk_s": 1.5})
    proc = subprocess.run([sys.executable, "-m", "platoon", "simulate", "layers", "--set",
                           "recording.interval_s=0.15", "--out", "unused-folder"],
                          capture_output=True, text=True, cwd=ROOT, env=_env())
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "recording.interval_s" in proc.stderr
    assert not (ROOT / "unused-folder").exists()


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def test_killed_run_keeps_its_finished_chunks_readable(tmp_path):
    script = (
        "from platoon.config import load_scenario\n"
        "from platoon.simulate import simulate\n"
        "cfg = load_scenario('layers', overrides={'airspace.platoons': 3, 'duration_s': 600.0,"
        " 'recording.chunk_s': 0.5})\n"
        f"simulate(cfg, stream_to={str(tmp_path)!r})\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, env=_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120.0
        while len(chunk_files(tmp_path)) < 3 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        assert proc.poll() is None, proc.stderr.read().decode()
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    ds = open_chunks(tmp_path)
    T = ds.sizes["time"]
    assert T >= 15 and T % 5 == 0  # whole chunks of 5 samples only
    ref = _run({"airspace.platoons": 3, "duration_s": (T - 1) * 0.1}).dataset
    np.testing.assert_array_equal(ds.x_true.values, ref.x_true.values)
    np.testing.assert_array_equal(ds.x_est.values, ref.x_est.values)
    assert json.loads(ds.attrs["collisions"]) == []
