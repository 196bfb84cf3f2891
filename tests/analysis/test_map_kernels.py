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
    # the same operations, numpy's cbrt, arccos and cos: bit for bit
    np.testing.assert_array_equal(top, top_ref)
    assert np.array_equal(near, near_ref)
    for shape in ((31, 129), (4000,)):  # 2-d tiles, broadcast coefficients
        n = int(np.prod(shape))
        b2 = np.broadcast_to(a2[: shape[0]].reshape((-1,) + (1,) * (len(shape) - 1)), shape)
        b1, b0 = a1[:n].reshape(shape), a0[n: 2 * n].reshape(shape)
        ref = sm._cubic_abscissa_numpy(b2, b1, b0)
        got = map_kernels.cubic_abscissa(b2[..., :1] if len(shape) > 1 else b2, b1, b0, sm._NEAR)
        np.testing.assert_array_equal(got[0], ref[0])
        np.testing.assert_array_equal(got[1], ref[1])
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
        np.testing.assert_array_equal(new, ref)  # the same operations: bit for bit


def _adversarial_coeffs(rng, degree, shape):
    """Coefficients in the map's broadcast shapes, with zeros, NaN, inf and huge values."""
    n, m = shape
    row = rng.normal(size=(n, 1))
    col = rng.normal(size=(1, m))
    full = rng.normal(size=shape)
    row[:3] = [[0.0], [np.nan], [np.inf]]
    col[0, :4] = [0.0, -np.inf, 1e200, 1e-300]
    full[5, 5] = np.nan
    full[6, :] = 0.0
    c = [row, col, 0.75, full, np.asarray(-0.5), row * col][:degree + 1]
    c[-1] = c[-1] - sum(np.broadcast_to(x, shape)[7] for x in c)[None, :] * (np.arange(n) == 7)[:, None]
    return c  # row 7: P(1) = 0 exactly in most columns (the Halley step from a root)


@pytest.mark.parametrize("degree", [2, 3, 5])
@pytest.mark.parametrize("steps", [0, 1, 4])
def test_halley_newton_equals_reference(rng, degree, steps):
    shape = (23, 41)
    with np.errstate(all="ignore"):
        cases = [[1.0, rng.normal(size=(shape[0], 1)), rng.normal(size=(1, shape[1])),
                  rng.normal(size=shape), -0.5, rng.normal(size=shape)][:degree + 1],
                 _adversarial_coeffs(rng, degree, shape)]
        for c in cases:
            u_ref = sm._halley_from_one(c, shape)
            st_ref = _numpy_newton(c, u_ref, steps) if steps else np.full(shape, np.inf)
            u, st = map_kernels.halley_newton(c, shape, steps)
            # the same IEEE operations in the same order (no fastmath): bit for bit
            np.testing.assert_array_equal(u, u_ref)
            np.testing.assert_array_equal(st, st_ref)
            # flat columns (the deferred points' and spectral_abscissa's shape; other groups
            # of the Taylor sums, so their own reference)
            N = shape[0] * shape[1]
            cf = [np.broadcast_to(x, shape).reshape(-1) if np.ndim(x) else x for x in c]
            uf_ref = sm._halley_from_one(cf, (N,))
            stf_ref = _numpy_newton(cf, uf_ref, steps) if steps else np.full(N, np.inf)
            uf, stf = map_kernels.halley_newton(cf, (N,), steps)
            np.testing.assert_array_equal(uf, uf_ref)
            np.testing.assert_array_equal(stf, stf_ref)


def test_newton_from_one_identical_with_and_without_kernels(rng, monkeypatch):
    shape = (29, 31)
    for degree in (3, 5):
        with np.errstate(all="ignore"):
            c = _adversarial_coeffs(rng, degree, shape)
        monkeypatch.setattr(sm, "USE_KERNELS", False)
        u_ref, conv_ref = sm._newton_from_one(c, shape)
        monkeypatch.setattr(sm, "USE_KERNELS", True)
        u, conv = sm._newton_from_one(c, shape)
        np.testing.assert_array_equal(u, u_ref)
        np.testing.assert_array_equal(conv, conv_ref)


