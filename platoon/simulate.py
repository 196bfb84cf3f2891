"""The simulation loop: truth, sensors, centralized EKF and guidance, for B platoons at once.

Time stepping (documented choice)
---------------------------------
* The truth and the controller run at ``dt_s`` (default 0.1 s). The truth is integrated with
  the midpoint rule (``truth_integrator = "midpoint"``, default) or the Euler rule of the
  EKF's own model (``"euler"``) over the generated ``motion`` function (Eq. 4). The EKF's Euler
  prediction lags the midpoint truth in turns (a bias not in Q): on the figure-8 this makes the
  tail agents' x-y NEES grow along the platoon; with ``"euler"`` it is consistent. Its inputs
  are the commands
  plus the white noises ``zeta_v``, ``zeta_omega`` of spectral densities ``q_v``, ``q_omega``,
  held over the step (variance ``q / dt``).
* The EKF predicts every step (the controller flies on the estimate at its own rate, SPEC 3)
  with ``ceil(N dt / update_interval)`` Euler substeps, i.e. ``N`` substeps between two updates
  when ``dt`` divides the update interval; it updates every ``update_interval_s`` (default
  1 s) with the altimeters, the radar pairs within range and the leaders' GPS when due.
* Algorithm 1 runs every step on the estimates (``estimator.feedback = "estimate"``) or on the
  truth (``"truth"``), batched over platoons (:mod:`platoon.guidance`).

One ``numpy.random.Generator`` seeded from ``seed`` draws, in a fixed order, the initial
estimation errors, the process noise of every step and the measurement noise, so one seed gives
bit-identical results. With ``random_streams = "platoon"`` every draw is instead a function of
(seed, platoon, step or update, agent or pair, component) (:class:`KeyedNormals`): a platoon's
numbers do not depend on the other platoons of the run (sharding, :mod:`platoon.shard`).

Stages and scale
----------------
:class:`Simulation` holds the fleet as arrays and :meth:`Simulation.step` names the stages of a
step (separation, guidance, truth, predict, measurements, correct, monitor, record), each over
whole arrays. The estimator is a :class:`platoon.deferred.DeferredEKF` (the exact prediction's
covariance propagated once per read), in blocks (:func:`_estimator_block`) of filters for large
fleets. The monitors run every ``recording.monitor_interval_s``; the recorder keeps every
``recording.interval_s`` and, with ``stream_to`` (or an interval above ``dt_s``), completes and
writes the records chunk by chunk (one chunk in memory). Collisions and ``min_separation`` are
found at the recorded samples.

A fleet of at least :data:`platoon.sensors.KERNEL_MIN_SIZE` slots runs the per-agent
arithmetic of the stages around the estimator update (keyed normals, the truth's inputs and
state updates, the angle wraps, the invariant prediction's sums, the records' NEES,
separations and path errors) in the compiled kernels of :mod:`platoon.fleet_kernels`, which
give the NumPy expressions' numbers bit for bit and are loaded with the setup; the generated
functions' rows are split between threads (:mod:`platoon.parallel`). Smaller runs never
import numba.
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from analysis.angles import wrap_angle
from platoon.config import ScenarioConfig
from platoon.guidance import Guidance, dynamic_separation
from platoon.results import collision_order as _collision_order
from platoon.sensors import KERNEL_MIN_SIZE, wrap_in_place

__all__ = ["simulate", "initial_states", "Simulation", "KeyedNormals"]

#: Radar pairs closer than this (m) are not measured (range and bearing are undefined).
RADAR_MIN_RANGE_M = 1e-3


_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
#: Stream tags of :class:`KeyedNormals` (initial errors, process noise, GPS, altimeter, radar).
_INIT, _PROCESS, _GPS, _ALT, _RADAR = 1, 2, 3, 4, 5


def _mix(h):
    """SplitMix64's finalizer on uint64 arrays (wrapping arithmetic)."""
    h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return h ^ (h >> np.uint64(31))


class KeyedNormals:
    """Standard normal draws that are functions of their keys (counter-based randomness).

    ``normal(k1, k2, ...)`` hashes ``(seed, k1, k2, ...)`` with SplitMix64 into two uniforms
    and returns their Box-Muller normal, broadcast over the keys' shapes. A platoon's draws are
    keyed by its global index, so they are the same whichever other platoons share the run
    (``random_streams = "platoon"``; sharding).

    Parameters
    ----------
    seed : int
        Seed of the run (>= 0).
    """

    def __init__(self, seed: int):
        with np.errstate(over="ignore"):
            self.base = _mix(np.uint64(int(seed) % 2**64) + _GOLDEN)

    def normal(self, *keys) -> np.ndarray:
        """Standard normals, one per element of the broadcast keys (non-negative integers).

        Parameters
        ----------
        *keys : array_like of int
            Keys, broadcast together.

        Returns
        -------
        numpy.ndarray
            Shape of the broadcast keys.
        """
        arrays = np.broadcast_arrays(*[np.asarray(k, dtype=np.uint64) for k in keys])
        with np.errstate(over="ignore"):
            h = np.full(arrays[0].shape, self.base, dtype=np.uint64)
            for a in arrays:
                h = _mix(h ^ (a * _GOLDEN + np.uint64(0x632BE59BD9B4E019)))
            u1 = ((_mix(h ^ np.uint64(1)) >> np.uint64(11)).astype(float) + 0.5) * 2.0**-53
            u2 = (_mix(h ^ np.uint64(2)) >> np.uint64(11)).astype(float) * 2.0**-53
        return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)

    def rows(self, prefix, k1, k2, ncomp=0) -> np.ndarray:
        """``normal(*prefix, k1[:, None], k2[:, None], arange(ncomp))`` without temporaries.

        The same numbers bit for bit (the hash chain in a compiled kernel of
        :mod:`platoon.fleet_kernels`, the Box-Muller transform in NumPy as in :meth:`normal`).

        Parameters
        ----------
        prefix : tuple of int
            Scalar leading keys (non-negative).
        k1, k2 : array_like of int, shape (m,)
            Per-row keys (non-negative).
        ncomp : int
            Number of trailing component keys ``0 .. ncomp - 1``; 0: none.

        Returns
        -------
        numpy.ndarray
            Shape ``(m, ncomp)``, or ``(m,)`` when ``ncomp`` is 0.
        """
        k1 = np.ascontiguousarray(k1, dtype=np.int64)
        k2 = np.ascontiguousarray(k2, dtype=np.int64)
        if k1.size * max(int(ncomp), 1) < KERNEL_MIN_SIZE:  # small: NumPy (numba not imported)
            if ncomp:
                return self.normal(*prefix, k1[:, None], k2[:, None], np.arange(ncomp))
            return self.normal(*prefix, k1, k2)
        from platoon.fleet_kernels import keyed_uniforms
        from platoon.parallel import for_row_parts

        h0 = self._prefix_hash(prefix)
        m, nc = k1.shape[0], int(ncomp)
        u1, u2 = np.empty((m, max(nc, 1))), np.empty((m, max(nc, 1)))

        def work(lo, hi):  # rows lo:hi (the kernel and the ufuncs release the GIL)
            a, b = u1[lo:hi], u2[lo:hi]
            keyed_uniforms(h0, k1[lo:hi], k2[lo:hi], nc, a, b)
            np.log(a, out=a)
            a *= -2.0
            np.sqrt(a, out=a)
            b *= 2.0 * np.pi
            np.cos(b, out=b)
            a *= b

        for_row_parts(m, work)
        return u1 if ncomp else u1[:, 0]

    def add_rows(self, prefix, k1, k2, ncomp, y, scale, out, rows=None) -> None:
        """``out[rows] = y[rows] + rows(prefix, k1, k2, ncomp) * scale``, without temporaries.

        The numbers of that NumPy expression bit for bit (for a fleet the hash, the products
        and the sum in compiled passes, the logarithm and cosine in NumPy as in :meth:`normal`).

        Parameters
        ----------
        prefix : tuple of int
            Scalar leading keys (non-negative).
        k1, k2 : array_like of int, shape (m,)
            Per-row keys (non-negative).
        ncomp : int
            Number of trailing component keys; 0: none.
        y, out : numpy.ndarray, shape (M, ncomp) or (M,) when ``ncomp`` is 0
            Values the noise is added to, and where the sums go (C-contiguous; may be the
            same array).
        scale : float or array_like, shape (ncomp,)
            Standard deviation of each component.
        rows : numpy.ndarray of int, shape (m,), optional
            The rows of ``y`` and ``out`` the keys draw for (default all, ``M = m``).
        """
        k1 = np.ascontiguousarray(k1, dtype=np.int64)
        k2 = np.ascontiguousarray(k2, dtype=np.int64)
        m, nc = k1.shape[0], int(ncomp)
        if m * max(nc, 1) < KERNEL_MIN_SIZE:
            z = self.rows(prefix, k1, k2, nc)
            if rows is None:
                np.add(y, z * scale, out=out)
            else:
                out[rows] = y[rows] + z * scale
            return
        from platoon.fleet_kernels import gauss_add, keyed_uniforms
        from platoon.parallel import for_row_parts

        if not (y.flags.c_contiguous and out.flags.c_contiguous and y.dtype == out.dtype == np.float64):
            raise ValueError(f"y and out must be C-contiguous float64 arrays, got {y.dtype} "
                             f"{y.strides} and {out.dtype} {out.strides}")
        h0 = self._prefix_hash(prefix)
        k = max(nc, 1)
        scale = np.ascontiguousarray(np.broadcast_to(np.asarray(scale, float), (k,)))
        y2, out2 = y.reshape(y.shape[0], k), out.reshape(out.shape[0], k)
        none = np.zeros(0, np.int64)
        if rows is not None:
            rows = np.ascontiguousarray(rows, dtype=np.int64)
        a, b = np.empty((m, k)), np.empty((m, k))

        def work(lo, hi):
            ap, bp = a[lo:hi], b[lo:hi]
            keyed_uniforms(h0, k1[lo:hi], k2[lo:hi], nc, ap, bp, True)
            np.log(ap, out=ap)
            np.cos(bp, out=bp)
            if rows is None:
                gauss_add(ap, bp, scale, y2[lo:hi], none, out2[lo:hi])
            else:
                gauss_add(ap, bp, scale, y2, rows[lo:hi], out2)

        for_row_parts(m, work)

    def _prefix_hash(self, prefix):
        """The hash after the scalar leading keys (uint64)."""
        h0 = np.array(self.base, dtype=np.uint64)
        with np.errstate(over="ignore"):
            for a in prefix:
                h0 = _mix(h0 ^ (np.uint64(a) * _GOLDEN + np.uint64(0x632BE59BD9B4E019)))
        return np.uint64(h0)


