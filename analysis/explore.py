"""Interactive stability explorer: one function computes what the sliders show.

:func:`find_stability_view` takes the gains, the speed, the desired separation and the turn rate,
and returns a :class:`StabilityView`: the nominal equilibrium (Eq. 16) with the eigenvalues of
its linearization (Eq. 17-19), a short phase portrait (Fig. 11) for the slice of the vector
field through the equilibrium, and the gain stability map at the same speed, separation and turn
rate with the current gains as a point on it. :func:`analysis.plotting.plot_stability_view`
draws it. :func:`stability_explorer` wires both to ipywidgets sliders for a notebook; the
callbacks are these plain functions, so they are tested with values, without a browser.

The gain map depends on ``v``, ``r_d``, ``omega`` and the law variant only, so moving a gain
slider moves the point without recomputing the map (the maps are cached).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

__all__ = ["StabilityView", "find_stability_view", "stability_explorer", "explorer_box", "MAP_GRID"]

#: Default gain grid of the explorer's map: ``K_T`` -6..10 x ``K_A`` -3..10 (as ``platoon
#: reproduce``'s gain map, coarser), 41 x 41 points.
MAP_GRID = {"k_target": (-6.0, 10.0, 41), "k_attacker": (-3.0, 10.0, 41)}


@dataclass(frozen=True)
class StabilityView:
    """What the stability explorer shows for one parameter set.

    Attributes
    ----------
    params : dict
        ``k_target``, ``k_attacker`` (-), ``v`` (m/s), ``r_d`` (m), ``omega`` (rad/s),
        ``lateral``, ``velocity``.
    equilibrium : analysis.relative.Equilibrium or None
        The nominal equilibrium, None when none exists (turn too tight for ``v`` and ``r_d``).
    portrait : analysis.portrait.PhasePortrait or None
        Trajectories from the six default initial states and the field, None without an
        equilibrium.
    stability_map : xarray.DataArray, shape (n0, n1)
        Spectral abscissa (1/s) over ``k_target`` x ``k_attacker`` at ``v``, ``r_d``,
        ``omega``; NaN where no equilibrium exists.
    message : str
        One line for the reader: the equilibrium, the verdict, or why there is none.
    """

    params: dict
    equilibrium: object
    portrait: object
    stability_map: object
    message: str = ""

    @property
    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues (1/s), shape (3,), complex; empty without an equilibrium."""
        if self.equilibrium is None:
            return np.zeros(0, dtype=complex)
        return np.asarray(self.equilibrium.eigenvalues)

    @property
    def spectral_abscissa(self) -> float:
        """Largest real part of the eigenvalues (1/s); NaN without an equilibrium."""
        return float(self.equilibrium.spectral_abscissa) if self.equilibrium is not None else math.nan

    @property
    def stable(self) -> bool:
        """True when an equilibrium exists and every eigenvalue has a negative real part."""
        return self.equilibrium is not None and bool(self.equilibrium.stable)

    @property
    def point(self) -> tuple:
        """The current gains ``(k_target, k_attacker)`` (-), the point on the map."""
        return (float(self.params["k_target"]), float(self.params["k_attacker"]))


@lru_cache(maxsize=64)
def _gain_map(lateral, velocity, v, r_d, omega, grid):
    from analysis.relative import RelativeModel

    (n0, (a0, b0, k0)), (n1, (a1, b1, k1)) = grid
    model = RelativeModel(lateral=lateral, velocity=velocity)
    from analysis.stability import stability_map

    return stability_map(
        model, grid={n0: np.linspace(a0, b0, k0), n1: np.linspace(a1, b1, k1)},
        v=v, r_d=r_d, omega=omega,
    )


