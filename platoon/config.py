"""Scenarios: TOML files parsed into frozen, validated dataclasses.

A scenario file has top-level keys (``name``, ``duration_s``, ``dt_s``, ``seed``,
``collision_distance_m``) and the tables ``[guidance]``, ``[sensors]``, ``[estimator]``,
``[limits]``, an array of tables ``[[platoons]]`` (each with a ``path`` sub-table), an array
``[[events]]`` and an optional ``[airspace]`` table (parsed once by :func:`parse_airspace`
into a frozen :class:`AirspaceSpec` that holds the geometry of :mod:`platoon.airspace` and
builds the platoons). Every key, its unit and its default are the fields of the
dataclasses below; units are in the key names (``_m``, ``_s``, ``_mps``, ``_deg``, ``_m2``).
Angles are degrees in files (the edge) and radians in the ``*_rad`` properties used inside.

Every mistake is a :class:`ConfigError` (a ``ValueError``) naming the file, the key, what was
given and what is accepted, raised before any simulation starts::

    figure8.toml: key 'guidance.v_max_mps': given -3 ; accepted: a number > 0 (m/s)

The same dataclasses are the programmatic constructor (the fleet code builds them directly);
their ``__post_init__`` runs the same checks.
"""
from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from platoon import ekf as _ekf
from platoon.airspace import (
    ALTITUDE_MAX_M,
    ALTITUDE_MIN_M,
    LAYER_NAMES,
    Layer,
    LayersAirspace,
    MetroAirspace,
    Radial,
    Ring,
    ZoneArrays,
    ZonesAirspace,
)

__all__ = [
    "ConfigError",
    "PathSpec",
    "PlatoonSpec",
    "GuidanceConfig",
    "SensorConfig",
    "EstimatorConfig",
    "LimitsConfig",
    "RecordingConfig",
    "EventSpec",
    "ScenarioConfig",
    "AirspaceSpec",
    "LayersSpec",
    "ZonesSpec",
    "parse_airspace",
    "load_scenario",
    "scenario_from_dict",
    "parse_overrides",
    "with_overrides",
    "shipped_scenarios",
    "SCENARIO_DIR",
]

#: Folder of the shipped scenario files.
SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"

PATH_TYPES = ("figure8", "straight", "circle", "polyline")
LEADER_MODES = ("target", "direct")
LATERAL = ("sine", "small_angle")
VELOCITY = ("downstream", "upstream")
SEPARATION = ("fixed", "dynamic")
TOPOLOGIES = ("predecessor", "predecessor_successor", "all")
FEEDBACK = ("estimate", "truth")
SCOPES = ("platoon", "fleet")
#: Estimator kinds (:mod:`platoon.ekf`): the standard EKF, the observability-constrained EKF
#: (Huang, Mourikis, Roumeliotis 2011) and the right-invariant EKF (Barrau, Bonnabel 2017);
#: predictions: Eq. 4 integrated in closed form, or Eq. 2's Euler substeps.
ESTIMATOR_KINDS, PREDICTIONS = _ekf.KINDS, _ekf.PREDICTIONS
EVENT_ACTIONS = ("stop", "speed", "resume")


class ConfigError(ValueError):
    """A scenario mistake: names where (file), the key, what was given and what is accepted."""

    def __init__(self, key: str | None, given: Any, accepted: str, where: str = "ScenarioConfig"):
        self.key, self.given, self.accepted, self.where = key, given, accepted, where
        if key is None:  # a mistake not about one key (file, TOML syntax, --set syntax)
            super().__init__(f"{where}: {accepted}")
        else:
            super().__init__(f"{where}: key {key!r}: given {given!r}; accepted: {accepted}")

    @classmethod
    def about(cls, where: str, text: str, given: Any = None) -> "ConfigError":
        """A configuration mistake that is not about one key.

        Parameters
        ----------
        where : str
            Source name (file, ``--set``).
        text : str
            What is wrong and what is expected.
        given : object, optional
            What was received.

        Returns
        -------
        ConfigError
            With ``key`` None.
        """
        return cls(None, given, text, where)

    def located(self, where: str, prefix: str = "") -> "ConfigError":
        """The same error, attributed to another source.

        Parameters
        ----------
        where : str
            Source name (file).
        prefix : str
            Prepended to the key (e.g. ``"guidance."``).

        Returns
        -------
        ConfigError
        """
        return ConfigError(prefix + self.key, self.given, self.accepted, where)


# ---------------------------------------------------------------------------------------------
# value checks, used by __post_init__ of every dataclass
# ---------------------------------------------------------------------------------------------


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _within(v, low=None, low_open=True, high=None) -> bool:
    """Whether ``v`` is a finite number within the bounds.

    The one range rule of :func:`_number` and :func:`_numbers` (and their messages'
    :func:`_range_text`).

    Parameters
    ----------
    v : object
        The value (a ``bool`` is not a number).
    low : float, optional
        Lower bound, in the unit of ``v``; None for none.
    low_open : bool
        ``v > low`` when true, ``v >= low`` when false.
    high : float, optional
        Upper bound (``v <= high``), in the unit of ``v``; None for none.

    Returns
    -------
    bool
    """
    if not _is_number(v) or not math.isfinite(v):
        return False
    if low is not None and (v <= low if low_open else v < low):
        return False
    return high is None or v <= high


def _number(obj, name, *, low=None, low_open=True, high=None, unit="", optional=False, word=None):
    v = getattr(obj, name)
    if optional and v is None:
        return
    desc = word or _range_text(low, low_open, high, unit, optional)
    if not _within(v, low, low_open, high):
        raise ConfigError(name, v, desc)
    if isinstance(v, int):
        object.__setattr__(obj, name, float(v))


def _range_text(low, low_open, high, unit, optional):
    parts = []
    if low is not None:
        parts.append(f"{'>' if low_open else '>='} {low:g}")
    if high is not None:
        parts.append(f"<= {high:g}")
    text = "a number " + " and ".join(parts) if parts else "a finite number"
    if unit:
        text += f" ({unit})"
    if optional:
        text += ' or "off"'
    return text


def _integer(obj, name, *, low=None, high=None):
    v = getattr(obj, name)
    desc = "an integer" + (f" >= {low}" if low is not None else "")
    if high is not None:
        desc = f"an integer from {low} to {high}" if low is not None else f"an integer <= {high}"
    if (not isinstance(v, int) or isinstance(v, bool) or (low is not None and v < low)
            or (high is not None and v > high)):
        raise ConfigError(name, v, desc)


def _choice(obj, name, choices):
    v = getattr(obj, name)
    if v not in choices:
        raise ConfigError(name, v, "one of " + ", ".join(repr(c) for c in choices))


def _probability_or_off(obj, name):
    v = getattr(obj, name)
    if v == "off":
        return
    desc = 'a probability strictly between 0 and 1, or "off"'
    if not _is_number(v) or not math.isfinite(v) or not 0 < v < 1:
        raise ConfigError(name, v, desc)
    object.__setattr__(obj, name, float(v))


def _boolean(obj, name):
    v = getattr(obj, name)
    if not isinstance(v, bool):
        raise ConfigError(name, v, "true or false")


def _string(obj, name):
    v = getattr(obj, name)
    if not isinstance(v, str):
        raise ConfigError(name, v, "a string")


def _point(obj, name, unit="m"):
    v = getattr(obj, name)
    try:
        t = tuple(float(c) for c in v) if not isinstance(v, (str, bytes)) else None
    except (TypeError, ValueError):
        t = None
    if t is None or len(t) != 2 or not all(math.isfinite(c) for c in t) or any(
        isinstance(c, bool) for c in v
    ):
        raise ConfigError(name, v, f"two numbers [x, y] ({unit})")
    object.__setattr__(obj, name, t)


# ---------------------------------------------------------------------------------------------
# dataclasses
# ---------------------------------------------------------------------------------------------

_PATH_KEYS = {
    "figure8": ("width_m", "height_m", "center_m"),
    "straight": ("start_m", "heading_deg", "length_m"),
    "circle": ("center_m", "radius_m", "clockwise"),
    "polyline": ("waypoints_m", "closed"),
}


