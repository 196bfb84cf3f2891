"""MR.CLAM reader and runner on the shared data set (SPEC 8)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from platoon.mrclam import estimate_noise, load_mrclam, run_mrclam

# The shared data: $PLATOON_DATA_DIR if set, else the shared folder beside the repository
# (../shared/data, SPEC 8), or beside a folder holding it (a git worktree).
_BESIDE = [p / "shared" / "data" for p in Path(__file__).resolve().parents[3:]]
DATA_DIR = Path(os.environ.get("PLATOON_DATA_DIR")
                or next((d for d in _BESIDE if (d / "mrclam").is_dir()), _BESIDE[0]))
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
    res = run_mrclam(data, duration_s=90.0, fix_robot=1, fix_interval_s=30.0, max_evaluations=25)
    assert np.isfinite(res.rmse_ekf_m).all() and np.isfinite(res.nees_mean).all()
    # The fixed robot, and the robots on average through the robot-to-robot rows (over 72 s a
    # robot that barely moves can dead-reckon as well as the filter).
    assert res.rmse_ekf_m[0] < res.rmse_dead_reckoning_m[0], res.table()
    assert res.rmse_ekf_m.mean() < 0.6 * res.rmse_dead_reckoning_m.mean(), res.table()
    assert res.settings["fixes"] == 3 and res.settings["noise_source"] == "identify"
    # Errors are reported on the evaluation window only: after the training window.
    assert res.settings["evaluation_s"][0] == pytest.approx(0.2 * 90.0, abs=0.11)
    assert res.settings["train_s"] == pytest.approx(res.settings["evaluation_s"][0], abs=1e-9)


def _synthetic(data, rng, q_v, q_omega, sigma_r, sigma_b, duration_s=40.0, h=0.05, motion=(0, 0, 0)):
    """An MR.CLAM-shaped data set with known noise: Eq. 4 driven by noisy inputs, exact radar.

    The robots follow the real ground truth's inputs; the true path integrates them plus
    white noise of spectral densities ``q_v``, ``q_omega`` (one value, or one per robot;
    Euler, step ``h`` s), plus ``motion = (a, b, c)`` (s): ``q_v + a v^2``,
    ``q_omega + b omega^2 + c v^2`` at each instant's inputs; every 0.2 s
    each robot measures range and bearing of every other one with noise ``sigma_r``,
    ``sigma_b``.
    """
    from platoon.mrclam import MRCLAMData, _gt_at
    from platoon.sensors import wrap_angle

    t0 = max(max(o[0, 0] for o in data.odometry), max(g[0, 0] for g in data.groundtruth))
    t = t0 + np.arange(0.0, duration_s + h / 2, h)
    odo, gt, paths = [], [], []
    q_v, q_omega = np.broadcast_to(q_v, (5,)), np.broadcast_to(q_omega, (5,))
    for r in range(5):
        g = _gt_at(data.groundtruth[r], t)
        psi = np.unwrap(g[:, 2])
        v = np.hypot(np.diff(g[:, 0]), np.diff(g[:, 1])) / h
        w = np.diff(psi) / h
        a, b, c = motion
        vn = v + rng.standard_normal(v.size) * np.sqrt((q_v[r] + a * v ** 2) / h)
        wn = w + rng.standard_normal(w.size) * np.sqrt((q_omega[r] + b * w ** 2 + c * v ** 2) / h)
        x = np.zeros((t.size, 3))
        x[0] = [g[0, 0], g[0, 1], psi[0]]
        for k in range(v.size):
            x[k + 1] = x[k] + h * np.array([vn[k] * np.cos(x[k, 2]), vn[k] * np.sin(x[k, 2]), wn[k]])
        paths.append(x)
        odo.append(np.column_stack([t[:-1], v, w]))
        gt.append(np.column_stack([t, x[:, 0], x[:, 1], wrap_angle(x[:, 2])]))
    meas = []
    for r in range(5):
        rows = []
        for k in range(2, t.size, 4):
            for s in range(5):
                if s != r:
                    dx, dy = paths[s][k, :2] - paths[r][k, :2]
                    rows.append([t[k], s + 1, np.hypot(dx, dy) + sigma_r * rng.standard_normal(),
                                 wrap_angle(np.arctan2(dy, dx) - paths[r][k, 2] + sigma_b * rng.standard_normal())])
        meas.append(np.array(rows))
    return MRCLAMData(odo, meas, gt, dict(data.landmarks), "synthetic")


@pytest.mark.slow
@needs_data
def test_identification_recovers_known_noise(data, rng):
    # Oracle: data made with known noise; the maximum innovation likelihood finds it.
    from platoon.mrclam import identify_noise

    truth = {"q_v": 2e-3, "q_omega": 1e-3, "range_m": 0.05, "bearing_rad": 0.01}
    syn = _synthetic(data, rng, *truth.values())
    nz = identify_noise(syn, train_fraction=0.5, max_evaluations=60, dt=0.05, odometry="shared")
    assert_allclose([nz["range_m"], nz["bearing_rad"]], [truth["range_m"], truth["bearing_rad"]],
                    rtol=0.15, atol=0)
    assert_allclose([nz["q_v"], nz["q_omega"]], [truth["q_v"], truth["q_omega"]], rtol=0.5, atol=0)


def test_bad_input_named():
    with pytest.raises(ValueError, match="does not exist"):
        load_mrclam("/nonexistent/mrclam")


# ---- damaged input: one line naming the file (and the row), exit status 2 --------------------


@pytest.fixture(scope="module")
def extracted(tmp_path_factory):
    """The real data set extracted once; damaged copies link every file but the one they break."""
    import tarfile

    if not ARCHIVE.exists():
        pytest.skip(f"MR.CLAM archive {ARCHIVE} not present")
    root = tmp_path_factory.mktemp("mrclam")
    with tarfile.open(ARCHIVE) as tar:
        tar.extractall(root, filter="data")
    (folder,) = [p for p in root.iterdir() if p.is_dir()]
    return folder


def _damaged(extracted, tmp_path, name, edit):
    out = tmp_path / "damaged"
    out.mkdir()
    for f in extracted.iterdir():
        if f.name == name:
            (out / name).write_text(edit(f.read_text()))
        else:
            (out / f.name).symlink_to(f)
    return out


def _cli_error(capsys, *argv):
    from platoon.cli import main

    status = main(["mrclam", *map(str, argv)])
    err = capsys.readouterr().err
    assert status == 2, err
    assert err.count("\n") == 1 and err.startswith("platoon: error: "), err
    return err


def _data_rows(text):
    lines = text.splitlines()
    return lines, [k for k, ln in enumerate(lines) if ln.strip() and not ln.startswith("#")]


@needs_data
def test_empty_measurement_file(extracted, tmp_path, capsys):
    folder = _damaged(extracted, tmp_path, "Robot2_Measurement.dat",
                      lambda t: "\n".join(ln for ln in t.splitlines() if ln.startswith("#")) + "\n")
    err = _cli_error(capsys, folder)
    assert "Robot2_Measurement.dat" in err and "no data rows" in err


@needs_data
@pytest.mark.parametrize("name, value", [("Robot1_Odometry.dat", "abc"), ("Robot3_Groundtruth.dat", "nan"),
                                         ("Barcodes.dat", "x")])
def test_text_or_nan_in_a_data_file(extracted, tmp_path, capsys, name, value):
    def edit(text):
        lines, rows = _data_rows(text)
        k = rows[len(rows) // 2]
        parts = lines[k].split()
        parts[1] = value
        lines[k] = " ".join(parts)
        edit.line = k + 1
        return "\n".join(lines) + "\n"

    folder = _damaged(extracted, tmp_path, name, edit)
    err = _cli_error(capsys, folder)
    assert f"{name}, line {edit.line}:" in err and value in err


@needs_data
def test_short_row(extracted, tmp_path, capsys):
    def edit(text):
        lines, rows = _data_rows(text)
        lines[rows[3]] = lines[rows[3]].split()[0]
        edit.line = rows[3] + 1
        return "\n".join(lines) + "\n"

    folder = _damaged(extracted, tmp_path, "Robot5_Measurement.dat", edit)
    err = _cli_error(capsys, folder)
    assert f"Robot5_Measurement.dat, line {edit.line}: expected 4 finite numbers" in err


@needs_data
@pytest.mark.parametrize("how", ["truncated", "corrupted"])
def test_truncated_or_corrupted_archive(tmp_path, capsys, how):
    raw = ARCHIVE.read_bytes()
    if how == "truncated":
        raw = raw[: len(raw) // 3]  # EOFError inside lzma
    else:
        raw = raw[:200_000] + bytes(4096) + raw[200_000 + 4096:]  # LZMAError: corrupt input
    bad = tmp_path / "MRCLAM_bad.tar.xz"
    bad.write_bytes(raw)
    err = _cli_error(capsys, bad)
    assert "truncated or corrupted" in err and str(bad) in err


def test_not_an_archive(tmp_path, capsys):
    bad = tmp_path / "notes.txt"
    bad.write_text("this is not a data set\n")
    err = _cli_error(capsys, bad)
    assert "neither a folder nor a readable tar archive" in err


def test_missing_files_named(tmp_path, capsys):
    (tmp_path / "Barcodes.dat").write_text("1 5\n")
    err = _cli_error(capsys, tmp_path)
    assert "lacks" in err and "Robot1_Odometry.dat" in err


@pytest.mark.slow
@needs_data
def test_cli_json(data):
    out = subprocess.run(
        [sys.executable, "-m", "platoon", "mrclam", str(ARCHIVE), "--duration", "40", "--json"],
        capture_output=True, text=True, cwd=Path(__file__).resolve().parents[2], timeout=600,
    )
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    assert [r["robot"] for r in d["robots"]] == [1, 2, 3, 4, 5]
    assert {"robot", "rmse_dead_reckoning_m", "rmse_ekf_m", "nees_mean", "gated_rows"} <= set(d["robots"][0])
    s = d["settings"]
    assert s["duration_s"] == pytest.approx(40.0, abs=0.15)
    # No flags: identified noise, gating, the default estimator kind.
    from platoon.config import EstimatorConfig

    assert s["noise_source"] == "identify" and s["gate_probability"] != "off"
    assert s["kind"] == EstimatorConfig().kind and s["prediction"] == "exact"
    assert {"q_v", "q_omega", "range_m", "bearing_rad"} <= set(d["noise"])


@needs_data
def test_cli_fix_robot_0_is_truthful(capsys):
    from platoon.cli import main

    status = main(["mrclam", str(ARCHIVE), "--fix-robot", "0", "--duration", "20",
                   "--noise", "ground-truth", "--train-fraction", "0"])
    out = capsys.readouterr().out
    assert status == 0
    assert "robot 0" not in out and "no robot fixed" in out


@needs_data
def test_cli_bad_robot_exit_2():
    out = subprocess.run(
        [sys.executable, "-m", "platoon", "mrclam", str(ARCHIVE), "--fix-robot", "9"],
        capture_output=True, text=True, cwd=Path(__file__).resolve().parents[2], timeout=120,
    )
    assert out.returncode == 2 and "fix-robot" in out.stderr


@needs_data
@pytest.mark.parametrize("argv, message", [
    (["--train-fraction", "1.0"], "--train-fraction"),
    (["--train-fraction", "0"], "--train-fraction"),
    (["--kind", "kalman"], "kind"),
    (["--gate", "1.5"], "gate_probability"),
])
def test_cli_bad_settings_one_line(capsys, argv, message):
    err = _cli_error(capsys, ARCHIVE, *argv)
    assert message in err


@pytest.mark.parametrize("seed", [str(2**64), "-1"])
def test_cli_seed_out_of_range_before_reading(capsys, tmp_path, seed):
    # The seed is checked (analysis.checks.check_seed) before the data are looked at.
    err = _cli_error(capsys, tmp_path / "no-such-archive.tar.xz", "--seed", seed)
    assert "--seed must be an integer from 0 to 2**64 - 1" in err and "archive" not in err


@pytest.mark.slow
@needs_data
def test_identification_recovers_per_robot_odometry_noise(data, rng):
    # Oracle: each robot's odometry its own known noise (ten-fold apart); the per-robot fit
    # finds each robot's pair and the shared sensor noise, and its likelihood is at least the
    # shared fit's (the shared model is a point of the per-robot one).
    from platoon.mrclam import identify_noise

    q_v = np.array([5e-4, 5e-3, 1e-3, 5e-3, 5e-4])
    q_omega = np.array([2e-3, 2e-4, 2e-3, 5e-4, 1e-3])
    syn = _synthetic(data, rng, q_v, q_omega, 0.05, 0.01, duration_s=60.0)
    shared = identify_noise(syn, train_fraction=0.5, max_evaluations=40, dt=0.05, odometry="shared")
    nz = identify_noise(syn, train_fraction=0.5, max_evaluations=60, dt=0.05, odometry="per-robot")
    assert len(nz["q_v"]) == len(nz["q_omega"]) == 5
    assert nz["loglik"] >= shared["loglik"] - 1e-9
    assert_allclose([nz["range_m"], nz["bearing_rad"]], [0.05, 0.01], rtol=0.15, atol=0)
    assert_allclose(nz["q_v"], q_v, rtol=0.6, atol=0)
    assert_allclose(nz["q_omega"], q_omega, rtol=0.6, atol=0)


@needs_data
def test_batched_likelihood_equals_one_filter_each(data, rng):
    # The per-robot fit's batched pass: filter b of the batch is the filter run alone at q[b].
    from platoon.mrclam import FIX_HEADING_RAD, _estimator_options, _filter, _loglik_batch, _prepare

    prep = _prepare(data, fix_robot=1, fix_interval_s=5.0, duration_s=20.0, start_s=0.0, dt=0.1,
                    landmarks=True, seed=0, fix_position_m=0.05, fix_heading_rad=FIX_HEADING_RAD)
    opts = _estimator_options(None, "exact", "off")
    sensor = {"range_m": 0.05, "bearing_rad": 2e-3, "landmark_range_m": 0.2, "landmark_bearing_rad": 0.02}
    q = 10.0 ** rng.uniform(-4, -2, (3, 5, 2))
    batch = _loglik_batch(prep, sensor, q, stop_step=prep.steps, **opts)
    alone = [_filter(prep, {**sensor, "q_v": list(q[b, :, 0]), "q_omega": list(q[b, :, 1])},
                     record=False, **opts)["loglik"] for b in range(3)]
    assert prep.li.size and prep.fix_steps.size
    assert_allclose(batch, alone, rtol=1e-12, atol=1e-9)
    # Equal per-robot rows (the per-slot q path) are the shared model (the scalar q path).
    same = _loglik_batch(prep, sensor, np.broadcast_to([1e-3, 2e-3], (1, 5, 2)), stop_step=prep.steps, **opts)
    shared = _filter(prep, {**sensor, "q_v": 1e-3, "q_omega": 2e-3}, record=False, **opts)
    assert_allclose(same, [shared["loglik"]], rtol=1e-12, atol=1e-9)


def test_per_robot_odometry_bad_input():
    from platoon.mrclam import MRCLAMData, identify_noise

    empty = MRCLAMData([], [], [], {}, "x")
    with pytest.raises(ValueError, match="odometry must be"):
        identify_noise(empty, odometry="each")
    with pytest.raises(ValueError, match="needs prediction='exact'"):
        identify_noise(empty, odometry="per-robot", prediction="euler")
    with pytest.raises(ValueError, match=r"noise\['q_v'\] must be a positive number or 5"):
        run_mrclam(empty, noise={"q_v": [1e-3] * 4, "q_omega": 1e-3, "range_m": 0.1, "bearing_rad": 0.01})


@pytest.mark.slow
@needs_data
def test_identification_recovers_motion_dependent_noise(data, rng):
    # Oracle: odometry noise growing with the speed and the turn rate (known coefficients); the
    # motion fit finds them and the sensor noise, with a likelihood at least the shared fit's.
    from platoon.mrclam import identify_noise

    a, b, c = 0.05, 0.02, 0.0
    syn = _synthetic(data, rng, 2e-4, 1e-4, 0.05, 0.01, duration_s=60.0, motion=(a, b, c))
    shared = identify_noise(syn, train_fraction=0.5, max_evaluations=40, dt=0.05)
    nz = identify_noise(syn, train_fraction=0.5, max_evaluations=60, dt=0.05, odometry="motion")
    assert nz["loglik"] > shared["loglik"] + 10.0
    assert_allclose([nz["range_m"], nz["bearing_rad"]], [0.05, 0.01], rtol=0.15, atol=0)
    assert_allclose([nz["q_v_per_v2"], nz["q_omega_per_omega2"]], [a, b], rtol=0.5, atol=0)
    # The turn-rate noise the fit implies, averaged over the inputs, is the true one.
    u = np.concatenate([o[:, 1:3] for o in syn.odometry])
    implied = nz["q_omega"] + nz["q_omega_per_omega2"] * u[:, 1] ** 2 + nz["q_omega_per_v2"] * u[:, 0] ** 2
    assert_allclose(implied.mean(), (1e-4 + b * u[:, 1] ** 2 + c * u[:, 0] ** 2).mean(), rtol=0.3, atol=0)
