"""The stability explorer's callbacks, called with values (no browser, no widget clicks)."""
import math

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from numpy.testing import assert_allclose  # noqa: E402

from analysis.explore import find_stability_view, stability_explorer  # noqa: E402
from analysis.plotting import plot_stability_view, stability_view_axes  # noqa: E402

# Integer gain grid (step 1) so that the paper's gains (2, 4) are a node of the map.
GRID = {"k_target": (-6.0, 10.0, 17), "k_attacker": (-3.0, 10.0, 14)}


@pytest.fixture(autouse=True)
def _close():
    yield
    plt.close("all")


@pytest.fixture(scope="module")
def paper_view():
    return find_stability_view(k_target=2.0, k_attacker=4.0, v=30.0, r_d=50.0, omega_deg=3.0,
                               map_grid=GRID, t_final=30.0)


def test_eigenvalues_are_those_of_the_jacobian_at_the_closed_form_equilibrium(paper_view):
    # Sine law with K_A - K_T = 2: equilibrium [l, -l, r_d] with sin(l) = omega r_d / (2 v).
    lam = math.asin(math.radians(3.0) * 50.0 / (2 * 30.0))
    assert_allclose(paper_view.equilibrium.state, [lam, -lam, 50.0], rtol=1e-9, atol=1e-10)
    ev = np.linalg.eigvals(paper_view.equilibrium.A)
    assert_allclose(np.sort_complex(paper_view.eigenvalues), np.sort_complex(ev), rtol=1e-9, atol=1e-12)
    assert_allclose(paper_view.spectral_abscissa, ev.real.max(), rtol=1e-9, atol=1e-12)
    assert paper_view.stable and paper_view.point == (2.0, 4.0)
    assert "stable" in paper_view.message and "6 of 6" in paper_view.message


def test_map_at_the_current_point_equals_the_eigenvalue_computation(paper_view):
    da = paper_view.stability_map
    assert da.dims == ("k_target", "k_attacker") and da.shape == (17, 14)
    assert_allclose(float(da.sel(k_target=2.0, k_attacker=4.0)), paper_view.spectral_abscissa,
                    rtol=1e-7, atol=1e-9)
    assert_allclose(da.attrs["omega"], math.radians(3.0), rtol=1e-12, atol=0)


def test_moving_a_gain_moves_the_point_but_keeps_the_map(paper_view):
    other = find_stability_view(k_target=-4.0, k_attacker=1.0, v=30.0, r_d=50.0, omega_deg=3.0,
                                map_grid=GRID, portrait=False)
    assert other.stability_map is paper_view.stability_map  # cached: depends on v, r_d, omega only
    assert not other.stable and other.spectral_abscissa > 0
    assert_allclose(float(other.stability_map.sel(k_target=-4.0, k_attacker=1.0)),
                    other.spectral_abscissa, rtol=1e-7, atol=1e-9)
    faster = find_stability_view(v=20.0, map_grid=GRID, portrait=False)
    assert faster.stability_map is not paper_view.stability_map
    assert faster.stability_map.attrs["v"] == 20.0


def test_turn_too_tight_gives_no_equilibrium_but_a_map():
    # Symmetric equilibrium needs omega r_d / (2 v) <= 1: omega <= 1.2 rad/s = 68.75 deg/s.
    crit = math.degrees(2 * 30.0 / 50.0)
    inside = find_stability_view(omega_deg=crit - 0.5, map_grid=GRID, portrait=False)
    lam = math.asin(math.radians(crit - 0.5) * 50.0 / 60.0)
    assert_allclose(inside.equilibrium.state[0], lam, rtol=1e-8, atol=1e-10)
    none = find_stability_view(omega_deg=crit + 0.5, map_grid=GRID)
    assert none.equilibrium is None and none.portrait is None and not none.stable
    assert math.isnan(none.spectral_abscissa) and none.eigenvalues.size == 0
    assert none.message.startswith("no equilibrium")
    assert none.stability_map.shape == (17, 14)


@pytest.mark.parametrize("kwargs, exc", [
    ({"v": 0.0}, ValueError), ({"r_d": -1.0}, ValueError), ({"k_target": "2"}, TypeError),
    ({"omega_deg": float("nan")}, ValueError), ({"lateral": "cosine"}, ValueError),
    ({"map_grid": {"k_target": (0, 1, 5)}}, ValueError),
    ({"map_grid": {"k_target": (1, 0, 5), "k_attacker": (0, 1, 5)}}, ValueError),
])
def test_bad_input_is_refused(kwargs, exc):
    with pytest.raises(exc):
        find_stability_view(portrait=False, **kwargs)


def test_plot_draws_eigenvalues_slice_and_the_point(paper_view):
    art = plot_stability_view(paper_view, axes=stability_view_axes())
    assert len(art.axes) == 3 and art.figure is art.axes[0].figure
    assert_allclose(art.point.get_xydata(), [[2.0, 4.0]], rtol=0, atol=1e-12)
    assert art.point.get_markerfacecolor() == "gold"  # filled: stable
    re = np.concatenate([p.get_offsets()[:, 0] for p in art.eigenvalues.points])
    assert_allclose(np.sort(re), np.sort(paper_view.eigenvalues.real), rtol=1e-12, atol=1e-12)
    assert len(art.portrait.trajectories[0]) == 6
    assert "(deg)" in art.axes[1].get_xlabel() and "(m)" in art.axes[1].get_ylabel()
    assert "v = 30 m/s" in art.axes[2].get_title()
    # Redrawing into the same figure replaces the axes instead of adding more.
    fig = art.figure
    again = plot_stability_view(paper_view, axes=stability_view_axes(fig))
    assert again.figure is fig and len(fig.axes) == 4  # 3 panels and the map's colorbar


def test_plot_without_equilibrium_says_so():
    view = find_stability_view(omega_deg=80.0, map_grid=GRID)
    art = plot_stability_view(view)
    assert art.eigenvalues is None and art.portrait is None
    assert "no equilibrium" in art.axes[0].texts[0].get_text()
    assert art.point.get_markerfacecolor() == "none"
    with pytest.raises(TypeError):
        plot_stability_view(object())
    with pytest.raises(ValueError):
        plot_stability_view(view, axes=stability_view_axes()[:2])


def test_widget_explorer_redraws_on_slider_changes():
    pytest.importorskip("ipywidgets")
    box = stability_explorer(omega_deg=3.0)
    assert box.view.stable and box.view.params["k_target"] == 2.0
    box.controls["k_target"].value = -4.0  # what a slider drag does
    box.controls["k_attacker"].value = 1.0
    assert box.view.point == (-4.0, 1.0) and not box.view.stable
    view = box.update(k_target=2.0, k_attacker=4.0, v=25.0)
    assert view is box.view and view.params["v"] == 25.0 and view.stable
    assert "spectral abscissa" in box.children[1].value
    with pytest.raises(ValueError):
        box.update(gain=1.0)
    with pytest.raises(ValueError):
        stability_explorer(speed=3.0)
