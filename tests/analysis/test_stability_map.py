"""Fast stability map vs the reference, vs per-point equilibria, and input validation."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from analysis.relative import RelativeModel
from analysis.stability_map import cubic_roots, equilibrium_map, stability_map, stability_map_reference

VARIANTS = [(lat, vel) for lat in ("sine", "small_angle") for vel in ("downstream", "upstream")]


@pytest.mark.parametrize("lateral,velocity", VARIANTS)
def test_fast_matches_reference(lateral, velocity):
    m = RelativeModel(lateral=lateral, velocity=velocity)
    grid = {"k_target": np.linspace(-3, 6, 19), "k_attacker": np.linspace(-3, 8, 17)}
    kw = dict(v=30.0, r_d=50.0, omega=np.deg2rad(20.0))
    a = stability_map(m, grid, **kw)
    b = stability_map_reference(m, grid, **kw)
    assert a.name == "spectral_abscissa" and a.attrs["units"] == "1/s"
    assert a.dims == ("k_target", "k_attacker") and a.shape == (19, 17)
    assert a.attrs["lateral"] == lateral and a.attrs["omega"] == kw["omega"]
    np.testing.assert_array_equal(np.isnan(a.values), np.isnan(b.values))
    assert np.isnan(a.values).any() and np.isfinite(a.values).any()
    assert_allclose(a.values, b.values, rtol=1e-9, atol=1e-10 * 30 / 50, equal_nan=True)
    np.testing.assert_array_equal(a.stable.values, a.values < 0)


@pytest.mark.parametrize("lateral,velocity", VARIANTS)
def test_map_matches_equilibrium(lateral, velocity):
    grid = {"omega": np.deg2rad([-10.0, 3.0, 25.0]), "k_attacker": np.array([3.0, 4.0, 6.0])}
    da = stability_map(RelativeModel(lateral=lateral, velocity=velocity), grid, v=30.0, r_d=50.0, k_target=2.5)
    for i, om in enumerate(grid["omega"]):
        for j, ka in enumerate(grid["k_attacker"]):
            eq = RelativeModel(2.5, ka, lateral, velocity).equilibrium(v=30.0, r_d=50.0, omega=om)
            assert_allclose(da.values[i, j], eq.spectral_abscissa, rtol=1e-9, atol=1e-12)


def test_nan_for_too_tight_turn_and_dataset():
    m = RelativeModel()
    crit = m.critical_turn_rate(v=30.0, r_d=50.0)
    grid = {"omega": np.array([0.5 * crit, 0.9 * crit, 1.1 * crit, 2.0 * crit]), "v": np.array([30.0])}
    da = stability_map(m, grid, r_d=50.0)
    assert np.isfinite(da.values[:2]).all() and np.isnan(da.values[2:]).all()
    ds = equilibrium_map(m, {"k_target": [2.0], "k_attacker": [4.0]}, v=30.0, r_d=50.0, omega=np.deg2rad(3))
    assert_allclose(ds.rho.values, 50.0, rtol=1e-12, atol=1e-12)
    assert_allclose(np.rad2deg(ds.lambda_prev.values), 2.5008, rtol=0, atol=1e-4)
    e = RelativeModel().equilibrium(v=30.0, r_d=50.0, omega=np.deg2rad(3)).eigenvalues
    got = ds.eigenvalue_real.values[0, 0] + 1j * ds.eigenvalue_imag.values[0, 0]
    assert_allclose(got, e, rtol=1e-9, atol=1e-12)


def test_cubic_roots_vs_eigvals(rng):
    r = rng.normal(size=(2000, 3)) * rng.uniform(0.1, 3, size=(2000, 1))
    comp = rng.normal(size=(2000, 2))
    roots = np.stack([r[:, 0] + 0j, comp[:, 0] + 1j * comp[:, 1], comp[:, 0] - 1j * comp[:, 1]], axis=1)
    roots[:1000] = r[:1000]  # half with three real roots
    c = np.array([np.real(np.poly(x)) for x in roots])
    got = cubic_roots(c[:, 1], c[:, 2], c[:, 3])
    ref = np.linalg.eigvals(np.array([[[-a, -b, -d], [1, 0, 0], [0, 1, 0]] for _, a, b, d in c]))
    ref = np.take_along_axis(ref, np.argsort(-ref.real, axis=1), axis=1)
    assert_allclose(got.real.max(axis=1), ref.real.max(axis=1), rtol=1e-7, atol=1e-7)
    assert_allclose(np.sort(got.real, axis=1), np.sort(ref.real, axis=1), rtol=1e-6, atol=1e-6)


def test_bad_grid():
    m = RelativeModel()
    with pytest.raises(ValueError, match="accepted names"):
        stability_map(m, {"k_target": [1.0], "gain": [1.0]}, v=30.0, r_d=50.0, omega=0.0)
    with pytest.raises(ValueError, match="omega is required"):
        stability_map(m, {"k_target": [1.0], "k_attacker": [1.0]}, v=30.0, r_d=50.0)
    with pytest.raises(ValueError, match="exactly two"):
        stability_map(m, {"k_target": [1.0]}, v=30.0, r_d=50.0, omega=0.0)
    with pytest.raises(TypeError, match="RelativeModel"):
        stability_map("sine", {"k_target": [1.0], "k_attacker": [1.0]}, v=30.0, r_d=50.0, omega=0.0)
