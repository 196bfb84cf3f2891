"""Report section: fleets in the Layers and Zones airspaces (SPEC sections 6-7, Fig. 14-17).

Runs the ``layers`` and ``zones`` scenarios (12 platoons of 8, 9 and 10 agents, 105 m sensing
range, leader GPS every 30 s) with the separation and conformance monitors, and checks the
paper's claim "RMSE of every agent of the highlighted platoon below 2 m in x and y". Figures:
``fleet_layers.png`` / ``fleet_zones.png`` (top view and altitude of the fleet, Fig. 14 and
16) and ``fig15_layers_rmse.png`` / ``fig17_zones_rmse.png`` (RMSE and standard deviation of
the highlighted platoon's agents, Fig. 15 and 17).

The RMSE is the root mean square over the whole run of the estimation error of px (x) and of
py (y), in the inertial frame, per agent; the covariance panels show the standard deviations
sqrt(P_xx) and sqrt(P_yy) of the EKF.

The runs come from :func:`platoon.fleet.run_fleet`, the figures from
:func:`platoon.plotting.plot_fleet` and :func:`platoon.plotting.plot_agent_errors`; this module
only checks the claims.
"""
from __future__ import annotations

from os import PathLike
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from analysis.files import save_figure_atomic, write_json_atomic
from platoon.fleet import RMSE_BOUND_M, run_fleet
from platoon.plotting import plot_agent_errors, plot_fleet
from platoon.reproduce import Claim
from platoon.studies import PAPER_FILTER, estimator_label

__all__ = ["section"]

#: Simulated time of the quick mode (s).
QUICK_DURATION_S = 90.0


#: Seeds of the full mode's RMSE claim (the scenario's seed and the next ones).
SEEDS_FULL = 3


def _below(rx, ry, bound=RMSE_BOUND_M):
    return int(((np.asarray(rx) < bound) & (np.asarray(ry) < bound)).sum())


def _verdict_seeds(spread, n_agents):
    """Verdict over seeds: ``spread`` maps seed -> (max RMSE x, max RMSE y, agents below).

    Reproduced if every agent is below the bound for every seed; partly if at least half of
    the (agent, seed) cases are.
    """
    below = [v[2] for v in spread.values()]
    if all(b == n_agents for b in below):
        return "reproduced"
    if sum(below) >= 0.5 * n_agents * len(below):
        return "partly reproduced"
    return "not reproduced"


def _rmse_over_seeds(name, run, seeds, overrides):
    """Highlighted platoon's RMSE of ``run`` (its seed first) and of the further seeds.

    Returns ``({seed: (max RMSE x, max RMSE y, agents below)}, rmse of run)``.
    """
    r = run.platoon_rmse()
    spread = {seeds[0]: (max(r["x"]), max(r["y"]), _below(r["x"], r["y"]))}
    for sd in seeds[1:]:
        rs = run_fleet(name, seed=sd, overrides=overrides).platoon_rmse()
        spread[sd] = (max(rs["x"]), max(rs["y"]), _below(rs["x"], rs["y"]))
    return spread, r


def _spread_text(spread, n_agents):
    return "; ".join(f"seed {k}: x {v[0]:.2f}, y {v[1]:.2f} m, {v[2]}/{n_agents} below"
                     for k, v in spread.items())


def _spread_values(spread):
    return {str(k): {"max_rmse_x_m": v[0], "max_rmse_y_m": v[1], "agents_below": v[2]}
            for k, v in spread.items()}


def _verdict(rx, ry, bound):
    rx, ry = np.asarray(rx), np.asarray(ry)
    if (rx < bound).all() and (ry < bound).all():
        return "reproduced"
    if ((rx < bound) & (ry < bound)).mean() >= 0.5:
        return "partly reproduced"
    return "not reproduced"


