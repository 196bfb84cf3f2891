"""Compiled kernels of the fleet stages (numba), the same arithmetic as their NumPy originals.

Each kernel does, element by element and in the same order, what a NumPy expression of
:mod:`platoon.simulate` or :mod:`platoon.deferred` does over whole arrays, without the
temporaries: the results are bit for bit the NumPy ones (no fast-math, no reassociation;
``tests/platoon/test_fleet_kernels.py`` compares them). This module imports numba; the
modules that use it import it inside their functions, so ``import platoon`` stays light. The
kernels are compiled on first use and cached on disk (``cache=True``).

Kernels
-------
``keyed_uniforms(h0, k1, k2, ncomp, u1, u2)``
    The two uniforms of :meth:`platoon.simulate.KeyedNormals.normal` for the keys
    ``(prefix..., k1[i], k2[i], c)``, ``c < ncomp`` (``ncomp = 0``: no component key), ``h0``
    the hash after the scalar prefix keys; written to ``u1``, ``u2`` of shape
    ``(m, max(ncomp, 1))``.
``invariant_substep(x_next, x, qi, active, x_out, acc, first)``
    One substep of the invariant prediction per slot: the estimates
    ``x_out = where(active, x_next, x)`` and ``Q_acc <- Q_acc + 0.5 (Qd + Qd^T)``
    (``Q_acc <- ...`` if ``first``) with ``Qd = qi * active``; ``x_next``, ``x``, ``x_out``
    (m, 4), ``qi (m, 16)``, ``active (m,)``, ``acc (m, 4, 4)``.
``wrap_angles(a)``
    :func:`analysis.angles.wrap_angle` of a 2-D array, in place.
``noisy_inputs(u, z, q, inactive, out)``, ``step_states(x, k, h, out, wrap)``
    The truth stage's ``u + z q`` (zero on inactive slots) and ``x + k h`` (heading wrapped).
``fleet_pairs(xt, active, collision, t0, sep, min_sep, first)``
    The records' separations, smallest pair distances and first collisions.
``nees_xy_fleet(xt, xe, cov, active, nees)``
    The records' x-y NEES, and whether an active x-y covariance is not positive definite.
``straight_offsets(...)``, ``straight_arcs(...)``
    The elementwise parts of :func:`platoon.metrics.path_errors` on straight paths.

:func:`load` compiles or loads them all for the layouts the simulation uses.
"""
from __future__ import annotations

import numba
import numpy as np

__all__ = ["keyed_uniforms", "invariant_substep", "wrap_angles", "noisy_inputs", "step_states",
           "fleet_pairs", "nees_xy_fleet", "straight_offsets", "straight_arcs", "load"]

_G = np.uint64(0x9E3779B97F4A7C15)
_C = np.uint64(0x632BE59BD9B4E019)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_ONE, _TWO = np.uint64(1), np.uint64(2)
_SCALE = 2.0**-53


@numba.njit(cache=True, inline="always")
def _mix(h):
    # SplitMix64's finalizer (platoon.simulate._mix), wrapping uint64 arithmetic.
    h = (h ^ (h >> _S30)) * _M1
    h = (h ^ (h >> _S27)) * _M2
    return h ^ (h >> _S31)


@numba.njit(cache=True, nogil=True)
def keyed_uniforms(h0, k1, k2, ncomp, u1, u2):  # pragma: no cover - compiled
    """Uniforms of :meth:`platoon.simulate.KeyedNormals.normal` (module docstring)."""
    m = k1.shape[0]
    for i in range(m):
        h = _mix(h0 ^ (np.uint64(k1[i]) * _G + _C))
        h = _mix(h ^ (np.uint64(k2[i]) * _G + _C))
        if ncomp == 0:
            u1[i, 0] = (np.float64(_mix(h ^ _ONE) >> _S11) + 0.5) * _SCALE
            u2[i, 0] = np.float64(_mix(h ^ _TWO) >> _S11) * _SCALE
        else:
            for c in range(ncomp):
                hc = _mix(h ^ (np.uint64(c) * _G + _C))
                u1[i, c] = (np.float64(_mix(hc ^ _ONE) >> _S11) + 0.5) * _SCALE
                u2[i, c] = np.float64(_mix(hc ^ _TWO) >> _S11) * _SCALE


@numba.njit(cache=True, nogil=True)
def invariant_substep(x_next, x, qi, active, x_out, acc, first):  # pragma: no cover - compiled
    """One substep of the invariant prediction, in place (module docstring)."""
    m = qi.shape[0]
    for i in range(m):
        a = active[i]
        for k in range(4):
            x_out[i, k] = x_next[i, k] if a else x[i, k]
        w = 1.0 if a else 0.0
        for r in range(4):
            for c in range(4):
                s = 0.5 * (qi[i, 4 * r + c] * w + qi[i, 4 * c + r] * w)
                if first:
                    acc[i, r, c] = s
                else:
                    acc[i, r, c] = acc[i, r, c] + s