@dataclass(frozen=True)
class PathSpec:
    """The path a platoon flies (SPEC section 4; :mod:`platoon.paths`).

    Attributes
    ----------
    type : str
        ``"figure8"`` (the paper's, ``width_m`` x ``height_m``), ``"straight"``, ``"circle"``,
        ``"polyline"``.
    width_m, height_m : float
        Figure-8 extent along x and y (m); the paper's 1,200 m x 400 m.
    center_m : tuple of float
        Figure-8 or circle centre [x, y] (m).
    start_m : tuple of float
        Straight line start [x, y] (m).
    heading_deg : float
        Straight line direction from +x, counter-clockwise (deg).
    length_m : float
        Straight line length (m); the line is extended beyond it if needed.
    radius_m : float
        Circle radius (m).
    clockwise : bool
        Circle direction.
    waypoints_m : tuple of (x, y)
        Polyline vertices (m), at least two.
    closed : bool
        Polyline closed into a loop.
    """

    type: str = "figure8"
    width_m: float = 1200.0
    height_m: float = 400.0
    center_m: tuple = (0.0, 0.0)
    start_m: tuple = (0.0, 0.0)
    heading_deg: float = 0.0
    length_m: float = 20000.0
    radius_m: float = 200.0
    clockwise: bool = False
    waypoints_m: tuple = ()
    closed: bool = False

    def __post_init__(self):
        _choice(self, "type", PATH_TYPES)
        _number(self, "width_m", low=0, unit="m")
        _number(self, "height_m", low=0, unit="m")
        _point(self, "center_m")
        _point(self, "start_m")
        _number(self, "heading_deg", unit="deg")
        _number(self, "length_m", low=0, unit="m")
        _number(self, "radius_m", low=0, unit="m")
        _boolean(self, "clockwise")
        _boolean(self, "closed")
        wp = self.waypoints_m
        ok = not isinstance(wp, (str, bytes))
        pts = []
        if ok:
            try:
                for p in wp:
                    if isinstance(p, (str, bytes)) or len(p) != 2 or any(isinstance(c, bool) for c in p):
                        ok = False
                        break
                    pts.append((float(p[0]), float(p[1])))
            except (TypeError, ValueError):
                ok = False
        if not ok or not all(math.isfinite(c) for p in pts for c in p):
            raise ConfigError("waypoints_m", wp, "a list of [x, y] pairs (m)")
        if self.type == "polyline":
            distinct = [p for k, p in enumerate(pts) if k == 0 or p != pts[k - 1]]
            if len(distinct) < 2:
                raise ConfigError("waypoints_m", wp, "at least two distinct [x, y] points (m)")
        object.__setattr__(self, "waypoints_m", tuple(pts))

    def build(self):
        """The :class:`platoon.paths.Path` object this spec describes."""
        from platoon import paths

        if self.type == "figure8":
            return paths.Figure8(self.width_m, self.height_m, center=self.center_m)
        if self.type == "straight":
            return paths.Straight(self.start_m, math.radians(self.heading_deg), self.length_m)
        if self.type == "circle":
            return paths.Circle(self.center_m, self.radius_m, clockwise=self.clockwise)
        return paths.Polyline(self.waypoints_m, closed=self.closed)


@dataclass(frozen=True)
class PlatoonSpec:
    """One platoon (Algorithm 1, lines 5-8; SPEC section 4).

    Attributes
    ----------
    agents : int
        Number of agents (>= 1), the leader first.
    path : PathSpec
        The path the leader flies.
    name : str
        Label used in results and plots.
    altitude_m : float
        Constant altitude of every agent (m, >= 0).
    v_d_mps : float
        Desired speed of the platoon (m/s), Algorithm 1 line 5.
    leader : str
        ``"target"``: the leader follows a virtual target (agent 0) moving along the path with
        the guidance law, the target's speed from Eq. 9 so that it waits for the leader;
        ``"direct"``: the leader is commanded ``v_d`` and ``omega_d(t)`` (Algorithm 1 lines 6-7).
    omega_d_dps : float or "path"
        Direct mode: constant turn-rate command (deg/s), or ``"path"`` for the path's curvature
        times ``v_d`` at the distance flown (open-loop feed-forward).
    omega_d_sine_dps : float
        Direct mode: amplitude of a sinusoidal turn-rate command ``A cos(2 pi t / T)`` added to
        ``omega_d`` (deg/s); 0 (default) for none. A small lateral manoeuvre of the leader at
        one frequency, e.g. to measure string stability.
    omega_d_sine_period_s : float
        Its period ``T`` (s), > 0.
    start_s_m : float
        Arclength of the leader's initial position on the path (m); default (None) puts the
        whole platoon on an open path.
    spacing_m : float or None
        Initial along-path distance between consecutive agents (m); None: the desired ``r_d``.
    initial_cross_track_m : float or tuple of float
        Initial offset of every follower (or of each agent, one value per agent) to the left of
        the path (m).
    initial_heading_deg : float or tuple of float
        Initial heading offset from the path direction, followers or per agent (deg).
    """

    agents: int = 9
    path: PathSpec = field(default_factory=PathSpec)
    name: str = ""
    altitude_m: float = 100.0
    v_d_mps: float = 30.0
    leader: str = "target"
    omega_d_dps: Any = "path"
    omega_d_sine_dps: float = 0.0
    omega_d_sine_period_s: float = 10.0
    start_s_m: Any = None
    spacing_m: Any = None
    initial_cross_track_m: Any = 0.0
    initial_heading_deg: Any = 0.0

    def __post_init__(self):
        _integer(self, "agents", low=1)
        if not isinstance(self.path, PathSpec):
            raise ConfigError("path", self.path, "a PathSpec (a [platoons.path] table)")
        _string(self, "name")
        _number(self, "altitude_m", low=0, low_open=False, unit="m")
        _number(self, "v_d_mps", low=0, low_open=False, unit="m/s")
        _choice(self, "leader", LEADER_MODES)
        if self.omega_d_dps != "path":
            _number(self, "omega_d_dps", unit="deg/s", word='a number (deg/s) or "path"')
        _number(self, "omega_d_sine_dps", unit="deg/s")
        _number(self, "omega_d_sine_period_s", low=0, unit="s")
        _number(self, "start_s_m", optional=True, unit="m")
        _number(self, "spacing_m", low=0, optional=True, unit="m")
        for name in ("initial_cross_track_m", "initial_heading_deg"):
            v = getattr(self, name)
            unit = "m" if name.endswith("_m") else "deg"
            if _is_number(v):
                object.__setattr__(self, name, float(v))
                continue
            ok = isinstance(v, (list, tuple)) and len(v) == self.agents and all(_within(c) for c in v)
            if not ok:
                raise ConfigError(name, v, f"a number or a list of {self.agents} numbers ({unit})")
            object.__setattr__(self, name, tuple(float(c) for c in v))


@dataclass(frozen=True)
class GuidanceConfig:
    """Algorithm 1 with its variants (Eq. 8-13).

    Attributes
    ----------
    lateral : str
        ``"sine"`` (Eq. 10, default) or ``"small_angle"`` (Eq. 8).
    velocity : str
        ``"downstream"`` (Eq. 11, default) or ``"upstream"`` (Eq. 9).
    k_target, k_attacker : float
        Gains K_T, K_A (paper: 2 and 4).
    v_max_mps : float
        Speed saturation v_max (m/s), Algorithm 1 lines 16-18.
    separation : str
        ``"fixed"`` (``r_d_m``) or ``"dynamic"`` (Eq. 12 from ``r_d_min_m``, ``r_d_max_m``,
        ``p_min_m2``, ``p_max_m2``).
    r_d_m : float
        Fixed desired separation (m).
    r_d_min_m, r_d_max_m : float
        Bounds of the dynamic separation (m); ``r_d_max_m`` must be below the sensing range.
    p_min_m2, p_max_m2 : float
        Expected minimum and maximum position variance P (m^2) of Eq. 12.
    """

    lateral: str = "sine"
    velocity: str = "downstream"
    k_target: float = 2.0
    k_attacker: float = 4.0
    v_max_mps: float = 40.0
    separation: str = "fixed"
    r_d_m: float = 50.0
    r_d_min_m: float = 50.0
    r_d_max_m: float = 54.0
    p_min_m2: float = 1.0
    p_max_m2: float = 400.0

    def __post_init__(self):
        _choice(self, "lateral", LATERAL)
        _choice(self, "velocity", VELOCITY)
        _number(self, "k_target")
        _number(self, "k_attacker")
        _number(self, "v_max_mps", low=0, unit="m/s")
        _choice(self, "separation", SEPARATION)
        _number(self, "r_d_m", low=0, unit="m")
        _number(self, "r_d_min_m", low=0, unit="m")
        _number(self, "r_d_max_m", low=0, unit="m")
        _number(self, "p_min_m2", low=0, low_open=False, unit="m^2")
        _number(self, "p_max_m2", low=0, unit="m^2")
        if self.r_d_max_m < self.r_d_min_m:
            raise ConfigError("r_d_max_m", self.r_d_max_m, f"a number >= r_d_min_m = {self.r_d_min_m:g} (m)")
        if self.p_max_m2 <= self.p_min_m2:
            raise ConfigError("p_max_m2", self.p_max_m2, f"a number > p_min_m2 = {self.p_min_m2:g} (m^2)")

    @property
    def gains(self) -> tuple:
        """``(k_target, k_attacker)``."""
        return (self.k_target, self.k_attacker)