def _keyed_measurements(meas, keyed, upd, pid, noise):
    """``meas`` (drawn without noise) plus noise keyed by (update, platoon, agent or pair), in place.

    ``keyed.add_rows((tag, upd), k1, k2, c, y, s, y)`` is
    ``y + keyed.normal(tag, upd, k1[:, None], k2[:, None], arange(c)) * s``.
    """
    if meas.gps_y.size:
        y = meas.gps_y = np.ascontiguousarray(meas.gps_y)
        keyed.add_rows((_GPS, upd), pid[meas.gps_b], meas.gps_agent, 3, y, np.sqrt(noise.gps_var), y)
    if meas.alt_y.size:
        y = meas.alt_y = np.ascontiguousarray(meas.alt_y)
        keyed.add_rows((_ALT, upd), pid[meas.alt_b], meas.alt_agent, 0, y, noise.altimeter_pa, y)
    if meas.radar_y.size:
        y = meas.radar_y = np.ascontiguousarray(meas.radar_y)
        pair = meas.radar_i.astype(np.int64) * 4096 + meas.radar_j
        keyed.add_rows((_RADAR, upd), pid[meas.radar_b], pair, 3, y, np.sqrt(noise.radar_var), y)
    return meas


def _path_groups(config):
    """Distinct path objects and, for each, the platoons flying it (one path call per group)."""
    groups = {}
    for b, p in enumerate(config.platoons):
        groups.setdefault(p.path, []).append(b)
    return [(spec.build(), np.array(bs)) for spec, bs in groups.items()]


def _initial_r_d(config):
    g = config.guidance
    if g.separation == "fixed":
        return np.full(config.n_platoons, g.r_d_m)
    P0 = config.estimator.initial_sigma_m**2
    return np.full(config.n_platoons, float(dynamic_separation(P0, g.r_d_min_m, g.r_d_max_m,
                                                                 g.p_min_m2, g.p_max_m2)))


def initial_states(config: ScenarioConfig, paths=None):
    """Initial true states, activity mask and leader arclength of every platoon.

    Agents start on the path behind their leader, ``spacing_m`` (default the initial ``r_d``)
    apart along the path, offset by ``initial_cross_track_m`` to the left and
    ``initial_heading_deg`` from the path direction (a scalar applies to the followers, a list
    to each agent).

    Parameters
    ----------
    config : ScenarioConfig
    paths : list of platoon.paths.Path, optional
        One per platoon (default built from the config).

    Returns
    -------
    x : numpy.ndarray, shape (B, n, 4)
        ``[px, py, pz, psi]`` (m, m, m, rad); inactive slots hold zeros.
    active : numpy.ndarray of bool, shape (B, n)
    s_leader : numpy.ndarray, shape (B,)
        Arclength of each leader on its path (m).
    """
    B, n = config.n_platoons, config.max_agents
    if paths is None:
        paths = [p.path.build() for p in config.platoons]
    r_d0 = _initial_r_d(config)
    x = np.zeros((B, n, 4))
    active = np.zeros((B, n), bool)
    s_leader = np.zeros(B)
    for b, spec in enumerate(config.platoons):
        m = spec.agents
        active[b, :m] = True
        spacing = spec.spacing_m if spec.spacing_m is not None else r_d0[b]
        path = paths[b]
        if spec.start_s_m is not None:
            s0 = spec.start_s_m
        else:
            s0 = 0.0 if path.closed else (m - 1) * spacing
        s_leader[b] = s0
        s = s0 - spacing * np.arange(m)
        pts = path.point(s)
        hd = path.heading(s)
        offsets = []
        for value in (spec.initial_cross_track_m, spec.initial_heading_deg):
            arr = np.asarray(value, float)
            if arr.ndim == 0:
                arr = np.concatenate([[0.0], np.full(m - 1, float(arr))])
            offsets.append(arr)
        cross, dpsi = offsets
        normal = np.stack([-np.sin(hd), np.cos(hd)], axis=1)
        x[b, :m, :2] = pts + cross[:, None] * normal
        x[b, :m, 2] = spec.altitude_m
        x[b, :m, 3] = wrap_angle(hd + np.radians(dpsi))
    return x, active, s_leader


class _Events:
    """Speed overrides of the scheduled events, applied when their time comes."""

    def __init__(self, events, B, n):
        self.events = sorted(events, key=lambda e: e.t_s)
        self.k = 0
        self.override = np.full((B, n), np.nan)

    def apply(self, t, eps):
        """The overrides (B, n) (m/s, NaN where none) at time ``t``; None before any event."""
        if not self.events:
            return None
        while self.k < len(self.events) and self.events[self.k].t_s <= t + eps:
            e = self.events[self.k]
            self.override[e.platoon, e.agent] = {"stop": 0.0, "speed": e.value_mps, "resume": np.nan}[e.action]
            self.k += 1
        return self.override if self.k else None


