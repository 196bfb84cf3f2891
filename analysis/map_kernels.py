"""Compiled per-point kernels of the gain-stability map's fast path (numba).

The map's fast path (:mod:`analysis.stability`) evaluates, for every grid point, a Halley step
and a few Newton steps on the equilibrium polynomial, the certificate that the root found is the
one closest to 1, the choice of the sines' formula and their validity, and the largest real part
of the roots of the characteristic cubic. As array expressions these are some eighty passes over
each tile with a temporary array each, under the GIL between them; here each is one compiled
call (``nogil``) doing the same arithmetic in the same order (no fastmath: the results are the
reference's to the last bit). The references the tests hold these kernels to are the array
expressions of :mod:`analysis.stability` (``USE_KERNELS = False``): :func:`_halley_from_one`,
:func:`_newton_from_one`, :func:`_certify_closest`, :func:`_sine_block_state`,
:func:`_sine_tile` and :func:`_cubic_abscissa`. The polynomial kernels go row by row, each
operation a loop over a row's points, so that the divisions of neighbouring points overlap;
broadcast coefficients (rows, columns, scalars) are read in place (:func:`_flat`), never
expanded to the tile. numba compiles them on first use and caches the machine code beside this
file.

``available()`` tells whether numba imports; without it the numpy expressions run instead.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["available", "newton_steps", "taylor_parts", "halley_newton", "certify_closest", "sine_geo_test",
           "sine_finish", "cubic_abscissa"]

_KERNELS: dict = {}


def available() -> bool:
    """bool: whether numba is importable (the kernels can be compiled)."""
    if "ok" not in _KERNELS:
        try:
            import numba  # noqa: F401
            _KERNELS["ok"] = True
        except ImportError:  # pragma: no cover - numba is a dependency
            _KERNELS["ok"] = False
    return _KERNELS["ok"]


def _build_fill_rows(numba):
    @numba.njit(cache=True, nogil=True, error_model="numpy")
    def fill_rows(cb, ct, i, row):  # pragma: no cover - compiled
        # row[c, :] = coefficient c on row i of the points (see _flat)
        K, m = row.shape
        for c in range(K):
            b = ct[c, 0] + i * ct[c, 1]
            if ct[c, 2] == 0:
                v = cb[b]
                for j in range(m):
                    row[c, j] = v
            else:
                for j in range(m):
                    row[c, j] = cb[b + j]

    return fill_rows


def _build_newton(numba, fill_rows):
    @numba.njit(cache=True, nogil=True, error_model="numpy")
    def newton(cb, ct, k, ng, u, st, steps):  # pragma: no cover - compiled
        # Row by row, each operation a loop over the row's points (independent iterations, so
        # that the divisions of different points overlap). Rows :k of ct: coefficients; with
        # ng > 0, row k + 3 g + r: Taylor sum r of group g at u = 1, and the start is Halley's
        # step from u = 1 (otherwise u itself).
        n, m = u.shape
        row = np.empty((ct.shape[0], m))
        p = np.empty(m)
        dp = np.empty(m)
        for i in range(n):
            fill_rows(cb, ct, i, row)
            x = u[i]
            s = st[i]
            if ng > 0:
                t0 = row[k]
                t1 = row[k + 1]
                t2 = row[k + 2]
                for g in range(1, ng):
                    c = k + 3 * g
                    for j in range(m):
                        t0[j] += row[c, j]
                        t1[j] += row[c + 1, j]
                        t2[j] += row[c + 2, j]
                for j in range(m):
                    nw = t0[j] / t1[j]  # Newton's -step
                    lf = t2[j] * nw
                    lf /= t1[j]
                    h = -(nw / (lf - 1.0))  # Halley's, unless |L| > 1/2 (or NaN)
                    x[j] = 1.0 - (h if abs(lf) <= 0.5 else nw)
            for j in range(m):
                s[j] = np.inf
            for _ in range(steps):
                for j in range(m):
                    p[j] = row[0, j] * x[j] + row[1, j]
                    dp[j] = row[0, j]
                for c in range(2, k):
                    for j in range(m):
                        dp[j] = dp[j] * x[j] + p[j]
                        p[j] = p[j] * x[j] + row[c, j]
                for j in range(m):
                    sj = p[j] / dp[j]
                    x[j] = x[j] - sj
                    s[j] = sj
            for j in range(m):
                s[j] = abs(s[j])

    return newton


def _build_abscissa(numba):
    # Two passes around numpy's vectorized cbrt, arccos and cos (the reference's functions;
    # numba's np.cbrt and the scalar libm calls cost ten times more): prep forms per point the
    # argument X of the transcendental (cbrt's for Cardano's branch, arccos' clipped argument
    # for the trigonometric one, `one` tells which); finish recomputes the cheap algebra and
    # combines it with the transcendental's value Y.
    @numba.njit(cache=True, nogil=True, error_model="numpy")
    def depressed(b2, b1, b0):  # pragma: no cover - compiled
        sh = b2 * (1.0 / 3.0)
        p = b1 - b2 * sh
        q = sh * sh
        q *= 2.0
        q -= b1
        q *= sh
        q += b0
        d = q * 0.5
        d *= d
        t = p * (1.0 / 3.0)
        t3 = t * t
        t3 *= t
        d += t3
        return sh, p, q, d

    @numba.njit(cache=True, nogil=True, error_model="numpy")
    def trig_arg(p, q):  # pragma: no cover - compiled
        mm = max(p * (-1.0 / 3.0), 0.0)
        mm = math.sqrt(mm) * 2.0
        if mm == 0:
            arg = 0.0
        else:
            arg = q / (p * mm) * 3.0
        if arg < -1.0:
            arg = -1.0
        elif arg > 1.0:
            arg = 1.0
        return mm, arg  # NaN stays NaN (np.clip keeps it)

    @numba.njit(cache=True, nogil=True, error_model="numpy")
    def prep(a2, a1, a0, x, one):  # pragma: no cover - compiled
        n, m = x.shape
        for i in range(n):
            for j in range(m):
                sh, p, q, d = depressed(a2[i, j], a1[i, j], a0[i, j])
                if d > 0:
                    one[i, j] = True
                    x[i, j] = math.sqrt(d) + 0.5 * abs(q)
                else:
                    one[i, j] = False
                    x[i, j] = trig_arg(p, q)[1]

    @numba.njit(cache=True, nogil=True, error_model="numpy")
    def finish(a2, a1, a0, one, y, near_tol, top, near):  # pragma: no cover - compiled
        # y: cbrt(x) where one, cos(arccos(x) / 3) elsewhere
        n, m = top.shape
        for i in range(n):
            for j in range(m):
                sh, p, q, d = depressed(a2[i, j], a1[i, j], a0[i, j])
                if one[i, j]:
                    A = -math.copysign(y[i, j], q)
                    B = p / A
                    B *= -1.0 / 3.0
                    y0 = A + B
                    tp = max(y0 * -0.5, y0)
                    gap = (A - B) * (A - B)
                    lim = (A * A + B * B + sh * sh) * (3.0 * near_tol)
                    near[i, j] = gap <= lim
                else:
                    mm, arg = trig_arg(p, q)
                    m2 = mm * mm
                    gap = (arg + 1.0) * m2
                    lim = (m2 + sh * sh) * (18.0 * near_tol)
                    near[i, j] = gap <= lim
                    tp = y[i, j] * mm
                top[i, j] = tp - sh

    return prep, finish


def _build_certify(numba, fill_rows):
    @numba.njit(cache=True, nogil=True, error_model="numpy")
    def certify(cb, ct, r, out):  # pragma: no cover - compiled
        # row by row like newton: q[c] deflated coefficients, Taylor-shifted in place
        n, m = r.shape
        k = ct.shape[0] - 1  # degree of the deflated polynomial + 1
        row = np.empty((ct.shape[0], m))
        q = np.empty((k, m))
        d = np.empty(m)
        bound = np.empty(m)
        for i in range(n):
            fill_rows(cb, ct, i, row)
            x = r[i]
            for j in range(m):
                q[0, j] = row[0, j]
            for c in range(1, k):
                for j in range(m):
                    q[c, j] = q[c - 1, j] * x[j] + row[c, j]
            for a in range(k - 1):
                for b in range(1, k - a):
                    for j in range(m):
                        q[b, j] += q[b - 1, j]
            for j in range(m):
                dj = abs(x[j] - 1.0)
                dj *= 1.0 + 1e-6
                dj += 1e-12
                d[j] = dj
                bound[j] = abs(q[0, j]) * dj
            for c in range(1, k - 1):
                for j in range(m):
                    bound[j] += abs(q[c, j])
                    bound[j] *= d[j]
            for j in range(m):
                out[i, j] = abs(q[k - 1, j]) > bound[j] * (1.0 + 1e-9)

    return certify


def _build_geo_test(numba):
    @numba.njit(cache=True, nogil=True, error_model="numpy")
    def geo_test(den, s2, u, kt, ka, w, geo):  # pragma: no cover - compiled
        n, m = u.shape
        for i in range(n):
            for j in range(m):
                loss = abs(kt[i, j]) * u[i, j]
                loss += abs(ka[i, j])
                loss *= abs(w[i, j])
                ww = w[i, j]
                g = abs(den[i, j]) * (1.0 + ww * ww)
                s = s2[i, j]
                geo[i, j] = g < loss or not math.isfinite(s)

    return geo_test


def _build_finish(numba):
    @numba.njit(cache=True, nogil=True, error_model="numpy")
    def finish(u, conv, ok, s1, s2, c1, c2, need_c1):  # pragma: no cover - compiled
        n, m = u.shape
        lim = 1.0 + 1e-12
        for i in range(n):
            for j in range(m):
                a = s1[i, j]
                b = s2[i, j]
                ok[i, j] = ok[i, j] and conv[i, j] and u[i, j] > 0 and abs(a) <= lim and abs(b) <= lim
                if b < -1.0:
                    b = -1.0
                elif b > 1.0:
                    b = 1.0
                s2[i, j] = b
                c2[i, j] = math.sqrt((1.0 - b) * (1.0 + b))
                if need_c1:
                    if a < -1.0:
                        a = -1.0
                    elif a > 1.0:
                        a = 1.0
                    s1[i, j] = a
                    c1[i, j] = math.sqrt((1.0 - a) * (1.0 + a))

    return finish


def _compiled():
    if "newton" in _KERNELS:
        return _KERNELS
    import numba

    fill_rows = _build_fill_rows(numba)
    kernels = {"newton": _build_newton(numba, fill_rows), "certify": _build_certify(numba, fill_rows),
               "geo_test": _build_geo_test(numba), "finish": _build_finish(numba),
               "abscissa": _build_abscissa(numba)}
    kernels["abscissa_prep"], kernels["abscissa_finish"] = kernels.pop("abscissa")
    _KERNELS.update(kernels)
    return _KERNELS


def _points2d(shape):
    return shape if len(shape) == 2 else (1, int(np.prod(shape)))


def _views(c, shape):
    """Arrays as a tuple of read-only ``(n, m)`` broadcast views (no copies)."""
    sh2 = _points2d(shape)
    return tuple(np.broadcast_to(np.asarray(ck, dtype=float), shape).reshape(sh2) for ck in c)


def _flat(c, shape):
    """Coefficients packed into one flat buffer with a table, without broadcasting.

    Coefficient ``k`` at point ``(i, j)`` of the ``(n, m)`` points is
    ``buf[tab[k, 0] + i * tab[k, 1] + j * tab[k, 2]]`` (stride 0 along a broadcast axis): the
    map's coefficients are rows ``(n, 1)``, columns ``(1, m)`` or scalars, so the buffer is
    small (full-size coefficients are copied in once).
    """
    parts = []
    tab = np.zeros((len(c), 3), dtype=np.int64)
    off = 0
    for k, ck in enumerate(c):
        a = np.asarray(ck, dtype=float)
        if np.broadcast_shapes(a.shape, shape) != tuple(shape):
            raise ValueError(f"coefficient of shape {a.shape} does not broadcast to {shape}")
        a = a.reshape((1,) * (2 - a.ndim) + a.shape) if a.ndim < 2 else a
        tab[k] = (off, a.shape[1] if a.shape[0] > 1 else 0, 1 if a.shape[1] > 1 else 0)
        parts.append(a.reshape(-1))
        off += a.size
    return np.concatenate(parts), tab


def newton_steps(c, u, steps):
    """``steps`` plain Newton steps on ``sum_j c[j] u^(n-j)`` at every point, in place.

    Parameters
    ----------
    c : list of numpy.ndarray or float
        Coefficients, highest degree first (at least 2), each broadcastable to ``u.shape``.
    u : numpy.ndarray, shape (n, m) or (m,)
        Starting points (C-contiguous), overwritten by the result (dimensionless).
    steps : int
        Newton steps (>= 1).

    Returns
    -------
    numpy.ndarray, shape of ``u``
        ``|last step|`` of each point.
    """
    if not (u.flags.c_contiguous and u.flags.writeable and u.dtype == np.float64):
        raise ValueError("u must be a writable C-contiguous float64 array (updated in place)")
    shape = u.shape
    sh2 = _points2d(shape)
    st = np.empty(sh2)
    cb, ct = _flat(c, shape)
    _compiled()["newton"](cb, ct, len(c), 0, u.reshape(sh2), st, int(steps))
    return st.reshape(shape)


def taylor_parts(c):
    """Taylor sums ``P(1), P'(1), P''(1) / 2`` per group of coefficients of one broadcast shape.

    Each group is summed at its own (small) shape; the groups come in the order of their sizes
    (stable). Summing them in that order per point is the arithmetic of
    :func:`analysis.stability._halley_from_one` and of :func:`halley_newton`.

    Parameters
    ----------
    c : list of numpy.ndarray or float
        Coefficients of ``P(u) = sum_j c[j] u^(n-j)``, highest degree first (dimensionless).

    Returns
    -------
    list of list
        ``[T0, T1, T2]`` partial sums per group (arrays of the group's shape).
    """
    n = len(c) - 1
    groups = {}
    for j, cj in enumerate(c):
        k = n - j
        g = groups.setdefault(np.shape(cj), [0.0, 0.0, 0.0])
        g[0] = g[0] + cj
        g[1] = g[1] + k * cj
        g[2] = g[2] + (k * (k - 1) // 2) * cj
    return sorted(groups.values(), key=lambda g: np.size(g[0]))


def halley_newton(c, shape, steps):
    """One Halley step from ``u = 1``, then ``steps`` Newton steps, on ``sum_j c[j] u^(n-j)``.

    The kernel of :func:`analysis.stability._halley_from_one` followed by ``steps`` of
    :func:`newton_steps`, in one pass; the Taylor sums ``T0, T1, T2`` at ``u = 1`` are
    summed per broadcast shape at that shape (:func:`taylor_parts`), then per point, in the
    reference's order: the result is the reference's to the last bit.

    Parameters
    ----------
    c : list of numpy.ndarray or float
        Coefficients, highest degree first (at least 2), each broadcastable to ``shape``.
    shape : tuple of int
        Points, ``(n, m)`` or ``(m,)``.
    steps : int
        Newton steps after the Halley step (>= 0).

    Returns
    -------
    u : numpy.ndarray, shape ``shape``
        The points reached (dimensionless).
    st : numpy.ndarray, shape ``shape``
        ``|last Newton step|`` (``inf`` when ``steps == 0``).
    """
    sh2 = _points2d(shape)
    u = np.empty(sh2)
    st = np.empty(sh2)
    parts = taylor_parts(c)
    cb, ct = _flat(list(c) + [t for g in parts for t in g], shape)
    _compiled()["newton"](cb, ct, len(c), len(parts), u, st, int(steps))
    return u.reshape(shape), st.reshape(shape)


def certify_closest(c, r):
    """The kernel of :func:`analysis.stability._certify_closest` (degree >= 2).

    Parameters
    ----------
    c : list of numpy.ndarray or float
        Coefficients, highest degree first (at least 3), each broadcastable to ``r``.
    r : numpy.ndarray, shape (n, m) or (m,)
        Roots (dimensionless).

    Returns
    -------
    numpy.ndarray of bool, shape of ``r``
        The root is certified the closest to 1.
    """
    shape = r.shape
    sh2 = _points2d(shape)
    out = np.empty(sh2, dtype=np.bool_)
    rr = np.broadcast_to(np.asarray(r, dtype=float), shape).reshape(sh2)
    _compiled()["certify"](*_flat(c, shape), rr, out)
    return out.reshape(shape)


def sine_geo_test(den, s2, u, kt, ka, w):
    """Points where the sines take the geometric form (``_sine_block_state``'s test).

    ``|den| (1 + w^2) < (|K_T| u + |K_A|) |w|`` (the linear solve loses more digits) or
    ``s2`` not finite.

    Parameters
    ----------
    den : numpy.ndarray or float
        The linear solve's denominator (dimensionless), broadcastable to ``u``.
    s2 : numpy.ndarray
        Linear-solve sine of ``lambda_k`` (dimensionless), broadcastable to ``u``.
    u : numpy.ndarray, shape (n, m) or (m,)
        Separation ``rho / r_d`` (dimensionless).
    kt, ka, w : numpy.ndarray or float
        Gains and ``omega r_d / v`` (dimensionless), broadcastable to ``u``.

    Returns
    -------
    numpy.ndarray of bool, shape of ``u``
    """
    shape = u.shape
    sh2 = _points2d(shape)
    geo = np.empty(sh2, dtype=np.bool_)
    _compiled()["geo_test"](*_views((den, s2, u, kt, ka, w), shape), geo)
    return geo.reshape(shape)


def sine_finish(u, conv, ok, s1, s2, need_c1):
    """Validity and clipped sines and cosines of the equilibrium angles, in one pass.

    ``ok &= conv & (u > 0) & (|s1| <= 1 + 1e-12) & (|s2| <= 1 + 1e-12)``; then ``s2`` (and, when
    ``need_c1``, ``s1``) clipped to ``[-1, 1]`` in place (NaN kept) and the cosines
    ``sqrt((1 - s) (1 + s))`` formed.

    Parameters
    ----------
    u : numpy.ndarray, shape (n, m) or (m,)
        Separation (dimensionless).
    conv : numpy.ndarray of bool, shape of ``u``
        Newton converged.
    ok : numpy.ndarray of bool, shape of ``u``
        Updated in place (C-contiguous).
    s1, s2 : numpy.ndarray, shape of ``u``
        Sines of ``lambda_prev``, ``lambda_k`` (C-contiguous, dimensionless), clipped in place.
    need_c1 : bool
        Also clip ``s1`` and form its cosine.

    Returns
    -------
    c1 : numpy.ndarray or None
        ``cos(lambda_prev)`` (``None`` unless ``need_c1``).
    c2 : numpy.ndarray
        ``cos(lambda_k)``, shape of ``u``.
    """
    shape = u.shape
    sh2 = _points2d(shape)
    if not all(a.flags.c_contiguous and a.flags.writeable for a in (ok, s1, s2)):
        raise ValueError("ok, s1, s2 must be writable C-contiguous arrays (updated in place)")
    c2 = np.empty(sh2)
    c1 = np.empty(sh2) if need_c1 else c2
    _compiled()["finish"](u.reshape(sh2), conv.reshape(sh2), ok.reshape(sh2), s1.reshape(sh2), s2.reshape(sh2), c1, c2,
                          bool(need_c1))
    return (c1.reshape(shape) if need_c1 else None), c2.reshape(shape)


def cubic_abscissa(a2, a1, a0, near_tol):
    """Largest real part of the roots of ``s^3 + a2 s^2 + a1 s + a0`` and the near-multiple flag.

    The kernel of :func:`analysis.stability._cubic_abscissa` before its near-multiple-root
    branch: Cardano or the trigonometric form per point.

    Parameters
    ----------
    a2, a1, a0 : numpy.ndarray
        Coefficients of one 1-d or 2-d shape (1/s, 1/s^2, 1/s^3 or dimensionless).
    near_tol : float
        Relative squared gap below which a point is flagged near a multiple root.

    Returns
    -------
    top : numpy.ndarray
        The abscissa, same shape.
    near : numpy.ndarray of bool
        Points to refine (same shape).
    """
    shape = np.broadcast_shapes(np.shape(a2), np.shape(a1), np.shape(a0))
    sh2 = _points2d(shape)
    args = _views((a2, a1, a0), shape)
    k = _compiled()
    x = np.empty(sh2)
    one = np.empty(sh2, dtype=np.bool_)
    k["abscissa_prep"](*args, x, one)
    xf, of = x.reshape(-1), one.reshape(-1)
    y = np.cbrt(x)  # vectorized: cheaper on every point than a selection
    i3 = np.flatnonzero(~of)
    if i3.size:
        t = np.arccos(xf[i3])
        t *= 1.0 / 3.0
        np.cos(t, out=t)
        y.reshape(-1)[i3] = t
    top = np.empty(sh2)
    near = np.empty(sh2, dtype=np.bool_)
    k["abscissa_finish"](*args, one, y, float(near_tol), top, near)
    return top.reshape(shape), near.reshape(shape)