def find_stability_view(*, k_target: float = 2.0, k_attacker: float = 4.0, v: float = 30.0,
                        r_d: float = 50.0, omega_deg: float = 3.0, lateral: str = "sine",
                        velocity: str = "downstream", portrait: bool = True,
                        t_final: float = 40.0, map_grid: dict | None = None) -> StabilityView:
    """Compute the explorer's view for one parameter set (the callback of the sliders).

    Parameters
    ----------
    k_target : float
        Gain ``K_T`` on the predecessor's angle (-), Eq. 8/10.
    k_attacker : float
        Gain ``K_A`` on the agent's own angle (-), Eq. 8/10.
    v : float
        Speed (m/s), > 0.
    r_d : float
        Desired separation (m), > 0.
    omega_deg : float
        Turn rate of the predecessor (deg/s; degrees at this edge, radians inside).
    lateral : {"sine", "small_angle"}
        Lateral law: sine (Eq. 10) or small-angle (Eq. 8).
    velocity : {"downstream", "upstream"}
        Velocity law: downstream (Eq. 11) or upstream (Eq. 9).
    portrait : bool
        Integrate the phase portrait (about a second); False leaves it out.
    t_final : float
        Integration time of the portrait's trajectories (s), > 0.
    map_grid : dict, optional
        ``{"k_target": (low, high, n), "k_attacker": (low, high, n)}`` (-); default
        :data:`MAP_GRID`.

    Returns
    -------
    StabilityView

    Raises
    ------
    TypeError, ValueError
        For a parameter that is not a finite number, a physical parameter outside
        :data:`analysis.checks.PARAMETER_RANGES` (``v`` and ``r_d`` > 0), a non-positive
        ``t_final``, an unknown law, or a bad ``map_grid``.
    """
    from analysis.checks import check_parameter, check_real
    from analysis.relative import RelativeModel

    kt = check_parameter("k_target", k_target)
    ka = check_parameter("k_attacker", k_attacker)
    v = check_parameter("v", v)
    r_d = check_parameter("r_d", r_d)
    omega = check_parameter("omega", math.radians(check_real("omega_deg", omega_deg, "deg/s")),
                            label="omega (from omega_deg)")
    t_final = check_real("t_final", t_final, "s", positive=True)
    grid = dict(MAP_GRID if map_grid is None else map_grid)
    if sorted(grid) != ["k_attacker", "k_target"]:
        raise ValueError(f"map_grid must have the keys 'k_target' and 'k_attacker', got {sorted(grid)}")
    key = []
    for name in ("k_target", "k_attacker"):
        try:
            lo, hi, n = grid[name]
        except (TypeError, ValueError):
            raise ValueError(f"map_grid[{name!r}] must be (low, high, n), got {grid[name]!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi and int(n) == n and n >= 2):
            raise ValueError(f"map_grid[{name!r}] must have low < high and an integer n >= 2, "
                             f"got {grid[name]!r}")
        key.append((name, (float(lo), float(hi), int(n))))
    model = RelativeModel(k_target=kt, k_attacker=ka, lateral=lateral, velocity=velocity)
    params = {"k_target": kt, "k_attacker": ka, "v": v, "r_d": r_d, "omega": omega,
              "lateral": model.lateral, "velocity": model.velocity}
    da = _gain_map(model.lateral, model.velocity, v, r_d, omega, tuple(key))
    try:
        eq = model.equilibrium(v=v, r_d=r_d, omega=omega)
    except ValueError as exc:
        return StabilityView(params, None, None, da, f"no equilibrium: {exc}")
    pp = None
    if portrait:
        from analysis.portrait import find_phase_portrait

        pp = find_phase_portrait(model, v=v, r_d=r_d, omega=omega, t_final=t_final,
                                 n_points=200, rtol=1e-6, atol=1e-8, field_n=2)
    lam_prev, lam_k, rho = eq.state
    verdict = "stable" if eq.stable else "unstable"
    msg = (f"equilibrium [{math.degrees(lam_prev):.3f} deg, {math.degrees(lam_k):.3f} deg, "
           f"{rho:.3f} m]: {verdict}, spectral abscissa {eq.spectral_abscissa:.4g} 1/s")
    if pp is not None:
        msg += f"; {sum(t.converged for t in pp.trajectories)} of {len(pp.trajectories)} trajectories converge"
    return StabilityView(params, eq, pp, da, msg)


def stability_explorer(**initial):
    """An ipywidgets explorer: sliders for the gains, speed, separation and turn rate.

    Every change calls :func:`find_stability_view` and redraws
    :func:`analysis.plotting.plot_stability_view` (eigenvalues, phase-portrait slice, gain map
    with the current point). Needs ``ipywidgets`` (the ``notebooks`` extra).

    Parameters
    ----------
    **initial
        Starting values of the keyword arguments of :func:`find_stability_view`
        (``k_target``, ``k_attacker``, ``v``, ``r_d``, ``omega_deg``, ``lateral``,
        ``velocity``).

    Returns
    -------
    ipywidgets.VBox
        The sliders, a status line and the figure; ``.update(**values)`` sets sliders and
        redraws, ``.view`` is the last :class:`StabilityView`.
    """
    import ipywidgets as w

    from analysis import plotting

    values = {"k_target": 2.0, "k_attacker": 4.0, "v": 30.0, "r_d": 50.0, "omega_deg": 3.0,
              "lateral": "sine", "velocity": "downstream"}
    unknown = set(initial) - set(values)
    if unknown:
        raise ValueError(f"unknown explorer parameter(s) {sorted(unknown)}; expected {sorted(values)}")
    values.update(initial)
    style = {"description_width": "150px"}
    layout = w.Layout(width="420px")

    def slider(key, lo, hi, step, label):
        return w.FloatSlider(value=values[key], min=lo, max=hi, step=step, description=label,
                             continuous_update=False, style=style, layout=layout)

    controls = {
        "k_target": slider("k_target", -6.0, 10.0, 0.1, "K_T"),
        "k_attacker": slider("k_attacker", -3.0, 10.0, 0.1, "K_A"),
        "v": slider("v", 1.0, 60.0, 0.5, "speed v (m/s)"),
        "r_d": slider("r_d", 5.0, 150.0, 1.0, "separation r_d (m)"),
        "omega_deg": slider("omega_deg", -20.0, 20.0, 0.1, "turn rate (deg/s)"),
        "lateral": w.Dropdown(options=["sine", "small_angle"], value=values["lateral"],
                              description="lateral law", style=style),
        "velocity": w.Dropdown(options=["downstream", "upstream"], value=values["velocity"],
                               description="velocity law", style=style),
    }
    figure = plotting.stability_view_axes()[0].figure

    def draw(view):
        plotting.plot_stability_view(view, axes=plotting.stability_view_axes(figure))
        return figure

    rows = [w.HBox([w.VBox(list(controls.values())[:4]), w.VBox(list(controls.values())[4:])])]
    return explorer_box(controls, find_stability_view, draw, lambda view: view.message,
                        rows=rows, attr="view")


def explorer_box(controls: dict, compute, draw, describe, *, rows=None, attr: str = "result"):
    """Wire ipywidgets controls to a compute function and a drawing (both explorers use it).

    Each change of a control's value calls ``compute(**values)``, then ``draw(result)`` (which
    returns the figure to show) and ``describe(result)`` (a one-line status).

    Parameters
    ----------
    controls : dict of str to ipywidgets.ValueWidget
        Keyword name of ``compute`` -> the widget setting it.
    compute : callable
        ``compute(**values) -> result``.
    draw : callable
        ``draw(result) -> matplotlib.figure.Figure``, shown below the controls.
    describe : callable
        ``describe(result) -> str``, the status line.
    rows : list of ipywidgets.Widget, optional
        How the controls are laid out; default one row.
    attr : str
        Name of the attribute holding the last result on the returned box.

    Returns
    -------
    ipywidgets.VBox
        With ``.controls``, ``.update(**values)`` (sets controls, redraws once, returns the
        result) and the last result as ``.<attr>``.
    """
    import html

    import ipywidgets as w
    from IPython.display import display

    status = w.HTML()
    out = w.Output()
    box = w.VBox([*(rows or [w.HBox(list(controls.values()))]), status, out])

    def redraw(_change=None):
        result = compute(**{k: c.value for k, c in controls.items()})
        setattr(box, attr, result)
        figure = draw(result)
        status.value = f"<code>{html.escape(describe(result))}</code>"
        out.clear_output(wait=True)
        with out:
            display(figure)
        return result

    def update(**new):
        bad = set(new) - set(controls)
        if bad:
            raise ValueError(f"unknown explorer parameter(s) {sorted(bad)}; expected {sorted(controls)}")
        for c in controls.values():
            c.unobserve(redraw, names="value")
        try:
            for k, val in new.items():
                controls[k].value = val
        finally:
            for c in controls.values():
                c.observe(redraw, names="value")
        return redraw()

    for c in controls.values():
        c.observe(redraw, names="value")
    box.controls = controls
    box.update = update
    redraw()
    return box
