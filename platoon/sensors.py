"""Sensors of the platoon (SPEC section 2, Eq. 5-7): noise levels, radar pairing, simulation.

Three kinds of measurement feed the centralized EKF (:mod:`platoon.ekf`):

* GPS, platoon leader only: ``[px, py, psi] + noise`` (Eq. 5), on a schedule
  (:func:`gps_due`: every 1 s to 120 s, or never).
* Altimeter, every agent: static pressure ``rho_air g pz + noise`` (Eq. 6, the paper's sign).
* Radar from observer ``i`` to observed ``j`` within the sensing range: range, azimuth,
  elevation (Eq. 7); a planar kind (range, azimuth) serves ground robots (MR.CLAM, SPEC 8).

All measurements of a step are carried by one :class:`Measurements`, a structure of arrays in
which every row names the estimator ``b`` it belongs to and the agent slot(s) it touches, so
that ``B`` estimators (platoons) are updated in one batched call. True values come from the
generated functions (:func:`platoon.loader.load_functions`), never from equations typed here.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np
from numpy.typing import ArrayLike

from analysis.angles import wrap_angle  # the one angle wrap, (-pi, pi]; re-exported
from analysis.checks import check_real

__all__ = [
    "SensorNoise",
    "Measurements",
    "TOPOLOGIES",
    "RADAR_MIN_RANGE_M",
    "find_radar_pairs",
    "simulate_measurements",
    "gps_due",
    "wrap_angle",
    "wrap_in_place",
    "KERNEL_MIN_SIZE",
]

#: Radar pairing topologies (SPEC 2, "Radios").
TOPOLOGIES = ("predecessor", "predecessor_successor", "all")

#: Below this horizontal distance (m) the azimuth/elevation Jacobian is singular (1/range):
#: such radar rows are dropped by the estimator and counted, never divided by.
RADAR_MIN_RANGE_M = 1e-3


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of the sensor noises (SI), and the altimeter constants.

    The defaults are SPEC section 6's calibrated set (not the paper's, which gives none).

    Parameters
    ----------
    gps_position_m : float
        GPS px and py noise (m), Eq. 5.
    gps_heading_rad : float
        GPS heading noise (rad), Eq. 5.
    altimeter_pa : float
        Altimeter static-pressure noise (Pa), Eq. 6.
    radar_range_m : float
        Radar range noise (m), Eq. 7.
    radar_azimuth_rad : float
        Radar azimuth noise (rad), Eq. 7.
    radar_elevation_rad : float
        Radar elevation noise (rad), Eq. 7.
    rho_air : float
        Air density (kg/m^3) of the altimeter model, Eq. 6.
    g : float
        Gravitational acceleration (m/s^2) of the altimeter model, Eq. 6.
    """

    gps_position_m: float = 1.0
    gps_heading_rad: float = float(np.deg2rad(1.0))
    altimeter_pa: float = 10.0
    radar_range_m: float = 0.5
    radar_azimuth_rad: float = float(np.deg2rad(0.5))
    radar_elevation_rad: float = float(np.deg2rad(0.5))
    rho_air: float = 1.225
    g: float = 9.80665

    def __post_init__(self):
        for f in fields(self):
            value = check_real(f"SensorNoise.{f.name}", getattr(self, f.name), positive=True)
            object.__setattr__(self, f.name, value)

    @property
    def altimeter_constants(self) -> np.ndarray:
        """``c = [rho_air, g]`` (kg/m^3, m/s^2), the second input of the altimeter model."""
        return np.array([self.rho_air, self.g])

    @property
    def gps_var(self) -> np.ndarray:
        """Variances of ``[px, py, psi]`` (m^2, m^2, rad^2), shape (3,)."""
        return np.array([self.gps_position_m, self.gps_position_m, self.gps_heading_rad]) ** 2

    @property
    def altimeter_var(self) -> float:
        """Variance of the static pressure (Pa^2)."""
        return self.altimeter_pa**2

    @property
    def radar_var(self) -> np.ndarray:
        """Variances of ``[range, azimuth, elevation]`` (m^2, rad^2, rad^2), shape (3,)."""
        return np.array([self.radar_range_m, self.radar_azimuth_rad, self.radar_elevation_rad]) ** 2

    @property
    def radar2d_var(self) -> np.ndarray:
        """Variances of planar ``[range, azimuth]`` (m^2, rad^2), shape (2,)."""
        return np.array([self.radar_range_m, self.radar_azimuth_rad]) ** 2


