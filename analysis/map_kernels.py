"""Compiled per-point kernels of the gain-stability map's fast path (numba).

The map's fast path (:mod:`analysis.stability`) evaluates, for every grid point, a few Newton
steps on the equilibrium polynomial and the largest real part of the roots of the
characteristic cubic. As array expressions these are some forty passes over each tile with a
temporary array each; here each is one loop over the points doing the same arithmetic in the
same order on scalars (the formulas and branches of :func:`analysis.stability._cubic_abscissa`
and :func:`analysis.stability._newton_from_one`, which stay the reference the tests hold these
kernels to). numba compiles them on first use and caches the machine code beside this file.

``available()`` tells whether numba imports; without it the numpy expressions run instead.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["available", "newton_steps", "cubic_abscissa"]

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


def _compiled():
    if "newton" in _KERNELS:
        return _KERNELS
    import numba

    @numba.njit(cache=True, nogil=True)
    def newton(cs, u, st, steps):  # pragma: no cover - compiled
        n, m = u.shape
        k = len(cs)
        for i in range(n):
            for j in range(m):
                x = u[i, j]
                s = np.inf
                for _ in range(steps):
                    p = cs[0][i, j] * x + cs[1][i, j]
                    dp = cs[0][i, j]
                    for c in range(2, k):
                        dp = dp * x + p
                        p = p * x + cs[c][i, j]
                    s = p / dp
                    x = x - s
                u[i, j] = x
                st[i, j] = abs(s)

    @numba.njit(cache=True, nogil=True)
    def abscissa(a2, a1, a0, near_tol, top, near):  # pragma: no cover - compiled
        n, m = top.shape
        for i in range(n):
            for j in range(m):
                b2 = a2[i, j]
                b1 = a1[i, j]
                b0 = a0[i, j]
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
                if d > 0:
                    A = math.sqrt(d) + 0.5 * abs(q)
                    A = np.cbrt(A)
                    A = -math.copysign(A, q)
                    B = p / A
                    B *= -1.0 / 3.0
                    y0 = A + B
                    tp = max(y0 * -0.5, y0)
                    gap = (A - B) * (A - B)
                    lim = (A * A + B * B + sh * sh) * (3.0 * near_tol)
                    near[i, j] = gap <= lim
                else:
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
                    elif arg != arg:  # NaN stays NaN (np.clip keeps it)
                        pass
                    m2 = mm * mm
                    gap = (arg + 1.0) * m2
                    lim = (m2 + sh * sh) * (18.0 * near_tol)
                    near[i, j] = gap <= lim
                    tp = math.cos(math.acos(arg) * (1.0 / 3.0)) * mm
                top[i, j] = tp - sh

    _KERNELS["newton"] = newton
    _KERNELS["abscissa"] = abscissa
    return _KERNELS


def _points2d(shape):
    return shape if len(shape) == 2 else (1, int(np.prod(shape)))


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
    shape = u.shape
    sh2 = _points2d(shape)
    C = np.empty((len(c),) + shape)
    for k, ck in enumerate(c):
        C[k] = ck
    st = np.empty(sh2)
    _compiled()["newton"](tuple(C.reshape((len(c),) + sh2)), u.reshape(sh2), st, int(steps))
    return st.reshape(shape)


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
    args = [np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=float), shape)).reshape(sh2)
            for a in (a2, a1, a0)]
    top = np.empty(sh2)
    near = np.empty(sh2, dtype=np.bool_)
    _compiled()["abscissa"](*args, float(near_tol), top, near)
    return top.reshape(shape), near.reshape(shape)
