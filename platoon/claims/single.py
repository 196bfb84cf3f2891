"""Report section: single-platoon simulations (SPEC section 6: Fig. 6, 7, 9, 12, 13).

Each claim runs a study of :mod:`platoon.studies` on shipped scenarios (``figure8``,
``gps-gap``, ``separation``, ``leader-stop``, ``dynamic-separation``), draws it with
:mod:`platoon.plotting` on ``matplotlib.figure.Figure`` objects (no pyplot state), writes a PNG
and returns a :class:`platoon.reproduce.Claim` saying exactly which quantity it measured.
``quick=True`` shrinks platoons, case lists and durations (same verdict logic) to run in well
under a minute. The quantities are defined in :mod:`platoon.studies`; the separation of Fig. 12
and 13 is the distance of each follower to its predecessor (3-D, true positions), m.
"""
from __future__ import annotations

import traceback
from os import PathLike
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from analysis.files import save_figure_atomic
from platoon.config import load_scenario
from platoon.guidance import dynamic_separation
from platoon.plotting import (
    plot_cross_track,
    plot_gps_gap,
    plot_rd_curve,
    plot_separation,
    plot_trajectories,
)
from platoon.reproduce import Claim
from platoon.simulate import simulate
from platoon.studies import (
    PAPER_FILTER,
    convergence_metrics,
    dynamic_separation_study,
    estimator_label,
    follower_path_rms,
    gps_gap_candidates,
    gps_gap_study,
    lateral_law_study,
    leader_stop_study,
    separation_curve,
)

__all__ = ["section"]

#: Paper values of Fig. 7 (Sec. 3): one agent, nine agents, 2 min without GPS (m, "in x").
PAPER_FIG7_M = {1: 150.0, 9: 20.0}


def _figure(nrows=1, ncols=1, **kw):
    fig = Figure(figsize=kw.pop("figsize", (6.4 * ncols, 4.0 * nrows)))
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def _save(fig, path):
    fig.tight_layout()
    save_figure_atomic(fig, path, dpi=100)


# ---------------------------------------------------------------------------------------------
# Fig. 6
# ---------------------------------------------------------------------------------------------


def _claim_fig6(out_dir, quick):
    runs = lateral_law_study(agents=5 if quick else 9, duration_s=90.0 if quick else 300.0)
    rms = {k: follower_path_rms(r) for k, r in runs.items()}
    settle = 30.0
    rms_late = {k: follower_path_rms(r, settle) for k, r in runs.items()}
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
        plot_cross_track(tight[law], ax=axes[1, c], band_m=1.0)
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


def _fig7_falls(table):
    """Whether P_max falls with the platoon size for every gap >= 30 s (strictly, and end to end)."""
    P = table["p_max_m2"]
    long_gaps = [m for m, T in enumerate(table["interval_s"]) if T >= 30]
    falls = all(np.all(np.diff(P[:, m]) < 0) for m in long_gaps)
    falls_end = all(P[0, m] > P[-1, m] for m in long_gaps)
    return "reproduced" if falls else ("partly reproduced" if falls_end else "not reproduced")


def _fig7_trend_text(table):
    a, iv, P = list(table["agents"]), list(table["interval_s"]), table["p_max_m2"]
    return "sqrt(P_max) (m) by agents " + ", ".join(
        f"GPS {iv[m]:g} s: " + "/".join(f"{np.sqrt(P[k, m]):.1f}" for k in range(len(a)))
        for m in range(len(iv))) + f" for agents {a}"


def _fig7_at_120(table):
    a, iv, P = list(table["agents"]), list(table["interval_s"]), table["p_max_m2"]
    m120 = iv.index(120.0) if 120.0 in iv else len(iv) - 1
    got = {n: float(np.sqrt(P[a.index(n), m120])) for n in (1, 9) if n in a}
    within = {n: 2 / 3 <= got[n] / PAPER_FIG7_M[n] <= 1.5 for n in got}
    verdict = "reproduced" if all(within.values()) else (
        "partly reproduced" if any(within.values()) else "not reproduced")
    return m120, got, verdict


