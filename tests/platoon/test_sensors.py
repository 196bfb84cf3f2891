"""Sensors: radar pairing against brute force, measurement statistics, schedules, validation."""
import itertools

import numpy as np
import pytest
from numpy.testing import assert_allclose

from platoon.loader import load_functions
from platoon.sensors import (
    Measurements,
    SensorNoise,
    find_radar_pairs,
    gps_due,
    simulate_measurements,
    wrap_angle,
)

FNS = load_functions()


def _brute(x, active, r, topology, plat=None):
    B, n, _ = x.shape
    out = []
    for b in range(B):
        for i, j in itertools.permutations(range(n), 2):
            if not (active[b, i] and active[b, j]) or np.linalg.norm(x[b, i, :3] - x[b, j, :3]) > r:
                continue
            same = plat is None or plat[i] == plat[j]
            if topology == "all" or (same and (i == j + 1 or (topology == "predecessor_successor" and j == i + 1))):
                out.append((b, i, j))
    return sorted(out)


@pytest.mark.parametrize("topology", ["predecessor", "predecessor_successor", "all"])
def test_pairs_match_brute_force(rng, topology):
    x = rng.uniform(0, 120, (4, 9, 4))
    active = rng.random((4, 9)) > 0.2
    plat = np.array([0, 0, 0, 1, 1, 1, 1, 2, 2])
    b, i, j = find_radar_pairs(x, active, 50.0, topology, platoon_of_slot=plat)
    assert list(zip(b.tolist(), i.tolist(), j.tolist())) == _brute(x, active, 50.0, topology, None if topology == "all" else plat)


def test_all_topology_never_pairs_across_estimators():
    x = np.zeros((3, 2, 4))  # every agent of every estimator at one point
    b, i, j = find_radar_pairs(x, np.ones((3, 2), bool), 10.0, "all")
    assert b.tolist() == [0, 0, 1, 1, 2, 2] and (i != j).all()


def _inside_chi2(z):
    """Each column of normalized errors: sum of squares inside the two-sided 99.9 % band."""
    from scipy.stats import chi2

    lo, hi = chi2.ppf([0.0005, 0.9995], z.shape[0])
    ss = (z**2).sum(axis=0)
    assert np.all((ss > lo) & (ss < hi)), (ss / z.shape[0], lo / z.shape[0], hi / z.shape[0])


def test_simulated_measurement_statistics(rng):
    noise = SensorNoise()
    B, n = 400, 3
    x = np.zeros((B, n, 4))
    x[..., 0] = [0.0, -30.0, -60.0]
    x[..., 1] = [0.0, 5.0, -5.0]
    x[..., 2] = [300.0, 310.0, 290.0]
    x[..., 3] = [3.1, -3.1, 0.2]
    act = np.ones((B, n), bool)
    gps = np.zeros((B, n), bool)
    gps[:, 0] = True
    pairs = find_radar_pairs(x, act, 55.0, "predecessor_successor")
    m = simulate_measurements(x, act, noise, rng, gps_mask=gps, radar_pairs=pairs)
    # Oracle: Eq. 5-7 in numpy.
    d = x[m.radar_b, m.radar_j, :3] - x[m.radar_b, m.radar_i, :3]
    y_rad = np.column_stack([np.linalg.norm(d, axis=1),
                             wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - x[m.radar_b, m.radar_i, 3]),
                             np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1]))])
    e = m.radar_y - y_rad
    e[:, 1:] = wrap_angle(e[:, 1:])
    sd = np.sqrt(noise.radar_var)
    assert_allclose(e.mean(0) / sd, 0, rtol=0, atol=4 / np.sqrt(len(e)))
    _inside_chi2(e / sd)
    ea = m.alt_y - noise.rho_air * noise.g * x[m.alt_b, m.alt_agent, 2]
    _inside_chi2((ea / noise.altimeter_pa)[:, None])
    eg = m.gps_y - x[m.gps_b, m.gps_agent][:, [0, 1, 3]]
    eg[:, 2] = wrap_angle(eg[:, 2])
    _inside_chi2(eg / np.sqrt(noise.gps_var))
    assert np.all(np.abs(m.gps_y[:, 2]) <= np.pi) and np.all(np.abs(m.radar_y[:, 1]) <= np.pi)
    assert (m.gps_agent == 0).all() and m.counts()["alt"] == B * n


def test_same_seed_bit_identical_and_coincident_agents_do_not_crash():
    x = np.zeros((1, 2, 4))  # collision: zero range
    act = np.ones((1, 2), bool)
    pairs = find_radar_pairs(x, act, 10.0, "predecessor")
    a = simulate_measurements(x, act, SensorNoise(), np.random.default_rng(3), radar_pairs=pairs)
    b = simulate_measurements(x, act, SensorNoise(), np.random.default_rng(3), radar_pairs=pairs)
    assert np.isfinite(a.radar_y).all()
    assert np.array_equal(a.radar_y, b.radar_y) and np.array_equal(a.alt_y, b.alt_y)


def test_gps_schedule():
    t = np.arange(1, 121) * 1.0
    assert gps_due(t, 30.0, 1.0).sum() == 4
    assert gps_due(t, 1.0, 1.0).all()
    assert not gps_due(t, None, 1.0).any()
    assert gps_due(0.0, 120.0, 0.1) is True
    assert gps_due(np.arange(1, 301) * 0.1, 10.0, 0.1).sum() == 3


def test_wrap_angle_half_open_interval():
    assert_allclose(wrap_angle([np.pi, -np.pi, 3 * np.pi, 0.5 - 2 * np.pi]), [np.pi, np.pi, np.pi, 0.5], rtol=1e-12, atol=1e-12)


def test_errors_named():
    with pytest.raises(ValueError, match="radar_range_m"):
        SensorNoise(radar_range_m=0.0)
    with pytest.raises(ValueError, match="topology"):
        find_radar_pairs(np.zeros((1, 2, 4)), np.ones((1, 2), bool), 10.0, "ring")
    with pytest.raises(ValueError, match="sensing_range_m"):
        find_radar_pairs(np.zeros((1, 2, 4)), np.ones((1, 2), bool), -1.0)
    with pytest.raises(ValueError, match="gps_y"):
        Measurements(gps_b=np.array([0]), gps_agent=np.array([0]), gps_y=np.zeros((1, 2)))
    with pytest.raises(TypeError, match="rng"):
        simulate_measurements(np.zeros((1, 2, 4)), np.ones((1, 2), bool), SensorNoise(), 3)