class _PathBatch:
    """Points, headings and curvatures of every platoon's path at once.

    Straight paths (the fleet scenarios) are evaluated together in one vectorized expression,
    the same one as :meth:`platoon.paths.Straight.point`; every other path with one call per
    distinct path object.
    """

    def __init__(self, groups, B):
        from platoon.paths import Straight

        self.B = B
        straight = [(p, bs) for p, bs in groups if type(p) is Straight]
        self.others = [(p, bs) for p, bs in groups if type(p) is not Straight]
        if straight:
            self.sb = np.concatenate([bs for _, bs in straight])
            self.start = np.concatenate([np.repeat(p.start[None, :], len(bs), axis=0) for p, bs in straight])
            self.direction = np.concatenate([np.repeat(p.direction[None, :], len(bs), axis=0)
                                             for p, bs in straight])
            self.angle = np.concatenate([np.full(len(bs), p.angle) for p, bs in straight])
            self.all_straight = not self.others and np.array_equal(self.sb, np.arange(B))
        else:
            self.sb = None
            self.all_straight = False

    def point_heading(self, s):
        """``[px, py, 0, heading]`` of each platoon's path at arclength ``s (B,)``: (B, 4)."""
        xt = np.zeros((self.B, 4))
        if self.sb is not None:
            if self.all_straight:
                xt[:, :2] = self.start + s[:, None] * self.direction
                xt[:, 3] = self.angle
            else:
                sb = self.sb
                xt[sb, :2] = self.start + s[sb][:, None] * self.direction
                xt[sb, 3] = self.angle
        for path, bs in self.others:
            xt[bs, :2] = path.point(s[bs])
            xt[bs, 3] = path.heading(s[bs])
        return xt

    def curvature(self, s):
        """Signed curvature (1/m) of each platoon's path at ``s (B,)``: (B,)."""
        kappa = np.zeros(self.B)
        for path, bs in self.others:
            kappa[bs] = path.curvature(s[bs])
        return kappa


def _check_positive_definite(cov, active, times):
    """Refuse a run whose x-y covariance stopped being positive definite (never written)."""
    vx, vy, cxy = cov[:, 0], cov[:, 1], cov[:, 2]
    bad = active & ~((vx > 0) & (vy > 0) & (vx * vy - cxy * cxy > 0))
    if bad.any():
        t, b, i = (int(v[0]) for v in np.nonzero(bad))
        from platoon.ekf import CovarianceError

        raise CovarianceError(
            f"the estimator's x-y covariance lost positive definiteness at t = {times[t]:g} s "
            f"(estimator {b}, slot {i}: var px {vx[t, b, i]:.3g} m^2, var py {vy[t, b, i]:.3g} m^2, "
            f"cov {cxy[t, b, i]:.3g} m^2); nothing was written. Eq. 2's Euler step does this with a "
            'large heading variance: use estimator.prediction = "exact" or more substeps')


def _finish_records(rec, cov_rec, active, leader_target, collision_distance, dt, chunk=1024, times=None):
    """Complete the records after the loop (vectorized over time); returns the collisions.

    Masks the inactive slots (NaN), splits the covariance entries into ``variance_px``,
    ``variance_py``, ``covariance_pxpy`` and derives ``nees_xy`` (the quantity of
    :meth:`platoon.ekf.CentralizedEKF.nees_xy`, ``e^T P_xy^-1 e``), ``separation`` (3-D
    distance to the predecessor), ``min_separation`` and the first time of each collision (a
    pair closer than ``collision_distance`` m); ``times`` (s) are the records' times (default
    ``k dt``).
    """
    T1, B, n, _ = rec["x_true"].shape
    times = np.arange(T1) * dt if times is None else np.asarray(times, float)
    x_true, x_est = rec["x_true"], rec["x_est"]
    cov = cov_rec.reshape(T1, 3, B, n) if cov_rec.shape[1] == 1 else cov_rec.reshape(T1, B, 3, n).transpose(0, 2, 1, 3)
    inactive = ~active
    nees = np.empty((T1, B, n))
    fleet = B * n >= KERNEL_MIN_SIZE  # slots, not samples: small runs never import numba
    if fleet:  # NEES and the definiteness check in one compiled pass (same numbers)
        from platoon.fleet_kernels import nees_xy_fleet

        if nees_xy_fleet(x_true, x_est, cov, active, nees):
            _check_positive_definite(cov, active, times)  # raises, with the message
    else:
        _check_positive_definite(cov, active, times)
    var_px = np.where(active, cov[:, 0], np.nan)
    var_py = np.where(active, cov[:, 1], np.nan)
    cov_xy = np.where(active, cov[:, 2], np.nan)
    sep = np.full((T1, B, n), np.nan)
    min_sep = np.full((T1, B), np.nan)
    iu = np.triu_indices(n, 1)
    pair_active = active[:, iu[0]] & active[:, iu[1]]
    first = np.full((B, iu[0].size), -1, dtype=np.int64)
    for t0 in range(0, T1, chunk):
        sl = slice(t0, min(T1, t0 + chunk))
        xt = x_true[sl]
        if not fleet:
            ex = xt[..., 0] - x_est[sl, ..., 0]
            ey = xt[..., 1] - x_est[sl, ..., 1]
            vx, vy, cxy = cov[sl, 0], cov[sl, 1], cov[sl, 2]
            # e^T P_xy^-1 e with the inverse of the symmetric 2x2 block in closed form.
            nees[sl] = (vy * ex * ex - 2.0 * cxy * ex * ey + vx * ey * ey) / (vx * vy - cxy * cxy)
        if n > 1 and fleet:  # one compiled pass, same numbers
            from platoon.fleet_kernels import fleet_pairs

            fleet_pairs(np.ascontiguousarray(xt), active, float(collision_distance), t0, sep[sl],
                        min_sep[sl], first)
            continue
        d_prev = np.linalg.norm(xt[:, :, 1:, :3] - xt[:, :, :-1, :3], axis=-1)
        sep[sl, :, 1:] = np.where(active[:, 1:], d_prev, np.nan)
        if n > 1:
            diff = np.empty(xt.shape[:2] + (iu[0].size, 3))
            p0 = 0
            for i in range(n - 1):  # pairs (i, i+1..n-1): the order of triu_indices
                diff[:, :, p0:p0 + n - 1 - i] = xt[:, :, i:i + 1, :3] - xt[:, :, i + 1:, :3]
                p0 += n - 1 - i
            # (dx^2 + dz^2) + dy^2: the order in which the einsum this replaces summed the
            # three components, written out so that the kernel of fleets sums them alike.
            dist = np.sqrt((diff[..., 0] * diff[..., 0] + diff[..., 2] * diff[..., 2])
                           + diff[..., 1] * diff[..., 1])
            dist = np.where(pair_active, dist, np.inf)
            mins = dist.min(axis=2)
            min_sep[sl] = np.where(np.isfinite(mins), mins, np.nan)
            hit = dist < collision_distance
            new = hit.any(axis=0) & (first < 0)
            if new.any():
                first[new] = t0 + hit.argmax(axis=0)[new]
    nees[:, inactive] = np.nan
    x_est[:, inactive] = np.nan
    rec["x_target"][:, ~leader_target] = np.nan
    rec.update(variance_px=var_px, variance_py=var_py, covariance_pxpy=cov_xy, nees_xy=nees,
               separation=sep, min_separation=min_sep)
    rec["v_cmd"][:, inactive] = np.nan  # the last record holds no command (NaN) anyway
    rec["omega_cmd"][:, inactive] = np.nan
    collided = np.zeros((B, n, n), bool)
    t_first = np.full((B, n, n), np.nan)
    bb, pp = np.nonzero(first >= 0)
    collided[bb, iu[0][pp], iu[1][pp]] = True
    t_first[bb, iu[0][pp], iu[1][pp]] = times[first[bb, pp]]
    return [
        {"platoon": int(b), "agents": [int(i), int(j)], "t_s": float(t_first[b, i, j])}
        for b, i, j in zip(*np.nonzero(collided))
    ]


def _check_monitors(monitors):
    monitors = tuple(monitors)
    for m in monitors:
        if not (callable(getattr(m, "step", None)) and callable(getattr(m, "report", None))):
            raise TypeError(
                f"monitors must have step(t, x_true, active) and report() methods, got {type(m).__name__}"
            )
    return monitors


