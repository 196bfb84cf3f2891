"""``platoon analyze string|robustness|margins``: JSON, outputs, one-line errors with exit 2."""
import json
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr
from numpy.testing import assert_allclose

from platoon.cli import main


def run(argv, capsys):
    status = main(argv)
    out = capsys.readouterr()
    return status, out.out, out.err


def test_string_json(capsys):
    status, out, err = run(["analyze", "string", "--k-target", "4", "--omega-deg", "0", "--json"], capsys)
    assert status == 0, err
    rec = json.loads(out)
    assert {"hinf", "string_stable", "peak_frequency_rad_s", "channel", "condition", "boundary_value"} <= set(rec)
    # closed form at K_T = K_A = 4: |G|^2 = (64 + 16 y) / (64 + y^2), y = (w r_d / v)^2, peak at
    # y^2 + 8 y - 64 = 0
    x2 = -4 + np.sqrt(80)
    assert_allclose(rec["hinf"], np.sqrt((64 + 16 * x2) / (64 + x2**2)), rtol=1e-9, atol=0)
    assert rec["string_stable"] is False and rec["boundary_value"] == -2.0


def test_margins_and_robustness_json(capsys):
    status, out, err = run(["analyze", "margins", "--omega-deg", "0", "--json"], capsys)
    assert status == 0, err
    rec = json.loads(out)
    assert_allclose(rec["delay_margin_s"], rec["delay_margin_pade_s"], rtol=1e-6, atol=0)
    status, out, err = run(["analyze", "robustness", "--samples", "2000", "--gain-sigma", "0.5",
                            "--omega-deg", "0", "--json"], capsys)
    assert status == 0, err
    rec = json.loads(out)
    assert rec["interval"][0] <= rec["probability"] <= rec["interval"][1] and rec["n_samples"] == 2000


def test_outputs(tmp_path, capsys):
    out = tmp_path / "o"
    status, text, err = run(["analyze", "string", "--n", "12", "--no-time-domain", "--out", str(out)], capsys)
    assert status == 0, err
    da = xr.open_dataarray(out / "string_stability_map.nc")
    assert da.shape == (12, 12) and (out / "string_bode.png").stat().st_size > 0
    da.close()
    status, _, err = run(["analyze", "margins", "--n", "8", "--out", str(out)], capsys)
    assert status == 0 and (out / "delay_margin_map.nc").exists() and (out / "delay_margin_map.png").exists()
    status, _, err = run(["analyze", "robustness", "--n", "4", "--map-samples", "50", "--samples", "100",
                          "--out", str(out)], capsys)
    assert status == 0 and (out / "robustness_map.png").exists(), err


@pytest.mark.parametrize("argv", [
    ["analyze", "string", "--channel", "vertical"],
    ["analyze", "string", "--v", "0"],
    ["analyze", "margins", "--r-d", "-1"],
    ["analyze", "margins", "--delay-s", "-0.1"],
    ["analyze", "robustness", "--samples", "0"],
    ["analyze", "robustness", "--criterion", "robust"],
])
def test_bad_input_one_line_exit_2(argv):
    p = subprocess.run([sys.executable, "-m", "platoon", *argv], capture_output=True, text=True)
    assert p.returncode == 2
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