@dataclass(frozen=True)
class SensorConfig:
    """Sensors and radios (Eq. 5-7; SPEC section 2). Standard deviations of white noises.

    Attributes
    ----------
    sensing_range_m : float
        Radar and radio range (m).
    topology : str
        Radar pairs: ``"predecessor"``, ``"predecessor_successor"`` or ``"all"`` in range.
    gps_interval_s : float or None
        Leader GPS interval (s, a multiple of the estimator update interval); None (``"never"``
        in files): no GPS after the start.
    gps_position_m, gps_heading_deg : float
        GPS noise (m, deg).
    altimeter_pa : float
        Altimeter noise (Pa).
    radar_range_m, radar_azimuth_deg, radar_elevation_deg : float
        Radar noise (m, deg, deg).
    rho_air_kgpm3, g_mps2 : float
        Constants of Eq. 6.
    """

    sensing_range_m: float = 55.0
    topology: str = "predecessor_successor"
    gps_interval_s: Any = 1.0
    gps_position_m: float = 1.0
    gps_heading_deg: float = 1.0
    altimeter_pa: float = 10.0
    radar_range_m: float = 0.5
    radar_azimuth_deg: float = 0.5
    radar_elevation_deg: float = 0.5
    rho_air_kgpm3: float = 1.225
    g_mps2: float = 9.80665

    def __post_init__(self):
        _number(self, "sensing_range_m", low=0, unit="m")
        _choice(self, "topology", TOPOLOGIES)
        if self.gps_interval_s == "never":
            object.__setattr__(self, "gps_interval_s", None)
        _number(self, "gps_interval_s", low=0, optional=True, unit="s",
                word='a number > 0 (s) or "never"')
        for name in ("gps_position_m", "gps_heading_deg", "altimeter_pa", "radar_range_m",
                     "radar_azimuth_deg", "radar_elevation_deg", "rho_air_kgpm3", "g_mps2"):
            _number(self, name, low=0)

    def noise(self):
        """The :class:`platoon.sensors.SensorNoise` of these settings (radians inside)."""
        from platoon.sensors import SensorNoise

        return SensorNoise(
            gps_position_m=self.gps_position_m,
            gps_heading_rad=math.radians(self.gps_heading_deg),
            altimeter_pa=self.altimeter_pa,
            radar_range_m=self.radar_range_m,
            radar_azimuth_rad=math.radians(self.radar_azimuth_deg),
            radar_elevation_rad=math.radians(self.radar_elevation_deg),
            rho_air=self.rho_air_kgpm3,
            g=self.g_mps2,
        )


@dataclass(frozen=True)
class EstimatorConfig:
    """Centralized EKF (Eq. 1-3) and the process noise of the truth (Eq. 4).

    Attributes
    ----------
    q_v_m2ps : float
        Spectral density of the speed noise zeta_v (m^2/s); default 0.5^2.
    q_omega_rad2ps : float
        Spectral density of the turn-rate noise zeta_omega (rad^2/s); default 0.0065^2.
    update_interval_s : float
        Interval between measurement updates (s); a multiple of ``dt_s``.
    substeps : int
        Euler substeps N of the prediction between two updates (Eq. 2). The prediction runs
        every simulation step (the controller needs the estimate at its own rate) with
        ``ceil(N dt / update_interval)`` substeps, so the substep length is
        ``update_interval / N`` whenever ``dt`` divides it.
    feedback : str
        ``"estimate"`` (the paper: the controller flies on the estimates) or ``"truth"``.
    scope : str
        ``"platoon"``: one filter per platoon; ``"fleet"``: one filter over all agents, with
        radar pairs across platoons (topology ``"all"``).
    initial_sigma_m, initial_sigma_heading_deg : float
        Initial standard deviation of the estimate (m, deg); the initial estimate is the truth
        plus a sample of it.
    process_noise : bool
        Fly the truth with the noises of Eq. 4 (default true).
    kind : str
        ``"ekf"`` (the paper's filter), ``"oc-ekf"`` (observability-constrained: global x-y
        translation and rotation stay unobservable between GPS fixes) or ``"invariant"``
        (right-invariant EKF on SE(2) x altitude per agent); see :mod:`platoon.ekf`. Default
        ``"invariant"``: in 30 seeded runs of ``figure8`` and ``gps-gap`` (120 s) every kind with
        the exact prediction keeps each agent's x-y ANEES within 2.0-2.2, but after a 120 s gap
        on a free-drifting line of four agents (``tests/platoon/test_ekf_consistency.py``) the
        standard EKF reaches 12-28 where the OC and the invariant EKF stay near 2; of those two
        the invariant one has the identity transition (the cheapest prediction) and its
        unobservable directions do not depend on the linearization point.
    prediction : str
        ``"exact"`` (default: Eq. 4 integrated in closed form over each substep, covariance
        through the discrete transition and a discretized Q) or ``"euler"`` (Eq. 2 as printed).
    gate_probability : float or str
        Chi-square gate of each measurement (a GPS fix, an altimeter reading, a radar pair, a
        landmark): a measurement whose NIS exceeds the ``gate_probability`` quantile of
        chi-square(rows) is not used (counted in the results); a probability in (0, 1), or
        ``"off"``. Default 0.9999: it drops one consistent measurement in 10^4 (the ANEES of
        the runs above is unchanged) and rejects the large-innovation radar rows of a pair
        that comes back into range after a long gap, where the linearized update overshoots.
    """

    q_v_m2ps: float = 0.25
    q_omega_rad2ps: float = 4.225e-5
    update_interval_s: float = 1.0
    substeps: int = 10
    feedback: str = "estimate"
    scope: str = "platoon"
    initial_sigma_m: float = 1.0
    initial_sigma_heading_deg: float = 1.0
    process_noise: bool = True
    kind: str = _ekf.DEFAULT_KIND
    prediction: str = _ekf.DEFAULT_PREDICTION
    gate_probability: Any = _ekf.DEFAULT_GATE_PROBABILITY

    def __post_init__(self):
        _number(self, "q_v_m2ps", low=0, low_open=False, unit="m^2/s")
        _number(self, "q_omega_rad2ps", low=0, low_open=False, unit="rad^2/s")
        _number(self, "update_interval_s", low=0, unit="s")
        _integer(self, "substeps", low=1)
        _choice(self, "feedback", FEEDBACK)
        _choice(self, "scope", SCOPES)
        _number(self, "initial_sigma_m", low=0, unit="m")
        _number(self, "initial_sigma_heading_deg", low=0, unit="deg")
        _boolean(self, "process_noise")
        _choice(self, "kind", ESTIMATOR_KINDS)
        _choice(self, "prediction", PREDICTIONS)
        _probability_or_off(self, "gate_probability")


@dataclass(frozen=True)
class LimitsConfig:
    """Actuator limits; off (None, ``"off"`` in files) by default, as in the paper.

    Attributes
    ----------
    accel_mps2 : float or None
        Largest speed change per second (m/s^2).
    turn_rate_dps : float or None
        Largest |omega| (deg/s).
    """

    accel_mps2: Any = None
    turn_rate_dps: Any = None

    def __post_init__(self):
        for name in ("accel_mps2", "turn_rate_dps"):
            if getattr(self, name) == "off":
                object.__setattr__(self, name, None)
        _number(self, "accel_mps2", low=0, optional=True, unit="m/s^2")
        _number(self, "turn_rate_dps", low=0, optional=True, unit="deg/s")


#: Fleets above this many agents record every ``AUTO_INTERVAL_S`` by default (else every step).
AUTO_RECORDING_AGENTS = 1000
#: Default recording and monitor interval of large fleets (s).
AUTO_INTERVAL_S = 1.0


@dataclass(frozen=True)
class RecordingConfig:
    """What a run keeps and how often (fleet scale).

    Attributes
    ----------
    interval_s : float or str
        Time between two recorded samples (s), a multiple of ``dt_s``; ``"auto"`` (default):
        every step up to :data:`AUTO_RECORDING_AGENTS` agents, :data:`AUTO_INTERVAL_S` above.
    monitor_interval_s : float or str
        Time between two checks of the separation and conformance monitors (s), a multiple of
        ``dt_s``; ``"auto"``: as ``interval_s``'s rule.
    chunk_s : float or str
        Simulated time per chunk file when the results stream to disk (s), a multiple of
        ``interval_s``; ``"auto"``: about 10^6 agent-samples per chunk.
    stream : bool or str
        Write the results in chunks while the run goes (``platoon simulate``); ``"auto"``
        (default): above :data:`AUTO_RECORDING_AGENTS` agents.
    """

    interval_s: Any = "auto"
    monitor_interval_s: Any = "auto"
    chunk_s: Any = "auto"
    stream: Any = "auto"

    def __post_init__(self):
        for name in ("interval_s", "monitor_interval_s", "chunk_s"):
            if getattr(self, name) != "auto":
                _number(self, name, low=0, unit="s", word='a positive time (s) or "auto"')
        if self.stream != "auto" and not isinstance(self.stream, bool):
            raise ConfigError("stream", self.stream, 'true, false or "auto"')