class _MemoryRecorder:
    """Every step of the run in preallocated arrays (time first), completed after the loop.

    Per step only what the loop produces (states, commands, the covariance entries, r_d, the
    target); NEES, separations and collisions are computed from them by
    :func:`_finish_records`.
    """

    def __init__(self, T, B, n, Be, ne, n_upd):
        from platoon.ekf import MEASUREMENT_KINDS

        self.kinds = MEASUREMENT_KINDS
        self.B, self.n, self.Be, self.ne = B, n, Be, ne
        rec = {
            "x_true": np.empty((T + 1, B, n, 4)),
            "x_est": np.empty((T + 1, B, n, 4)),
            "v_cmd": np.full((T + 1, B, n), np.nan),
            "omega_cmd": np.full((T + 1, B, n), np.nan),
            "r_d": np.full((T + 1, B), np.nan),
            "x_target": np.empty((T + 1, B, 4)),
            "nis": np.full((n_upd, Be), np.nan),
            "nis_dof": np.zeros((n_upd, Be), np.int64),
            "gps": np.zeros((n_upd,), bool),
            "loglik": np.full((n_upd, Be), np.nan),
        }
        for kind in MEASUREMENT_KINDS:
            rec[f"nis_{kind}"] = np.full((n_upd, Be), np.nan)
            rec[f"dof_{kind}"] = np.zeros((n_upd, Be), np.int64)
            rec[f"gated_{kind}"] = np.zeros((n_upd, Be), np.int64)
        self.rec = rec
        # var px, var py and cov px-py of every slot, in state coordinates (every kind).
        self.cov = np.empty((T + 1, Be, 3 * ne))

    def state(self, k, x, ekf, x_target, r_d):
        """Step ``k``'s true and estimated states, covariance entries, target and r_d."""
        rec = self.rec
        rec["x_true"][k] = x
        if hasattr(ekf, "x_into"):  # blocks: concatenated straight into the record
            ekf.x_into(rec["x_est"][k].reshape(self.Be, self.ne, 4))
        else:
            rec["x_est"][k] = ekf.x.reshape(self.B, self.n, 4)
        self.cov[k] = ekf.xy_covariance().transpose(0, 2, 1).reshape(self.Be, 3 * self.ne)
        rec["r_d"][k] = r_d
        rec["x_target"][k] = x_target

    def r_d(self, k, r_d):
        self.rec["r_d"][k] = r_d

    def commands(self, k, cmd):
        self.rec["v_cmd"][k] = cmd.v
        self.rec["omega_cmd"][k] = cmd.omega

    def update(self, j, info, gps):
        """Update ``j``'s NIS, degrees of freedom, log-likelihood and gating counts."""
        rec = self.rec
        rec["nis"][j] = np.where(info.dof > 0, info.nis, np.nan)
        rec["nis_dof"][j] = info.dof
        rec["gps"][j] = bool(gps)
        rec["loglik"][j] = np.where(info.dof > 0, info.loglik, np.nan)
        for kind in self.kinds:
            d = info.dof_by_kind[kind]
            rec[f"nis_{kind}"][j] = np.where(d > 0, info.nis_by_kind[kind], np.nan)
            rec[f"dof_{kind}"][j] = d
            rec[f"gated_{kind}"][j] = info.gated[kind]

    def finish(self, active, leader_target, collision_distance, dt):
        """The completed records and the collisions (:func:`_finish_records`)."""
        collisions = _finish_records(self.rec, self.cov, active, leader_target, collision_distance, dt)
        return self.rec, collisions


class _ChunkRecorder:
    """Every ``every``-th step (and the last), in chunks of ``chunk`` samples.

    A finished chunk is completed (:func:`_finish_records`), turned into a dataset
    (:func:`platoon.results.build_dataset`), folded into the summary
    (:class:`platoon.results.SummaryAccumulator`) and either written to ``folder`` as
    ``chunk-NNNNNN.nc`` (netCDF, unlimited ``time``, written whole and renamed into place: a
    killed run keeps every finished chunk readable) or kept in memory. Memory holds one chunk
    (a streamed run: two, the one filling and the one its writer thread completes and writes
    meanwhile; :meth:`finish` waits for it). Collisions and ``min_separation`` are checked at
    the recorded samples.
    """

    def __init__(self, sim, *, every, chunk, folder, attrs):
        from platoon.ekf import MEASUREMENT_KINDS
        from platoon.results import SummaryAccumulator

        self.sim = sim
        self.kinds = MEASUREMENT_KINDS
        self.every, self.chunk, self.folder, self.attrs = every, chunk, folder, attrs
        T = sim.T
        self.steps = list(range(0, T + 1, every))
        if self.steps[-1] != T:
            self.steps.append(T)
        self.is_sample = np.zeros(T + 1, bool)
        self.is_sample[self.steps] = True
        self.acc = SummaryAccumulator(sim.active)
        self.collisions: dict = {}
        self.parts = []  # in-memory chunks (folder None)
        self.n_chunks = 0
        self.next_sample = 0
        _preload_writers()
        # A streamed run completes and writes each finished chunk in one writer thread while
        # the next fills (the kernels, NumPy and netCDF release the GIL): the second core's
        # work. The chunks are completed in order, so the numbers are the same.
        self._writer = self._pending = None
        if folder is not None:
            self._writer = _one_thread("platoon-chunks")
        self._open()

    def _open(self):
        sim = self.sim
        steps = self.steps[self.next_sample:self.next_sample + self.chunk]
        self.next_sample += len(steps)
        self.local = {k: j for j, k in enumerate(steps)}
        self.buf = _MemoryRecorder(len(steps) - 1, sim.B, sim.n, sim.Be, sim.ne, 0)
        self.upd_rows = []

    def state(self, k, x, ekf, x_target, r_d):
        if not self.is_sample[k]:
            return
        if k not in self.local:
            self._flush()
            self._open()
        self.buf.state(self.local[k], x, ekf, x_target, r_d)

    def r_d(self, k, r_d):
        if k in self.local:
            self.buf.r_d(self.local[k], r_d)

    def commands(self, k, cmd):
        if k in self.local:
            self.buf.commands(self.local[k], cmd)

    def update(self, j, info, gps):
        row = {"j": j, "nis": np.where(info.dof > 0, info.nis, np.nan), "nis_dof": np.asarray(info.dof),
               "gps": bool(gps), "loglik": np.where(info.dof > 0, info.loglik, np.nan)}
        for kind in self.kinds:
            d = info.dof_by_kind[kind]
            row[f"nis_{kind}"] = np.where(d > 0, info.nis_by_kind[kind], np.nan)
            row[f"dof_{kind}"] = np.asarray(d)
            row[f"gated_{kind}"] = np.asarray(info.gated[kind])
        self.upd_rows.append(row)

    def _flush(self):
        """Hand the chunk being filled to the writer (or complete it here), and forget it."""
        job = (self.buf, self.upd_rows, dict(self.local), self.n_chunks)
        self.buf = None
        self.n_chunks += 1
        if self._writer is not None and self._writer[1] != os.getpid():  # a forked child: no thread
            self._writer = self._pending = None
        if self._writer is None:
            self._complete(*job)
            return
        if self._pending is not None:  # at most one chunk in flight: memory holds two
            self._pending.result()  # re-raises what the writer raised
        self._pending = self._writer[0].submit(self._complete, *job)

    def _complete(self, buf, rows, local, index):
        """Complete, summarize and store chunk ``index`` (the chunks in order)."""
        from platoon.results import build_dataset

        sim = self.sim
        rec = buf.rec
        for name in list(rec):
            if rec[name].shape[:1] == (0,) or name == "gps":  # the per-update records
                if rows:
                    rec[name] = np.stack([np.asarray(r[name]) for r in rows])
                else:
                    rec[name] = np.zeros((0,) + rec[name].shape[1:], rec[name].dtype)
        steps = np.array(sorted(local, key=local.get))
        times = steps * sim.dt
        collisions = _finish_records(rec, buf.cov, sim.active, sim.leader_target,
                                     sim.config.collision_distance_m, sim.dt, times=times)
        for c in collisions:
            key = (c["platoon"], *c["agents"])
            if key not in self.collisions:
                self.collisions[key] = c
        upd_times = (np.array([r["j"] for r in rows], float) + 1) * sim.upd_every * sim.dt
        found = ({**c, "platoon": int(sim.pid[c["platoon"]])} for c in self.collisions.values())
        attrs = dict(self.attrs, chunk=index,  # platoons by their index in the fleet (shards)
                     collisions=json.dumps(sorted(found, key=_collision_order)))
        ds = build_dataset(sim.config, rec, time_s=times, update_time_s=upd_times, paths=sim.paths,
                           active=sim.active, attrs=attrs, platoon_ids=sim.pid)
        self.acc.add(ds)
        if self.folder is None:
            self.parts.append(ds)
        else:
            from analysis.files import atomic_path

            with atomic_path(self.folder / f"chunk-{index:06d}.nc") as tmp:
                ds.to_netcdf(tmp, engine="netcdf4", unlimited_dims=["time"])

    def finish(self, active, leader_target, collision_distance, dt):
        """Write the last chunk, wait for the writer; returns ``(None, collisions)``."""
        try:
            if self.buf is not None:
                self._flush()
            if self._pending is not None:
                self._pending.result()
        finally:
            self._pending = None
            if self._writer is not None and self._writer[1] == os.getpid():
                self._writer[0].shutdown(wait=True)
            self._writer = None
        return None, sorted(self.collisions.values(), key=_collision_order)


