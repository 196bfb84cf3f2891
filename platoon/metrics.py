"""Metrics of a run: RMSE, covariance, NEES, NIS, separation, collisions, path following.

The covariance is given both as a variance and as a standard deviation, each named as such.

All functions take plain arrays (time first) so they serve a single platoon, a batch and a
fleet alike; :class:`platoon.results.SimulationResult` stores their outputs.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from platoon.paths import Path

__all__ = [
    "rmse",
    "path_errors",
    "path_frame_variance",
    "p_max",
    "pairwise_separation",
    "collisions_from_separation",
    "chi2_mean_bounds",
    "fraction_inside",
    "peak_deviation",
    "string_amplification",
]


def rmse(error: ArrayLike, axis: int = 0) -> np.ndarray:
    """Root-mean-square of ``error`` along ``axis``, ignoring NaN.

    Parameters
    ----------
    error : array_like
        Errors (any unit), e.g. ``(T, B, n)`` m.
    axis : int
        Axis to reduce (time).

    Returns
    -------
    numpy.ndarray
        Same unit as ``error``; NaN where every sample is NaN.

    Examples
    --------
    >>> round(float(rmse([3.0, -4.0, np.nan])), 6)     # sqrt((9 + 16) / 2), NaN ignored
    3.535534
    """
    e = np.asarray(error, dtype=float)
    with np.errstate(invalid="ignore"):
        cnt = np.sum(np.isfinite(e), axis=axis)
        ss = np.nansum(e**2, axis=axis)
        return np.where(cnt > 0, np.sqrt(ss / np.maximum(cnt, 1)), np.nan)


def path_errors(paths: Sequence[Path], positions: ArrayLike,
                active: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Path-following error of every agent with :meth:`platoon.paths.Path.project`.

    Parameters
    ----------
    paths : sequence of Path, length B
        Each platoon's path.
    positions : array_like, shape (T, B, n, 2)
        Horizontal positions (m).
    active : array_like of bool, shape (B, n)

    Returns
    -------
    s : numpy.ndarray, shape (T, B, n)
        Arclength of the nearest path point (m); NaN for inactive slots.
    cross_track : numpy.ndarray, shape (T, B, n)
        Signed cross-track error (m, left positive); NaN for inactive slots.
    heading : numpy.ndarray, shape (T, B, n)
        Path direction at the nearest point (rad).
    """
    p = np.asarray(positions, dtype=float)
    T, B, n, _ = p.shape
    s = np.full((T, B, n), np.nan)
    e = np.full((T, B, n), np.nan)
    h = np.full((T, B, n), np.nan)
    groups = {}
    for b, path in enumerate(paths):
        groups.setdefault(id(path), (path, []))[1].append(b)
    from platoon.paths import Straight

    straight = [g for g in groups.values() if type(g[0]) is Straight]
    if len(straight) > 1:  # a fleet of straight paths: all at once, no loop over platoons
        _straight_errors(straight, p, np.asarray(active, bool), s, e, h)
        groups = {k: g for k, g in groups.items() if type(g[0]) is not Straight}
    for path, bs in groups.values():
        bs = np.array(bs)
        sub = p[:, bs]  # (T, k, n, 2)
        mask = np.broadcast_to(np.asarray(active)[bs], sub.shape[:-1]) & np.all(np.isfinite(sub), axis=-1)
        ss, ee = path.project(sub[mask])
        tmp = np.full(sub.shape[:-1], np.nan)
        tmp[mask] = ss
        s[:, bs] = tmp
        tmp = np.full(sub.shape[:-1], np.nan)
        tmp[mask] = ee
        e[:, bs] = tmp
        tmp = np.full(sub.shape[:-1], np.nan)
        tmp[mask] = path.heading(ss)
        h[:, bs] = tmp
    return s, e, h


