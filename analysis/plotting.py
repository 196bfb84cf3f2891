"""Plots of the analysis data objects: phase portraits, stability maps, eigenvalues.

Plotting only draws data computed beforehand (:mod:`analysis.portrait`,
:mod:`analysis.stability`, :mod:`analysis.relative`). Every ``plot_*`` takes the data
first, an optional ``ax`` keyword, and returns a handle (a small dataclass of the artists).
Radians inside, degrees at the edge: angles are converted to degrees for the axes only.
matplotlib is imported here and nowhere else in :mod:`analysis`; no ``plt.show()``, no rcParams
changes.
"""
from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    import xarray as xr
    from matplotlib.axes import Axes

    from analysis.portrait import PhasePortrait
    from analysis.relative import Equilibrium

__all__ = [
    "PortraitArtists",
    "StabilityMapArtists",
    "EigenvalueArtists",
    "plot_phase_portrait",
    "plot_stability_map",
    "plot_eigenvalues",
    "StabilityViewArtists",
    "stability_view_axes",
    "plot_stability_view",
    "state_label",
    "parameter_label",
    "MapArtists",
    "BodeArtists",
    "plot_string_bode",
    "plot_string_stability_map",
    "plot_string_amplification",
    "plot_robustness_map",
    "plot_delay_margin_map",
]

_STATE_NAMES = ("lambda_prev", "lambda_k", "rho")
# name -> (axis label, unit at the edge, factor SI -> edge unit)
_STATE_EDGE = {
    "lambda_prev": (r"$\lambda_{k-1}$", "deg", 180.0 / np.pi),
    "lambda_k": (r"$\lambda_k$", "deg", 180.0 / np.pi),
    "rho": (r"$\rho_k$", "m", 1.0),
}
_RATE_UNIT = {"deg": "deg/s", "m": "m/s"}
_PARAM_EDGE = {
    "k_target": (r"$K_T$", "-", 1.0),
    "k_attacker": (r"$K_A$", "-", 1.0),
    "v": (r"$v$", "m/s", 1.0),
    "r_d": (r"$r_d$", "m", 1.0),
    "omega": (r"$\omega$", "deg/s", 180.0 / np.pi),
}


def state_label(name: str) -> str:
    """Axis label of a relative-frame state, with its unit at the edge (deg or m).

    Parameters
    ----------
    name : str
        One of ``"lambda_prev"``, ``"lambda_k"``, ``"rho"``.
    """
    sym, unit, _ = _STATE_EDGE[name]
    return f"{sym} ({unit})"


def parameter_label(name: str) -> str:
    """Axis label of a relative-model parameter, with its unit at the edge.

    Parameters
    ----------
    name : str
        One of ``"k_target"``, ``"k_attacker"``, ``"v"``, ``"r_d"``, ``"omega"``.
    """
    sym, unit, _ = _PARAM_EDGE[name]
    return f"{sym} ({unit})"


def _edge(name, value):
    return np.asarray(value, dtype=float) * _STATE_EDGE[name][2]


def _fmt_state(name, value):
    sym, unit, k = _STATE_EDGE[name]
    return f"{sym} = {float(value) * k:.2f} {unit}"


@dataclass
class PortraitArtists:
    """Handles of :func:`plot_phase_portrait`.

    Attributes
    ----------
    figure : matplotlib.figure.Figure
    axes : list of Axes
        The 3-D axes and/or one 2-D axes per slice, in drawing order.
    trajectories : list of list of Line2D
        Per axes, one line per trajectory.
    equilibria : list
        Per axes, the artist marking the equilibrium.
    fields : list
        Per axes, the vector-field artist (Quiver, or StreamplotSet).
    slices : list of analysis.portrait.VectorFieldSlice
        The slices drawn (empty for ``kind="3d"``).
    """

    figure: object
    axes: list
    trajectories: list = field(default_factory=list)
    equilibria: list = field(default_factory=list)
    fields: list = field(default_factory=list)
    slices: list = field(default_factory=list)


@dataclass
class StabilityMapArtists:
    """Handles of :func:`plot_stability_map`.

    Attributes
    ----------
    figure, ax : matplotlib Figure and Axes
    mesh : QuadMesh
        The spectral abscissa (1/s).
    boundary : ContourSet or None
        The zero contour (stability boundary), None when the map has no sign change.
    no_equilibrium : Rectangle or None
        Hatched background seen through the cells where no equilibrium exists (NaN), None
        when there are none.
    colorbar : Colorbar
    legend : Legend
    """

    figure: object
    ax: object
    mesh: object
    boundary: object
    no_equilibrium: object
    colorbar: object
    legend: object


