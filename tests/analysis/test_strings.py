"""String stability: the exact peak against a dense frequency sweep and against the symbolic
straight-flight condition, the map against the pointwise function, bad input."""
import numpy as np
import pytest
import sympy as sp
from numpy.testing import assert_allclose

from analysis import (
    RelativeModel,
    string_stability,
    string_stability_condition,
    string_stability_map,
)
from analysis.strings import STRING_TOL, hinf_points


@pytest.mark.parametrize("gains, omega, channel", [
    ((4.0, 4.0), 0.0, "lateral"), ((2.0, 3.0), 0.0, "lateral"), ((0.5, 1.0), 0.0, "lateral"),
    ((4.0, 4.0), np.radians(3.0), "lateral"), ((3.0, 4.0), np.radians(5.0), "spacing"),
    ((2.0, 4.0), np.radians(3.0), "lateral"),
])
def test_hinf_against_dense_sweep(gains, omega, channel):
    ss = string_stability(RelativeModel(*gains), v=30.0, r_d=50.0, omega=omega, channel=channel)
    w = np.concatenate([[0.0], np.geomspace(1e-4, 1e3, 200001)])
    dense = np.abs(ss.transfer(1j * w))
    # the exact peak is never below any sampled value, and the dense sweep comes within 1e-8
    assert ss.hinf >= dense.max() * (1 - 1e-12)
    assert_allclose(ss.hinf, dense.max(), rtol=1e-8, atol=1e-12)
    if ss.peak_frequency > 0:
        assert_allclose(ss.peak_frequency, w[np.argmax(dense)], rtol=1e-3, atol=1e-6)
    assert_allclose(np.abs(ss.transfer(0j)), ss.magnitude[0] if ss.frequency[0] == 0 else np.abs(ss.transfer(0j)),
                    rtol=1e-12, atol=0)


def test_symbolic_condition_and_paper_gains():
    c = string_stability_condition()
    kt, ka = c.symbols["k_target"], c.symbols["k_attacker"]
    assert sp.simplify(c.boundary - (ka - kt - 2)) == 0
    assert c.margin(2.0, 4.0) == 0.0  # the paper's gains lie on the boundary
    # the closed form G(s) = a (a (K_T + K_A) - K_T s) / (s^2 + a K_A s + a^2 (K_T + K_A))
    s, v, r_d = c.symbols["s"], c.symbols["v"], c.symbols["r_d"]
    a = v / r_d
    closed = a * (a * (kt + ka) - kt * s) / (s**2 + a * ka * s + a**2 * (kt + ka))
    assert sp.simplify(c.transfer - closed) == 0
    ss = string_stability(RelativeModel(2.0, 4.0), v=30.0, r_d=50.0)
    assert ss.string_stable and ss.hinf == pytest.approx(1.0, abs=1e-12) and ss.peak_frequency == 0.0
    assert np.all(ss.magnitude[ss.frequency > 0] < 1.0)


def test_hinf_against_symbolic_condition(rng):
    kt = rng.uniform(-3.0, 10.0, 1500)
    ka = rng.uniform(0.05, 10.0, 1500)
    keep = (kt + ka > 0.05) & (np.abs(ka - kt - 2) > 1e-3)  # stable pairs, away from the boundary
    kt, ka = kt[keep], ka[keep]
    h, peak, sa = hinf_points(RelativeModel(), v=30.0, r_d=50.0, omega=0.0, k_target=kt, k_attacker=ka)
    assert np.all(sa < 0)
    assert np.array_equal(h <= 1 + STRING_TOL, ka - kt >= 2)
    # the closed-form peak where string unstable: |G|^2 = (S^2 + K_T^2 x^2) / ((S - x^2)^2 + K_A^2 x^2)
    S = kt + ka

    def g2(x):
        return (S**2 + kt**2 * x**2) / ((S - x**2) ** 2 + ka**2 * x**2)

    x = np.linspace(0.0, 30.0, 3001)[:, None]
    i = np.argmax(g2(x), axis=0)
    lo, hi = np.maximum(x[i, 0] - 0.01, 0.0), x[i, 0] + 0.01
    for _ in range(80):  # ternary search on the unimodal bracket
        m1, m2 = lo + (hi - lo) / 3, hi - (hi - lo) / 3
        left = g2(m1) < g2(m2)
        lo, hi = np.where(left, m1, lo), np.where(left, hi, m2)
    assert_allclose(h, np.sqrt(np.maximum(g2(0.5 * (lo + hi)), 1.0)), rtol=1e-9, atol=1e-12)


def test_map_matches_pointwise_and_shape():
    grid = {"k_target": np.linspace(0.5, 6.0, 100), "k_attacker": np.linspace(0.5, 8.0, 100)}
    da = string_stability_map(RelativeModel(), grid, v=30.0, r_d=50.0, omega=np.radians(3.0))
    assert da.shape == (100, 100) and da.dims == ("k_target", "k_attacker")
    for i, j in ((3, 7), (50, 60), (99, 0), (20, 90)):
        m = RelativeModel(float(grid["k_target"][i]), float(grid["k_attacker"][j]))
        ss = string_stability(m, v=30.0, r_d=50.0, omega=np.radians(3.0))
        assert_allclose(float(da[i, j]), ss.hinf, rtol=1e-9, atol=1e-12)
        assert bool(da.string_stable[i, j]) == ss.string_stable
    da2 = string_stability_map(RelativeModel(), {"v": [20.0, 40.0], "omega": [0.0, 0.05]}, r_d=50.0)
    assert da2.dims == ("v", "omega") and np.all(np.isfinite(da2.values))


@pytest.mark.parametrize("kwargs, match", [
    ({"v": 0.0, "r_d": 50.0}, "v must be"),
    ({"v": 30.0, "r_d": -5.0}, "r_d must be"),
    ({"v": 30.0, "r_d": 50.0, "channel": "vertical"}, "channel"),
    ({"v": 30.0, "r_d": 50.0, "frequencies": [-1.0]}, "frequencies"),
])
def test_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        string_stability(RelativeModel(), **kwargs)


def test_bad_input_map_and_channel():
    with pytest.raises(ValueError, match="downstream"):
        string_stability(RelativeModel(velocity="upstream"), v=30.0, r_d=50.0, channel="spacing")
    with pytest.raises(ValueError, match="two axes"):
        string_stability_map(RelativeModel(), {"v": [1.0]}, r_d=50.0, omega=0.0)
    with pytest.raises(ValueError, match="required"):
        string_stability_map(RelativeModel(), {"k_target": [1.0], "k_attacker": [4.0]}, v=30.0)
    with pytest.raises(ValueError, match="v must be"):
        string_stability_map(RelativeModel(), {"v": [0.0, 1.0], "omega": [0.0]}, r_d=50.0)
