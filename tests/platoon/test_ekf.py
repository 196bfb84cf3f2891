"""The centralized EKF against its dense reference, finite differences and invariants."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from platoon.ekf import CentralizedEKF, DenseEKF
from platoon.loader import load_functions
from platoon.sensors import (
    Measurements,
    SensorNoise,
    find_radar_pairs,
    simulate_measurements,
    wrap_angle,
)

FNS = load_functions()
Q = dict(q_v=0.25, q_omega=0.0065**2)
#: The paper's filter as it was before the kinds, the prediction choice and gating.
PAPER = dict(kind="ekf", prediction="euler", gate_probability="off")
P0 = np.diag([4.0, 4.0, 1.0, np.deg2rad(2.0) ** 2])


def _scene(rng, B=3, n=5):
    x = np.zeros((B, n, 4))
    x[..., 0] = -40.0 * np.arange(n)
    x[..., 1] = rng.normal(0, 3, (B, n))
    x[..., 2] = 300 + rng.normal(0, 2, (B, n))
    x[..., 3] = rng.normal(0, 0.2, (B, n))
    active = np.ones((B, n), bool)
    active[-1, -1] = False
    return x, active


def _all_kinds(rng, x, active):
    noise = SensorNoise()
    gps = np.zeros(active.shape, bool)
    gps[:, 0] = True
    pairs = find_radar_pairs(x, active, 55.0, "predecessor_successor")
    m3 = simulate_measurements(x, active, noise, rng, gps_mask=gps, radar_pairs=pairs)
    m2 = simulate_measurements(x, active, noise, rng, altimeter=False, radar_pairs=pairs, radar_kind="2d")
    nl = 4
    lb = np.arange(nl) % x.shape[0]
    li = np.zeros(nl, int) + 1
    lpos = rng.normal(0, 30, (nl, 2))
    d = lpos - x[lb, li, :2]
    ly = np.column_stack([np.hypot(d[:, 0], d[:, 1]), wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - x[lb, li, 3])])
    return Measurements(
        gps_b=m3.gps_b, gps_agent=m3.gps_agent, gps_y=m3.gps_y,
        alt_b=m3.alt_b, alt_agent=m3.alt_agent, alt_y=m3.alt_y,
        radar_b=m3.radar_b, radar_i=m3.radar_i, radar_j=m3.radar_j, radar_y=m3.radar_y,
        radar2d_b=m2.radar2d_b, radar2d_i=m2.radar2d_i, radar2d_j=m2.radar2d_j, radar2d_y=m2.radar2d_y,
        landmark_b=lb, landmark_i=li, landmark_pos=lpos, landmark_y=ly + rng.normal(0, 0.01, ly.shape),
    )


@pytest.mark.parametrize("form", ["covariance", "information", "auto"])
def test_structured_matches_dense_all_kinds(rng, form):
    x, active = _scene(rng)
    x0 = x + rng.normal(0, 1, x.shape) * [2, 2, 1, 0.03]
    P = np.broadcast_to(P0, x.shape[:2] + (4, 4))
    fast = CentralizedEKF(x0, P, **Q, active=active, functions=FNS, form=form)
    dense = DenseEKF(x0, P, **Q, active=active, functions=FNS)
    u = np.zeros(x.shape[:2] + (2,))
    u[..., 0], u[..., 1] = 30.0, 0.03
    for _ in range(4):
        x = x.copy()
        x[..., 0] += 30 * np.cos(x[..., 3])
        x[..., 1] += 30 * np.sin(x[..., 3])
        x[..., 3] += 0.03
        meas = _all_kinds(rng, x, active)
        for f in (fast, dense):
            f.predict(u, 1.0, 10)
        a, b = fast.update(meas), dense.update(meas)
        assert_allclose(a.nis, b.nis, rtol=1e-9, atol=1e-9)
        np.testing.assert_array_equal(a.dof, b.dof)
    assert_allclose(fast.x, dense.x, rtol=1e-9, atol=1e-9)
    assert_allclose(fast.P, dense.P, rtol=1e-9, atol=1e-9 * np.abs(dense.P).max())
    assert np.linalg.eigvalsh(fast.P).min() > 0


def _fd(fun, x, eps=1e-6):
    cols = []
    for k in range(x.shape[1]):
        e = np.zeros_like(x)
        e[:, k] = eps
        cols.append((fun(x + e) - fun(x - e)) / (2 * eps))
    return np.stack(cols, axis=-1)


def test_generated_jacobians_match_central_differences(rng):
    xi = rng.normal(0, 20, (6, 4))
    xj = rng.normal(0, 20, (6, 4))
    u = rng.normal(10, 2, (6, 2))
    (A,) = FNS.motion_jacobian(xi, u)
    assert_allclose(A, _fd(lambda z: FNS.motion(z, u)[0], xi), rtol=1e-6, atol=1e-7)
    Hi, Hj = FNS.radar_jacobian(xi, xj)
    assert_allclose(Hi, _fd(lambda z: FNS.radar(z, xj)[0], xi), rtol=1e-6, atol=1e-7)
    assert_allclose(Hj, _fd(lambda z: FNS.radar(xi, z)[0], xj), rtol=1e-6, atol=1e-7)
    Hi, Hj = FNS.radar2d_jacobian(xi, xj)
    assert_allclose(Hi, _fd(lambda z: FNS.radar2d(z, xj)[0], xi), rtol=1e-6, atol=1e-7)
    c = SensorNoise().altimeter_constants
    (Ha,) = FNS.altimeter_jacobian(xi, c)
    assert_allclose(Ha, _fd(lambda z: FNS.altimeter(z, c)[0], xi), rtol=1e-6, atol=1e-6)
    (Hg,) = FNS.gps_jacobian(xi)
    assert_allclose(Hg, _fd(lambda z: FNS.gps(z)[0], xi), rtol=1e-6, atol=1e-7)


def test_process_noise_input_jacobian_matches_differences(rng):
    x = rng.normal(0, 1, (1, 4, 4))
    u = rng.normal(5, 1, (1, 4, 2))
    ekf = CentralizedEKF(x, np.broadcast_to(P0, (1, 4, 4, 4)), **Q, functions=FNS)
    _, _, G = ekf._motion_terms(ekf.x, u)
    G_fd = _fd(lambda v: FNS.motion(x[0], v)[0], u[0])
    assert_allclose(G[0], G_fd, rtol=1e-6, atol=1e-7)


def test_prediction_covariance_one_substep_closed_form(rng):
    """P += h (A P + P A^T + G q G^T) for one agent, A and G written out as an oracle."""
    x = np.array([[[1.0, 2.0, 3.0, 0.7]]])
    u = np.array([[[12.0, 0.1]]])
    P = np.diag([1.0, 2.0, 3.0, 0.04]) + 0.01
    ekf = CentralizedEKF(x, P[None], **Q, **PAPER, functions=FNS)
    ekf.predict(u, 0.5, 1)
    psi, v = 0.7, 12.0
    A = np.zeros((4, 4))
    A[0, 3], A[1, 3] = -v * np.sin(psi), v * np.cos(psi)
    G = np.array([[np.cos(psi), 0], [np.sin(psi), 0], [0, 0], [0, 1]])
    ref = P + 0.5 * (A @ P + P @ A.T + G @ np.diag([Q["q_v"], Q["q_omega"]]) @ G.T)
    assert_allclose(ekf.P[0], ref, rtol=1e-12, atol=1e-12)
    assert_allclose(ekf.x[0, 0], [1 + 6 * np.cos(psi), 2 + 6 * np.sin(psi), 3, 0.75], rtol=1e-12, atol=1e-12)


def test_zero_range_radar_row_dropped_and_reported():
    x = np.zeros((1, 3, 4))
    x[0, 1, 0] = 20.0
    x[0, 2] = x[0, 1]  # collision: agents 1 and 2 at one point
    ekf = CentralizedEKF(x, np.broadcast_to(P0, (1, 3, 4, 4)), **Q, functions=FNS)
    meas = Measurements(radar_b=np.array([0, 0]), radar_i=np.array([1, 0]), radar_j=np.array([2, 1]),
                        radar_y=np.array([[0.0, 0.0, 0.0], [20.0, 0.0, 0.0]]))
    info = ekf.update(meas)
    assert info.dropped.tolist() == [1]
    assert info.dropped_rows["radar"].tolist() == [True, False]
    assert info.dof.tolist() == [3]
    assert np.isfinite(ekf.x).all() and np.isfinite(ekf.P).all() and np.isfinite(info.nis).all()


def test_angle_innovation_wrapped():
    x = np.zeros((1, 1, 4))
    x[0, 0, 3] = np.pi - 0.01
    ekf = CentralizedEKF(x, P0[None, None], **Q, functions=FNS)
    meas = Measurements(gps_b=np.array([0]), gps_agent=np.array([0]), gps_y=np.array([[0.0, 0.0, -np.pi + 0.01]]))
    info = ekf.update(meas)
    assert_allclose(info.innovation["gps"][0, 2], 0.02, rtol=1e-9, atol=1e-12)
    assert abs(wrap_angle(ekf.x[0, 0, 3] - np.pi)) < 0.02


def test_inactive_slot_has_no_influence(rng):
    x, active = _scene(rng, B=1, n=4)
    active[:] = True
    active[0, 2] = False  # a hole in the middle
    keep = [0, 1, 3]
    P = np.broadcast_to(P0, (1, 4, 4, 4))
    full = CentralizedEKF(x, P, **Q, active=active, functions=FNS)
    small = CentralizedEKF(x[:, keep], P[:, keep], **Q, functions=FNS)
    meas = Measurements(gps_b=np.array([0]), gps_agent=np.array([0]), gps_y=x[0, :1, [0, 1, 3]].T + 0.5,
                        radar_b=np.array([0]), radar_i=np.array([3]), radar_j=np.array([1]),
                        radar_y=FNS.radar(x[0, 3], x[0, 1])[0] + 0.01)
    meas_s = Measurements(gps_b=meas.gps_b, gps_agent=meas.gps_agent, gps_y=meas.gps_y,
                          radar_b=meas.radar_b, radar_i=np.array([2]), radar_j=np.array([1]), radar_y=meas.radar_y)
    u = np.full((1, 4, 2), [20.0, 0.02])
    x_hole = full.x[0, 2].copy()
    full.predict(u, 1.0, 5)
    small.predict(u[:, keep], 1.0, 5)
    a, b = full.update(meas), small.update(meas_s)
    assert_allclose(full.x[:, keep], small.x, rtol=1e-10, atol=1e-10)
    idx = np.concatenate([np.arange(4 * k, 4 * k + 4) for k in keep])
    assert_allclose(full.P[0][np.ix_(idx, idx)], small.P[0], rtol=1e-10, atol=1e-12)
    assert_allclose(a.nis, b.nis, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(full.x[0, 2], x_hole)
    assert full.position_variance()[0, 2].tolist() == [0.0, 0.0]
    assert np.isnan(full.nees_xy(x)[0, 2])
    with pytest.raises(ValueError, match="inactive"):
        full.update(Measurements(alt_b=np.array([0]), alt_agent=np.array([2]), alt_y=np.array([1.0])))


@pytest.mark.parametrize("kind", ["ekf", "oc-ekf", "invariant"])
def test_nees_and_variance_readouts(rng, kind):
    x = rng.normal(0, 1, (2, 3, 4))
    Pb = np.broadcast_to(P0, (2, 3, 4, 4)).copy()
    Pb[1, 2, 0, 1] = Pb[1, 2, 1, 0] = 1.5
    ekf = CentralizedEKF(x, Pb, **Q, functions=FNS, kind=kind)
    xt = x + rng.normal(0, 1, x.shape)
    e = (xt - x)[..., :2]
    ref = np.einsum("bni,bnij,bnj->bn", e, np.linalg.inv(Pb[..., :2, :2]), e)
    assert_allclose(ekf.nees_xy(xt), ref, rtol=1e-12, atol=1e-12)
    assert_allclose(ekf.position_variance(), np.stack([Pb[..., 0, 0], Pb[..., 1, 1]], -1), rtol=1e-12, atol=1e-12)


def test_input_errors_named():
    x = np.zeros((1, 2, 4))
    P = np.broadcast_to(P0, (1, 2, 4, 4))
    with pytest.raises(ValueError, match="x0 must have shape"):
        CentralizedEKF(np.zeros((2, 4)), P, **Q)
    with pytest.raises(ValueError, match="P0 must have shape"):
        CentralizedEKF(x, np.eye(8), **Q)
    with pytest.raises(ValueError, match="q_v"):
        CentralizedEKF(x, P, q_v=-1.0, q_omega=0.1)
    with pytest.raises(ValueError, match="form"):
        CentralizedEKF(x, P, **Q, form="fast")
    ekf = CentralizedEKF(x, P, **Q, functions=FNS)
    with pytest.raises(ValueError, match="u must have shape"):
        ekf.predict(np.zeros((2, 2)), 1.0)
    with pytest.raises(ValueError, match="substeps"):
        ekf.predict(np.zeros((1, 2, 2)), 1.0, 0)
    with pytest.raises(TypeError, match="Measurements"):
        ekf.update({"gps": 1})
    with pytest.raises(ValueError, match="outside"):
        ekf.update(Measurements(alt_b=np.array([0]), alt_agent=np.array([5]), alt_y=np.array([1.0])))


@pytest.mark.parametrize("dense_rows", [True, False])
def test_information_form_assemblies_match_dense(rng, monkeypatch, dense_rows):
    # C^T R^-1 C from a dense C (small estimators) and from the scattered 4x4 blocks (large
    # ones) both give the dense reference's update.
    from platoon import ekf as ekf_mod

    monkeypatch.setattr(ekf_mod, "_DENSE_ROWS_MAX_STATES", 10**6 if dense_rows else 0)
    x, active = _scene(rng, B=2, n=4)
    x0 = x + rng.normal(0, 1, x.shape) * [2, 2, 1, 0.03]
    P = np.broadcast_to(P0, x.shape[:2] + (4, 4))
    fast = CentralizedEKF(x0, P, **Q, active=active, functions=FNS, form="information")
    dense = DenseEKF(x0, P, **Q, active=active, functions=FNS)
    meas = _all_kinds(rng, x, active)
    a, b = fast.update(meas), dense.update(meas)
    assert a.form == "information"
    assert_allclose(fast.x, dense.x, rtol=1e-9, atol=1e-9)
    assert_allclose(fast.P, dense.P, rtol=1e-8, atol=1e-10)
    assert_allclose(a.nis, b.nis, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("k, B", [(4, 3), (12, 5), (40, 2), (40, 100), (60, 2)])
def test_spd_inverse_every_branch(rng, k, B):
    from platoon.ekf import _spd_inverse

    A = rng.normal(size=(B, k, k))
    M = A @ A.transpose(0, 2, 1) + k * np.eye(k)
    inv = _spd_inverse(M)
    assert_allclose(inv, np.linalg.inv(M), rtol=1e-9, atol=1e-12)
    assert_allclose(inv, inv.transpose(0, 2, 1), rtol=0, atol=0)
    assert_allclose(inv @ M, np.broadcast_to(np.eye(k), M.shape), rtol=1e-9, atol=1e-9)
    with pytest.raises(np.linalg.LinAlgError):
        _spd_inverse(-M)


def test_predict_leaves_earlier_covariance_untouched(rng):
    # predict works on preallocated buffers; the arrays it hands out are never rewritten.
    x, active = _scene(rng)
    P = np.broadcast_to(P0, x.shape[:2] + (4, 4))
    fast = CentralizedEKF(x, P, **Q, active=active, functions=FNS)
    dense = DenseEKF(x, P, **Q, active=active, functions=FNS)
    u = np.zeros(x.shape[:2] + (2,))
    u[..., 0], u[..., 1] = 30.0, 0.05
    P_before, x_before = fast.P, fast.x
    P_copy = P_before.copy()
    for f in (fast, dense):
        for substeps in (1, 3):
            f.predict(u, 0.1, substeps)
    assert_allclose(P_before, P_copy, rtol=0, atol=0)
    assert x_before is not fast.x
    assert_allclose(fast.P, dense.P, rtol=1e-12, atol=1e-12)
    assert_allclose(fast.x, dense.x, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("k, B", [(4, 3), (12, 5), (60, 2)])
def test_spd_inverse_log_determinant_and_upper_triangle(rng, k, B):
    from platoon.ekf import _spd_inverse

    A = rng.normal(size=(B, k, k))
    M = A @ A.transpose(0, 2, 1) + k * np.eye(k)
    inv, logdet = _spd_inverse(M, logdet=True, symmetric=False)
    assert_allclose(logdet, np.linalg.slogdet(M)[1], rtol=1e-12, atol=1e-10)
    iu = np.triu_indices(k)
    ref = np.linalg.inv(M)
    assert_allclose(inv[:, iu[0], iu[1]], ref[:, iu[0], iu[1]], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("lower", [False, True])
@pytest.mark.parametrize("order", ["C", "F"])
@pytest.mark.parametrize("overwrite", [False, True])
@pytest.mark.parametrize("B", [1, 3])
def test_spd_inverse_lapack_reads_one_triangle_of_either_memory_order(rng, lower, order, overwrite, B):
    # C-ordered matrices go to LAPACK as Fortran views of their transposes (other triangle):
    # the garbage in the triangle not read must not matter, in either memory order.
    from platoon.ekf import _spd_inverse_lapack

    k = 52
    A = rng.normal(size=(B, k, k))
    M = A @ A.transpose(0, 2, 1) + k * np.eye(k)
    ref = np.linalg.inv(M)
    keep = np.tril(np.ones((k, k), bool)) if lower else np.triu(np.ones((k, k), bool))
    G = np.where(keep, M, 1e300)  # the other triangle garbage
    G = np.asarray(G, order=order) if order == "C" else np.stack([np.asfortranarray(g) for g in G])
    before = G.copy()
    for symmetric in (False, True):
        inv, ld = _spd_inverse_lapack(G if not overwrite else G.copy(), True, symmetric, lower=lower,
                                      overwrite=overwrite)
        assert inv.flags.c_contiguous
        assert_allclose(ld, np.linalg.slogdet(M)[1], rtol=1e-12)
        if symmetric:
            assert_allclose(inv, ref, rtol=1e-9, atol=1e-12)
            assert np.array_equal(inv, inv.transpose(0, 2, 1))
        else:
            assert_allclose(inv[:, keep], ref[:, keep], rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(G, before)  # the input is left alone without overwrite
