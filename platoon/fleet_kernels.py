"""Compiled kernels of the fleet stages (numba), the same arithmetic as their NumPy originals.

Each kernel does, element by element and in the same order, what a NumPy expression of
:mod:`platoon.simulate` or :mod:`platoon.deferred` does over whole arrays, without the
temporaries: the results are bit for bit the NumPy ones (no fast-math, no reassociation;
``tests/platoon/test_fleet_kernels.py`` compares them). This module imports numba; the
modules that use it import it inside their functions, so ``import platoon`` stays light. The
kernels are compiled on first use and cached on disk (``cache=True``).

Kernels
-------
``keyed_uniforms(h0, k1, k2, ncomp, u1, u2, angle=False)``
    The two uniforms of :meth:`platoon.simulate.KeyedNormals.normal` for the keys
    ``(prefix..., k1[i], k2[i], c)``, ``c < ncomp`` (``ncomp = 0``: no component key), ``h0``
    the hash after the scalar prefix keys; written to ``u1``, ``u2`` of shape
    ``(m, max(ncomp, 1))`` (``angle``: ``u2`` times ``2 pi``).
``gauss_add(a, b, scale, y, rows, out)``
    The Box-Muller tail ``sqrt(-2 a) b`` times ``scale`` added to ``y`` (``a = log u1``,
    ``b = cos(2 pi u2)`` from NumPy): :meth:`platoon.simulate.KeyedNormals.add_rows`.
``invariant_rows(x_next, qi, rows, x_out, acc, first)``
    One substep of the invariant prediction on the active slots ``rows (m,)``, whose values are
    row ``j`` of ``x_next (m, 4)`` and ``qi (m, 16)``: the estimates ``x_out[rows[j]] =
    x_next[j]`` and ``Q_acc[rows[j]] <- Q_acc[rows[j]] + 0.5 (Qd + Qd^T)`` (``Q_acc <- ...`` if
    ``first``) with ``Qd = qi * 1.0``, the arithmetic of ``0.5 (Qd + Qd^T)`` with ``Qd = qi *
    active``; ``x_out (M, 4)``, ``acc (M, 4, 4)``.
``invariant_idle(x, rows, x_out, acc, first)``
    The same substep on the inactive slots ``rows``: ``x_out[rows] = x[rows]`` (estimates
    kept), and ``acc[rows] = 0`` if ``first`` (their ``Qd`` is masked to zero).
``take_rows(src, rows, dst)``
    ``dst[j] = src[rows[j]]`` (``src (M, k)``, ``dst (m, k)``): ``numpy.take`` along the rows.
``add_diagonal_blocks(P, Q)``
    ``P[b, 4 i + r, 4 i + c] += Q[b, i, r, c]`` in place: the diagonal 4x4 blocks of
    ``P (B, 4n, 4n)`` plus ``Q (B, n, 4, 4)`` (the deferred prediction's flush), the additions of
    ``P.reshape(B, -1)[:, diag] += Q.reshape(B, -1)``.
``wrap_angles(a)``
    :func:`analysis.angles.wrap_angle` of a 2-D array, in place.
``noisy_inputs(u, z, q, inactive, out)``, ``noisy_rows(u, z, q, rows, out)``, ``step_states(x, k, h, out, wrap)``
    The truth stage's ``u + z q`` (zero on inactive slots, or on the given rows) and
    ``x + k h`` (heading wrapped).
``slot_pairs_within(x, active, range_m)``, ``pair_rows(x, pb, pi, pj, min_range, xi, xj)``
    The radar pairs of many small estimators (``topology = "all"``, every slot pair of each),
    and their states gathered with the minimum-range test.
``agent_major(x, perm, out)``, ``chain_commands(...)``
    The guidance chain's agent-first copy (rows in the order ``perm``) and its commands with
    the clean-up checks (:class:`platoon.guidance._DownstreamChain`).
``grid_cells(p, cell)``, ``grid_pairs(p, group, order, sk, width, cell, vertical)``
    The separation monitor's candidate pairs of a fleet on a grid of square cells.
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

__all__ = ["keyed_uniforms", "gauss_add", "invariant_rows", "invariant_idle", "take_rows", "add_diagonal_blocks",
           "wrap_angles", "noisy_inputs", "noisy_rows",
           "step_states", "slot_pairs_within", "pair_rows", "agent_major", "chain_commands",
           "grid_cells", "grid_pairs", "fleet_pairs", "nees_xy_fleet", "straight_offsets", "straight_arcs",
           "load"]

_G = np.uint64(0x9E3779B97F4A7C15)
_C = np.uint64(0x632BE59BD9B4E019)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_ONE, _TWO = np.uint64(1), np.uint64(2)
_SCALE = 2.0**-53
_PI = np.pi
_TWO_PI = 2.0 * np.pi


@numba.njit(cache=True, inline="always")
def _mix(h):
    # SplitMix64's finalizer (platoon.simulate._mix), wrapping uint64 arithmetic.
    h = (h ^ (h >> _S30)) * _M1
    h = (h ^ (h >> _S27)) * _M2
    return h ^ (h >> _S31)


@numba.njit(cache=True, nogil=True)
def keyed_uniforms(h0, k1, k2, ncomp, u1, u2, angle=False):  # pragma: no cover - compiled
    """Uniforms of :meth:`platoon.simulate.KeyedNormals.normal` (module docstring).

    ``angle``: ``u2`` times ``2 pi`` (the Box-Muller angle, NumPy's ``u2 *= 2.0 * np.pi``).
    """
    m = k1.shape[0]
    f2 = _TWO_PI if angle else 1.0
    for i in range(m):
        h = _mix(h0 ^ (np.uint64(k1[i]) * _G + _C))
        h = _mix(h ^ (np.uint64(k2[i]) * _G + _C))
        if ncomp == 0:
            u1[i, 0] = (np.float64(_mix(h ^ _ONE) >> _S11) + 0.5) * _SCALE
            u = np.float64(_mix(h ^ _TWO) >> _S11) * _SCALE
            u2[i, 0] = u * f2 if angle else u
        else:
            for c in range(ncomp):
                hc = _mix(h ^ (np.uint64(c) * _G + _C))
                u1[i, c] = (np.float64(_mix(hc ^ _ONE) >> _S11) + 0.5) * _SCALE
                u = np.float64(_mix(hc ^ _TWO) >> _S11) * _SCALE
                u2[i, c] = u * f2 if angle else u


@numba.njit(cache=True, nogil=True)
def gauss_add(a, b, scale, y, rows, out):  # pragma: no cover - compiled
    """``out[r] = y[r] + (sqrt(-2 a) b) scale`` per row ``r = rows[i]`` (all rows if empty).

    The Box-Muller tail of :meth:`platoon.simulate.KeyedNormals.rows` (``a = log u1``,
    ``b = cos(2 pi u2)``, both ``(m, k)``) times ``scale (k,)``, added to ``y`` in NumPy's
    order (``y + (z * scale)``, ``z = sqrt(a * -2.0) * b``); ``y``, ``out`` ``(M, k)``,
    ``rows (m,)``; ``out`` may be ``y``.
    """
    m, k = a.shape[0], a.shape[1]
    every = rows.shape[0] == 0
    for i in range(m):
        r = i if every else rows[i]
        for c in range(k):
            z = np.sqrt(a[i, c] * -2.0) * b[i, c]
            out[r, c] = y[r, c] + z * scale[c]


@numba.njit(cache=True, nogil=True)
def invariant_rows(x_next, qi, rows, x_out, acc, first):  # pragma: no cover - compiled
    """One substep of the invariant prediction on the active slots, in place (module docstring)."""
    for j in range(rows.shape[0]):
        i = rows[j]
        for k in range(4):
            x_out[i, k] = x_next[j, k]
        for r in range(4):
            for c in range(4):
                s = 0.5 * (qi[j, 4 * r + c] * 1.0 + qi[j, 4 * c + r] * 1.0)
                if first:
                    acc[i, r, c] = s
                else:
                    acc[i, r, c] = acc[i, r, c] + s


@numba.njit(cache=True, nogil=True)
def invariant_idle(x, rows, x_out, acc, first):  # pragma: no cover - compiled
    """The invariant substep of the inactive slots ``rows``, in place (module docstring)."""
    for j in range(rows.shape[0]):
        i = rows[j]
        for k in range(4):
            x_out[i, k] = x[i, k]
        if first:
            for r in range(4):
                for c in range(4):
                    acc[i, r, c] = 0.0


@numba.njit(cache=True, nogil=True)
def take_rows(src, rows, dst):  # pragma: no cover - compiled
    """``dst[j] = src[rows[j]]``, in place (module docstring)."""
    for j in range(rows.shape[0]):
        i = rows[j]
        for k in range(src.shape[1]):
            dst[j, k] = src[i, k]


@numba.njit(cache=True, nogil=True)
def add_diagonal_blocks(P, Q):  # pragma: no cover - compiled
    """``P``'s diagonal 4x4 blocks ``+= Q``, in place (module docstring)."""
    for b in range(Q.shape[0]):
        for i in range(Q.shape[1]):
            for r in range(4):
                for c in range(4):
                    P[b, 4 * i + r, 4 * i + c] += Q[b, i, r, c]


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
def noisy_rows(u, z, q, rows, out):  # pragma: no cover - compiled
    """``out[r] = u[r] + z[i] * q`` for the rows ``r = rows[i]``: ``u``, ``out`` (M, 2), ``z (m, 2)``."""
    for i in range(rows.shape[0]):
        r = rows[i]
        for k in range(2):
            out[r, k] = u[r, k] + z[i, k] * q[k]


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


@numba.njit(cache=True, nogil=True)
def slot_pairs_within(x, active, range_m):  # pragma: no cover - compiled
    """Every ordered pair ``(b, i, j)``, ``i != j`` active, 3-D distance ``<= range_m``.

    ``x (B, n, 4)``, ``active (B, n)``; the distance test is the k-d tree's of
    :func:`platoon.sensors.find_radar_pairs`, on squares of the positions less their smallest
    active coordinates: ``(dx^2 + dy^2) + dz^2 <= range_m^2``. Returns ``b, i, j`` (int64)
    sorted by ``(b, i, j)``.
    """
    B, n = x.shape[0], x.shape[1]
    r2 = range_m * range_m
    lo = np.full(3, np.inf)
    for b in range(B):
        for i in range(n):
            if active[b, i]:
                for c in range(3):
                    lo[c] = min(lo[c], x[b, i, c])
    near = np.zeros((B, n, n), np.bool_)
    count = 0
    for b in range(B):
        for i in range(n - 1):
            if not active[b, i]:
                continue
            for j in range(i + 1, n):
                if active[b, j]:
                    dx = (x[b, i, 0] - lo[0]) - (x[b, j, 0] - lo[0])
                    dy = (x[b, i, 1] - lo[1]) - (x[b, j, 1] - lo[1])
                    dz = (x[b, i, 2] - lo[2]) - (x[b, j, 2] - lo[2])
                    if (dx * dx + dy * dy) + dz * dz <= r2:
                        near[b, i, j] = True
                        near[b, j, i] = True
                        count += 2
    pb = np.empty(count, np.int64)
    pi = np.empty(count, np.int64)
    pj = np.empty(count, np.int64)
    k = 0
    for b in range(B):
        for i in range(n):
            for j in range(n):
                if near[b, i, j]:
                    pb[k], pi[k], pj[k] = b, i, j
                    k += 1
    return pb, pi, pj


@numba.njit(cache=True, nogil=True)
def pair_rows(x, pb, pi, pj, min_range, xi, xj):  # pragma: no cover - compiled
    """Gather ``xi = x[pb, pi]``, ``xj = x[pb, pj]`` (r, 4) and test the minimum range.

    Whether each pair is farther apart than ``min_range`` (NumPy's ``norm`` of the 3-D
    difference: ``sqrt((dx^2 + dy^2) + dz^2)``). Returns ``keep (r,)`` bool and the number of
    pairs kept.
    """
    r = pb.shape[0]
    keep = np.empty(r, np.bool_)
    kept = 0
    for k in range(r):
        b, i, j = pb[k], pi[k], pj[k]
        for c in range(4):
            xi[k, c] = x[b, i, c]
            xj[k, c] = x[b, j, c]
        dx = x[b, i, 0] - x[b, j, 0]
        dy = x[b, i, 1] - x[b, j, 1]
        dz = x[b, i, 2] - x[b, j, 2]
        keep[k] = np.sqrt((dx * dx + dy * dy) + dz * dz) > min_range
        if keep[k]:
            kept += 1
    return keep, kept


@numba.njit(cache=True, nogil=True)
def agent_major(x, perm, out):  # pragma: no cover - compiled
    """``out[i, q] = x[perm[q], i]``: ``x (B, n, k)`` to the agent-index-first ``out (n, B, k)``."""
    for q in range(perm.shape[0]):
        b = perm[q]
        for i in range(x.shape[1]):
            for c in range(x.shape[2]):
                out[i, q, c] = x[b, i, c]


@numba.njit(cache=True, nogil=True)
def chain_commands(U, om_target, leader_target, omega_leader, active, v_max, limit, perm, v,
                   omega):  # pragma: no cover - compiled
    """The commands of the downstream chain from its buffers, in place; whether they are clean.

    ``U (n, B, 2)`` the ``[v, omega]`` of each agent index and ``om_target (B,)`` the leaders'
    turn rates towards their targets (non-finite: 0), both in the chain's row order (row ``q``
    is platoon ``perm[q]``); the turn rate is used where ``leader_target``, else
    ``omega_leader``; ``limit`` the largest ``|omega|`` (``inf``: none, NumPy's ``clip``
    otherwise); inactive slots 0. Writes ``v``, ``omega`` (B, n); returns False when a speed
    of an active slot is outside ``[0, v_max]`` (or NaN) or a turn rate is not finite.
    """
    ok = True
    clip = limit < np.inf
    for q in range(perm.shape[0]):
        b = perm[q]
        for i in range(v.shape[1]):
            if not active[b, i]:
                v[b, i] = 0.0
                omega[b, i] = 0.0
                continue
            vv = U[i, q, 0]
            if not (vv >= 0.0 and vv <= v_max):
                ok = False
            if i > 0:
                om = U[i, q, 1]
            elif leader_target[b]:
                om = om_target[q] if np.isfinite(om_target[q]) else 0.0
            else:
                om = omega_leader[b]
            if clip:
                om = min(max(om, -limit), limit)
            if not np.isfinite(om):
                ok = False
            v[b, i] = vv
            omega[b, i] = om
    return ok


@numba.njit(cache=True, nogil=True)
def grid_cells(p, cell):  # pragma: no cover - compiled
    """Cell keys of a grid of square cells of side ``cell`` over the horizontal positions.

    ``p (m, 3)``; returns ``keys (m,)`` (``cx * width + cy``, the column index offset so that
    ``cy - 1`` and ``cy + 1`` stay in the column; the largest int64 for a non-finite
    position) and ``width``. Sorted keys feed :func:`grid_pairs`.
    """
    m = p.shape[0]
    lo_x, lo_y, hi_y = np.inf, np.inf, -np.inf
    for k in range(m):
        if np.isfinite(p[k, 0]) and np.isfinite(p[k, 1]) and np.isfinite(p[k, 2]):
            lo_x = min(lo_x, p[k, 0])
            lo_y = min(lo_y, p[k, 1])
            hi_y = max(hi_y, p[k, 1])
    keys = np.full(m, np.iinfo(np.int64).max, np.int64)
    if not np.isfinite(lo_x):
        return keys, np.int64(3)
    width = np.int64(np.floor((hi_y - lo_y) / cell)) + 3
    for k in range(m):
        if np.isfinite(p[k, 0]) and np.isfinite(p[k, 1]) and np.isfinite(p[k, 2]):
            cx = np.int64(np.floor((p[k, 0] - lo_x) / cell))
            cy = np.int64(np.floor((p[k, 1] - lo_y) / cell)) + 1
            keys[k] = cx * width + cy
    return keys, width


@numba.njit(cache=True, nogil=True)
def grid_pairs(p, group, order, sk, width, cell, vertical):  # pragma: no cover - compiled
    """Pairs ``i < j`` of different groups, horizontally within ``cell``, vertically under ``vertical``.

    ``p (m, 3)`` positions, ``group (m,)`` ints, ``order`` the agents sorted by their
    :func:`grid_cells` keys, ``sk`` the sorted keys. Every pair with ``|dx|, |dy| < cell`` is
    in the same or neighbouring cells; it is kept if ``dx^2 + dy^2 <= cell^2``,
    ``|dz| < vertical`` (exactly the caller's vertical test) and the groups differ.
    Non-finite positions are never paired. Returns ``i, j`` (int64).
    """
    m = p.shape[0]
    invalid = np.iinfo(np.int64).max
    out_i = np.empty(64, np.int64)
    out_j = np.empty(64, np.int64)
    c2 = cell * cell
    count = 0
    ptr = np.zeros(5, np.int64)  # forward-only pointers to the neighbour cells (keys increase)
    a = 0
    while a < m and sk[a] != invalid:
        b = a
        while b < m and sk[b] == sk[a]:
            b += 1
        key = sk[a]
        # the cell itself, then the neighbours (+0, +1), (+1, -1), (+1, 0), (+1, +1)
        for q in range(5):
            if q == 0:
                s0, s1 = a, b
            else:
                nk = key + (1 if q == 1 else width + q - 3)
                s0 = ptr[q]
                while s0 < m and sk[s0] < nk:
                    s0 += 1
                ptr[q] = s0
                s1 = s0
                while s1 < m and sk[s1] == nk:
                    s1 += 1
            for u in range(a, b):
                i = order[u]
                for w in range(s0 if q else u + 1, s1):
                    j = order[w]
                    if group[i] == group[j]:
                        continue
                    dz = abs(p[i, 2] - p[j, 2])
                    if not dz < vertical:
                        continue
                    dx = p[i, 0] - p[j, 0]
                    dy = p[i, 1] - p[j, 1]
                    if dx * dx + dy * dy <= c2:
                        if count == out_i.shape[0]:
                            out_i = np.concatenate((out_i, np.empty(count, np.int64)))
                            out_j = np.concatenate((out_j, np.empty(count, np.int64)))
                        out_i[count], out_j[count] = min(i, j), max(i, j)
                        count += 1
        a = b
    return out_i[:count], out_j[:count]


def load() -> None:
    """Compile or load every kernel for the array layouts the simulation passes.

    Called by :class:`platoon.simulate.Simulation` with the setup of a fleet, so that no
    compilation or cache load happens inside the loop (the first kernel call of a process
    also initializes numba's runtime, about half a second).
    """
    z = np.zeros
    b2, i1, z3, z4 = np.ones((2, 2), bool), z(1, np.int64), z((1, 2, 2)), z((2, 4))
    keyed_uniforms(np.uint64(0), z(1, np.int64), z(1, np.int64), 2, z((1, 2)), z((1, 2)))
    invariant_rows(z4, z((2, 16)), np.arange(2), z4, z((2, 4, 4)), True)
    invariant_idle(z4, np.arange(2), z4, z((2, 4, 4)), True)
    take_rows(z4, np.arange(2), z4)
    take_rows(z((2, 2)), np.arange(2), z((2, 2)))
    add_diagonal_blocks(z((1, 8, 8)), z((1, 2, 4, 4)))
    keyed_uniforms(np.uint64(0), z(1, np.int64), z(1, np.int64), 2, z((1, 2)), z((1, 2)), True)
    for k in (1, 2, 3):
        gauss_add(z((1, k)), z((1, k)), z(k), z((2, k)), i1, z((2, k)))
    x3, b2d = z((2, 2, 4)), np.ones((2, 2), bool)
    slot_pairs_within(x3, b2d, 1.0)
    pair_rows(x3, i1, i1, i1, 1e-3, z((1, 4)), z((1, 4)))
    agent_major(x3, z(2, np.int64), z((2, 2, 4)))
    grid_cells(z((2, 3)), 1.0)
    grid_pairs(z((2, 3)), z(2, np.int64), z(2, np.int64), z(2, np.int64), np.int64(3), 1.0, 1.0)
    chain_commands(z((2, 2, 2)), z(2), z(2, bool), z(2), b2d, 1.0, np.inf, z(2, np.int64), z((2, 2)),
                   z((2, 2)))
    wrap_angles(z((2, 1)))
    wrap_angles(z((2, 4))[:, 3:])  # a column of a wider array
    noisy_inputs(z((2, 2)), z((2, 2)), z(2), z((2, 2), bool)[:, 0], z((2, 2)))
    noisy_rows(z((2, 2)), z((1, 2)), z(2), i1, z((2, 2)))
    step_states(z4, z4, 0.1, z4, True)
    fleet_pairs(z((1, 1, 2, 4)), b2[:1], 1.0, 0, z((1, 1, 2)), z((1, 1)), z((1, 1), np.int64))
    nees_xy_fleet(z((1, 2, 2, 4)), z((1, 2, 2, 4)), np.ones((1, 2, 3, 2)).transpose(0, 2, 1, 3), b2, z3)
    straight_offsets(z((1, 2, 2, 2)), i1, z((1, 2)), z((1, 2)), z(1), b2, z((1, 2, 2)), z3, z3)
    straight_arcs(z((1, 4, 1))[..., 0], z((1, 2, 2, 2)), i1, b2, z3)

