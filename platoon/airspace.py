"""Airspace structures of SPEC section 7: Layers and Zones (Metropolis, Sunil et al. 2015).

An airspace does three things:

* it *describes* its geometry (altitude layers with their heading ranges; rings and radial
  zones with their radii, widths, directions and altitudes);
* it *assigns* platoons a path and an altitude (:meth:`LayersAirspace.assign`,
  :meth:`ZonesAirspace.assign`);
* it *checks conformance* of agent states, vectorized over any number of agents
  (:func:`conformance`), which :class:`platoon.monitors.ConformanceMonitor` calls every step.

Heading convention
------------------
The toolkit's heading ``psi`` is measured from +x, counter-clockwise (SPEC section 1). The
paper's Layers table (Fig. 3A: North -22.5..22.5 deg, Northeast 22.5..67.5 deg, ...) uses
compass bearings. The toolkit takes +y as North and +x as East, so

    bearing = 90 deg - psi        (wrapped to (-180, 180] deg)

(:func:`compass_bearing`): ``psi = 0`` (flying +x) is the East layer, ``psi = 90 deg`` the North
layer. Everything here is in radians and metres.

This module is geometry only: it does not know the scenario file format. The ``[airspace]``
table of a scenario (its keys, defaults, degrees and error messages) is parsed once, by
:func:`platoon.config.parse_airspace`, into a frozen :class:`platoon.config.AirspaceSpec` that
holds the structure built here, its assignments and the platoons.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from analysis.angles import wrap_angle

__all__ = [
    "ConformanceCheck",
    "compass_bearing",
    "heading_from_bearing",
    "Layer",
    "LayersAirspace",
    "Ring",
    "Radial",
    "ZonesAirspace",
    "MetroAirspace",
    "Assignment",
    "ZoneArrays",
    "conformance",
    "LAYER_NAMES",
    "ALTITUDE_MIN_M",
    "ALTITUDE_MAX_M",
    "CHECKS",
    "KIND_LAYER",
    "KIND_RING",
    "KIND_RADIAL",
]

#: Names of the eight default layers, by compass bearing of their centre (0, 45, ..., 315 deg).
LAYER_NAMES = ("N", "NE", "E", "SE", "S", "SW", "W", "NW")
#: Zone kind codes of :class:`ZoneArrays`.
KIND_LAYER, KIND_RING, KIND_RADIAL = 0, 1, 2

#: Altitude band of urban air mobility (Lowry 2018, SPEC section 7), m.
ALTITUDE_MIN_M, ALTITUDE_MAX_M = 150.0, 1220.0


def compass_bearing(psi: ArrayLike) -> np.ndarray:
    """Compass bearing of a heading: ``bearing = pi/2 - psi`` wrapped to (-pi, pi].

    Parameters
    ----------
    psi : float or array_like
        Heading from +x, counter-clockwise (rad), any shape.

    Returns
    -------
    numpy.ndarray
        Bearing from North (+y), clockwise (rad), same shape.

    Examples
    --------
    >>> float(np.degrees(compass_bearing(0.0)))      # flying +x is flying East
    90.0
    """
    return wrap_angle(np.pi / 2 - np.asarray(psi, dtype=float))


def heading_from_bearing(bearing: ArrayLike) -> np.ndarray:
    """Inverse of :func:`compass_bearing`: ``psi = pi/2 - bearing`` wrapped to (-pi, pi].

    Parameters
    ----------
    bearing : float or array_like
        Compass bearing from North (+y), clockwise (rad), any shape.

    Returns
    -------
    numpy.ndarray
        Heading from +x, counter-clockwise (rad), same shape.
    """
    return wrap_angle(np.pi / 2 - np.asarray(bearing, dtype=float))


# ---------------------------------------------------------------------------------------------
# Layers
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Layer:
    """One horizontal layer admitting one heading range.

    Attributes
    ----------
    name : str
        Label, e.g. ``"NE"``.
    altitude_m : float
        Flight altitude of the layer (m).
    bearing_min_rad : float
        Lower end of the admitted compass-bearing range (rad, clockwise from North).
    bearing_width_rad : float
        Width of the range (rad), in (0, 2 pi]; the range is
        ``[bearing_min_rad, bearing_min_rad + bearing_width_rad]`` modulo 2 pi.
    """

    name: str
    altitude_m: float
    bearing_min_rad: float
    bearing_width_rad: float

    @property
    def bearing_center_rad(self) -> float:
        """Compass bearing of the middle of the range (rad)."""
        return float(wrap_angle(self.bearing_min_rad + 0.5 * self.bearing_width_rad))

    @property
    def heading_rad(self) -> float:
        """Heading ``psi`` (rad, from +x counter-clockwise) of the middle of the range."""
        return float(heading_from_bearing(self.bearing_center_rad))

    def admits(self, psi: ArrayLike) -> np.ndarray:
        """Whether headings lie in the layer's range.

        Parameters
        ----------
        psi : array_like
            Headings (rad, from +x counter-clockwise), any shape.

        Returns
        -------
        numpy.ndarray of bool
            Same shape.
        """
        offset = np.mod(compass_bearing(psi) - self.bearing_min_rad, 2 * np.pi)
        return offset <= self.bearing_width_rad


@dataclass(frozen=True)
class LayersAirspace:
    """Stacked altitude layers, each admitting one heading range (SPEC section 7, Fig. 3A).

    Attributes
    ----------
    layers : tuple of Layer
        The layers, in any order (altitudes distinct, at least ``vertical_separation_m``
        apart, inside 150-1,220 m).
    lane_spacing_m : float
        Lateral distance between the paths of platoons sharing a layer (m).
    altitude_tolerance_m : float
        An agent farther than this from its layer's altitude has left the layer (m).
    path_length_m : float
        Length of each assigned straight path (m); the paths cross the centre at mid-length.
    center : tuple of float
        Centre of the structure ``(x, y)`` (m).
    """

    layers: tuple
    lane_spacing_m: float
    altitude_tolerance_m: float
    path_length_m: float
    center: tuple = (0.0, 0.0)

    def assign(self, agents: Sequence[int], *, v_d: float = 30.0) -> list[Assignment]:
        """Assign platoons to layers, one per layer in turn, on straight paths.

        Platoon ``j`` flies layer ``j mod len(layers)`` at the layer's altitude, on a straight
        path with the heading of the middle of the layer's range, crossing near the centre of
        the structure at mid-length. Platoons sharing a layer fly parallel lanes
        ``lane_spacing_m`` apart, centred on the centre.

        Parameters
        ----------
        agents : sequence of int
            Number of agents of each platoon, shape (P,).
        v_d : float
            Desired speed (m/s), recorded in each assignment.

        Returns
        -------
        list of Assignment
        """
        agents = _check_agents(agents)
        n_layers = len(self.layers)
        per_layer = [list(range(j, len(agents), n_layers)) for j in range(n_layers)]
        out = [None] * len(agents)
        cx, cy = self.center
        for k, members in enumerate(per_layer):
            layer = self.layers[k]
            psi = layer.heading_rad
            d = np.array([math.cos(psi), math.sin(psi)])
            normal = np.array([-d[1], d[0]])
            for slot, j in enumerate(members):
                offset = self.lane_spacing_m * (slot - (len(members) - 1) / 2)
                start = np.array([cx, cy]) + offset * normal - 0.5 * self.path_length_m * d
                out[j] = Assignment(
                    platoon=j, agents=agents[j], kind="layer", zone=k, zone_name=layer.name,
                    altitude_m=layer.altitude_m, v_d=float(v_d),
                    path=("straight", {"start": (float(start[0]), float(start[1])),
                                       "heading": float(psi), "length": self.path_length_m}),
                )
        return out

    def zone_arrays(self, assignments: Sequence[Assignment]) -> ZoneArrays:
        """Per-platoon conformance parameters of assigned platoons (see :class:`ZoneArrays`).

        Parameters
        ----------
        assignments : sequence of Assignment
            From :meth:`assign`, shape (P,).

        Returns
        -------
        ZoneArrays
        """
        p = len(assignments)
        za = ZoneArrays.empty(p)
        for j, a in enumerate(assignments):
            layer = self.layers[a.zone]
            za.kind[j] = KIND_LAYER
            za.altitude[j] = layer.altitude_m
            za.altitude_tol[j] = self.altitude_tolerance_m
            za.bearing_min[j] = layer.bearing_min_rad
            za.bearing_width[j] = layer.bearing_width_rad
            za.names.append(f"layer {layer.name}")
        return za


# ---------------------------------------------------------------------------------------------
# Zones
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Ring:
    """A circular zone around the centre.

    Attributes
    ----------
    radius_m : float
        Radius of the zone's centre line (m).
    width_m : float
        Radial width of the zone (m); an agent with ``|r - radius_m| > width_m / 2`` has left it.
    clockwise : bool
        Direction of flight (seen from above, +z up).
    altitude_m : float
        Flight altitude (m).
    """

    radius_m: float
    width_m: float
    clockwise: bool
    altitude_m: float


@dataclass(frozen=True)
class Radial:
    """A straight radial zone joining the rings.

    Attributes
    ----------
    angle_rad : float
        Direction of the zone from the centre (rad, from +x counter-clockwise).
    inbound : bool
        Direction of flight: towards the centre (True) or away from it.
    width_m : float
        Lateral width (m); an agent farther than ``width_m / 2`` from the axis has left it.
    r_inner_m : float
        Inner end, distance from the centre (m).
    r_outer_m : float
        Outer end, distance from the centre (m).
    altitude_m : float
        Flight altitude (m).
    """

    angle_rad: float
    inbound: bool
    width_m: float
    r_inner_m: float
    r_outer_m: float
    altitude_m: float


@dataclass(frozen=True)
class ZonesAirspace:
    """Concentric rings and radial zones, flown in alternating directions (Fig. 3B).

    The rings are flown alternately clockwise and anti-clockwise, the radial zones that join
    them alternately inbound and outbound (SPEC section 7).

    Attributes
    ----------
    rings : tuple of Ring
    radials : tuple of Radial
    center : tuple of float
        ``(x, y)`` of the city centre (m).
    ring_platoons : int or None
        How many platoons :meth:`assign` puts on rings (the rest go on radials); default
        two thirds, rounded.
    """

    rings: tuple
    radials: tuple
    center: tuple = (0.0, 0.0)
    ring_platoons: int | None = None

    def assign(self, agents: Sequence[int], *, v_d: float = 30.0) -> list[Assignment]:
        """Assign platoons to rings (circle paths) and radials (straight paths).

        The first ``ring_platoons`` platoons go round the rings in turn, spread evenly in angle
        over each ring (staggered from ring to ring); the others fly the radials in turn,
        inbound ones from the outer end, outbound ones from the inner end.

        Parameters
        ----------
        agents : sequence of int
            Number of agents of each platoon, shape (P,).
        v_d : float
            Desired speed (m/s), recorded in each assignment.

        Returns
        -------
        list of Assignment
        """
        agents = _check_agents(agents)
        p = len(agents)
        n_ring = self.ring_platoons if self.ring_platoons is not None else round(2 * p / 3)
        if not self.radials:
            n_ring = p
        if not self.rings:
            n_ring = 0
        n_ring = min(n_ring, p)
        cx, cy = self.center
        out = []
        ring_of = {}
        for k in range(len(self.rings)):
            members = list(range(k, n_ring, len(self.rings)))
            for slot, j in enumerate(members):
                ring_of[j] = (k, slot, len(members))
        for j in range(p):
            if j < n_ring:
                k, slot, m = ring_of[j]
                ring = self.rings[k]
                phase = float(wrap_angle(2 * math.pi * slot / m + math.pi / 4 * k))
                out.append(Assignment(
                    platoon=j, agents=agents[j], kind="ring", zone=k,
                    zone_name=f"ring {k} ({'cw' if ring.clockwise else 'ccw'})",
                    altitude_m=ring.altitude_m, v_d=float(v_d),
                    path=("circle", {"center": (float(cx), float(cy)), "radius": ring.radius_m,
                                     "clockwise": ring.clockwise, "phase": phase}),
                ))
            else:
                k = (j - n_ring) % len(self.radials)
                rad = self.radials[k]
                u = np.array([math.cos(rad.angle_rad), math.sin(rad.angle_rad)])
                r0 = rad.r_outer_m if rad.inbound else rad.r_inner_m
                start = np.array([cx, cy]) + r0 * u
                psi = rad.angle_rad + (math.pi if rad.inbound else 0.0)
                out.append(Assignment(
                    platoon=j, agents=agents[j], kind="radial", zone=k,
                    zone_name=f"radial {k} ({'in' if rad.inbound else 'out'}bound)",
                    altitude_m=rad.altitude_m, v_d=float(v_d),
                    path=("straight", {"start": (float(start[0]), float(start[1])),
                                       "heading": float(wrap_angle(psi)),
                                       "length": float(rad.r_outer_m - rad.r_inner_m)}),
                ))
        return out

    def zone_arrays(self, assignments: Sequence[Assignment]) -> ZoneArrays:
        """Per-platoon conformance parameters of assigned platoons (see :class:`ZoneArrays`).

        Parameters
        ----------
        assignments : sequence of Assignment
            From :meth:`assign`, shape (P,).

        Returns
        -------
        ZoneArrays
        """
        za = ZoneArrays.empty(len(assignments))
        for j, a in enumerate(assignments):
            za.center[j] = self.center
            za.altitude_tol[j] = 50.0
            if a.kind == "ring":
                ring = self.rings[a.zone]
                za.kind[j] = KIND_RING
                za.altitude[j] = ring.altitude_m
                za.radius[j] = ring.radius_m
                za.half_width[j] = ring.width_m / 2
                za.sense[j] = -1.0 if ring.clockwise else 1.0
            else:
                rad = self.radials[a.zone]
                za.kind[j] = KIND_RADIAL
                za.altitude[j] = rad.altitude_m
                za.axis[j] = (math.cos(rad.angle_rad), math.sin(rad.angle_rad))
                za.r_inner[j] = rad.r_inner_m
                za.r_outer[j] = rad.r_outer_m
                za.half_width[j] = rad.width_m / 2
                za.sense[j] = -1.0 if rad.inbound else 1.0
            za.names.append(a.zone_name)
        return za


# ---------------------------------------------------------------------------------------------
# Assignments and vectorized conformance
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Assignment:
    """Where a platoon flies in an airspace.

    Attributes
    ----------
    platoon : int
        Index of the platoon.
    agents : int
        Number of agents.
    kind : str
        ``"layer"``, ``"ring"`` or ``"radial"``.
    zone : int
        Index of the layer, ring or radial in its airspace.
    zone_name : str
        Label, e.g. ``"ring 1 (cw)"``.
    altitude_m : float
        Flight altitude (m).
    v_d : float
        Desired speed (m/s).
    path : tuple
        ``(kind, parameters)``: ``("straight", {start (m, m), heading (rad), length (m)})`` or
        ``("circle", {center (m, m), radius (m), clockwise, phase (rad, angle of the leader's
        start seen from the centre, from +x)})``.
    """

    platoon: int
    agents: int
    kind: str
    zone: int
    zone_name: str
    altitude_m: float
    v_d: float
    path: tuple


@dataclass
class ZoneArrays:
    """Conformance parameters, one entry per platoon, as arrays (structure of arrays).

    With them :func:`conformance` checks any number of agents in one vectorized pass.

    Attributes
    ----------
    kind : numpy.ndarray of int, shape (P,)
        :data:`KIND_LAYER`, :data:`KIND_RING` or :data:`KIND_RADIAL`.
    altitude : numpy.ndarray, shape (P,)
        Assigned altitude (m).
    altitude_tol : numpy.ndarray, shape (P,)
        Allowed altitude deviation (m).
    bearing_min, bearing_width : numpy.ndarray, shape (P,)
        Layer heading range as compass bearings (rad).
    center : numpy.ndarray, shape (P, 2)
        Centre of the rings and radials (m).
    radius : numpy.ndarray, shape (P,)
        Ring radius (m).
    half_width : numpy.ndarray, shape (P,)
        Half width of the ring or radial (m).
    sense : numpy.ndarray, shape (P,)
        +1 anti-clockwise ring or outbound radial, -1 clockwise ring or inbound radial.
    axis : numpy.ndarray, shape (P, 2)
        Unit vector of a radial, outwards.
    r_inner, r_outer : numpy.ndarray, shape (P,)
        Extent of a radial from the centre (m).
    names : list of str
        Zone label of each platoon.
    """

    kind: np.ndarray
    altitude: np.ndarray
    altitude_tol: np.ndarray
    bearing_min: np.ndarray
    bearing_width: np.ndarray
    center: np.ndarray
    radius: np.ndarray
    half_width: np.ndarray
    sense: np.ndarray
    axis: np.ndarray
    r_inner: np.ndarray
    r_outer: np.ndarray
    names: list = field(default_factory=list)

    @classmethod
    def empty(cls, p: int) -> ZoneArrays:
        """Arrays for ``p`` platoons, zero-filled.

        Parameters
        ----------
        p : int
            Number of platoons.

        Returns
        -------
        ZoneArrays
        """
        z = np.zeros
        return cls(
            kind=np.zeros(p, dtype=int), altitude=z(p), altitude_tol=np.full(p, 50.0),
            bearing_min=z(p), bearing_width=np.full(p, 2 * np.pi), center=z((p, 2)),
            radius=z(p), half_width=np.full(p, np.inf), sense=np.ones(p), axis=z((p, 2)),
            r_inner=z(p), r_outer=np.full(p, np.inf), names=[],
        )


#: Rounding tolerance of the zone boundaries (m): an agent exactly on a boundary conforms.
_TOL_M = 1e-6

#: Names of the checks :func:`conformance` returns, and the unit of each one's value.
CHECKS = {
    "altitude": "m",          # |pz - assigned altitude|
    "heading": "rad",         # distance of the compass bearing outside the layer's range
    "wrong_way": "rad",       # angle between the heading and the prescribed direction (> 90 deg)
    "outside_zone": "m",      # distance outside the ring's or radial's boundary
}


def conformance(x: ArrayLike, zones: ZoneArrays,
                platoon: ArrayLike) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Check agents against their platoons' zones, vectorized over all agents.

    * Layer: heading (as compass bearing) inside the layer's range (Fig. 3A), altitude within
      tolerance.
    * Ring: flying the prescribed way round (heading within 90 deg of the prescribed tangent),
      radial distance within half the ring's width of its radius, altitude.
    * Radial: flying inbound or outbound as prescribed (heading within 90 deg of the axis
      direction), lateral offset within half the width and distance from the centre within
      the radial's extent, altitude.

    Parameters
    ----------
    x : array_like, shape (m, 4)
        Agent states ``[px, py, pz, psi]`` (m, m, m, rad).
    zones : ZoneArrays
        Per-platoon zone parameters.
    platoon : array_like of int, shape (m,)
        Platoon of each agent (index into ``zones``).

    Returns
    -------
    dict
        For each name of :data:`CHECKS`, a pair ``(violated (m,) bool, value (m,) float)``:
        the value is how far the agent is out (unit in :data:`CHECKS`), 0 when it conforms.
    """
    x = np.asarray(x, dtype=float)
    platoon = np.asarray(platoon, dtype=int)
    if x.ndim != 2 or x.shape[1] != 4:
        raise ValueError(f"x must have shape (m, 4), got {x.shape}")
    if platoon.shape != (x.shape[0],):
        raise ValueError(f"platoon must have shape ({x.shape[0]},), got {platoon.shape}")
    return ConformanceCheck(zones, platoon)(x)