@dataclass
class EigenvalueArtists:
    """Handles of :func:`plot_eigenvalues`.

    Attributes
    ----------
    figure, ax : matplotlib Figure and Axes
    points : list of PathCollection
        One scatter per equilibrium.
    imaginary_axis : Line2D
        The line Re(s) = 0.
    legend : Legend or None
    """

    figure: object
    ax: object
    points: list
    imaginary_axis: object
    legend: object = None


# ---------------------------------------------------------------------------------------------
# Phase portrait (Fig. 11)
# ---------------------------------------------------------------------------------------------

_DEFAULT_PLANES = (("lambda_prev", "rho"), ("lambda_k", "rho"), ("lambda_prev", "lambda_k"))


def _check_portrait(portrait):
    for attr in ("trajectories", "equilibrium", "field_points", "field_vectors", "slice_field"):
        if not hasattr(portrait, attr):
            raise TypeError(
                "portrait must be an analysis.portrait.PhasePortrait (from find_phase_portrait), "
                f"got {type(portrait).__name__}"
            )


def _draw_3d(portrait, ax, colors, field_scale):
    eq = np.asarray(portrait.equilibrium.state, dtype=float)
    lines = []
    for k, tr in enumerate(portrait.trajectories):
        xs = [_edge(n, tr.states[:, i]) for i, n in enumerate(_STATE_NAMES)]
        (line,) = ax.plot(*xs, color=colors[k % len(colors)], lw=1.4,
                          label="trajectories" if k == 0 else None)
        ax.scatter(*[x[:1] for x in xs], color=colors[k % len(colors)], marker="o", s=14)
        lines.append(line)
    pts = np.column_stack([_edge(n, portrait.field_points[:, i]) for i, n in enumerate(_STATE_NAMES)])
    vec = np.column_stack([_edge(n, portrait.field_vectors[:, i]) for i, n in enumerate(_STATE_NAMES)])
    # Arrows of equal length in axis-scaled coordinates: the three axes have different units.
    span = np.ptp(pts, axis=0)
    span[span == 0] = 1.0
    d = vec / span
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    norm[norm == 0] = 1.0
    d = d / norm * span * field_scale
    quiv = ax.quiver(pts[:, 0], pts[:, 1], pts[:, 2], d[:, 0], d[:, 1], d[:, 2],
                     color="0.6", lw=0.6, arrow_length_ratio=0.3, label="vector field (direction)")
    eq_edge = [_edge(n, eq[i]) for i, n in enumerate(_STATE_NAMES)]
    mark = ax.scatter(*[[e] for e in eq_edge], color="k", s=40, depthshade=False,
                      label="equilibrium", zorder=5)
    ax.set_xlabel(state_label("lambda_prev"))
    ax.set_ylabel(state_label("lambda_k"))
    ax.set_zlabel(state_label("rho"))
    ax.set_title(
        "Phase portrait, equilibrium ["
        + ", ".join(f"{e:.2f}" for e in eq_edge[:2]) + f" deg, {eq_edge[2]:.1f} m]",
        fontsize=9,
    )
    ax.legend(loc="upper left", fontsize=7)
    return lines, mark, quiv


def _draw_slice(portrait, ax, plane, n, stream, colors, fixed=None):
    sl = portrait.slice_field(plane=plane, fixed=fixed, n=n)
    (third, value), = sl.fixed.items()
    ix, iy = _STATE_NAMES.index(plane[0]), _STATE_NAMES.index(plane[1])
    X, Y = _edge(plane[0], sl.x), _edge(plane[1], sl.y)
    U, W = _edge(plane[0], sl.u), _edge(plane[1], sl.w)
    if stream:
        art = ax.streamplot(X, Y, U, W, color="0.65", linewidth=0.6, density=1.0, arrowsize=0.7)
    else:
        # Directions scaled to the axes' extents, so the arrows read in mixed units.
        sx, sy = np.ptp(X) or 1.0, np.ptp(Y) or 1.0
        du, dw = U / sx, W / sy
        norm = np.hypot(du, dw)
        norm[norm == 0] = 1.0
        art = ax.quiver(X, Y, du / norm * sx, dw / norm * sy, color="0.6", angles="xy",
                        scale_units="xy", scale=n * 1.2, width=0.003,
                        label=f"vector field at {_fmt_state(third, value)}")
    lines = []
    for k, tr in enumerate(portrait.trajectories):
        (line,) = ax.plot(_edge(plane[0], tr.states[:, ix]), _edge(plane[1], tr.states[:, iy]),
                          color=colors[k % len(colors)], lw=1.2,
                          label="trajectories (projection)" if k == 0 else None)
        lines.append(line)
    eq = np.asarray(portrait.equilibrium.state, dtype=float)
    (mark,) = ax.plot([_edge(plane[0], eq[ix])], [_edge(plane[1], eq[iy])], "ko", ms=6,
                      label="equilibrium", zorder=5)
    ax.set_xlim(X[0], X[-1])
    ax.set_ylim(Y[0], Y[-1])
    ax.set_xlabel(state_label(plane[0]))
    ax.set_ylabel(state_label(plane[1]))
    ax.set_title(f"slice at {_fmt_state(third, value)} (fixed)", fontsize=9)
    ax.legend(loc="best", fontsize=7)
    return sl, lines, mark, art