_PI = np.pi
_TWO_PI = 2.0 * np.pi


@numba.njit(cache=True, inline="always")
def _wrap(v):
    # analysis.angles.wrap_angle of one angle: inside (-pi, pi] as it is, else
    # pi - mod(pi - v, 2 pi) with NumPy's floored mod (fmod moved into [0, 2 pi)), + 2 pi at
    # or below -pi. NaN stays NaN, an infinite angle gives NaN.
    if v > -_PI and v <= _PI:
        return v
    m = np.fmod(_PI - v, _TWO_PI)
    if m != 0.0:
        if m < 0.0:
            m += _TWO_PI
    else:
        m = 0.0
    o = _PI - m
    if o <= -_PI:
        o = o + _TWO_PI
    return o


@numba.njit(cache=True, nogil=True)
def wrap_angles(a):  # pragma: no cover - compiled
    """:func:`analysis.angles.wrap_angle` of a 2-D array, in place, bit for bit."""
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            a[i, j] = _wrap(a[i, j])


@numba.njit(cache=True, nogil=True)
def noisy_inputs(u, z, q, inactive, out):  # pragma: no cover - compiled
    """``out = u + z * q`` per row, 0 on the inactive rows: ``u``, ``z``, ``out`` (m, 2)."""
    for i in range(u.shape[0]):
        for k in range(2):
            out[i, k] = 0.0 if inactive[i] else u[i, k] + z[i, k] * q[k]


@numba.njit(cache=True, nogil=True)
def step_states(x, k, h, out, wrap):  # pragma: no cover - compiled
    """``out = x + k * h`` (m, 4), the heading (column 3) wrapped if ``wrap``."""
    for i in range(x.shape[0]):
        for c in range(4):
            out[i, c] = x[i, c] + k[i, c] * h
        if wrap:
            out[i, 3] = _wrap(out[i, 3])


@numba.njit(cache=True, nogil=True)
def fleet_pairs(xt, active, collision, t0, sep, min_sep, first):  # pragma: no cover - compiled
    """Separations, smallest pair distance and first collisions of recorded states, in place.

    The arithmetic of :func:`platoon.simulate._finish_records` (3-D distances to the
    predecessor ``sqrt((dx^2 + dy^2) + dz^2)``, NumPy's ``norm``; between the pairs
    ``sqrt((dx^2 + dz^2) + dy^2)``, the order of NumPy's ``einsum`` over three components):
    ``xt (T, B, n, 4)`` true states, ``active (B, n)``;
    writes ``sep[t, b, i]`` (distance to slot ``i - 1``, ``i >= 1``; NaN if inactive),
    ``min_sep[t, b]`` (smallest distance over the active pairs ``i < j``; NaN if none or not
    finite) and, for each pair ``p`` (``numpy.triu_indices`` order) without one yet
    (``first[b, p] < 0``), the first ``t0 + t`` at which its distance is below ``collision``.
    """
    T, B, n = xt.shape[0], xt.shape[1], xt.shape[2]
    for t in range(T):
        for b in range(B):
            for i in range(1, n):
                if active[b, i]:
                    dx = xt[t, b, i, 0] - xt[t, b, i - 1, 0]
                    dy = xt[t, b, i, 1] - xt[t, b, i - 1, 1]
                    dz = xt[t, b, i, 2] - xt[t, b, i - 1, 2]
                    sep[t, b, i] = np.sqrt((dx * dx + dy * dy) + dz * dz)
                else:
                    sep[t, b, i] = np.nan
            m = np.inf
            p = 0
            for i in range(n - 1):
                for j in range(i + 1, n):
                    if active[b, i] and active[b, j]:
                        dx = xt[t, b, i, 0] - xt[t, b, j, 0]
                        dy = xt[t, b, i, 1] - xt[t, b, j, 1]
                        dz = xt[t, b, i, 2] - xt[t, b, j, 2]
                        d = np.sqrt((dx * dx + dz * dz) + dy * dy)
                        if d != d or m != m:
                            m = np.nan
                        elif d < m:
                            m = d
                        if d < collision and first[b, p] < 0:
                            first[b, p] = t0 + t
                    p += 1
            min_sep[t, b] = m if np.isfinite(m) else np.nan


