"""PlatoonChain: the interconnected linearization against central differences of the nonlinear
chain, the steady motion, and the agent-to-agent transfer against the pair's G(s)."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from analysis import PlatoonChain, RelativeModel, string_stability


def _central(nl, x0, u0, h=1e-6):
    """Central differences of the nonlinear chain's dynamics and outputs (the oracle)."""
    f = lambda x, u: nl._rhs(0.0, x, u)  # noqa: E731
    g = lambda x, u: nl._out(0.0, x, u)  # noqa: E731
    cols = lambda fun, z, other, first: np.column_stack([  # noqa: E731
        (fun(z + h * e, other) - fun(z - h * e, other)) / (2 * h) if first
        else (fun(other, z + h * e) - fun(other, z - h * e)) / (2 * h) for e in np.eye(z.size)])
    return cols(f, x0, u0, True), cols(f, u0, x0, False), cols(g, x0, u0, True), cols(g, u0, x0, False)


@pytest.mark.parametrize("omega, gains", [(0.0, (2.0, 4.0)), (np.radians(3.0), (2.0, 4.0)),
                                          (np.radians(3.0), (3.0, 4.0))])
def test_linearization_matches_central_differences(omega, gains):
    chain = PlatoonChain(RelativeModel(*gains), 4)
    lin = chain.linearize(v=30.0, r_d=50.0, omega=omega)
    nl = chain.nonlinear_system(v=30.0, r_d=50.0, omega=omega)
    x0 = nl.equilibrium.z.ravel()
    u0 = np.zeros(nl.ninputs)
    u0[0], u0[1] = omega, 30.0
    # the steady motion is an equilibrium of the nonlinear chain in the moving frame
    assert_allclose(nl._rhs(0.0, x0, u0), 0.0, rtol=0, atol=1e-10)
    A, B, C, D = _central(nl, x0, u0)
    assert_allclose(lin.A, A, rtol=1e-6, atol=1e-7)
    assert_allclose(lin.B, B, rtol=1e-6, atol=1e-7)
    assert_allclose(lin.C, C, rtol=1e-6, atol=1e-7)
    assert_allclose(lin.D, D, rtol=1e-6, atol=1e-7)
    assert list(lin.input_labels) == chain.input_labels
    assert list(lin.output_labels) == chain.output_labels
    assert lin.nstates == 12 and lin.ninputs == 2 + 2 * 4 and lin.noutputs == 2 * 4 - 1


def test_turn_with_unequal_separation_changes_speeds_down_the_chain():
    m = RelativeModel(3.0, 4.0)  # K_A - K_T != 2: rho != r_d in a turn
    eq = PlatoonChain(m, 5).equilibrium(v=30.0, r_d=50.0, omega=np.radians(3.0))
    u = m.equilibrium(v=30.0, r_d=50.0, omega=np.radians(3.0)).state[2] / 50.0
    assert abs(u - 1) > 1e-4
    # oracle: every pair depends on w = omega r_d / v_prev only; agents fly concentric circles
    R = eq.speed / np.radians(3.0)
    center = np.array([0.0, 30.0 / np.radians(3.0)])
    assert_allclose(np.hypot(*(eq.z[:, :2] - center).T), R, rtol=1e-9, atol=1e-8)
    assert_allclose(eq.speed[1] / eq.speed[0], u, rtol=1e-12, atol=0)


def test_agent_to_agent_transfer_is_the_pairs_G():
    # The chain (inertial, guidance + motion models) against the pair (relative model): at
    # straight flight Y_k / Y_{k-1} = G(s) from the leader's turn-rate command.
    lin = PlatoonChain(RelativeModel(4.0, 4.0), 4).linearize(v=30.0, r_d=50.0, omega=0.0)
    G = string_stability(RelativeModel(4.0, 4.0), v=30.0, r_d=50.0).transfer
    w = np.array([0.05, 0.3, 1.2, 4.0])
    H = np.array([lin(1j * wi) for wi in w])  # (m, outputs, inputs)
    for k in (1, 2, 3):
        ratio = H[:, k, 0] / H[:, k - 1, 0]
        assert_allclose(ratio, G(1j * w), rtol=1e-8, atol=1e-10)
    # spacing errors do not respond to the lateral command at straight flight (decoupled)
    assert_allclose(np.abs(H[:, 4:, 0]), 0.0, rtol=0, atol=1e-9)


@pytest.mark.parametrize("kwargs, match", [
    ({"n_agents": 1}, "n_agents"), ({"n_agents": 2.5}, "n_agents"),
])
def test_bad_agents(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        PlatoonChain(RelativeModel(), **kwargs)


def test_bad_input():
    with pytest.raises(ValueError, match="downstream"):
        PlatoonChain(RelativeModel(velocity="upstream"), 3)
    with pytest.raises(TypeError, match="RelativeModel"):
        PlatoonChain("model", 3)
    with pytest.raises(ValueError, match="v must be"):
        PlatoonChain(RelativeModel(), 3).linearize(v=0.0, r_d=50.0)
    with pytest.raises(ValueError, match="r_d must be"):
        PlatoonChain(RelativeModel(), 3).linearize(v=30.0, r_d=-1.0)


@pytest.mark.parametrize("omega", [0.0, np.radians(3.0)])
def test_cascade_equals_interconnect(omega):
    chain = PlatoonChain(RelativeModel(3.0, 4.0), 5)
    a = chain.linearize(v=30.0, r_d=50.0, omega=omega, method="interconnect")
    b = chain.linearize(v=30.0, r_d=50.0, omega=omega, method="cascade")
    for m in "ABCD":
        assert_allclose(getattr(b, m), getattr(a, m), rtol=1e-12, atol=1e-14)
    with pytest.raises(ValueError, match="method"):
        chain.linearize(v=30.0, r_d=50.0, method="fast")


def test_long_chain_is_a_power_of_G():
    lin = PlatoonChain(RelativeModel(), 200).linearize(v=30.0, r_d=50.0)
    assert lin.nstates == 600 and lin.noutputs == 399
    G = string_stability(RelativeModel(), v=30.0, r_d=50.0).transfer
    w = 0.3
    H = lin(1j * w)[:200, 0]
    assert_allclose(H[150:] / H[149:-1], G(1j * w), rtol=1e-7, atol=1e-12)