def plot_phase_portrait(
    portrait: PhasePortrait,
    *,
    kind: str = "3d",
    ax: Axes | Sequence[Axes] | None = None,
    planes: Sequence[tuple[str, str]] | None = None,
    fixed: Sequence[dict | None] | None = None,
    n: int = 17,
    stream: bool = False,
    field_scale: float = 0.06,
    colors: Sequence | None = None,
) -> PortraitArtists:
    """Draw a phase portrait: trajectories, equilibrium and vector field (Fig. 11).

    Parameters
    ----------
    portrait : analysis.portrait.PhasePortrait
        From :func:`analysis.portrait.find_phase_portrait`.
    kind : {"3d", "slices", "both"}
        ``"3d"``: trajectories in the 3-D state space with the sampled field; ``"slices"``:
        one 2-D panel per plane, the vector field of the two plotted states with the third
        held fixed (the panel's title says which state and at what value, in deg or m), the
        trajectories drawn as projections; ``"both"``: a new figure with the 3-D view and
        the slices.
    ax : Axes or sequence of Axes, optional
        ``"3d"``: one 3-D axes (``projection="3d"``). ``"slices"``: one Axes per plane (a
        single Axes if there is one plane). ``"both"``: must be None. Default: a new figure.
    planes : sequence of pairs of str, optional
        Planes of the slices, default ``(lambda_prev, rho)``, ``(lambda_k, rho)``,
        ``(lambda_prev, lambda_k)``.
    fixed : sequence of dict or None, optional
        Per plane, ``{third_state: value}`` (SI) or None for the equilibrium's value.
    n : int
        Grid points per axis of each slice.
    stream : bool
        Streamlines instead of arrows in the slices.
    field_scale : float
        Length of the 3-D arrows as a fraction of each axis' extent.
    colors : sequence of colours, optional
        Trajectory colours (cycled).

    Returns
    -------
    PortraitArtists
    """
    _check_portrait(portrait)
    if kind not in ("3d", "slices", "both"):
        raise ValueError(f"kind must be '3d', 'slices' or 'both', got {kind!r}")
    planes = tuple(tuple(p) for p in (planes or _DEFAULT_PLANES))
    fixed = list(fixed) if fixed is not None else [None] * len(planes)
    if len(fixed) != len(planes):
        raise ValueError(f"fixed must have one entry per plane ({len(planes)}), got {len(fixed)}")
    import matplotlib.pyplot as plt

    if colors is None:
        colors = plt.get_cmap("tab10").colors
    axes3d, axes2d = [], []
    if kind == "both":
        if ax is not None:
            raise ValueError("ax must be None for kind='both' (a new figure is made)")
        fig = plt.figure(figsize=(4.2 * (1 + len(planes)), 4.2), layout="constrained")
        axes3d = [fig.add_subplot(1, 1 + len(planes), 1, projection="3d")]
        axes2d = [fig.add_subplot(1, 1 + len(planes), 2 + i) for i in range(len(planes))]
    elif kind == "3d":
        if ax is None:
            fig = plt.figure(figsize=(6, 5), layout="constrained")
            ax = fig.add_subplot(projection="3d")
        elif getattr(ax, "name", None) != "3d":
            raise ValueError("ax must be a 3-D Axes (projection='3d') for kind='3d', "
                             f"got {type(ax).__name__}")
        axes3d = [ax]
        fig = ax.figure
    else:
        if ax is None:
            fig, made = plt.subplots(1, len(planes), figsize=(4.4 * len(planes), 4.0),
                                     squeeze=False, layout="constrained")
            axes2d = list(made[0])
        else:
            axes2d = list(ax) if np.iterable(ax) else [ax]
            if len(axes2d) != len(planes):
                raise ValueError(f"ax must hold one Axes per plane ({len(planes)}), "
                                 f"got {len(axes2d)}")
            fig = axes2d[0].figure
    out = PortraitArtists(figure=fig, axes=[])
    for a in axes3d:
        lines, mark, quiv = _draw_3d(portrait, a, colors, field_scale)
        out.axes.append(a)
        out.trajectories.append(lines)
        out.equilibria.append(mark)
        out.fields.append(quiv)
    for a, plane, fx in zip(axes2d, planes, fixed):
        sl, lines, mark, art = _draw_slice(portrait, a, plane, n, stream, colors, fx)
        out.axes.append(a)
        out.trajectories.append(lines)
        out.equilibria.append(mark)
        out.fields.append(art)
        out.slices.append(sl)
    return out


