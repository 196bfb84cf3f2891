"""``platoon analyze``: equilibrium (text and JSON), map (netCDF + PNG), portrait (PNG), errors."""
import json
import subprocess
import sys

import numpy as np
import pytest
from numpy.testing import assert_allclose

from platoon.cli import main


def run(argv, capsys):
    status = main(argv)
    out = capsys.readouterr()
    return status, out.out, out.err


def test_equilibrium_json_matches_closed_form(capsys):
    status, out, err = run(["analyze", "equilibrium", "--v", "30", "--r-d", "50",
                            "--omega-deg", "3", "--json"], capsys)
    assert status == 0, err
    rec = json.loads(out)  # exactly one JSON object
    lam = np.arcsin(np.radians(3.0) * 50.0 / (2 * 30.0))  # K_A - K_T = 2: symmetric Eq. 16
    assert_allclose(rec["state"], [lam, -lam, 50.0], rtol=1e-9, atol=1e-10)
    assert_allclose(rec["state_deg"][:2], [2.50, -2.50], rtol=0, atol=5e-3)
    ev = np.array([complex(re, im) for re, im in rec["eigenvalues"]])
    assert len(ev) == 3 and rec["stable"] is True
    # Oracle: eigenvalues of a central-difference Jacobian of the independent numpy Eq. 15.
    def f(x):
        lp, lk, rho = x
        v, rd, om = 30.0, 50.0, np.radians(3.0)
        vk = v * rho / rd
        c = (v * np.sin(lp) - vk * np.sin(lk)) / rho
        return np.array([om - c, -(vk / rho) * (2 * np.sin(lp) + 4 * np.sin(lk)) - c,
                         v * np.cos(lp) - vk * np.cos(lk)])
    x0 = np.array(rec["state"])
    h = np.array([1e-6, 1e-6, 1e-4])
    J = np.column_stack([(f(x0 + h[i] * e) - f(x0 - h[i] * e)) / (2 * h[i])
                         for i, e in enumerate(np.eye(3))])
    ref = np.linalg.eigvals(J)
    assert_allclose(np.sort_complex(ev), np.sort_complex(ref), rtol=1e-6, atol=1e-8)
    assert_allclose(rec["spectral_abscissa"], ref.real.max(), rtol=1e-6, atol=1e-8)
    assert rec["params"]["omega_deg"] == 3.0
    assert_allclose(rec["params"]["omega"], np.radians(3.0), rtol=1e-15, atol=0)


def test_equilibrium_text(capsys):
    status, out, _ = run(["analyze", "equilibrium", "--lateral", "small_angle",
                          "--velocity", "upstream"], capsys)
    assert status == 0
    assert "deg" in out and " m]" in out and "eigenvalues" in out
    assert out.strip().endswith("stable")
    assert "lateral=small_angle" in out and "velocity=upstream" in out


@pytest.mark.parametrize(
    "argv, words",
    [
        (["equilibrium", "--r-d", "0"], ["--r-d", "0.0", "> 0"]),
        (["equilibrium", "--v", "-3"], ["--v", "-3.0", "> 0"]),
        (["equilibrium", "--lateral", "cosine"], ["--lateral", "cosine", "sine"]),
        (["equilibrium", "--velocity", "sideways"], ["--velocity", "sideways", "downstream"]),
        (["equilibrium", "--omega-deg", "200"], ["omega", "no forward-flight equilibrium"]),
        (["map", "--x", "gain"], ["--x", "gain", "k_target"]),
        (["map", "--x", "v", "--y", "v"], ["--x and --y", "'v'"]),
        (["map", "--x-range", "5", "1"], ["--x-range", "LO < HI"]),
        (["map", "--nx", "1"], ["--nx", "1"]),
        (["portrait", "--kind", "4d"], ["--kind", "4d", "slices"]),
        (["portrait", "--omega-deg", "200"], ["omega", "equilibrium"]),
    ],
)
def test_bad_parameters_one_line_exit_2(argv, words, capsys, tmp_path):
    if argv[0] in ("map", "portrait"):
        argv = argv + ["--out", str(tmp_path / "o")]
    status, out, err = run(["analyze", *argv], capsys)
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("platoon: error: ")
    for w in words:
        assert w in lines[0]
    assert not (tmp_path / "o").exists()  # raised before any work


def test_error_via_subprocess_has_no_traceback():
    p = subprocess.run([sys.executable, "-m", "platoon", "analyze", "equilibrium", "--r-d", "-5"],
                       capture_output=True, text=True)
    assert p.returncode == 2
    assert p.stderr.strip() == "platoon: error: --r-d must be a finite number > 0 m, got -5.0"
    assert "Traceback" not in p.stderr


def test_map_writes_netcdf_and_png(capsys, tmp_path):
    xr = pytest.importorskip("xarray")
    status, out, err = run(["analyze", "map", "--x", "k_target", "--x-range", "0.5", "4",
                            "--nx", "4", "--y", "omega_deg", "--y-range", "0", "6", "--ny", "3",
                            "--out", str(tmp_path)], capsys)
    assert status == 0, err
    nc = tmp_path / "stability_map_k_target_omega.nc"
    png = tmp_path / "stability_map_k_target_omega.png"
    assert nc.exists() and png.stat().st_size > 1000
    da = xr.open_dataarray(nc)
    assert da.dims == ("k_target", "omega")
    assert_allclose(da["omega"].values, np.radians([0.0, 3.0, 6.0]), rtol=1e-12, atol=1e-15)
    assert_allclose(da["k_target"].values, np.linspace(0.5, 4, 4), rtol=1e-12, atol=0)
    assert da.attrs["lateral"] == "sine" and da.attrs["v_m_per_s"] == 30.0
    # Each cell is the spectral abscissa of the equilibrium computed directly.
    from analysis.relative import RelativeModel

    for i, kt in enumerate(da["k_target"].values):
        for j, om in enumerate(da["omega"].values):
            try:
                ref = RelativeModel(k_target=kt).equilibrium(v=30.0, r_d=50.0, omega=om)
                assert_allclose(da.values[i, j], ref.spectral_abscissa, rtol=1e-6, atol=1e-9)
            except ValueError:
                assert np.isnan(da.values[i, j])
    da.close()
    assert "12 points" in out


@pytest.mark.slow
def test_portrait_writes_png(capsys, tmp_path):
    target = tmp_path / "fig" / "p.png"
    status, out, err = run(["analyze", "portrait", "--kind", "slices", "--t-final", "20",
                            "--out", str(target)], capsys)
    assert status == 0, err
    assert target.stat().st_size > 1000
    assert "6 of 6 trajectories converged" in out
    status, out, _ = run(["analyze", "portrait", "--kind", "3d", "--t-final", "5",
                          "--out", str(tmp_path / "d")], capsys)
    assert status == 0 and (tmp_path / "d" / "phase_portrait.png").exists()
