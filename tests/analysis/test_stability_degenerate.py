"""Degenerate, repeated-root and boundary cases of the map, the equilibria and the verdict.

The lines are derived with SymPy from the model: at straight flight the characteristic
polynomial factors as ``(s + 1)(s^2 + K_A s + K_A + K_T)`` (units of ``v / r_d``), so its
repeated roots lie on the discriminant ``K_A^2 = 4 (K_A + K_T)`` and on the resultant with
``s + 1`` (``K_T = -1``), its stability boundaries on ``K_A = 0`` and ``K_A + K_T = 0``. Grids
with a step of 1/4 hit those lines exactly at many points.
"""
import numpy as np
import pytest
import sympy as sp
from numpy.testing import assert_allclose

from analysis.relative import RelativeModel, classify_abscissa
from analysis.stability import (
    equilibrium_map,
    spectral_abscissa,
    stability_map,
    stability_map_reference,
    stability_verdict,
)

VARIANTS = [(lat, vel) for lat in ("sine", "small_angle") for vel in ("downstream", "upstream")]
V, R_D = 30.0, 50.0
SCALE = V / R_D
KT = np.linspace(-6.0, 10.0, 65)  # step 1/4
KA = np.linspace(-3.0, 10.0, 53)


def _straight_char_poly(lateral, velocity):
    m = RelativeModel(lateral=lateral, velocity=velocity)
    x, P, f = m.sympy_rhs()
    J = f.jacobian(x).subs({x[0]: 0, x[1]: 0, x[2]: P["r_d"], P["omega"]: 0})
    s = sp.Symbol("s")
    return sp.factor(sp.expand((s * sp.eye(3) - J).det().subs({P["v"]: 1, P["r_d"]: 1}))), s, P


@pytest.mark.parametrize("lateral,velocity", VARIANTS)
def test_straight_flight_lines_are_where_the_derivation_says(lateral, velocity):
    poly, s, P = _straight_char_poly(lateral, velocity)
    kt, ka = P["k_target"], P["k_attacker"]
    assert sp.expand(poly - (s + 1) * (s**2 + ka * s + ka + kt)) == 0
    quad = s**2 + ka * s + ka + kt
    assert sp.expand(sp.discriminant(quad, s) - (ka**2 - 4 * (ka + kt))) == 0
    assert sp.factor(sp.resultant(quad, s + 1, s)) == kt + 1
    # the grid crosses every line, on grid points
    on_disc = np.isclose(KA[None, :] ** 2, 4 * (KA[None, :] + KT[:, None]), rtol=0, atol=1e-12)
    assert on_disc.sum() >= 10 and np.any(KT == -1.0) and np.any(KA == 0.0)
    assert np.isclose(KA[None, :] + KT[:, None], 0, atol=1e-12).sum() >= 10


@pytest.mark.parametrize("lateral,velocity", VARIANTS)
def test_straight_flight_map_exact_on_every_line(lateral, velocity):
    m = RelativeModel(lateral=lateral, velocity=velocity)
    grid = {"k_target": KT, "k_attacker": KA}
    fast = stability_map(m, grid, v=V, r_d=R_D, omega=0.0).values
    ref = stability_map_reference(m, grid, v=V, r_d=R_D, omega=0.0).values
    assert np.isfinite(fast).all()
    # oracle: the factored polynomial, roots of the quadratic in the exact real/complex form
    kt, ka = np.meshgrid(KT, KA, indexing="ij")
    disc = ka**2 / 4 - (ka + kt)
    top = np.where(disc >= 0, -ka / 2 + np.sqrt(np.abs(disc)), -ka / 2)
    want = SCALE * np.maximum(top, -1.0)
    assert_allclose(fast, want, rtol=1e-12, atol=1e-12 * SCALE)
    assert_allclose(fast, ref, rtol=1e-9, atol=1e-9 * SCALE)