def _claim_fig7(out_dir, quick):
    agents = (1, 3, 9) if quick else (1, 2, 3, 4, 5, 6, 7, 8, 9)
    intervals = (1.0, 30.0, 120.0) if quick else (1.0, 5.0, 10.0, 20.0, 30.0, 60.0, 90.0, 120.0)
    table = gps_gap_study(agents, intervals, out_dir=out_dir / "gps-gap", overrides=PAPER_FILTER)
    table_c = gps_gap_study(agents, intervals, out_dir=out_dir / "gps-gap-default")
    label_c = estimator_label(load_scenario("gps-gap"))
    fig, axes = _figure(2, 2, figsize=(12, 8.5))
    for r, (t, lab) in enumerate(((table, "paper's filter (ekf, euler)"), (table_c, label_c))):
        plot_gps_gap(t, ax=axes[r, 0], quantity="sigma")
        axes[r, 0].set_title(f"{lab}: largest sqrt(P), P = max(var px, var py)", fontsize=9)
        plot_gps_gap(t, ax=axes[r, 1], quantity="sigma_cross")
        axes[r, 1].set_title(f"{lab}: largest sigma across the track", fontsize=9)
    _save(fig, out_dir / "fig7_gps_gap.png")
    a = list(table["agents"])
    iv = list(table["interval_s"])
    claims = [Claim(
        where="Fig. 7",
        claim="P_max falls as agents are added (intermittent GPS)",
        paper="falls with the number of agents, exponentially for intermittent GPS",
        toolkit=_fig7_trend_text(table) + f". On the closed figure-8 the largest P "
            f"of a {iv[-1]:g} s gap is reached {table['t_since_fix_at_max_s'][0][-1]:.0f} s (1 agent) "
            f"after the last fix, then falls as the loop closes: every gap longer than that has "
            "the same P_max (the runs are identical until the first fix)",
        verdict=_fig7_falls(table),
        consistent=f"{label_c}: " + _fig7_trend_text(table_c),
        verdict_consistent=_fig7_falls(table_c),
        quantity="P_max = largest px or py variance of the platoon over the run (m^2), shown as "
                 "its square root (standard deviation, m)",
        figure="fig7_gps_gap.png",
        values={k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in table.items()}
        | {"consistent": {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                          for k, v in table_c.items() if k != "candidates"}},
    )]
    m120, got, verdict = _fig7_at_120(table)
    _, got_c, verdict_c = _fig7_at_120(table_c)
    T120 = iv[m120]
    cand = table["candidates"]
    straight = gps_gap_candidates(path={"type": "straight", "heading_deg": 0.0, "length_m": 8000.0},
                                  agents=(1, 9), interval_s=T120, duration_s=table["duration_s"],
                                  overrides=PAPER_FILTER)

    def fmt(c, q, unit):
        return "/".join(f"{c[q][str(n)]:.1f}" for n in (1, 9) if str(n) in c[q]) + f" {unit}"

    cand_txt = "; ".join(
        f"{label}: sigma_x {fmt(c, 'sigma_px_m', 'm')}, sigma_y {fmt(c, 'sigma_py_m', 'm')}, "
        f"sigma_cross {fmt(c, 'sigma_cross_m', 'm')}, sigma_along {fmt(c, 'sigma_along_m', 'm')}, "
        f"var x {fmt(c, 'variance_px_m2', 'm^2')}, var y {fmt(c, 'variance_py_m2', 'm^2')}"
        for label, c in (("figure-8", cand[m120]), ("straight line along x", straight)))
    t_at = table["t_since_fix_at_max_s"]
    c_c = table_c["candidates"][m120]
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
        consistent=f"{label_c}: figure-8, sqrt(P_max): 1 agent {got_c.get(1, float('nan')):.1f} m, "
                   f"9 agents {got_c.get(9, float('nan')):.1f} m; sigma_cross "
                   f"{fmt(c_c, 'sigma_cross_m', 'm')} (1/9 agents)",
        verdict_consistent=verdict_c,
        quantity=f"sqrt(P_max) (m), P = max(var px, var py) of the platoon (Eq. 12's P, which the "
                 f"paper says Fig. 7 predicts), largest over a {table['duration_s']:g} s run with a "
                 f"GPS fix every {T120:g} s on the paper's figure-8; the paper gives metres, so a "
                 "standard deviation; within a factor 1.5 counts as reproduced. The SPEC 6 reading "
                 "(x = cross-track standard deviation) and the variances are given as candidates",
        figure="fig7_gps_gap.png",
        values={"sqrt_p_max_m": got, "paper_m": PAPER_FIG7_M,
                "figure8_candidates": cand[m120], "straight_candidates": straight,
                "t_since_fix_at_max_s": {n: float(t_at[a.index(n)][m120]) for n in got},
                "consistent": {"sqrt_p_max_m": got_c, "figure8_candidates": c_c,
                               "estimator": label_c}},
    ))
    return claims


