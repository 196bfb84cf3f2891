"""Fleet runs: a scenario with an ``[airspace]`` table flown with its monitors (SPEC sections 6-7).

:func:`run_fleet` loads a fleet scenario (``layers``, ``zones`` or a TOML file with an
``[airspace]`` table), runs it with the separation and conformance monitors of
:func:`platoon.monitors.monitors_for`, and returns a :class:`FleetRun`: the result, its summary,
the monitors' reports and the highlighted platoon (the paper's turquoise platoon of Fig. 14-17).

The RMSE of :meth:`FleetRun.platoon_rmse` is the root mean square over the whole run of the
estimation error of px (x) and of py (y), inertial frame, per agent (m). The figures are drawn by
:func:`platoon.plotting.plot_fleet` and :func:`platoon.plotting.plot_agent_errors`.
"""
from __future__ import annotations

from dataclasses import dataclass

from platoon.config import load_scenario
from platoon.monitors import monitors_for
from platoon.simulate import simulate

__all__ = ["FleetRun", "run_fleet", "RMSE_BOUND_M"]

#: The paper's bound on every agent's RMSE in x and y (m), Sec. 4.3.
RMSE_BOUND_M = 2.0


@dataclass
class FleetRun:
    """A fleet scenario's result with its monitors and highlighted platoon.

    Attributes
    ----------
    result : platoon.results.SimulationResult
        The run.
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
        The result, its summary, the monitors' reports and the highlighted platoon.
    """
    ov = dict(overrides or {})
    if duration_s is not None:
        ov["duration_s"] = float(duration_s)
    config = load_scenario(name, overrides=ov)
    if config.airspace is None:
        raise ValueError(f"scenario {name!r} has no [airspace] table: not a fleet scenario")
    highlight = config.airspace.highlight
    monitors = monitors_for(config)
    result = simulate(config, seed=seed, progress=progress, monitors=monitors)
    reports = [m.report() for m in monitors]
    return FleetRun(result, result.summary(), highlight, reports[0],
                    reports[1] if len(reports) > 1 else None)
