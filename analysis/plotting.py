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
    "state_label",
    "parameter_label",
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