def _straight_errors(groups, p, active, s, e, h):
    """:func:`path_errors` of many :class:`platoon.paths.Straight` groups in one pass.

    The same arithmetic as :meth:`platoon.paths.Straight.project` (the arclength a matrix
    product per path, the cross-track error elementwise), filled into ``s``, ``e``, ``h``.
    """
    from analysis.angles import wrap_angle

    sb = np.concatenate([np.asarray(bs) for _, bs in groups])
    sizes = [len(bs) for _, bs in groups]
    start = np.repeat(np.stack([g[0].start for g in groups]), sizes, axis=0)  # (S, 2)
    d = np.repeat(np.stack([g[0].direction for g in groups]), sizes, axis=0)
    angle = np.repeat(wrap_angle(np.array([g[0].angle for g in groups])), sizes)
    T, _, n, _ = p.shape
    from platoon.sensors import KERNEL_MIN_SIZE

    if p.shape[1] * n >= KERNEL_MIN_SIZE:  # a fleet: compiled passes around the same product
        from platoon.fleet_kernels import straight_arcs, straight_offsets

        pc = np.ascontiguousarray(p)
        ws = np.empty((len(sb), T * n, 2))
        straight_offsets(pc, sb, start, d, angle, active, ws, e, h)
        straight_arcs(np.matmul(ws, d[:, :, None])[..., 0], pc, sb, active, s)
        return
    sub = p[:, sb]  # (T, S, n, 2)
    mask = active[sb][None] & np.all(np.isfinite(sub), axis=-1)
    w = sub - start[None, :, None, :]
    ws = np.ascontiguousarray(w.transpose(1, 0, 2, 3)).reshape(len(sb), T * n, 2)
    arc = np.matmul(ws, d[:, :, None])[..., 0].reshape(len(sb), T, n).transpose(1, 0, 2)
    cross = d[None, :, None, 0] * w[..., 1] - d[None, :, None, 1] * w[..., 0]
    s[:, sb] = np.where(mask, arc, np.nan)
    e[:, sb] = np.where(mask, cross, np.nan)
    h[:, sb] = np.where(mask, angle[None, :, None], np.nan)


