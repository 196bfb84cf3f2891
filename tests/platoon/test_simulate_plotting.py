"""Plots of simulation results: assertions on the returned handles (labels with units, artists)."""
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from platoon import plotting  # noqa: E402
from platoon.config import PathSpec, PlatoonSpec, ScenarioConfig  # noqa: E402
from platoon.simulate import simulate  # noqa: E402


@pytest.fixture(scope="module")
def result():
    cfg = ScenarioConfig(platoons=(PlatoonSpec(agents=3, path=PathSpec("figure8")),), duration_s=5.0)
    return simulate(cfg, seed=2)


@pytest.fixture(autouse=True)
def _close():
    yield
    plt.close("all")


def test_trajectories(result):
    ax = plotting.plot_trajectories(result, estimated=True)
    labels = [l.get_label() for l in ax.lines]
    assert {"P0 agent 1", "P0 agent 2", "P0 agent 3", "P0 path", "P0 virtual target"} <= set(labels)
    assert "P0 agent 3 estimate" in labels
    assert ax.get_xlabel() == "x (m)" and ax.get_ylabel() == "y (m)"
    line = next(l for l in ax.lines if l.get_label() == "P0 agent 2")
    np.testing.assert_array_equal(line.get_xdata(), result.dataset.x_true.values[:, 0, 1, 0])


def test_errors_with_3sigma_bounds(result):
    h = plotting.plot_errors(result, agents=[0, 2])
    assert len(h.error_lines) == 4 and len(h.bound_lines) == 8
    assert h.axes[0].get_ylabel() == "x error (m)" and h.axes[1].get_xlabel() == "time (s)"
    np.testing.assert_allclose(h.bound_lines[0].get_ydata(), 3 * result.dataset.sigma_px.values[:, 0, 0],
                               rtol=1e-12, atol=0)
    with pytest.raises(ValueError, match="not active"):
        plotting.plot_errors(result, agents=[5])


@pytest.mark.parametrize("quantity, axis, unit", [("sigma", "x", "(m)"), ("variance", "cross", "(m$^2$)")])
def test_covariance_names_its_quantity(result, quantity, axis, unit):
    ax = plotting.plot_covariance(result, quantity=quantity, axis=axis)
    assert ax.get_ylabel().startswith("standard deviation" if quantity == "sigma" else "variance")
    assert ax.get_ylabel().endswith(unit)
    assert len(ax.lines) == 3
    with pytest.raises(ValueError, match="quantity must be"):
        plotting.plot_covariance(result, quantity="std")


def test_separation_and_given_axes(result):
    fig, ax = plt.subplots()
    out = plotting.plot_separation(result, ax=ax)
    assert out is ax
    labels = [l.get_label() for l in ax.lines]
    assert "agents 1-2" in labels and "desired $r_d$" in labels
    assert ax.get_ylabel() == "separation to predecessor (m)"


def test_gps_gap_and_rd_curve():
    table = {"agents": [1, 9], "interval_s": [1.0, 120.0], "p_max_m2": [[1.0, 400.0], [1.0, 25.0]]}
    ax = plotting.plot_gps_gap(table, quantity="sigma")
    np.testing.assert_allclose(ax.lines[0].get_ydata(), [1.0, 20.0], rtol=1e-12, atol=0)
    assert "(m)" in ax.get_ylabel()
    ax = plotting.plot_rd_curve([0, 1, 2], [30, 40, 50], samples=([0.5], [35]))
    assert ax.get_xlabel().endswith("(m$^2$)") and len(ax.lines) == 2


def test_animation_gif(result, tmp_path):
    out = plotting.animate_platoon(result, tmp_path / "p.gif", every=10, fps=5)
    assert out.exists() and out.read_bytes()[:3] == b"GIF"
