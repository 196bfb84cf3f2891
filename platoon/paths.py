"""Paths a platoon flies (SPEC section 4): figure-8, straight line, circle, waypoint polyline.

Every path is parametrized by arclength ``s`` (m) and offers, for arrays ``s`` of shape
``(k,)``: ``point(s) -> (k, 2)`` (m), ``heading(s) -> (k,)`` (rad, from +x,
counter-clockwise, in (-pi, pi]), ``curvature(s) -> (k,)`` (1/m, positive turning left) and
``project(p (k, 2)) -> (s, e)``: the arclength of the nearest point of the path and the signed
cross-track error ``e`` (m, positive to the left of the direction of travel). Closed paths
wrap ``s`` modulo ``length``; open ones extend their end segments beyond ``[0, length]``.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from analysis.angles import wrap_angle

__all__ = ["Path", "Straight", "Circle", "Figure8", "Polyline"]


def _as_s(s):
    s = np.asarray(s, dtype=float)
    if s.ndim > 1:
        raise ValueError(f"arclength s must be a scalar or a 1-D array (m), got shape {s.shape}")
    return np.atleast_1d(s)


def _as_points(p):
    p = np.asarray(p, dtype=float)
    if p.ndim == 1 and p.shape == (2,):
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"points must have shape (k, 2) (m), got {p.shape}")
    return p


def _check_point(name, value):
    """A point ``[x, y]`` as a float array, shape (2,).

    Parameters
    ----------
    name : str
        The parameter's name in the message (``"start"``, ``"center"``).
    value : array_like, shape (2,)
        The point (m).

    Returns
    -------
    numpy.ndarray, shape (2,)
        The point (m).

    Raises
    ------
    ValueError
        Not two finite numbers.
    """
    point = np.asarray(value, dtype=float)
    if point.shape != (2,) or not np.all(np.isfinite(point)):
        raise ValueError(f"{name} must be two finite numbers [x, y] (m), got {point!r}")
    return point


def _check_positive(name, value):
    """Refuse a length that is not a Python number > 0.

    Parameters
    ----------
    name : str
        The parameter's name in the message (``"length"``, ``"radius"``, ``"width"``).
    value : float
        The length (m).

    Raises
    ------
    ValueError
        Not an ``int`` or ``float`` > 0.
    """
    if not (isinstance(value, (int, float)) and value > 0):
        raise ValueError(f"{name} must be a number > 0 (m), got {value!r}")


def _project_segments(p, a, b, s_a, chunk=4096):
    """Nearest point of segments ``a[m] -> b[m]`` (m, 2) to each of ``p`` (k, 2).

    Returns ``(s, e, d)``: arclength (``s_a`` plus the distance along the segment), signed
    cross-track error (left positive) and distance, each ``(k,)``.
    """
    d = b - a
    L2 = np.einsum("mi,mi->m", d, d)
    L = np.sqrt(L2)
    s_out = np.empty(len(p))
    e_out = np.empty(len(p))
    dist_out = np.empty(len(p))
    for start in range(0, len(p), chunk):
        q = p[start:start + chunk]
        w = q[:, None, :] - a[None, :, :]  # (k, m, 2)
        t = np.clip(np.einsum("kmi,mi->km", w, d) / np.where(L2 > 0, L2, 1.0), 0.0, 1.0)
        foot = a[None] + t[..., None] * d[None]
        r = q[:, None, :] - foot
        dist2 = np.einsum("kmi,kmi->km", r, r)
        j = np.argmin(dist2, axis=1)
        rows = np.arange(len(q))
        tj = t[rows, j]
        cross = d[j, 0] * w[rows, j, 1] - d[j, 1] * w[rows, j, 0]
        s_out[start:start + chunk] = s_a[j] + tj * L[j]
        dist_out[start:start + chunk] = np.sqrt(dist2[rows, j])
        e_out[start:start + chunk] = np.sign(cross) * dist_out[start:start + chunk]
    return s_out, e_out, dist_out


class Path:
    """Base class: an arclength-parametrized planar curve.

    Attributes
    ----------
    length : float
        Arclength of the path (m).
    closed : bool
        Whether ``s`` wraps modulo ``length``.
    """

    length: float
    closed: bool

    def _periodic_s(self, s):
        # An arclength (m), reduced modulo the length on a closed path (not an angle).
        s = _as_s(s)
        return np.mod(s, self.length) if self.closed else s

    def point(self, s: ArrayLike) -> np.ndarray:
        """Points of the path.

        Parameters
        ----------
        s : float or array_like, shape (k,)
            Arclength (m).

        Returns
        -------
        numpy.ndarray, shape (k, 2)
            Points (m).
        """
        raise NotImplementedError

    def heading(self, s: ArrayLike) -> np.ndarray:
        """Direction of travel.

        Parameters
        ----------
        s : float or array_like, shape (k,)
            Arclength (m).

        Returns
        -------
        numpy.ndarray, shape (k,)
            Heading (rad, from +x, counter-clockwise), in (-pi, pi].
        """
        raise NotImplementedError

    def curvature(self, s: ArrayLike) -> np.ndarray:
        """Signed curvature.

        Parameters
        ----------
        s : float or array_like, shape (k,)
            Arclength (m).

        Returns
        -------
        numpy.ndarray, shape (k,)
            Curvature (1/m), positive turning left.
        """
        raise NotImplementedError

    def project(self, p: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Nearest point of the path.

        Parameters
        ----------
        p : array_like, shape (k, 2)
            Points (m).

        Returns
        -------
        s : numpy.ndarray, shape (k,)
            Arclength of the nearest path point (m), in ``[0, length)`` for a closed path.
        e : numpy.ndarray, shape (k,)
            Signed cross-track error (m), positive to the left of the direction of travel.
        """
        raise NotImplementedError


