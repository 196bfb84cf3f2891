"""Interactive estimator explorer: how the position uncertainty grows between GPS fixes.

:func:`find_covariance_growth` flies the ``gps-gap`` scenario (Fig. 7: the figure-8, 30 m/s,
50 m apart, radar between neighbours, only the leader has GPS) once for several platoon sizes
at a time (one batched estimator per size) and returns a :class:`CovarianceGrowth`: each
agent's position standard deviation against time and ``P`` of Eq. 12 (the largest px or py
variance of the platoon). :func:`platoon.plotting.plot_covariance_growth` draws it;
:func:`estimator_explorer` wires both to ipywidgets sliders (GPS interval, number of agents).
The callbacks are these plain functions, so they are tested with values, without a browser.

A run for one GPS interval serves every platoon size, so moving the agents slider only redraws
(the runs are cached per interval).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

__all__ = ["CovarianceGrowth", "find_covariance_growth", "estimator_explorer", "SIZES"]

#: Platoon sizes flown by default (the paper's Fig. 7 goes from 1 to 9 agents).
SIZES = tuple(range(1, 10))


@dataclass(frozen=True)
class CovarianceGrowth:
    """Position uncertainty of the centralized EKF against time, for several platoon sizes.

    Attributes
    ----------
    agents : int
        The selected platoon size (one of ``sizes``).
    gps_interval_s : float
        Time between the leader's GPS fixes (s); ``inf`` for no GPS after the start.
    sizes : numpy.ndarray, shape (k,)
        Platoon sizes flown (int).
    time_s : numpy.ndarray, shape (T,)
        Time (s).
    sigma_m : numpy.ndarray, shape (T, k, n)
        Per agent, ``sqrt(max(var px, var py))`` (m); NaN for slots beyond a platoon's size.
    p_max_m2 : numpy.ndarray, shape (T, k)
        ``P`` of Eq. 12: the largest px or py variance of each platoon (m^2).
    fix_times_s : numpy.ndarray, shape (f,)
        Times of the leaders' GPS fixes (s).
    """

    agents: int
    gps_interval_s: float
    sizes: np.ndarray
    time_s: np.ndarray
    sigma_m: np.ndarray
    p_max_m2: np.ndarray
    fix_times_s: np.ndarray

    @property
    def index(self) -> int:
        """Position of ``agents`` in ``sizes``."""
        return int(np.flatnonzero(self.sizes == self.agents)[0])

    @property
    def sigma_platoon_m(self) -> np.ndarray:
        """``sqrt(P)`` of the selected platoon against time (m), shape (T,)."""
        return np.sqrt(self.p_max_m2[:, self.index])

    @property
    def peak_sigma_m(self) -> np.ndarray:
        """Largest ``sqrt(P)`` over the run for each size (m), shape (k,): Fig. 7's curve."""
        return np.sqrt(np.nanmax(self.p_max_m2, axis=0))

    @property
    def sigma_max_m(self) -> float:
        """Largest ``sqrt(P)`` of the selected platoon over the run (m)."""
        return float(self.peak_sigma_m[self.index])


def _check_int(name, value, lo):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer >= {lo}, got {type(value).__name__} {value!r}")
    if value < lo:
        raise ValueError(f"{name} must be an integer >= {lo}, got {value}")
    return int(value)


@lru_cache(maxsize=16)
def _run(sizes, gps, duration_s, scenario, seed):
    from platoon.config import load_scenario, with_overrides
    from platoon.simulate import simulate

    base = load_scenario(scenario)
    spec = base.platoons[0]
    platoons = tuple(dataclasses.replace(spec, agents=a, name=f"{a} agents") for a in sizes)
    cfg = with_overrides(dataclasses.replace(base, platoons=platoons),
                         {"sensors.gps_interval_s": gps, "duration_s": duration_s})
    ds = simulate(cfg, seed=seed).dataset
    sigma = np.sqrt(np.maximum(ds.variance_px.values, ds.variance_py.values))
    active = np.arange(sigma.shape[2])[None, :] < np.asarray(sizes)[:, None]  # (k, n)
    sigma = np.where(active[None], sigma, np.nan)
    fix = ds.update_time.values[ds.gps_fix.values.astype(bool)] if "gps_fix" in ds else np.zeros(0)
    return ds.time.values, sigma, ds.p_max.values, fix


