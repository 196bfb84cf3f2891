"""Time-domain proof of string stability: the scenario ``string`` against ``|G(j w)|``.

The leader of a straight 20-agent chain weaves with a small sinusoidal turn rate at ``w``
(``omega_d_sine_dps``, ``omega_d_sine_period_s``); after the transient every agent oscillates
across the path with the amplitude of its predecessor times ``|G(j w)|``, the predecessor ->
follower transfer of :func:`analysis.strings.string_stability`. This module runs the
scenario and measures each agent's peak deviation (:func:`platoon.metrics.peak_deviation`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["StringMeasurement", "measure_string_amplification"]


@dataclass(frozen=True, eq=False)
class StringMeasurement:
    """Peak deviation of every agent and the amplification from agent to agent.

    Attributes
    ----------
    peaks : numpy.ndarray, shape (n,)
        Peak cross-track deviation of each agent about its mean (m), leader first.
    amplification : numpy.ndarray, shape (n - 1,)
        ``peaks[k] / peaks[k - 1]`` (-).
    predicted : float
        ``|G(j w)|`` at the leader's frequency (-).
    frequency : float
        The leader's weaving frequency ``w`` (rad/s).
    k_target, k_attacker : float
        Gains of the run.
    t_from : float
        Start of the measuring window (s).
    """

    peaks: np.ndarray
    amplification: np.ndarray
    predicted: float
    frequency: float
    k_target: float
    k_attacker: float
    t_from: float

    @property
    def max_relative_error(self) -> float:
        """``max_k |amplification_k / predicted - 1|`` (-)."""
        return float(np.max(np.abs(self.amplification / self.predicted - 1.0)))


def measure_string_amplification(*, k_target: float = 2.0, k_attacker: float = 4.0, scenario="string",
                                 overrides: dict | None = None, t_from: float = 60.0,
                                 functions=None) -> StringMeasurement:
    """Run the ``string`` scenario with the given gains and measure the amplification.

    Parameters
    ----------
    k_target, k_attacker : float
        Gains K_T, K_A (-).
    scenario : str or path
        Scenario name or TOML file; its first platoon's leader must weave
        (``omega_d_sine_dps != 0``) on a straight path.
    overrides : dict, optional
        More ``--set`` style overrides (``{"agents" ...}``), applied after the gains.
    t_from : float
        Start of the measuring window (s), after the transient.
    functions : GeneratedFunctions, optional
        Default :func:`platoon.loader.load_functions`.

    Returns
    -------
    StringMeasurement
    """
    from analysis.relative import RelativeModel
    from analysis.strings import string_stability
    from platoon.config import load_scenario
    from platoon.metrics import peak_deviation, string_amplification
    from platoon.simulate import simulate

    cfg = load_scenario(scenario, {"guidance.k_target": float(k_target),
                                   "guidance.k_attacker": float(k_attacker), **(overrides or {})})
    spec = cfg.platoons[0]
    if spec.omega_d_sine_dps == 0 or spec.leader != "direct" or spec.path.type != "straight":
        raise ValueError(f"scenario {cfg.name!r}: the first platoon's leader must be 'direct' on a straight "
                         "path with omega_d_sine_dps != 0")
    if not 0 <= t_from < cfg.duration_s:
        raise ValueError(f"t_from must be in [0, duration_s = {cfg.duration_s}) s, got {t_from!r}")
    w = 2 * math.pi / spec.omega_d_sine_period_s
    g = cfg.guidance
    model = RelativeModel(k_target=g.k_target, k_attacker=g.k_attacker, lateral=g.lateral, velocity=g.velocity)
    predicted = float(string_stability(model, v=spec.v_d_mps, r_d=g.r_d_m, omega=0.0,
                                       frequencies=[w]).magnitude[0])
    res = simulate(cfg, functions=functions)
    ds = res.dataset
    peaks = peak_deviation(ds.cross_track.values[:, 0, :spec.agents], ds.time.values, t_from=t_from)
    return StringMeasurement(peaks=peaks, amplification=string_amplification(peaks), predicted=predicted,
                             frequency=w, k_target=g.k_target, k_attacker=g.k_attacker, t_from=float(t_from))