# ---------------------------------------------------------------------------------------------
# Stability map
# ---------------------------------------------------------------------------------------------


def _edges(c):
    c = np.asarray(c, dtype=float)
    if c.size == 1:
        return np.array([c[0] - 0.5, c[0] + 0.5])
    mid = 0.5 * (c[1:] + c[:-1])
    return np.concatenate([[2 * c[0] - mid[0]], mid, [2 * c[-1] - mid[-1]]])


def plot_stability_map(da: xr.DataArray, *, ax: Axes | None = None, cmap: str = "RdBu_r",
                       title: str | None = None) -> StabilityMapArtists:
    """Draw a stability map: spectral abscissa, stability boundary and missing equilibria.

    Parameters
    ----------
    da : xarray.DataArray, shape (n0, n1)
        From :func:`analysis.stability.stability_map`: the spectral abscissa (1/s) of
        the nominal equilibrium on a grid of two parameters, NaN where no equilibrium exists.
        ``da.dims[0]`` goes on the horizontal axis, ``da.dims[1]`` on the vertical one
        (angular rates in rad/s inside, drawn in deg/s).
    ax : Axes, optional
        Default: a new figure.
    cmap : str
        Diverging colormap, always centred on zero (blue stable, red unstable).
    title : str, optional
        Default: the model variant from ``da.attrs`` when present.

    Returns
    -------
    StabilityMapArtists
    """
    if not hasattr(da, "dims") or not hasattr(da, "coords"):
        raise TypeError(f"da must be an xarray.DataArray from stability_map, got {type(da).__name__}")
    if da.ndim != 2:
        raise ValueError(f"da must be two-dimensional, got dims {da.dims}")
    unknown = [d for d in da.dims if d not in _PARAM_EDGE]
    if unknown:
        raise ValueError(f"da dims must be parameters among {sorted(_PARAM_EDGE)}, got {list(da.dims)}")
    import matplotlib.pyplot as plt
    from matplotlib.colors import Normalize
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Rectangle

    xname, yname = da.dims
    x = np.asarray(da.coords[xname], dtype=float) * _PARAM_EDGE[xname][2]
    y = np.asarray(da.coords[yname], dtype=float) * _PARAM_EDGE[yname][2]
    C = np.asarray(da.values, dtype=float).T  # (ny, nx)
    nan = ~np.isfinite(C)
    if ax is None:
        fig, ax = plt.subplots(figsize=(6, 4.8), layout="constrained")
    fig = ax.figure
    good = C[~nan]
    # Always centred on zero, so that the colour alone tells stable (blue) from unstable (red).
    lim = float(np.max(np.abs(good))) if good.size else 1.0
    norm = Normalize(vmin=-(lim or 1.0), vmax=lim or 1.0)
    xe, ye = _edges(x), _edges(y)
    handles = []
    nan_mesh = None
    if nan.any():
        # Hatched background seen through the masked (NaN) cells of the mesh.
        nan_mesh = Rectangle((xe[0], ye[0]), xe[-1] - xe[0], ye[-1] - ye[0], facecolor="0.88",
                             edgecolor="0.45", hatch="//", linewidth=0.0, zorder=0.5,
                             label="no equilibrium")
        ax.add_patch(nan_mesh)
        handles.append(Patch(facecolor="0.88", edgecolor="0.45", hatch="//", label="no equilibrium"))
    mesh = ax.pcolormesh(xe, ye, np.ma.masked_invalid(C), cmap=cmap, norm=norm, shading="flat",
                         zorder=1)
    boundary = None
    if good.size and good.min() < 0 < good.max() and min(C.shape) >= 2:
        X, Y = np.meshgrid(x, y)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            boundary = ax.contour(X, Y, np.ma.masked_invalid(C), levels=[0.0], colors="k",
                                  linewidths=1.5, zorder=2)
        handles.append(Line2D([], [], color="k", lw=1.5,
                              label="stability boundary (max Re s = 0)"))
    cbar = fig.colorbar(mesh, ax=ax)
    cbar.set_label("spectral abscissa max Re(s) (1/s)")
    ax.set_xlabel(parameter_label(xname))
    ax.set_ylabel(parameter_label(yname))
    if title is None:
        bits = [f"{k}={da.attrs[k]}" for k in ("lateral", "velocity") if k in da.attrs]
        title = "Stability of the nominal equilibrium" + (f" ({', '.join(bits)})" if bits else "")
    ax.set_title(title, fontsize=9)
    handles.append(Patch(facecolor=plt.get_cmap(cmap)(0.15), label="stable (max Re s < 0)"))
    handles.append(Patch(facecolor=plt.get_cmap(cmap)(0.85), label="unstable (max Re s > 0)"))
    legend = ax.legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.9)
    return StabilityMapArtists(fig, ax, mesh, boundary, nan_mesh, cbar, legend)