@dataclass(frozen=True)
class EventSpec:
    """A scheduled change of one agent's speed.

    Attributes
    ----------
    t_s : float
        Time of the event (s).
    platoon, agent : int
        Which agent (0-based; agent 0 is the leader).
    action : str
        ``"stop"`` (speed command 0 from then on), ``"speed"`` (speed command ``value_mps``
        from then on) or ``"resume"`` (back to the guidance law).
    value_mps : float
        Speed of a ``"speed"`` event (m/s).
    """

    t_s: float = 0.0
    platoon: int = 0
    agent: int = 0
    action: str = "stop"
    value_mps: float = 0.0

    def __post_init__(self):
        _number(self, "t_s", low=0, low_open=False, unit="s")
        _integer(self, "platoon", low=0)
        _integer(self, "agent", low=0)
        _choice(self, "action", EVENT_ACTIONS)
        _number(self, "value_mps", low=0, low_open=False, unit="m/s")


@dataclass(frozen=True)
class ScenarioConfig:
    """A whole scenario. Build it from a file with :func:`load_scenario` or directly.

    Attributes
    ----------
    platoons : tuple of PlatoonSpec
        At least one.
    guidance, sensors, estimator, limits : the tables above.
    events : tuple of EventSpec
    name : str
    description : str
    duration_s : float
        Simulated time (s): a positive multiple of ``dt_s``; every event happens before it.
    dt_s : float
        Simulation (and control) step (s).
    seed : int
        Default seed of the run (0 .. 2**64 - 1).
    collision_distance_m : float
        A separation below this counts as a collision (m).
    truth_integrator : str
        ``"midpoint"`` (default) or ``"euler"`` (the EKF's own discretization), for the truth.
    random_streams : str
        ``"run"`` (default): one generator draws all the run's noise in a fixed order;
        ``"platoon"``: every draw is keyed by (seed, platoon, step or update, agent or pair,
        component), so a platoon's noise does not depend on which other platoons run beside
        it: a run sharded over workers (``platoon simulate --workers``) gives the numbers of
        the unsharded run.
    airspace : AirspaceSpec or None
        The parsed ``[airspace]`` table the platoons were built from, if any.
    source : str
        Where it came from (file name), for messages and provenance.
    """

    platoons: tuple = (PlatoonSpec(),)
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    recording: RecordingConfig = field(default_factory=RecordingConfig)
    events: tuple = ()
    name: str = "scenario"
    description: str = ""
    duration_s: float = 60.0
    dt_s: float = 0.1
    seed: int = 0
    collision_distance_m: float = 1.0
    truth_integrator: str = "midpoint"
    random_streams: str = "run"
    airspace: AirspaceSpec | None = None
    source: str = field(default="ScenarioConfig", compare=False)

    def __post_init__(self):
        _string(self, "name")
        _string(self, "description")
        if isinstance(self.platoons, PlatoonSpec):
            object.__setattr__(self, "platoons", (self.platoons,))
        if not isinstance(self.platoons, (list, tuple)) or not self.platoons or not all(
            isinstance(p, PlatoonSpec) for p in self.platoons
        ):
            raise ConfigError("platoons", self.platoons, "one or more PlatoonSpec ([[platoons]] tables)")
        object.__setattr__(self, "platoons", tuple(self.platoons))
        for name, cls in (("guidance", GuidanceConfig), ("sensors", SensorConfig),
                          ("estimator", EstimatorConfig), ("limits", LimitsConfig),
                          ("recording", RecordingConfig)):
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(name, getattr(self, name), f"a {cls.__name__} ([{name}] table)")
        if not isinstance(self.events, (list, tuple)) or not all(isinstance(e, EventSpec) for e in self.events):
            raise ConfigError("events", self.events, "a list of EventSpec ([[events]] tables)")
        object.__setattr__(self, "events", tuple(self.events))
        _number(self, "duration_s", low=0, unit="s")
        _number(self, "dt_s", low=0, high=10.0, unit="s")
        from analysis.checks import SEED_MAX

        _integer(self, "seed", low=0, high=SEED_MAX)
        _number(self, "collision_distance_m", low=0, low_open=False, unit="m")
        _choice(self, "truth_integrator", ("midpoint", "euler"))
        _choice(self, "random_streams", ("run", "platoon"))
        if self.airspace is not None:
            if not isinstance(self.airspace, AirspaceSpec):
                raise ConfigError("airspace", self.airspace,
                                  "None or an AirspaceSpec (parse_airspace of an [airspace] table)")
            if self.airspace.platoons != len(self.platoons):
                raise ConfigError("platoons", f"{len(self.platoons)} platoons",
                                  f"the {self.airspace.platoons} platoons of the airspace "
                                  "(airspace.platoon_specs), or airspace=None")
        self._cross_checks()

    def _cross_checks(self):
        g, s, e = self.guidance, self.sensors, self.estimator
        steps = self.duration_s / self.dt_s
        if round(steps) < 1 or abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
            raise ConfigError("duration_s", self.duration_s,
                              f"a positive multiple of dt_s = {self.dt_s:g} (s), so that the "
                              "run ends at duration_s")
        if g.separation == "dynamic" and g.r_d_max_m >= s.sensing_range_m:
            raise ConfigError(
                "guidance.r_d_max_m", g.r_d_max_m,
                f"a number below sensors.sensing_range_m = {s.sensing_range_m:g} (m), Eq. 12",
            )
        ratio = e.update_interval_s / self.dt_s
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(
                "estimator.update_interval_s", e.update_interval_s,
                f"a positive multiple of dt_s = {self.dt_s:g} (s)",
            )
        if s.gps_interval_s is not None:
            ratio = s.gps_interval_s / e.update_interval_s
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                raise ConfigError(
                    "sensors.gps_interval_s", s.gps_interval_s,
                    f'a positive multiple of estimator.update_interval_s = {e.update_interval_s:g} '
                    '(s) or "never"',
                )
        if self.random_streams == "platoon" and e.scope != "platoon":
            raise ConfigError("random_streams", self.random_streams,
                              '"run" with estimator.scope = "fleet" (one filter draws for all '
                              'platoons), or estimator.scope = "platoon"')
        rc = self.recording
        for key, value, base, base_name in (
                ("recording.interval_s", rc.interval_s, self.dt_s, "dt_s"),
                ("recording.monitor_interval_s", rc.monitor_interval_s, self.dt_s, "dt_s"),
                ("recording.chunk_s", rc.chunk_s, self.recording_every * self.dt_s, "recording.interval_s")):
            if value == "auto":
                continue
            ratio = value / base
            if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
                raise ConfigError(key, value, f'a positive multiple of {base_name} = {base:g} (s), or "auto"')
        for k, ev in enumerate(self.events):
            if ev.t_s >= self.duration_s:
                raise ConfigError(f"events[{k}].t_s", ev.t_s,
                                  f"a time < duration_s = {self.duration_s:g} (s); an event at or "
                                  "after the end never happens")
            if ev.platoon >= len(self.platoons):
                raise ConfigError(f"events[{k}].platoon", ev.platoon,
                                  f"an index < {len(self.platoons)} (the number of platoons)")
            if ev.agent >= self.platoons[ev.platoon].agents:
                raise ConfigError(f"events[{k}].agent", ev.agent,
                                  f"an index < {self.platoons[ev.platoon].agents} "
                                  f"(agents of platoon {ev.platoon})")

    # ---- derived sizes ---------------------------------------------------------------------

    @property
    def n_steps(self) -> int:
        """Number of simulation steps, ``round(duration_s / dt_s)``."""
        return int(round(self.duration_s / self.dt_s))

    @property
    def n_platoons(self) -> int:
        """B, the number of platoons."""
        return len(self.platoons)

    @property
    def n_agents(self) -> int:
        """Number of agents of the fleet (all platoons)."""
        return sum(p.agents for p in self.platoons)

    def _every(self, value) -> int:
        if value == "auto":
            value = AUTO_INTERVAL_S if self.n_agents > AUTO_RECORDING_AGENTS else self.dt_s
        return max(1, int(round(value / self.dt_s)))

    @property
    def recording_every(self) -> int:
        """Steps between two recorded samples (``recording.interval_s / dt_s``)."""
        return self._every(self.recording.interval_s)

    @property
    def monitor_every(self) -> int:
        """Steps between two monitor checks (``recording.monitor_interval_s / dt_s``)."""
        return self._every(self.recording.monitor_interval_s)

    @property
    def chunk_records(self) -> int:
        """Recorded samples per chunk file when streamed (``recording.chunk_s``)."""
        c = self.recording.chunk_s
        if c == "auto":
            return int(min(1000, max(1, 10**6 // max(1, self.n_agents))))
        return max(1, int(round(c / (self.recording_every * self.dt_s))))

    @property
    def streamed(self) -> bool:
        """Whether ``platoon simulate`` streams the results to disk in chunks."""
        s = self.recording.stream
        return self.n_agents > AUTO_RECORDING_AGENTS if s == "auto" else bool(s)

    @property
    def max_agents(self) -> int:
        """n, the number of agent slots (the largest platoon)."""
        return max(p.agents for p in self.platoons)

    def to_dict(self) -> dict:
        """Plain dict of the scenario in file form (degrees, ``"off"``, ``"never"``)."""
        d = _plain(self)
        d.pop("source", None)
        if d.get("airspace"):  # the platoons are rebuilt from the [airspace] table
            d.pop("platoons", None)
        else:
            d.pop("airspace", None)
        for p in d.get("platoons", ()):
            keep = ("type",) + _PATH_KEYS[p["path"]["type"]]
            p["path"] = {k: v for k, v in p["path"].items() if k in keep}
        return d

    def to_json(self) -> str:
        """The scenario as JSON text (provenance)."""
        return json.dumps(self.to_dict(), sort_keys=True)

    def to_toml(self) -> str:
        """The scenario as TOML text that :func:`load_scenario` reads back."""
        return _dump_toml(self.to_dict())


def _plain(obj):
    if dataclasses.is_dataclass(obj):
        out = {}
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if v is None:
                v = {"gps_interval_s": "never", "accel_mps2": "off", "turn_rate_dps": "off"}.get(f.name)
                if v is None:
                    continue
            out[f.name] = _plain(v)
        return out
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    return obj


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(c) for c in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(c)}" for k, c in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _dump_toml(d: dict) -> str:
    lines = []
    tables = {k: v for k, v in d.items() if isinstance(v, dict)}
    arrays = {k: v for k, v in d.items() if isinstance(v, list) and v and isinstance(v[0], dict)}
    for k, v in d.items():
        if k not in tables and k not in arrays and not (isinstance(v, list) and k in ("events", "platoons")):
            lines.append(f"{k} = {_toml_value(v)}")
    for k, v in tables.items():
        lines += ["", f"[{k}]"] + [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items()]
    for k, items in arrays.items():
        for item in items:
            lines += ["", f"[[{k}]]"] + [f"{kk} = {_toml_value(vv)}" for kk, vv in item.items()]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# [airspace]: parsed once into a frozen spec; the geometry itself is platoon.airspace's
# ---------------------------------------------------------------------------------------------

AIRSPACE_TYPES = ("layers", "zones", "metro")
#: Keys of :class:`PlatoonSpec` that the airspace sets for each platoon.
_AIRSPACE_SETS = ("agents", "path", "altitude_m", "v_d_mps", "name", "start_s_m")


def _numbers(obj, name, *, length=None, low=None, low_open=True, high=None, unit="",
             empty=False):
    """A list of finite numbers, each checked as by :func:`_number`; stored as a tuple."""
    v = getattr(obj, name)
    each = _range_text(low, low_open, high, unit, False)
    count = f"{length}" if length is not None else ("zero or more" if empty else "one or more")
    desc = f"a list of {count} values, each {each}"
    ok = (isinstance(v, (list, tuple)) and (length is None or len(v) == length) and (empty or v)
          and all(_within(c, low, low_open, high) for c in v))
    if not ok:
        raise ConfigError(name, v, desc)
    object.__setattr__(obj, name, tuple(float(c) for c in v))


def _altitude_band_text():
    return f"{ALTITUDE_MIN_M:g} to {ALTITUDE_MAX_M:g} m (urban air mobility, Lowry 2018)"


@dataclass(frozen=True)
class AirspaceSpec:
    """An ``[airspace]`` table, parsed and validated once (SPEC section 7).

    Build it with :func:`parse_airspace` (which picks :class:`LayersSpec` or
    :class:`ZonesSpec` from ``type``); the fields are the table's keys. On construction the
    spec builds, once, the geometry of :mod:`platoon.airspace`, the platoons' assignments and
    their :class:`PlatoonSpec`; the monitors, plots and fleet runs read them from here.

    Attributes
    ----------
    type : str
        ``"layers"`` or ``"zones"``.
    platoons : int
        Number of platoons (>= 1).
    agents : tuple of int
        Platoon sizes, cycled over the platoons.
    v_d_mps : float
        Desired speed of every platoon (m/s).
    highlight : int
        The highlighted platoon (the paper's turquoise platoon of Fig. 14-17), an index.
    platoon : dict
        Keys of :class:`PlatoonSpec` copied into every platoon (``leader``, ``spacing_m``,
        ...; not those the airspace sets: ``agents``, ``path``, ``altitude_m``, ``v_d_mps``,
        ``name``, ``start_s_m``).
    """

    type: str = ""
    platoons: int = 12
    agents: tuple = (8, 9, 10)
    v_d_mps: float = 30.0
    highlight: int = 0
    platoon: dict = field(default_factory=dict)

    def __post_init__(self):
        if type(self) is AirspaceSpec:
            raise TypeError("AirspaceSpec is the common part: build a LayersSpec or a ZonesSpec, "
                            "or parse_airspace(table)")
        _integer(self, "platoons", low=1)
        if _is_number(self.agents):
            object.__setattr__(self, "agents", (self.agents,))
        ok = isinstance(self.agents, (list, tuple)) and self.agents and all(
            isinstance(a, int) and not isinstance(a, bool) and a >= 1 for a in self.agents)
        if not ok:
            raise ConfigError("agents", self.agents, "a list of platoon sizes, integers >= 1")
        object.__setattr__(self, "agents", tuple(self.agents))
        _number(self, "v_d_mps", low=0, unit="m/s")
        _integer(self, "highlight", low=0)
        if self.highlight >= self.platoons:
            raise ConfigError("highlight", self.highlight,
                              f"a platoon index 0..{self.platoons - 1}")
        if not isinstance(self.platoon, dict):
            raise ConfigError("platoon", self.platoon, "a table of platoon keys")
        allowed = [f.name for f in dataclasses.fields(PlatoonSpec) if f.name not in _AIRSPACE_SETS]
        for key, value in self.platoon.items():
            if key not in allowed:
                raise ConfigError("platoon." + key, value, "one of the keys " + ", ".join(allowed))
        structure = self._structure()
        sizes = [self.agents[j % len(self.agents)] for j in range(self.platoons)]
        assignments = tuple(structure.assign(sizes, v_d=self.v_d_mps))
        specs = []
        for a in assignments:
            path, start_s = _assignment_path(a)
            try:
                specs.append(PlatoonSpec(agents=a.agents, path=path, name=f"P{a.platoon} {a.zone_name}",
                                         altitude_m=a.altitude_m, v_d_mps=a.v_d, start_s_m=start_s,
                                         **self.platoon))
            except ConfigError as exc:
                raise ConfigError("platoon." + exc.key, exc.given, exc.accepted) from None
        object.__setattr__(self, "_built", (structure, assignments, tuple(specs)))

    def _structure(self):
        raise NotImplementedError

    @property
    def structure(self) -> LayersAirspace | ZonesAirspace:
        """The geometry: a :class:`platoon.airspace.LayersAirspace` or ``ZonesAirspace``."""
        return self._built[0]

    @property
    def assignments(self) -> tuple:
        """Where each platoon flies: a tuple of :class:`platoon.airspace.Assignment`, (P,)."""
        return self._built[1]

    @property
    def platoon_specs(self) -> tuple:
        """The platoons, a tuple of :class:`PlatoonSpec` (P,): ``"P{j} <zone>"`` on its path."""
        return self._built[2]

    def zone_arrays(self) -> ZoneArrays:
        """Per-platoon conformance parameters (:class:`platoon.airspace.ZoneArrays`)."""
        return self.structure.zone_arrays(self.assignments)


@dataclass(frozen=True)
class LayersSpec(AirspaceSpec):
    """``[airspace]`` with ``type = "layers"``: stacked layers, one heading range each (Fig. 3A).

    Attributes
    ----------
    type : str
        ``"layers"``.
    bearings_deg : tuple of float
        Compass bearings of the centres of the layers' heading ranges (deg, clockwise from
        North = +y).
    range_width_deg : float
        Width of each heading range (deg), in (0, 360].
    names : tuple of str or None
        One label per layer; default N, NE, ..., NW for the default bearings, else
        ``"<bearing>deg"``.
    base_altitude_m : float
        Altitude of the first layer (m).
    spacing_m : float
        Vertical distance between consecutive layers (m), and the least distance between any
        two layers' altitudes.
    altitudes_m : tuple of float or None
        Explicit altitudes, one per bearing (m), instead of ``base_altitude_m`` and
        ``spacing_m``.
    lane_spacing_m : float
        Lateral distance between the paths of platoons sharing a layer (m).
    altitude_tolerance_m : float
        An agent farther than this from its layer's altitude has left the layer (m).
    path_length_m : float
        Length of each straight path (m); the paths cross the centre at mid-length (18 km:
        10 minutes at 30 m/s).
    center_m : tuple of float
        Centre of the structure [x, y] (m).

    Every altitude lies within 150-1,220 m (Lowry 2018). The other attributes are those of
    :class:`AirspaceSpec`.
    """

    type: str = "layers"
    bearings_deg: tuple = tuple(45.0 * k for k in range(8))
    range_width_deg: float = 45.0
    names: Any = None
    base_altitude_m: float = 150.0
    spacing_m: float = 150.0
    altitudes_m: Any = None
    lane_spacing_m: float = 300.0
    altitude_tolerance_m: float = 50.0
    path_length_m: float = 18000.0
    center_m: tuple = (0.0, 0.0)

    def __post_init__(self):
        _choice(self, "type", ("layers",))
        _numbers(self, "bearings_deg", unit="deg")
        n = len(self.bearings_deg)
        _number(self, "range_width_deg", low=0, high=360.0, unit="deg")
        if self.names is not None:
            if not isinstance(self.names, (list, tuple)) or len(self.names) != n or not all(
                    isinstance(s, str) for s in self.names):
                raise ConfigError("names", self.names, f"a list of {n} strings (one per bearing)")
            object.__setattr__(self, "names", tuple(self.names))
        _number(self, "spacing_m", low=0, unit="m")
        _number(self, "base_altitude_m", unit="m")
        band = _altitude_band_text()
        if self.altitudes_m is not None:
            _numbers(self, "altitudes_m", length=n, low=ALTITUDE_MIN_M, low_open=False,
                     high=ALTITUDE_MAX_M, unit="m")
        else:
            top = self.base_altitude_m + self.spacing_m * (n - 1)
            if self.base_altitude_m < ALTITUDE_MIN_M or self.base_altitude_m > ALTITUDE_MAX_M:
                raise ConfigError("base_altitude_m", self.base_altitude_m, f"an altitude {band}")
            if top > ALTITUDE_MAX_M:
                raise ConfigError("spacing_m", self.spacing_m,
                                  f"a spacing that keeps the {n} layers {band} (the top layer "
                                  f"would be at {top:g} m)")
        alts = sorted(self._altitudes())
        if any(b - a < self.spacing_m - 1e-9 for a, b in zip(alts, alts[1:])):
            raise ConfigError("altitudes_m", self.altitudes_m,
                              f"altitudes at least spacing_m = {self.spacing_m:g} m apart")
        for key in ("lane_spacing_m", "altitude_tolerance_m", "path_length_m"):
            _number(self, key, low=0, unit="m")
        _point(self, "center_m")
        super().__post_init__()

    def _altitudes(self):
        if self.altitudes_m is not None:
            return list(self.altitudes_m)
        return [self.base_altitude_m + self.spacing_m * k for k in range(len(self.bearings_deg))]

    def _structure(self):
        default = self.bearings_deg == tuple(45.0 * k for k in range(8))
        names = self.names or (LAYER_NAMES if default else tuple(f"{b:g}deg" for b in self.bearings_deg))
        w = self.range_width_deg
        layers = tuple(Layer(str(name), float(alt), math.radians(b - w / 2), math.radians(w))
                       for name, alt, b in zip(names, self._altitudes(), self.bearings_deg))
        return LayersAirspace(layers=layers, lane_spacing_m=self.lane_spacing_m,
                              altitude_tolerance_m=self.altitude_tolerance_m,
                              path_length_m=self.path_length_m, center=self.center_m)


@dataclass(frozen=True)
class ZonesSpec(AirspaceSpec):
    """``[airspace]`` with ``type = "zones"``: rings joined by radial zones (Fig. 3B).

    Attributes
    ----------
    type : str
        ``"zones"``.
    ring_radii_m : tuple of float
        Radii of the rings' centre lines (m), at least ``ring_width_m`` apart.
    ring_width_m : float
        Radial width of every ring (m).
    ring_altitudes_m : tuple of float or None
        One altitude per ring (m); default 300 m each.
    first_ring_clockwise : bool
        Direction of the first ring; the rings then alternate.
    radial_angles_deg : tuple of float
        Directions of the radials from the centre (deg, from +x counter-clockwise).
    radial_width_m : float
        Lateral width of every radial (m).
    radial_inner_m, radial_outer_m : float
        Extent of the radials from the centre (m); 0.5-19 km by default (10 minutes at
        30 m/s end to end).
    radial_altitude_m : float
        Altitude of the radials (m), at least 150 m from every ring's (they cross).
    first_radial_inbound : bool
        Direction of the first radial; the radials then alternate.
    center_m : tuple of float
        Centre of the city [x, y] (m).
    ring_platoons : int or None
        How many platoons fly the rings (the others the radials); default two thirds.

    Every altitude lies within 150-1,220 m (Lowry 2018). The other attributes are those of
    :class:`AirspaceSpec`.
    """

    type: str = "zones"
    ring_radii_m: tuple = (1500.0, 3000.0, 4500.0)
    ring_width_m: float = 300.0
    ring_altitudes_m: Any = None
    first_ring_clockwise: bool = False
    radial_angles_deg: tuple = tuple(22.5 + 45.0 * k for k in range(8))
    radial_width_m: float = 300.0
    radial_inner_m: float = 500.0
    radial_outer_m: float = 19000.0
    radial_altitude_m: float = 450.0
    first_radial_inbound: bool = False
    center_m: tuple = (0.0, 0.0)
    ring_platoons: Any = None

    #: Default altitude of every ring (m).
    RING_ALTITUDE_M = 300.0
    #: Vertical separation between a radial and the rings it crosses (m), Lowry 2018.
    VERTICAL_SEPARATION_M = 150.0

    def __post_init__(self):
        _choice(self, "type", ("zones",))
        _numbers(self, "ring_radii_m", low=0, unit="m")
        _number(self, "ring_width_m", low=0, unit="m")
        radii = sorted(self.ring_radii_m)
        if any(b - a < self.ring_width_m for a, b in zip(radii, radii[1:])):
            raise ConfigError("ring_radii_m", self.ring_radii_m,
                              f"radii at least ring_width_m = {self.ring_width_m:g} m apart "
                              "(the rings overlap)")
        if self.ring_altitudes_m is not None:
            _numbers(self, "ring_altitudes_m", length=len(self.ring_radii_m), low=ALTITUDE_MIN_M,
                     low_open=False, high=ALTITUDE_MAX_M, unit="m")
        _boolean(self, "first_ring_clockwise")
        _numbers(self, "radial_angles_deg", unit="deg", empty=True)
        _number(self, "radial_width_m", low=0, unit="m")
        _number(self, "radial_inner_m", low=0, low_open=False, unit="m")
        _number(self, "radial_outer_m", low=self.radial_inner_m, unit="m")
        _number(self, "radial_altitude_m", low=ALTITUDE_MIN_M, low_open=False, high=ALTITUDE_MAX_M,
                unit="m")
        _boolean(self, "first_radial_inbound")
        if self.radial_angles_deg and any(abs(self.radial_altitude_m - a) < self.VERTICAL_SEPARATION_M
                                          for a in self._ring_altitudes()):
            raise ConfigError("radial_altitude_m", self.radial_altitude_m,
                              f"an altitude at least {self.VERTICAL_SEPARATION_M:g} m from every "
                              f"ring altitude {list(self._ring_altitudes())} (radials cross the rings)")
        _point(self, "center_m")
        if self.ring_platoons is not None:
            _integer(self, "ring_platoons", low=0)
        super().__post_init__()

    def _ring_altitudes(self):
        if self.ring_altitudes_m is not None:
            return self.ring_altitudes_m
        return (self.RING_ALTITUDE_M,) * len(self.ring_radii_m)

    def _structure(self):
        cw0, in0 = self.first_ring_clockwise, self.first_radial_inbound
        rings = tuple(Ring(r, self.ring_width_m, cw0 ^ (k % 2 == 1), a)
                      for k, (r, a) in enumerate(zip(self.ring_radii_m, self._ring_altitudes())))
        radials = tuple(Radial(math.radians(a), in0 ^ (k % 2 == 1), self.radial_width_m,
                               self.radial_inner_m, self.radial_outer_m, self.radial_altitude_m)
                        for k, a in enumerate(self.radial_angles_deg))
        return ZonesAirspace(rings=rings, radials=radials, center=self.center_m,
                             ring_platoons=self.ring_platoons)


@dataclass(frozen=True)
class MetroSpec(AirspaceSpec):
    """``[airspace]`` with ``type = "metro"``: Zones tiles and metro-wide Layers over a city.

    See :class:`platoon.airspace.MetroAirspace` for the layout and why its nominal traffic
    keeps Lowry's separation (for flights no longer than ``path_length_m``).

    Attributes
    ----------
    type : str
        ``"metro"``.
    area_m : float
        Side of the square metropolitan area (m); Lowry's 100 km by default.
    tiles : int
        Tiles per side.
    zones_tiles : tuple of int
        Flat indices (row-major from the south-west corner, ``0 .. tiles^2 - 1``) of the tiles
        flown with a Zones structure; may be empty (Layers only).
    zones_platoons : int
        Platoons per zones tile (at most a fifth of all platoons fly the zones).
    bearings_deg, range_width_deg, base_altitude_m, spacing_m, altitude_tolerance_m :
        The layers, as in :class:`LayersSpec` (deg, deg, m, m, m).
    lane_spacing_m : float
        Lateral distance between two lanes of a layer (m), above Lowry's 50 m.
    trail_spacing_m : float
        Distance between the starts of two platoons of one lane (m): a 10-agent platoon 50 m
        apart is 450 m long, so 750 m leaves Lowry's 300 m in trail.
    path_length_m : float
        Length of each layer path (m); 18 km is 10 minutes at 30 m/s.
    margin_m : float
        Least distance between layer paths and zones tiles, and between a zones structure and
        its tile's edge (m).
    ring_radii_m, ring_width_m, radial_width_m, radial_inner_m, radial_altitude_m :
        Each zones tile's structure, as in :class:`ZonesSpec`; its radials reach
        ``tile / 2 - margin_m``.
    center_m : tuple of float
        Centre of the area [x, y] (m).
    """

    type: str = "metro"
    area_m: float = 100000.0
    tiles: int = 4
    zones_tiles: tuple = (5, 10)
    zones_platoons: int = 24
    bearings_deg: tuple = tuple(45.0 * k for k in range(8))
    range_width_deg: float = 45.0
    base_altitude_m: float = 150.0
    spacing_m: float = 150.0
    altitude_tolerance_m: float = 50.0
    lane_spacing_m: float = 150.0
    trail_spacing_m: float = 750.0
    path_length_m: float = 18000.0
    margin_m: float = 1000.0
    ring_radii_m: tuple = (1500.0, 3000.0, 4500.0)
    ring_width_m: float = 300.0
    radial_width_m: float = 300.0
    radial_inner_m: float = 500.0
    radial_altitude_m: float = 450.0
    center_m: tuple = (0.0, 0.0)

    def __post_init__(self):
        _choice(self, "type", ("metro",))
        _integer(self, "platoons", low=1)  # before the capacity check counts with it
        for key in ("area_m", "lane_spacing_m", "trail_spacing_m", "path_length_m", "margin_m"):
            _number(self, key, low=0, unit="m")
        _integer(self, "tiles", low=1, high=100)
        _integer(self, "zones_platoons", low=0)
        if not isinstance(self.zones_tiles, (list, tuple)) or not all(
                isinstance(t, int) and not isinstance(t, bool) and 0 <= t < self.tiles**2
                for t in self.zones_tiles) or len(set(self.zones_tiles)) != len(self.zones_tiles):
            raise ConfigError("zones_tiles", self.zones_tiles,
                              f"a list of distinct tile indices 0..{self.tiles**2 - 1}")
        object.__setattr__(self, "zones_tiles", tuple(self.zones_tiles))
        if self.path_length_m > self.area_m:
            raise ConfigError("path_length_m", self.path_length_m,
                              f"a length up to area_m = {self.area_m:g} m")
        _point(self, "center_m")
        structure = self._structure()
        need = [len(range(k, self.platoons - self._zone_platoons(), len(self.bearings_deg)))
                for k in range(len(self.bearings_deg))]
        for k, cap in enumerate(structure.capacity()):
            if need[k] > cap:
                raise ConfigError("platoons", self.platoons,
                                  f"at most about {cap * len(self.bearings_deg) + self._zone_platoons()} "
                                  f"platoons in this metro layout (layer {k} holds {cap}); raise "
                                  "area_m or lower lane_spacing_m / trail_spacing_m")
        object.__setattr__(self, "_metro", structure)
        super().__post_init__()

    def _zone_platoons(self) -> int:
        return min(self.zones_platoons * len(self.zones_tiles), self.platoons // 5)

    def _structure(self):
        metro = getattr(self, "_metro", None)
        if metro is not None:
            return metro
        layers = LayersSpec(platoons=1, agents=(1,), bearings_deg=self.bearings_deg,
                            range_width_deg=self.range_width_deg, base_altitude_m=self.base_altitude_m,
                            spacing_m=self.spacing_m, altitude_tolerance_m=self.altitude_tolerance_m,
                            lane_spacing_m=self.lane_spacing_m, path_length_m=self.path_length_m,
                            center_m=self.center_m).structure
        w = self.area_m / self.tiles
        outer = 0.5 * w - self.margin_m
        zones = []
        c = [(k + 0.5) * w - 0.5 * self.area_m for k in range(self.tiles)]
        for t in self.zones_tiles:
            row, col = divmod(t, self.tiles)
            center = (float(self.center_m[0] + c[col]), float(self.center_m[1] + c[row]))
            try:
                spec = ZonesSpec(platoons=1, agents=(1,), ring_radii_m=self.ring_radii_m,
                                 ring_width_m=self.ring_width_m, radial_width_m=self.radial_width_m,
                                 radial_inner_m=self.radial_inner_m, radial_outer_m=outer,
                                 radial_altitude_m=self.radial_altitude_m, center_m=center)
            except ConfigError as exc:
                raise ConfigError(exc.key, exc.given, exc.accepted + " (in each zones tile of "
                                  f"{w:g} m, margin {self.margin_m:g} m)") from None
            zones.append(spec.structure)
        return MetroAirspace(layers=layers, zones=tuple(zones), zone_tiles=self.zones_tiles,
                             area_m=self.area_m, tiles=self.tiles, lane_spacing_m=self.lane_spacing_m,
                             trail_spacing_m=self.trail_spacing_m, path_length_m=self.path_length_m,
                             margin_m=self.margin_m, center=self.center_m,
                             zone_platoons=self._zone_platoons())


def _assignment_path(assignment):
    """The :class:`PathSpec` and start arclength (m, or None) of an airspace assignment."""
    kind, par = assignment.path
    if kind == "straight":
        return PathSpec(type="straight", start_m=par["start"],
                        heading_deg=math.degrees(par["heading"]), length_m=par["length"]), None
    # platoon.paths.Circle starts at angle 0 and runs anti-clockwise (clockwise if asked):
    # the leader's start arclength puts it at the angle ``phase``.
    sign = -1.0 if par["clockwise"] else 1.0
    circumference = 2 * math.pi * par["radius"]
    start_s = float((sign * par["phase"] * par["radius"]) % circumference)
    return PathSpec(type="circle", center_m=par["center"], radius_m=par["radius"],
                    clockwise=par["clockwise"]), start_s


def parse_airspace(table: dict, *, where: str = "<dict>",
                   overridden: Collection[str] = frozenset()) -> AirspaceSpec:
    """Validate an ``[airspace]`` table into a :class:`LayersSpec` or :class:`ZonesSpec`.

    Parameters
    ----------
    table : dict
        The table: ``type`` (``"layers"`` or ``"zones"``), the keys of :class:`AirspaceSpec`
        and those of the type's spec.
    where : str
        Name of the source used in error messages (the file name).
    overridden : set of str
        Dotted keys set on the command line (their errors name ``--set``).

    Returns
    -------
    AirspaceSpec
        With its geometry, assignments and platoons built.

    Raises
    ------
    ConfigError
        Naming ``airspace.<key>``, what was given and what is accepted.

    Examples
    --------
    >>> spec = parse_airspace({"type": "zones", "platoons": 3, "agents": [4]})
    >>> [p.name for p in spec.platoon_specs]
    ['P0 ring 0 (ccw)', 'P1 ring 1 (cw)', 'P2 radial 0 (outbound)']
    """
    if not isinstance(table, dict):
        raise ConfigError("airspace", table, "a table", where)
    kind = table.get("type")
    classes = {"layers": LayersSpec, "zones": ZonesSpec, "metro": MetroSpec}
    if kind not in classes:
        raise ConfigError("airspace.type", kind, " or ".join(repr(t) for t in AIRSPACE_TYPES),
                          _where(where, "airspace.type", overridden))
    return _table(classes[kind], table, where, "airspace.", overridden)


# ---------------------------------------------------------------------------------------------
# parsing
# ---------------------------------------------------------------------------------------------


def _table(cls, table, where, prefix, overridden=frozenset(), extra=None):
    """Construct ``cls`` from a TOML table, naming ``where`` and ``prefix + key`` on errors."""
    if not isinstance(table, dict):
        raise ConfigError(prefix.rstrip("."), table, f"a table of {cls.__name__} keys", where)
    names = [f.name for f in dataclasses.fields(cls) if f.name not in ("source",)]
    kwargs = {}
    for key, value in table.items():
        if key not in names:
            raise ConfigError(
                prefix + key, value, "one of the keys " + ", ".join(names), _where(where, prefix + key, overridden)
            )
        kwargs[key] = value
    if extra:
        kwargs.update(extra)
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        full = prefix + exc.key
        raise ConfigError(full, exc.given, exc.accepted, _where(where, full, overridden)) from None


def _where(where, key, overridden):
    return f"{where} (--set {key})" if key in overridden else where


def _platoons(platoons_raw, where, overridden):
    """The :class:`PlatoonSpec` of the ``[[platoons]]`` tables (one default platoon if none)."""
    if platoons_raw is None:
        platoons_raw = [{}]
    if not isinstance(platoons_raw, list) or not platoons_raw:
        raise ConfigError("platoons", platoons_raw, "one or more [[platoons]] tables", where)
    platoons = []
    for k, p in enumerate(platoons_raw):
        prefix = f"platoons[{k}]."
        if not isinstance(p, dict):
            raise ConfigError(prefix[:-1], p, "a table", where)
        p = dict(p)
        path = _table(PathSpec, p.pop("path", {}), where, prefix + "path.", overridden)
        allowed_path = _PATH_KEYS[path.type] + ("type",)
        for key in (p_raw := (platoons_raw[k].get("path") or {})):
            if key not in allowed_path:
                raise ConfigError(prefix + "path." + key, p_raw[key],
                                  f"for a {path.type} path one of the keys " + ", ".join(allowed_path),
                                  where)
        platoons.append(_table(PlatoonSpec, p, where, prefix, overridden, extra={"path": path}))
    return platoons


def scenario_from_dict(d: dict, *, where: str = "<dict>", overridden=frozenset()) -> ScenarioConfig:
    """Validate a scenario given as a dict of TOML tables.

    Parameters
    ----------
    d : dict
        Parsed TOML (top-level keys and tables as in the module docstring).
    where : str
        Name of the source used in error messages (the file name).
    overridden : set of str
        Dotted keys set on the command line (their errors name ``--set``).

    Returns
    -------
    ScenarioConfig

    Raises
    ------
    ConfigError
        For an unknown key, a wrong type or an impossible value.
    """
    if not isinstance(d, dict):
        raise TypeError(f"scenario must be a dict of TOML tables, got {type(d).__name__}")
    d = dict(d)
    allowed = {f.name for f in dataclasses.fields(ScenarioConfig)} - {"source"}
    for key in d:
        if key not in allowed:
            raise ConfigError(key, d[key], "one of the keys " + ", ".join(sorted(allowed)),
                              _where(where, key, overridden))
    kw = {}
    for name, cls in (("guidance", GuidanceConfig), ("sensors", SensorConfig),
                      ("estimator", EstimatorConfig), ("limits", LimitsConfig),
                      ("recording", RecordingConfig)):
        if name in d:
            kw[name] = _table(cls, d[name], where, name + ".", overridden)
    airspace = d.get("airspace")
    platoons_raw = d.get("platoons")
    platoons = []
    if airspace is not None:
        if platoons_raw:
            raise ConfigError("platoons", "[[platoons]] with [airspace]",
                              "either [airspace] or [[platoons]], not both", where)
        airspace = parse_airspace(airspace, where=where, overridden=overridden)
        platoons = list(airspace.platoon_specs)
    else:
        platoons = _platoons(platoons_raw, where, overridden)
    kw["platoons"] = tuple(platoons)
    events = d.get("events", [])
    if not isinstance(events, list):
        raise ConfigError("events", events, "a list of [[events]] tables", where)
    kw["events"] = tuple(_table(EventSpec, e, where, f"events[{k}].", overridden) for k, e in enumerate(events))
    for key in ("name", "description", "duration_s", "dt_s", "seed", "collision_distance_m",
                "truth_integrator", "random_streams"):
        if key in d:
            kw[key] = d[key]
    kw["airspace"] = airspace
    kw["source"] = where
    try:
        return ScenarioConfig(**kw)
    except ConfigError as exc:
        raise ConfigError(exc.key, exc.given, exc.accepted, _where(where, exc.key, overridden)) from None


def shipped_scenarios() -> list:
    """Names of the shipped scenario files (``platoon/scenarios/*.toml``)."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def _resolve(name_or_path) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise ConfigError.about(str(p), "scenario file does not exist (expected a .toml file)", str(p))
        return p
    cand = SCENARIO_DIR / f"{name_or_path}.toml"
    if not cand.is_file():
        raise ConfigError.about(
            "scenario", f"unknown scenario {str(name_or_path)!r}; expected a .toml file or one of "
            + ", ".join(shipped_scenarios()), str(name_or_path))
    return cand


def parse_overrides(items) -> dict:
    """Parse ``key=value`` strings of ``--set`` into a dict.

    Values are read as TOML values (``3``, ``2.5``, ``true``, ``[1, 2]``, ``"x"``); anything
    that is not a TOML value is taken as a string (``upstream``).

    Parameters
    ----------
    items : iterable of str

    Returns
    -------
    dict
        Dotted key -> value.
    """
    out = {}
    for item in items or ():
        if not isinstance(item, str) or "=" not in item:
            raise ConfigError.about("--set", f"expected KEY=VALUE (e.g. guidance.velocity=upstream), got {item!r}", item)
        key, _, text = item.partition("=")
        key = key.strip()
        if not key:
            raise ConfigError.about("--set", f"expected KEY=VALUE with a non-empty key, got {item!r}", item)
        out[key] = _parse_value(text.strip())
    return out


def _parse_value(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _apply_overrides(d: dict, overrides: dict, where: str) -> set:
    done = set()
    for key, value in overrides.items():
        if isinstance(value, str) and key not in ("name", "description"):
            value = _parse_value(value) if value not in ("never", "off", "path") else value
        parts = key.replace("[", ".").replace("]", "").split(".")
        target = d
        canonical = []
        for k, part in enumerate(parts[:-1]):
            if part in ("platoons", "events"):
                lst = target.setdefault(part, [{}] if part == "platoons" else [])
                nxt = parts[k + 1] if k + 1 < len(parts) else None
                if nxt is not None and nxt.isdigit():
                    idx = int(nxt)
                    if idx >= len(lst):
                        raise ConfigError(key, value, f"an index < {len(lst)} for {part}", f"{where} (--set)")
                    rest = parts[k + 2:]
                    _set_in(lst[idx], rest, value, key, where)
                    done.add(f"{part}[{idx}]." + ".".join(rest))
                else:
                    rest = parts[k + 1:]
                    for idx, item in enumerate(lst):
                        _set_in(item, rest, value, key, where)
                        done.add(f"{part}[{idx}]." + ".".join(rest))
                break
            canonical.append(part)
            nxt_t = target.setdefault(part, {})
            if not isinstance(nxt_t, dict):
                raise ConfigError(key, value, f"{part!r} is not a table", f"{where} (--set)")
            target = nxt_t
        else:
            target[parts[-1]] = value
            done.add(key)
    return done


def _set_in(table, parts, value, key, where):
    if not parts:
        raise ConfigError(key, value, "a key inside the table, e.g. platoons.agents=5", f"{where} (--set)")
    for part in parts[:-1]:
        table = table.setdefault(part, {})
        if not isinstance(table, dict):
            raise ConfigError(key, value, f"{part!r} is not a table", f"{where} (--set)")
    table[parts[-1]] = value


def load_scenario(name_or_path, overrides: dict | None = None) -> ScenarioConfig:
    """Load a shipped scenario by name or a TOML file, with optional overrides.

    Parameters
    ----------
    name_or_path : str or pathlib.Path
        A shipped name (``figure8``, ``gps-gap``, ...; see :func:`shipped_scenarios`) or a path.
    overrides : dict, optional
        Dotted key -> value, e.g. ``{"guidance.velocity": "upstream", "platoons.agents": 5}``
        (``platoons.KEY`` sets every platoon, ``platoons.0.KEY`` one). String values are read
        as TOML values, so ``"3"`` is the integer 3.

    Returns
    -------
    ScenarioConfig

    Raises
    ------
    ConfigError
        Naming the file, the key, the given value and what is accepted.
    """
    path = _resolve(name_or_path)
    where = path.name
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError.about(where, f"cannot read the scenario file as UTF-8 text ({exc})") from None
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError.about(where, f"not valid TOML: {exc}") from None
    overridden = _apply_overrides(d, dict(overrides or {}), where) if overrides else set()
    d.setdefault("name", path.stem)
    return scenario_from_dict(d, where=where, overridden=overridden)


def with_overrides(config: ScenarioConfig, overrides: dict) -> ScenarioConfig:
    """A copy of a scenario with dotted-key overrides applied and validated again.

    Parameters
    ----------
    config : ScenarioConfig
    overrides : dict
        Dotted key -> value, as for :func:`load_scenario`.

    Returns
    -------
    ScenarioConfig
    """
    d = config.to_dict()
    overridden = _apply_overrides(d, dict(overrides), config.source)
    return scenario_from_dict(d, where=config.source, overridden=overridden)
