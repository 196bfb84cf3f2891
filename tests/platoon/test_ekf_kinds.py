"""Exact prediction, the estimator kinds and gating (issue 9 items 1-3), each against an oracle.

Oracles: a fine RK4 integration of Eq. 4 and of the covariance ODE, central differences, the
matrix exponential of se(2) (scipy), the nullspace of global translation and rotation, the
filter run on globally transformed data, and single-measurement updates (joint = marginal).
"""
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import expm

from platoon.ekf import KINDS, PREDICTIONS, CentralizedEKF, DenseEKF
from platoon.loader import load_functions
from platoon.sensors import (
    Measurements,
    SensorNoise,
    find_radar_pairs,
    simulate_measurements,
)

FNS = load_functions()
Q = dict(q_v=0.25, q_omega=0.0065**2)
QV = np.array([Q["q_v"], Q["q_omega"]])
P0 = np.diag([4.0, 4.0, 1.0, np.deg2rad(2.0) ** 2])


def _f(x, u):
    return np.array([u[0] * np.cos(x[3]), u[0] * np.sin(x[3]), 0.0, u[1]])


def _rk4(x, u, h, steps):
    x = np.array(x, float)
    d = h / steps
    for _ in range(steps):
        k1 = _f(x, u)
        k2 = _f(x + d / 2 * k1, u)
        k3 = _f(x + d / 2 * k2, u)
        k4 = _f(x + d * k3, u)
        x = x + d / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


# omega h: zero, tiny, both sides of the Taylor switch at 0.1, large.
CASES = [(30.0, 0.0, 0.1), (30.0, 1e-9, 0.1), (25.0, 0.0999, 1.0), (25.0, 0.1001, 1.0),
         (12.0, 0.5, 1.0), (-3.0, -2.0, 1.5)]


@pytest.mark.parametrize("v, omega, h", CASES)
def test_exact_motion_matches_fine_integration(v, omega, h):
    x = np.array([120.0, -40.0, 300.0, 2.3])
    u = np.array([v, omega])
    x_next, _, _ = FNS.motion_exact(x[None], u[None], np.array([h]), QV)
    assert_allclose(x_next[0], _rk4(x, u, h, 4000), rtol=1e-12, atol=1e-10)


