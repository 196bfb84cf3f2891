"""Stochastic robustness against the exactly integrable case (normal gains at straight flight)."""
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import integrate, stats

from analysis import RelativeModel, probability_of_instability, robustness_map

KT, KA = stats.norm(2.0, 2.0), stats.norm(4.0, 2.0)


def exact_unstable(kt, ka, criterion):
    # Straight flight: stable iff K_A > 0 and K_T + K_A > 0 (Routh-Hurwitz); string stable iff
    # also K_A - K_T >= 2. One-dimensional integrals over K_A.
    if criterion == "stability":
        p = integrate.quad(lambda a: ka.pdf(a) * kt.sf(-a), 0, np.inf, epsabs=1e-13)[0]
    else:
        p = integrate.quad(lambda a: ka.pdf(a) * (kt.cdf(a - 2) - kt.cdf(-a)), 1, np.inf, epsabs=1e-13)[0]
    return 1 - p


@pytest.mark.parametrize("criterion", ["stability", "string_stability"])
def test_probability_against_exact_integral(criterion):
    r = probability_of_instability(RelativeModel(), distributions={"k_target": KT, "k_attacker": KA},
                                   samples=40000, seed=3, criterion=criterion, v=30.0, r_d=50.0, omega=0.0)
    p = exact_unstable(KT, KA, criterion)
    lo, hi = r.interval
    assert lo <= p <= hi
    assert lo < r.probability < hi and r.criterion == criterion and r.n_samples == 40000
    assert r.samples["k_target"].shape == (40000,)
    # the speed and separation do not matter at straight flight (the same verdicts)
    r2 = probability_of_instability(RelativeModel(), distributions={"k_target": KT, "k_attacker": KA},
                                    samples=40000, seed=3, criterion=criterion, v=12.0, r_d=80.0, omega=0.0)
    assert np.array_equal(r.unstable, r2.unstable)


def test_seeded_and_random_speed():
    kw = dict(distributions={"k_attacker": stats.norm(4.0, 1.0), "v": stats.uniform(10.0, 30.0)},
              samples=5000, v=None, r_d=50.0, omega=0.05)
    kw.pop("v")
    a = probability_of_instability(RelativeModel(), seed=7, **kw)
    b = probability_of_instability(RelativeModel(), seed=7, **kw)
    assert np.array_equal(a.unstable, b.unstable) and a.probability == b.probability
    assert a.samples["v"].min() >= 10.0


def test_robustness_map_against_exact_integral():
    grid = {"k_target": np.array([1.0, 2.0, 4.0]), "k_attacker": np.array([2.0, 4.0])}
    da = robustness_map(RelativeModel(), grid, gain_sigma=0.5, samples=20000, seed=1, criterion="string_stability",
                        v=30.0, r_d=50.0, omega=0.0)
    assert da.shape == (3, 2)
    for i, kt in enumerate(grid["k_target"]):
        for j, ka in enumerate(grid["k_attacker"]):
            p = exact_unstable(stats.norm(kt, 0.5 * kt), stats.norm(ka, 0.5 * ka), "string_stability")
            assert float(da.interval_low[i, j]) <= p <= float(da.interval_high[i, j])
    assert_allclose(float(da.sel(k_target=4.0, k_attacker=2.0)), 1.0, rtol=0, atol=0.05)


@pytest.mark.parametrize("kwargs, match", [
    ({"distributions": {"k_target": stats.norm}}, "frozen"),
    ({"distributions": {"k_target": 2.0}}, "frozen"),
    ({"distributions": {"gain": stats.norm(2, 1)}}, "not a parameter"),
    ({"distributions": {"v": stats.norm(30, 1)}}, "support"),
    ({"samples": 0}, "samples"),
    ({"criterion": "robust"}, "criterion"),
])
def test_bad_input(kwargs, match):
    base = dict(distributions={"k_target": stats.norm(2, 1)}, samples=10, seed=0, v=30.0, r_d=50.0, omega=0.0)
    base.update(kwargs)
    if "v" in base["distributions"]:
        base.pop("v")
    with pytest.raises(ValueError, match=match):
        probability_of_instability(RelativeModel(), **base)
