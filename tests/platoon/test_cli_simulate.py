"""``platoon simulate``: outputs, --json summary, and one-line errors with exit status 2."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from platoon.cli import main
from platoon.results import AGENT_KEYS, SUMMARY_KEYS, load_result

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_simulate_json_subprocess(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "platoon", "simulate", "leader-stop", "--seed", "3",
         "--set", "duration_s=24", "--set", "guidance.velocity=upstream", "--out", str(out), "--json"],
        capture_output=True, text=True, cwd=ROOT, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert set(SUMMARY_KEYS) <= set(summary)
    assert summary["seed"] == 3 and summary["duration_s"] == 24.0
    assert summary["collisions"] >= 1  # the upstream law runs into the stopped leader
    assert all(set(AGENT_KEYS) <= set(a) for a in summary["agents"])
    assert json.loads((out / "summary.json").read_text())["agents"] == summary["agents"]
    for name in ("result.nc", "scenario.toml", "trajectories.png", "errors.png", "covariance.png",
                 "separation.png"):
        assert (out / name).is_file(), name
    assert load_result(out / "result.nc").dataset.attrs["seed"] == 3
    assert "\r" not in proc.stderr  # no progress bar when stderr is not a terminal


def test_bad_set_is_one_line_exit_2(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "platoon", "simulate", "figure8", "--set", "guidance.v_max_mps=-3",
         "--out", str(tmp_path)],
        capture_output=True, text=True, cwd=ROOT, timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "figure8.toml" in lines[0] and "guidance.v_max_mps" in lines[0] and "-3" in lines[0]


def test_in_process_errors(tmp_path, capsys):
    assert main(["simulate", "nope", "--out", str(tmp_path)]) == 2
    assert "unknown scenario" in capsys.readouterr().err
    assert main(["simulate", "figure8", "--set", "novalue", "--out", str(tmp_path)]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["PLATOON_THREADS", "PLATOON_KERNEL_THREADS"])
@pytest.mark.parametrize("value", ["0", "-2", "two"])
def test_bad_thread_variable_one_line_nothing_written(tmp_path, capsys, monkeypatch, name, value):
    monkeypatch.setenv(name, value)
    out = tmp_path / "run"
    assert main(["simulate", "figure8", "--set", "duration_s=1", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"platoon: error: {name} must be an integer >= 1, got {value!r}"]
    assert not out.exists()


def test_bad_native_variable_one_line_nothing_written(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PLATOON_NATIVE", "on")
    out = tmp_path / "run"
    assert main(["simulate", "figure8", "--set", "duration_s=1", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["platoon: error: PLATOON_NATIVE must be 0 or 1, got 'on'"]
    assert not out.exists()
