"""MR.CLAM reader and runner on the shared data set (SPEC 8)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from platoon.mrclam import estimate_noise, load_mrclam, run_mrclam

# The shared data: $PLATOON_DATA_DIR if set, else the shared folder beside the repository
# (../shared/data, SPEC 8), in CI as on a developer's machine.
DATA_DIR = Path(os.environ.get("PLATOON_DATA_DIR")
                or Path(__file__).resolve().parents[2].parent / "shared" / "data")
ARCHIVE = DATA_DIR / "mrclam" / "MRCLAM_Dataset6.tar.xz"
needs_data = pytest.mark.skipif(not ARCHIVE.exists(), reason=f"MR.CLAM archive {ARCHIVE} not present")


@pytest.fixture(scope="module")
def data():
    if not ARCHIVE.exists():
        pytest.skip(f"MR.CLAM archive {ARCHIVE} not present")
    return load_mrclam(ARCHIVE)


@needs_data
def test_reader_tables(data):
    assert len(data.odometry) == len(data.groundtruth) == len(data.measurements) == 5
    assert set(data.landmarks) == set(range(6, 21))
    for m in data.measurements:
        assert m.shape[1] == 4 and set(np.unique(m[:, 1])) <= set(range(1, 21))
    # Ground-truth headings are angles, odometry speeds are those of slow ground robots.
    assert all(np.abs(g[:, 3]).max() <= np.pi + 1e-3 for g in data.groundtruth)
    assert all(np.abs(o[:, 1]).max() < 1.0 for o in data.odometry)


@needs_data
def test_noise_estimates_plausible(data):
    nz = estimate_noise(data)
    assert 0.01 < nz["range_m"] < 0.5 and 1e-3 < nz["bearing_rad"] < 0.1
    assert 0 < nz["q_v"] < 0.01 and 0 < nz["q_omega"] < 0.01


@needs_data
def test_cooperative_ekf_beats_dead_reckoning(data):
    res = run_mrclam(data, duration_s=120.0, fix_robot=1, fix_interval_s=30.0)
    assert np.isfinite(res.rmse_ekf_m).all() and np.isfinite(res.nees_mean).all()
    # The fixed robot and, through the robot-to-robot rows, every other robot.
    assert np.all(res.rmse_ekf_m < res.rmse_dead_reckoning_m), res.table()
    assert res.settings["fixes"] == 4


def test_bad_input_named():
    with pytest.raises(ValueError, match="does not exist"):
        load_mrclam("/nonexistent/mrclam")


@pytest.mark.slow
@needs_data
def test_cli_json(data):
    out = subprocess.run(
        [sys.executable, "-m", "platoon", "mrclam", str(ARCHIVE), "--duration", "60", "--json"],
        capture_output=True, text=True, cwd=Path(__file__).resolve().parents[2], timeout=300,
    )
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    assert [r["robot"] for r in d["robots"]] == [1, 2, 3, 4, 5]
    assert {"rmse_dead_reckoning_m", "rmse_ekf_m", "nees_mean"} <= set(d["robots"][0])
    assert d["settings"]["duration_s"] == pytest.approx(60.0, abs=0.05)


@needs_data
def test_cli_bad_robot_exit_2():
    out = subprocess.run(
        [sys.executable, "-m", "platoon", "mrclam", str(ARCHIVE), "--fix-robot", "9"],
        capture_output=True, text=True, cwd=Path(__file__).resolve().parents[2], timeout=120,
    )
    assert out.returncode == 2 and "fix-robot" in out.stderr