# ---------------------------------------------------------------------------------------------
# Eigenvalues
# ---------------------------------------------------------------------------------------------


def plot_eigenvalues(eq: Equilibrium | ArrayLike | Sequence, *, ax: Axes | None = None,
                     labels: Sequence[str] | None = None,
                     markers: str = "oxs^vD") -> EigenvalueArtists:
    """Draw the eigenvalues of one or more equilibria in the complex plane.

    Parameters
    ----------
    eq : Equilibrium or sequence of Equilibrium or array_like of complex
        Objects with an ``eigenvalues`` attribute (complex, 1/s), or the eigenvalues
        themselves (shape (3,)), or a sequence of either.
    ax : Axes, optional
        Default: a new figure.
    labels : sequence of str, optional
        One legend label per equilibrium; default from each equilibrium's ``params``.
    markers : str
        Marker per equilibrium (cycled).

    Returns
    -------
    EigenvalueArtists
    """
    items = _eigen_items(eq)
    if labels is not None:
        labels = list(labels)
        if len(labels) != len(items):
            raise ValueError(f"labels must have one entry per equilibrium ({len(items)}), got {len(labels)}")
    import matplotlib.pyplot as plt

    if ax is None:
        fig, ax = plt.subplots(figsize=(5.5, 4.2), layout="constrained")
    fig = ax.figure
    points = []
    for k, (ev, default) in enumerate(items):
        lab = labels[k] if labels is not None else default
        points.append(ax.scatter(ev.real, ev.imag, marker=markers[k % len(markers)], s=40,
                                 label=lab, zorder=3))
    axis = ax.axvline(0.0, color="k", lw=0.8, ls="--", label="Re(s) = 0 (stability limit)")
    ax.axhline(0.0, color="0.7", lw=0.5)
    ax.set_xlabel("Re(s) (1/s)")
    ax.set_ylabel("Im(s) (rad/s)")
    ax.set_title("Eigenvalues of the linearization at the equilibrium", fontsize=9)
    legend = ax.legend(loc="best", fontsize=7)
    return EigenvalueArtists(fig, ax, points, axis, legend)


def _eigen_items(eq):
    def one(e):
        if hasattr(e, "eigenvalues"):
            ev = np.asarray(e.eigenvalues, dtype=complex).ravel()
            p = getattr(e, "params", {}) or {}
            bits = []
            for key in ("k_target", "k_attacker"):
                if key in p:
                    bits.append(f"{_PARAM_EDGE[key][0]}={p[key]:g}")
            if "omega" in p:
                bits.append(rf"$\omega$={np.degrees(p['omega']):.2f} deg/s")
            if "lateral" in p:
                bits.append(str(p["lateral"]))
            if "velocity" in p:
                bits.append(str(p["velocity"]))
            return ev, ", ".join(bits) or "equilibrium"
        return None

    first = one(eq)
    if first is not None:
        return [first]
    if isinstance(eq, np.ndarray) and eq.ndim == 1 and np.iscomplexobj(eq) or (
        isinstance(eq, (list, tuple)) and eq and all(np.isscalar(e) for e in eq)
    ):
        return [(np.asarray(eq, dtype=complex), "eigenvalues")]
    if isinstance(eq, (list, tuple)) and eq:
        items = []
        for e in eq:
            got = one(e)
            if got is None:
                arr = np.asarray(e)
                if arr.ndim != 1 or not np.issubdtype(arr.dtype, np.number):
                    raise TypeError(
                        "eq must be an Equilibrium, a sequence of Equilibrium or arrays of "
                        f"eigenvalues, got an item of type {type(e).__name__}"
                    )
                got = (arr.astype(complex), f"set {len(items) + 1}")
            items.append(got)
        return items
    raise TypeError(
        "eq must be an Equilibrium (with .eigenvalues), a sequence of them, or an array of "
        f"complex eigenvalues, got {type(eq).__name__}"
    )


# ---------------------------------------------------------------------------------------------
# The stability explorer's view (analysis.explore)
# ---------------------------------------------------------------------------------------------

@dataclass
class StabilityViewArtists:
    """Handles of :func:`plot_stability_view`.

    Attributes
    ----------
    figure : matplotlib.figure.Figure
    axes : list of Axes
        Eigenvalues, phase-portrait slice, gain map.
    eigenvalues : EigenvalueArtists or None
        None when there is no equilibrium.
    portrait : PortraitArtists or None
        None when there is no equilibrium or the view has no portrait.
    stability_map : StabilityMapArtists
    point : Line2D
        The current gains on the map.
    """

    figure: object
    axes: list
    eigenvalues: object
    portrait: object
    stability_map: object
    point: object


