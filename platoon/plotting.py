"""Plots of simulation results, of the studies and of fleets.

Trajectories, errors with 3-sigma bounds, covariance, separation, cross-track distance, the
Fig. 7 table, the Eq. 12 curve, fleets in their airspace (Fig. 14 and 16) with their agents'
errors (Fig. 15 and 17), and an animation of the platoon (GIF).

Every ``plot_*(data, *, ax=None, ...)`` only draws numbers computed beforehand and returns a
handle (an Axes, or a small dataclass of the figure and its artists); no ``plt.show()``, no
rcParams change. Degrees appear only in labels; the data are SI and radians.
"""
from __future__ import annotations

import pathlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from os import PathLike
from typing import TYPE_CHECKING, Union

import numpy as np
from numpy.typing import ArrayLike

from analysis.files import atomic_path
from platoon.airspace import LayersAirspace, ZonesAirspace

if TYPE_CHECKING:
    import xarray as xr
    from matplotlib.axes import Axes

    from platoon.results import SimulationResult

#: What the plot functions draw: a simulation result, or its dataset.
Result = Union["SimulationResult", "xr.Dataset"]

__all__ = [
    "ErrorPlot",
    "plot_trajectories",
    "plot_errors",
    "plot_covariance",
    "CovarianceGrowthPlot",
    "covariance_growth_axes",
    "plot_covariance_growth",
    "plot_separation",
    "plot_gps_gap",
    "plot_rd_curve",
    "FleetAxes",
    "plot_fleet",
    "AgentErrorAxes",
    "plot_agent_errors",
    "plot_cross_track",
    "animate_platoon",
    "plot_consistency",
]


def _axes(ax):
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt

    _, ax = plt.subplots()
    return ax


def _dataset(result):
    ds = getattr(result, "dataset", result)
    if not hasattr(ds, "data_vars"):
        raise TypeError(f"expected a SimulationResult or an xarray.Dataset, got {type(result).__name__}")
    return ds


def _check_platoon(ds, platoon):
    B = ds.sizes["platoon"]
    if isinstance(platoon, bool) or not isinstance(platoon, (int, np.integer)) or not 0 <= platoon < B:
        raise ValueError(f"platoon must be an index in [0, {B - 1}], got {platoon!r}")
    return int(platoon)


def _agents(ds, platoon, agents):
    active = np.nonzero(ds.active.values[platoon].astype(bool))[0]
    if agents is None:
        return [int(a) for a in active]
    agents = [int(a) for a in agents]
    bad = [a for a in agents if a not in set(active.tolist())]
    if bad:
        raise ValueError(f"agents {bad} are not active in platoon {platoon}; active: {active.tolist()}")
    return agents


def plot_trajectories(result: Result, *, ax: Axes | None = None,
                      platoons: Sequence[int] | None = None, estimated: bool = False,
                      path: bool = True, target: bool = True) -> Axes:
    """Horizontal trajectories of every agent, with the path and the virtual target.

    Parameters
    ----------
    result : SimulationResult or xarray.Dataset
    ax : matplotlib.axes.Axes, optional
    platoons : sequence of int, optional
        Which platoons (default all).
    estimated : bool
        Also draw the estimated trajectories (dotted).
    path : bool
        Draw each platoon's path (dashed grey); needs a SimulationResult.
    target : bool
        Draw the virtual target (agent 0) when there is one.

    Returns
    -------
    matplotlib.axes.Axes
        Lines labelled ``"P<b> agent <i>"`` (agents numbered from 1 as in the paper).
    """
    ds = _dataset(result)
    ax = _axes(ax)
    B = ds.sizes["platoon"]
    platoons = range(B) if platoons is None else [_check_platoon(ds, b) for b in platoons]
    paths = result.paths() if (path and hasattr(result, "paths")) else None
    for b in platoons:
        if paths is not None:
            p = paths[b]
            s = np.linspace(0, p.length if p.closed else np.nanmax(ds.path_s.values[:, b]) + 50, 2000)
            xy = p.point(s)
            ax.plot(xy[:, 0], xy[:, 1], "--", color="0.6", lw=1, label=f"P{b} path" if b == platoons[0] else None)
        for i in _agents(ds, b, None):
            xt = ds.x_true.values[:, b, i]
            line, = ax.plot(xt[:, 0], xt[:, 1], lw=1.2, label=f"P{b} agent {i + 1}")
            ax.plot(xt[-1, 0], xt[-1, 1], "o", color=line.get_color(), ms=4)
            if estimated:
                xe = ds.x_est.values[:, b, i]
                ax.plot(xe[:, 0], xe[:, 1], ":", color=line.get_color(), lw=1,
                        label=f"P{b} agent {i + 1} estimate")
        if target and np.isfinite(ds.x_target.values[:, b, 0]).any():
            xt = ds.x_target.values[:, b]
            ax.plot(xt[-1, 0], xt[-1, 1], "o", mfc="white", mec="k", ms=6, label=f"P{b} virtual target")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize="x-small", ncol=2)
    return ax