@pytest.mark.parametrize("degree", [2, 3, 5])
def test_certify_closest_equals_reference(rng, monkeypatch, degree):
    shape = (19, 43)
    with np.errstate(all="ignore"):
        for c in ([1.0, rng.normal(size=(shape[0], 1)), rng.normal(size=(1, shape[1])),
                   rng.normal(size=shape), -0.5, rng.normal(size=shape)][:degree + 1],
                  _adversarial_coeffs(rng, degree, shape)):
            u, _ = map_kernels.halley_newton(c, shape, 4)  # near roots: both verdicts occur
            r = np.where(rng.random(shape) < 0.3, rng.normal(size=shape), u)
            r[0, :3] = [np.nan, np.inf, 1.0]
            monkeypatch.setattr(sm, "USE_KERNELS", False)
            ref = sm._certify_closest(c, r)
            monkeypatch.setattr(sm, "USE_KERNELS", True)
            got = sm._certify_closest(c, r)
            assert got.dtype == bool and got.shape == shape
            np.testing.assert_array_equal(got, ref)
            assert 0 < ref.sum() < ref.size
            flat = map_kernels.certify_closest([np.broadcast_to(x, shape).reshape(-1) for x in c], r.reshape(-1))
            np.testing.assert_array_equal(flat.reshape(shape), ref)


def test_sine_geo_test_and_finish_equal_expressions(rng):
    shape = (17, 39)
    u = np.abs(rng.normal(size=shape)) + 0.1
    kt = rng.normal(size=(shape[0], 1)) * 3
    ka = rng.normal(size=(1, shape[1])) * 3
    w = 0.05
    den = ka + kt * u
    den[2, :5] = [0.0, -0.0, np.nan, np.inf, 1e-300]
    s2 = rng.normal(size=shape)
    s2[3, :4] = [np.nan, np.inf, -np.inf, 1.0]
    with np.errstate(all="ignore"):
        loss = (np.abs(kt) * u + np.abs(ka)) * np.abs(w)
        ref = (np.abs(den) * (1.0 + w * w) < loss) | ~np.isfinite(s2)
        for ww in (w, np.full((shape[0], 1), -w)):
            got = map_kernels.sine_geo_test(den, s2, u, kt, ka, ww)
            np.testing.assert_array_equal(got, ref)
    # validity, clipping and cosines
    s1 = rng.normal(size=shape)
    s1[0, :4] = [np.nan, 1 + 1e-12, -1 - 2e-12, np.inf]
    s2[4, :3] = [1 + 1e-12, 1 + 3e-12, -1.0]
    uu = u.copy()
    uu[1, :3] = [0.0, -1.0, np.nan]
    conv = rng.random(shape) < 0.9
    ok0 = rng.random(shape) < 0.9
    for need_c1 in (False, True):
        a, b, ok = s1.copy(), s2.copy(), ok0.copy()
        with np.errstate(all="ignore"):
            ok_ref = ok0 & conv & (uu > 0) & (np.abs(s1) <= 1 + 1e-12) & (np.abs(s2) <= 1 + 1e-12)
            a_ref, b_ref = np.clip(s1, -1, 1), np.clip(s2, -1, 1)
            c1, c2 = map_kernels.sine_finish(uu, conv, ok, a, b, need_c1)
            np.testing.assert_array_equal(ok, ok_ref)
            np.testing.assert_array_equal(b, b_ref)
            np.testing.assert_array_equal(c2, np.sqrt((1.0 - b_ref) * (1.0 + b_ref)))
            if need_c1:
                np.testing.assert_array_equal(a, a_ref)
                np.testing.assert_array_equal(c1, np.sqrt((1.0 - a_ref) * (1.0 + a_ref)))
            else:
                assert c1 is None
                np.testing.assert_array_equal(a, s1)


@pytest.mark.parametrize("velocity", ["downstream", "upstream"])
@pytest.mark.parametrize("full", [False, True])
def test_sine_tile_identical_with_and_without_kernels(monkeypatch, velocity, full):
    from analysis.relative import RelativeModel

    model = RelativeModel(lateral="sine", velocity=velocity)
    # gains across the stability boundary and a double root of the straight-flight quadratic
    # (k_a^2 = 4 (k_a + k_t)), turn rates of both signs, tiny and large
    kt = np.concatenate([np.linspace(-3, 8, 60), [0.0, -1.0, 8.0]])[:, None]
    ka = np.concatenate([np.linspace(-2, 9, 70), [4.0 + 4.0 * np.sqrt(2.0)]])[None, :]
    for om in (np.deg2rad(3.0), -np.deg2rad(40.0), 1e-7):
        P = {"v": 30.0, "r_d": 50.0, "omega": om, "k_target": kt, "k_attacker": ka}
        shape = (kt.shape[0], ka.shape[1])
        monkeypatch.setattr(sm, "USE_KERNELS", False)
        ref = sm._sine_tile(model, P, shape, full)
        monkeypatch.setattr(sm, "USE_KERNELS", True)
        got = sm._sine_tile(model, P, shape, full)
        np.testing.assert_array_equal(got[0], ref[0])  # bit for bit, NaN where deferred
        assert got[3] == ref[3]
        np.testing.assert_array_equal(got[4], ref[4])
        if full:
            np.testing.assert_array_equal(got[1], ref[1])
            np.testing.assert_array_equal(got[2], ref[2])