def _one_thread(name):
    """A one-thread executor and the process it belongs to (a forked child makes its own)."""
    from concurrent.futures import ThreadPoolExecutor

    return ThreadPoolExecutor(max_workers=1, thread_name_prefix=name), os.getpid()


def _preload_writers():
    """Import what the first chunk needs (xarray, netCDF4, dask) with the run's setup.

    Otherwise about a second of imports lands in the first chunk's write, inside the loop
    (xarray's netCDF writer looks for dask's scheduler, which imports distributed).
    """
    import importlib.util

    import netCDF4  # noqa: F401
    import xarray  # noqa: F401

    from platoon import metrics  # noqa: F401

    for name in ("dask.array", "distributed"):
        if importlib.util.find_spec(name.split(".")[0]) is not None:
            importlib.import_module(name)


class _EstimatorBlocks:
    """Many independent estimators as blocks of :class:`platoon.deferred.DeferredEKF`.

    The estimators of a large fleet (one per platoon) are independent: updating them in blocks
    of :data:`ESTIMATOR_BLOCK` keeps each update's work arrays (the rows' dense ``C``, the
    information matrices) in cache-sized pieces instead of one fleet-sized temporary (one update
    of 11,112 platoons: 23 s in one batch, 4.7 s in blocks of 1024, 4.1 s in blocks of 256, on
    the loaded 2-core machine). Same interface as the one filter it replaces (``x``, ``predict``,
    ``update``, ``xy_covariance``, ``position_variance``), same per-estimator math.
    """

    def __init__(self, x0, P0, active, block, **kw):
        from platoon.deferred import DeferredEKF

        B = x0.shape[0]
        self.edges = list(range(0, B, block)) + [B]
        self.blocks = [DeferredEKF(x0[a:b], P0[a:b], active=active[a:b], **kw)
                       for a, b in zip(self.edges[:-1], self.edges[1:])]
        if any(e._small_kernels() for e in self.blocks):
            from platoon.kernels import warm_up

            warm_up()  # numba's one-off load in the setup, not in the first update

    @property
    def x(self):
        return np.concatenate([e.x for e in self.blocks])

    def x_into(self, out):
        """The estimates ``x`` written into ``out (B, n, 4)``."""
        np.concatenate([e.x for e in self.blocks], out=out)

    def xy_covariance(self):
        return np.concatenate([e.xy_covariance() for e in self.blocks])

    def position_variance(self):
        return np.concatenate([e.position_variance() for e in self.blocks])

    def predict(self, u, dt, substeps):
        for e, a, b in zip(self.blocks, self.edges[:-1], self.edges[1:]):
            e.predict(u[a:b], dt, substeps)

    def update(self, meas):
        from dataclasses import fields, replace
        from types import SimpleNamespace

        names = [f.name for f in fields(meas)]
        kinds = [n[:-2] for n in names if n.endswith("_b")]
        # Rows sorted by estimator (as the stages make them): each block's rows are a slice.
        cuts = {}
        for kind in kinds:
            rows = getattr(meas, kind + "_b")
            if rows.size < 2 or bool((rows[1:] >= rows[:-1]).all()):
                cuts[kind] = np.searchsorted(rows, self.edges)
        infos = []
        for q, (e, a, b) in enumerate(zip(self.blocks, self.edges[:-1], self.edges[1:])):
            kw = {}
            for kind in kinds:
                cut = cuts.get(kind)
                if cut is not None:
                    sel = slice(cut[q], cut[q + 1])
                else:
                    rows = getattr(meas, kind + "_b")
                    sel = (rows >= a) & (rows < b)
                for n in names:
                    if n.startswith(kind + "_"):
                        v = getattr(meas, n)[sel]
                        kw[n] = v - a if n == kind + "_b" else v
            infos.append(e.update(replace(meas, **kw)))
        cat = np.concatenate
        return SimpleNamespace(
            nis=cat([i.nis for i in infos]), dof=cat([i.dof for i in infos]),
            loglik=cat([i.loglik for i in infos]),
            nis_by_kind={k: cat([i.nis_by_kind[k] for i in infos]) for k in infos[0].nis_by_kind},
            dof_by_kind={k: cat([i.dof_by_kind[k] for i in infos]) for k in infos[0].dof_by_kind},
            gated={k: cat([np.atleast_1d(i.gated[k]) for i in infos]) for k in infos[0].gated},
        )


#: Estimators per block of :class:`_EstimatorBlocks` (fleets of more than twice as many are
#: split); None: :func:`_estimator_block` decides.
ESTIMATOR_BLOCK = None
#: Block of the batched numpy path (the rows' dense temporaries stay cache-sized).
NUMPY_ESTIMATOR_BLOCK = 256


def _estimator_block(states):
    """Estimators per block for filters of ``states`` states (:data:`ESTIMATOR_BLOCK` if set).

    The compiled small-estimator kernels (:mod:`platoon.kernels`) work estimator by estimator
    with no fleet-sized temporaries, so the whole fleet is one batch there (measured at 11,112
    platoons of 10: 0.92-0.95 s per simulated second in one batch against 1.00-1.03 s in blocks
    of 256, the same numbers); the numpy path keeps :data:`NUMPY_ESTIMATOR_BLOCK`.
    """
    if ESTIMATOR_BLOCK is not None:
        return ESTIMATOR_BLOCK
    from platoon import ekf as _ekf

    compiled = _ekf._USE_KERNELS and states <= _ekf._DENSE_ROWS_MAX_STATES and _ekf._kernels_available()
    return sys.maxsize if compiled else NUMPY_ESTIMATOR_BLOCK


#: Fleets of at least this many slots predict on a second thread while the truth advances.
OVERLAP_MIN_SLOTS = 4096


def _cores():
    """Cores this process may run on (:func:`platoon.parallel.cores`)."""
    from platoon.parallel import cores

    return cores()


def _inputs(cmd):
    """The commanded inputs ``[v, omega]`` of every slot, (B, n, 2) (m/s, rad/s)."""
    return np.stack([cmd.v, cmd.omega], axis=-1)


