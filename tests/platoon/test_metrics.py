"""Metrics against direct computations."""
import numpy as np
from numpy.testing import assert_allclose

from platoon import metrics
from platoon.paths import Straight


def test_rmse_ignores_nan():
    e = np.array([[3.0, np.nan], [4.0, np.nan]])
    assert_allclose(metrics.rmse(e), [np.sqrt(12.5), np.nan], rtol=1e-12, atol=0)


def test_path_frame_variance_rotation(rng):
    A = rng.standard_normal((20, 2, 2))
    P = A @ A.transpose(0, 2, 1)
    h = rng.uniform(-np.pi, np.pi, 20)
    along, cross = metrics.path_frame_variance(P[:, 0, 0], P[:, 1, 1], P[:, 0, 1], h)
    t = np.stack([np.cos(h), np.sin(h)], 1)
    c = np.stack([-np.sin(h), np.cos(h)], 1)
    assert_allclose(along, np.einsum("ki,kij,kj->k", t, P, t), rtol=1e-12, atol=1e-12)
    assert_allclose(cross, np.einsum("ki,kij,kj->k", c, P, c), rtol=1e-12, atol=1e-12)


def test_path_errors_straight():
    p = np.zeros((2, 1, 2, 2))
    p[:, 0, 0] = [[10.0, 3.0], [20.0, -1.0]]
    p[:, 0, 1] = np.nan
    s, e, h = metrics.path_errors([Straight()], p, np.array([[True, False]]))
    assert_allclose(s[:, 0, 0], [10.0, 20.0], rtol=1e-12, atol=1e-12)
    assert_allclose(e[:, 0, 0], [3.0, -1.0], rtol=1e-12, atol=1e-12)
    assert np.isnan(e[:, 0, 1]).all()


def test_p_max_and_pairwise_separation():
    vx = np.array([[[1.0, 5.0, 9.0]]])
    vy = np.array([[[2.0, 3.0, 99.0]]])
    assert_allclose(metrics.p_max(vx, vy, np.array([[True, True, False]])), [[5.0]], rtol=0, atol=0)
    x = np.zeros((1, 3, 4))
    x[0, :, 0] = [0.0, 10.0, 13.0]
    assert_allclose(metrics.pairwise_separation(x, np.ones((1, 3), bool)), [3.0], rtol=0, atol=1e-12)
    assert_allclose(metrics.pairwise_separation(x, np.array([[True, True, False]])), [10.0], rtol=0, atol=1e-12)


def test_collision_intervals():
    sep = np.array([5.0, 0.5, 0.2, 3.0, 0.1, 4.0])
    assert metrics.collisions_from_separation(sep, 1.0) == 2


def test_chi2_bounds_cover_seeded_samples(rng):
    lo, hi = metrics.chi2_mean_bounds(2, 500)
    means = rng.chisquare(2, (400, 500)).mean(axis=1)
    inside = np.mean((means >= lo) & (means <= hi))
    assert 0.92 <= inside <= 0.98
    frac = metrics.fraction_inside(rng.chisquare(3, 20000), 3)
    assert_allclose(frac, 0.95, rtol=0, atol=0.01)