class ConformanceCheck:
    """:func:`conformance` for a fixed assignment of agents to platoons, prepared once.

    The zone parameters of every agent are gathered at construction, so that a monitor calling
    it every simulation step only does the arithmetic; when no agent flies a ring or a radial
    the ring/radial geometry (which cannot flag a layer agent) is skipped. The results are
    those of :func:`conformance`, value for value.

    Parameters
    ----------
    zones : ZoneArrays
        Per-platoon zone parameters.
    platoon : array_like of int, shape (m,)
        Platoon of each agent (index into ``zones``).
    """

    def __init__(self, zones: ZoneArrays, platoon: ArrayLike) -> None:
        platoon = np.asarray(platoon, dtype=int)
        if platoon.ndim != 1:
            raise ValueError(f"platoon must have shape (m,), got {platoon.shape}")
        self.m = platoon.shape[0]
        self.kind = kind = zones.kind[platoon]
        self.layer = kind == KIND_LAYER
        self.ring = kind == KIND_RING
        self.radial = kind == KIND_RADIAL
        self.any_zone = bool((~self.layer).any())
        self.altitude = zones.altitude[platoon]
        self.altitude_tol = zones.altitude_tol[platoon]
        self.bearing_min = zones.bearing_min[platoon]
        self.bearing_width = zones.bearing_width[platoon]
        self.center = zones.center[platoon]
        self.sense = zones.sense[platoon]
        self.axis = zones.axis[platoon]
        self.half_width = zones.half_width[platoon]
        self.radius = zones.radius[platoon]
        self.r_inner = zones.r_inner[platoon]
        self.r_outer = zones.r_outer[platoon]
        self._false = np.zeros(self.m, bool)
        self._zero = np.zeros(self.m)

    def __call__(self, x: ArrayLike) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Check agents ``x (m, 4)`` (m, m, m, rad); returns the dict of :func:`conformance`."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self.m, 4):
            raise ValueError(f"x must have shape ({self.m}, 4), got {x.shape}")
        layer = self.layer
        psi = x[:, 3]
        # Altitude (every kind).
        dz = np.abs(x[:, 2] - self.altitude)
        alt_bad = dz > self.altitude_tol
        # Layer heading range.
        off = np.mod(compass_bearing(psi) - self.bearing_min, 2 * np.pi)
        width = self.bearing_width
        # Angular distance outside the range: to the nearer end.
        outside = np.where(off <= width, 0.0, np.minimum(off - width, 2 * np.pi - off))
        head_bad = layer & (outside > 0)
        head_val = np.where(layer, outside, 0.0)
        if not self.any_zone:
            # Only layers: no agent can fly a ring or radial the wrong way or leave one.
            way_bad = zone_bad = self._false.copy()
            way_val, zone_val = self._zero.copy(), self._zero.copy()
        else:
            # Rings and radials.
            rel = x[:, :2] - self.center
            r = np.hypot(rel[:, 0], rel[:, 1])
            hx, hy = np.cos(psi), np.sin(psi)
            sense = self.sense
            with np.errstate(invalid="ignore", divide="ignore"):
                # Ring: prescribed direction = sense * counter-clockwise tangent (-ry, rx)/r.
                tx, ty = -rel[:, 1] / np.where(r > 0, r, 1.0), rel[:, 0] / np.where(r > 0, r, 1.0)
            ax = self.axis
            dir_x = np.where(self.ring, tx, ax[:, 0]) * sense
            dir_y = np.where(self.ring, ty, ax[:, 1]) * sense
            cosang = hx * dir_x + hy * dir_y
            ang = np.abs(np.arctan2(hx * dir_y - hy * dir_x, cosang))  # accurate near 0 and pi
            way_bad = ~layer & (cosang < 0)
            way_val = np.where(way_bad, ang, 0.0)
            hw = self.half_width
            ring_out = np.abs(r - self.radius) - hw
            along = rel[:, 0] * ax[:, 0] + rel[:, 1] * ax[:, 1]
            lateral = np.abs(rel[:, 0] * ax[:, 1] - rel[:, 1] * ax[:, 0])
            rad_out = np.maximum.reduce([
                lateral - hw, self.r_inner - along, along - self.r_outer,
            ])
            zone_out = np.where(self.ring, ring_out, np.where(self.radial, rad_out, -np.inf))
            zone_bad = zone_out > _TOL_M
            zone_val = np.where(zone_bad, zone_out, 0.0)
        return {
            "altitude": (alt_bad, np.where(alt_bad, dz, 0.0)),
            "heading": (head_bad, head_val),
            "wrong_way": (way_bad, way_val),
            "outside_zone": (zone_bad, zone_val),
        }


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------