@numba.njit(cache=True, nogil=True, error_model="numpy")  # x / 0 gives inf or NaN, as NumPy
def nees_xy_fleet(xt, xe, cov, active, nees):  # pragma: no cover - compiled
    """The records' x-y NEES, in place; whether an active x-y covariance is not definite.

    ``xt``, ``xe`` (T, B, n, 4) true and estimated states, ``cov`` (T, 3, B, n) the entries
    ``[var px, var py, cov px-py]``, ``active (B, n)``; ``nees[t, b, i] = (vy ex ex - 2 cxy ex
    ey + vx ey ey) / (vx vy - cxy cxy)`` in the order of :func:`platoon.simulate._finish_records`.
    """
    bad = False
    T, B, n = xt.shape[0], xt.shape[1], xt.shape[2]
    for t in range(T):
        for b in range(B):
            for i in range(n):
                vx, vy, cxy = cov[t, 0, b, i], cov[t, 1, b, i], cov[t, 2, b, i]
                ex = xt[t, b, i, 0] - xe[t, b, i, 0]
                ey = xt[t, b, i, 1] - xe[t, b, i, 1]
                det = vx * vy - cxy * cxy
                nees[t, b, i] = (vy * ex * ex - 2.0 * cxy * ex * ey + vx * ey * ey) / det
                if active[b, i] and not (vx > 0 and vy > 0 and det > 0):
                    bad = True
    return bad


@numba.njit(cache=True, nogil=True)
def straight_offsets(p, sb, start, d, angle, active, ws, e, h):  # pragma: no cover - compiled
    """The elementwise part of :func:`platoon.metrics.path_errors` on straight paths.

    ``p (T, B, n, 2)`` positions; for platoon ``sb[q]`` on the line from ``start[q]`` along
    ``d[q]`` (heading ``angle[q]``): ``ws[q, t n + i] = p - start`` (the rows of the arclength's
    matrix product), the cross-track error ``e = d0 w1 - d1 w0`` and the heading ``h``, NaN
    where the slot is inactive or its position not finite.
    """
    T, n = p.shape[0], p.shape[2]
    for q in range(sb.shape[0]):
        b = sb[q]
        for t in range(T):
            for i in range(n):
                px, py = p[t, b, i, 0], p[t, b, i, 1]
                w0 = px - start[q, 0]
                w1 = py - start[q, 1]
                ws[q, t * n + i, 0] = w0
                ws[q, t * n + i, 1] = w1
                if active[b, i] and np.isfinite(px) and np.isfinite(py):
                    e[t, b, i] = d[q, 0] * w1 - d[q, 1] * w0
                    h[t, b, i] = angle[q]
                else:
                    e[t, b, i] = np.nan
                    h[t, b, i] = np.nan


@numba.njit(cache=True, nogil=True)
def straight_arcs(arc, p, sb, active, s):  # pragma: no cover - compiled
    """``s[t, sb[q], i] = arc[q, t n + i]`` where the slot is active and finite, else NaN."""
    T, n = p.shape[0], p.shape[2]
    for q in range(sb.shape[0]):
        b = sb[q]
        for t in range(T):
            for i in range(n):
                if active[b, i] and np.isfinite(p[t, b, i, 0]) and np.isfinite(p[t, b, i, 1]):
                    s[t, b, i] = arc[q, t * n + i]
                else:
                    s[t, b, i] = np.nan


def load() -> None:
    """Compile or load every kernel for the array layouts the simulation passes.

    Called by :class:`platoon.simulate.Simulation` with the setup of a fleet, so that no
    compilation or cache load happens inside the loop (the first kernel call of a process
    also initializes numba's runtime, about half a second).
    """
    z = np.zeros
    b2, i1, z3, z4 = np.ones((2, 2), bool), z(1, np.int64), z((1, 2, 2)), z((2, 4))
    keyed_uniforms(np.uint64(0), z(1, np.int64), z(1, np.int64), 2, z((1, 2)), z((1, 2)))
    invariant_substep(z4, z4, z((2, 16)), z(2, bool), z4, z((2, 4, 4)), True)
    wrap_angles(z((2, 1)))
    wrap_angles(z((2, 4))[:, 3:])  # a column of a wider array
    noisy_inputs(z((2, 2)), z((2, 2)), z(2), z((2, 2), bool)[:, 0], z((2, 2)))
    step_states(z4, z4, 0.1, z4, True)
    fleet_pairs(z((1, 1, 2, 4)), b2[:1], 1.0, 0, z((1, 1, 2)), z((1, 1)), z((1, 1), np.int64))
    nees_xy_fleet(z((1, 2, 2, 4)), z((1, 2, 2, 4)), np.ones((1, 2, 3, 2)).transpose(0, 2, 1, 3), b2, z3)
    straight_offsets(z((1, 2, 2, 2)), i1, z((1, 2)), z((1, 2)), z(1), b2, z((1, 2, 2)), z3, z3)
    straight_arcs(z((1, 4, 1))[..., 0], z((1, 2, 2, 2)), i1, b2, z3)

