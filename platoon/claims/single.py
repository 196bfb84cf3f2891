"""Report section: single-platoon simulations (SPEC section 6: Fig. 6, 7, 9, 12, 13).

Each claim runs shipped scenarios (``figure8``, ``gps-gap``, ``separation``, ``leader-stop``,
``dynamic-separation``) with :func:`platoon.simulate.simulate`, writes a PNG and returns a
:class:`platoon.reproduce.Claim` saying exactly which quantity it measured. ``quick=True``
shrinks platoons, case lists and durations (same verdict logic) to run in well under a minute.

Quantities
----------
* Path-following error: RMS over time and followers of the signed cross-track distance of the
  *true* position to the path (:meth:`platoon.paths.Path.project`), m.
* Fig. 7: for each platoon size and GPS interval, the largest over the run of the EKF's
  standard deviation *across the track* (``sigma_cross``, m; the paper's "x" with the SPEC's
  noise set, SPEC 6) and of ``sqrt(P)``, P the largest px or py variance of Eq. 12.
* Separation: distance of each follower to its predecessor (3-D, true positions), m.

Figures are drawn on ``matplotlib.figure.Figure`` objects (no pyplot state).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

__all__ = ["section", "gps_gap_study", "lateral_law_study", "leader_stop_study",
           "dynamic_separation_study", "separation_curve"]

#: Paper values of Fig. 7 (Sec. 3): one agent, nine agents, 2 min without GPS (m, "in x").
PAPER_FIG7_M = {1: 150.0, 9: 20.0}


def _figure(nrows=1, ncols=1, **kw):
    from matplotlib.figure import Figure

    fig = Figure(figsize=kw.pop("figsize", (6.4 * ncols, 4.0 * nrows)))
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def _save(fig, path):
    fig.tight_layout()
    tmp = Path(path).with_name(Path(path).stem + ".tmp.png")
    fig.savefig(tmp, dpi=100)
    os.replace(tmp, path)


def _write_json(path, payload):
    tmp = Path(path).with_name(Path(path).name + ".tmp")
    tmp.write_text(json.dumps(payload, indent=2, default=float))
    os.replace(tmp, path)


def _follower_path_rms(result, t_from=0.0):
    from platoon.metrics import rmse

    ds = result.dataset.sel(time=slice(t_from, None))
    e = ds.cross_track.values[:, :, 1:]
    return float(rmse(e.reshape(-1)))


# ---------------------------------------------------------------------------------------------
# Fig. 6
# ---------------------------------------------------------------------------------------------


def lateral_law_study(*, agents=9, duration_s=300.0, seed=1, path=None, scenario="figure8",
                      overrides=None):
    """Run a scenario with both lateral laws (Eq. 10 and Eq. 8).

    Parameters
    ----------
    agents : int or None
        Platoon size (None keeps the scenario's).
    duration_s : float or None
        Simulated time (s); None keeps the scenario's.
    seed : int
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
    from platoon.config import load_scenario
    from platoon.simulate import simulate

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


def convergence_metrics(result, *, tol_m=1.0, transient_s=30.0, steady_from_s=60.0):
    """Path convergence of the followers of platoon 0 (Fig. 6).

    Parameters
    ----------
    result : SimulationResult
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


def _claim_fig6(out_dir, quick):
    from platoon.reproduce import Claim
    from platoon.plotting import plot_trajectories

    runs = lateral_law_study(agents=5 if quick else 9, duration_s=90.0 if quick else 300.0)
    rms = {k: _follower_path_rms(r) for k, r in runs.items()}
    settle = 30.0
    rms_late = {k: _follower_path_rms(r, settle) for k, r in runs.items()}
    tight = lateral_law_study(agents=None, duration_s=None, scenario="lateral-laws")
    tight_est = lateral_law_study(agents=None, duration_s=None, scenario="lateral-laws",
                                  overrides={"estimator.feedback": "estimate"})
    m_t = {k: convergence_metrics(r) for k, r in tight.items()}
    m_e = {k: convergence_metrics(r) for k, r in tight_est.items()}
    R = tight["sine"].config.platoons[0].path.radius_m
    fig, axes = _figure(2, 2, figsize=(13, 9))
    for c, (law, eq) in enumerate((("small_angle", "Eq. 8"), ("sine", "Eq. 10"))):
        plot_trajectories(runs[law], ax=axes[0, c])
        axes[0, c].set_title(f"figure-8, {law.replace('_', '-')} law ({eq}): path RMS {rms[law]:.2f} m")
        ds = tight[law].dataset
        axes[1, c].plot(ds.time.values, np.abs(ds.cross_track.values[:, 0, 1:]))
        axes[1, c].axhline(1.0, color="k", lw=0.8, ls="--")
        axes[1, c].set_yscale("symlog", linthresh=1.0)
        axes[1, c].set_xlabel("time (s)")
        axes[1, c].set_ylabel("|cross-track distance| of each follower (m)")
        axes[1, c].set_title(f"{R:g} m circle, {law.replace('_', '-')} ({eq}): steady RMS "
                             f"{m_t[law]['rms_steady_m']:.2f} m")
    _save(fig, out_dir / "fig6_lateral_laws.png")

    def txt(m):
        st = lambda v: "never" if not np.isfinite(v) else f"{v:.1f} s"
        return (f"within 1 m after sine {st(m['sine']['settle_s'])} vs small-angle "
                f"{st(m['small_angle']['settle_s'])}; steady RMS (t >= 60 s) "
                f"{m['sine']['rms_steady_m']:.2f} vs {m['small_angle']['rms_steady_m']:.2f} m; last "
                f"agent {m['sine']['tail_steady_m']:.2f} vs {m['small_angle']['tail_steady_m']:.2f} m; "
                f"transient RMS (t <= 30 s) {m['sine']['rms_transient_m']:.2f} vs "
                f"{m['small_angle']['rms_transient_m']:.2f} m; overshoot {m['sine']['overshoot_m']:.1f} "
                f"vs {m['small_angle']['overshoot_m']:.1f} m")

    better = lambda m: m["sine"]["rms_steady_m"] < 0.8 * m["small_angle"]["rms_steady_m"]
    law_better, est_better = better(m_t), better(m_e)
    verdict = ("reproduced" if law_better and est_better else
               "partly reproduced" if law_better else "not reproduced")
    return Claim(
        where="Fig. 6",
        claim="the sine lateral law (Eq. 10) converges to the path better than the small-angle "
              "law (Eq. 8)",
        paper="sine law converges better (qualitative); Eq. 10 was made for curves of small radius",
        toolkit=f"{R:g} m circle, 5 agents, guidance on the true states: {txt(m_t)}. Same on the "
                f"EKF estimates: {txt(m_e)}. Paper's figure-8 (smallest radius 267 m, "
                f"lambda <= 5.4 deg, sin(lambda) = lambda within 0.15 %): path RMS sine "
                f"{rms['sine']:.2f} m vs small-angle {rms['small_angle']:.2f} m (after {settle:g} s: "
                f"{rms_late['sine']:.2f} vs {rms_late['small_angle']:.2f} m), no difference",
        verdict=verdict,
        quantity="true cross-track distance of the followers to the path (m): time after which "
                 "all stay within 1 m, RMS over t <= 30 s and t >= 60 s, last agent's mean "
                 "distance for t >= 60 s; followers start 20 m and 20 deg off the path (scenario "
                 "'lateral-laws', and 'figure8'). Reproduced if the sine law's steady RMS is "
                 "below 0.8 x the small-angle law's with the guidance on the truth and on the "
                 "estimates; partly if on the truth only",
        figure="fig6_lateral_laws.png",
        values={"path_rms_m": rms, "path_rms_after_settle_m": rms_late, "settle_s": settle,
                "circle_radius_m": R, "circle_truth_feedback": m_t,
                "circle_estimate_feedback": m_e},
    )


# ---------------------------------------------------------------------------------------------
# Fig. 7
# ---------------------------------------------------------------------------------------------


def gps_gap_study(agents=(1, 3, 5, 7, 9), intervals=(1.0, 10.0, 30.0, 60.0, 120.0), *,
                  duration_s=None, seed=7, out_dir=None, progress=False):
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
    out_dir : pathlib.Path, optional
    progress : bool

    Returns
    -------
    dict
        ``agents`` (k,), ``interval_s`` (m,), ``p_max_m2`` (k, m): the largest px or py
        variance over the run (P of Eq. 12), ``sigma_cross_max_m`` and ``sigma_along_max_m``
        (k, m): largest standard deviation across and along the track, ``nees_xy_mean``
        (k, m): mean x-y NEES of the platoon.
    """
    import dataclasses

    from platoon.config import load_scenario, with_overrides
    from platoon.simulate import simulate

    agents = [int(a) for a in agents]
    if not agents or min(agents) < 1:
        raise ValueError(f"agents must be platoon sizes >= 1, got {agents}")
    intervals = [float(t) for t in intervals]
    if not intervals or min(intervals) <= 0:
        raise ValueError(f"intervals must be GPS intervals > 0 (s), got {intervals}")
    base = load_scenario("gps-gap")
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
            _write_json(out_dir / "gps_gap.json",
                        {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in table.items()}
                        | {"finished_intervals_s": intervals[:m + 1]})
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


def gps_gap_candidates(path, agents=(1, 9), interval_s=120.0, duration_s=130.0, seed=7):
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

    Returns
    -------
    dict
        ``{quantity: {str(agents): value}}`` with quantities ``sigma_px_m``, ``sigma_py_m``,
        ``sigma_cross_m``, ``sigma_along_m`` (m) and ``variance_px_m2``, ``variance_py_m2``
        (m^2).
    """
    import dataclasses

    from platoon.config import PathSpec, load_scenario, with_overrides
    from platoon.simulate import simulate

    agents = [int(a) for a in agents]
    if not agents or min(agents) < 1:
        raise ValueError(f"agents must be platoon sizes >= 1, got {agents}")
    if not isinstance(path, dict):
        raise TypeError(f"path must be a dict of PathSpec fields, got {type(path).__name__}")
    base = load_scenario("gps-gap")
    spec = dataclasses.replace(base.platoons[0], path=PathSpec(**path))
    platoons = tuple(dataclasses.replace(spec, agents=a, name=f"{a} agents") for a in agents)
    cfg = with_overrides(dataclasses.replace(base, platoons=platoons),
                         {"sensors.gps_interval_s": float(interval_s), "duration_s": float(duration_s)})
    return _candidates(simulate(cfg, seed=seed).dataset, agents)


def _claim_fig7(out_dir, quick):
    from platoon.plotting import plot_gps_gap
    from platoon.reproduce import Claim

    agents = (1, 3, 9) if quick else (1, 2, 3, 4, 5, 6, 7, 8, 9)
    intervals = (1.0, 30.0, 120.0) if quick else (1.0, 5.0, 10.0, 20.0, 30.0, 60.0, 90.0, 120.0)
    table = gps_gap_study(agents, intervals, out_dir=out_dir / "gps-gap")
    fig, axes = _figure(1, 2, figsize=(12, 4.5))
    plot_gps_gap(table, ax=axes[0, 0], quantity="sigma")
    axes[0, 0].set_title("largest sqrt(P), P = max(var px, var py)")
    for k, n in enumerate(table["agents"]):
        axes[0, 1].plot(table["interval_s"], table["sigma_cross_max_m"][k], "o-", label=f"{n} agents")
    axes[0, 1].set_yscale("log")
    axes[0, 1].set_xlabel("time without GPS (GPS interval, s)")
    axes[0, 1].set_ylabel("largest standard deviation across the track (m)")
    axes[0, 1].legend(fontsize="x-small")
    _save(fig, out_dir / "fig7_gps_gap.png")
    a = list(table["agents"])
    iv = list(table["interval_s"])
    P = table["p_max_m2"]
    sc = table["sigma_cross_max_m"]
    long_gaps = [m for m, T in enumerate(iv) if T >= 30]
    falls = all(np.all(np.diff(P[:, m]) < 0) for m in long_gaps)
    falls_end = all(P[0, m] > P[-1, m] for m in long_gaps)
    claims = [Claim(
        where="Fig. 7",
        claim="P_max falls as agents are added (intermittent GPS)",
        paper="falls with the number of agents, exponentially for intermittent GPS",
        toolkit="sqrt(P_max) (m) by agents " + ", ".join(
            f"GPS {iv[m]:g} s: " + "/".join(f"{np.sqrt(P[k, m]):.1f}" for k in range(len(a)))
            for m in range(len(iv))) + f" for agents {a}. On the closed figure-8 the largest P "
            f"of a {iv[-1]:g} s gap is reached {table['t_since_fix_at_max_s'][0][-1]:.0f} s (1 agent) "
            f"after the last fix, then falls as the loop closes: every gap longer than that has "
            "the same P_max (the runs are identical until the first fix)",
        verdict="reproduced" if falls else ("partly reproduced" if falls_end else "not reproduced"),
        quantity="P_max = largest px or py variance of the platoon over the run (m^2), shown as "
                 "its square root (standard deviation, m)",
        figure="fig7_gps_gap.png",
        values={k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in table.items()},
    )]
    m120 = iv.index(120.0) if 120.0 in iv else len(iv) - 1
    T120 = iv[m120]
    got = {n: float(np.sqrt(P[a.index(n), m120])) for n in (1, 9) if n in a}
    within = {n: 2 / 3 <= got[n] / PAPER_FIG7_M[n] <= 1.5 for n in got}
    verdict = "reproduced" if all(within.values()) else (
        "partly reproduced" if any(within.values()) else "not reproduced")
    cand = table["candidates"]
    straight = gps_gap_candidates(path={"type": "straight", "heading_deg": 0.0, "length_m": 8000.0},
                                  agents=(1, 9), interval_s=T120, duration_s=table["duration_s"])

    def fmt(c, q, unit):
        return "/".join(f"{c[q][str(n)]:.1f}" for n in (1, 9) if str(n) in c[q]) + f" {unit}"

    cand_txt = "; ".join(
        f"{label}: sigma_x {fmt(c, 'sigma_px_m', 'm')}, sigma_y {fmt(c, 'sigma_py_m', 'm')}, "
        f"sigma_cross {fmt(c, 'sigma_cross_m', 'm')}, sigma_along {fmt(c, 'sigma_along_m', 'm')}, "
        f"var x {fmt(c, 'variance_px_m2', 'm^2')}, var y {fmt(c, 'variance_py_m2', 'm^2')}"
        for label, c in (("figure-8", cand[m120]), ("straight line along x", straight)))
    t_at = table["t_since_fix_at_max_s"]
    claims.append(Claim(
        where="Sec. 3, Fig. 7",
        claim="one agent without GPS for 2 min reaches 150 m in x; nine agents 20 m",
        paper="1 agent: 150 m; 9 agents: 20 m (\"covariance in the x-direction\")",
        toolkit=f"figure-8, sqrt(P_max): 1 agent {got.get(1, float('nan')):.1f} m, 9 agents "
                f"{got.get(9, float('nan')):.1f} m (reached {t_at[0][m120]:.0f} s and "
                f"{t_at[-1][m120]:.0f} s after the last fix). Candidates, 1/9 agents, largest over "
                f"the run: {cand_txt}. On the closed figure-8 (3.1 km, 103 s a lap) the position "
                "error a heading error makes is bounded by the distance flown from the last fix "
                "and shrinks as the loop closes; only an open path (straight line) lets it grow "
                "to about 150 m for one agent",
        verdict=verdict,
        quantity=f"sqrt(P_max) (m), P = max(var px, var py) of the platoon (Eq. 12's P, which the "
                 f"paper says Fig. 7 predicts), largest over a {table['duration_s']:g} s run with a "
                 f"GPS fix every {T120:g} s on the paper's figure-8; the paper gives metres, so a "
                 "standard deviation; within a factor 1.5 counts as reproduced. The SPEC 6 reading "
                 "(x = cross-track standard deviation) and the variances are given as candidates",
        figure="fig7_gps_gap.png",
        values={"sqrt_p_max_m": got, "paper_m": PAPER_FIG7_M,
                "figure8_candidates": cand[m120], "straight_candidates": straight,
                "t_since_fix_at_max_s": {n: float(t_at[a.index(n)][m120]) for n in got}},
    ))
    return claims


# ---------------------------------------------------------------------------------------------
# Fig. 9
# ---------------------------------------------------------------------------------------------


def separation_curve(config, P=None):
    """Eq. 12 over a grid of variances for a scenario's guidance settings.

    Parameters
    ----------
    config : ScenarioConfig
    P : array_like, optional
        Variances (m^2); default 0 to 1.5 P_max.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        P (m^2) and r_d (m).
    """
    from platoon.guidance import dynamic_separation

    g = config.guidance
    if P is None:
        P = np.linspace(0.0, 1.5 * g.p_max_m2, 301)
    P = np.asarray(P, float)
    return P, dynamic_separation(P, g.r_d_min_m, g.r_d_max_m, g.p_min_m2, g.p_max_m2)


def _claim_fig9(out_dir, quick):
    from platoon.config import load_scenario
    from platoon.guidance import dynamic_separation
    from platoon.plotting import plot_rd_curve
    from platoon.reproduce import Claim
    from platoon.simulate import simulate

    cfg = load_scenario("separation", {"duration_s": 80.0} if quick else None)
    res = simulate(cfg)
    ds = res.dataset
    g = cfg.guidance
    P, rd = separation_curve(cfg)
    Ps = ds.p_max.values[:-1, 0]
    rds = ds.r_d.values[:-1, 0]
    expect = dynamic_separation(Ps, g.r_d_min_m, g.r_d_max_m, g.p_min_m2, g.p_max_m2)
    consistent = bool(np.allclose(rds, expect, rtol=1e-9, atol=1e-9))
    fig, axes = _figure()
    plot_rd_curve(P, rd, ax=axes[0, 0], samples=(Ps, rds))
    axes[0, 0].set_title("Eq. 12, and r_d(P) flown in the 'separation' scenario")
    _save(fig, out_dir / "fig9_separation_curve.png")
    mid = 0.5 * (g.p_min_m2 + g.p_max_m2)
    return Claim(
        where="Fig. 9, Eq. 12",
        claim="r_d as a function of the covariance: linear from (P_min, r_d,min) to "
              "(P_max, r_d,max), bounded",
        paper=f"curve (no numbers given); here r_d,min = {g.r_d_min_m:g} m, r_d,max = "
              f"{g.r_d_max_m:g} m < sensing range {cfg.sensors.sensing_range_m:g} m",
        toolkit=f"r_d(P_min) = {float(dynamic_separation(g.p_min_m2, g.r_d_min_m, g.r_d_max_m, g.p_min_m2, g.p_max_m2)):.1f} m, "
                f"r_d({mid:g} m^2) = {float(dynamic_separation(mid, g.r_d_min_m, g.r_d_max_m, g.p_min_m2, g.p_max_m2)):.1f} m, "
                f"r_d(P_max) = {float(dynamic_separation(g.p_max_m2, g.r_d_min_m, g.r_d_max_m, g.p_min_m2, g.p_max_m2)):.1f} m; "
                f"simulated r_d follows the curve: {consistent}; P reached {np.nanmax(Ps):.1f} m^2",
        verdict="reproduced" if consistent else "not reproduced",
        quantity="P = largest px or py variance of the platoon (m^2); r_d in m",
        figure="fig9_separation_curve.png",
        values={"P_reached_m2": float(np.nanmax(Ps)), "r_d_reached_m": float(np.nanmax(rds)),
                "simulation_follows_eq12": consistent},
    )


# ---------------------------------------------------------------------------------------------
# Fig. 12
# ---------------------------------------------------------------------------------------------


def leader_stop_study(*, accel_limits=(None, 3.0), duration_s=40.0, seed=12):
    """The ``leader-stop`` scenario under both velocity laws, with and without acceleration limit.

    Parameters
    ----------
    accel_limits : sequence of float or None
        Acceleration limits (m/s^2); None is the paper's kinematics.
    duration_s : float
    seed : int

    Returns
    -------
    dict
        ``(velocity law, accel limit) -> SimulationResult``.
    """
    from platoon.config import load_scenario
    from platoon.simulate import simulate

    out = {}
    for law in ("upstream", "downstream"):
        for a in accel_limits:
            cfg = load_scenario("leader-stop", {"guidance.velocity": law, "duration_s": duration_s,
                                                "limits.accel_mps2": "off" if a is None else a})
            out[(law, a)] = simulate(cfg, seed=seed)
    return out


def _claim_fig12(out_dir, quick):
    from platoon.plotting import plot_separation
    from platoon.reproduce import Claim

    limits = (None, 3.0)
    runs = leader_stop_study(accel_limits=limits, duration_s=35.0 if quick else 60.0)
    fig, axes = _figure(2, 2, figsize=(12, 7))
    values = {}
    for r, law in enumerate(("upstream", "downstream")):
        for c, a in enumerate(limits):
            res = runs[(law, a)]
            s = res.summary()
            key = f"{law}, {'no limit' if a is None else f'{a:g} m/s^2'}"
            values[key] = {"collisions": s["collisions"], "min_separation_m": s["min_separation_m"]}
            ax = plot_separation(res, ax=axes[r, c])
            ax.set_title(f"{law} (Eq. {'9' if law == 'upstream' else '11'}), accel limit "
                         f"{'off' if a is None else f'{a:g} m/s$^2$'}: {s['collisions']} collision(s)")
    _save(fig, out_dir / "fig12_leader_stop.png")
    up = all(values[k]["collisions"] > 0 for k in values if k.startswith("upstream"))
    down = all(values[k]["collisions"] == 0 for k in values if k.startswith("downstream"))
    cd = runs[("upstream", None)].config.collision_distance_m
    return Claim(
        where="Fig. 12",
        claim="when a leading agent stops, the upstream law (Eq. 9) ends in a collision and the "
              "downstream law (Eq. 11) does not",
        paper="upstream: collision; downstream: no collision",
        toolkit="; ".join(f"{k}: {v['collisions']} colliding pair(s), min separation "
                          f"{v['min_separation_m']:.1f} m" for k, v in values.items()),
        verdict="reproduced" if (up and down) else ("partly reproduced" if (up or down) else "not reproduced"),
        quantity=f"agent pairs of the platoon closer than {cd:g} m (true positions); the leader "
                 "is commanded to stop at t = 20 s; with the paper's kinematics (no limit) and "
                 "with a 3 m/s^2 acceleration limit",
        figure="fig12_leader_stop.png",
        values=values,
    )


# ---------------------------------------------------------------------------------------------
# Fig. 13
# ---------------------------------------------------------------------------------------------


def dynamic_separation_study(*, agents=9, duration_s=240.0, seed=13):
    """The ``dynamic-separation`` scenario with the dynamic r_d and with the fixed r_d,min.

    Parameters
    ----------
    agents : int
        Platoon size.
    duration_s : float
        Simulated time (s).
    seed : int

    Returns
    -------
    dict
        ``{"fixed": SimulationResult, "dynamic": SimulationResult}``.
    """
    from platoon.config import load_scenario
    from platoon.simulate import simulate

    out = {}
    for mode in ("fixed", "dynamic"):
        cfg = load_scenario("dynamic-separation", {"guidance.separation": mode,
                                                   "platoons.agents": agents,
                                                   "duration_s": duration_s})
        out[mode] = simulate(cfg, seed=seed)
    return out


def _claim_fig13(out_dir, quick):
    from platoon.plotting import plot_separation
    from platoon.reproduce import Claim

    runs = dynamic_separation_study(agents=5 if quick else 9, duration_s=125.0 if quick else 240.0)
    cfg = runs["dynamic"].config
    g = cfg.guidance
    P = runs["dynamic"].dataset.p_max.values[:, 0]
    large = P >= 0.5 * (g.p_min_m2 + g.p_max_m2)
    mean_sep = {}
    for mode, res in runs.items():
        sep = res.dataset.separation.values[:, 0, 1:]
        mean_sep[mode] = float(np.nanmean(sep[large])) if large.any() else float("nan")
    fig, axes = _figure(1, 2, figsize=(12, 4.5))
    for ax, mode in zip(axes[0], ("fixed", "dynamic")):
        plot_separation(runs[mode], ax=ax)
        ax.set_title(f"{mode} r_d: mean separation while P is large {mean_sep[mode]:.1f} m")
    _save(fig, out_dir / "fig13_dynamic_separation.png")
    more = bool(large.any() and mean_sep["dynamic"] > mean_sep["fixed"] + 1.0)
    return Claim(
        where="Fig. 13",
        claim="with a larger covariance the dynamic r_d keeps more separation than the fixed one",
        paper="dynamic: more separation (qualitative)",
        toolkit=f"mean follower separation while P >= {0.5 * (g.p_min_m2 + g.p_max_m2):g} m^2 "
                f"({100 * large.mean():.0f} % of the run): dynamic {mean_sep['dynamic']:.1f} m vs "
                f"fixed {mean_sep['fixed']:.1f} m",
        verdict="reproduced" if more else "not reproduced",
        quantity="time mean of the true distance of each follower to its predecessor (m), over "
                 "the steps where the dynamic run's P (largest px or py variance) is above the "
                 "middle of [P_min, P_max]",
        figure="fig13_dynamic_separation.png",
        values={"mean_separation_m": mean_sep, "fraction_large": float(large.mean())},
    )


def section(out_dir, *, quick: bool) -> list:
    """Single-platoon claims: Fig. 6, 7, 9, 12 and 13.

    Parameters
    ----------
    out_dir : pathlib.Path
        Folder for the PNGs (and the Fig. 7 cases under ``gps-gap/``).
    quick : bool
        Smaller platoons, fewer cases, shorter runs (< ~60 s in all).

    Returns
    -------
    list of Claim
    """
    import traceback

    from platoon.reproduce import Claim

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    claims = []
    for where, fn in (("Fig. 6", _claim_fig6), ("Fig. 7", _claim_fig7), ("Fig. 9", _claim_fig9),
                      ("Fig. 12", _claim_fig12), ("Fig. 13", _claim_fig13)):
        try:
            got = fn(out_dir, quick)
        except Exception as exc:  # one failing figure does not lose the others
            got = Claim(where=where, claim="claim failed", paper="", toolkit=repr(exc),
                        verdict="error", values={"traceback": traceback.format_exc()})
        claims.extend(got if isinstance(got, list) else [got])
    return claims