# ---------------------------------------------------------------------------------------------
# Fig. 9
# ---------------------------------------------------------------------------------------------


def _fig9_run(overrides, quick):
    cfg = load_scenario("separation", {**overrides, **({"duration_s": 80.0} if quick else {})})
    ds = simulate(cfg).dataset
    g = cfg.guidance
    Ps = ds.p_max.values[:-1, 0]
    rds = ds.r_d.values[:-1, 0]
    expect = dynamic_separation(Ps, g.r_d_min_m, g.r_d_max_m, g.p_min_m2, g.p_max_m2)
    return cfg, Ps, rds, bool(np.allclose(rds, expect, rtol=1e-9, atol=1e-9))


def _claim_fig9(out_dir, quick):
    cfg, Ps, rds, consistent = _fig9_run(PAPER_FILTER, quick)
    cfg_c, Ps_c, rds_c, consistent_c = _fig9_run({}, quick)
    g = cfg.guidance
    P, rd = separation_curve(cfg)
    fig, axes = _figure()
    plot_rd_curve(P, rd, ax=axes[0, 0], samples=(Ps, rds))
    axes[0, 0].plot(Ps_c, rds_c, ".", ms=2, color="tab:green", label=estimator_label(cfg_c))
    axes[0, 0].legend(fontsize=8)
    axes[0, 0].set_title("Eq. 12, and r_d(P) flown in the 'separation' scenario")
    _save(fig, out_dir / "fig9_separation_curve.png")
    mid = 0.5 * (g.p_min_m2 + g.p_max_m2)

    def rd_at(p):
        return float(dynamic_separation(p, g.r_d_min_m, g.r_d_max_m, g.p_min_m2, g.p_max_m2))

    return Claim(
        where="Fig. 9, Eq. 12",
        claim="r_d as a function of the covariance: linear from (P_min, r_d,min) to "
              "(P_max, r_d,max), bounded",
        paper=f"curve (no numbers given); here r_d,min = {g.r_d_min_m:g} m, r_d,max = "
              f"{g.r_d_max_m:g} m < sensing range {cfg.sensors.sensing_range_m:g} m",
        toolkit=f"r_d(P_min) = {rd_at(g.p_min_m2):.1f} m, r_d({mid:g} m^2) = {rd_at(mid):.1f} m, "
                f"r_d(P_max) = {rd_at(g.p_max_m2):.1f} m; simulated r_d follows the curve: "
                f"{consistent}; P reached {np.nanmax(Ps):.1f} m^2, r_d up to {np.nanmax(rds):.1f} m",
        verdict="reproduced" if consistent else "not reproduced",
        consistent=f"{estimator_label(cfg_c)}: simulated r_d follows the curve: {consistent_c}; "
                   f"P reached {np.nanmax(Ps_c):.1f} m^2, r_d up to {np.nanmax(rds_c):.1f} m",
        verdict_consistent="reproduced" if consistent_c else "not reproduced",
        quantity="P = largest px or py variance of the platoon (m^2); r_d in m",
        figure="fig9_separation_curve.png",
        values={"P_reached_m2": float(np.nanmax(Ps)), "r_d_reached_m": float(np.nanmax(rds)),
                "simulation_follows_eq12": consistent,
                "consistent": {"P_reached_m2": float(np.nanmax(Ps_c)),
                               "r_d_reached_m": float(np.nanmax(rds_c)),
                               "simulation_follows_eq12": consistent_c}},
    )