def find_covariance_growth(agents: int = 9, gps_interval_s: float = 60.0, *,
                           duration_s: float | None = None, sizes=None, scenario: str = "gps-gap",
                           seed: int = 7) -> CovarianceGrowth:
    """Fly the GPS-gap scenario and return how the position uncertainty grows (the callback).

    Parameters
    ----------
    agents : int
        The selected platoon size (>= 1); it is added to ``sizes`` if missing.
    gps_interval_s : float or None
        Time between the leader's GPS fixes (s), a multiple of the scenario's 1 s update
        interval; None or ``inf`` for no fix after the start.
    duration_s : float, optional
        Simulated time (s), > 0; default ``gps_interval_s + 30`` (150 s without GPS).
    sizes : sequence of int, optional
        Platoon sizes flown together, one batched estimator each; default :data:`SIZES`.
    scenario : str
        Shipped scenario name or TOML path; its first platoon is copied for every size.
    seed : int
        Seed of the noises (same seed, same numbers).

    Returns
    -------
    CovarianceGrowth

    Raises
    ------
    TypeError, ValueError
        For a size that is not an integer >= 1, a non-positive interval or duration.
    """
    agents = _check_int("agents", agents, 1)
    seed = _check_int("seed", seed, 0)
    if gps_interval_s is None or (isinstance(gps_interval_s, float) and math.isinf(gps_interval_s)):
        gps, interval = "never", math.inf
    else:
        if isinstance(gps_interval_s, bool) or not isinstance(gps_interval_s, (int, float, np.number)):
            raise TypeError(f"gps_interval_s must be a number of seconds or None, got {gps_interval_s!r}")
        interval = float(gps_interval_s)
        if not (math.isfinite(interval) and interval > 0):
            raise ValueError(f"gps_interval_s must be > 0 s (or None for no GPS), got {gps_interval_s!r}")
        gps = interval
    if duration_s is None:
        duration_s = 150.0 if math.isinf(interval) else interval + 30.0
    if isinstance(duration_s, bool) or not isinstance(duration_s, (int, float, np.number)) \
            or not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s must be a positive number of seconds, got {duration_s!r}")
    sizes = SIZES if sizes is None else sizes
    sizes = tuple(sorted({_check_int("sizes[i]", int(s) if isinstance(s, np.integer) else s, 1)
                          for s in sizes} | {agents}))
    time_s, sigma, p_max, fix = _run(sizes, gps, float(duration_s), str(scenario), seed)
    return CovarianceGrowth(agents, interval, np.array(sizes), time_s, sigma, p_max, fix)


def estimator_explorer(**initial):
    """An ipywidgets explorer: sliders for the GPS interval and the number of agents.

    Every change calls :func:`find_covariance_growth` and redraws
    :func:`platoon.plotting.plot_covariance_growth`. Needs ``ipywidgets`` and matplotlib.

    Parameters
    ----------
    **initial
        Starting ``agents`` (1-9) and ``gps_interval_s`` (s).

    Returns
    -------
    ipywidgets.VBox
        The sliders, a status line and the figure; ``.update(**values)`` sets sliders and
        redraws, ``.growth`` is the last :class:`CovarianceGrowth`.
    """
    import ipywidgets as w

    from analysis.explore import explorer_box  # the widget wiring both explorers share
    from platoon import plotting

    values = {"agents": 9, "gps_interval_s": 60.0}
    unknown = set(initial) - set(values)
    if unknown:
        raise ValueError(f"unknown explorer parameter(s) {sorted(unknown)}; expected {sorted(values)}")
    values.update(initial)
    style = {"description_width": "150px"}
    controls = {
        "agents": w.IntSlider(value=values["agents"], min=1, max=max(SIZES), step=1,
                              description="agents", continuous_update=False, style=style),
        "gps_interval_s": w.SelectionSlider(
            options=[1.0, 5.0, 10.0, 20.0, 30.0, 60.0, 90.0, 120.0],
            value=float(values["gps_interval_s"]), description="GPS interval (s)",
            continuous_update=False, style=style),
    }
    figure = plotting.covariance_growth_axes()[0].figure

    def draw(growth):
        plotting.plot_covariance_growth(growth, axes=plotting.covariance_growth_axes(figure))
        return figure

    def describe(growth):
        return (f"{growth.agents} agent(s), GPS every {growth.gps_interval_s:g} s: "
                f"largest sqrt(P) {growth.sigma_max_m:.2f} m")

    # Resolved at call time, so that a test may substitute a shorter flight.
    def compute(**values):
        return find_covariance_growth(**values)

    return explorer_box(controls, compute, draw, describe, attr="growth")
