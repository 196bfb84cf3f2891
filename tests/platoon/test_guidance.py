"""Algorithm 1: the batched guidance equals the generated functions and the SymPy law."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from platoon.guidance import Guidance, dynamic_separation
from platoon.loader import load_functions

KT, KA, VMAX = 2.0, 4.0, 40.0


@pytest.fixture(scope="module")
def fns():
    return load_functions()


def _random_pairs(rng, B):
    x_prev = np.column_stack([rng.uniform(-100, 100, B), rng.uniform(-100, 100, B),
                              rng.uniform(90, 110, B), rng.uniform(-np.pi, np.pi, B)])
    x_k = x_prev + np.column_stack([rng.uniform(-60, 60, B), rng.uniform(-60, 60, B),
                                    rng.uniform(-3, 3, B), rng.uniform(-3, 3, B)])
    return x_prev, x_k


def _sympy_law(name):
    import sympy as sp

    from analysis.models import build_sympy

    ins, outs = build_sympy(name)
    return sp.lambdify([list(s) for s in ins], [list(o) for o in outs], "numpy")


def _numpy_oracle(x_prev, x_k, v_prev, r_d, law):
    # Eq. 10/8, 11, 13 written from the paper, independently of analysis.models.
    d = x_prev[:, :3] - x_k[:, :3]
    r = np.linalg.norm(d, axis=1)
    psi_los = np.arctan2(d[:, 1], d[:, 0])
    lam_p = np.angle(np.exp(1j * (x_prev[:, 3] - psi_los)))
    lam_k = np.angle(np.exp(1j * (x_k[:, 3] - psi_los)))
    v = np.minimum(v_prev * r / r_d, VMAX)
    f = np.sin if law == "sine" else (lambda a: a)
    return v, -(v / r) * (KT * f(lam_p) + KA * f(lam_k))


@pytest.mark.parametrize("law", ["sine", "small_angle"])
def test_follower_equals_sympy_and_oracle(fns, rng, law):
    B = 40
    x_prev, x_k = _random_pairs(rng, B)
    v_prev = rng.uniform(0, 35, B)
    r_d = rng.uniform(30, 60, B)
    g = Guidance(fns, lateral=law, k_target=KT, k_attacker=KA, v_max=VMAX)
    v, om = g.follower(x_prev, x_k, v_prev, r_d)
    name = "guidance" if law == "sine" else "guidance_small_angle"
    f = _sympy_law(name)
    sym = np.array([f(list(x_prev[b]), list(x_k[b]), [v_prev[b]], [r_d[b], KT, KA, VMAX])[0]
                    for b in range(B)], dtype=float)
    assert_allclose(v, sym[:, 0], rtol=1e-12, atol=1e-12)
    assert_allclose(om, sym[:, 1], rtol=1e-10, atol=1e-12)
    v_o, om_o = _numpy_oracle(x_prev, x_k, v_prev, r_d, law)
    assert_allclose(v, v_o, rtol=1e-12, atol=1e-12)
    assert_allclose(om, om_o, rtol=1e-10, atol=1e-12)
    (u, _) = fns[name](x_prev, x_k, v_prev[:, None], np.column_stack([r_d, np.full(B, KT), np.full(B, KA), np.full(B, VMAX)]))
    assert_allclose(np.column_stack([v, om]), u, rtol=0, atol=0)


def _line(B, gaps, heading=0.0):
    n = len(gaps) + 1
    x = np.zeros((B, n, 4))
    pos = -np.concatenate([[0.0], np.cumsum(gaps)])
    x[:, :, 0] = pos * np.cos(heading)
    x[:, :, 1] = pos * np.sin(heading)
    x[:, :, 2] = 100.0
    x[:, :, 3] = heading
    return x


def test_downstream_speed_propagates_from_leader(fns):
    gaps = [50.0, 55.0, 45.0, 60.0]
    x = _line(2, gaps)
    active = np.ones(x.shape[:2], bool)
    active[1, 3:] = False  # a padded platoon of 3
    g = Guidance(fns, v_max=VMAX)
    cmd = g.commands(x, active, r_d=np.array([50.0, 50.0]), v_d=np.array([30.0, 20.0]),
                     leader_target=np.array([False, False]))
    expect = 30.0 * np.cumprod([1.0] + [r / 50.0 for r in gaps])
    assert_allclose(cmd.v[0], np.minimum(expect, VMAX), rtol=1e-12, atol=1e-12)
    assert_allclose(cmd.v[1, :3], 20.0 * np.cumprod([1.0, 1.0, 1.1]), rtol=1e-12, atol=1e-12)
    assert_allclose(cmd.v[1, 3:], 0.0, rtol=0, atol=0)
    # straight line, aligned headings: no turn
    assert_allclose(cmd.omega, 0.0, rtol=0, atol=1e-12)


def test_upstream_speed_propagates_from_tail(fns):
    gaps = [40.0, 50.0, 62.5]
    x = _line(1, gaps)
    g = Guidance(fns, velocity="upstream", v_max=VMAX)
    cmd = g.commands(x, np.ones((1, 4), bool), r_d=50.0, v_d=20.0, leader_target=False)
    # v_{i-1} = v_i r_d / r (Eq. 9), from the tail (v_d) forward
    v = [20.0]
    for r in gaps[::-1]:
        v.append(min(v[-1] * 50.0 / r, VMAX))
    assert_allclose(cmd.v[0], v[::-1], rtol=1e-12, atol=1e-12)


def test_v_max_saturation(fns):
    x = _line(1, [200.0, 200.0])
    cmd = Guidance(fns, v_max=35.0).commands(x, np.ones((1, 3), bool), r_d=50.0, v_d=30.0,
                                           leader_target=False)
    assert_allclose(cmd.v[0], [30.0, 35.0, 35.0], rtol=0, atol=1e-12)


def test_events_override_and_accel_limit(fns):
    x = _line(1, [50.0, 50.0, 50.0])
    active = np.ones((1, 4), bool)
    override = np.full((1, 4), np.nan)
    override[0, 1] = 0.0  # agent 2 stops
    g = Guidance(fns, v_max=VMAX)
    cmd = g.commands(x, active, r_d=50.0, v_d=30.0, leader_target=False, override=override)
    assert_allclose(cmd.v[0], [30.0, 0.0, 0.0, 0.0], rtol=0, atol=1e-12)
    up = Guidance(fns, velocity="upstream", v_max=VMAX)
    cmd = up.commands(x, active, r_d=50.0, v_d=30.0, leader_target=False, override=override)
    assert_allclose(cmd.v[0], [0.0, 0.0, 30.0, 30.0], rtol=0, atol=1e-12)  # the tail keeps flying
    lim = Guidance(fns, v_max=VMAX, accel_limit=3.0)
    v_now = np.full((1, 4), 30.0)
    cmd = lim.commands(x, active, r_d=50.0, v_d=30.0, leader_target=False, override=override,
                       v_now=v_now, dt=0.1)
    assert_allclose(cmd.v[0], [30.0, 29.7, 29.7, 29.7], rtol=0, atol=1e-12)


def test_coincident_agents_give_finite_commands(fns):
    x = _line(1, [50.0, 0.0])  # agents 2 and 3 on top of each other
    with np.errstate(all="raise"):
        for velocity in ("downstream", "upstream"):
            cmd = Guidance(fns, velocity=velocity).commands(
                x, np.ones((1, 3), bool), r_d=50.0, v_d=30.0, leader_target=False)
            assert np.isfinite(cmd.v).all() and np.isfinite(cmd.omega).all()
            assert cmd.omega[0, 2] == 0.0


def test_leader_follows_virtual_target(fns):
    x = _line(1, [50.0])
    target = np.array([[50.0, 10.0, 100.0, 0.0]])  # ahead and to the left
    cmd = Guidance(fns).commands(x, np.ones((1, 2), bool), r_d=50.0, v_d=30.0,
                                 leader_target=True, x_target=target)
    (om,) = fns.turn_rate(target, x[:, 0], np.array([[30.0]]), np.array([KT, KA]))
    assert_allclose(cmd.omega[0, 0], om[0, 0], rtol=1e-12, atol=1e-12)
    assert cmd.omega[0, 0] > 0  # turns left, toward the target
    r = np.hypot(50.0, 10.0)
    assert_allclose(cmd.v_target, [30.0 * 50.0 / r], rtol=1e-12, atol=1e-12)  # Eq. 9


def test_dynamic_separation_eq12():
    P = np.array([-5.0, 1.0, 50.5, 100.0, 400.0])
    r = dynamic_separation(P, 30.0, 50.0, 1.0, 100.0)
    assert_allclose(r, [30.0, 30.0, 40.0, 50.0, 50.0], rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="P_max must be > P_min"):
        dynamic_separation(1.0, 30.0, 50.0, 5.0, 5.0)


def test_bad_law_names(fns):
    with pytest.raises(ValueError, match="lateral must be"):
        Guidance(fns, lateral="cosine")
    with pytest.raises(ValueError, match="velocity must be"):
        Guidance(fns, velocity="sideways")


class _NoFastPath:
    def run(self, *args):
        return None


@pytest.mark.parametrize("turn_limit", [None, 0.05])
def test_fast_chain_equals_general_path(fns, rng, turn_limit):
    # The preallocated downstream chain gives the commands of the general per-index path,
    # with padded slots, a coincident pair (handled by the general path), direct leaders
    # and the turn-rate limit.
    B, n = 6, 7
    for trial in range(6):
        g = Guidance(fns, turn_rate_limit=turn_limit)
        ref = Guidance(fns, turn_rate_limit=turn_limit)
        ref._chain = lambda B, n: _NoFastPath()
        x = np.zeros((B, n, 4))
        x[..., 0] = -50.0 * np.arange(n) + rng.normal(0, 8, (B, n))
        x[..., 1] = rng.normal(0, 8, (B, n))
        x[..., 2] = 100 + rng.normal(0, 1, (B, n))
        x[..., 3] = rng.normal(0, 0.3, (B, n))
        active = np.ones((B, n), bool)
        active[1, 5:] = False
        active[2, 2:] = False
        x[~active] = 0.0
        if trial == 1:
            x[0, 3] = x[0, 2]  # a collision: r_LoS = 0
        kw = dict(r_d=rng.uniform(40, 60, B), v_d=rng.uniform(20, 45, B),
                  leader_target=rng.uniform(size=B) > 0.3,
                  x_target=x[:, 0] + [60.0, 0.0, 0.0, 0.0] + rng.normal(0, 5, (B, 4)),
                  omega_leader=rng.normal(0, 0.1, B))
        a, b = g.commands(x, active, **kw), ref.commands(x, active, **kw)
        for name in ("v", "omega", "v_target"):
            assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-15, atol=1e-15, err_msg=name)
        assert np.isfinite(a.v).all() and np.isfinite(a.omega).all()