@pytest.mark.parametrize("v, omega, h", CASES)
def test_exact_motion_jacobians_match_central_differences(v, omega, h):
    x = np.array([120.0, -40.0, 300.0, 2.3])
    u = np.array([v, omega])
    hh = np.array([h])
    Jx, Ju = FNS.motion_exact_jacobian(x[None], u[None], hh, QV)

    def diff(fun, z, eps):
        cols = []
        for k in range(z.size):
            e = np.zeros_like(z)
            e[k] = eps
            cols.append((fun(z + e) - fun(z - e)) / (2 * eps))
        return np.stack(cols, axis=-1)

    fx = diff(lambda z: FNS.motion_exact(z[None], u[None], hh, QV)[0][0], x, 1e-6)
    fu = diff(lambda z: FNS.motion_exact(x[None], z[None], hh, QV)[0][0], u, 1e-7)
    assert_allclose(Jx[0], fx, rtol=1e-7, atol=1e-7)
    assert_allclose(Ju[0], fu, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("v, omega, h", CASES)
def test_discretized_process_noise_matches_fine_integration(v, omega, h):
    """Q_d against RK4 of P' = A P + P A^T + G q G^T from 0 along the true trajectory, and the
    invariant Q_d against a fine Simpson rule of the integral of Ad G q G^T Ad^T."""
    x = np.array([120.0, -40.0, 300.0, 2.3])
    u = np.array([v, omega])
    _, qd, qi = FNS.motion_exact(x[None], u[None], np.array([h]), QV)
    steps = 2000
    d = h / steps
    q = np.diag(QV)

    def rhs(xs, P):
        A = np.zeros((4, 4))
        A[0, 3], A[1, 3] = -v * np.sin(xs[3]), v * np.cos(xs[3])
        G = np.array([[np.cos(xs[3]), 0], [np.sin(xs[3]), 0], [0, 0], [0, 1]])
        return A @ P + P @ A.T + G @ q @ G.T

    P = np.zeros((4, 4))
    xs = x.copy()
    for _ in range(steps):
        xm, xe = _rk4(xs, u, d / 2, 1), _rk4(xs, u, d, 1)
        k1 = rhs(xs, P)
        k2 = rhs(xm, P + d / 2 * k1)
        k3 = rhs(xm, P + d / 2 * k2)
        k4 = rhs(xe, P + d * k3)
        P = P + d / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        xs = xe
    assert_allclose(qd[0].reshape(4, 4), P, rtol=1e-9, atol=1e-10)

    s = np.linspace(0.0, h, 2 * steps + 1)
    w = np.full(s.size, 2.0)
    w[1::2] = 4.0
    w[0] = w[-1] = 1.0
    w *= (s[1] - s[0]) / 3
    acc = np.zeros((4, 4))
    xs = x.copy()
    prev = 0.0
    for sk, wk in zip(s, w):
        xs = _rk4(xs, u, sk - prev, 1) if sk > prev else xs
        prev = sk
        G = np.array([[np.cos(xs[3]), xs[1]], [np.sin(xs[3]), -xs[0]], [0, 0], [0, 1]])
        acc += wk * G @ q @ G.T
    assert_allclose(qi[0].reshape(4, 4), acc, rtol=1e-9, atol=1e-10)


def test_se2_retraction_is_the_group_exponential_and_its_jacobian(rng):
    x = np.array([[35.0, -12.0, 250.0, 0.7]])
    for d in (rng.normal(0, 1, 4), np.array([0.3, -0.2, 1.0, 1e-9]), np.array([0.0, 0.0, 0.0, 0.0])):
        (xn,) = FNS.se2_retract(x, d[None])
        xi = np.array([[0, -d[3], d[0]], [d[3], 0, d[1]], [0, 0, 0]])
        X = np.array([[np.cos(x[0, 3]), -np.sin(x[0, 3]), x[0, 0]],
                      [np.sin(x[0, 3]), np.cos(x[0, 3]), x[0, 1]], [0, 0, 1]])
        Xn = expm(xi) @ X
        assert_allclose(xn[0, :2], Xn[:2, 2], rtol=1e-12, atol=1e-10)
        assert_allclose(np.arctan2(Xn[1, 0], Xn[0, 0]), np.angle(np.exp(1j * xn[0, 3])), rtol=0, atol=1e-12)
        assert_allclose(xn[0, 2], x[0, 2] + d[2], rtol=1e-15, atol=0)
    (T,) = FNS.se2_retract_jacobian(x, np.zeros((1, 4)))
    eps = 1e-6
    fd = np.stack([(FNS.se2_retract(x, e[None] * eps)[0] - FNS.se2_retract(x, -e[None] * eps)[0])[0] / (2 * eps)
                   for e in np.eye(4)], axis=-1)
    assert_allclose(T[0], fd, rtol=1e-8, atol=1e-8)


# -- one structured code path, held to the dense reference --------------------------------------


def _scene(rng, B=2, n=4):
    x = np.zeros((B, n, 4))
    x[..., 0] = -40.0 * np.arange(n) + 200.0
    x[..., 1] = rng.normal(0, 3, (B, n)) - 80.0
    x[..., 2] = 300 + rng.normal(0, 2, (B, n))
    x[..., 3] = rng.normal(0, 0.2, (B, n))
    active = np.ones((B, n), bool)
    active[-1, -1] = False
    return x, active


def _measure(rng, x, active, gps=True, landmarks=2):
    noise = SensorNoise()
    g = np.zeros(active.shape, bool)
    g[:, 0] = gps
    pairs = find_radar_pairs(x, active, 55.0, "predecessor_successor")
    m = simulate_measurements(x, active, noise, rng, gps_mask=g, radar_pairs=pairs, functions=FNS)
    if landmarks:
        lb = np.arange(landmarks) % x.shape[0]
        li = np.ones(landmarks, int)
        lpos = x[lb, li, :2] + rng.normal(0, 30, (landmarks, 2))
        (ly,) = FNS.radar2d(x[lb, li], np.column_stack([lpos, np.zeros((landmarks, 2))]))
        m.landmark_b, m.landmark_i, m.landmark_pos = lb, li, lpos
        m.landmark_y = ly + rng.normal(0, 0.01, ly.shape)
    return m


def _truth_step(x, u, dt):
    x = x.copy()
    x[..., 0] += u[..., 0] * dt * np.cos(x[..., 3])
    x[..., 1] += u[..., 0] * dt * np.sin(x[..., 3])
    x[..., 3] += u[..., 1] * dt
    return x


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("prediction", PREDICTIONS)
@pytest.mark.parametrize("form", ["covariance", "information"])
def test_structured_matches_dense_every_kind(rng, kind, prediction, form):
    x, active = _scene(rng)
    x0 = x + rng.normal(0, 1, x.shape) * [2, 2, 1, 0.03]
    P = np.broadcast_to(P0, x.shape[:2] + (4, 4))
    kw = dict(**Q, active=active, functions=FNS, kind=kind, prediction=prediction, gate_probability=0.999)
    fast = CentralizedEKF(x0, P, **kw, form=form)
    dense = DenseEKF(x0, P, **kw)
    u = np.zeros(x.shape[:2] + (2,))
    u[..., 0], u[..., 1] = 30.0, 0.05
    for step in range(4):
        x = _truth_step(x, u, 1.0)
        meas = _measure(rng, x, active, gps=step % 2 == 0)
        for f in (fast, dense):
            f.predict(u, 1.0, 3)
        a, b = fast.update(meas), dense.update(meas)
        assert a.form == form
        assert_allclose(a.nis, b.nis, rtol=1e-9, atol=1e-9)
        assert_allclose(a.loglik, b.loglik, rtol=1e-9, atol=1e-9)
        np.testing.assert_array_equal(a.dof, b.dof)
        for k in a.measurement_nis:
            assert_allclose(a.measurement_nis[k], b.measurement_nis[k], rtol=1e-9, atol=1e-9)
    assert_allclose(fast.x, dense.x, rtol=1e-9, atol=1e-9)
    assert_allclose(fast.P, dense.P, rtol=1e-9, atol=1e-9 * np.abs(dense.P).max())
    assert_allclose(fast.xy_covariance(), dense.xy_covariance(), rtol=1e-9, atol=1e-9)
    assert np.linalg.eigvalsh(fast.P).min() > 0


@pytest.mark.parametrize("kind", KINDS)
def test_single_measurement_nis_and_loglik_are_the_marginal_ones(rng, kind):
    """An update with one measurement: joint NIS = marginal NIS; loglik from a dense S."""
    x, active = _scene(rng, B=1, n=3)
    active[:] = True
    x0 = x + rng.normal(0, 1, x.shape) * [2, 2, 1, 0.03]
    P = np.broadcast_to(P0, x.shape[:2] + (4, 4))
    full = _measure(rng, x, active, landmarks=1)
    one = {
        "gps": Measurements(gps_b=full.gps_b, gps_agent=full.gps_agent, gps_y=full.gps_y),
        "alt": Measurements(alt_b=full.alt_b[:1], alt_agent=full.alt_agent[:1], alt_y=full.alt_y[:1]),
        "radar": Measurements(radar_b=full.radar_b[:1], radar_i=full.radar_i[:1], radar_j=full.radar_j[:1],
                              radar_y=full.radar_y[:1]),
        "landmark": Measurements(landmark_b=full.landmark_b, landmark_i=full.landmark_i,
                                 landmark_pos=full.landmark_pos, landmark_y=full.landmark_y),
    }
    for name, meas in one.items():
        ekf = DenseEKF(x0, P, **Q, functions=FNS, kind=kind, gate_probability="off")
        rows = ekf._rows(meas)
        C, R, nu = ekf.dense_C(rows)
        S = C[0] @ ekf._P[0] @ C[0].T + R[0]
        info = ekf.update(meas)
        nis = nu[0] @ np.linalg.solve(S, nu[0])
        assert_allclose(info.measurement_nis[name], [nis], rtol=1e-10, atol=1e-12)
        assert_allclose(info.nis_by_kind[name], [nis], rtol=1e-10, atol=1e-12)
        assert_allclose(info.nis, [nis], rtol=1e-10, atol=1e-12)
        ll = -0.5 * (S.shape[0] * np.log(2 * np.pi) + np.linalg.slogdet(S)[1] + nis)
        assert_allclose(info.loglik, [ll], rtol=1e-10, atol=1e-10)
        assert info.dof_by_kind[name].tolist() == [S.shape[0]]


# -- observability: the unobservable directions stay unobservable ------------------------------


def _nullspace(x, kind):
    """Global x, y translation and rotation about z, per agent, in the filter's coordinates."""
    n = x.shape[1]
    N = np.zeros((4 * n, 3))
    for a in range(n):
        N[4 * a, 0] = N[4 * a + 1, 1] = 1.0
        if kind == "invariant":
            N[4 * a + 3, 2] = 1.0
        else:
            N[4 * a:4 * a + 4, 2] = [-x[0, a, 1], x[0, a, 0], 0.0, 1.0]
    return N


@pytest.mark.parametrize("kind, constrained", [("oc-ekf", True), ("invariant", True), ("ekf", False)])
def test_unobservable_directions_stay_unobservable_without_gps(rng, kind, constrained):
    """H_k Phi_{k-1} ... Phi_1 N_1 = 0 over several steps without GPS (radar and altimeter)."""
    x, active = _scene(rng, B=1, n=4)
    active[:] = True
    x0 = x + rng.normal(0, 1, x.shape) * [2, 2, 1, 0.03]
    ekf = DenseEKF(x0, np.broadcast_to(P0, (1, 4, 4, 4)), **Q, functions=FNS, kind=kind,
                   prediction="exact", gate_probability="off")
    phis = []
    orig = ekf._substep_terms

    def capture(*args):
        out = orig(*args)
        phis.append(np.eye(16) if out[1] is None else ekf.dense_A(out[1])[0])
        return out

    ekf._substep_terms = capture
    u = np.zeros((1, 4, 2))
    u[..., 0], u[..., 1] = 30.0, 0.08
    U = None
    worst = 0.0
    for _ in range(6):
        x = _truth_step(x, u, 1.0)
        ekf.predict(u, 1.0, 2)
        if U is None:
            phis.clear()
            U = _nullspace(ekf.x, kind)  # N_1 at the first propagated estimate
        for Phi in phis:
            U = Phi @ U
        phis.clear()
        meas = _measure(rng, x, active, gps=False, landmarks=0)
        C, _, _ = ekf.dense_C(ekf._rows(meas))
        worst = max(worst, np.abs(C[0] @ U).max())
        ekf.update(meas)
    if constrained:
        assert worst < 1e-9, worst
    else:
        assert worst > 1e-3, worst  # the standard EKF gains spurious information


def test_invariant_filter_commutes_with_a_global_se2_motion(rng):
    """Filter on data moved by a global rotation and translation = the filter's output moved."""
    theta, t = 0.9, np.array([-350.0, 120.0])
    R = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])

    def move(x):
        y = x.copy()
        y[..., :2] = x[..., :2] @ R.T + t
        y[..., 3] = x[..., 3] + theta
        return y

    x, active = _scene(rng, B=1, n=4)
    active[:] = True
    x0 = x + rng.normal(0, 1, x.shape) * [2, 2, 1, 0.03]
    Pb = np.broadcast_to(P0, (1, 4, 4, 4)).copy()
    Pb[..., 0, 3] = Pb[..., 3, 0] = 0.01
    A = np.eye(4)
    A[:2, :2] = R
    kw = dict(**Q, functions=FNS, kind="invariant", gate_probability="off")
    a = CentralizedEKF(x0, Pb, **kw)
    b = CentralizedEKF(move(x0), A @ Pb @ A.T, **kw)
    u = np.zeros((1, 4, 2))
    u[..., 0], u[..., 1] = 30.0, 0.05
    for _ in range(5):
        x = _truth_step(x, u, 1.0)
        meas = _measure(rng, x, active, gps=False, landmarks=0)  # relative and altitude only
        for f in (a, b):
            f.predict(u, 1.0, 2)
            f.update(meas)
    assert_allclose(b.x[..., :3], move(a.x)[..., :3], rtol=1e-9, atol=1e-8)
    assert_allclose(np.angle(np.exp(1j * (b.x[..., 3] - move(a.x)[..., 3]))), 0, rtol=0, atol=1e-10)
    Ablk = np.kron(np.eye(4), A)
    assert_allclose(b.P[0], Ablk @ a.P[0] @ Ablk.T, rtol=1e-8, atol=1e-9)