def stability_view_axes(figure=None) -> list:
    """Three side-by-side Axes for :func:`plot_stability_view`, on a figure without pyplot.

    The figure is not registered with pyplot (a notebook widget redraws it in place and shows
    it with ``IPython.display.display``; nothing accumulates in pyplot's figure list).

    Parameters
    ----------
    figure : matplotlib.figure.Figure, optional
        Cleared and reused when given; default a new 15 x 4.4 inch figure.

    Returns
    -------
    list of Axes
    """
    from matplotlib.figure import Figure

    if figure is None:
        figure = Figure(figsize=(15, 4.4), layout="constrained")
    else:
        figure.clear()
    return list(figure.subplots(1, 3, width_ratios=[1.0, 1.1, 1.25]))


def plot_stability_view(view, *, axes=None) -> StabilityViewArtists:
    """Draw a :class:`analysis.explore.StabilityView`: eigenvalues, portrait slice, gain map.

    Left: the eigenvalues of the linearization at the nominal equilibrium (Eq. 17-19) in the
    complex plane. Middle: the slice ``(lambda_prev, rho)`` of the vector field through the
    equilibrium, with the trajectories' projections (Fig. 11). Right: the gain stability map at
    the view's speed, separation and turn rate, with the current ``(K_T, K_A)`` as a star
    (filled when stable).

    Parameters
    ----------
    view : analysis.explore.StabilityView
        From :func:`analysis.explore.find_stability_view`.
    axes : sequence of 3 Axes, optional
        Default: a new pyplot figure.

    Returns
    -------
    StabilityViewArtists
    """
    for attr in ("equilibrium", "portrait", "stability_map", "params"):
        if not hasattr(view, attr):
            raise TypeError(f"view must be a StabilityView from find_stability_view, got {type(view).__name__}")
    if axes is None:
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 3, figsize=(15, 4.4), layout="constrained",
                                 width_ratios=[1.0, 1.1, 1.25])
    axes = list(axes)
    if len(axes) != 3:
        raise ValueError(f"axes must be 3 Axes (eigenvalues, slice, map), got {len(axes)}")
    ax_eig, ax_slice, ax_map = axes
    fig = ax_map.figure
    p = view.params
    eig = pp = None
    if view.equilibrium is not None:
        eig = plot_eigenvalues(view.equilibrium, ax=ax_eig)
        ax_eig.set_title(f"eigenvalues: {'stable' if view.equilibrium.stable else 'unstable'}, "
                         f"max Re s = {view.equilibrium.spectral_abscissa:.3g} 1/s", fontsize=9)
    else:
        for ax in (ax_eig, ax_slice):
            ax.text(0.5, 0.5, "no equilibrium\n(turn too tight for v and r_d)", ha="center",
                    va="center", transform=ax.transAxes)
            ax.set_xticks([])
            ax.set_yticks([])
    if view.portrait is not None:
        pp = plot_phase_portrait(view.portrait, kind="slices", planes=[("lambda_prev", "rho")],
                                 ax=ax_slice)
    elif view.equilibrium is not None:
        ax_slice.text(0.5, 0.5, "no phase portrait computed", ha="center", va="center",
                      transform=ax_slice.transAxes)
    sm = plot_stability_map(view.stability_map, ax=ax_map, title=(
        f"gain map at v = {p['v']:g} m/s, r_d = {p['r_d']:g} m, "
        f"omega = {np.degrees(p['omega']):.3g} deg/s"))
    kt, ka = float(p["k_target"]), float(p["k_attacker"])
    stable = view.equilibrium is not None and bool(view.equilibrium.stable)
    (point,) = ax_map.plot([kt], [ka], marker="*", ms=16, mec="k", mew=1.2,
                           mfc="gold" if stable else "none", ls="none", zorder=6,
                           label=f"current gains ({kt:g}, {ka:g})")
    return StabilityViewArtists(fig, axes, eig, pp, sm, point)


# Beyond the pair: string stability, robustness, delay margins
# ---------------------------------------------------------------------------------------------


@dataclass
class MapArtists:
    """Handles of the string-stability, robustness and delay-margin maps.

    Returned by :func:`plot_string_stability_map`, :func:`plot_robustness_map` and
    :func:`plot_delay_margin_map`.

    Attributes
    ----------
    figure, ax : matplotlib Figure and Axes
    mesh : QuadMesh
    contour : ContourSet or None
        The highlighted level (string-stability boundary, probability 0.5, ...), None when the
        map does not cross it.
    lines : list of Line2D
        Extra lines (e.g. the symbolic boundary ``K_A - K_T = 2``).
    colorbar : Colorbar
    legend : Legend or None
    """

    figure: object
    ax: object
    mesh: object
    contour: object
    lines: list
    colorbar: object
    legend: object


