"""Compiled map kernels (analysis.map_kernels) against the array expressions they replace."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from analysis import map_kernels
from analysis import stability as sm

pytestmark = pytest.mark.skipif(not map_kernels.available(), reason="numba not importable")


def _numpy_newton(c, u, steps):
    p, dp, st = np.empty_like(u), np.empty_like(u), np.empty_like(u)
    for _ in range(steps):
        sm._horner_into(c, u, p, dp)
        np.divide(p, dp, out=st)
        u -= st
    return np.abs(st)


@pytest.mark.parametrize("degree", [3, 5])
def test_newton_steps_equal_horner_passes(rng, degree):
    shape = (37, 53)
    # Coefficients in the broadcast shapes the map uses: rows, columns, scalars, full.
    c = [1.0, rng.normal(size=(shape[0], 1)), rng.normal(size=(1, shape[1])),
         rng.normal(size=shape), -0.5, rng.normal(size=shape)][:degree + 1]
    u0 = 1.0 + 0.1 * rng.normal(size=shape)
    u_ref, u_new = u0.copy(), u0.copy()
    st_ref = _numpy_newton(c, u_ref, 3)
    st_new = map_kernels.newton_steps(c, u_new, 3)
    assert_allclose(u_new, u_ref, rtol=1e-13, atol=1e-13, equal_nan=True)
    assert_allclose(st_new, st_ref, rtol=1e-12, atol=1e-13, equal_nan=True)
    flat = u0.reshape(-1).copy()  # flat columns too
    map_kernels.newton_steps([np.broadcast_to(x, shape).reshape(-1) for x in c], flat, 3)
    assert_allclose(flat.reshape(shape), u_ref, rtol=1e-13, atol=1e-13, equal_nan=True)


def test_cubic_abscissa_kernel_equals_expressions(rng):
    n = 4000
    # Both branches (one real root / three real roots), exact multiple roots, a zero
    # polynomial (p = q = 0), huge and NaN coefficients.
    roots = rng.normal(size=(n, 3))
    roots[: n // 4, 1] = roots[: n // 4, 0]  # double roots
    roots[n // 4: n // 2, 1:] = roots[n // 4: n // 2, :1]  # triple roots
    a2 = -roots.sum(axis=1)
    a1 = roots[:, 0] * roots[:, 1] + roots[:, 0] * roots[:, 2] + roots[:, 1] * roots[:, 2]
    a0 = -roots.prod(axis=1)
    cpx = rng.normal(size=(n, 3))  # random cubics: mostly a complex pair
    a2 = np.concatenate([a2, cpx[:, 0], [0.0, 1e150, np.nan]])
    a1 = np.concatenate([a1, cpx[:, 1], [0.0, 1.0, 1.0]])
    a0 = np.concatenate([a0, cpx[:, 2], [0.0, 1.0, 1.0]])
    top_ref, near_ref = sm._cubic_abscissa_numpy(a2, a1, a0)
    top, near = map_kernels.cubic_abscissa(a2, a1, a0, sm._NEAR)
    assert_allclose(top, top_ref, rtol=1e-12, atol=1e-12, equal_nan=True)
    assert np.array_equal(near, near_ref)
    # The public result on the random cubics (simple, well-separated roots) against
    # companion eigenvalues (multiple roots are held to the reference in
    # test_stability_degenerate.py).
    got = sm._cubic_abscissa(cpx[:, 0], cpx[:, 1], cpx[:, 2])
    comp = np.array([np.roots([1.0, x, y, z]).real.max() for x, y, z in cpx])
    assert_allclose(got, comp, rtol=1e-9, atol=1e-9)


def test_map_identical_with_and_without_kernels(monkeypatch):
    from analysis.relative import RelativeModel

    grid = {"k_target": np.linspace(-2, 6, 41), "k_attacker": np.linspace(0.0, 8, 37)}
    for velocity in ("downstream", "upstream"):
        model = RelativeModel(lateral="sine", velocity=velocity)
        kw = dict(v=30.0, r_d=50.0, omega=np.deg2rad(3.0))
        monkeypatch.setattr(sm, "USE_KERNELS", False)
        ref = sm.stability_map(model, grid, **kw).values
        monkeypatch.setattr(sm, "USE_KERNELS", True)
        new = sm.stability_map(model, grid, **kw).values
        assert np.array_equal(np.isnan(new), np.isnan(ref))
        assert_allclose(new, ref, rtol=0, atol=1e-12 * 30.0 / 50.0, equal_nan=True)
