"""Stability section of ``platoon reproduce`` (Sec. 3.2 Eq. 16-19, Sec. 4.1 Fig. 11)."""
import json

import numpy as np
import pytest
from numpy.testing import assert_allclose

from platoon.reproduce import VERDICTS, reproduce

# Every test reads the quick section, run once for the module (tens of seconds).
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    claims = reproduce(out, sections=["stability"], quick=True, progress=False)
    return out, {c.where: c for c in claims}


def test_rows_and_figures(run):
    out, rows = run
    assert set(rows) == {"Sec. 3.2, Eq. 19", "Sec. 4.1, Fig. 11", "Sec. 3.2, Eq. 17",
                         "Sec. 3.2, Eq. 18", "Sec. 3.2, Eq. 19 (polynomial)", "Sec. 3.2, Eq. 16"}
    for c in rows.values():
        assert c.verdict in VERDICTS and c.verdict != "error", c.toolkit
        if c.figure:
            assert (out / c.figure).stat().st_size > 5000
    for name in ("fig11_phase_portrait.png", "stability_map_gains.png", "eigenvalues.png"):
        assert (out / name).exists()
    table = json.loads((out / "claims.json").read_text())
    assert len(table["claims"]) == 6
    assert "Sec. 4.1, Fig. 11" in (out / "claims.md").read_text()


def test_eq19_eigenvalues_against_printed_matrix(run):
    _, rows = run
    c = rows["Sec. 3.2, Eq. 19"]
    # Oracle: numpy eigenvalues of Eq. 18 typed here, v_d = 30, r_d = 50, lambda_eq = 15 deg.
    lam, v, r = np.radians(15.0), 30.0, 50.0
    a, b = v * np.cos(lam), v * np.sin(lam)
    A = np.array([[-a / r, a / r, b / r**2], [-3 * a / r, -3 * a / r, b / r**2], [-b, -b, -a / r]])
    ref = np.sort_complex(np.linalg.eigvals(A))
    ours = np.sort_complex([complex(*p) for p in c.values["eigenvalues_toolkit"]])
    paper = np.sort_complex([complex(*p) for p in c.values["eigenvalues_paper_eq19"]])
    assert_allclose(ours, ref, rtol=1e-9, atol=1e-12)
    assert_allclose(paper, ref, rtol=1e-9, atol=1e-12)
    assert np.all(ref.real < 0) and c.verdict == "reproduced"
    assert_allclose(c.values["equilibrium_state"], [lam, -lam, r], rtol=1e-9, atol=1e-10)
    assert_allclose(c.values["omega_rad_s"], 2 * v * np.sin(lam) / r, rtol=1e-12, atol=0)


def test_fig11_equilibrium_and_convergence(run):
    _, rows = run
    c = rows["Sec. 4.1, Fig. 11"]
    lam = np.arcsin(np.radians(3.0) * 50.0 / 60.0)
    assert_allclose(c.values["equilibrium_state"], [lam, -lam, 50.0], rtol=1e-9, atol=1e-10)
    assert len(c.values["final_distances"]) == 6 and all(c.values["converged"])
    assert max(c.values["final_distances"]) < 1e-4
    assert c.verdict == "reproduced" and "2.5008 deg" in c.toolkit


def test_printed_equations_and_symmetric_equilibrium(run):
    _, rows = run
    for key in ("Sec. 3.2, Eq. 17", "Sec. 3.2, Eq. 18", "Sec. 3.2, Eq. 19 (polynomial)"):
        assert rows[key].values["matches"] is True and rows[key].verdict == "reproduced"
    c = rows["Sec. 3.2, Eq. 16"]
    probes = c.values["probes"]
    for key, d in probes.items():
        kt, ka = map(float, key.split(","))
        if ka - kt == 2:
            assert_allclose([d["rho_minus_r_d_m"], d["lambda_sum_rad"]], 0.0, rtol=0, atol=1e-6)
        else:
            assert abs(d["rho_minus_r_d_m"]) > 1e-3
    assert c.values["positive_gains_all_stable"] is True
    assert 0.0 < c.values["fraction_stable"] < 1.0
    # Small-angle law: not symmetric, rho != r_d.
    s = c.values["small_angle_state"]
    assert abs(s[0] + s[1]) > 1e-6 and abs(s[2] - 50.0) > 1e-6
