"""Fast stability map vs the reference, vs per-point equilibria, tiling/threads, the numeric
kernels (certification, Newton, cubic) against independent oracles, and input validation."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

import analysis.stability as sm
from analysis.relative import RelativeModel
from analysis.stability import cubic_roots, equilibrium_map, stability_map, stability_map_reference

VARIANTS = [(lat, vel) for lat in ("sine", "small_angle") for vel in ("downstream", "upstream")]
SCALE = 30.0 / 50.0  # eigenvalue scale v / r_d (1/s)


def _same_map(a, b, rtol=1e-9, atol=1e-10 * SCALE):
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    assert_allclose(a, b, rtol=rtol, atol=atol, equal_nan=True)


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
    assert a.attrs["method"] == "fast" and b.attrs["method"] == "reference"
    assert np.isnan(a.values).any() and np.isfinite(a.values).any()
    _same_map(a.values, b.values)
    np.testing.assert_array_equal(a.stable.values, a.values < 0)
    if lateral == "sine":  # the NaN region is reached through the companion-matrix fallback
        assert a.attrs["fallback_points"] > 0


# the other axis pairs: v / r_d and w = omega r_d / v are broadcast (n, 1) x (1, m) in the tiles
PAIRS = [
    ({"v": np.linspace(5.0, 60.0, 13), "r_d": np.linspace(5.0, 200.0, 11)}, dict(omega=np.deg2rad(10.0))),
    ({"omega": np.deg2rad(np.linspace(-40.0, 40.0, 15)), "k_attacker": np.linspace(-3.0, 10.0, 12)},
     dict(v=30.0, r_d=50.0, k_target=2.0)),
    ({"r_d": np.linspace(5.0, 200.0, 12), "k_target": np.linspace(-2.0, 8.0, 14)},
     dict(v=25.0, omega=np.deg2rad(-7.0), k_attacker=3.0)),
]


@pytest.mark.parametrize("velocity", ["downstream", "upstream"])
@pytest.mark.parametrize("grid,kw", PAIRS, ids=["v-r_d", "omega-k_attacker", "r_d-k_target"])
def test_sine_axis_pairs_match_reference(velocity, grid, kw):
    m = RelativeModel(lateral="sine", velocity=velocity)
    a = stability_map(m, grid, **kw)
    b = stability_map_reference(m, grid, **kw)
    assert a.dims == tuple(grid)
    _same_map(a.values, b.values)
    assert np.isfinite(a.values).any()


@pytest.mark.parametrize("lateral,velocity", VARIANTS)
def test_map_matches_equilibrium(lateral, velocity):
    grid = {"omega": np.deg2rad([-10.0, 3.0, 25.0]), "k_attacker": np.array([3.0, 4.0, 6.0])}
    da = stability_map(RelativeModel(lateral=lateral, velocity=velocity), grid, v=30.0, r_d=50.0, k_target=2.5)
    for i, om in enumerate(grid["omega"]):
        for j, ka in enumerate(grid["k_attacker"]):
            eq = RelativeModel(2.5, ka, lateral, velocity).equilibrium(v=30.0, r_d=50.0, omega=om)
            assert_allclose(da.values[i, j], eq.spectral_abscissa, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("lateral,velocity",
                         [("sine", "downstream"), ("sine", "upstream"), ("small_angle", "upstream")])
def test_equilibrium_map_matches_reference_states_and_eigenvalues(lateral, velocity):
    m = RelativeModel(lateral=lateral, velocity=velocity)
    grid = {"k_target": np.linspace(-2, 6, 9), "k_attacker": np.linspace(-2, 8, 8)}
    kw = dict(v=30.0, r_d=50.0, omega=np.deg2rad(15.0))
    ds = equilibrium_map(m, grid, **kw)
    *_, sa, eig, x = sm._evaluate_reference(m, grid, {**kw, "k_target": None, "k_attacker": None})
    eig, x = eig.reshape(9, 8, 3), x.reshape(9, 8, 3)
    got = np.stack([ds.lambda_prev.values, ds.lambda_k.values, ds.rho.values], axis=-1)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(x))
    assert_allclose(got, x, rtol=1e-9, atol=1e-10)
    e = ds.eigenvalue_real.values + 1j * ds.eigenvalue_imag.values
    ok = np.isfinite(x[..., 0])
    assert ok.any() and (~ok).any()
    # the multiset of eigenvalues (order of a complex pair may differ): compare sorted
    key = lambda z: np.sort_complex(np.round(z, 9))  # noqa: E731
    assert_allclose(key(e[ok]), key(eig[ok]), rtol=1e-8, atol=1e-9)
    assert_allclose(ds.spectral_abscissa.values, sa.reshape(9, 8), rtol=1e-9, atol=1e-10 * SCALE, equal_nan=True)


@pytest.mark.parametrize("chunk,threads", [(7, 1), (7, 2), (40, 2), (10_000, 1)])
def test_tiling_and_threads_do_not_change_the_result(monkeypatch, chunk, threads):
    m = RelativeModel()
    grid = {"k_target": np.linspace(-3, 6, 23), "k_attacker": np.linspace(-3, 8, 31)}
    kw = dict(v=30.0, r_d=50.0, omega=np.deg2rad(20.0))
    ref = stability_map_reference(m, grid, **kw).values
    base = stability_map(m, grid, **kw)
    monkeypatch.setattr(sm, "CHUNK", chunk)  # 7 < m: column tiles; 40: two rows per tile
    monkeypatch.setattr(sm, "THREADS", threads)
    got = stability_map(m, grid, **kw)
    _same_map(got.values, base.values, rtol=1e-12, atol=1e-14)
    _same_map(got.values, ref)
    assert got.attrs["fallback_points"] == base.attrs["fallback_points"]
    ds = equilibrium_map(m, grid, **kw)
    _same_map(ds.spectral_abscissa.values, ref)


def test_tiles_cover_grid_once():
    for shape, chunk in [((5, 3), 4), ((2, 10), 4), ((1, 1), 16), ((7, 9), 1000)]:
        hits = np.zeros(shape, dtype=int)
        for rows, cols in sm._tiles(shape, chunk):
            hits[rows, cols] += 1
            assert hits[rows, cols].size <= max(chunk, shape[1])
        np.testing.assert_array_equal(hits, 1)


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


def _random_cubics(rng, n=2000):
    r = rng.normal(size=(n, 3)) * rng.uniform(0.1, 3, size=(n, 1))
    comp = rng.normal(size=(n, 2))
    roots = np.stack([r[:, 0] + 0j, comp[:, 0] + 1j * comp[:, 1], comp[:, 0] - 1j * comp[:, 1]], axis=1)
    roots[: n // 2] = r[: n // 2]  # half with three real roots
    c = np.array([np.real(np.poly(x)) for x in roots])
    ref = np.linalg.eigvals(np.array([[[-a, -b, -d], [1, 0, 0], [0, 1, 0]] for _, a, b, d in c]))
    return c, np.take_along_axis(ref, np.argsort(-ref.real, axis=1), axis=1)


def test_cubic_roots_vs_eigvals(rng):
    c, ref = _random_cubics(rng)
    got = cubic_roots(c[:, 1], c[:, 2], c[:, 3])
    assert got.shape == (2000, 3)
    assert_allclose(got.real.max(axis=1), ref.real.max(axis=1), rtol=1e-7, atol=1e-7)
    assert_allclose(np.sort(got.real, axis=1), np.sort(ref.real, axis=1), rtol=1e-6, atol=1e-6)
    assert_allclose(np.sort(np.abs(got.imag), axis=1), np.sort(np.abs(ref.imag), axis=1), rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match="1-D"):
        cubic_roots(np.ones((2, 2)), np.ones((2, 2)), np.ones((2, 2)))


@pytest.mark.parametrize("subset", [slice(0, 2000), slice(0, 1000), slice(1000, 2000), slice(0, 1300),
                                    slice(700, 2000)])
def test_cubic_abscissa_vs_eigvals(rng, subset):
    # all three-real, all one-real and both mixtures (each branch of the closed form)
    c, ref = _random_cubics(rng)
    c, ref = c[subset], ref[subset]
    got = sm._cubic_abscissa(c[:, 1].reshape(-1, 1), c[:, 2].reshape(-1, 1), c[:, 3].reshape(-1, 1))
    assert got.shape == (c.shape[0], 1)
    assert_allclose(got[:, 0], ref.real.max(axis=1), rtol=1e-7, atol=1e-7)


def test_newton_and_certification_vs_numpy_roots(rng):
    # cubics a (u - r0)(u - r1)(u - r2) with real or complex roots around 1
    n = 3000
    r0 = 1.0 + rng.normal(scale=0.3, size=n)
    re, dl = 1.0 + rng.normal(scale=0.5, size=n), np.abs(rng.normal(scale=0.3, size=n))
    pair = rng.uniform(size=n) < 0.5  # roots re +- i dl, else re +- dl
    a = rng.uniform(0.5, 2.0, size=n) * rng.choice([-1.0, 1.0], size=n)
    # a (u - r0)(u^2 - 2 re u + re^2 +- dl^2)
    q1, q2 = -2.0 * re, re**2 + np.where(pair, 1.0, -1.0) * dl**2
    c = [a, a * (q1 - r0), a * (q2 - r0 * q1), -a * r0 * q2]
    im = np.where(pair, dl, 0.0)
    re = re + np.where(pair, 0.0, dl)
    u, conv = sm._newton_from_one([x.reshape(-1, 1) for x in c], (n, 1))
    u, conv = u[:, 0], conv[:, 0]
    assert conv.mean() > 0.9
    roots = np.stack([r0 + 0j, re + 1j * im, np.where(pair, re - 1j * im, re - 2 * dl + 0j)], axis=1)
    dist = np.abs(roots - 1.0)
    # a converged Newton root is one of the roots (to rounding where the roots are simple;
    # near a double or triple root only to eps^(1/2) or eps^(1/3))
    nearest = np.min(np.abs(roots - u[:, None]), axis=1)
    sep = np.min(np.abs(roots[:, [0, 0, 1]] - roots[:, [1, 2, 2]]), axis=1)
    simple = conv & (sep > 1e-2)
    assert simple.sum() > 0.5 * n
    assert_allclose(nearest[simple], 0.0, rtol=0, atol=1e-10)
    assert_allclose(nearest[conv], 0.0, rtol=0, atol=1e-4)
    cert = sm._certify_closest(c, u)
    closest = np.argmin(dist, axis=1)
    gap = np.sort(dist, axis=1)
    is_closest = np.abs(roots[np.arange(n), closest] - u) < 1e-8
    clear = gap[:, 1] - gap[:, 0] > 1e-6
    # certified => it is the closest root (no false positives); and the bound does certify
    # the clearly closest roots often
    assert not np.any(cert & conv & ~is_closest)
    assert (cert & conv & is_closest & clear).sum() > 0.2 * n
    # a real root that is not the closest is never certified
    far_real = (closest != 0) & clear
    assert far_real.sum() > 0.2 * n
    assert not sm._certify_closest(c, np.where(far_real, r0, 1.0))[far_real].any()


def test_certify_linear_and_degenerate():
    # P(u) = 2 (u - 3): the only root is trivially the closest
    assert sm._certify_closest([np.array([2.0]), np.array([-6.0])], np.array([3.0])).all()
    # P(u) = (u - 1.5)(u - 0.5): equidistant roots are not strictly closest
    c = [np.array([1.0]), np.array([-2.0]), np.array([0.75])]
    assert not sm._certify_closest(c, np.array([1.5])).any()
    # P(u) = (u - 1.1)(u - 3): 1.1 is certified, 3 is not
    c = [np.ones(2), np.full(2, -4.1), np.full(2, 3.3)]
    np.testing.assert_array_equal(sm._certify_closest(c, np.array([1.1, 3.0])), [True, False])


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
    with pytest.raises(ValueError, match="on the grid"):
        stability_map(m, {"k_target": [1.0], "k_attacker": [1.0]}, v=30.0, r_d=50.0, omega=0.0, k_target=2.0)
    with pytest.raises(ValueError, match=r"grid\['v'\] must be finite and in \[1e-06, 1e\+06\] m/s"):
        stability_map(m, {"v": [0.0, 30.0], "k_attacker": [1.0]}, r_d=50.0, omega=0.0)
    with pytest.raises(ValueError, match="1-D"):
        stability_map(m, {"k_target": [[1.0]], "k_attacker": [1.0]}, v=30.0, r_d=50.0, omega=0.0)
    with pytest.raises(ValueError, match="finite"):
        stability_map(m, {"k_target": [np.nan], "k_attacker": [1.0]}, v=30.0, r_d=50.0, omega=0.0)
    with pytest.raises(TypeError, match=r"grid\['k_target'\] must be a real number"):
        stability_map(m, {"k_target": ["a"], "k_attacker": [1.0]}, v=30.0, r_d=50.0, omega=0.0)
    with pytest.raises(TypeError, match="real number"):
        stability_map(m, {"k_target": [1.0], "k_attacker": [1.0]}, v=True, r_d=50.0, omega=0.0)
    with pytest.raises(ValueError, match="r_d must be finite and in"):
        stability_map(m, {"k_target": [1.0], "k_attacker": [1.0]}, v=30.0, r_d=-1.0, omega=0.0)
    with pytest.raises(ValueError, match="accepted names"):
        stability_map_reference(m, {"k_target": [1.0], "gain": [1.0]}, v=30.0, r_d=50.0, omega=0.0)


def test_package_attribute_is_the_function_on_every_call():
    import subprocess
    import sys

    code = ("import analysis, numpy as np\n"
            "g = {'k_target': [1.0, 2.0], 'k_attacker': [3.0, 4.0]}\n"
            "a = analysis.stability_map(analysis.RelativeModel(), g, v=30.0, r_d=50.0, omega=0.0)\n"
            "b = analysis.stability_map(analysis.RelativeModel(), g, v=30.0, r_d=50.0, omega=0.0)\n"
            "from analysis import stability_map, spectral_abscissa\n"
            "assert callable(stability_map) and callable(spectral_abscissa)\n"
            "assert stability_map is analysis.stability.stability_map\n"
            "print(float(abs(a - b).max()))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert float(out.stdout) == 0.0


@pytest.mark.parametrize("lateral,velocity", VARIANTS)
def test_spectral_abscissa_pointwise_matches_equilibrium(rng, lateral, velocity):
    n = 12
    kt = rng.uniform(0.5, 5.0, n)
    ka = kt + rng.uniform(0.5, 4.0, n)
    v = rng.uniform(5.0, 60.0, n)
    r_d = rng.uniform(10.0, 150.0, n)
    omega = rng.uniform(-0.3, 0.3, n) * v / r_d  # |w| = |omega r_d / v| <= 0.3
    m = RelativeModel(lateral=lateral, velocity=velocity)
    got = sm.spectral_abscissa(m, v=v, r_d=r_d, omega=omega, k_target=kt, k_attacker=ka)
    assert got.shape == (n,)
    want = [np.max(RelativeModel(kt[i], ka[i], lateral, velocity).equilibrium(
        v=v[i], r_d=r_d[i], omega=omega[i]).eigenvalues.real) for i in range(n)]
    assert_allclose(got, want, rtol=1e-9, atol=1e-10 * np.max(v / r_d))


def test_spectral_abscissa_broadcasts_and_uses_model_gains():
    m = RelativeModel()
    om = np.deg2rad(np.array([0.0, 3.0, 10.0]))
    got = sm.spectral_abscissa(m, v=np.array([[20.0], [30.0]]), r_d=50.0, omega=om)
    assert got.shape == (2, 3)
    ref = stability_map_reference(m, {"v": [20.0, 30.0], "omega": om}, r_d=50.0)
    _same_map(got, ref.values)
    assert np.ndim(sm.spectral_abscissa(m, v=30.0, r_d=50.0, omega=0.0)) == 0
    with pytest.raises(ValueError, match="broadcast"):
        sm.spectral_abscissa(m, v=[1.0, 2.0], r_d=[1.0, 2.0, 3.0], omega=0.0)


def test_halley_first_step_vs_polynomial_derivatives(rng):
    # cubic and quintic coefficients in mixed broadcast shapes, as in the tiles: (n, 1), (1, m),
    # scalar; oracle: Halley's step from u = 1 with numpy.polyval of the derivatives, Newton's
    # where |L| > 1/2
    n, m = 7, 9
    for deg in (3, 5):
        shapes = [(n, 1), (1, m), (), (n, 1), (1, m), ()][: deg + 1]
        c = [rng.normal(size=s) if s else float(rng.normal()) for s in shapes]
        full = np.stack([np.broadcast_to(x, (n, m)).ravel() for x in c], axis=1)
        P = np.array([np.polyval(row, 1.0) for row in full])
        dP = np.array([np.polyval(np.polyder(row), 1.0) for row in full])
        ddP = np.array([np.polyval(np.polyder(row, 2), 1.0) for row in full])
        L = P * ddP / (2 * dP**2)
        want = np.where(np.abs(L) <= 0.5, 1.0 - (P / dP) / (1.0 - L), 1.0 - P / dP)
        assert (np.abs(L) <= 0.5).any() and (np.abs(L) > 0.5).any()
        got = sm._halley_from_one(c, (n, m))
        assert got.shape == (n, m)
        assert_allclose(got.ravel(), want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_cubic_abscissa_near_double_roots(sign):
    # nearly double roots (gap 2^-20 ~ 1e-6 of the scale: flagged near, too far apart to be
    # merged), the largest pair or the smallest pair, real or complex (imaginary part 2^-20);
    # dyadic roots so that the coefficients are exact: the oracle is the exact largest root
    d = 2.0**-20
    cases = []
    for a in (-1.5, -0.5, 0.25, 2.0):
        b = a - sign * 1.75
        cases += [(a, a + d, b), (a + d, a, b), (b, complex(a, d), complex(a, -d))]
    co = np.array([np.poly(np.array(r, dtype=complex)).real[1:] for r in cases])
    want = np.array([max(np.real(r)) for r in cases])
    got = sm._cubic_abscissa(*(co[:, k].copy() for k in range(3)))
    assert_allclose(got, want, rtol=1e-9, atol=1e-9)