class Simulation:
    """One run as a fleet of arrays and the stages of a step (BlueSky's ``Traffic.update()``).

    The state is a structure of arrays over ``B`` platoons of ``n`` agent slots: true states
    ``x (B, n, 4)``, the estimator (:class:`platoon.ekf.CentralizedEKF`), the virtual targets'
    arclengths ``s_target (B,)``, the desired separations ``r_d (B,)``. :meth:`step` advances
    by ``dt_s`` through named stages, each a function over whole arrays:

    1. :meth:`separation` - Eq. 12's ``r_d`` from the covariance (dynamic separation);
    2. :meth:`guidance` - Algorithm 1 (Eq. 10-13) on the estimates;
    3. :meth:`truth` - Eq. 4 with the noises ``zeta_v``, ``zeta_omega``;
    4. :meth:`predict` - the estimator's prediction (Eq. 2 or the exact arc);
    5. :meth:`measurements` - GPS, altimeters and radar pairs in range (Eq. 5-7), when due;
    6. :meth:`correct` - the estimator's update (Eq. 3);
    7. :meth:`monitor` - the monitors' ``step``;
    8. :meth:`record` - the recorder.

    Parameters
    ----------
    config : ScenarioConfig
    seed : int
        Seed (>= 0) of the one generator that draws, in a fixed order, the initial estimation
        errors, the process noise of every step and the measurement noise.
    monitors : tuple
        Checked objects with ``step`` and ``report``.
    functions : GeneratedFunctions
    """

    def __init__(self, config, *, seed, monitors, functions, stream_to=None, chunked=None,
                 platoon_ids=None):
        from platoon.deferred import DeferredEKF

        self.config = config
        self.fns = fns = functions
        self.monitors = monitors
        g, sc, ec = config.guidance, config.sensors, config.estimator
        self.B, self.n, self.T, self.dt = B, n, T, dt = (config.n_platoons, config.max_agents,
                                                         config.n_steps, config.dt_s)
        self.rng = rng = np.random.default_rng(int(seed))
        # Global index of each platoon (a shard runs a subset), the key of its noise streams.
        self.pid = np.arange(B) if platoon_ids is None else np.asarray(platoon_ids, np.int64)
        self.keyed = KeyedNormals(seed) if config.random_streams == "platoon" else None
        self._slot_pid = np.repeat(self.pid, config.max_agents)  # keys of every slot, (B n,)
        self._slot_agent = np.tile(np.arange(config.max_agents), B)
        if B * config.max_agents >= KERNEL_MIN_SIZE:  # the compiled kernels, loaded with the setup
            from platoon.fleet_kernels import load

            load()
        self.groups = groups = _path_groups(config)
        paths = [None] * B
        for path, bs in groups:
            for b in bs:
                paths[b] = path
        self.paths = paths
        self.guidance_law = Guidance.from_config(fns, g, config.limits)
        self.noise = sc.noise()

        # ---- initial state -------------------------------------------------------------------
        self.x, self.active, s_leader = initial_states(config, paths)
        x, active = self.x, self.active
        self.v_d = np.array([p.v_d_mps for p in config.platoons])
        self.leader_target = np.array([p.leader == "target" for p in config.platoons])
        self.omega_const = np.array([0.0 if p.omega_d_dps == "path" else math.radians(p.omega_d_dps)
                                     for p in config.platoons])
        self.omega_from_path = np.array([p.omega_d_dps == "path" for p in config.platoons])
        self.omega_sine = np.array([math.radians(p.omega_d_sine_dps) for p in config.platoons])
        self.sine_rate = np.array([2 * math.pi / p.omega_d_sine_period_s for p in config.platoons])
        self.has_sine = bool(np.any(self.omega_sine != 0))
        self.r_d = _initial_r_d(config)
        self.s_target = s_leader + self.r_d
        self.s_flown = s_leader.copy()
        self.target = _PathBatch(groups, B)

        fleet = ec.scope == "fleet"
        self.Be, self.ne = Be, ne = (1, B * n) if fleet else (B, n)
        self.active_e = active.reshape(Be, ne)
        self.slot_platoon = np.repeat(np.arange(B), n).reshape(Be, ne) if fleet else None
        self.topology = "all" if fleet else sc.topology
        sig = ec.initial_sigma_m
        sig_h = math.radians(ec.initial_sigma_heading_deg)
        std0 = np.array([sig, sig, sig, sig_h])
        if self.keyed is None:
            e0 = rng.standard_normal(x.shape)
        else:
            e0 = self.keyed.normal(_INIT, self.pid[:, None, None], np.arange(n)[None, :, None], np.arange(4))
        x_hat0 = x + e0 * std0 * active[..., None]
        P0 = np.broadcast_to(np.diag(std0**2), (Be, ne, 4, 4)).copy()
        kw = dict(q_v=ec.q_v_m2ps, q_omega=ec.q_omega_rad2ps, noise=self.noise, functions=fns,
                  kind=ec.kind, prediction=ec.prediction, gate_probability=ec.gate_probability)
        block = _estimator_block(4 * ne)
        if Be > 2 * block:
            self.ekf = _EstimatorBlocks(x_hat0.reshape(Be, ne, 4), P0, self.active_e, block, **kw)
        else:
            self.ekf = DeferredEKF(x_hat0.reshape(Be, ne, 4), P0, active=self.active_e, **kw)
        self.upd_every = int(round(ec.update_interval_s / dt))
        self.substeps = max(1, math.ceil(ec.substeps * dt / ec.update_interval_s - 1e-9))
        self.n_upd = T // self.upd_every
        self.q_std = (np.sqrt(np.array([ec.q_v_m2ps, ec.q_omega_rad2ps]) / dt) if ec.process_noise
                      else np.zeros(2))
        self.events = _Events(config.events, B, n)
        leader_mask = np.zeros((B, n), bool)
        leader_mask[:, 0] = True
        self.leader_mask = leader_mask & active
        self.midpoint = config.truth_integrator == "midpoint"
        self.feedback_truth = ec.feedback == "truth"
        self.dynamic = g.separation == "dynamic"
        self.active3 = active[..., None]
        self._x_ctrl = None  # the controller's states of a fleet (a buffer reused every step)
        self.eps = 1e-9 * dt

        # Truth integration on fixed buffers (one plan per motion call).
        self.X_buf = np.empty((B * n, 4))
        self.U_buf = np.zeros((B * n, 2))
        self._act = np.flatnonzero(active)  # the active slots' rows of the flat buffers, their keys
        self._inact = np.flatnonzero(~active)
        self._act_pid, self._act_agent = self._slot_pid[self._act], self._slot_agent[self._act]
        self._helper = self._noise_ahead = None  # the thread drawing the next step's noise
        from platoon.parallel import SplitPlan

        self.motion1 = SplitPlan(fns.motion, [self.X_buf, self.U_buf])
        (self.K1,) = self.motion1.outputs
        if self.midpoint:
            self.X_mid = np.empty((B * n, 4))
            self.motion2 = SplitPlan(fns.motion, [self.X_mid, self.U_buf])
            (self.K2,) = self.motion2.outputs
        self.inactive_u = ~np.broadcast_to(active[..., None], (B, n, 2)).reshape(B * n, 2)

        every = config.recording_every
        if chunked is None:
            chunked = stream_to is not None or every > 1
        if chunked:
            from platoon.results import run_attrs

            attrs = run_attrs(config, seed=seed, functions_key=str(getattr(fns, "key", "")))
            self.recorder = _ChunkRecorder(self, every=every, chunk=config.chunk_records,
                                           folder=None if stream_to is None else Path(stream_to),
                                           attrs=attrs)
        else:
            self.recorder = _MemoryRecorder(T, B, n, Be, ne, self.n_upd)
        self.monitor_every = config.monitor_every
        self.k = 0  # steps done
        self.upd = 0  # updates done
        self.x_target = self.target_states(self.s_target)
        self.v_now = np.where(active, self.v_d[:, None], 0.0)
        self.recorder.state(0, x, self.ekf, self.x_target, self.r_d)

    # ---- the step ----------------------------------------------------------------------------

    def step(self) -> None:
        """Advance the run by one step ``dt_s``: the stages in order."""
        t = self.k * self.dt
        if self.dynamic:
            self.separation()
        cmd = self.guidance(t)
        if self._overlap is not None:
            # The estimator's prediction reads only the commands, the truth and the sensors only
            # the true states: the prediction runs on a second thread meanwhile (compiled,
            # GIL-free work on both).
            pending = self._overlap.submit(self.predict, _inputs(cmd))
            try:
                self.truth(cmd)
                meas = self.measurements() if self.update_due() else None
                assist = getattr(self.ekf, "assist", None)
                if assist is not None:  # then the rest of the prediction's chunks, shared
                    assist()
            finally:
                pending.result()
            if meas is not None:
                self.correct(meas)
        else:
            self.predict(self.truth(cmd))
            if self.update_due():
                self.correct(self.measurements())
        self.monitor()
        self.k += 1
        self.record()

    # ---- stages ------------------------------------------------------------------------------

    def target_states(self, s):
        """The virtual targets at the leaders' altitude.

        Parameters
        ----------
        s : numpy.ndarray, shape (B,)
            Arclengths of the targets on their paths (m).

        Returns
        -------
        numpy.ndarray, shape (B, 4)
        """
        xt = self.target.point_heading(s)
        xt[:, 2] = self.x[:, 0, 2]
        return xt

    def _dynamic_r_d(self):
        g = self.config.guidance
        var = self.ekf.position_variance().reshape(self.B, self.n, 2)
        P_plat = np.where(self.active3, var, 0.0).max(axis=(1, 2))
        return dynamic_separation(P_plat, g.r_d_min_m, g.r_d_max_m, g.p_min_m2, g.p_max_m2)

    def separation(self) -> None:
        """Eq. 12: each platoon's ``r_d`` from its largest px or py variance (recorded now)."""
        self.r_d = self._dynamic_r_d()
        self.recorder.r_d(self.k, self.r_d)

    def guidance(self, t):
        """Algorithm 1 on the estimates (or the truth): the commands of every agent.

        Parameters
        ----------
        t : float
            Time at the start of the step (s).

        Returns
        -------
        platoon.guidance.GuidanceCommands
        """
        x = self.x
        if self.B * self.n >= KERNEL_MIN_SIZE:  # the where on a fixed buffer: the few inactive rows
            if self._x_ctrl is None:
                self._x_ctrl = np.empty((self.B, self.n, 4))
            x_ctrl = self._x_ctrl
            if self.feedback_truth:
                np.copyto(x_ctrl, x)
            else:
                if hasattr(self.ekf, "x_into"):
                    self.ekf.x_into(x_ctrl.reshape(self.Be, self.ne, 4))
                else:
                    np.copyto(x_ctrl.reshape(self.Be, self.ne, 4), self.ekf.x)
                flat = x_ctrl.reshape(self.B * self.n, 4)
                flat[self._inact] = x.reshape(self.B * self.n, 4)[self._inact]
        else:
            x_ctrl = x if self.feedback_truth else self.ekf.x.reshape(self.B, self.n, 4)
            x_ctrl = np.where(self.active3, x_ctrl, x)
        kappa = self.target.curvature(self.s_flown)
        omega_leader = np.where(self.omega_from_path, self.v_d * kappa, self.omega_const)
        if self.has_sine:
            # the mean of A cos(2 pi t / T) over the step, held: the leader's heading is then
            # exact at every step (the value at t would bias it by A dt / 2, a lateral drift)
            w, dt = self.sine_rate, self.dt
            omega_leader = omega_leader + self.omega_sine * (np.sin(w * (t + dt)) - np.sin(w * t)) / (w * dt)
        cmd = self.guidance_law.commands(
            x_ctrl, self.active, r_d=self.r_d, v_d=self.v_d, leader_target=self.leader_target,
            x_target=self.x_target, omega_leader=omega_leader,
            override=self.events.apply(t, self.eps), v_now=self.v_now, dt=self.dt,
        )
        self.recorder.commands(self.k, cmd)
        return cmd

    @property
    def _overlap(self):
        """The one-thread pool that runs ``predict`` beside ``truth`` (see :meth:`step`), or None.

        Fleets of at least :data:`OVERLAP_MIN_SLOTS` slots on a machine with more than one
        core; a pool of its own (``predict`` itself may wait on :mod:`platoon.parallel`'s), made
        again in a forked child (which inherits the pool but not its thread).
        """
        pool = self.__dict__.get("_overlap_pool")
        if pool is None or (pool is not False and pool[1] != os.getpid()):
            big = self.B * self.n >= OVERLAP_MIN_SLOTS and _cores() > 1
            pool = _one_thread("platoon-predict") if big else False
            self.__dict__["_overlap_pool"] = pool
        return pool[0] if pool else None

    def truth(self, cmd):
        """Eq. 4 over one step (midpoint or Euler) with the commands plus ``zeta``.

        Parameters
        ----------
        cmd : platoon.guidance.GuidanceCommands
            The step's commands.

        Returns
        -------
        numpy.ndarray, shape (B, n, 2)
            The commanded inputs ``[v, omega]`` (m/s, rad/s), without the noise.
        """
        B, n, dt = self.B, self.n, self.dt
        u = _inputs(cmd)
        X_buf, U_buf = self.X_buf, self.U_buf
        fleet = B * n >= KERNEL_MIN_SIZE
        if fleet:  # the motion plan bound to this step's states (no copy into X_buf)
            from platoon.parallel import SplitPlan

            X_buf = np.ascontiguousarray(self.x.reshape(B * n, 4), dtype=float)
            motion1 = SplitPlan(self.fns.motion, [X_buf, U_buf], [self.K1])
        else:
            np.copyto(X_buf, self.x.reshape(B * n, 4))
            motion1 = self.motion1
        if self.keyed is not None and fleet:
            from platoon.fleet_kernels import noisy_rows

            # U = u + zeta q_std on the active slots (the inactive rows of U_buf stay 0)
            noisy_rows(u.reshape(B * n, 2), self._process_noise(self.k), self.q_std, self._act, U_buf)
            zeta = None
        elif self.keyed is None:  # standard normals; zeta = these * q_std
            zeta = self.rng.standard_normal((B, n, 2))
        else:
            zeta = self.keyed.rows((_PROCESS, self.k), self._slot_pid, self._slot_agent, 2)
        if fleet:  # the same arithmetic in compiled passes
            from platoon.fleet_kernels import noisy_inputs, step_states

            if zeta is not None:
                noisy_inputs(u.reshape(B * n, 2), zeta.reshape(B * n, 2), self.q_std,
                             self.inactive_u[:, 0], U_buf)
            motion1()
            x = np.empty((B, n, 4))
            if self.midpoint:
                step_states(X_buf, self.K1, 0.5 * dt, self.X_mid, False)
                self.motion2()
            step_states(X_buf, self.K2 if self.midpoint else self.K1, dt, x.reshape(B * n, 4), True)
        else:
            np.add(u.reshape(B * n, 2), zeta.reshape(B * n, 2) * self.q_std, out=U_buf)
            U_buf[self.inactive_u] = 0.0
            self.motion1()
            if self.midpoint:
                np.multiply(self.K1, 0.5 * dt, out=self.X_mid)
                self.X_mid += X_buf
                self.motion2()
                x = X_buf + dt * self.K2
            else:
                x = X_buf + dt * self.K1
            x = x.reshape(B, n, 4)
            wrap_in_place(x.reshape(B * n, 4)[:, 3:])
        self.x = x
        self.v_now = cmd.v
        self.s_target = self.s_target + cmd.v_target * dt
        self.s_flown = self.s_flown + cmd.v[:, 0] * dt
        self.x_target = self.target_states(self.s_target)
        return u

    def _process_noise(self, k):
        """Step ``k``'s keyed process noise of the active slots (m, 2), standard normals.

        ``keyed.normal(_PROCESS, k, pid[:, None, None], arange(n)[None, :, None], arange(2))``
        at the active slots. The draws depend on the keys only, never on the state: step
        ``k + 1``'s are drawn in a helper thread while the rest of step ``k`` runs (the hash
        kernel and the ufuncs release the GIL), the same numbers.
        """
        ahead, self._noise_ahead = self._noise_ahead, None
        if ahead is not None and ahead[0] == k and self._helper[1] == os.getpid():
            z = ahead[1].result()
        else:
            z = self.keyed.rows((_PROCESS, k), self._act_pid, self._act_agent, 2)
        if k + 1 < self.T:
            if self._helper is None or self._helper[1] != os.getpid():  # none yet, or a forked child
                self._helper = _one_thread("platoon-noise")
            self._noise_ahead = (k + 1, self._helper[0].submit(
                self.keyed.rows, (_PROCESS, k + 1), self._act_pid, self._act_agent, 2))
        return z

    def predict(self, u) -> None:
        """The estimator's prediction over the step.

        Parameters
        ----------
        u : numpy.ndarray, shape (B, n, 2)
            Commanded inputs ``[v, omega]`` (m/s, rad/s).
        """
        self.ekf.predict(u.reshape(self.Be, self.ne, 2), self.dt, self.substeps)

    def update_due(self) -> bool:
        """Whether the step being finished ends an update interval."""
        return (self.k + 1) % self.upd_every == 0 and self.upd < self.n_upd

    def measurements(self):
        """GPS (leaders, when due), altimeters and radar pairs in range at the end of the step."""
        from platoon.sensors import _measure, find_radar_pairs, gps_due

        sc, ec = self.config.sensors, self.config.estimator
        t1 = (self.k + 1) * self.dt
        self._gps_now = due = gps_due(t1, sc.gps_interval_s, ec.update_interval_s)
        xe_true = self.x.reshape(self.Be, self.ne, 4)
        pb, pi, pj = find_radar_pairs(xe_true, self.active_e, sc.sensing_range_m, self.topology,
                                      platoon_of_slot=self.slot_platoon)
        states = None
        if pb.size and self.B * self.n >= KERNEL_MIN_SIZE:  # gathered and checked in one pass
            from platoon.fleet_kernels import pair_rows

            xi, xj = np.empty((pb.size, 4)), np.empty((pb.size, 4))
            keep, kept = pair_rows(xe_true, pb, pi, pj, RADAR_MIN_RANGE_M, xi, xj)
            if kept < pb.size:
                pb, pi, pj, xi, xj = pb[keep], pi[keep], pj[keep], xi[keep], xj[keep]
            states = (xi, xj)
        elif pb.size:
            keep = np.linalg.norm(xe_true[pb, pi, :3] - xe_true[pb, pj, :3], axis=-1) > RADAR_MIN_RANGE_M
            pb, pi, pj = pb[keep], pi[keep], pj[keep]
        keyed = self.keyed is not None
        # Keyed streams: the model values here (no draws), the keyed noise added below.
        meas = _measure(xe_true, self.active_e, self.noise, np.random.default_rng(0) if keyed else self.rng,
                        (self.leader_mask & due).reshape(self.Be, self.ne), True, (pb, pi, pj), states,
                        "3d", self.fns, keyed)
        return _keyed_measurements(meas, self.keyed, self.upd, self.pid, self.noise) if keyed else meas

    def correct(self, meas) -> None:
        """The estimator's update (Eq. 3), recorded.

        Parameters
        ----------
        meas : platoon.sensors.Measurements
            The step's measurements.
        """
        info = self.ekf.update(meas)
        self.recorder.update(self.upd, info, self._gps_now)
        self.upd += 1

    def monitor(self) -> None:
        """Each monitor's ``step`` at the end of the step, on the true states.

        Every ``recording.monitor_interval_s`` only.
        """
        if (self.k + 1) % self.monitor_every:
            return
        t1 = (self.k + 1) * self.dt
        for m in self.monitors:
            m.step(t1, self.x, self.active)

    def record(self) -> None:
        """The recorder's copy of the state after ``k`` steps."""
        self.recorder.state(self.k, self.x, self.ekf, self.x_target, self.r_d)

    def finish(self):
        """Complete the records: the final r_d, NEES, separations and collisions."""
        pool = self.__dict__.pop("_overlap_pool", None)
        if pool and pool[1] == os.getpid():
            pool[0].shutdown(wait=True)
        if self._helper is not None:
            if self._helper[1] == os.getpid():
                self._helper[0].shutdown(wait=True)
            self._helper = self._noise_ahead = None
        if self.dynamic:
            self.recorder.r_d(self.T, self._dynamic_r_d())
        return self.recorder.finish(self.active, self.leader_target,
                                    self.config.collision_distance_m, self.dt)


