"""The estimator explorer's callbacks, called with values (no browser, no widget clicks)."""
import math

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from numpy.testing import assert_allclose  # noqa: E402

from platoon.explore import estimator_explorer, find_covariance_growth  # noqa: E402
from platoon.plotting import covariance_growth_axes, plot_covariance_growth  # noqa: E402

SHORT = {"duration_s": 25.0, "sizes": (1, 3)}


@pytest.fixture(autouse=True)
def _close():
    yield
    plt.close("all")


@pytest.fixture(scope="module")
def growth():
    return find_covariance_growth(agents=3, gps_interval_s=10.0, **SHORT)


def test_shapes_sizes_and_padding(growth):
    assert list(growth.sizes) == [1, 3] and growth.agents == 3 and growth.index == 1
    T = growth.time_s.size
    assert growth.sigma_m.shape == (T, 2, 3) and growth.p_max_m2.shape == (T, 2)
    assert np.isnan(growth.sigma_m[:, 0, 1:]).all()  # the 1-agent platoon's padded slots
    assert np.isfinite(growth.sigma_m[:, 1, :]).all()
    assert_allclose(growth.time_s[-1], 25.0, rtol=0, atol=0.11)


def test_p_is_the_largest_variance_of_the_platoon(growth):
    # Eq. 12's P: the largest px or py variance of the platoon's agents (invariant).
    assert_allclose(growth.p_max_m2, np.nanmax(growth.sigma_m ** 2, axis=2), rtol=1e-12, atol=1e-12)
    assert_allclose(growth.sigma_platoon_m, np.sqrt(growth.p_max_m2[:, 1]), rtol=1e-12, atol=0)
    assert_allclose(growth.peak_sigma_m, np.sqrt(growth.p_max_m2.max(axis=0)), rtol=1e-12, atol=0)
    assert growth.sigma_max_m == growth.peak_sigma_m[1]


def test_fixes_every_interval_and_the_uncertainty_drops_at_each(growth):
    assert_allclose(growth.fix_times_s, [10.0, 20.0], rtol=0, atol=1e-9)
    s = growth.sigma_platoon_m
    for t_fix in growth.fix_times_s:
        k = int(np.searchsorted(growth.time_s, t_fix))
        assert s[k + 1] < 0.5 * s[k - 1]  # the fix collapses the leader's and so P's growth
    # Between fixes only radar and altimeters: the uncertainty grows again.
    k10, k19 = (int(np.searchsorted(growth.time_s, t)) for t in (11.0, 19.0))
    assert s[k19] > 2 * s[k10]


def test_more_agents_hold_the_uncertainty_down(growth):
    # Fig. 7's trend: the radar between agents shares the leader's fixes.
    assert growth.peak_sigma_m[1] < growth.peak_sigma_m[0]


def test_selecting_another_size_reuses_the_run(growth):
    one = find_covariance_growth(agents=1, gps_interval_s=10.0, **SHORT)
    assert one.sigma_m is growth.sigma_m and one.index == 0  # cached per interval
    assert_allclose(one.sigma_max_m, growth.peak_sigma_m[0], rtol=1e-12, atol=0)
    added = find_covariance_growth(agents=2, gps_interval_s=10.0, **SHORT)
    assert list(added.sizes) == [1, 2, 3]


def test_no_gps():
    g = find_covariance_growth(agents=1, gps_interval_s=None, duration_s=12.0, sizes=(1,))
    assert math.isinf(g.gps_interval_s) and g.fix_times_s.size == 0
    assert np.all(np.diff(g.sigma_platoon_m[10:]) >= -1e-9)  # grows without fixes


@pytest.mark.parametrize("kwargs, exc", [
    ({"agents": 0}, ValueError), ({"agents": 2.5}, TypeError), ({"gps_interval_s": -1.0}, ValueError),
    ({"gps_interval_s": "10"}, TypeError), ({"duration_s": 0.0}, ValueError),
    ({"sizes": (0, 2)}, ValueError),
])
def test_bad_input_is_refused(kwargs, exc):
    with pytest.raises(exc):
        find_covariance_growth(**kwargs)


def test_plot_handles(growth):
    art = plot_covariance_growth(growth, axes=covariance_growth_axes())
    assert len(art.agents) == 3 and len(art.fixes) == 2
    assert_allclose(art.platoon.get_ydata(), growth.sigma_platoon_m, rtol=0, atol=0)
    assert_allclose(art.peak.get_ydata(), growth.peak_sigma_m, rtol=0, atol=0)
    assert_allclose(art.selected.get_xydata(), [[3, growth.sigma_max_m]], rtol=1e-12, atol=0)
    assert art.time.get_xlabel() == "time (s)" and "(m)" in art.time.get_ylabel()
    assert "every 10 s" in art.time.get_title()
    fig = art.figure
    plot_covariance_growth(growth, axes=covariance_growth_axes(fig))
    assert len(fig.axes) == 2
    with pytest.raises(TypeError):
        plot_covariance_growth({"sigma_m": 1})
    with pytest.raises(ValueError):
        plot_covariance_growth(growth, axes=covariance_growth_axes()[:1])


def test_widget_explorer_redraws_on_slider_changes(monkeypatch):
    pytest.importorskip("ipywidgets")
    import platoon.explore as ex

    calls = []
    real = ex.find_covariance_growth

    def short(**kw):  # the widget's values, a short flight
        calls.append(kw)
        return real(duration_s=15.0, sizes=(1, 2), **kw)

    monkeypatch.setattr(ex, "find_covariance_growth", short)
    box = estimator_explorer(agents=2, gps_interval_s=5.0)
    assert box.growth.agents == 2 and box.growth.gps_interval_s == 5.0
    box.controls["agents"].value = 1  # what a slider drag does
    assert box.growth.agents == 1 and calls[-1] == {"agents": 1, "gps_interval_s": 5.0}
    g = box.update(gps_interval_s=10.0)
    assert g is box.growth and g.gps_interval_s == 10.0 and "10 s" in box.children[1].value
    with pytest.raises(ValueError):
        box.update(interval=3)
