"""Plots of the analysis data objects: assertions on the returned handles, not on images."""
import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import xarray as xr  # noqa: E402
from numpy.testing import assert_allclose  # noqa: E402

from analysis.plotting import (  # noqa: E402
    plot_eigenvalues,
    plot_phase_portrait,
    plot_stability_map,
)
from analysis.portrait import find_phase_portrait  # noqa: E402
from analysis.relative import RelativeModel  # noqa: E402

V, RD, OMEGA = 30.0, 50.0, np.radians(3.0)


@pytest.fixture(scope="module")
def portrait():
    return find_phase_portrait(RelativeModel(), v=V, r_d=RD, omega=OMEGA, t_final=20.0,
                               n_points=200)


@pytest.fixture(autouse=True)
def _close():
    yield
    plt.close("all")


def _legend_texts(legend):
    return [t.get_text() for t in legend.get_texts()]


def test_phase_portrait_3d(portrait):
    art = plot_phase_portrait(portrait, kind="3d")
    (ax,) = art.axes
    assert ax.name == "3d"
    assert "(deg)" in ax.get_xlabel() and "(deg)" in ax.get_ylabel() and "(m)" in ax.get_zlabel()
    lines = art.trajectories[0]
    assert len(lines) == len(portrait.trajectories) == 6
    # Degrees at the edge: the drawn data are the states converted from radians.
    for line, tr in zip(lines, portrait.trajectories):
        x, y, z = line.get_data_3d()
        assert_allclose(x, np.degrees(tr.states[:, 0]), rtol=1e-12, atol=1e-12)
        assert_allclose(y, np.degrees(tr.states[:, 1]), rtol=1e-12, atol=1e-12)
        assert_allclose(z, tr.states[:, 2], rtol=1e-12, atol=1e-12)
    eq = portrait.equilibrium.state
    ex, ey, ez = art.equilibria[0]._offsets3d
    assert_allclose([ex[0], ey[0], ez[0]], [np.degrees(eq[0]), np.degrees(eq[1]), eq[2]],
                    rtol=1e-12, atol=1e-12)
    assert "2.50" in ax.get_title() and "50.0 m" in ax.get_title()
    assert "equilibrium" in _legend_texts(ax.get_legend())
    assert art.fields[0] is not None


def test_phase_portrait_slices_say_what_is_fixed(portrait):
    art = plot_phase_portrait(portrait, kind="slices", n=9)
    assert len(art.axes) == 3 and len(art.slices) == 3
    titles = [a.get_title() for a in art.axes]
    lam = np.degrees(portrait.equilibrium.state[0])
    assert f"{-lam:.2f} deg" in titles[0] and "fixed" in titles[0]  # lambda_k fixed
    assert f"{lam:.2f} deg" in titles[1]  # lambda_prev fixed
    assert "50.00 m" in titles[2]  # rho fixed
    for a in art.axes:
        assert "(deg)" in a.get_xlabel()
        assert a.get_ylabel().endswith("(m)") or a.get_ylabel().endswith("(deg)")
        assert "(projection)" in " ".join(_legend_texts(a.get_legend()))
    # Quiver positions are the slice grid, converted to degrees on the angle axis.
    q, sl = art.fields[0], art.slices[0]
    X, Y = np.meshgrid(np.degrees(sl.x), sl.y)
    assert_allclose(q.get_offsets(), np.column_stack([X.ravel(), Y.ravel()]), rtol=1e-12,
                    atol=1e-9)
    # Arrow directions follow the field: same sign as the derivative of each plotted state.
    for drawn, field in ((q.U, sl.u), (q.V, sl.w)):
        nz = np.abs(field.ravel()) > 1e-9
        assert nz.sum() > 10
        assert np.all(np.sign(np.asarray(drawn).ravel()[nz]) == np.sign(field.ravel()[nz]))


def test_phase_portrait_both_and_given_axes(portrait):
    art = plot_phase_portrait(portrait, kind="both", n=7, stream=True)
    assert len(art.axes) == 4 and art.axes[0].name == "3d"
    fig, axes = plt.subplots(1, 2)
    art = plot_phase_portrait(portrait, kind="slices", ax=axes, n=5,
                              planes=[("lambda_prev", "rho"), ("lambda_k", "rho")],
                              fixed=[{"lambda_k": 0.0}, None])
    assert art.figure is fig and art.axes == list(axes)
    assert art.slices[0].fixed == {"lambda_k": 0.0}
    assert "0.00 deg" in axes[0].get_title()


@pytest.mark.parametrize(
    "kwargs, exc",
    [
        ({"kind": "2d"}, ValueError),
        ({"kind": "both", "ax": "x"}, ValueError),
        ({"kind": "slices", "fixed": [None]}, ValueError),
    ],
)
def test_phase_portrait_rejects_bad_input(portrait, kwargs, exc):
    with pytest.raises(exc):
        plot_phase_portrait(portrait, **kwargs)


def test_phase_portrait_rejects_wrong_axes_and_data(portrait):
    fig, ax = plt.subplots()
    with pytest.raises(ValueError, match="3-D"):
        plot_phase_portrait(portrait, kind="3d", ax=ax)
    with pytest.raises(ValueError, match="one Axes per plane"):
        plot_phase_portrait(portrait, kind="slices", ax=ax)
    with pytest.raises(TypeError, match="PhasePortrait"):
        plot_phase_portrait({"trajectories": []})