class Straight(Path):
    """Straight line from ``start`` in direction ``heading`` (open).

    Parameters
    ----------
    start : array_like, shape (2,)
        Start point (m).
    heading : float
        Direction (rad, from +x, counter-clockwise).
    length : float
        Nominal length (m); ``point`` extends the line beyond it.
    """

    closed = False

    def __init__(self, start: ArrayLike = (0.0, 0.0), heading: float = 0.0,
                 length: float = 10000.0) -> None:
        start = _check_point("start", start)
        _check_positive("length", length)
        self.start = start
        self.angle = float(heading)
        self.direction = np.array([math.cos(heading), math.sin(heading)])
        self.length = float(length)

    def point(self, s: ArrayLike) -> np.ndarray:
        """Points ``(k, 2)`` (m) at arclengths ``s`` (m); same parameters as :meth:`Path.point`."""
        s = _as_s(s)
        return self.start[None, :] + s[:, None] * self.direction[None, :]

    def heading(self, s: ArrayLike) -> np.ndarray:
        """Headings ``(k,)`` (rad, in (-pi, pi]); same parameters as :meth:`Path.heading`."""
        return np.full(_as_s(s).shape, wrap_angle(self.angle))

    def curvature(self, s: ArrayLike) -> np.ndarray:
        """Curvatures ``(k,)`` (1/m); same parameters as :meth:`Path.curvature`."""
        return np.zeros(_as_s(s).shape)

    def project(self, p: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Nearest path points ``(s, e)`` (m); same parameters as :meth:`Path.project`."""
        w = _as_points(p) - self.start
        s = w @ self.direction
        e = self.direction[0] * w[:, 1] - self.direction[1] * w[:, 0]
        return s, e


class Circle(Path):
    """Circle of ``radius`` about ``center``, starting at angle 0 (closed).

    Parameters
    ----------
    center : array_like, shape (2,)
        Centre (m).
    radius : float
        Radius (m), > 0.
    clockwise : bool
        Direction of travel.

    Examples
    --------
    >>> c = Circle(center=(0.0, 0.0), radius=100.0)
    >>> c.point([0.0, 0.5 * math.pi * 100.0]).round(6)      # a quarter turn anti-clockwise
    array([[100.,   0.],
           [  0., 100.]])
    >>> s, e = c.project([[0.0, 110.0]])                    # 10 m outside: to the right
    >>> round(float(s[0]), 3), round(float(e[0]), 3)
    (157.08, -10.0)
    """

    closed = True

    def __init__(self, center: ArrayLike = (0.0, 0.0), radius: float = 200.0,
                 clockwise: bool = False) -> None:
        center = _check_point("center", center)
        _check_positive("radius", radius)
        self.center = center
        self.radius = float(radius)
        self.clockwise = bool(clockwise)
        self.sign = -1.0 if clockwise else 1.0
        self.length = 2 * math.pi * self.radius

    def point(self, s: ArrayLike) -> np.ndarray:
        """Points ``(k, 2)`` (m) at arclengths ``s`` (m); same parameters as :meth:`Path.point`."""
        th = self.sign * self._periodic_s(s) / self.radius
        return self.center[None, :] + self.radius * np.stack([np.cos(th), np.sin(th)], axis=1)

    def heading(self, s: ArrayLike) -> np.ndarray:
        """Headings ``(k,)`` (rad, in (-pi, pi]); same parameters as :meth:`Path.heading`."""
        th = self.sign * self._periodic_s(s) / self.radius
        return wrap_angle(th + self.sign * math.pi / 2)

    def curvature(self, s: ArrayLike) -> np.ndarray:
        """Curvatures ``(k,)`` (1/m); same parameters as :meth:`Path.curvature`."""
        return np.full(_as_s(s).shape, self.sign / self.radius)

    def project(self, p: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Nearest path points ``(s, e)`` (m); same parameters as :meth:`Path.project`."""
        w = _as_points(p) - self.center
        th = np.arctan2(w[:, 1], w[:, 0])
        s = np.mod(self.sign * th * self.radius, self.length)
        d = np.hypot(w[:, 0], w[:, 1])
        return s, self.sign * (self.radius - d)


class Polyline(Path):
    """Polyline through waypoints, open or closed.

    Parameters
    ----------
    waypoints : array_like, shape (m, 2)
        Vertices (m), at least two distinct.
    closed : bool
        Join the last vertex back to the first.
    """

    def __init__(self, waypoints: ArrayLike, closed: bool = False) -> None:
        w = np.asarray(waypoints, dtype=float)
        if w.ndim != 2 or w.shape[1] != 2 or not np.all(np.isfinite(w)):
            raise ValueError(f"waypoints must have shape (m, 2) with finite values (m), got {w.shape}")
        keep = np.ones(len(w), bool)
        keep[1:] = np.any(np.diff(w, axis=0) != 0, axis=1)
        w = w[keep]
        if closed and len(w) > 1 and np.all(w[0] == w[-1]):
            w = w[:-1]
        if len(w) < 2:
            raise ValueError(f"waypoints must hold at least two distinct points, got {len(w)}")
        self.closed = bool(closed)
        self.waypoints = w
        self._a = w if closed else w[:-1]
        self._b = np.roll(w, -1, axis=0) if closed else w[1:]
        seg = self._b - self._a
        self._L = np.hypot(seg[:, 0], seg[:, 1])
        self._dir = seg / self._L[:, None]
        self._s0 = np.concatenate([[0.0], np.cumsum(self._L)[:-1]])
        self._angle = wrap_angle(np.arctan2(seg[:, 1], seg[:, 0]))
        self.length = float(np.sum(self._L))

    def _segment(self, s):
        s = self._periodic_s(s)
        j = np.clip(np.searchsorted(self._s0, s, side="right") - 1, 0, len(self._L) - 1)
        return s, j

    def point(self, s: ArrayLike) -> np.ndarray:
        """Points ``(k, 2)`` (m) at arclengths ``s`` (m); same parameters as :meth:`Path.point`."""
        s, j = self._segment(s)
        return self._a[j] + (s - self._s0[j])[:, None] * self._dir[j]

    def heading(self, s: ArrayLike) -> np.ndarray:
        """Headings ``(k,)`` (rad, in (-pi, pi]); same parameters as :meth:`Path.heading`."""
        _, j = self._segment(s)
        return self._angle[j]

    def curvature(self, s: ArrayLike) -> np.ndarray:
        """Curvatures ``(k,)`` (1/m); same parameters as :meth:`Path.curvature`."""
        # Straight segments; the corners are turns of zero length (curvature not defined there).
        return np.zeros(_as_s(s).shape)

    def project(self, p: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Nearest path points ``(s, e)`` (m); same parameters as :meth:`Path.project`."""
        s, e, _ = _project_segments(_as_points(p), self._a, self._b, self._s0)
        if self.closed:
            s = np.mod(s, self.length)
        return s, e


class Figure8(Path):
    """The paper's figure-8 (Fig. 6-7): ``width`` along x by ``height`` along y (closed).

    ``x = cx + (W/2) sin t``, ``y = cy + (H/2) sin 2t`` for ``t`` in ``[0, 2 pi)`` (a Lissajous
    1:2 curve through the centre), parametrized by arclength through a dense table; the points
    returned are on the analytic curve.

    Parameters
    ----------
    width : float
        Extent along x (m), the paper's 1,200 m.
    height : float
        Extent along y (m), the paper's 400 m.
    center : array_like, shape (2,)
        Centre (m).
    samples : int
        Size of the arclength table.
    """

    closed = True

    def __init__(self, width: float = 1200.0, height: float = 400.0,
                 center: ArrayLike = (0.0, 0.0), samples: int = 20001) -> None:
        _check_positive("width", width)
        _check_positive("height", height)
        self.width, self.height = float(width), float(height)
        self.center = np.asarray(center, dtype=float)
        self._A, self._B = self.width / 2, self.height / 2
        t = np.linspace(0.0, 2 * math.pi, samples)
        speed = self._speed(t)
        ds = 0.5 * (speed[1:] + speed[:-1]) * np.diff(t)
        self._t = t
        self._s = np.concatenate([[0.0], np.cumsum(ds)])
        self.length = float(self._s[-1])
        # Dense polyline for projection (chord error below a millimetre).
        m = 8192
        tv = np.interp(np.linspace(0, self.length, m + 1), self._s, self._t)[:-1]
        self._verts = self._xy(tv)
        self._sv = np.linspace(0, self.length, m + 1)[:-1]
        self._tree = None

    def _speed(self, t):
        return np.hypot(self._A * np.cos(t), 2 * self._B * np.cos(2 * t))

    def _xy(self, t):
        return np.stack([self.center[0] + self._A * np.sin(t), self.center[1] + self._B * np.sin(2 * t)], axis=1)

    def _param(self, s):
        s = self._periodic_s(s)
        t = np.interp(s, self._s, self._t)
        # Two Newton steps on s(t) = s_i + trapezoid(speed) within the table interval: the
        # linear interpolation alone makes |dp/ds| deviate from 1 by ~1e-4.
        i = np.clip(np.searchsorted(self._t, t, side="right") - 1, 0, len(self._t) - 2)
        ti, si, vi = self._t[i], self._s[i], self._speed(self._t[i])
        for _ in range(2):
            v = self._speed(t)
            t = t - (si + 0.5 * (vi + v) * (t - ti) - s) / v
        return t

    def point(self, s: ArrayLike) -> np.ndarray:
        """Points ``(k, 2)`` (m) at arclengths ``s`` (m); same parameters as :meth:`Path.point`."""
        return self._xy(self._param(s))

    def heading(self, s: ArrayLike) -> np.ndarray:
        """Headings ``(k,)`` (rad, in (-pi, pi]); same parameters as :meth:`Path.heading`."""
        t = self._param(s)
        return wrap_angle(np.arctan2(2 * self._B * np.cos(2 * t), self._A * np.cos(t)))

    def curvature(self, s: ArrayLike) -> np.ndarray:
        """Curvatures ``(k,)`` (1/m); same parameters as :meth:`Path.curvature`."""
        t = self._param(s)
        dx, dy = self._A * np.cos(t), 2 * self._B * np.cos(2 * t)
        ddx, ddy = -self._A * np.sin(t), -4 * self._B * np.sin(2 * t)
        return (dx * ddy - dy * ddx) / np.hypot(dx, dy) ** 3

    def project(self, p: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Nearest path points ``(s, e)`` (m); same parameters as :meth:`Path.project`."""
        from scipy.spatial import cKDTree

        p = _as_points(p)
        if self._tree is None:
            self._tree = cKDTree(self._verts)
        m = len(self._verts)
        _, j = self._tree.query(p)
        best_s = np.empty(len(p))
        best_e = np.empty(len(p))
        best_d = np.full(len(p), np.inf)
        # The nearest vertex bounds the nearest point to its two adjacent segments.
        for a_idx in (j - 1, j):
            a_idx = np.mod(a_idx, m)
            b_idx = np.mod(a_idx + 1, m)
            a, b = self._verts[a_idx], self._verts[b_idx]
            d = b - a
            L2 = np.einsum("ki,ki->k", d, d)
            w = p - a
            t = np.clip(np.einsum("ki,ki->k", w, d) / L2, 0.0, 1.0)
            r = w - t[:, None] * d
            dist = np.hypot(r[:, 0], r[:, 1])
            cross = d[:, 0] * w[:, 1] - d[:, 1] * w[:, 0]
            better = dist < best_d
            best_d = np.where(better, dist, best_d)
            best_s = np.where(better, self._sv[a_idx] + t * np.sqrt(L2), best_s)
            best_e = np.where(better, np.sign(cross) * dist, best_e)
        return np.mod(best_s, self.length), best_e