@dataclass
class BodeArtists:
    """Handles of :func:`plot_string_bode` and :func:`plot_string_amplification`.

    Attributes
    ----------
    figure, ax : matplotlib Figure and Axes
    lines : list of Line2D
        One (or two) per curve.
    legend : Legend
    """

    figure: object
    ax: object
    lines: list
    legend: object


def _check_map(da, what):
    if not hasattr(da, "dims") or not hasattr(da, "coords"):
        raise TypeError(f"da must be an xarray.DataArray from {what}, got {type(da).__name__}")
    if da.ndim != 2 or any(d not in _PARAM_EDGE for d in da.dims):
        raise ValueError(f"da must be two-dimensional over parameters among {sorted(_PARAM_EDGE)}, "
                         f"got dims {da.dims}")


def _map(da, ax, *, cmap, norm, label, level, level_label, title):
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    xname, yname = da.dims
    x = np.asarray(da.coords[xname], dtype=float) * _PARAM_EDGE[xname][2]
    y = np.asarray(da.coords[yname], dtype=float) * _PARAM_EDGE[yname][2]
    C = np.asarray(da.values, dtype=float).T
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 4.8), layout="constrained")
    fig = ax.figure
    mesh = ax.pcolormesh(_edges(x), _edges(y), np.ma.masked_invalid(C), cmap=cmap, norm=norm,
                         shading="flat")
    contour = None
    handles = []
    good = C[np.isfinite(C)]
    if level is not None and good.size and good.min() < level < good.max() and min(C.shape) >= 2:
        X, Y = np.meshgrid(x, y)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            contour = ax.contour(X, Y, np.ma.masked_invalid(C), levels=[level], colors="k", linewidths=1.5)
        handles.append(Line2D([], [], color="k", lw=1.5, label=level_label))
    cbar = fig.colorbar(mesh, ax=ax)
    cbar.set_label(label)
    ax.set_xlabel(parameter_label(xname))
    ax.set_ylabel(parameter_label(yname))
    ax.set_title(title, fontsize=9)
    return MapArtists(fig, ax, mesh, contour, [], cbar, None), handles


def plot_string_stability_map(da, *, ax=None, boundary: bool = True) -> MapArtists:
    """Draw ``||G||_inf`` over two parameters, the level 1 and the symbolic boundary.

    Parameters
    ----------
    da : xarray.DataArray, shape (n0, n1)
        From :func:`analysis.strings.string_stability_map` (-).
    ax : Axes, optional
        Default: a new figure.
    boundary : bool
        Draw the straight-flight condition ``K_A - K_T = 2`` when the axes are the two gains.

    Returns
    -------
    MapArtists
    """
    _check_map(da, "string_stability_map")
    from matplotlib.colors import LogNorm
    from matplotlib.lines import Line2D

    vals = np.asarray(da.values, dtype=float)
    vals = vals[np.isfinite(vals)]
    hi = max(float(vals.max()) if vals.size else 2.0, 1.0 + 1e-6)
    art, handles = _map(da, ax, cmap="magma_r", norm=LogNorm(vmin=1.0, vmax=hi),
                        label=r"$\|G\|_\infty$ predecessor $\to$ follower (-)", level=1.0 + 1e-6,
                        level_label=r"$\|G\|_\infty = 1$ (computed)",
                        title=f"String stability ({da.attrs.get('channel', '')}), "
                              f"omega = {np.degrees(da.attrs.get('omega', np.nan)):.3g} deg/s")
    if boundary and set(da.dims) == {"k_target", "k_attacker"}:
        kt = np.asarray(da.coords["k_target"], dtype=float)
        line_x = kt if da.dims[0] == "k_target" else kt + 2
        line_y = kt + 2 if da.dims[0] == "k_target" else kt
        xlim, ylim = art.ax.get_xlim(), art.ax.get_ylim()
        (ln,) = art.ax.plot(line_x, line_y, "c--", lw=1.2)
        art.ax.set_xlim(xlim)
        art.ax.set_ylim(ylim)
        art.lines.append(ln)
        handles.append(Line2D([], [], color="c", ls="--", label=r"$K_A - K_T = 2$ (SymPy, straight flight)"))
    if {"k_target", "k_attacker"} <= set(da.dims):
        (pt,) = art.ax.plot(*((2.0, 4.0) if da.dims[0] == "k_target" else (4.0, 2.0)), "w*", ms=11, mec="k")
        art.lines.append(pt)
        handles.append(Line2D([], [], color="w", marker="*", ls="", mec="k", ms=9, label="paper (2, 4)"))
    if handles:
        art.legend = art.ax.legend(handles=handles, loc="upper left", fontsize=7, framealpha=0.9)
    return art


