"""Single-platoon studies behind the paper's figures: each runs shipped scenarios and returns numbers.

Every study takes an explicit seed and returns plain data (results, dicts of arrays); drawing
is in :mod:`platoon.plotting` and the paper's claims are checked in ``platoon.claims``.

* :func:`lateral_law_study`, :func:`convergence_metrics`: both lateral laws (Eq. 8, Eq. 10) on
  one path and how the followers converge to it (Fig. 6).
* :func:`gps_gap_study`, :func:`gps_gap_candidates`: largest position uncertainty for platoon
  sizes and GPS intervals (Fig. 7), and the candidate readings of "150 m in x".
* :func:`separation_curve`: Eq. 12 over a grid of variances (Fig. 9).
* :func:`leader_stop_study`: a stopping leader under both velocity laws (Fig. 12).
* :func:`dynamic_separation_study`: the dynamic against the fixed separation (Fig. 13).

Quantities
----------
* Path-following error: RMS over time and followers of the signed cross-track distance of the
  *true* position to the path (:meth:`platoon.paths.Path.project`), m.
* Fig. 7: for each platoon size and GPS interval, the largest over the run of the EKF's
  standard deviation across the track (``sigma_cross``, m) and of ``sqrt(P)``, P the largest
  px or py variance of Eq. 12.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from os import PathLike
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from analysis.files import write_json_atomic
from platoon.config import PathSpec, load_scenario, with_overrides
from platoon.guidance import dynamic_separation
from platoon.metrics import rmse
from platoon.simulate import simulate

if TYPE_CHECKING:
    from platoon.config import ScenarioConfig
    from platoon.results import SimulationResult

__all__ = ["lateral_law_study", "convergence_metrics", "follower_path_rms", "gps_gap_study",
           "gps_gap_candidates", "separation_curve", "leader_stop_study",
           "dynamic_separation_study", "PAPER_FILTER", "estimator_label"]

#: The paper's filter (SPEC 3): the standard EKF with Eq. 2's Euler prediction, as overrides.
#: The claims run it beside the scenarios' default (the consistent estimator).
PAPER_FILTER = {"estimator.kind": "ekf", "estimator.prediction": "euler"}


def estimator_label(config: ScenarioConfig) -> str:
    """``"<kind>, <prediction> prediction"`` of a scenario's estimator, for tables.

    Parameters
    ----------
    config : platoon.config.ScenarioConfig

    Returns
    -------
    str
    """
    e = config.estimator
    return f"{getattr(e, 'kind', 'ekf')}, {getattr(e, 'prediction', 'euler')} prediction"


def follower_path_rms(result: SimulationResult, t_from: float = 0.0) -> float:
    """RMS cross-track distance of the followers of every platoon to their path.

    Parameters
    ----------
    result : platoon.results.SimulationResult
        A run.
    t_from : float
        Start of the window (s).

    Returns
    -------
    float
        RMS over time (``t >= t_from``), platoons and followers of the true signed cross-track
        distance (m).
    """
    ds = result.dataset.sel(time=slice(t_from, None))
    e = ds.cross_track.values[:, :, 1:]
    return float(rmse(e.reshape(-1)))


def lateral_law_study(*, agents: int | None = 9, duration_s: float | None = 300.0,
                      seed: int = 1, path: dict | None = None, scenario: str = "figure8",
                      overrides: dict | None = None) -> dict[str, SimulationResult]:
    """Run a scenario with both lateral laws (Eq. 10 and Eq. 8).

    Parameters
    ----------
    agents : int or None
        Platoon size (None keeps the scenario's).
    duration_s : float or None
        Simulated time (s); None keeps the scenario's.
    seed : int
        Seed of both runs.
    path : dict, optional
        A path table replacing the scenario's (e.g. ``{"type": "circle", "radius_m": 80.0}``).
    scenario : str
        ``"figure8"`` (the paper's path) or ``"lateral-laws"`` (a 60 m radius circle).
    overrides : dict, optional
        Further dotted-key overrides (e.g. ``{"estimator.feedback": "estimate"}``).

    Returns
    -------
    dict
        ``{"sine": SimulationResult, "small_angle": SimulationResult}``.
    """
    out = {}
    for law in ("sine", "small_angle"):
        over = {"guidance.lateral": law, **dict(overrides or {})}
        if agents is not None:
            over["platoons.agents"] = agents
        if duration_s is not None:
            over["duration_s"] = duration_s
        if path is not None:
            over["platoons.path"] = dict(path)
        cfg = load_scenario(scenario, over)
        out[law] = simulate(cfg, seed=seed)
    return out


def convergence_metrics(result: SimulationResult, *, tol_m: float = 1.0, transient_s: float = 30.0,
                        steady_from_s: float = 60.0) -> dict[str, float]:
    """Path convergence of the followers of platoon 0 (Fig. 6).

    Parameters
    ----------
    result : platoon.results.SimulationResult
        A run; its platoon 0 is measured.
    tol_m : float
        Band around the path (m).
    transient_s : float
        End of the transient window (s).
    steady_from_s : float
        Start of the steady-state window (s).

    Returns
    -------
    dict
        ``settle_s``: first time after which every follower stays within ``tol_m`` of the path
        (s; NaN if never); ``rms_transient_m``: RMS cross-track distance over ``[0,
        transient_s]``; ``rms_steady_m``: over ``[steady_from_s, end]``; ``tail_steady_m``: mean
        absolute cross-track distance of the last agent over the steady window; ``overshoot_m``:
        largest cross-track distance on the other side of the path from the start, after the
        first crossing (m).
    """
    ds = result.dataset
    t = ds.time.values
    e = ds.cross_track.values[:, 0, 1:]
    a = np.abs(e)
    far = np.nonzero((a > tol_m).any(axis=1))[0]
    if far.size == 0:
        settle = 0.0
    elif far[-1] + 1 < t.size:
        settle = float(t[far[-1] + 1])
    else:
        settle = float("nan")
    side0 = np.sign(e[0])
    opp = np.where(e * side0 < 0, a, 0.0)
    return {"settle_s": settle,
            "rms_transient_m": float(np.sqrt(np.nanmean(e[t <= transient_s] ** 2))),
            "rms_steady_m": float(np.sqrt(np.nanmean(e[t >= steady_from_s] ** 2))),
            "tail_steady_m": float(np.nanmean(a[t >= steady_from_s, -1])),
            "overshoot_m": float(np.nanmax(opp))}


def gps_gap_study(agents: Sequence[int] = (1, 3, 5, 7, 9),
                  intervals: Sequence[float] = (1.0, 10.0, 30.0, 60.0, 120.0), *,
                  duration_s: float | None = None, seed: int = 7,
                  out_dir: str | PathLike | None = None, progress: bool = False,
                  overrides: dict | None = None) -> dict:
    """Fig. 7: largest position uncertainty for platoon sizes and GPS intervals.

    One simulation per GPS interval holds every platoon size as its own platoon (B batched
    estimators, padded to the largest size) on the ``gps-gap`` scenario. Each finished case is
    written at once (``interval_<T>s.nc`` and the table ``gps_gap.json`` under ``out_dir``), so
    an interrupted study keeps what it finished.

    Parameters
    ----------
    agents : sequence of int
        Platoon sizes (>= 1).
    intervals : sequence of float
        GPS intervals (s), multiples of the 1 s update interval.
    duration_s : float, optional
        Simulated time (s); default ``max(intervals) + 10``.
    seed : int
        Seed of every run.
    out_dir : pathlib.Path, optional
        Folder for each finished case (``interval_<T>s.nc``) and the table ``gps_gap.json``.
    progress : bool
        Progress bar of each run.
    overrides : dict, optional
        Further dotted-key overrides of every run (e.g. :data:`PAPER_FILTER`).

    Returns
    -------
    dict
        ``agents`` (k,), ``interval_s`` (m,), ``p_max_m2`` (k, m): the largest px or py
        variance over the run (P of Eq. 12), ``sigma_cross_max_m`` and ``sigma_along_max_m``
        (k, m): largest standard deviation across and along the track, ``nees_xy_mean``
        (k, m): mean x-y NEES of the platoon.
    """
    agents = [int(a) for a in agents]
    if not agents or min(agents) < 1:
        raise ValueError(f"agents must be platoon sizes >= 1, got {agents}")
    intervals = [float(t) for t in intervals]
    if not intervals or min(intervals) <= 0:
        raise ValueError(f"intervals must be GPS intervals > 0 (s), got {intervals}")
    base = load_scenario("gps-gap", overrides)
    duration = float(duration_s) if duration_s is not None else max(intervals) + 10.0
    spec = base.platoons[0]
    platoons = tuple(dataclasses.replace(spec, agents=a, name=f"{a} agents") for a in agents)
    table = {"agents": agents, "interval_s": intervals,
             "p_max_m2": np.full((len(agents), len(intervals)), np.nan),
             "sigma_cross_max_m": np.full((len(agents), len(intervals)), np.nan),
             "sigma_along_max_m": np.full((len(agents), len(intervals)), np.nan),
             "nees_xy_mean": np.full((len(agents), len(intervals)), np.nan),
             "t_since_fix_at_max_s": np.full((len(agents), len(intervals)), np.nan),
             "candidates": [], "duration_s": duration}
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
    for m, T in enumerate(intervals):
        cfg = with_overrides(dataclasses.replace(base, platoons=platoons),
                             {"sensors.gps_interval_s": T, "duration_s": duration})
        res = simulate(cfg, seed=seed, progress=progress)
        ds = res.dataset
        table["p_max_m2"][:, m] = np.nanmax(ds.p_max.values, axis=0)
        table["sigma_cross_max_m"][:, m] = np.nanmax(ds.sigma_cross.values, axis=(0, 2))
        table["sigma_along_max_m"][:, m] = np.nanmax(ds.sigma_along.values, axis=(0, 2))
        table["nees_xy_mean"][:, m] = np.nanmean(ds.nees_xy.values, axis=(0, 2))
        t_max = ds.time.values[np.nanargmax(ds.p_max.values, axis=0)]
        table["t_since_fix_at_max_s"][:, m] = np.mod(t_max + 1e-9, T)
        table["candidates"].append(_candidates(ds, agents))
        if out_dir is not None:
            res.to_netcdf(out_dir / f"interval_{T:g}s.nc")
            write_json_atomic(out_dir / "gps_gap.json",
                              {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in table.items()}
                              | {"finished_intervals_s": intervals[:m + 1]}, indent=2, default=float)
    return table


_CANDIDATES = (("sigma_px_m", "sigma_px"), ("sigma_py_m", "sigma_py"),
               ("sigma_cross_m", "sigma_cross"), ("sigma_along_m", "sigma_along"),
               ("variance_px_m2", "variance_px"), ("variance_py_m2", "variance_py"))


def _candidates(ds, agents):
    """Largest over time and agents of each candidate quantity of "150 m in x", per platoon."""
    out = {}
    for key, var in _CANDIDATES:
        vals = np.nanmax(ds[var].values, axis=(0, 2))
        out[key] = {str(n): float(v) for n, v in zip(agents, vals)}
    return out


def gps_gap_candidates(path: dict, agents: Sequence[int] = (1, 9), interval_s: float = 120.0,
                       duration_s: float = 130.0, seed: int = 7,
                       overrides: dict | None = None) -> dict[str, dict[str, float]]:
    """The candidate readings of Fig. 7's "150 m in x" on any path (e.g. a straight line).

    Runs the ``gps-gap`` scenario with the given path and platoon sizes and returns, for each
    size, the largest over the run of: the standard deviation of px and of py (inertial x, y),
    across and along the track (path frame, at the nearest path point), and the px, py
    variances.

    Parameters
    ----------
    path : dict
        Path table (``platoon.config.PathSpec`` fields), e.g. ``{"type": "straight"}``.
    agents : sequence of int
        Platoon sizes (>= 1).
    interval_s : float
        GPS interval (s).
    duration_s : float
        Simulated time (s).
    seed : int
        Seed of every run.
    overrides : dict, optional
        Further dotted-key overrides (e.g. :data:`PAPER_FILTER`).

    Returns
    -------
    dict
        ``{quantity: {str(agents): value}}`` with quantities ``sigma_px_m``, ``sigma_py_m``,
        ``sigma_cross_m``, ``sigma_along_m`` (m) and ``variance_px_m2``, ``variance_py_m2``
        (m^2).
    """
    agents = [int(a) for a in agents]
    if not agents or min(agents) < 1:
        raise ValueError(f"agents must be platoon sizes >= 1, got {agents}")
    if not isinstance(path, dict):
        raise TypeError(f"path must be a dict of PathSpec fields, got {type(path).__name__}")
    base = load_scenario("gps-gap", overrides)
    spec = dataclasses.replace(base.platoons[0], path=PathSpec(**path))
    platoons = tuple(dataclasses.replace(spec, agents=a, name=f"{a} agents") for a in agents)
    cfg = with_overrides(dataclasses.replace(base, platoons=platoons),
                         {"sensors.gps_interval_s": float(interval_s), "duration_s": float(duration_s)})
    return _candidates(simulate(cfg, seed=seed).dataset, agents)


def separation_curve(config: ScenarioConfig,
                     P: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 12 over a grid of variances for a scenario's guidance settings.

    Parameters
    ----------
    config : platoon.config.ScenarioConfig
        Scenario whose guidance gives r_d,min, r_d,max, P_min and P_max.
    P : array_like, optional
        Variances (m^2); default 0 to 1.5 P_max.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        P (m^2) and r_d (m).
    """
    g = config.guidance
    if P is None:
        P = np.linspace(0.0, 1.5 * g.p_max_m2, 301)
    P = np.asarray(P, float)
    return P, dynamic_separation(P, g.r_d_min_m, g.r_d_max_m, g.p_min_m2, g.p_max_m2)


def leader_stop_study(*, accel_limits: Sequence[float | None] = (None, 3.0), duration_s: float = 40.0,
                      seed: int = 12) -> dict[tuple[str, float | None], SimulationResult]:
    """The ``leader-stop`` scenario under both velocity laws, with and without acceleration limit.

    Parameters
    ----------
    accel_limits : sequence of float or None
        Acceleration limits (m/s^2); None is the paper's kinematics.
    duration_s : float
        Simulated time (s).
    seed : int
        Seed of every run.

    Returns
    -------
    dict
        ``(velocity law, accel limit) -> SimulationResult``.
    """
    out = {}
    for law in ("upstream", "downstream"):
        for a in accel_limits:
            cfg = load_scenario("leader-stop", {"guidance.velocity": law, "duration_s": duration_s,
                                                "limits.accel_mps2": "off" if a is None else a})
            out[(law, a)] = simulate(cfg, seed=seed)
    return out


def dynamic_separation_study(*, agents: int = 9, duration_s: float = 240.0, seed: int = 13,
                             overrides: dict | None = None) -> dict[str, SimulationResult]:
    """The ``dynamic-separation`` scenario with the dynamic r_d and with the fixed r_d,min.

    Parameters
    ----------
    agents : int
        Platoon size.
    duration_s : float
        Simulated time (s).
    seed : int
        Seed of every run.
    overrides : dict, optional
        Further dotted-key overrides (e.g. :data:`PAPER_FILTER`).

    Returns
    -------
    dict
        ``{"fixed": SimulationResult, "dynamic": SimulationResult}``.
    """
    out = {}
    for mode in ("fixed", "dynamic"):
        cfg = load_scenario("dynamic-separation", {**(overrides or {}), "guidance.separation": mode,
                                                   "platoons.agents": agents,
                                                   "duration_s": duration_s})
        out[mode] = simulate(cfg, seed=seed)
    return out
