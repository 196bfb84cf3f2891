"""Statistical consistency of the centralized EKF over seeded Monte Carlo runs (SPEC 3, 6).

The Monte Carlo runs are the batch axis of one :class:`CentralizedEKF` (``B`` = runs). The
truth simulator below is independent of the generated functions: Eq. 4 written in numpy,
Euler with a 0.01 s step, inputs perturbed by white noise of spectral density ``q`` sampled as
``N(0, q / dt)``.
"""
import numpy as np
import pytest
from scipy.stats import chi2

from platoon.ekf import CentralizedEKF
from platoon.sensors import SensorNoise, find_radar_pairs, gps_due, simulate_measurements

Q_V, Q_OMEGA = 0.25, 0.0065**2  # m^2/s, rad^2/s (SPEC 6 calibrated defaults)
P0 = np.diag([4.0, 4.0, 1.0, np.deg2rad(1.0) ** 2])


#: The paper's filter: standard EKF, Eq. 2's Euler prediction, no gate.
PAPER = dict(kind="ekf", prediction="euler", gate_probability="off")


def monte_carlo(seed, runs, T, *, n=4, gps_until=None, omega_deg=1.0, record=(), **filter_kw):
    """Run ``runs`` independent truths and filters for ``T`` steps of 1 s.

    Returns per step: per-agent NEES summed over runs (n,), NIS summed over runs, dof summed
    over runs, and the filter (for the last step).
    """
    rng = np.random.default_rng(seed)
    noise = SensorNoise()
    x = np.zeros((runs, n, 4))
    x[..., 0] = -50.0 * np.arange(n)
    x[..., 2] = 300.0
    u = np.zeros((runs, n, 2))
    u[..., 0] = 30.0
    u[..., 1] = np.deg2rad(omega_deg)
    active = np.ones((runs, n), bool)
    x0 = x + rng.standard_normal(x.shape) * np.sqrt(np.diag(P0))
    ekf = CentralizedEKF(x0, np.broadcast_to(P0, (runs, n, 4, 4)), q_v=Q_V, q_omega=Q_OMEGA,
                         noise=noise, **filter_kw)
    dtf, nf = 0.01, 100
    out = []
    for k in range(1, T + 1):
        for _ in range(nf):
            v = u[..., 0] + rng.standard_normal((runs, n)) * np.sqrt(Q_V / dtf)
            w = u[..., 1] + rng.standard_normal((runs, n)) * np.sqrt(Q_OMEGA / dtf)
            psi = x[..., 3].copy()
            x[..., 0] += dtf * v * np.cos(psi)
            x[..., 1] += dtf * v * np.sin(psi)
            x[..., 3] += dtf * w
        ekf.predict(u, 1.0, 10)
        gps = np.zeros((runs, n), bool)
        if gps_until is None or k <= gps_until:
            gps[:, 0] = gps_due(float(k), 1.0, 1.0)
        pairs = find_radar_pairs(x, active, 55.0, "predecessor_successor")
        meas = simulate_measurements(x, active, noise, rng, gps_mask=gps, radar_pairs=pairs)
        info = ekf.update(meas)
        out.append((ekf.nees_xy(x).sum(axis=0), info.nis.sum(), int(info.dof.sum())))
        if k in record:
            out[-1] += (ekf.x.copy(), ekf.P.copy())
    return out, ekf


@pytest.mark.parametrize("kind", ["ekf", "oc-ekf", "invariant"])
def test_nees_and_nis_inside_chi2_95_bounds_short_scenario(kind):
    """Leader GPS every 1 s, 4 agents, 40 runs, 30 s (steps 5-30 checked, Bar-Shalom's tests).

    * each step's run-averaged per-agent x-y NEES (2 dof) and NIS fall inside the two-sided
      95 % chi-square band in at least 85 % of the (step, agent) cases (95 % expected);
    * each agent's time average of the run-averaged NEES is inside the one-step band;
    * the NIS pooled over steps and runs is inside the 95 % band of chi-square(total dof)
      (innovations of a consistent filter are white, so the pooled sum is chi-square).
    """
    runs = 40
    out, _ = monte_carlo(11, runs, 30, kind=kind, gate_probability="off")
    out = out[4:]
    lo, hi = chi2.ppf([0.025, 0.975], 2 * runs)
    nees = np.array([o[0] for o in out])  # (steps, agents), summed over runs
    nis = np.array([o[1] for o in out])
    dof = np.array([o[2] for o in out])
    inside = (nees > lo) & (nees < hi)
    assert inside.mean() >= 0.85, (inside.mean(), nees / runs)
    assert np.all((nees.mean(axis=0) > lo) & (nees.mean(axis=0) < hi)), nees.mean(axis=0) / runs
    nis_inside = (nis > chi2.ppf(0.025, dof)) & (nis < chi2.ppf(0.975, dof))
    assert nis_inside.mean() >= 0.85, nis_inside.mean()
    plo, phi = chi2.ppf([0.025, 0.975], dof.sum())
    assert plo < nis.sum() < phi, (nis.sum() / dof.sum(), plo / dof.sum(), phi / dof.sum())