# -- gating ------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
def test_radar_row_fifty_sigma_off_is_gated_and_changes_nothing(rng, kind):
    x, active = _scene(rng, B=1, n=4)
    active[:] = True
    P = np.broadcast_to(np.diag([0.04, 0.04, 0.04, 1e-6]), (1, 4, 4, 4))
    meas = _measure(rng, x, active, landmarks=0)
    bad = 2
    rows = len(meas.radar_b)
    keep = np.arange(rows) != bad
    off = Measurements(**meas.__dict__)
    off.radar_y = meas.radar_y.copy()
    off.radar_y[bad, 0] += 50 * SensorNoise().radar_range_m
    without = Measurements(**meas.__dict__)
    for name in ("radar_b", "radar_i", "radar_j", "radar_y"):
        setattr(without, name, getattr(meas, name)[keep])
    kw = dict(**Q, functions=FNS, kind=kind, gate_probability=0.999)
    a, b = CentralizedEKF(x, P, **kw), CentralizedEKF(x, P, **kw)
    ia, ib = a.update(off), b.update(without)
    assert ia.gated["radar"].tolist() == [1]
    assert ia.gated_rows["radar"].tolist() == [i == bad for i in range(rows)]
    assert ia.measurement_nis["radar"][bad] > 1000
    assert sum(v.sum() for v in ib.gated.values()) == 0
    assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-12)
    assert_allclose(a.P, b.P, rtol=1e-12, atol=1e-14)
    assert ia.dof.tolist() == ib.dof.tolist()
    # Without the gate the outlier moves the estimate.
    c = CentralizedEKF(x, P, **{**kw, "gate_probability": "off"})
    c.update(off)
    assert np.abs(c.x - b.x).max() > 0.1