@dataclass
class ErrorPlot:
    """Handle of :func:`plot_errors`: the figure, its two axes (x, y) and the artists."""

    figure: object
    axes: tuple
    error_lines: list = field(default_factory=list)
    bound_lines: list = field(default_factory=list)


def plot_errors(result: Result, *, platoon: int = 0, agents: Sequence[int] | None = None,
                axes: Sequence[Axes] | None = None) -> ErrorPlot:
    """Estimation errors of px and py with their +-3 sigma bounds from the EKF covariance.

    Parameters
    ----------
    result : SimulationResult or xarray.Dataset
    platoon : int
    agents : sequence of int, optional
        Slots (0 = leader); default all active agents.
    axes : pair of matplotlib.axes.Axes, optional

    Returns
    -------
    ErrorPlot
    """
    ds = _dataset(result)
    b = _check_platoon(ds, platoon)
    agents = _agents(ds, b, agents)
    if axes is None:
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(2, 1, sharex=True)
    else:
        axes = tuple(axes)
        if len(axes) != 2:
            raise ValueError(f"axes must be two Axes (x, y), got {len(axes)}")
        fig = axes[0].figure
    t = ds.time.values
    handle = ErrorPlot(fig, tuple(axes))
    for k, (name, sig) in enumerate((("px", "sigma_px"), ("py", "sigma_py"))):
        ax = axes[k]
        for i in agents:
            e = ds.x_est.sel(state=name).values[:, b, i] - ds.x_true.sel(state=name).values[:, b, i]
            line, = ax.plot(t, e, lw=1, label=f"agent {i + 1} error")
            s3 = 3 * ds[sig].values[:, b, i]
            up, = ax.plot(t, s3, "--", color=line.get_color(), lw=0.8, label=f"agent {i + 1} +-3 sigma")
            lo, = ax.plot(t, -s3, "--", color=line.get_color(), lw=0.8)
            handle.error_lines.append(line)
            handle.bound_lines += [up, lo]
        ax.set_ylabel(f"{name[1]} error (m)")
    axes[1].set_xlabel("time (s)")
    axes[0].legend(fontsize="x-small", ncol=2)
    return handle


_COV = {
    ("sigma", "x"): ("sigma_px", "standard deviation of px (m)"),
    ("sigma", "y"): ("sigma_py", "standard deviation of py (m)"),
    ("sigma", "along"): ("sigma_along", "standard deviation along the track (m)"),
    ("sigma", "cross"): ("sigma_cross", "standard deviation across the track (m)"),
    ("variance", "x"): ("variance_px", "variance of px (m$^2$)"),
    ("variance", "y"): ("variance_py", "variance of py (m$^2$)"),
    ("variance", "along"): ("variance_along", "variance along the track (m$^2$)"),
    ("variance", "cross"): ("variance_cross", "variance across the track (m$^2$)"),
}