def _synthetic_map():
    kt = np.linspace(0.5, 5.0, 10)
    ka = np.linspace(0.5, 6.0, 12)
    KT, KA = np.meshgrid(kt, ka, indexing="ij")
    vals = 1.5 - KA + 0.1 * KT  # sign change along K_A = 1.5 + 0.1 K_T
    vals[-2:, -3:] = np.nan
    return xr.DataArray(vals, dims=("k_target", "k_attacker"),
                        coords={"k_target": kt, "k_attacker": ka}, name="spectral_abscissa")


def test_stability_map_handles():
    da = _synthetic_map()
    art = plot_stability_map(da)
    assert art.ax.get_xlabel() == "$K_T$ (-)" and art.ax.get_ylabel() == "$K_A$ (-)"
    assert "1/s" in art.colorbar.ax.get_ylabel()
    texts = _legend_texts(art.legend)
    assert "no equilibrium" in texts
    assert any("stability boundary" in t for t in texts)
    # The mesh holds da transposed (rows = vertical parameter), NaNs masked.
    arr = art.mesh.get_array().reshape(12, 10)
    assert_allclose(arr.filled(np.nan), da.values.T, rtol=0, atol=0, equal_nan=True)
    assert np.ma.getmaskarray(arr).sum() == 6
    assert art.no_equilibrium is not None and art.no_equilibrium.get_hatch() == "//"
    # The zero contour lies on K_A = 1.5 + 0.1 K_T (the map is linear in both parameters).
    verts = np.vstack([p.vertices for p in art.boundary.get_paths() if len(p.vertices)])
    assert_allclose(verts[:, 1], 1.5 + 0.1 * verts[:, 0], rtol=1e-6, atol=1e-6)
    # Colours centred on zero: zero maps to the middle of the colormap.
    assert_allclose(art.mesh.norm(0.0), 0.5, rtol=0, atol=1e-12)


def test_stability_map_omega_in_degrees_no_boundary_without_sign_change():
    om = np.radians(np.linspace(0.0, 10.0, 6))
    vv = np.linspace(10.0, 40.0, 5)
    da = xr.DataArray(-np.ones((6, 5)), dims=("omega", "v"), coords={"omega": om, "v": vv})
    art = plot_stability_map(da)
    assert art.ax.get_xlabel() == r"$\omega$ (deg/s)" and art.ax.get_ylabel() == "$v$ (m/s)"
    assert art.boundary is None and art.no_equilibrium is None
    x0, x1 = art.ax.get_xlim()
    assert_allclose([x0, x1], [-1.0, 11.0], rtol=1e-9, atol=1e-9)  # cell edges in deg/s


def test_stability_map_from_real_stability_map():
    from analysis.stability import stability_map

    da = stability_map(RelativeModel(), grid={"k_target": np.linspace(0.5, 4, 5),
                                              "k_attacker": np.linspace(0.2, 6, 6)},
                       v=V, r_d=RD, omega=OMEGA)
    art = plot_stability_map(da)
    arr = np.ma.filled(art.mesh.get_array(), np.nan).reshape(6, 5)
    assert_allclose(arr, da.values.T, rtol=0, atol=0, equal_nan=True)
    assert np.all(da.values[np.isfinite(da.values)] < 0) and art.boundary is None
    assert "(-)" in art.ax.get_xlabel()


def test_stability_map_rejects_bad_input():
    with pytest.raises(TypeError, match="DataArray"):
        plot_stability_map(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="two-dimensional"):
        plot_stability_map(xr.DataArray(np.zeros(3), dims=("v",)))
    with pytest.raises(ValueError, match="parameters"):
        plot_stability_map(xr.DataArray(np.zeros((2, 2)), dims=("a", "b")))


def test_eigenvalues_handles():
    m = RelativeModel()
    e1 = m.equilibrium(v=V, r_d=RD, omega=OMEGA)
    e2 = RelativeModel(lateral="small_angle").equilibrium(v=V, r_d=RD, omega=OMEGA)
    art = plot_eigenvalues([e1, e2])
    assert len(art.points) == 2
    for pts, e in zip(art.points, (e1, e2)):
        ev = np.asarray(e.eigenvalues)
        assert_allclose(pts.get_offsets(), np.column_stack([ev.real, ev.imag]), rtol=1e-12,
                        atol=1e-12)
    assert art.ax.get_xlabel() == "Re(s) (1/s)" and "rad/s" in art.ax.get_ylabel()
    assert_allclose(art.imaginary_axis.get_xdata(), [0, 0], rtol=0, atol=0)
    texts = _legend_texts(art.legend)
    assert any("sine" in t for t in texts) and any("small_angle" in t for t in texts)
    art = plot_eigenvalues(e1, labels=["paper"])
    assert _legend_texts(art.legend)[0] == "paper"
    art = plot_eigenvalues(np.array([-1 + 2j, -1 - 2j, -0.5 + 0j]))
    assert_allclose(art.points[0].get_offsets()[:, 1], [2, -2, 0], rtol=0, atol=1e-15)


def test_eigenvalues_rejects_bad_input():
    with pytest.raises(TypeError, match="Equilibrium"):
        plot_eigenvalues("x")
    with pytest.raises(ValueError, match="labels"):
        plot_eigenvalues(np.array([-1 + 0j]), labels=["a", "b"])


def test_plotting_leaves_rcparams_alone(portrait):
    before = dict(matplotlib.rcParams)
    plot_phase_portrait(portrait, kind="slices", n=5)
    plot_stability_map(_synthetic_map())
    assert dict(matplotlib.rcParams) == before