def simulate(config: ScenarioConfig, *, seed=None, progress=False, monitors=(), functions=None,
             stream_to=None):
    """Run a scenario.

    Parameters
    ----------
    config : ScenarioConfig
        The scenario (:func:`platoon.config.load_scenario`).
    seed : int, optional
        Seed of the run (0 .. 2**64 - 1, :func:`analysis.checks.check_seed`); default
        ``config.seed``. The seed and the memory the run needs
        (:func:`platoon.memory.check_memory`) are checked before any work.
    progress : bool
        Show a tqdm progress bar on stderr.
    monitors : sequence
        Objects with ``step(t (s), x_true (B, n, 4), active (B, n))``, called every
        ``recording.monitor_interval_s``, and ``report() -> dict``, stored in the result.
    functions : GeneratedFunctions, optional
        Default :func:`platoon.loader.load_functions`.
    stream_to : str or pathlib.Path, optional
        An existing folder: the records stream into it as ``chunk-NNNNNN.nc`` files while the
        run goes (memory holds one chunk, ``recording.chunk_s``), and a
        :class:`platoon.results.StreamedResult` is returned.

    Returns
    -------
    platoon.results.SimulationResult or platoon.results.StreamedResult
        Records every ``recording.interval_s``.
    """
    if not isinstance(config, ScenarioConfig):
        raise TypeError(f"config must be a ScenarioConfig, got {type(config).__name__}")
    from analysis.checks import check_seed
    from platoon.memory import check_memory

    seed = check_seed(config.seed if seed is None else seed)
    monitors = _check_monitors(monitors)
    if stream_to is not None and not Path(stream_to).is_dir():
        raise ValueError(f"stream_to must be an existing folder, got {str(stream_to)!r}")
    check_memory(config)
    from platoon.loader import load_functions
    from platoon.results import SimulationResult, StreamedResult

    wall0 = time.perf_counter()
    fns = load_functions() if functions is None else functions
    sim = Simulation(config, seed=seed, monitors=monitors, functions=fns, stream_to=stream_to)
    _run_steps(sim, config.name if progress else None)
    rec, collisions = sim.finish()
    wall = time.perf_counter() - wall0
    reports = [{"monitor": type(m).__name__, "report": m.report()} for m in monitors]
    if rec is not None:
        return SimulationResult.from_records(
            config, rec, seed=int(seed), paths=sim.paths, active=sim.active, collisions=collisions,
            wall_time_s=wall, monitors=reports, functions_key=str(getattr(fns, "key", "")),
        )
    rc = sim.recorder
    if stream_to is None:
        ds = _join_parts(rc.parts)
        ds.attrs.update(rc.attrs, wall_time_s=float(wall), collisions=json.dumps(collisions),
                        monitors=json.dumps(reports, default=_json_default))
        ds.attrs.pop("chunk", None)
        return SimulationResult(ds)
    summary = rc.acc.summary(rc.attrs, collisions=collisions, wall_time_s=wall, monitors=reports)
    summary["recording"] = {"interval_s": rc.every * config.dt_s, "chunks": rc.n_chunks,
                            "samples": len(rc.steps), "folder": str(stream_to)}
    return StreamedResult(stream_to, summary)


def _run_steps(sim, progress_name=None):
    """Advance ``sim`` through all its steps; a tqdm bar on stderr named ``progress_name`` if given."""
    T = sim.T
    bar = None
    if progress_name is not None:
        from tqdm import tqdm

        bar = tqdm(total=T, desc=progress_name, unit="step", file=sys.stderr, leave=False)
    for k in range(T):
        sim.step()
        if bar is not None and (k % 50 == 49 or k == T - 1):
            bar.update(k + 1 - bar.n)
    if bar is not None:
        bar.close()


def _join_parts(parts):
    """One dataset from the recorder's in-memory chunks (``time`` and ``update_time`` joined)."""
    import xarray as xr

    ds = xr.concat(parts, dim="time", data_vars="minimal", coords="minimal", compat="override",
                   join="override", combine_attrs="override")
    upd = xr.concat([p[[k for k in p.data_vars if "update_time" in p[k].dims]] for p in parts],
                    dim="update_time", data_vars="minimal", coords="minimal", compat="override",
                    join="override", combine_attrs="override")
    for k in upd.data_vars:
        ds[k] = upd[k]
    return ds


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serializable: {type(o).__name__}")
