"""``motion_exact_invariant`` (the invariant kind's fast exact substep) against ``motion_exact``.

Oracle: the generated ``motion_exact`` itself (its ``x_next`` and ``qd_invariant``, which
``tests/platoon/test_ekf_kinds.py`` holds to a fine integration of Eq. 4 and to a Simpson rule
of the invariant noise integral), on a seeded batch covering ``omega h`` zero, tiny, both sides
of the Taylor switch of the full step and of the quadrature nodes, and large, at positions near
the origin and at city scale. Both are evaluated through CasADi (no compiled library): the
arithmetic of the generated code.
"""
import numpy as np
from numpy.testing import assert_allclose, assert_array_equal

from analysis.models import ARC_TAYLOR_BELOW, MODELS, build_casadi


def _batch(rng, m=4000):
    x = np.column_stack([rng.uniform(-5e4, 5e4, m), rng.uniform(-5e4, 5e4, m),
                         rng.uniform(150.0, 1200.0, m), rng.uniform(-np.pi, np.pi, m)])
    x[::9, :2] = rng.normal(0.0, 3.0, (x[::9].shape[0], 2))  # near the origin
    h = 0.1
    omega = rng.normal(0.0, 0.05, m)
    omega[::7] = 0.0
    omega[1::7] = 1e-9
    # |omega h| on both sides of the switch for the full step and for the quadrature nodes
    # (the nodes see omega h times 0.0199 .. 0.98).
    omega[2::7] = ARC_TAYLOR_BELOW / h * rng.uniform(0.98, 1.02, omega[2::7].shape)
    omega[3::7] = ARC_TAYLOR_BELOW / h / 0.5917173212478248 * rng.uniform(0.99, 1.01, omega[3::7].shape)
    omega[4::7] = rng.uniform(-30.0, 30.0, omega[4::7].shape)  # |omega h| up to 3 rad
    v = rng.uniform(-3.0, 35.0, m)
    return x, np.column_stack([v, omega]), np.array([h]), np.array([0.25, 0.0065**2])


def _eval(name, x, u, h, q):
    f = build_casadi(name).map(x.shape[0])
    return [np.asarray(o).T for o in f.call([x.T, u.T, h, q])]


def test_the_variant_has_the_inputs_of_motion_exact_and_two_of_its_outputs():
    ref, fast = MODELS["motion_exact"], MODELS["motion_exact_invariant"]
    assert fast.inputs == ref.inputs
    assert fast.outputs == (ref.outputs[0], ref.outputs[2])


def test_motion_exact_invariant_is_motion_exact_to_rounding(rng):
    x, u, h, q = _batch(rng)
    x_ref, _, qi_ref = _eval("motion_exact", x, u, h, q)
    x_fast, qi_fast = _eval("motion_exact_invariant", x, u, h, q)
    # The same expressions: the same estimates, bit for bit.
    assert_array_equal(x_fast, x_ref)
    # Q_d in error coordinates: the same expressions but for the nodes' series (products with
    # reciprocals): equal to rounding of each slot's largest entry, and mostly bit for bit.
    scale = np.abs(qi_ref).max(axis=1, keepdims=True)
    assert_allclose(qi_fast / scale, qi_ref / scale, rtol=1e-12, atol=1e-15)
    assert np.mean(qi_fast == qi_ref) > 0.999
    # Symmetric to rounding, as motion_exact's.
    sym = (qi_fast / scale).reshape(-1, 4, 4)
    assert_allclose(sym, sym.transpose(0, 2, 1), rtol=1e-14, atol=1e-15)


def test_motion_exact_invariant_in_state_coordinates(rng):
    """``T Q T^T`` (T: the retraction's Jacobian), the covariance the filter reports.

    The push-forward cancels the lever arm ``|p|^2 q_omega`` of the error coordinates (up to
    1e5 times larger here): the rounding of ``motion_exact`` itself shows there far above 1e-12
    of a slot's scale (its two triangles differ by that much), so a variant that rounded its
    large terms differently (angle addition of the heading at the nodes: 4e-12) would change
    the filter's numbers by more than 1e-12. This one keeps their expressions.
    """
    x, u, h, q = _batch(rng)
    _, _, qi_ref = _eval("motion_exact", x, u, h, q)
    _, qi_fast = _eval("motion_exact_invariant", x, u, h, q)
    jac = build_casadi("se2_retract", jacobian=True).map(x.shape[0])
    (T,) = [np.asarray(o).T.reshape(-1, 4, 4).transpose(0, 2, 1) for o in jac.call([x.T, np.zeros(4)])]

    def push(qi):
        Q = qi.reshape(-1, 4, 4)
        Q = 0.5 * (Q + Q.transpose(0, 2, 1))  # as the filter symmetrizes
        return T @ Q @ T.transpose(0, 2, 1)

    ref, fast = push(qi_ref), push(qi_fast)
    scale = np.abs(ref).reshape(-1, 16).max(axis=1)[:, None, None]
    own = np.abs(T @ (qi_ref.reshape(-1, 4, 4) - qi_ref.reshape(-1, 4, 4).transpose(0, 2, 1))
                 @ T.transpose(0, 2, 1))
    assert np.max(own / scale) > 1e-12  # the reference's own rounding there
    assert np.all(np.abs(fast - ref) <= 1e-12 * scale)
