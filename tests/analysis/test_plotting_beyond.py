"""Plots of string stability, amplification, robustness and delay margins: handles and labels."""
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from analysis import (  # noqa: E402
    RelativeModel,
    delay_margin_map,
    robustness_map,
    string_stability,
    string_stability_map,
)
from analysis.plotting import (  # noqa: E402
    plot_delay_margin_map,
    plot_robustness_map,
    plot_string_amplification,
    plot_string_bode,
    plot_string_stability_map,
)

GRID = {"k_target": np.linspace(0.5, 6.0, 8), "k_attacker": np.linspace(0.5, 8.0, 9)}


def test_string_map_and_bode():
    da = string_stability_map(RelativeModel(), GRID, v=30.0, r_d=50.0, omega=0.0)
    art = plot_string_stability_map(da)
    assert art.contour is not None and len(art.lines) == 2  # boundary K_A - K_T = 2 and the paper's gains
    assert "K_T" in art.ax.get_xlabel() and "G" in art.colorbar.ax.get_ylabel()
    plt.close(art.figure)
    res = [string_stability(RelativeModel(k, 4.0), v=30.0, r_d=50.0) for k in (2.0, 4.0)]
    art = plot_string_bode(res)
    assert len(art.lines) == 3 and "rad/s" in art.ax.get_xlabel() and "dB" in art.ax.get_ylabel()
    plt.close(art.figure)
    with pytest.raises(TypeError):
        plot_string_bode([1.0])


def test_amplification_robustness_delay():
    art = plot_string_amplification([np.array([1.0, 0.9, 0.81])], [0.9], labels=["a"])
    assert len(art.lines) == 2 and "agent" in art.ax.get_xlabel()
    plt.close(art.figure)
    rm = robustness_map(RelativeModel(), GRID, samples=50, seed=0, v=30.0, r_d=50.0, omega=0.0,
                        criterion="string_stability")
    art = plot_robustness_map(rm)
    assert "probability" in art.colorbar.ax.get_ylabel()
    plt.close(art.figure)
    dm = delay_margin_map(RelativeModel(), GRID, v=30.0, r_d=50.0, omega=0.0)
    art = plot_delay_margin_map(dm)
    assert "(s)" in art.colorbar.ax.get_ylabel()
    plt.close(art.figure)
    with pytest.raises(ValueError, match="two-dimensional"):
        plot_delay_margin_map(dm.isel(k_target=0))
