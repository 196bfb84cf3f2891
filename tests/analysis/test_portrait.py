"""Phase portraits (Fig. 11): trajectories, convergence, collision event, field slices."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from analysis.portrait import (
    STATE_NAMES,
    PhasePortrait,
    default_initial_states,
    find_phase_portrait,
)
from analysis.relative import RelativeModel

V, RD, OMEGA = 30.0, 50.0, np.radians(3.0)


def rhs_oracle(x, *, v, r_d, omega, kt=2.0, ka=4.0):
    """Eq. 15 (sine lateral law, downstream velocity law) typed from SPEC section 5, numpy."""
    x = np.atleast_2d(x)
    lp, lk, rho = x[:, 0], x[:, 1], x[:, 2]
    v_prev, v_k = v, v * rho / r_d
    omega_k = -(v_k / rho) * (kt * np.sin(lp) + ka * np.sin(lk))
    closing = (v_prev * np.sin(lp) - v_k * np.sin(lk)) / rho
    return np.column_stack([omega - closing, omega_k - closing,
                            v_prev * np.cos(lp) - v_k * np.cos(lk)])


@pytest.fixture(scope="module")
def portrait():
    return find_phase_portrait(RelativeModel(), v=V, r_d=RD, omega=OMEGA)


def test_six_default_trajectories_converge_to_paper_equilibrium(portrait):
    assert isinstance(portrait, PhasePortrait)
    assert len(portrait.trajectories) == 6
    # Closed form for K_A - K_T = 2: rho = r_d, lambda_prev = -lambda_k = asin(omega r_d / 2 v).
    lam = np.arcsin(OMEGA * RD / (2 * V))
    assert_allclose(portrait.equilibrium.state, [lam, -lam, RD], rtol=1e-9, atol=1e-10)
    assert_allclose(np.degrees(lam), 2.50, rtol=0, atol=5e-3)  # the paper's 2.50 deg
    assert portrait.all_converged
    for tr in portrait.trajectories:
        assert not tr.left_physical_range
        assert tr.final_distance <= portrait.tol
        assert_allclose(tr.final_error, 0.0, rtol=0, atol=1e-6)
        assert tr.t[0] == 0.0 and tr.t[-1] == pytest.approx(60.0)
        assert tr.states.shape == (tr.t.size, 3)
    # The six initial states are distinct and spread in every coordinate.
    x0 = np.array([tr.initial_state for tr in portrait.trajectories])
    assert np.ptp(x0[:, 0]) > np.radians(30) and np.ptp(x0[:, 2]) > RD / 2


def test_trajectory_obeys_the_ode():
    # Central differences of a finely sampled trajectory against the independent numpy Eq. 15.
    x0 = default_initial_states([0.0, 0.0, RD], RD)[:1]
    p = find_phase_portrait(RelativeModel(), v=V, r_d=RD, omega=OMEGA, initial_states=x0,
                            t_final=2.0, n_points=2001)
    tr = p.trajectories[0]
    t, x = tr.t, tr.states
    dxdt = (x[2:] - x[:-2]) / (t[2:] - t[:-2])[:, None]
    ref = rhs_oracle(x[1:-1], v=V, r_d=RD, omega=OMEGA)
    scale = np.abs(ref).max(axis=0)
    assert_allclose(dxdt / scale, ref / scale, rtol=1e-5, atol=1e-5)


def test_radau_agrees_with_explicit_reference():
    from scipy.integrate import solve_ivp

    x0 = default_initial_states([0.0, 0.0, RD], RD)[:2]
    p = find_phase_portrait(RelativeModel(), v=V, r_d=RD, omega=OMEGA, initial_states=x0,
                            t_final=10.0, n_points=51)
    for tr, s in zip(p.trajectories, x0):
        ref = solve_ivp(lambda t, x: rhs_oracle(x, v=V, r_d=RD, omega=OMEGA)[0], (0, 10.0), s,
                        method="DOP853", t_eval=tr.t, rtol=1e-11, atol=1e-12)
        assert_allclose(tr.states, ref.y.T, rtol=1e-6, atol=1e-7)


def test_collision_stops_with_event_and_is_marked():
    # Predecessor heading back at the follower, 5 m apart: rho' ~ -v, they collide.
    x0 = [[np.pi - 0.01, 0.0, 5.0]]
    p = find_phase_portrait(RelativeModel(), v=V, r_d=RD, omega=OMEGA, initial_states=x0)
    tr = p.trajectories[0]
    assert tr.left_physical_range and not tr.converged and not p.all_converged
    assert_allclose(tr.states[-1, 2], 1e-3 * RD, rtol=1e-6, atol=1e-9)
    assert tr.t[-1] < 1.0


def test_winding_heading_counts_as_converged():
    # A trajectory that ends 2 pi away in one heading is at the same physical state.
    p = find_phase_portrait(RelativeModel(), v=V, r_d=RD, omega=OMEGA,
                            initial_states=[[3.0, -3.0, 10.0]])
    tr = p.trajectories[0]
    assert tr.converged
    assert_allclose(tr.final_error, 0.0, rtol=0, atol=1e-6)


def test_slice_field_fixed_state_recorded_and_field_matches_oracle(portrait):
    sl = portrait.slice_field(plane=("lambda_prev", "rho"), n=9)
    assert sl.plane == ("lambda_prev", "rho")
    assert list(sl.fixed) == ["lambda_k"]
    assert_allclose(sl.fixed["lambda_k"], portrait.equilibrium.state[1], rtol=1e-12, atol=0)
    assert sl.u.shape == sl.w.shape == (9, 9)
    X, Y = np.meshgrid(sl.x, sl.y)
    pts = np.column_stack([X.ravel(), np.full(X.size, sl.fixed["lambda_k"]), Y.ravel()])
    ref = rhs_oracle(pts, v=V, r_d=RD, omega=OMEGA).reshape(9, 9, 3)
    assert_allclose(sl.u, ref[..., 0], rtol=1e-10, atol=1e-12)
    assert_allclose(sl.w, ref[..., 2], rtol=1e-10, atol=1e-12)
    assert_allclose(sl.derivative, ref, rtol=1e-10, atol=1e-12)
    # The slice covers every trajectory.
    every = np.vstack([tr.states for tr in portrait.trajectories])
    assert sl.x[0] <= every[:, 0].min() and sl.x[-1] >= every[:, 0].max()


def test_slice_field_explicit_fixed_and_ranges(portrait):
    sl = portrait.slice_field(plane=("lambda_prev", "lambda_k"), fixed={"rho": 40.0}, n=5,
                              ranges={"lambda_prev": (-0.5, 0.5), "lambda_k": (-0.2, 0.3)})
    assert sl.fixed == {"rho": 40.0}
    assert_allclose(sl.x, np.linspace(-0.5, 0.5, 5), rtol=0, atol=1e-15)
    assert_allclose(sl.y, np.linspace(-0.2, 0.3, 5), rtol=0, atol=1e-15)
    X, Y = np.meshgrid(sl.x, sl.y)
    ref = rhs_oracle(np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, 40.0)]),
                     v=V, r_d=RD, omega=OMEGA).reshape(5, 5, 3)
    assert_allclose(sl.w, ref[..., 1], rtol=1e-10, atol=1e-12)


def test_field_samples_match_oracle(portrait):
    assert portrait.field_points.shape == portrait.field_vectors.shape
    assert portrait.field_points.shape[1] == 3 and portrait.field_points.shape[0] >= 8
    ref = rhs_oracle(portrait.field_points, v=V, r_d=RD, omega=OMEGA)
    assert_allclose(portrait.field_vectors, ref, rtol=1e-10, atol=1e-12)
    assert np.all(portrait.field_points[:, 2] > 0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"plane": ("lambda_prev", "lambda_prev")}, "plane"),
        ({"plane": ("lambda_prev", "psi")}, "plane"),
        ({"fixed": {"rho": 40.0}}, "fixed"),
        ({"plane": ("lambda_prev", "lambda_k"), "fixed": {"rho": -1.0}}, "rho"),
        ({"n": 1}, "n must"),
        ({"ranges": {"lambda_k": (0, 1)}}, "ranges"),
    ],
)
def test_slice_field_rejects_bad_input(portrait, kwargs, match):
    with pytest.raises(ValueError, match=match):
        portrait.slice_field(**kwargs)


@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        ({"v": 0.0}, ValueError, "v must"),
        ({"r_d": -5.0}, ValueError, "r_d must"),
        ({"omega": float("nan")}, ValueError, "omega"),
        ({"omega": "3"}, TypeError, "omega"),
        ({"initial_states": [[0.0, 0.0]]}, ValueError, "initial_states"),
        ({"initial_states": [[0.0, 0.0, -1.0]]}, ValueError, "rho"),
        ({"t_final": 0.0}, ValueError, "t_final"),
        ({"method": "RK45"}, ValueError, "stiff"),
    ],
)
def test_find_phase_portrait_rejects_bad_input(kwargs, exc, match):
    args = {"v": V, "r_d": RD, "omega": OMEGA, **kwargs}
    with pytest.raises(exc, match=match):
        find_phase_portrait(RelativeModel(), **args)


def test_no_equilibrium_is_a_value_error():
    # |omega| > 2 v / r_d: no symmetric equilibrium of sin(lambda) = omega r_d / (2 v).
    with pytest.raises(ValueError):
        find_phase_portrait(RelativeModel(), v=V, r_d=RD, omega=2.5 * V / RD)


def test_to_dict_is_json_ready(portrait):
    import json

    d = json.loads(json.dumps(portrait.to_dict()))
    assert d["all_converged"] is True and len(d["trajectories"]) == 6
    assert_allclose(d["equilibrium"], portrait.equilibrium.state, rtol=1e-12, atol=0)
    assert STATE_NAMES == ("lambda_prev", "lambda_k", "rho")
