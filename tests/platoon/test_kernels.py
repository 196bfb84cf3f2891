"""The compiled small-estimator update (platoon.kernels) against the numpy path and DenseEKF."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from platoon import ekf as ekf_mod
from platoon.ekf import CentralizedEKF, CovarianceError, DenseEKF
from platoon.loader import load_functions
from platoon.sensors import Measurements, SensorNoise, find_radar_pairs, simulate_measurements

FNS = load_functions()
Q = dict(q_v=0.25, q_omega=0.0065**2)
P0 = np.diag([4.0, 4.0, 1.0, np.deg2rad(2.0) ** 2])
TOL = dict(rtol=1e-9, atol=1e-9)


def _scene(rng, B, n):
    """Platoon lines with holes (inactive slots)."""
    x = np.zeros((B, n, 4))
    # Within a few hundred metres of the origin: the invariant kind's information form loses
    # digits with |p|^2 (the heading error moves a far-off position), in every implementation.
    x[..., 0] = -40.0 * np.arange(n) + 25.0 * (np.arange(B) % 8)[:, None]
    x[..., 1] = rng.normal(0, 3, (B, n))
    x[..., 2] = 300 + rng.normal(0, 2, (B, n))
    x[..., 3] = rng.normal(0, 0.2, (B, n))
    active = np.ones((B, n), bool)
    active[::3, -1] = False
    if B > 1:
        active[1, 1] = False  # a hole in the middle
    return x, active


def _measurements(rng, x, active, bad_gps=True):
    """GPS on each leader (the last one far outside the gate if ``bad_gps``), altimeters, radar."""
    B, n = active.shape
    xm = x
    gps = np.zeros((B, n), bool)
    gps[:, 0] = True
    pairs = find_radar_pairs(xm, active, 90.0, "all")
    m = simulate_measurements(xm, active, SensorNoise(), rng, gps_mask=gps, radar_pairs=pairs)
    if bad_gps:
        m.gps_y[-1, :2] += 500.0  # far outside the gate
    return m


def _filters(x0, active, kind, prediction, form="information"):
    P = np.broadcast_to(P0, x0.shape[:2] + (4, 4))
    kw = dict(**Q, active=active, functions=FNS, kind=kind, prediction=prediction)
    fast = CentralizedEKF(x0, P, **kw, form=form)
    ref = CentralizedEKF(x0, P, **kw, form=form)
    ref._kernels = False  # the batched numpy path
    dense = DenseEKF(x0, P, **kw)
    return fast, ref, dense


@pytest.mark.parametrize("prediction", ["exact", "euler"])
@pytest.mark.parametrize("kind", ["ekf", "oc-ekf", "invariant"])
@pytest.mark.parametrize("B, n", [(1, 6), (300, 5), (2, 18)])
def test_kernels_match_numpy_path_and_dense(rng, kind, prediction, B, n):
    # (2, 18): 72 states, above the small-estimator kernels: the compiled gate and row
    # scatter with LAPACK (CentralizedEKF._update_information_large).
    x, active = _scene(rng, B, n)
    x0 = x + rng.normal(0, 1, x.shape) * [2, 2, 1, 0.03] * active[..., None]
    fast, ref, dense = _filters(x0, active, kind, prediction)
    assert fast._small_kernels() is (4 * n <= ekf_mod._DENSE_ROWS_MAX_STATES)
    assert fast._gate_kernels() and not ref._gate_kernels() and not ref._small_kernels()
    u = np.zeros((B, n, 2))
    u[..., 0], u[..., 1] = 30.0, 0.03
    for step in range(3):
        x = x.copy()
        x[..., 0] += 30 * np.cos(x[..., 3])
        x[..., 1] += 30 * np.sin(x[..., 3])
        x[..., 3] += 0.03
        meas = _measurements(rng, x, active, bad_gps=step == 1)
        for f in (fast, ref, dense):
            f.predict(u, 1.0, 5)
            # Slots 0 and 1 of estimator 0 estimated 0.1 mm apart: their radar rows are dropped.
            xh = f.x.copy()
            xh[0, 1, :2] = xh[0, 0, :2] + 1e-4
            f.x = xh
        a, r, d = fast.update(meas), ref.update(meas), dense.update(meas)
        assert a.form == r.form == "information"
        assert a.dropped[0] >= 1 and a.dropped_rows["radar"].any()
        if step == 1:
            assert a.gated["gps"][-1] == 1
        for other in (r, d):
            np.testing.assert_array_equal(a.dof, other.dof)
            np.testing.assert_array_equal(a.gated_rows["gps"], other.gated_rows["gps"])
            assert_allclose(a.nis, other.nis, **TOL)
            assert_allclose(a.loglik, other.loglik, **TOL)
            for k in ("gps", "alt", "radar"):
                assert_allclose(a.measurement_nis[k], other.measurement_nis[k], **TOL)
        for other in (ref, dense):
            assert_allclose(fast.x, other.x, **TOL)
            assert_allclose(fast.P, other.P, rtol=1e-9, atol=1e-9 * np.abs(other.P).max())
    # Inactive slots keep the unit block, uncorrelated.
    Pi = fast._P.reshape(B, n, 4, n, 4)
    for b, s in zip(*np.nonzero(~active)):
        assert_allclose(Pi[b, s, :, s], np.eye(4), rtol=0, atol=0)
        assert not np.delete(Pi[b, s], s, axis=1).any()


def _spd(rng, B, N):
    A = rng.normal(size=(B, N, N))
    return A @ A.transpose(0, 2, 1) / N + np.eye(N)


def test_information_update_against_closed_form(rng):
    # (P^-1 + C^T R^-1 C)^-1, its correction, NIS and log det S straight from dense matrices;
    # estimator 1 has an inactive slot correlated with the rest (kept in the factorization).
    from platoon.kernels import information_update

    B, n, m = 3, 3, 14
    N = 4 * n
    P = _spd(rng, B, N)
    active = np.ones((B, n), bool)
    active[0, 2] = active[1, 0] = False
    P[0, 8:, :] = P[0, :, 8:] = 0.0
    P[0, 8:, 8:] = np.eye(4)
    b = np.sort(rng.integers(0, B, m))
    a1 = rng.integers(0, n, m)
    a2 = (a1 + rng.integers(0, 2, m)) % n
    a1[b == 0] %= 2
    a2[b == 0] %= 2
    H1, H2 = rng.normal(size=(m, 4)), rng.normal(size=(m, 4))
    H2[a2 == a1] = 0.0
    nu, var = rng.normal(size=m), rng.uniform(0.5, 2.0, m)
    valid = rng.uniform(size=m) > 0.2
    rows = (b, a1, a2, H1, H2, nu, var, valid)
    Pn, dx, nis, logdet = information_update(P, active, *rows)
    assert_closed_form(P, rows, (Pn, dx, nis, logdet))
    assert_allclose(Pn, Pn.transpose(0, 2, 1), rtol=0, atol=0)


def assert_closed_form(P, rows, got):
    """The update of every estimator against the covariance form on dense matrices.

    ``P - K S K^T``, ``K nu``, ``nu^T S^-1 nu`` and ``log det S`` with ``S = C P C^T + R``, at 1e-9.
    """
    b, a1, a2, H1, H2, nu, var, valid = rows
    Pn, dx, nis, logdet = got
    B, N = P.shape[:2]
    for e in range(B):
        r = np.flatnonzero((b == e) & valid)
        C = np.zeros((r.size, N))
        for row, i in enumerate(r):
            C[row, 4 * a1[i]:4 * a1[i] + 4] += H1[i]
            C[row, 4 * a2[i]:4 * a2[i] + 4] += H2[i]
        S = C @ P[e] @ C.T + np.diag(var[r])
        K = P[e] @ C.T @ np.linalg.inv(S)
        assert_allclose(Pn[e], P[e] - K @ S @ K.T, rtol=1e-9, atol=1e-11)
        assert_allclose(dx[e], K @ nu[r], rtol=1e-9, atol=1e-11)
        assert_allclose(nis[e], nu[r] @ np.linalg.solve(S, nu[r]), rtol=1e-9, atol=1e-11)
        assert_allclose(logdet[e], np.linalg.slogdet(S)[1], rtol=1e-9, atol=1e-11)


def test_not_positive_definite_raises_as_numpy(rng):
    from platoon.kernels import information_update

    B, n = 4, 3
    P = _spd(rng, B, 4 * n)
    P[2, 5, 5] = -1.0  # indefinite
    rows = dict(b=np.array([0, 2]), a1=np.array([0, 1]), a2=np.array([0, 1]), H1=np.ones((2, 4)),
                H2=np.zeros((2, 4)), nu=np.ones(2), var=np.ones(2), valid=np.ones(2, bool))
    with pytest.raises(np.linalg.LinAlgError, match="P of estimator 2"):
        information_update(P, np.ones((B, n), bool), **rows)
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(P)
    # A negative weight makes P^-1 + J indefinite with P positive definite.
    P[2] = np.eye(4 * n)
    rows["var"] = np.array([1.0, -0.5])
    with pytest.raises(np.linalg.LinAlgError, match="estimator 2"):
        information_update(P, np.ones((B, n), bool), **rows)


@pytest.mark.parametrize("use_kernels", [True, False])
def test_lost_definiteness_same_exception_both_paths(rng, monkeypatch, use_kernels):
    # An indefinite covariance at an update: LinAlgError in the information form, and the
    # auto form's fallback to the covariance form ends in CovarianceError, on both paths.
    monkeypatch.setattr(ekf_mod, "_USE_KERNELS", use_kernels)
    x, active = _scene(rng, 2, 4)
    meas = _measurements(rng, x, active, bad_gps=False)
    for form, exc in (("information", np.linalg.LinAlgError), ("auto", CovarianceError)):
        f = CentralizedEKF(x, np.broadcast_to(P0, (2, 4, 4, 4)), **Q, active=active, functions=FNS,
                           form=form, kind="ekf", gate_probability="off")
        assert f._small_kernels() is use_kernels
        P = f._P.copy()
        P[0, 6, 6] = -0.5  # the altitude of slot 1: indefinite, every marginal S still regular
        f._P = P
        with pytest.raises(exc):
            f.update(meas)


def _row_arrays(m):
    return (np.empty(m, np.int64), np.empty(m, np.int64), np.empty(m, np.int64), np.empty((m, 4)),
            np.empty((m, 4)), np.empty(m), np.empty(m), np.empty(m, bool))


def test_gate_rows_matches_numpy(rng):
    # Rows in the filter's coordinates, marginal NIS, the gate and the flattened rows against the
    # numpy gate (with and without the invariant kind's T, one- and two-slot measurements).
    from platoon.kernels import gate_rows

    B, n, M, k = 5, 4, 40, 3
    N = 4 * n
    P = _spd(rng, B, N)
    T = rng.normal(size=(B, n, 4, 4))
    b, a1 = rng.integers(0, B, M), rng.integers(0, n, M)
    a2 = (a1 + 1 + rng.integers(0, n - 1, M)) % n
    H1, H2 = rng.normal(size=(M, k, 4)), rng.normal(size=(M, k, 4))
    nu, var = rng.normal(size=(M, k)), np.array([1.0, 0.1, 0.01])
    valid = rng.uniform(size=M) > 0.1
    P4 = P.reshape(B, n, 4, n, 4)
    for TT, HH2 in ((T, H2), (None, H2), (T, None), (None, None)):
        G1, G2, nis = CentralizedEKF._marginal_gate_numpy(P4, TT, b, a1, a2, H1, HH2, nu, var)
        threshold = float(np.median(nis))
        out = _row_arrays(M * k)
        got, gated = gate_rows(P, TT, b, a1, a2, H1, HH2, nu, var, valid, threshold, out)
        assert_allclose(got, np.where(valid, nis, np.nan), rtol=1e-10, atol=1e-12)
        np.testing.assert_array_equal(gated, valid & (nis > threshold))
        assert gated.any() and (valid & ~gated).any()
        rb, ra1, ra2, rH1, rH2, rnu, rvar, rvalid = out
        for got_col, want in ((rb, b), (ra1, a1), (ra2, a2), (rvalid, valid & ~gated)):
            np.testing.assert_array_equal(got_col, np.repeat(want, k))
        assert_allclose(rH1, G1.reshape(-1, 4), rtol=1e-10, atol=1e-12)
        assert_allclose(rH2, np.zeros((M * k, 4)) if G2 is None else G2.reshape(-1, 4), rtol=1e-10, atol=1e-12)
        assert_allclose(rnu, nu.ravel(), rtol=0, atol=0)
        assert_allclose(rvar, np.tile(var, M), rtol=0, atol=0)
        _, ungated = gate_rows(P, TT, b, a1, a2, H1, HH2, nu, var, valid, None, out)
        assert not ungated.any()
        np.testing.assert_array_equal(out[-1], np.repeat(valid, k))
    P[:] = 0.0
    with pytest.raises(np.linalg.LinAlgError, match="singular"):
        gate_rows(P, None, b, a1, a2, H1, H2, nu, np.zeros(k), valid, None, _row_arrays(M * k))


def test_kernels_for_small_estimators_only():
    for B, n, want in ((1, 3, True), (40, 16, True), (2, 17, False)):
        f = CentralizedEKF(np.zeros((B, n, 4)), np.broadcast_to(P0, (B, n, 4, 4)), **Q, functions=FNS)
        assert f._small_kernels() is want, (B, n)
    dense = DenseEKF(np.zeros((3, 2, 4)), np.broadcast_to(P0, (3, 2, 4, 4)), **Q, functions=FNS)
    assert not dense._small_kernels()


def test_an_estimator_does_not_depend_on_its_batch(rng):
    # Estimators 2..4 of a batch of 6 updated alone give the same numbers, bit for bit (a
    # sharded fleet equals the unsharded one).
    x, active = _scene(rng, 6, 5)
    meas = _measurements(rng, x, active)
    P = np.broadcast_to(P0, (6, 5, 4, 4))
    full = CentralizedEKF(x, P, **Q, active=active, functions=FNS, form="information")
    part = CentralizedEKF(x[2:5], P[2:5], **Q, active=active[2:5], functions=FNS, form="information")
    sub = {}
    for kind in ("gps", "alt", "radar"):
        keep = (getattr(meas, kind + "_b") >= 2) & (getattr(meas, kind + "_b") < 5)
        for f in [f for f in ("b", "agent", "i", "j", "y") if hasattr(meas, f"{kind}_{f}")]:
            v = getattr(meas, f"{kind}_{f}")[keep]
            sub[f"{kind}_{f}"] = v - 2 if f == "b" else v
    a, b = full.update(meas), part.update(type(meas)(**sub))
    np.testing.assert_array_equal(full.x[2:5], part.x)
    np.testing.assert_array_equal(full._P[2:5], part._P)
    np.testing.assert_array_equal(a.nis[2:5], b.nis)


def test_threads_give_the_same_numbers(rng, monkeypatch):
    # The estimators are independent: spread over two threads, each gets the same operations.
    from platoon import kernels

    B, n, m = 40, 3, 200
    P = _spd(rng, B, 4 * n)
    b = rng.integers(0, B, m)
    a1 = rng.integers(0, n, m)
    a2 = (a1 + 1) % n
    rows = (b, a1, a2, rng.normal(size=(m, 4)), rng.normal(size=(m, 4)), rng.normal(size=m),
            rng.uniform(0.5, 2, m), np.ones(m, bool))
    monkeypatch.setenv("PLATOON_KERNEL_THREADS", "1")
    one = kernels.information_update(P, np.ones((B, n), bool), *rows)
    monkeypatch.setenv("PLATOON_KERNEL_THREADS", "2")
    assert kernels.threads() == min(2, kernels.nb.config.NUMBA_NUM_THREADS)
    two = kernels.information_update(P, np.ones((B, n), bool), *rows)
    for x, y in zip(one, two):
        np.testing.assert_array_equal(x, y)
    monkeypatch.setenv("PLATOON_KERNEL_THREADS", "two")
    with pytest.raises(ValueError, match="PLATOON_KERNEL_THREADS"):
        kernels.threads()


def test_without_numba_the_numpy_path(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "platoon.kernels", None)  # import fails as without numba
    monkeypatch.setattr(ekf_mod, "_KERNELS_IMPORTED", [])
    f = CentralizedEKF(np.zeros((2, 2, 4)), np.broadcast_to(P0, (2, 2, 4, 4)), **Q, functions=FNS)
    with pytest.warns(RuntimeWarning, match="numba is not available"):
        assert not f._small_kernels()


def _gate_oracle(P, T, b, a1, a2, H1, H2, y, yh, var, angles, pair, min_range, threshold):
    """Dense per-measurement reference of gate_measurements: C = [H1 T_i, H2 T_j], S = C P C^T + R."""
    from analysis.angles import wrap_angle

    M, k, _ = H1.shape
    N = P.shape[1]
    nu = y - yh
    nu[:, angles] = wrap_angle(nu[:, angles])
    fine = np.ones(M, bool)
    if pair is not None:
        xi, xj, Hc = pair
        fine = (np.hypot(xj[:, 0] - xi[:, 0], xj[:, 1] - xi[:, 1]) >= min_range) & np.isfinite(H1).all(axis=(1, 2)) \
            & np.isfinite(Hc).all(axis=(1, 2)) & np.isfinite(yh).all(axis=1)
    shown = np.where(fine[:, None], nu, np.nan)
    nu[~fine] = 0.0
    G1, G2, nis = np.zeros((M, k, 4)), np.zeros((M, k, 4)), np.empty(M)
    for r in range(M):
        C = np.zeros((k, N))
        if fine[r]:
            G1[r] = H1[r] if T is None else H1[r] @ T[b[r], a1[r]]
            C[:, 4 * a1[r]:4 * a1[r] + 4] = G1[r]
            if H2 is not None:
                G2[r] = H2[r] if T is None else H2[r] @ T[b[r], a2[r]]
                C[:, 4 * a2[r]:4 * a2[r] + 4] += G2[r]
        S = C @ P[b[r]] @ C.T + np.diag(var)
        nis[r] = nu[r] @ np.linalg.solve(S, nu[r])
    nis = np.where(fine, nis, np.nan)
    gated = fine & ~(nis <= threshold) if threshold is not None else np.zeros(M, bool)
    return nu, shown, fine, G1, G2, nis, gated


@pytest.mark.parametrize("k", [1, 2, 3])
@pytest.mark.parametrize("two", [True, False])
@pytest.mark.parametrize("invariant", [True, False])
@pytest.mark.parametrize("gate", [True, False])
def test_gate_measurements_against_dense(rng, k, two, invariant, gate):
    # Innovations with wrapped angles, dropped measurements (too close, a NaN Jacobian, an
    # infinite prediction, a NaN Jacobian of the unused second slot), the gate, the rows and the
    # per-estimator counts against a dense computation per measurement.
    from platoon.kernels import gate_measurements

    B, n, M = 6, 4, 80
    P = _spd(rng, B, 4 * n)
    T = rng.normal(size=(B, n, 4, 4)) if invariant else None
    b = np.sort(rng.integers(0, B, M))
    a1 = rng.integers(0, n, M)
    a2 = (a1 + 1 + rng.integers(0, n - 1, M)) % n
    H1, Hj = rng.normal(size=(M, k, 4)), rng.normal(size=(M, k, 4))
    var = rng.uniform(0.05, 2.0, k)
    angles = np.arange(k) >= 1
    yh = rng.normal(size=(M, k))
    y = yh + rng.normal(size=(M, k)) * np.sqrt(var) * 2
    y[::4, angles] += 2 * np.pi * rng.integers(-3, 4, (len(y[::4]), angles.sum()))  # angles to wrap
    y[1::4, angles] = np.pi  # on the edge: pi stays pi
    xi, xj = rng.normal(0, 50, (M, 4)), rng.normal(0, 50, (M, 4))
    xj[3, :2] = xi[3, :2] + 1e-4  # closer than min_range
    H1[5, 0, 2] = np.nan
    yh[7, -1] = np.inf
    Hj[9, k - 1, 0] = np.nan  # the other slot's (or a landmark's) Jacobian
    H2 = Hj if two else None
    threshold = 0.5 * k if gate else None
    pair = (xi, xj, Hj)
    want_nu, want_shown, fine, G1, G2, want_nis, want_gated = _gate_oracle(
        P, T, b, a1, a2, H1.copy(), H2, y, yh, var, angles, pair, 1e-3, threshold)
    assert not fine[[3, 5, 7, 9]].any() and fine.sum() == M - 4
    out = _row_arrays(M * k)
    got = gate_measurements(P, T, b, a1, a2, H1, H2, y, yh, var, threshold, out, angles=angles, pair=pair,
                            min_range=1e-3)
    np.testing.assert_array_equal(got.dropped, ~fine)
    np.testing.assert_array_equal(got.gated, want_gated)
    assert_allclose(got.nis, want_nis, rtol=1e-10, atol=1e-12)
    assert_allclose(got.innovation, want_shown, rtol=0, atol=0)
    if gate:
        assert want_gated.any() and (fine & ~want_gated).any()
    used = fine & ~want_gated
    rb, ra1, ra2, rH1, rH2, rnu, rvar, rvalid = out
    for col, want in ((rb, b), (ra1, a1), (ra2, a2), (rvalid, used)):
        np.testing.assert_array_equal(col, np.repeat(want, k))
    assert_allclose(rH1, G1.reshape(-1, 4), rtol=1e-12, atol=1e-14)
    assert_allclose(rH2, G2.reshape(-1, 4), rtol=1e-12, atol=1e-14)
    assert_allclose(rnu, want_nu.ravel(), rtol=0, atol=0)
    assert_allclose(rvar, np.tile(var, M), rtol=0, atol=0)
    np.testing.assert_array_equal(got.used, np.bincount(b[used], minlength=B))
    np.testing.assert_array_equal(got.gated_count, np.bincount(b[want_gated], minlength=B))
    np.testing.assert_array_equal(got.dropped_count, np.bincount(b[~fine], minlength=B))
    assert_allclose(got.nis_sum, np.bincount(b[used], weights=want_nis[used], minlength=B), rtol=1e-10, atol=1e-12)
    # Without the check nothing is dropped and the innovation is y - y_hat, wrapped.
    finite = fine | np.isin(np.arange(M), [3])
    sel = np.flatnonzero(finite)
    plain = gate_measurements(P, T, b[sel], a1[sel], a2[sel], H1[sel], None if H2 is None else H2[sel], y[sel],
                              yh[sel], var, None, _row_arrays(sel.size * k), angles=angles)
    assert not plain.dropped.any() and not plain.gated.any()
    from analysis.angles import wrap_angle

    nu = y[sel] - yh[sel]
    nu[:, angles] = wrap_angle(nu[:, angles])
    assert_allclose(plain.innovation, nu, rtol=0, atol=0)
    assert (np.abs(plain.innovation[:, angles]) <= np.pi).all()


@pytest.mark.parametrize("k", [1, 2, 3])
def test_gate_singular_and_indefinite_S(rng, k):
    # An exactly singular S raises as numpy.linalg.solve does; an indefinite but regular S (a
    # covariance that lost its definiteness) gives the NIS of the elimination, as numpy.
    from platoon.kernels import gate_rows

    B, n, M = 2, 2, 6
    H1 = np.zeros((M, k, 4))
    H1[:, :, 0] = 1.0  # every row the same: rank one
    nu = rng.normal(size=(M, k))
    P = np.broadcast_to(np.eye(4 * n), (B, 4 * n, 4 * n)).copy()
    b, a = np.zeros(M, np.int64), np.zeros(M, np.int64)
    valid = np.ones(M, bool)
    if k > 1:
        with pytest.raises(np.linalg.LinAlgError, match="measurement 0 is singular"):
            gate_rows(P, None, b, a, a, H1, None, nu, np.zeros(k), valid, None, _row_arrays(M * k))
    P[0, 0, 0] = -1.0  # S = -1 on the first row's diagonal, and - 1 + var
    for var in (np.full(k, 1.0), np.full(k, 0.5)):
        if k == 1 and var[0] == 1.0:
            with pytest.raises(np.linalg.LinAlgError, match="singular"):
                gate_rows(P, None, b, a, a, H1, None, nu, var, valid, None, _row_arrays(M * k))
            continue
        nis, _ = gate_rows(P, None, b, a, a, H1, None, nu, var, valid, None, _row_arrays(M * k))
        S = -np.ones((k, k)) + np.diag(var)
        assert_allclose(nis, np.einsum("mi,mi->m", nu, np.linalg.solve(S, nu.T).T), rtol=1e-12, atol=1e-12)


def test_row_buffers_recycled_only_after_an_update(rng):
    # The compiled gate writes an update's rows into the buffers of the previous update: what an
    # update returned, and rows taken outside an update, are not touched by the next updates.
    x, active = _scene(rng, 4, 5)
    f = CentralizedEKF(x, np.broadcast_to(P0, (4, 5, 4, 4)), **Q, active=active, functions=FNS)
    meas = [_measurements(rng, x, active, bad_gps=False) for _ in range(3)]
    rows = f._rows(meas[0])
    kept = [np.copy(getattr(rows, c)) for c in ("b", "H1", "nu", "valid")]
    info = f.update(meas[0])
    assert f._spare is not None and f._spare is not rows.buffers
    spare = dict(f._spare)
    assert {"rows", "x_radar_i", "radar_jacobian"} <= spare.keys()
    seen = {k: np.copy(v) for k, v in info.innovation.items()}
    nis = {k: np.copy(v) for k, v in info.measurement_nis.items()}
    for m in meas[1:]:
        f.update(m)
    for key in ("rows", "x_radar_i", "radar_jacobian"):
        assert f._spare[key][0] is spare[key][0]  # reused, not reallocated
    for c, want in zip(("b", "H1", "nu", "valid"), kept):
        np.testing.assert_array_equal(getattr(rows, c), want)
    for k in seen:
        np.testing.assert_array_equal(info.innovation[k], seen[k])
        np.testing.assert_array_equal(info.measurement_nis[k], nis[k])


def test_gather_and_active_as_numpy(rng):
    from platoon.kernels import all_active, gather_slots

    x = rng.normal(size=(7, 5, 4))
    active = rng.uniform(size=(7, 5)) > 0.3
    b, a = rng.integers(0, 7, 50), rng.integers(0, 5, 50)
    np.testing.assert_array_equal(gather_slots(x, b, a), x[b, a])
    assert all_active(active, b, a) is bool(active[b, a].all()) is False
    on = active[b, a]
    assert all_active(active, b[on], a[on]) is True
    assert gather_slots(x, b[:0], a[:0]).shape == (0, 4) and all_active(active, b[:0], a[:0])


@pytest.mark.parametrize("use_kernels", [True, False])
def test_measurement_indices_checked_on_both_paths(rng, monkeypatch, use_kernels):
    monkeypatch.setattr(ekf_mod, "_USE_KERNELS", use_kernels)
    x, active = _scene(rng, 3, 4)  # slot 3 of estimator 0 inactive
    f = CentralizedEKF(x, np.broadcast_to(P0, (3, 4, 4, 4)), **Q, active=active, functions=FNS)
    assert f._gate_kernels() is use_kernels
    one = np.ones(1, np.int64)
    bad = {
        "inactive slot": Measurements(radar_b=0 * one, radar_i=0 * one, radar_j=3 * one, radar_y=np.ones((1, 3))),
        r"alt_b must be in \[0, 3\)": Measurements(alt_b=3 * one, alt_agent=0 * one, alt_y=np.ones(1)),
        r"slot 4 outside \[0, 4\)": Measurements(alt_b=0 * one, alt_agent=4 * one, alt_y=np.ones(1)),
    }
    for message, meas in bad.items():
        with pytest.raises(ValueError, match=message):
            f.update(meas)