#: Arrays of at least this many elements go through the compiled kernels of
#: :mod:`platoon.fleet_kernels` (the same numbers; numba is imported on first use, so small
#: runs never pay for it).
KERNEL_MIN_SIZE = 2048

#: ``topology = "all"`` over estimators of at most this many slots (and a fleet of at least
#: :data:`KERNEL_MIN_SIZE` slots) tests every slot pair in a compiled pass instead of the k-d
#: tree (the same pairs: the tree's test, squared distances of the same shifted coordinates,
#: on every pair; the tree skips the test for node pairs wholly in range, which can differ
#: only for a pair at the range to the last bit).
SLOT_PAIRS_MAX_SLOTS = 32


def wrap_in_place(a: np.ndarray) -> None:
    """``a[...] = wrap_angle(a)`` for a 2-D float array or view (compiled for large ones).

    Parameters
    ----------
    a : numpy.ndarray, shape (m, k)
        Angles (rad), overwritten with their wrap into (-pi, pi].
    """
    if a.size >= KERNEL_MIN_SIZE:
        from platoon.fleet_kernels import wrap_angles

        wrap_angles(a)
    else:
        a[...] = wrap_angle(a)


def _ints(n=0):
    return np.zeros(n, dtype=np.intp)


@dataclass
class Measurements:
    """All measurements of one update step, as a structure of arrays.

    Every row belongs to estimator ``b`` (index into the batch axis of the EKF) and names the
    agent slot(s) within that estimator it touches. Empty kinds are zero-length arrays.

    Parameters
    ----------
    gps_b, gps_agent : numpy.ndarray of int, shape (g,)
        Estimator and agent of each GPS fix (Eq. 5).
    gps_y : numpy.ndarray, shape (g, 3)
        Measured ``[px, py, psi]`` (m, m, rad).
    alt_b, alt_agent : numpy.ndarray of int, shape (a,)
        Estimator and agent of each altimeter reading (Eq. 6).
    alt_y : numpy.ndarray, shape (a,)
        Measured static pressure (Pa).
    radar_b, radar_i, radar_j : numpy.ndarray of int, shape (r,)
        Estimator, observer ``i`` and observed ``j`` of each radar measurement (Eq. 7).
    radar_y : numpy.ndarray, shape (r, 3)
        Measured ``[range, azimuth, elevation]`` (m, rad, rad).
    radar2d_b, radar2d_i, radar2d_j : numpy.ndarray of int, shape (r2,)
        As the radar, planar kind (range and azimuth only; SPEC 8).
    radar2d_y : numpy.ndarray, shape (r2, 2)
        Measured ``[range, azimuth]`` (m, rad).
    landmark_b, landmark_i : numpy.ndarray of int, shape (l,)
        Estimator and observing agent of each planar range-bearing to a known landmark.
    landmark_pos : numpy.ndarray, shape (l, 2)
        Known landmark position ``[x, y]`` (m).
    landmark_y : numpy.ndarray, shape (l, 2)
        Measured ``[range, azimuth]`` (m, rad) to the landmark.
    """

    gps_b: np.ndarray = field(default_factory=_ints)
    gps_agent: np.ndarray = field(default_factory=_ints)
    gps_y: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    alt_b: np.ndarray = field(default_factory=_ints)
    alt_agent: np.ndarray = field(default_factory=_ints)
    alt_y: np.ndarray = field(default_factory=lambda: np.zeros(0))
    radar_b: np.ndarray = field(default_factory=_ints)
    radar_i: np.ndarray = field(default_factory=_ints)
    radar_j: np.ndarray = field(default_factory=_ints)
    radar_y: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    radar2d_b: np.ndarray = field(default_factory=_ints)
    radar2d_i: np.ndarray = field(default_factory=_ints)
    radar2d_j: np.ndarray = field(default_factory=_ints)
    radar2d_y: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    landmark_b: np.ndarray = field(default_factory=_ints)
    landmark_i: np.ndarray = field(default_factory=_ints)
    landmark_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    landmark_y: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    _KINDS = {
        "gps": (("gps_b", "gps_agent"), "gps_y", (3,)),
        "alt": (("alt_b", "alt_agent"), "alt_y", ()),
        "radar": (("radar_b", "radar_i", "radar_j"), "radar_y", (3,)),
        "radar2d": (("radar2d_b", "radar2d_i", "radar2d_j"), "radar2d_y", (2,)),
        "landmark": (("landmark_b", "landmark_i"), "landmark_y", (2,)),
    }

    def __post_init__(self):
        for idx_names, y_name, tail in self._KINDS.values():
            y = np.asarray(getattr(self, y_name), dtype=float)
            if y.ndim == 1 and tail and y.size == 0:
                y = y.reshape((0,) + tail)
            if y.shape[1:] != tail:
                raise ValueError(
                    f"Measurements.{y_name} must have shape (rows,{','.join(map(str, tail))}), "
                    f"got {y.shape}"
                )
            setattr(self, y_name, y)
            for name in idx_names:
                a = np.asarray(getattr(self, name))
                if a.size == 0:
                    a = a.astype(np.intp).reshape(0)
                if a.ndim != 1 or a.shape[0] != y.shape[0]:
                    raise ValueError(
                        f"Measurements.{name} must have shape ({y.shape[0]},) like {y_name}, "
                        f"got {a.shape}"
                    )
                if not np.issubdtype(a.dtype, np.integer):
                    raise TypeError(f"Measurements.{name} must be integers, got dtype {a.dtype}")
                setattr(self, name, a.astype(np.intp, copy=False))
        lp = np.asarray(self.landmark_pos, dtype=float).reshape(-1, 2)
        if lp.shape[0] != self.landmark_y.shape[0]:
            raise ValueError(
                f"Measurements.landmark_pos must have shape ({self.landmark_y.shape[0]}, 2), "
                f"got {np.shape(self.landmark_pos)}"
            )
        self.landmark_pos = lp

    def counts(self) -> dict:
        """Number of rows of each kind (measurement vectors, not scalar rows)."""
        return {k: getattr(self, y).shape[0] for k, (_, y, _) in self._KINDS.items()}

    def __len__(self) -> int:
        return sum(self.counts().values())