def section(out_dir: str | PathLike, *, quick: bool) -> list[Claim]:
    """Fig. 14-17: fleets in Layers and Zones, and the RMSE claim.

    Parameters
    ----------
    out_dir : pathlib.Path
        Folder for the figures and the runs' ``fleet_<name>_summary.json``.
    quick : bool
        Simulate 90 s instead of the scenarios' 600 s.

    Returns
    -------
    list of platoon.reproduce.Claim
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    claims = []
    monitors = {}
    for name, where, fig_a, fig_b in (("layers", "Fig. 14-15", "fleet_layers.png", "fig15_layers_rmse.png"),
                                      ("zones", "Fig. 16-17", "fleet_zones.png", "fig17_zones_rmse.png")):
        duration = QUICK_DURATION_S if quick else None
        run = run_fleet(name, duration_s=duration, overrides=PAPER_FILTER)
        run_c = run_fleet(name, duration_s=duration)
        label_c = estimator_label(run_c.result.config)
        s = run.summary
        write_json_atomic(out_dir / f"fleet_{name}_summary.json",
                          {**s, "separation": run.separation, "conformance": run.conformance,
                           "consistent": run_c.summary}, indent=1, default=float)
        fig = Figure(figsize=(12, 5.2))
        plot_fleet(run.result, highlight=run.highlight,
                   axes=fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.3, 1]}))
        fig.tight_layout()
        save_figure_atomic(fig, out_dir / fig_a, dpi=110)
        fig = Figure(figsize=(14, 8))
        rows = fig.subplots(2, 3)
        plot_agent_errors(run.result, run.highlight, axes=rows[0])
        plot_agent_errors(run_c.result, run_c.highlight, axes=rows[1])
        rows[0, 0].set_title("paper's filter (ekf, euler): " + rows[0, 0].get_title(), fontsize=9)
        rows[1, 0].set_title(f"{label_c}: " + rows[1, 0].get_title(), fontsize=9)
        fig.tight_layout()
        save_figure_atomic(fig, out_dir / fig_b, dpi=110)
        seed0 = int(s["seed"])
        seeds = [seed0] if quick else [seed0 + k for k in range(SEEDS_FULL)]
        spread, r = _rmse_over_seeds(name, run, seeds, PAPER_FILTER)
        spread_c, r_c = _rmse_over_seeds(name, run_c, seeds, {})
        n_agents = len(r["x"])
        all_x = max(a["rmse_x_m"] for a in s["agents"])
        all_y = max(a["rmse_y_m"] for a in s["agents"])
        pname = str(run.result.dataset.platoon_name.values[run.highlight])
        claims.append(Claim(
            where=f"Sec. 4.3, {where} ({name.capitalize()})",
            claim="12 platoons of 8, 9 and 10 agents, 105 m sensing range, leader GPS every 30 s: "
                  "RMSE of every agent of the highlighted platoon below 2 m in x and y",
            paper="RMSE < 2 m in x and y for every agent",
            toolkit=f"{pname}, {n_agents} agents, {s['duration_s']:g} s: max RMSE x "
                    f"{max(r['x']):.2f} m, y {max(r['y']):.2f} m (agents below 2 m in both: "
                    f"{_below(r['x'], r['y'])}/{n_agents}); whole fleet max x {all_x:.2f} m, y "
                    f"{all_y:.2f} m; wall time {s['wall_time_s']:.1f} s "
                    f"({s['duration_s'] / s['wall_time_s']:.0f}x real time); radar topology "
                    f"{run.result.config.sensors.topology!r}; max RMSE over seeds: "
                    f"{_spread_text(spread, n_agents)}",
            verdict=_verdict_seeds(spread, n_agents),
            consistent=f"{label_c}: max RMSE x {max(r_c['x']):.2f} m, y {max(r_c['y']):.2f} m "
                       f"(below 2 m in both: {_below(r_c['x'], r_c['y'])}/{n_agents}); over seeds: "
                       f"{_spread_text(spread_c, n_agents)}",
            verdict_consistent=_verdict_seeds(spread_c, n_agents),
            quantity="root mean square over the whole run (from t = 0) of the estimation error of px "
                     "(x) and py (y), inertial frame, per agent of the highlighted platoon (m); "
                     "verdict over all seeds: reproduced if every agent is below 2 m in both for "
                     "every seed, partly if at least half of the (agent, seed) cases are",
            figure=fig_b,
            values={"rmse_x_m": r["x"], "rmse_y_m": r["y"], "fleet_max_rmse_x_m": all_x,
                    "fleet_max_rmse_y_m": all_y, "duration_s": s["duration_s"],
                    "wall_time_s": s["wall_time_s"], "highlight": run.highlight, "quick": quick,
                    "topology": run.result.config.sensors.topology,
                    "seeds": _spread_values(spread),
                    "consistent": {"estimator": label_c, "rmse_x_m": r_c["x"], "rmse_y_m": r_c["y"],
                                   "seeds": _spread_values(spread_c)}},
        ))
        monitors[name] = (run.separation, run.conformance)
    losses = {k: v[0]["losses"] for k, v in monitors.items()}
    violations = {k: (v[1] or {}).get("violations", 0) for k, v in monitors.items()}
    ok = all(v == 0 for v in losses.values()) and all(v == 0 for v in violations.values())
    claims.append(Claim(
        where="Sec. 4.3, Fig. 14 and 16 (structure)",
        claim="the platoons fly their airspace structure (Layers: heading range per layer; Zones: "
              "ring direction, inside the zone) keeping Lowry's separation between platoons "
              "(lateral 50 m, vertical 150 m)",
        paper="illustrated, no numbers",
        toolkit=f"losses of separation {losses}, conformance violations {violations} (after 30 s)",
        verdict="reproduced" if ok else "partly reproduced",
        quantity="intervals of loss of separation between agents of different platoons; "
                 "intervals of non-conformance per agent and check",
        figure="fleet_layers.png",
        values={"losses": losses, "violations": violations},
    ))
    return claims