def path_frame_variance(var_px: ArrayLike, var_py: ArrayLike, cov_pxpy: ArrayLike,
                        heading: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Position variance along and across the track: the x-y covariance rotated into the path.

    With ``t = [cos h, sin h]`` and ``c = [-sin h, cos h]``: ``var_along = t^T P t``,
    ``var_cross = c^T P c``.

    Parameters
    ----------
    var_px, var_py, cov_pxpy : array_like
        Entries of the 2x2 position covariance (m^2), same shape.
    heading : array_like
        Path direction (rad), same shape.

    Returns
    -------
    var_along, var_cross : numpy.ndarray
        Variances (m^2).
    """
    c, s = np.cos(heading), np.sin(heading)
    along = c * c * var_px + 2 * c * s * cov_pxpy + s * s * var_py
    cross = s * s * var_px - 2 * c * s * cov_pxpy + c * c * var_py
    return along, cross


def p_max(var_px: ArrayLike, var_py: ArrayLike, active: ArrayLike) -> np.ndarray:
    """The uncertainty P of Eq. 12: the largest px or py variance of a platoon's agents.

    Parameters
    ----------
    var_px, var_py : array_like, shape (T, B, n)
        Variances (m^2).
    active : array_like of bool, shape (B, n)

    Returns
    -------
    numpy.ndarray, shape (T, B)
        P (m^2).
    """
    v = np.fmax(np.asarray(var_px, float), np.asarray(var_py, float))
    v = np.where(np.asarray(active)[None], v, -np.inf)
    out = v.max(axis=-1)
    return np.where(np.isfinite(out), out, np.nan)


def pairwise_separation(x: ArrayLike, active: ArrayLike) -> np.ndarray:
    """Smallest 3-D distance between two agents of each platoon.

    Parameters
    ----------
    x : array_like, shape (B, n, 4)
        States (m, m, m, rad).
    active : array_like of bool, shape (B, n)

    Returns
    -------
    numpy.ndarray, shape (B,)
        Minimum separation (m); NaN for a platoon of one agent.
    """
    x = np.asarray(x, float)
    B, n, _ = x.shape
    if n < 2:
        return np.full(B, np.nan)
    i, j = np.triu_indices(n, 1)
    d = np.linalg.norm(x[:, i, :3] - x[:, j, :3], axis=-1)
    d = np.where(np.asarray(active)[:, i] & np.asarray(active)[:, j], d, np.inf)
    m = d.min(axis=1)
    return np.where(np.isfinite(m), m, np.nan)


def collisions_from_separation(min_separation: ArrayLike, distance: float) -> int:
    """Number of collision intervals: maximal runs of steps with separation below ``distance``.

    Parameters
    ----------
    min_separation : array_like, shape (T,) or (T, B)
        Separation time series (m).
    distance : float
        Collision distance (m).

    Returns
    -------
    int
    """
    below = np.asarray(min_separation, float) < distance
    if below.ndim == 1:
        below = below[:, None]
    starts = below[0].sum() + np.sum(below[1:] & ~below[:-1])
    return int(starts)


def chi2_mean_bounds(dof: int, count: int, probability: float = 0.95) -> tuple[float, float]:
    """Two-sided bounds of the mean of ``count`` chi-square samples of ``dof`` degrees.

    Parameters
    ----------
    dof : int
        Degrees of freedom of each sample (2 for x-y NEES).
    count : int
        Number of samples averaged.
    probability : float
        Coverage of the interval.

    Returns
    -------
    (float, float)
        Lower and upper bound of the mean (dimensionless).
    """
    from scipy.stats import chi2

    a = (1 - probability) / 2
    k = dof * count
    return float(chi2.ppf(a, k) / count), float(chi2.ppf(1 - a, k) / count)


def fraction_inside(samples: ArrayLike, dof: int, probability: float = 0.95) -> float:
    """Fraction of chi-square samples (NEES or NIS) inside their two-sided interval.

    Parameters
    ----------
    samples : array_like
        NEES or NIS values (NaN ignored).
    dof : int or array_like
        Degrees of freedom, scalar or one per sample.
    probability : float

    Returns
    -------
    float
    """
    from scipy.stats import chi2

    s = np.asarray(samples, float)
    d = np.broadcast_to(np.asarray(dof), s.shape)
    ok = np.isfinite(s) & (d > 0)
    if not ok.any():
        return float("nan")
    a = (1 - probability) / 2
    lo, hi = chi2.ppf(a, d[ok]), chi2.ppf(1 - a, d[ok])
    return float(np.mean((s[ok] >= lo) & (s[ok] <= hi)))


def peak_deviation(deviation, time, *, t_from: float = 0.0) -> np.ndarray:
    """Peak deviation of every agent about its mean: half the peak-to-peak value.

    For a steady oscillation (a leader weaving at one frequency, after the transient) it is
    the amplitude of each agent's oscillation.

    Parameters
    ----------
    deviation : array_like, shape (T, ...)
        A deviation per time step, e.g. the cross-track error ``(T, n)`` (m).
    time : array_like, shape (T,)
        Times (s).
    t_from : float
        Start of the window (s): only samples with ``time >= t_from`` count.

    Returns
    -------
    numpy.ndarray, shape (...)
        Same unit as ``deviation``.

    Examples
    --------
    >>> t = np.linspace(0.0, 10.0, 1001)
    >>> float(np.round(peak_deviation(3.0 + 2.0 * np.sin(2 * np.pi * t), t)[()], 6))
    2.0
    """
    e = np.asarray(deviation, dtype=float)
    t = np.asarray(time, dtype=float)
    if t.ndim != 1 or e.shape[:1] != t.shape:
        raise ValueError(f"deviation must have shape (T, ...) and time (T,), got {e.shape} and {t.shape}")
    window = t >= t_from
    if window.sum() < 2:
        raise ValueError(f"t_from={t_from!r} s leaves fewer than two samples (time ends at {t[-1]!r} s)")
    w = e[window]
    return 0.5 * (np.nanmax(w, axis=0) - np.nanmin(w, axis=0))


def string_amplification(peaks, axis: int = -1) -> np.ndarray:
    """Amplification from each agent to the next: ``peaks[k] / peaks[k - 1]``.

    Parameters
    ----------
    peaks : array_like, shape (..., n)
        Peak deviation of each agent, leader first (any unit).
    axis : int
        The agent axis.

    Returns
    -------
    numpy.ndarray, shape (..., n - 1)
        Ratios (-), to compare with ``|G(j w)|`` of :func:`analysis.strings.string_stability`.
    """
    p = np.moveaxis(np.asarray(peaks, dtype=float), axis, -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.moveaxis(p[..., 1:] / p[..., :-1], -1, axis)
