"""The paper's Eq. 17-19 against the toolkit's derivation."""
import json

import numpy as np
import pytest
from numpy.testing import assert_allclose

from analysis.paper import _symbols, check_paper_equations, paper_A, paper_eigenvalues
from analysis.relative import RelativeModel


@pytest.fixture(scope="module")
def check():
    return check_paper_equations()


def test_equations_match(check):
    assert set(check.equations) == {"17", "18", "19"}
    for e in check.equations.values():
        assert e.matches, (e.equation, e.difference)
        assert e.statement and e.conditions
    assert check.all_match
    assert "det(A - sI)" in check.sign_convention
    json.dumps(check.to_dict())


def test_lambda_eq_and_eigenvalues(check):
    assert_allclose(check.omega_for_lambda_eq, 2 * 30 * np.sin(np.deg2rad(15)) / 50, rtol=1e-14, atol=0)
    assert_allclose(np.rad2deg(check.omega_for_lambda_eq), 17.8, rtol=0, atol=0.05)
    assert check.all_negative and np.all(check.eigenvalues.real < 0)
    # oracle: numpy eigenvalues of the printed Eq. 17 matrix
    v, r, lam, *_ = _symbols()
    A = np.array(paper_A().subs({v: 30.0, r: 50.0, lam: np.deg2rad(15.0)}), dtype=float)
    e = np.linalg.eigvals(A)
    assert_allclose(np.sort_complex(paper_eigenvalues()), np.sort_complex(e), rtol=1e-10, atol=1e-12)
    assert_allclose(np.sort_complex(check.eigenvalues_toolkit), np.sort_complex(e), rtol=1e-9, atol=1e-12)
    assert "K_A - K_T = 2" in check.statements[0]


def test_symmetric_equilibrium_only_for_gain_difference_two():
    kw = dict(v=30.0, r_d=50.0, omega=0.3)
    for kt, ka, symmetric in [(2.0, 4.0, True), (1.0, 3.0, True), (2.0, 5.0, False), (3.0, 4.0, False)]:
        eq = RelativeModel(kt, ka).equilibrium(**kw)
        is_sym = abs(eq.state[2] - 50.0) < 1e-9 and abs(eq.state[0] + eq.state[1]) < 1e-9
        assert is_sym == symmetric
    eq = RelativeModel(2.0, 4.0, "small_angle").equilibrium(**kw)
    assert abs(eq.state[2] - 50.0) > 1e-6


def test_paper_eigenvalues_bad_input():
    with pytest.raises(ValueError, match="r_d"):
        paper_eigenvalues(r_d=0.0)