def plot_string_bode(results, *, ax=None, labels=None) -> BodeArtists:
    """Bode magnitude ``|G(j w)|`` of one or several :class:`StringStability` results.

    Parameters
    ----------
    results : sequence of analysis.strings.StringStability
    ax : Axes, optional
    labels : sequence of str, optional
        Default: the gains and ``||G||_inf``.

    Returns
    -------
    BodeArtists
    """
    import matplotlib.pyplot as plt

    results = list(results)
    if not results or not all(hasattr(r, "magnitude") and hasattr(r, "frequency") for r in results):
        raise TypeError("results must be a non-empty sequence of StringStability objects")
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 4), layout="constrained")
    lines = []
    for i, r in enumerate(results):
        lab = labels[i] if labels is not None else (
            f"K_T={r.params['k_target']:g}, K_A={r.params['k_attacker']:g}: "
            f"||G||inf={r.hinf:.3f}" + (" (string stable)" if r.string_stable else ""))
        (ln,) = ax.semilogx(r.frequency, 20 * np.log10(r.magnitude), label=lab)
        lines.append(ln)
    lines.append(ax.axhline(0.0, color="k", lw=0.8, ls=":"))
    ax.set_xlabel("frequency (rad/s)")
    ax.set_ylabel(r"$|G(j\omega)|$ (dB)")
    ax.set_title(f"Predecessor-to-follower transfer ({results[0].channel})", fontsize=9)
    legend = ax.legend(fontsize=7)
    return BodeArtists(ax.figure, ax, lines, legend)


def plot_string_amplification(peaks, predicted, *, ax=None, labels=None) -> BodeArtists:
    """Measured peak deviation down the chain against ``|G(j w)|^k`` (time-domain proof).

    Parameters
    ----------
    peaks : sequence of array_like, each shape (n,)
        Peak deviation of each agent (m), leader first, one array per run.
    predicted : sequence of float
        ``|G(j w)|`` of each run (-).
    ax : Axes, optional
    labels : sequence of str, optional

    Returns
    -------
    BodeArtists
    """
    import matplotlib.pyplot as plt

    peaks = [np.asarray(p, dtype=float) for p in peaks]
    if len(peaks) != len(predicted) or not peaks:
        raise ValueError(f"peaks and predicted must have the same non-zero length, got {len(peaks)} and {len(predicted)}")
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 4), layout="constrained")
    lines = []
    for i, (p, g) in enumerate(zip(peaks, predicted)):
        k = np.arange(p.size)
        lab = labels[i] if labels is not None else f"run {i}"
        (m,) = ax.semilogy(k, p / p[0], "o", ms=4, label=f"{lab}: simulated")
        (ln,) = ax.semilogy(k, float(g) ** k, "-", color=m.get_color(), lw=1, label=f"{lab}: |G(jw)|^k = {g:.4f}^k")
        lines += [m, ln]
    ax.set_xlabel("agent index k (0 = leader)")
    ax.set_ylabel("peak cross-track deviation / leader's (-)")
    ax.set_title("Time-domain amplification down the chain", fontsize=9)
    legend = ax.legend(fontsize=7)
    return BodeArtists(ax.figure, ax, lines, legend)


def plot_robustness_map(da, *, ax=None) -> MapArtists:
    """Draw the probability of instability over the nominal gains, with its 0.5 level.

    Parameters
    ----------
    da : xarray.DataArray, shape (n0, n1)
        From :func:`analysis.robustness.robustness_map` (-).
    ax : Axes, optional

    Returns
    -------
    MapArtists
    """
    _check_map(da, "robustness_map")
    from matplotlib.colors import Normalize

    art, handles = _map(da, ax, cmap="viridis", norm=Normalize(0.0, 1.0),
                        label="probability of instability (-)", level=0.5, level_label="probability 0.5",
                        title=f"Probability of instability ({da.attrs.get('criterion', '')}, "
                              f"gain sigma {da.attrs.get('gain_sigma', float('nan')):.0%})")
    if handles:
        art.legend = art.ax.legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.9)
    return art


def plot_delay_margin_map(da, *, ax=None) -> MapArtists:
    """Draw the delay margin (s) over two parameters.

    Parameters
    ----------
    da : xarray.DataArray, shape (n0, n1)
        From :func:`analysis.loop_margins.delay_margin_map` (s).
    ax : Axes, optional

    Returns
    -------
    MapArtists
    """
    _check_map(da, "delay_margin_map")
    from matplotlib.colors import Normalize

    vals = np.asarray(da.values, dtype=float)
    vals = vals[np.isfinite(vals)]
    hi = float(np.percentile(vals, 98)) if vals.size else 1.0
    art, handles = _map(da, ax, cmap="cividis", norm=Normalize(0.0, hi or 1.0), label="delay margin (s)",
                        level=None, level_label="", title="Delay margin of the pair loop (turn-rate command)")
    return art