def test_issue_repeated_root_and_degenerate_cells():
    m = RelativeModel()
    da = stability_map(m, {"k_target": [-1.0, 0.0, 5.25], "k_attacker": [4.06, 0.0, -3.0]}, v=V, r_d=R_D, omega=0.0)
    # (K_T, K_A) = (-1, 4.06): double root -1 (x v/r_d); (0, 0): double zero; (5.25, -3): double 1.5
    assert_allclose(da.values[0, 0], -0.6, rtol=1e-12, atol=1e-12)
    assert_allclose(da.values[1, 1], 0.0, rtol=0, atol=1e-15)
    assert_allclose(da.values[2, 2], 1.5 * SCALE, rtol=1e-12, atol=1e-12)
    for kt, ka, want in [(-1.0, 4.06, -0.6), (5.25, -3.0, 0.9)]:
        eq = RelativeModel(kt, ka).equilibrium(v=V, r_d=R_D, omega=0.0)
        assert_allclose(eq.spectral_abscissa, want, rtol=1e-12, atol=1e-12)
    ds = equilibrium_map(m, {"k_target": [-1.0, 0.0], "k_attacker": [4.06, 0.0]}, v=V, r_d=R_D, omega=0.0)
    assert_allclose(ds.rho.values, R_D, rtol=0, atol=0)
    assert_allclose(ds.eigenvalue_real.values[0, 0], [-0.6, -0.6, -3.06 * SCALE], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("lateral,velocity", VARIANTS)
@pytest.mark.parametrize("omega_deg", [-20.0, 3.0, 20.0])
def test_turning_map_matches_reference_across_lines(lateral, velocity, omega_deg):
    """Turning flight: the grid crosses K_A = 1 (where the linear solve for the sines is
    singular), K_A - K_T = 2 (the paper's symmetric equilibrium), the existence boundary and the
    stability boundary; every cell equals the reference."""
    m = RelativeModel(lateral=lateral, velocity=velocity)
    grid = {"k_target": KT, "k_attacker": KA}
    kw = dict(v=V, r_d=R_D, omega=np.deg2rad(omega_deg))
    fast = stability_map(m, grid, **kw).values
    ref = stability_map_reference(m, grid, **kw).values
    np.testing.assert_array_equal(np.isnan(fast), np.isnan(ref))
    assert_allclose(fast, ref, rtol=1e-9, atol=1e-9 * SCALE, equal_nan=True)
    finite = np.isfinite(fast)
    assert (fast[finite] < 0).any() and (fast[finite] > 0).any()
    if omega_deg == 20.0:
        assert (~finite).any()  # the existence boundary is on the grid


@pytest.mark.parametrize("velocity", ["downstream", "upstream"])
def test_omega_axis_through_zero(velocity):
    m = RelativeModel(velocity=velocity)
    grid = {"omega": np.deg2rad(np.linspace(-10.0, 10.0, 21)), "k_attacker": KA}
    fast = stability_map(m, grid, v=V, r_d=R_D).values
    ref = stability_map_reference(m, grid, v=V, r_d=R_D).values
    assert_allclose(fast, ref, rtol=1e-9, atol=1e-9 * SCALE, equal_nan=True)


@pytest.mark.parametrize("lateral", ["sine", "small_angle"])
@pytest.mark.parametrize("velocity", ["downstream", "upstream"])
@pytest.mark.parametrize("kt,ka", [(-1.0, 1.0), (0.0, 0.0), (2.0, 0.0), (-3.0, 3.0), (2.0, 4.0)])
def test_straight_flight_equilibrium_always_found(lateral, velocity, kt, ka):
    m = RelativeModel(k_target=kt, k_attacker=ka, lateral=lateral, velocity=velocity)
    eq = m.equilibrium(v=V, r_d=R_D, omega=0.0)
    assert_allclose(eq.state, [0.0, 0.0, R_D], rtol=0, atol=1e-12)
    assert eq.residual == 0.0
    assert_allclose(m.rhs(eq.state, v=V, r_d=R_D, omega=0.0), 0.0, rtol=0, atol=1e-15)


@pytest.mark.parametrize("velocity", ["downstream", "upstream"])
def test_special_gains_equilibrium_at_singular_linear_solve(velocity):
    """K_A = 1, K_T = -1: K_A + K_T u vanishes at u = 1, where the symmetric equilibrium
    [l, -l, r_d] with sin l = omega r_d / (2 v) lies (K_A - K_T = 2)."""
    m = RelativeModel(k_target=-1.0, k_attacker=1.0, velocity=velocity)
    om = np.deg2rad(3.0)
    eq = m.equilibrium(v=V, r_d=R_D, omega=om)
    lam = np.arcsin(om * R_D / (2 * V))
    assert_allclose(eq.state, [lam, -lam, R_D], rtol=1e-12, atol=1e-12)
    assert_allclose(m.rhs(eq.state, v=V, r_d=R_D, omega=om), 0.0, rtol=0, atol=1e-14)
    sa = spectral_abscissa(m, v=V, r_d=R_D, omega=om)
    assert_allclose(sa, eq.spectral_abscissa, rtol=1e-9, atol=1e-10)
    ref = stability_map_reference(m, {"k_target": [-1.0], "k_attacker": [1.0]}, v=V, r_d=R_D, omega=om)
    assert_allclose(ref.values[0, 0], eq.spectral_abscissa, rtol=1e-9, atol=1e-10)


def test_verdict_is_shared_and_tolerance_aware():
    # K_A = 0 at straight flight: eigenvalues +-0.85j and -0.6
    eq = RelativeModel(k_target=2.0, k_attacker=0.0).equilibrium(v=V, r_d=R_D, omega=0.0)
    assert_allclose(np.abs(eq.eigenvalues[:2].imag), np.sqrt(2.0) * SCALE, rtol=1e-12, atol=0)
    assert eq.verdict == "marginal" and eq.stable is False
    da = stability_map(RelativeModel(), {"k_target": [2.0], "k_attacker": [0.0, 4.0]}, v=V, r_d=R_D, omega=0.0)
    assert stability_verdict(da).values.tolist() == [["marginal", "stable"]]
    assert da.stable.values.tolist() == [[False, True]]
    assert stability_verdict(da).dims == da.dims
    assert classify_abscissa(np.nan, 1.0) == ""
    tol = 1e-7 * SCALE
    assert classify_abscissa([-2 * tol, -0.5 * tol, 0.5 * tol, 2 * tol], SCALE).tolist() == [
        "stable", "marginal", "marginal", "unstable"]
    # every cell of a map agrees with the equilibrium's verdict
    kt, ka = np.array([-1.0, 0.0, 2.0]), np.array([-1.0, 0.0, 1.0, 4.06])
    da = stability_map(RelativeModel(), {"k_target": kt, "k_attacker": ka}, v=V, r_d=R_D, omega=0.0)
    got = stability_verdict(da).values
    for i, a in enumerate(kt):
        for j, b in enumerate(ka):
            assert got[i, j] == RelativeModel(a, b).equilibrium(v=V, r_d=R_D, omega=0.0).verdict


BAD = [("v", 1e308), ("v", np.inf), ("v", np.nan), ("v", 0.0), ("v", -1.0), ("r_d", 1e300), ("r_d", 0.0),
       ("r_d", -5.0), ("r_d", np.nan), ("omega", np.inf), ("omega", 1e10)]


@pytest.mark.parametrize("name,value", BAD)
def test_extreme_values_name_the_parameter_everywhere(name, value):
    m = RelativeModel()
    kw = {"v": V, "r_d": R_D, "omega": 0.01, name: value}
    pattern = rf"^{name} must be finite and in \["
    with pytest.raises(ValueError, match=pattern):
        m.equilibrium(**kw)
    with pytest.raises(ValueError, match=pattern):
        m.equilibria(**kw)
    with pytest.raises(ValueError, match=pattern):
        spectral_abscissa(m, **kw)
    with pytest.raises(ValueError, match=pattern):
        stability_map(m, {"k_target": [1.0], "k_attacker": [2.0]}, **kw)
    with pytest.raises(ValueError, match=rf"grid\['{name}'\] must be finite and in \["):
        fixed = {k: x for k, x in kw.items() if k != name}
        other = "k_target"
        stability_map(m, {name: [1.0, value] if name != "omega" else [0.0, value], other: [1.0]}, **fixed)
    from analysis.portrait import find_phase_portrait

    with pytest.raises(ValueError, match=pattern):
        find_phase_portrait(m, **kw)


def test_extreme_gains_and_points():
    with pytest.raises(ValueError, match="k_target must be finite"):
        RelativeModel(k_target=1e300)
    with pytest.raises(ValueError, match="k_attacker must be finite"):
        spectral_abscissa(RelativeModel(), v=V, r_d=R_D, omega=0.0, k_attacker=[1.0, np.nan])
    with pytest.raises(TypeError, match="v must be"):
        spectral_abscissa(RelativeModel(), v="fast", r_d=R_D, omega=0.0)


def _multiple_root_cubics():
    cases = []
    for a in [-2.0, -1.0, -0.6, -0.25, 0.0, 0.5, 1.5, 3.0]:
        cases += [(a, a, b) for b in (-3.0, -1.0, -0.5, 0.0, 0.75, 2.0)]  # double roots
        cases.append((a, a, a))  # triple
        cases.append((-1.0, complex(a, 1.0), complex(a, -1.0)))
    # coefficients exact in binary (the roots are dyadic): the multiplicity survives rounding
    co = np.array([np.poly(np.array(r, dtype=complex)).real[1:] for r in cases])
    return cases, co


def test_closed_form_cubic_exact_at_multiple_roots():
    import analysis.stability as sm

    cases, co = _multiple_root_cubics()
    want = np.array([max(np.real(r)) for r in cases])
    got = sm._cubic_abscissa(*(co[:, k].copy() for k in range(3)))
    assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    roots = sm.cubic_roots(co[:, 0], co[:, 1], co[:, 2])
    want_all = np.array([np.sort_complex(np.array(r, dtype=complex))[::-1] for r in cases])
    assert_allclose(np.sort_complex(roots), np.sort_complex(want_all), rtol=1e-12, atol=1e-12)


def test_cluster_merge_recovers_a_jordan_block(rng):
    from analysis.relative import merge_clusters

    # eigvals of a defective 3x3 (Jordan block, eigenvalue -0.5, double) plus a simple -2
    A = np.array([[-0.5, 1.0, 0.0], [0.0, -0.5, 0.0], [0.0, 0.0, -2.0]])
    Q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    e = np.linalg.eigvals(Q @ A @ Q.T)
    e = e[np.argsort(-e.real)]
    assert np.max(np.abs(e[:2] + 0.5)) > 1e-12  # rounding splits the double eigenvalue
    got = merge_clusters(e)
    assert_allclose(got, [-0.5, -0.5, -2.0], rtol=1e-13, atol=1e-13)
    far = merge_clusters(np.array([-0.5 + 1e-3, -0.5 - 1e-3, -2.0]))
    assert_allclose(far, [-0.499, -0.501, -2.0], rtol=1e-15, atol=0)