def _check_agents(agents):
    if isinstance(agents, (int, np.integer)):
        raise TypeError(f"agents must be a sequence of platoon sizes, got {agents!r}")
    out = []
    for a in agents:
        if isinstance(a, bool) or not isinstance(a, (int, np.integer)) or a < 1:
            raise ValueError(f"agents must be positive integers (agents per platoon), got {list(agents)!r}")
        out.append(int(a))
    if not out:
        raise ValueError("agents must list at least one platoon size, got []")
    return out


# ---------------------------------------------------------------------------------------------
# Metro: Layers and Zones tiled over a metropolitan area
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MetroAirspace:
    """A metropolitan area tiled with Zones structures, the rest flown in metro-wide Layers.

    The square area (side ``area_m``, centred on ``center``) is cut into ``tiles x tiles``
    square tiles. Each tile listed in ``zones`` holds a :class:`ZonesAirspace` centred on it
    (its rings and radials stay at least ``margin_m`` inside the tile). Everywhere else the
    Layers concept holds metro-wide: layer ``k`` (one heading range, one altitude) is a lattice
    of parallel lanes ``lane_spacing_m`` apart at the range's centre heading, and along each
    lane platoons start ``trail_spacing_m`` apart. A platoon's straight path of
    ``path_length_m`` lies wholly inside the area and at least ``margin_m`` from every zones
    tile, so that layer traffic never meets zone traffic, platoons of one layer fly parallel
    (lateral distance ``lane_spacing_m``) or in trail at equal speed, and layers are
    ``vertical_separation`` apart: the nominal traffic keeps Lowry's separation (SPEC
    section 7) for flights no longer than ``path_length_m``.

    Attributes
    ----------
    layers : LayersAirspace
        The layers (altitudes, heading ranges, tolerance); its lane and path fields are unused.
    zones : tuple of ZonesAirspace
        One per zones tile, centred on it.
    zone_tiles : tuple of int
        Flat indices (row-major from the south-west corner) of the zones tiles.
    area_m : float
        Side of the square area (m).
    tiles : int
        Tiles per side.
    lane_spacing_m, trail_spacing_m, path_length_m, margin_m : float
        Lattice and path (m), see above.
    center : tuple of float
        Centre of the area ``(x, y)`` (m).
    zone_platoons : int
        How many platoons :meth:`assign` puts in the zones tiles.
    """

    layers: LayersAirspace
    zones: tuple
    zone_tiles: tuple
    area_m: float
    tiles: int
    lane_spacing_m: float
    trail_spacing_m: float
    path_length_m: float
    margin_m: float
    center: tuple = (0.0, 0.0)
    zone_platoons: int = 0

    def tile_centers(self) -> np.ndarray:
        """Centres of all tiles, row-major from the south-west corner (m), shape (tiles^2, 2)."""
        w = self.area_m / self.tiles
        c = (np.arange(self.tiles) + 0.5) * w - 0.5 * self.area_m
        gx, gy = np.meshgrid(c, c)  # row = y
        return np.stack([gx.ravel(), gy.ravel()], axis=1) + np.asarray(self.center, float)

    def layer_slots(self, k: int) -> np.ndarray:
        """Start points of every admissible path of layer ``k`` (m), shape (s, 2).

        Lanes cross the area at the layer's heading ``lane_spacing_m`` apart; along each lane,
        starts every ``trail_spacing_m``; a start is kept if its whole path lies inside the
        area and outside every zones tile widened by ``margin_m`` (exact clipping of each lane
        by the squares).

        Parameters
        ----------
        k : int
            Layer index.

        Returns
        -------
        numpy.ndarray, shape (s, 2)
        """
        psi = self.layers.layers[k].heading_rad
        d = np.array([math.cos(psi), math.sin(psi)])
        nrm = np.array([-d[1], d[0]])
        c = np.asarray(self.center, float)
        half = 0.5 * self.area_m * math.sqrt(2.0)
        offsets = np.arange(-half, half + 1e-9, self.lane_spacing_m)
        along = np.arange(-half, half - self.path_length_m + 1e-9, self.trail_spacing_m)
        if along.size == 0 or offsets.size == 0:
            return np.zeros((0, 2))
        q = c + offsets[:, None] * nrm  # a point of each lane (along = 0)
        lo, hi = _clip_lines(q, d, c, 0.5 * self.area_m)
        L = self.path_length_m
        a = along[None, :]
        ok = (a >= lo[:, None] - 1e-9) & (a + L <= hi[:, None] + 1e-9)
        w = self.area_m / self.tiles
        for zc in (self.tile_centers()[list(self.zone_tiles)] if self.zone_tiles else ()):
            zlo, zhi = _clip_lines(q, d, zc, 0.5 * w + self.margin_m)
            hit = (zlo <= zhi)[:, None] & (a < zhi[:, None]) & (a + L > zlo[:, None])
            ok &= ~hit
        li, ai = np.nonzero(ok)
        return q[li] + along[ai][:, None] * d

    def capacity(self) -> tuple:
        """Platoons the layers can hold (per layer) and the zones (per tile), ``(layers, zones)``."""
        return tuple(len(self.layer_slots(k)) for k in range(len(self.layers.layers)))

    def assign(self, agents, *, v_d: float = 30.0) -> list:
        """Assign platoons to the zones tiles and the layers.

        The first :attr:`zone_platoons` go to the zones tiles in turn, the others to the layers
        in turn, each on a layer slot spread over the area.

        Parameters
        ----------
        agents : sequence of int
            Number of agents of each platoon, shape (P,).
        v_d : float
            Desired speed (m/s), recorded in each assignment.

        Returns
        -------
        list of Assignment
            ``zone`` indexes the layer, or (zones tiles) ``len(layers) + `` the tile's position
            in ``zone_tiles`` times 1000 plus the zone of its structure.

        Raises
        ------
        ValueError
            If a layer has fewer slots than platoons to hold.
        """
        from dataclasses import replace

        agents = _check_agents(agents)
        P = len(agents)
        nz = min(int(self.zone_platoons), P) if self.zones else 0
        out = [None] * P
        per_tile = [list(range(t, nz, len(self.zones))) for t in range(len(self.zones))] if nz else []
        for t, members in enumerate(per_tile):
            if not members:
                continue
            local = self.zones[t].assign([agents[j] for j in members], v_d=v_d)
            for j, a in zip(members, local):
                out[j] = replace(a, platoon=j, zone=len(self.layers.layers) + 1000 * t + a.zone,
                                 zone_name=f"tile {self.zone_tiles[t]} {a.zone_name}")
        n_layers = len(self.layers.layers)
        rest = np.arange(nz, P)
        for k in range(n_layers):
            members = rest[k::n_layers]
            if members.size == 0:
                continue
            slots = self.layer_slots(k)
            if len(slots) < members.size:
                raise ValueError(f"layer {self.layers.layers[k].name} holds {len(slots)} platoons, "
                                 f"{members.size} asked")
            # Spread over the area: a fixed permutation of the slots (golden-ratio sequence).
            pick = np.argsort((np.arange(len(slots)) * 0.6180339887498949) % 1.0, kind="stable")[:members.size]
            layer = self.layers.layers[k]
            psi = layer.heading_rad
            for j, (x0, y0) in zip(members.tolist(), slots[np.sort(pick)].tolist()):
                out[j] = Assignment(
                    platoon=j, agents=agents[j], kind="layer", zone=k, zone_name=layer.name,
                    altitude_m=layer.altitude_m, v_d=float(v_d),
                    path=("straight", {"start": (x0, y0), "heading": float(psi),
                                       "length": self.path_length_m}),
                )
        return out

    def zone_arrays(self, assignments) -> "ZoneArrays":
        """Per-platoon conformance parameters (see :class:`ZoneArrays`).

        Parameters
        ----------
        assignments : sequence of Assignment
            From :meth:`assign`, shape (P,).

        Returns
        -------
        ZoneArrays
        """
        from dataclasses import fields, replace

        n_layers = len(self.layers.layers)
        groups = {}  # structure index (-1: layers) -> (platoon indices, assignments)
        for j, a in enumerate(assignments):
            if a.kind == "layer":
                key, a_local = -1, a
            else:
                key, z = divmod(a.zone - n_layers, 1000)
                a_local = replace(a, zone=z)
            idx, local = groups.setdefault(key, ([], []))
            idx.append(j)
            local.append(a_local)
        za = ZoneArrays.empty(len(assignments))
        names = [""] * len(assignments)
        for key, (idx, local) in groups.items():
            part = (self.layers if key < 0 else self.zones[key]).zone_arrays(local)
            for f in fields(ZoneArrays):
                if f.name != "names":
                    getattr(za, f.name)[idx] = getattr(part, f.name)
            for j, name in zip(idx, part.names):
                names[j] = name
        za.names = names
        return za


def _clip_lines(q, d, center, half):
    """Interval ``[lo, hi]`` of ``t`` where ``q + t d`` lies in an axis-aligned square.

    The square has centre ``center`` and half side ``half`` (m); ``lo > hi`` where a line
    misses it.

    Parameters
    ----------
    q : numpy.ndarray, shape (L, 2)
        A point of each line (m).
    d : numpy.ndarray, shape (2,)
        Unit direction shared by the lines.
    center : array_like, shape (2,)
    half : float

    Returns
    -------
    lo, hi : numpy.ndarray, shape (L,)
        Arclengths (m).
    """
    lo = np.full(len(q), -np.inf)
    hi = np.full(len(q), np.inf)
    for i in range(2):
        rel = q[:, i] - center[i]
        if abs(d[i]) < 1e-12:
            out = np.abs(rel) > half
            lo[out], hi[out] = np.inf, -np.inf
        else:
            t1, t2 = (-half - rel) / d[i], (half - rel) / d[i]
            lo = np.maximum(lo, np.minimum(t1, t2))
            hi = np.minimum(hi, np.maximum(t1, t2))
    return lo, hi
