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

The plotting functions here import matplotlib inside their bodies (``import platoon`` stays
light).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["FleetRun", "run_fleet", "plot_fleet", "plot_agent_errors", "section",
           "RMSE_BOUND_M"]

#: The paper's bound on every agent's RMSE in x and y (m), Sec. 4.3.
RMSE_BOUND_M = 2.0
#: Simulated time of the quick mode (s).
QUICK_DURATION_S = 90.0


@dataclass
class FleetRun:
    """A fleet scenario's result with its monitors and highlighted platoon.

    Attributes
    ----------
    result : platoon.results.SimulationResult
    summary : dict
        ``result.summary()``.
    highlight : int
        Index of the highlighted platoon.
    separation : dict
        Report of the separation monitor.
    conformance : dict or None
        Report of the conformance monitor.
    """

    result: object
    summary: dict
    highlight: int
    separation: dict
    conformance: dict | None

    def platoon_rmse(self, platoon: int | None = None) -> dict:
        """Per-agent RMSE of one platoon (default the highlighted one).

        Parameters
        ----------
        platoon : int, optional
            Platoon index.

        Returns
        -------
        dict
            ``x`` and ``y``: lists of RMSE (m), leader first.
        """
        b = self.highlight if platoon is None else platoon
        agents = sorted((a for a in self.summary["agents"] if a["platoon"] == b),
                        key=lambda a: a["index"])
        return {"x": [a["rmse_x_m"] for a in agents], "y": [a["rmse_y_m"] for a in agents]}


def run_fleet(name: str, *, duration_s: float | None = None, seed: int | None = None,
              overrides: dict | None = None, progress: bool = False) -> FleetRun:
    """Run a fleet scenario with its separation and conformance monitors.

    Parameters
    ----------
    name : str
        Scenario name or TOML path with an ``[airspace]`` table (``"layers"``, ``"zones"``).
    duration_s : float, optional
        Simulated time (s); default the scenario's.
    seed : int, optional
        Seed; default the scenario's.
    overrides : dict, optional
        Further dotted-key overrides (e.g. ``{"estimator.scope": "fleet"}``).
    progress : bool
        Progress bar.

    Returns
    -------
    FleetRun
    """
    from platoon.airspace import highlighted_platoon
    from platoon.config import load_scenario
    from platoon.monitors import monitors_for
    from platoon.simulate import simulate

    ov = dict(overrides or {})
    if duration_s is not None:
        ov["duration_s"] = float(duration_s)
    config = load_scenario(name, overrides=ov)
    if not config.airspace:
        raise ValueError(f"scenario {name!r} has no [airspace] table: not a fleet scenario")
    highlight = highlighted_platoon(config.airspace, config.source)
    monitors = monitors_for(config)
    result = simulate(config, seed=seed, progress=progress, monitors=monitors)
    reports = [m.report() for m in monitors]
    return FleetRun(result, result.summary(), highlight, reports[0],
                    reports[1] if len(reports) > 1 else None)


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


def plot_fleet(result, *, axes=None, highlight: int | None = None, structure=None) -> FleetAxes:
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

    from platoon.airspace import ZonesAirspace, build_airspace

    ds = result.dataset
    if axes is None:
        fig, axes = plt.subplots(1, 2, figsize=(12, 5.2), gridspec_kw={"width_ratios": [1.3, 1]})
    top, alt = axes
    if structure is None and result.config.airspace:
        structure = build_airspace(result.config.airspace)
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


def plot_agent_errors(result, platoon: int, *, axes=None, bound_m: float = RMSE_BOUND_M) -> AgentErrorAxes:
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
        Horizontal line of the claim (m).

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


def _verdict(rx, ry, bound):
    rx, ry = np.asarray(rx), np.asarray(ry)
    if (rx < bound).all() and (ry < bound).all():
        return "reproduced"
    if ((rx < bound) & (ry < bound)).mean() >= 0.5:
        return "partly reproduced"
    return "not reproduced"


def section(out_dir, *, quick: bool) -> list:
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
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from platoon.reproduce import Claim

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    claims = []
    monitors = {}
    for name, where, fig_a, fig_b in (("layers", "Fig. 14-15", "fleet_layers.png", "fig15_layers_rmse.png"),
                                      ("zones", "Fig. 16-17", "fleet_zones.png", "fig17_zones_rmse.png")):
        run = run_fleet(name, duration_s=QUICK_DURATION_S if quick else None)
        s = run.summary
        (out_dir / f"fleet_{name}_summary.json").write_text(json.dumps(
            {**s, "separation": run.separation, "conformance": run.conformance}, indent=1, default=float))
        fa = plot_fleet(run.result, highlight=run.highlight)
        fa.top.figure.tight_layout()
        fa.top.figure.savefig(out_dir / fig_a, dpi=110)
        plt.close(fa.top.figure)
        ea = plot_agent_errors(run.result, run.highlight)
        ea.rmse.figure.tight_layout()
        ea.rmse.figure.savefig(out_dir / fig_b, dpi=110)
        plt.close(ea.rmse.figure)
        r = run.platoon_rmse()
        n_agents = len(r["x"])
        seed0 = int(s["seed"])
        seeds = [seed0] if quick else [seed0 + k for k in range(SEEDS_FULL)]
        spread = {seed0: (max(r["x"]), max(r["y"]), _below(r["x"], r["y"]))}
        for sd in seeds[1:]:
            rs = run_fleet(name, seed=sd).platoon_rmse()
            spread[sd] = (max(rs["x"]), max(rs["y"]), _below(rs["x"], rs["y"]))
        spread_txt = "; ".join(f"seed {k}: x {v[0]:.2f}, y {v[1]:.2f} m, {v[2]}/{n_agents} below"
                               for k, v in spread.items())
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
                    f"{sum(1 for a, b in zip(r['x'], r['y']) if a < RMSE_BOUND_M and b < RMSE_BOUND_M)}"
                    f"/{n_agents}); whole fleet max x {all_x:.2f} m, y {all_y:.2f} m; wall time "
                    f"{s['wall_time_s']:.1f} s ({s['duration_s'] / s['wall_time_s']:.0f}x real time); "
                    f"radar topology {run.result.config.sensors.topology!r}; max RMSE over seeds: "
                    f"{spread_txt}",
            verdict=_verdict_seeds(spread, n_agents),
            quantity="root mean square over the whole run (from t = 0) of the estimation error of px "
                     "(x) and py (y), inertial frame, per agent of the highlighted platoon (m); "
                     "verdict over all seeds: reproduced if every agent is below 2 m in both for "
                     "every seed, partly if at least half of the (agent, seed) cases are",
            figure=fig_b,
            values={"rmse_x_m": r["x"], "rmse_y_m": r["y"], "fleet_max_rmse_x_m": all_x,
                    "fleet_max_rmse_y_m": all_y, "duration_s": s["duration_s"],
                    "wall_time_s": s["wall_time_s"], "highlight": run.highlight, "quick": quick,
                    "topology": run.result.config.sensors.topology,
                    "seeds": {str(k): {"max_rmse_x_m": v[0], "max_rmse_y_m": v[1],
                                       "agents_below": v[2]} for k, v in spread.items()}},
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