def plot_covariance(result: Result, *, ax: Axes | None = None, platoon: int = 0,
                    agents: Sequence[int] | None = None, quantity: str = "sigma",
                    axis: str = "x") -> Axes:
    """EKF position uncertainty of each agent against time.

    Parameters
    ----------
    result : SimulationResult or xarray.Dataset
    ax : matplotlib.axes.Axes, optional
    platoon : int
    agents : sequence of int, optional
    quantity : {"sigma", "variance"}
        Standard deviation (m) or variance (m^2); the label says which.
    axis : {"x", "y", "along", "cross"}
        Inertial px or py, or along / across the track.

    Returns
    -------
    matplotlib.axes.Axes
    """
    if (quantity, axis) not in _COV:
        raise ValueError(f"quantity must be 'sigma' or 'variance' and axis one of x, y, along, cross; "
                         f"got quantity={quantity!r}, axis={axis!r}")
    ds = _dataset(result)
    b = _check_platoon(ds, platoon)
    agents = _agents(ds, b, agents)
    ax = _axes(ax)
    var, label = _COV[(quantity, axis)]
    for i in agents:
        ax.plot(ds.time.values, ds[var].values[:, b, i], lw=1, label=f"agent {i + 1}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(label)
    ax.legend(fontsize="x-small", ncol=3)
    return ax


@dataclass
class CovarianceGrowthPlot:
    """Handles of :func:`plot_covariance_growth`.

    Attributes
    ----------
    figure : matplotlib.figure.Figure
    time, sizes : matplotlib.axes.Axes
        Uncertainty against time; peak uncertainty against the number of agents.
    platoon : Line2D
        ``sqrt(P)`` of the selected platoon against time.
    agents : list of Line2D
        Each agent's standard deviation against time.
    fixes : list of Line2D
        Vertical lines at the GPS fixes.
    peak : Line2D
        Largest ``sqrt(P)`` against the number of agents.
    selected : Line2D
        The selected size on that curve.
    """

    figure: object
    time: object
    sizes: object
    platoon: object
    agents: list
    fixes: list
    peak: object
    selected: object


def covariance_growth_axes(figure=None) -> list:
    """Two Axes for :func:`plot_covariance_growth`, on a figure without pyplot.

    The figure is not registered with pyplot (a notebook widget redraws it in place and shows
    it with ``IPython.display.display``).

    Parameters
    ----------
    figure : matplotlib.figure.Figure, optional
        Cleared and reused when given; default a new 12 x 4.2 inch figure.

    Returns
    -------
    list of Axes
    """
    from matplotlib.figure import Figure

    if figure is None:
        figure = Figure(figsize=(12, 4.2), layout="constrained")
    else:
        figure.clear()
    return list(figure.subplots(1, 2, width_ratios=[1.6, 1.0]))


def plot_covariance_growth(growth, *, axes=None) -> CovarianceGrowthPlot:
    """Draw a :class:`platoon.explore.CovarianceGrowth`: uncertainty against time and agents.

    Left: each agent's position standard deviation ``sqrt(max(var px, var py))`` (thin) and
    ``sqrt(P)`` of Eq. 12 (thick) of the selected platoon against time, the leader's GPS fixes
    as vertical lines. Right: the largest ``sqrt(P)`` over the run against the number of agents
    (the trend of Fig. 7), the selected size marked.

    Parameters
    ----------
    growth : platoon.explore.CovarianceGrowth
        From :func:`platoon.explore.find_covariance_growth`.
    axes : sequence of 2 Axes, optional
        Default: a new pyplot figure.

    Returns
    -------
    CovarianceGrowthPlot
    """
    for attr in ("sigma_m", "p_max_m2", "time_s", "sizes", "fix_times_s"):
        if not hasattr(growth, attr):
            raise TypeError(f"growth must be a CovarianceGrowth from find_covariance_growth, "
                            f"got {type(growth).__name__}")
    if axes is None:
        import matplotlib.pyplot as plt

        _, axes = plt.subplots(1, 2, figsize=(12, 4.2), layout="constrained",
                               width_ratios=[1.6, 1.0])
    axes = list(axes)
    if len(axes) != 2:
        raise ValueError(f"axes must be 2 Axes (time, sizes), got {len(axes)}")
    ax_t, ax_n = axes
    k = growth.index
    t = growth.time_s
    lines = []
    for i in range(int(growth.agents)):
        (ln,) = ax_t.plot(t, growth.sigma_m[:, k, i], lw=0.8, alpha=0.8,
                          label="leader" if i == 0 else ("followers" if i == 1 else None),
                          color="tab:orange" if i == 0 else "0.55")
        lines.append(ln)
    (plat,) = ax_t.plot(t, growth.sigma_platoon_m, lw=2.2, color="tab:blue",
                        label=r"platoon $\sqrt{P}$ (Eq. 12)")
    fixes = [ax_t.axvline(f, color="tab:green", lw=0.6, alpha=0.5,
                          label="GPS fix" if j == 0 else None)
             for j, f in enumerate(growth.fix_times_s)]
    ax_t.set_xlabel("time (s)")
    ax_t.set_ylabel("position standard deviation (m)")
    every = "never" if not np.isfinite(growth.gps_interval_s) else f"every {growth.gps_interval_s:g} s"
    ax_t.set_title(f"{growth.agents} agent(s), leader GPS {every}", fontsize=10)
    ax_t.set_xlim(t[0], t[-1])
    ax_t.legend(fontsize="small", loc="upper left")
    peak = growth.peak_sigma_m
    (pk,) = ax_n.plot(growth.sizes, peak, "o-", color="tab:blue", label=r"largest $\sqrt{P}$")
    (sel,) = ax_n.plot([growth.agents], [peak[k]], "o", ms=12, mfc="none", mec="tab:red", mew=2,
                       label=f"{growth.agents} agent(s): {peak[k]:.1f} m")
    ax_n.set_xlabel("agents in the platoon")
    ax_n.set_ylabel(r"largest $\sqrt{P}$ over the run (m)")
    ax_n.set_xticks(growth.sizes)
    ax_n.set_ylim(bottom=0)
    ax_n.set_title("Fig. 7: more agents, less uncertainty", fontsize=10)
    ax_n.legend(fontsize="small")
    return CovarianceGrowthPlot(ax_t.figure, ax_t, ax_n, plat, lines, fixes, pk, sel)


def plot_separation(result: Result, *, ax: Axes | None = None, platoon: int = 0,
                    agents: Sequence[int] | None = None) -> Axes:
    """Distance of each follower to its predecessor, the desired ``r_d`` and the collision distance.

    Parameters
    ----------
    result : SimulationResult or xarray.Dataset
    ax : matplotlib.axes.Axes, optional
    platoon : int
    agents : sequence of int, optional
        Followers (slots >= 1); default all.

    Returns
    -------
    matplotlib.axes.Axes
    """
    ds = _dataset(result)
    b = _check_platoon(ds, platoon)
    agents = [a for a in _agents(ds, b, agents) if a >= 1]
    ax = _axes(ax)
    t = ds.time.values
    for i in agents:
        ax.plot(t, ds.separation.values[:, b, i], lw=1, label=f"agents {i}-{i + 1}")
    ax.plot(t, ds.r_d.values[:, b], "k--", lw=1, label="desired $r_d$")
    cd = float(ds.attrs.get("collision_distance_m", 0.0))
    ax.axhline(cd, color="r", lw=1, ls=":", label=f"collision distance {cd:g} m")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("separation to predecessor (m)")
    ax.legend(fontsize="x-small", ncol=2)
    return ax


def plot_gps_gap(table: dict, *, ax: Axes | None = None, quantity: str = "sigma") -> Axes:
    """Fig. 7: largest position uncertainty against the GPS interval, one line per platoon size.

    Parameters
    ----------
    table : dict
        ``agents`` (k,), ``interval_s`` (m,), ``p_max_m2`` (k, m): the largest px or py variance
        over the run (Eq. 12's P), and ``sigma_cross_max_m`` (k, m): the largest standard
        deviation across the track, as returned by :func:`platoon.studies.gps_gap_study`.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; default a new figure.
    quantity : {"sigma", "variance", "sigma_cross"}
        Plot the standard deviation sqrt(P) (m), the variance P (m^2), or the standard
        deviation across the track (m).

    Returns
    -------
    matplotlib.axes.Axes
    """
    labels = {"sigma": "largest standard deviation of px or py (m)",
              "variance": "largest variance of px or py, $P_{max}$ (m$^2$)",
              "sigma_cross": "largest standard deviation across the track (m)"}
    if quantity not in labels:
        raise ValueError(f"quantity must be one of {sorted(labels)}, got {quantity!r}")
    ax = _axes(ax)
    P = np.asarray(table["p_max_m2"], float)
    x = np.asarray(table["interval_s"], float)
    for k, n in enumerate(table["agents"]):
        if quantity == "sigma_cross":
            y = np.asarray(table["sigma_cross_max_m"], float)[k]
        else:
            y = np.sqrt(P[k]) if quantity == "sigma" else P[k]
        ax.plot(x, y, "o-", label=f"{n} agent{'s' if n > 1 else ''}")
    ax.set_xlabel("time without GPS (GPS interval, s)")
    ax.set_ylabel(labels[quantity])
    ax.set_yscale("log")
    ax.legend(fontsize="x-small", ncol=3)
    return ax


def plot_cross_track(result: Result, *, ax: Axes | None = None, platoon: int = 0,
                     band_m: float | None = None) -> Axes:
    """Absolute cross-track distance of each follower to the path against time (Fig. 6).

    Parameters
    ----------
    result : SimulationResult or xarray.Dataset
        A run.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; default a new figure.
    platoon : int
        Platoon index.
    band_m : float, optional
        Draw a dashed line at this distance (m), e.g. a convergence band.

    Returns
    -------
    matplotlib.axes.Axes
        One line per follower, labelled ``"agent <i>"`` (agents numbered from 1).
    """
    ds = _dataset(result)
    b = _check_platoon(ds, platoon)
    ax = _axes(ax)
    followers = [a for a in _agents(ds, b, None) if a > 0]
    t = ds.time.values
    for a in followers:
        ax.plot(t, np.abs(ds.cross_track.values[:, b, a]), lw=1, label=f"agent {a + 1}")
    if band_m is not None:
        ax.axhline(float(band_m), color="k", lw=0.8, ls="--")
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("|cross-track distance| of each follower (m)")
    return ax


def plot_rd_curve(P: ArrayLike, r_d: ArrayLike, *, ax: Axes | None = None,
                  samples: tuple[ArrayLike, ArrayLike] | None = None) -> Axes:
    """Fig. 9: desired separation against the covariance (Eq. 12).

    Parameters
    ----------
    P : array_like, shape (k,)
        Variance (m^2).
    r_d : array_like, shape (k,)
        Desired separation (m).
    ax : matplotlib.axes.Axes, optional
    samples : tuple of array_like, optional
        ``(P, r_d)`` from a simulation, drawn as points.

    Returns
    -------
    matplotlib.axes.Axes
    """
    ax = _axes(ax)
    ax.plot(P, r_d, "k-", lw=1.5, label="Eq. 12")
    if samples is not None:
        ax.plot(samples[0], samples[1], ".", ms=3, alpha=0.5, label="simulation")
    ax.set_xlabel("largest px or py variance P (m$^2$)")
    ax.set_ylabel("desired separation $r_d$ (m)")
    ax.legend(fontsize="small")
    return ax


@dataclass
class FleetAxes:
    """Handles of :func:`plot_fleet`.

    Attributes
    ----------
    top : matplotlib.axes.Axes
        Top view (x, y in km).
    altitude : matplotlib.axes.Axes
        Altitude (m) against time (s).
    lines : list
        Trajectory lines of the top view, one per platoon.
    """

    top: object
    altitude: object
    lines: list


def plot_fleet(result: SimulationResult, *, axes: Sequence[Axes] | None = None,
               highlight: int | None = None,
               structure: LayersAirspace | ZonesAirspace | None = None) -> FleetAxes:
    """Fleet trajectories in its airspace: top view and altitude (Fig. 14 and 16).

    Parameters
    ----------
    result : platoon.results.SimulationResult
        A fleet run.
    axes : pair of matplotlib.axes.Axes, optional
        ``(top, altitude)``; default a new figure.
    highlight : int, optional
        Platoon drawn thick (the paper's turquoise platoon).
    structure : LayersAirspace or ZonesAirspace, optional
        Airspace whose rings and radial zones are drawn (default: from the result's scenario).

    Returns
    -------
    FleetAxes
    """
    import matplotlib.pyplot as plt

    ds = _dataset(result)
    if axes is None:
        fig, axes = plt.subplots(1, 2, figsize=(12, 5.2), gridspec_kw={"width_ratios": [1.3, 1]})
    top, alt = axes
    if structure is None and result.config.airspace is not None:
        structure = result.config.airspace.structure
    if isinstance(structure, ZonesAirspace):
        th = np.linspace(0, 2 * np.pi, 361)
        cx, cy = structure.center
        for ring in structure.rings:
            for r in (ring.radius_m - ring.width_m / 2, ring.radius_m + ring.width_m / 2):
                top.plot((cx + r * np.cos(th)) / 1e3, (cy + r * np.sin(th)) / 1e3, color="0.85", lw=0.8)
        for rad in structure.radials:
            u = np.array([np.cos(rad.angle_rad), np.sin(rad.angle_rad)])
            seg = np.array([rad.r_inner_m, rad.r_outer_m])
            top.plot((cx + seg * u[0]) / 1e3, (cy + seg * u[1]) / 1e3, color="0.85", lw=0.8, ls="--")
    x = ds.x_true.values  # (time, platoon, agent, state)
    active = ds.active.values.astype(bool)
    t = ds.time.values
    names = list(ds.platoon_name.values)
    cmap = plt.get_cmap("tab20")
    lines = []
    for b in range(x.shape[1]):
        hl = highlight is not None and b == highlight
        color = "c" if hl else cmap(b % 20)
        lw = 2.5 if hl else 1.0
        agents = np.flatnonzero(active[b])
        (ln,) = top.plot(x[:, b, 0, 0] / 1e3, x[:, b, 0, 1] / 1e3, color=color, lw=lw,
                         label=str(names[b]) + (" (highlighted)" if hl else ""))
        lines.append(ln)
        last = x[-1, b, agents]
        top.plot(last[:, 0] / 1e3, last[:, 1] / 1e3, "o", ms=2.5 if not hl else 3.5, color=color)
        alt.plot(t, x[:, b, 0, 2], color=color, lw=lw)
    top.set_xlabel("x (km)")
    top.set_ylabel("y (km)")
    top.set_aspect("equal", adjustable="datalim")
    top.set_title(f"{ds.attrs.get('scenario', '')}: top view (leaders' tracks, agents at the end)")
    top.legend(fontsize=6, ncol=2, loc="best")
    alt.set_xlabel("time (s)")
    alt.set_ylabel("altitude (m)")
    alt.set_title("altitude of each platoon")
    return FleetAxes(top, alt, lines)


@dataclass
class AgentErrorAxes:
    """Handles of :func:`plot_agent_errors`.

    Attributes
    ----------
    rmse : matplotlib.axes.Axes
        RMSE per agent (m), x and y bars, with the 2 m bound.
    sigma_x, sigma_y : matplotlib.axes.Axes
        Standard deviations sqrt(P_xx), sqrt(P_yy) (m) of each agent against time (s).
    bars : list
        The two bar containers (x, y).
    """

    rmse: object
    sigma_x: object
    sigma_y: object
    bars: list


def plot_agent_errors(result: SimulationResult, platoon: int, *, axes: Sequence[Axes] | None = None,
                      bound_m: float = 2.0) -> AgentErrorAxes:
    """RMSE and covariance of one platoon's agents (Fig. 15 and 17).

    Parameters
    ----------
    result : platoon.results.SimulationResult
        A run.
    platoon : int
        Platoon index.
    axes : sequence of three matplotlib.axes.Axes, optional
        ``(rmse, sigma_x, sigma_y)``; default a new figure.
    bound_m : float
        Horizontal line of the claim (m); default the paper's 2 m (Sec. 4.3,
        :data:`platoon.fleet.RMSE_BOUND_M`).

    Returns
    -------
    AgentErrorAxes
    """
    import matplotlib.pyplot as plt

    ds = result.dataset
    if not 0 <= platoon < ds.sizes["platoon"]:
        raise ValueError(f"platoon must be an index 0..{ds.sizes['platoon'] - 1}, got {platoon!r}")
    if axes is None:
        fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    ax_r, ax_x, ax_y = axes
    summary = result.summary()
    agents = sorted((a for a in summary["agents"] if a["platoon"] == platoon), key=lambda a: a["index"])
    idx = np.array([a["index"] for a in agents])
    rx = [a["rmse_x_m"] for a in agents]
    ry = [a["rmse_y_m"] for a in agents]
    b1 = ax_r.bar(idx + 1 - 0.2, rx, 0.4, label="x")
    b2 = ax_r.bar(idx + 1 + 0.2, ry, 0.4, label="y")
    ax_r.axhline(bound_m, color="k", ls="--", lw=1, label=f"{bound_m:g} m (paper)")
    ax_r.set_xlabel("agent (1 = leader, with GPS)")
    ax_r.set_ylabel("RMSE of the estimate (m)")
    ax_r.set_title(f"{ds.platoon_name.values[platoon]}: RMSE per agent")
    ax_r.legend(fontsize=8)
    t = ds.time.values
    for i in idx:
        ax_x.plot(t, ds.sigma_px.values[:, platoon, i], lw=1, label=f"agent {i + 1}")
        ax_y.plot(t, ds.sigma_py.values[:, platoon, i], lw=1, label=f"agent {i + 1}")
    ax_x.set_xlabel("time (s)")
    ax_x.set_ylabel("sigma of px, sqrt(P_xx) (m)")
    ax_y.set_xlabel("time (s)")
    ax_y.set_ylabel("sigma of py, sqrt(P_yy) (m)")
    ax_x.legend(fontsize=6, ncol=2)
    return AgentErrorAxes(ax_r, ax_x, ax_y, [b1, b2])


def animate_platoon(result: SimulationResult, out_path: str | PathLike, *,
                    platoons: Sequence[int] | None = None, fps: int = 10, every: int = 10,
                    tail_s: float = 20.0) -> pathlib.Path:
    """Animation of the platoons (GIF through ``matplotlib.animation.PillowWriter``).

    Parameters
    ----------
    result : SimulationResult
    out_path : str or pathlib.Path
        GIF file to write.
    platoons : sequence of int, optional
    fps : int
        Frames per second of the GIF.
    every : int
        Simulation steps per frame.
    tail_s : float
        Length of the trail behind each agent (s).

    Returns
    -------
    pathlib.Path
    """
    from pathlib import Path

    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    if not (isinstance(every, int) and every >= 1):
        raise ValueError(f"every must be an integer >= 1 (steps), got {every!r}")
    if not (isinstance(fps, int) and fps >= 1):
        raise ValueError(f"fps must be an integer >= 1, got {fps!r}")
    ds = _dataset(result)
    B = ds.sizes["platoon"]
    platoons = range(B) if platoons is None else [_check_platoon(ds, b) for b in platoons]
    fig, ax = plt.subplots()
    plot_trajectories(result, ax=ax, platoons=platoons, target=False)
    for line in list(ax.lines):
        if "agent" in str(line.get_label()) or line.get_marker() == "o":
            line.set_alpha(0.15)
    x = ds.x_true.values
    dt = float(ds.attrs["dt_s"])
    tail = max(1, int(tail_s / dt))
    slots = [(b, i) for b in platoons for i in _agents(ds, b, None)]
    dots = ax.plot([], [], "o", ms=4, color="k")[0]
    trails = [ax.plot([], [], "-", lw=1.5)[0] for _ in slots]
    title = ax.set_title("t = 0 s")
    frames = range(0, x.shape[0], every)

    def draw(k):
        dots.set_data(x[k, [b for b, _ in slots], [i for _, i in slots], 0],
                      x[k, [b for b, _ in slots], [i for _, i in slots], 1])
        for line, (b, i) in zip(trails, slots):
            lo = max(0, k - tail)
            line.set_data(x[lo:k + 1, b, i, 0], x[lo:k + 1, b, i, 1])
        title.set_text(f"t = {k * dt:.0f} s")
        return [dots, title, *trails]

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    out_path = Path(out_path)
    try:
        with atomic_path(out_path) as tmp:  # hidden sibling with the .gif suffix (the writer's format)
            anim.save(tmp, writer=PillowWriter(fps=fps))
    finally:
        plt.close(fig)
    return out_path


def plot_consistency(ds: xr.Dataset, *, axes: Sequence[Axes] | None = None,
                     agents: Sequence[int] | None = None, log: bool = True) -> np.ndarray:
    """ANEES over time with its two-sided chi-square band, one panel per estimator kind.

    Parameters
    ----------
    ds : xarray.Dataset
        As returned by :func:`platoon.consistency.find_consistency` (``anees`` over
        ``kind`` x ``update_time`` (s) x ``agent``, attributes ``band_lo``, ``band_hi``, ``runs``).
    axes : sequence of matplotlib.axes.Axes, optional
        One per kind (default: a new figure, kinds side by side, shared y axis).
    agents : sequence of int, optional
        Agent indices to draw (default all).
    log : bool
        Logarithmic ANEES axis (an overconfident filter reaches tens).

    Returns
    -------
    numpy.ndarray of matplotlib.axes.Axes, shape (kinds,)
    """
    if not hasattr(ds, "data_vars") or "anees" not in ds:
        raise TypeError(f"expected a consistency Dataset with 'anees', got {type(ds).__name__}")
    kinds = [str(k) for k in ds.kind.values]
    if axes is None:
        import matplotlib.pyplot as plt

        _, axes = plt.subplots(1, len(kinds), figsize=(4.2 * len(kinds), 3.6), sharey=True,
                               squeeze=False)
        axes = axes[0]
    axes = np.atleast_1d(np.asarray(axes, dtype=object))
    if axes.size != len(kinds):
        raise ValueError(f"axes must hold one Axes per kind ({len(kinds)}), got {axes.size}")
    idx = list(range(ds.sizes["agent"])) if agents is None else [int(a) for a in agents]
    lo, hi = float(ds.attrs["band_lo"]), float(ds.attrs["band_hi"])
    t = ds.update_time.values
    import matplotlib as mpl

    cmap = mpl.colormaps["viridis"]
    for ax, k in zip(axes, kinds):
        a = ds.anees.sel(kind=k).values
        ax.axhspan(lo, hi, color="0.85", zorder=0, label=f"95 % band ({lo:.2f}-{hi:.2f})")
        ax.axhline(float(ds.attrs["dof"]), color="0.4", lw=0.8, ls="--")
        for j, i in enumerate(idx):
            ax.plot(t, a[:, i], lw=0.9, color=cmap(j / max(1, len(idx) - 1)), label=f"agent {i}")
        if log:
            ax.set_yscale("log")
        ax.set_title(f"{k} ({int(ds.attrs['runs'])} runs)")
        ax.set_xlabel("time (s)")
    axes[0].set_ylabel("x-y ANEES (2 dof)")
    axes[-1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    return axes