def gps_due(t: ArrayLike, interval_s: float | None, dt: float) -> bool | np.ndarray:
    """Whether a leader GPS sample is taken in the step ending at ``t`` (SPEC 2).

    A fix is taken at ``t = 0, interval, 2 interval, ...``: in the step ``(t - dt, t]`` that
    contains a multiple of the interval.

    Parameters
    ----------
    t : float or array_like
        Time at the end of the step (s), >= 0.
    interval_s : float or None
        GPS interval (s), 1 to 120 in the paper; ``None`` or ``inf`` means never.
    dt : float
        Step length (s), > 0.

    Returns
    -------
    bool or numpy.ndarray of bool
    """
    if not (np.isscalar(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
    if interval_s is None or (np.isscalar(interval_s) and np.isinf(interval_s)):
        return np.zeros(np.shape(t), dtype=bool) if np.ndim(t) else False
    if not (np.isscalar(interval_s) and interval_s > 0):
        raise ValueError(f"interval_s must be a positive number of seconds or None, got {interval_s!r}")
    t = np.asarray(t, dtype=float)
    # Count multiples of the interval in (t - dt, t]; a small tolerance absorbs rounding of t.
    eps = 1e-9 * max(dt, 1.0)
    k_hi = np.floor((t + eps) / interval_s)
    k_lo = np.floor((t - dt + eps) / interval_s)
    due = (k_hi > k_lo) | (np.abs(t) <= eps)
    return bool(due) if due.ndim == 0 else due


def find_radar_pairs(x: ArrayLike, active: ArrayLike, sensing_range_m: float, topology: str = "predecessor",
                     platoon_of_slot: ArrayLike | None = None) -> tuple:
    """Radar/radio pairs (observer, observed) within the sensing range (SPEC 2).

    Parameters
    ----------
    x : array_like, shape (B, n, 4)
        Agent states ``[px, py, pz, psi]`` (m, m, m, rad) of ``B`` estimators of ``n`` slots
        (use the true states to decide which pairs are measured).
    active : array_like of bool, shape (B, n)
        Slots in use; an inactive slot is never paired.
    sensing_range_m : float
        Radar and radio range (m), > 0; a pair is measured when its 3-D distance is <= range.
    topology : {"predecessor", "predecessor_successor", "all"}
        ``"predecessor"``: the follower in slot ``i`` observes its predecessor ``i - 1`` (the
        follower's radar looks forward, and its estimate is the one the guidance law needs);
        ``"predecessor_successor"``: both directions of each consecutive pair;
        ``"all"``: every ordered pair within range, found with ``scipy.spatial.cKDTree`` (or,
        for many estimators of few slots, by testing every slot pair of each).
    platoon_of_slot : array_like of int, shape (n,) or (B, n), optional
        Platoon label of each slot, for an estimator holding several platoons (a fleet-wide
        filter): consecutive slots are predecessor and follower only within one platoon.
        Default: all slots of an estimator form one platoon. Ignored by ``"all"``.

    Returns
    -------
    b, i, j : numpy.ndarray of int, shape (r,)
        Estimator, observer slot and observed slot, sorted by ``(b, i, j)``.
    """
    x = np.asarray(x, dtype=float)
    if x.ndim != 3 or x.shape[2] != 4:
        raise ValueError(f"x must have shape (B, n, 4), got {x.shape}")
    B, n, _ = x.shape
    active = np.asarray(active)
    if active.shape != (B, n) or active.dtype != bool:
        raise ValueError(f"active must be a bool array of shape ({B}, {n}), got {active.dtype} {active.shape}")
    if not (np.isscalar(sensing_range_m) and np.isfinite(sensing_range_m) and sensing_range_m > 0):
        raise ValueError(f"sensing_range_m must be a positive finite number (m), got {sensing_range_m!r}")
    if topology not in TOPOLOGIES:
        raise ValueError(f"topology must be one of {TOPOLOGIES}, got {topology!r}")
    if platoon_of_slot is None:
        plat = np.zeros((B, n), dtype=np.intp)
    else:
        plat = np.asarray(platoon_of_slot)
        if plat.shape == (n,):
            plat = np.broadcast_to(plat, (B, n))
        if plat.shape != (B, n) or not np.issubdtype(plat.dtype, np.integer):
            raise ValueError(
                f"platoon_of_slot must be integers of shape ({n},) or ({B}, {n}), got "
                f"{plat.dtype} {np.shape(platoon_of_slot)}"
            )
    empty = (_ints(), _ints(), _ints())
    if B == 0 or n < 2:
        return empty
    pos = x[..., :3]
    if topology == "all" and B * n >= KERNEL_MIN_SIZE and n <= SLOT_PAIRS_MAX_SLOTS:
        # Many small estimators (one per platoon): every slot pair of each, in one compiled
        # pass, already in (b, i, j) order.
        from platoon.fleet_kernels import slot_pairs_within

        b, i, j = slot_pairs_within(np.ascontiguousarray(x), np.ascontiguousarray(active),
                                    float(sensing_range_m))
        return b.astype(np.intp, copy=False), i.astype(np.intp, copy=False), j.astype(np.intp, copy=False)
    if topology == "all":
        from scipy.spatial import cKDTree

        bb, ss = np.nonzero(active)
        if bb.size < 2:
            return empty
        pts = pos[bb, ss]
        # Estimators are separated along a 4th axis by more than the range: one tree, no
        # cross-estimator pair, no all-pairs distance matrix.
        span = np.ptp(pts, axis=0).max() if pts.size else 0.0
        sep = 2.0 * (span + sensing_range_m) + 1.0
        pts4 = np.column_stack([pts - pts.min(axis=0), bb * sep])
        pairs = cKDTree(pts4).query_pairs(sensing_range_m, output_type="ndarray")
        if pairs.size == 0:
            return empty
        p, q = pairs[:, 0], pairs[:, 1]
        b = np.concatenate([bb[p], bb[q]])
        i = np.concatenate([ss[p], ss[q]])
        j = np.concatenate([ss[q], ss[p]])
    else:
        prev, foll = np.arange(n - 1), np.arange(1, n)
        d = np.linalg.norm(pos[:, foll] - pos[:, prev], axis=-1)  # (B, n-1)
        ok = (
            active[:, foll] & active[:, prev] & (d <= sensing_range_m)
            & (plat[:, foll] == plat[:, prev])
        )
        b, k = np.nonzero(ok)
        i, j = foll[k], prev[k]
        if topology == "predecessor_successor":
            b, i, j = np.concatenate([b, b]), np.concatenate([i, j]), np.concatenate([j, i])
    order = np.lexsort((j, i, b))
    return b[order].astype(np.intp), i[order].astype(np.intp), j[order].astype(np.intp)


def simulate_measurements(
    x_true: ArrayLike,
    active: ArrayLike,
    noise: SensorNoise,
    rng: np.random.Generator,
    *,
    gps_mask: ArrayLike | None = None,
    altimeter: bool = True,
    radar_pairs: tuple | None = None,
    radar_kind: str = "3d",
    functions=None,
    noise_free: bool = False,
) -> Measurements:
    """Noisy measurements of the true states (Eq. 5-7): model values plus Gaussian noise.

    Noise is drawn from ``rng`` in a fixed order (GPS, altimeter, radar), so one seed gives
    bit-identical measurements.

    Parameters
    ----------
    x_true : array_like, shape (B, n, 4)
        True agent states ``[px, py, pz, psi]`` (m, m, m, rad).
    active : array_like of bool, shape (B, n)
        Slots in use; inactive slots are never measured.
    noise : SensorNoise
        Standard deviations (SI) and altimeter constants.
    rng : numpy.random.Generator
        Source of the noise.
    gps_mask : array_like of bool, shape (B, n), optional
        Which agents receive a GPS fix this step (the leaders, when :func:`gps_due`).
        Default none.
    altimeter : bool
        Whether every active agent reads its altimeter.
    radar_pairs : tuple of 3 int arrays (b, i, j), optional
        From :func:`find_radar_pairs`; default none.
    radar_kind : {"3d", "2d"}
        ``"3d"``: range, azimuth, elevation (Eq. 7); ``"2d"``: range and azimuth
        (``Measurements.radar2d_*``).
    functions : platoon.loader.GeneratedFunctions, optional
        Default :func:`platoon.loader.load_functions`.
    noise_free : bool
        The model values only (angles wrapped): nothing drawn from ``rng``, no noise added
        (the caller adds its own, as the keyed streams of :mod:`platoon.simulate` do).

    Returns
    -------
    Measurements
        Angles wrapped to (-pi, pi].
    """
    x_true = np.asarray(x_true, dtype=float)
    if x_true.ndim != 3 or x_true.shape[2] != 4:
        raise ValueError(f"x_true must have shape (B, n, 4), got {x_true.shape}")
    B, n, _ = x_true.shape
    active = np.asarray(active)
    if active.shape != (B, n) or active.dtype != bool:
        raise ValueError(f"active must be a bool array of shape ({B}, {n}), got {active.dtype} {active.shape}")
    if not isinstance(noise, SensorNoise):
        raise TypeError(f"noise must be a SensorNoise, got {type(noise).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if radar_kind not in ("3d", "2d"):
        raise ValueError(f"radar_kind must be '3d' or '2d', got {radar_kind!r}")
    if gps_mask is None:
        gps_mask = np.zeros((B, n), dtype=bool)
    gps_mask = np.asarray(gps_mask)
    if gps_mask.shape != (B, n) or gps_mask.dtype != bool:
        raise ValueError(f"gps_mask must be a bool array of shape ({B}, {n}), got {gps_mask.dtype} {gps_mask.shape}")
    rb, ri, rj = _check_radar_pairs(radar_pairs, active)
    if functions is None:
        from platoon.loader import load_functions

        functions = load_functions()
    return _measure(x_true, active, noise, rng, gps_mask, altimeter, (rb, ri, rj), None, radar_kind,
                    functions, noise_free)


def _measure(x_true, active, noise, rng, gps_mask, altimeter, pairs, pair_states, radar_kind, functions,
             noise_free):
    """:func:`simulate_measurements` on checked inputs.

    ``pair_states``: ``(x_true[rb, ri], x_true[rb, rj])`` if already gathered, else None.
    """
    rb, ri, rj = pairs
    gb, ga = np.nonzero(gps_mask & active)
    (gy,) = functions.gps(x_true[gb, ga]) if gb.size else (np.zeros((0, 3)),)
    gy = _noisy(gy, np.sqrt(noise.gps_var), rng, noise_free)
    wrap_in_place(gy[:, 2:])

    if altimeter:
        ab, aa = np.nonzero(active)
    else:
        ab = aa = _ints()
    if ab.size:
        (ay,) = functions.altimeter(x_true[ab, aa], noise.altimeter_constants)
        ay = ay[:, 0]
    else:
        ay = np.zeros(0)
    ay = _noisy(ay, noise.altimeter_pa, rng, noise_free)

    kw = dict(gps_b=gb, gps_agent=ga, gps_y=gy, alt_b=ab, alt_agent=aa, alt_y=ay)
    if rb.size:
        xi, xj = pair_states if pair_states is not None else (x_true[rb, ri], x_true[rb, rj])
    if radar_kind == "3d":
        (ry,) = functions.radar(xi, xj) if rb.size else (np.zeros((0, 3)),)
        ry = _noisy(ry, np.sqrt(noise.radar_var), rng, noise_free)
        wrap_in_place(ry[:, 1:])
        kw.update(radar_b=rb, radar_i=ri, radar_j=rj, radar_y=ry)
    else:
        (ry,) = functions.radar2d(xi, xj) if rb.size else (np.zeros((0, 2)),)
        ry = _noisy(ry, np.sqrt(noise.radar2d_var), rng, noise_free)
        wrap_in_place(ry[:, 1:])
        kw.update(radar2d_b=rb, radar2d_i=ri, radar2d_j=rj, radar2d_y=ry)
    return Measurements(**kw)


def _noisy(y, std, rng, noise_free):
    """``y`` plus Gaussian noise of standard deviation ``std`` from ``rng`` (noise-free: ``y``)."""
    return y if noise_free else y + rng.standard_normal(y.shape) * std


def _check_radar_pairs(radar_pairs, active):
    """Radar pairs ``(b, i, j)`` as flat index arrays, checked against ``active`` (B, n).

    ``None`` gives three empty arrays.
    """
    if radar_pairs is None:
        return _ints(), _ints(), _ints()
    B, n = active.shape
    try:
        rb, ri, rj = (np.asarray(a, dtype=np.intp).reshape(-1) for a in radar_pairs)
    except (TypeError, ValueError):
        raise ValueError("radar_pairs must be a tuple (b, i, j) of integer arrays") from None
    if not (rb.shape == ri.shape == rj.shape):
        raise ValueError(f"radar_pairs arrays must have one length, got {rb.shape}, {ri.shape}, {rj.shape}")
    if rb.size and (rb.min() < 0 or rb.max() >= B or min(ri.min(), rj.min()) < 0
                    or max(ri.max(), rj.max()) >= n):
        raise ValueError(f"radar_pairs indices out of range for x_true of shape ({B}, {n}, 4)")
    if rb.size and not (active[rb, ri] & active[rb, rj]).all():
        raise ValueError("radar_pairs touch an inactive slot")
    return rb, ri, rj