# ---------------------------------------------------------------------------------------------
# Fig. 12
# ---------------------------------------------------------------------------------------------


def _claim_fig12(out_dir, quick):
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


def _fig13_separation(runs):
    g = runs["dynamic"].config.guidance
    P = runs["dynamic"].dataset.p_max.values[:, 0]
    large = P >= 0.5 * (g.p_min_m2 + g.p_max_m2)
    mean_sep = {}
    for mode, res in runs.items():
        sep = res.dataset.separation.values[:, 0, 1:]
        mean_sep[mode] = float(np.nanmean(sep[large])) if large.any() else float("nan")
    more = bool(large.any() and mean_sep["dynamic"] > mean_sep["fixed"] + 1.0)
    return large, mean_sep, "reproduced" if more else "not reproduced"


def _claim_fig13(out_dir, quick):
    kw = {"agents": 5 if quick else 9, "duration_s": 125.0 if quick else 240.0}
    runs = dynamic_separation_study(**kw, overrides=PAPER_FILTER)
    runs_c = dynamic_separation_study(**kw)
    g = runs["dynamic"].config.guidance
    large, mean_sep, verdict = _fig13_separation(runs)
    large_c, mean_sep_c, verdict_c = _fig13_separation(runs_c)
    label_c = estimator_label(runs_c["dynamic"].config)
    fig, axes = _figure(2, 2, figsize=(12, 8.5))
    for r, (rs, ms, lab) in enumerate(((runs, mean_sep, "paper's filter"), (runs_c, mean_sep_c, label_c))):
        for ax, mode in zip(axes[r], ("fixed", "dynamic")):
            plot_separation(rs[mode], ax=ax)
            ax.set_title(f"{lab}, {mode} r_d: mean separation while P is large {ms[mode]:.1f} m",
                         fontsize=9)
    _save(fig, out_dir / "fig13_dynamic_separation.png")
    thr = 0.5 * (g.p_min_m2 + g.p_max_m2)
    return Claim(
        where="Fig. 13",
        claim="with a larger covariance the dynamic r_d keeps more separation than the fixed one",
        paper="dynamic: more separation (qualitative)",
        toolkit=f"mean follower separation while P >= {thr:g} m^2 "
                f"({100 * large.mean():.0f} % of the run): dynamic {mean_sep['dynamic']:.1f} m vs "
                f"fixed {mean_sep['fixed']:.1f} m",
        verdict=verdict,
        consistent=f"{label_c}: while P >= {thr:g} m^2 ({100 * large_c.mean():.0f} % of the run): "
                   f"dynamic {mean_sep_c['dynamic']:.1f} m vs fixed {mean_sep_c['fixed']:.1f} m",
        verdict_consistent=verdict_c,
        quantity="time mean of the true distance of each follower to its predecessor (m), over "
                 "the steps where the dynamic run's P (largest px or py variance) is above the "
                 "middle of [P_min, P_max]",
        figure="fig13_dynamic_separation.png",
        values={"mean_separation_m": mean_sep, "fraction_large": float(large.mean()),
                "consistent": {"mean_separation_m": mean_sep_c,
                               "fraction_large": float(large_c.mean()), "estimator": label_c}},
    )


def section(out_dir: str | PathLike, *, quick: bool) -> list[Claim]:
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
