"""Margins of the pair loop: against control.margin on the same loop, the closed loop against the
pair's Jacobian, the exact delay margin against a Pade bisection and a simulation with the delay."""
import control
import numpy as np
import pytest
from numpy.testing import assert_allclose

from analysis import RelativeModel, delay_margin_map, margins
from analysis.loop_margins import delay_margin_points


@pytest.mark.parametrize("gains, omega", [((2.0, 4.0), 0.0), ((4.0, 4.0), 0.0), ((1.0, 2.0), np.radians(3.0))])
def test_against_control_margin_and_closed_loop(gains, omega):
    model = RelativeModel(*gains)
    m = margins(model, v=30.0, r_d=50.0, omega=omega)
    gm, pm, wg, wp = control.margin(m.loop)
    assert_allclose(m.phase_margin_deg, pm, rtol=1e-9, atol=1e-9)
    assert_allclose(m.crossover_frequency, wp, rtol=1e-9, atol=1e-12)
    # one gain crossover: the exact delay margin is PM / w_c
    assert_allclose(m.delay_margin_s, np.radians(pm) / wp, rtol=1e-9, atol=1e-12)
    assert_allclose(m.delay_margin_pade_s, m.delay_margin_s, rtol=1e-6, atol=1e-9)
    # closing the loop gives back the pair (Eq. 17); at straight flight the spacing mode
    # -v / r_d is not reached by the turn-rate command (minimal realization drops it)
    eq = model.equilibrium(v=30.0, r_d=50.0, omega=omega)
    cl = list(control.feedback(m.loop, 1).poles())
    if omega == 0.0:
        cl.append(-30.0 / 50.0)
    assert_allclose(np.sort_complex(np.array(cl)), np.sort_complex(eq.eigenvalues), rtol=1e-7, atol=1e-9)


def test_delay_in_the_loop():
    m0 = margins(RelativeModel(), v=30.0, r_d=50.0)
    m = margins(RelativeModel(), v=30.0, r_d=50.0, delay_s=0.2)
    assert_allclose(m.delay_margin_s, m0.delay_margin_s - 0.2, rtol=1e-9, atol=1e-12)
    assert_allclose(m.phase_margin_exact_deg, m0.phase_margin_deg - np.degrees(0.2 * m0.crossover_frequency),
                    rtol=1e-9, atol=1e-9)
    assert_allclose(m.phase_margin_deg, m.phase_margin_exact_deg, rtol=1e-6, atol=1e-6)  # Pade order 10
    assert np.isfinite(m.gain_margin) and m.gain_margin > 1


def _simulate_with_delay(model, tau, t_end=24.0, dt=2e-3):
    """Nonlinear Eq. 15 with the follower's turn-rate command delayed by tau (the oracle):
    x' = f(x) + e2 (omega_k(x(t - tau)) - omega_k(x(t))), omega_k = omega + f1 - f0."""
    v, r_d = 30.0, 50.0
    f = lambda x: model.rhs(x, v=v, r_d=r_d, omega=0.0)  # noqa: E731
    lag = int(round(tau / dt))
    x = np.array([0.01, -0.01, r_d])
    hist = [x.copy()] * (lag + 1)
    peak = []
    for _ in range(int(t_end / dt)):
        fx = f(x)
        xd = hist[-(lag + 1)]
        fd = f(xd)
        x = x + dt * (fx + np.array([0.0, (fd[1] - fd[0]) - (fx[1] - fx[0]), 0.0]))
        hist.append(x.copy())
        if len(hist) > lag + 2:
            hist.pop(0)
        peak.append(abs(x[1]))
    peak = np.array(peak)
    n = len(peak) // 4
    return peak[-n:].max() / peak[n:2 * n].max()


def test_delay_margin_against_simulation():
    model = RelativeModel()
    tau = margins(model, v=30.0, r_d=50.0).delay_margin_s
    assert _simulate_with_delay(model, 0.85 * tau) < 0.5  # decays
    assert _simulate_with_delay(model, 1.15 * tau) > 2.0  # grows


def test_map_matches_pointwise():
    grid = {"k_target": np.linspace(0.5, 6.0, 40), "k_attacker": np.linspace(0.5, 8.0, 30)}
    da = delay_margin_map(RelativeModel(), grid, v=30.0, r_d=50.0, omega=np.radians(3.0))
    for i, j in ((0, 0), (10, 20), (39, 29)):
        m = margins(RelativeModel(float(grid["k_target"][i]), float(grid["k_attacker"][j])), v=30.0, r_d=50.0,
                    omega=np.radians(3.0))
        assert_allclose(float(da[i, j]), m.delay_margin_s, rtol=1e-9, atol=1e-12)
    # unstable without delay: margin 0
    assert delay_margin_points(RelativeModel(), v=30.0, r_d=50.0, omega=0.0, k_attacker=-1.0) == 0.0


def test_bad_input():
    with pytest.raises(ValueError, match="delay_s"):
        margins(RelativeModel(), v=30.0, r_d=50.0, delay_s=-0.1)
    with pytest.raises(ValueError, match="v must be"):
        margins(RelativeModel(), v=-1.0, r_d=50.0)
    with pytest.raises(ValueError, match="r_d must be"):
        margins(RelativeModel(), v=30.0, r_d=0.0)