def test_overconfident_after_long_gap_documented():
    """Known property of the standard EKF (SPEC 6; README "Real data: MR.CLAM" section):
    after 10 s of leader GPS and then 120 s without, the average per-agent x-y NEES over 100
    runs is above the upper 95 % chi-square bound (measured 13-44 against 2.41 with this seed):
    the filter is overconfident. The bound is not widened; this test fails if that changes."""
    runs = 100
    out, _ = monte_carlo(3, runs, 130, gps_until=10, **PAPER)
    hi = chi2.ppf(0.975, 2 * runs) / runs
    nees_avg = out[-1][0] / runs
    print(f"NEES after a 120 s GPS gap, per agent: {np.round(nees_avg, 2)}; upper bound {hi:.2f}")
    assert np.all(nees_avg > hi), (nees_avg, hi)
    # With GPS still on, the same runs were consistent (sanity of the comparison).
    lo10, hi10 = chi2.ppf([0.025, 0.975], 2 * runs) / runs
    assert np.all(out[9][0] / runs < 1.5 * hi10)


@pytest.mark.parametrize("kind", ["oc-ekf", "invariant"])
def test_consistent_through_a_long_gap(kind):
    """The observability-constrained and the invariant EKF (exact prediction) after 10 s of
    leader GPS and 120 s without: over 100 runs, each agent's run-averaged x-y NEES averaged
    over the last 30 s of the gap lies in the two-sided 95 % band of one step (the paper's
    filter: far above the band, test above; measured with this seed, invariant: 1.96, 2.31,
    1.79, 2.22 against the band 1.63-2.41; the standard EKF with the exact prediction 12-28).
    The default gate matters here: pairs that come back into radar range after drifting apart
    give range innovations of 100 m that the linearized update overshoots (without the gate
    agent 2 reaches 2.66)."""
    runs = 100
    out, _ = monte_carlo(3, runs, 130, gps_until=10, kind=kind, prediction="exact")
    lo, hi = chi2.ppf([0.025, 0.975], 2 * runs) / runs
    nees = np.array([o[0] for o in out[-30:]]) / runs  # (steps, agents)
    print(f"{kind}: time-mean NEES over the last 30 s of the gap {np.round(nees.mean(0), 2)}")
    assert np.all((nees.mean(axis=0) > lo) & (nees.mean(axis=0) < hi)), (nees.mean(axis=0), lo, hi)


def test_ten_minute_outage_finite_and_positive_definite():
    out, ekf = monte_carlo(5, 3, 600, gps_until=0)
    assert all(np.isfinite(o[0]).all() and np.isfinite(o[1]) for o in out)
    assert np.isfinite(ekf.x).all() and np.isfinite(ekf.P).all()
    np.testing.assert_allclose(ekf.P, ekf.P.transpose(0, 2, 1), rtol=0, atol=0)
    eig = np.linalg.eigvalsh(ekf.P)
    assert eig.min() > 0, eig.min()


def test_same_seed_bit_identical():
    a, fa = monte_carlo(7, 3, 8, record=(8,))
    b, fb = monte_carlo(7, 3, 8, record=(8,))
    assert np.array_equal(fa.x, fb.x) and np.array_equal(fa.P, fb.P)
    for ra, rb in zip(a, b):
        assert np.array_equal(ra[0], rb[0]) and ra[1] == rb[1]
    c, fc = monte_carlo(8, 3, 8)
    assert not np.array_equal(fa.x, fc.x)