# -- what the estimator refuses ----------------------------------------------------------------


@pytest.mark.parametrize("cls", [CentralizedEKF, DenseEKF])
def test_indefinite_initial_covariance_refused(cls):
    x = np.zeros((1, 2, 4))
    P = np.broadcast_to(P0, (1, 2, 4, 4)).copy()
    P[0, 1, 0, 0] = -1.0
    with pytest.raises(ValueError, match="positive semi-definite"):
        cls(x, P, **Q, functions=FNS)
    P = np.broadcast_to(P0, (1, 2, 4, 4)).copy()
    P[0, 0, 0, 1] = P[0, 0, 1, 0] = 10.0  # symmetric, indefinite (|c| > sqrt(4 * 4))
    with pytest.raises(ValueError, match="positive semi-definite"):
        cls(x, P, **Q, functions=FNS)
    cls(x, np.zeros((1, 8, 8)), **Q, functions=FNS, form="covariance") if cls is CentralizedEKF \
        else cls(x, np.zeros((1, 8, 8)), **Q, functions=FNS)  # semi-definite is accepted


@pytest.mark.parametrize("cls", [CentralizedEKF, DenseEKF])
@pytest.mark.parametrize("kind, field", [("gps", "gps_y"), ("alt", "alt_y"), ("radar", "radar_y")])
def test_non_finite_measurement_refused_before_any_work(rng, cls, kind, field):
    x, active = _scene(rng, B=1, n=3)
    active[:] = True
    ekf = cls(x, np.broadcast_to(P0, (1, 3, 4, 4)), **Q, functions=FNS)
    meas = _measure(rng, x, active, landmarks=0)
    y = getattr(meas, field).copy()
    y.reshape(y.shape[0], -1)[-1, 0] = np.nan if kind != "alt" else np.inf
    setattr(meas, field, y)
    x_before, P_before = ekf.x.copy(), ekf.P.copy()
    with pytest.raises(ValueError, match=f"Measurements.{field} row {y.shape[0] - 1} is not finite"):
        ekf.update(meas)
    assert np.array_equal(ekf.x, x_before) and np.array_equal(ekf.P, P_before)


@pytest.mark.parametrize("bad", [("kind", "ukf"), ("prediction", "rk4"), ("gate_probability", 1.0),
                                 ("gate_probability", 0.0), ("gate_probability", "on"),
                                 ("gate_probability", True)])
def test_bad_settings_named(bad):
    name, value = bad
    with pytest.raises(ValueError, match=name):
        CentralizedEKF(np.zeros((1, 1, 4)), P0[None, None], **Q, functions=FNS, **{name: value})


@pytest.mark.parametrize("cls", [CentralizedEKF, DenseEKF])
def test_update_with_a_covariance_that_lost_definiteness_is_an_error(rng, cls):
    from platoon.ekf import CovarianceError

    x, active = _scene(rng, B=1, n=3)
    active[:] = True
    ekf = cls(x, np.broadcast_to(P0, (1, 3, 4, 4)), **Q, functions=FNS, kind="ekf")
    bad = ekf._P.copy()
    bad[0, 4, 4] = -50.0  # agent 1's px variance
    ekf._P = bad
    with pytest.raises(CovarianceError, match="not positive definite"):
        ekf.update(_measure(rng, x, active, landmarks=0))
