"""Gain/parameter stability maps of the relative-frame model (Eq. 15-19 over a grid).

For every point of a 2-D grid over any two of ``k_target, k_attacker, v, r_d, omega``, the
nominal equilibrium (forward branch, separation closest to ``r_d``; see
:meth:`analysis.relative.RelativeModel.equilibrium`) is found and the spectral abscissa (largest
real part of the eigenvalues of the Jacobian there, Eq. 17-19, 1/s) is returned.

Straight flight (``omega = 0``, every law variant, every point of any grid where
``w = omega r_d / v`` is 0): the equilibrium is ``[0, 0, r_d]`` for every gain pair (see
:meth:`analysis.relative.RelativeModel.equilibria`) and the characteristic polynomial factors as
``(s + 1)(s^2 + K_A s + K_A + K_T)`` in units of ``v / r_d``, so the map is evaluated in closed
form (cancellation-free quadratic roots; repeated roots and the degenerate ``K_T = K_A = 0``
exact), written in place into the output.

Fast path (:func:`stability_map`), sine law (Eq. 10), turning flight. The grid is cut into
L2-sized tiles (:data:`CHUNK` points) that are evaluated by a thread pool (the compiled
kernels of :mod:`analysis.map_kernels`, which do the per-point work of steps 1, 2 and 4, and
numpy's loops release the GIL). Inside a tile every parameter keeps its natural broadcast shape: a grid axis
is an ``(n, 1)`` or ``(1, m)`` array, a fixed parameter a Python float, so nothing that depends
on the parameters alone (the equilibrium polynomial's coefficients, ``w``, ``v / r_d``) is ever
built at full size. Per tile:

1. the equilibrium polynomial in ``u = rho / r_d`` (SymPy-derived closed-form coefficients in
   ``w, K_T, K_A``) is solved from ``u = 1`` by one Halley step in closed form (Taylor sums of
   the coefficients at 1) and Newton's method (four steps on the whole tile, then the few
   points still moving on a compacted subset; damped steps for the upstream law);
2. the root is *certified* to be the closest root to 1 by a Cauchy bound on the deflated
   polynomial (no root of ``P(u) / (u - r)`` in the disc ``|u - 1| <= |r - 1|``), and to be a
   valid forward equilibrium (``|sin lambda| <= 1``); the sines come from the better
   conditioned of two exact formulas (``_Derivation.sines``: the linear solve is singular at
   ``K_A + K_T u = 0``). Uncertified points fall back to all roots of the polynomial: in closed
   form for the downstream cubic (:func:`cubic_roots`), companion-matrix eigenvalues for the
   upstream quintic;
3. the characteristic cubic ``det(sI - A)`` (Eq. 19) is evaluated in dimensionless form: with
   ``rho = u r_d`` its coefficients are ``a_k = (v / r_d)^k A_k(sin, cos, u, K_T, K_A)`` (SymPy
   checks that ``A_k`` is free of ``v`` and ``r_d``), so the eigenvalues are ``v / r_d`` times
   the roots of the dimensionless cubic; the cosines are ``sqrt(1 - sin^2)`` (forward branch);
4. only the abscissa of the cubic, in closed form (:func:`_cubic_abscissa`): where the
   discriminant is positive, Cardano's real root ``y0`` and the complex pair's real part
   ``-y0 / 2`` (the roots of the depressed cubic sum to 0), elsewhere the trigonometric form's
   largest root; each formula on its own points only. Points near a multiple root that matters
   go through :func:`cubic_roots`, which merges clusters that rounding cannot resolve into their
   mean (:func:`analysis.relative.merge_clusters`, the rule every eigenvalue of the package
   follows, the reference's included).

Small-angle law (Eq. 8): the equilibrium is a scalar equation in ``u`` per branch (see
:mod:`analysis.relative`), bracketed on a per-point grid and refined by vectorized bisection,
then polished by Newton on the full system; slower, tiled and threaded the same way.

Reference (:func:`stability_map_reference`): the obvious implementation, companion-matrix
roots with :func:`numpy.linalg.eigvals` for the equilibrium (``[0, 0, r_d]`` at straight flight)
and :func:`numpy.linalg.eigvals` of the lambdified Jacobian (clusters merged), on full-size
parameter arrays.

Pointwise (:func:`spectral_abscissa`): the same fast path on parameter samples broadcast
together (Monte Carlo samples of gains and speeds), tiled over the flattened samples.
Verdict (:func:`stability_verdict`): :func:`analysis.relative.classify_abscissa` per cell.
"""
from __future__ import annotations

import functools
import os
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:  # pragma: no cover
    import xarray as xr

from analysis import map_kernels
from analysis.relative import (
    MARGINAL_RTOL,
    RelativeModel,
    _derivation,
    check_parameter,
    classify_abscissa,
    merge_clusters,
)

__all__ = ["stability_map", "stability_map_reference", "equilibrium_map", "spectral_abscissa",
           "stability_verdict", "cubic_roots", "GRID_NAMES"]

#: Names that may be put on a grid axis.
GRID_NAMES = ("k_target", "k_attacker", "v", "r_d", "omega")
_UNITS = {"k_target": "1", "k_attacker": "1", "v": "m/s", "r_d": "m", "omega": "rad/s"}

#: Points per tile of the fast path. Large enough that numpy's loops, which release the GIL,
#: dominate the Python dispatch between them (tiles of 2^14 points ran no faster on two threads
#: than on one: 83 vs 83 ms for a 10^6-point map at omega = 3 deg/s; 2^16: 63 ms), and small
#: enough that a tile's temporaries stay in the 4 MiB L2.
CHUNK = 1 << 16
#: Worker threads of the fast path (``None``: ``os.cpu_count()``); 1 disables the pool.
THREADS = None
#: Relative Newton step below which the equilibrium separation counts as converged.
_NEWTON_TOL = 1e-14
#: Compiled per-point kernels (:mod:`analysis.map_kernels`) for the Halley and Newton steps, the
#: certificate, the sines' formula choice and validity, the cosines and the cubic abscissa;
#: False runs the array expressions (the kernels' reference in the tests, equal bit for bit).
USE_KERNELS = True
#: Squared relative root distance below which the characteristic cubic counts as near a
#: multiple root (then :func:`cubic_roots` with cluster merging decides, on those points only).
_NEAR = 1e-8


# ---------------------------------------------------------------------------------------------
# Input handling
# ---------------------------------------------------------------------------------------------


def _validate(model, grid, fixed):
    """Check the inputs; returns (names, axes, values of every parameter, fixed values)."""
    if not isinstance(model, RelativeModel):
        raise TypeError(f"model must be an analysis.relative.RelativeModel, got {type(model).__name__}")
    if not isinstance(grid, dict) or len(grid) != 2:
        raise ValueError(
            f"grid must be a dict of exactly two axes from {GRID_NAMES}, got {grid!r:.200}")
    names = list(grid)
    bad = [n for n in names if n not in GRID_NAMES]
    if bad:
        raise ValueError(f"grid names {bad} are not parameters; accepted names: {GRID_NAMES}")
    axes = []
    for n in names:
        a = check_parameter(n, grid[n], array=True, label=f"grid[{n!r}]")
        if a.ndim != 1 or a.size == 0:
            raise ValueError(f"grid[{n!r}] must be a non-empty 1-D array of finite numbers, got shape {a.shape}")
        axes.append(a)
    values = {"k_target": model.k_target, "k_attacker": model.k_attacker}
    for n in ("v", "r_d", "omega", "k_target", "k_attacker"):
        val = fixed.get(n)
        if n in names:
            if val is not None:
                raise ValueError(f"{n} is on the grid; do not also pass {n}={val!r}")
            continue
        if val is None:
            if n in values:
                continue
            raise ValueError(f"{n} is required (a fixed value) when it is not on the grid")
        values[n] = check_parameter(n, val)
    values = {n: float(values[n]) for n in GRID_NAMES if n not in names}
    fixed_values = dict(values)
    return names, axes, values, fixed_values


def _prepare(model, grid, fixed):
    """Inputs as full-size flat parameter columns (reference path)."""
    names, axes, values, fixed_values = _validate(model, grid, fixed)
    A, B = np.meshgrid(axes[0], axes[1], indexing="ij")
    cols = {}
    for n in GRID_NAMES:
        if n == names[0]:
            cols[n] = A.ravel()
        elif n == names[1]:
            cols[n] = B.ravel()
        else:
            cols[n] = np.full(A.size, values[n])
    return names, axes, cols, fixed_values


def _tiles(shape, chunk):
    """(row slice, column slice) tiles of about ``chunk`` points covering ``shape``."""
    n, m = shape
    if m >= chunk:
        return [(slice(i, i + 1), slice(j, min(m, j + chunk))) for i in range(n) for j in range(0, m, chunk)]
    rows = max(1, chunk // m)
    return [(slice(i, min(n, i + rows)), slice(0, m)) for i in range(0, n, rows)]


def _tile_params(names, axes, values, rows, cols):
    """Parameters of one tile in broadcast form: axis 0 ``(n, 1)``, axis 1 ``(1, m)``, floats."""
    P = dict(values)
    P[names[0]] = axes[0][rows][:, None]
    P[names[1]] = axes[1][cols][None, :]
    return P


def _scale_of(names, axes, fixed_values):
    """Eigenvalue scale ``v / r_d`` (1/s) over the grid, broadcastable to its shape."""
    P = dict(fixed_values)
    P[names[0]] = axes[0][:, None]
    P[names[1]] = axes[1][None, :]
    return np.asarray(P["v"] / P["r_d"])  # (1, 1), (n, 1), (1, m) or (n, m): never built larger


def stability_verdict(da: xr.DataArray) -> xr.DataArray:
    """Verdict ``"stable"`` / ``"marginal"`` / ``"unstable"`` of every cell of a map.

    The same tolerance-aware rule as :attr:`analysis.relative.Equilibrium.verdict`
    (:func:`analysis.relative.classify_abscissa`, relative tolerance ``MARGINAL_RTOL`` of the
    eigenvalue scale ``v / r_d``); ``""`` where there is no equilibrium.

    Parameters
    ----------
    da : xarray.DataArray, shape (n, m)
        From :func:`stability_map` (or :func:`stability_map_reference`), spectral abscissa 1/s.

    Returns
    -------
    xarray.DataArray of str, shape (n, m)
        Named ``verdict``, same dims and coordinates as ``da``.
    """
    import xarray as xr

    if not isinstance(da, xr.DataArray) or da.ndim != 2 or da.attrs.get("units") != "1/s":
        raise TypeError(f"da must be the xarray.DataArray of stability_map, got {type(da).__name__}")
    names = list(da.dims)
    axes = [np.asarray(da[n].values, dtype=float) for n in names]
    fixed = {k: float(da.attrs[k]) for k in GRID_NAMES if k not in names}
    verdict = classify_abscissa(da.values, np.broadcast_to(_scale_of(names, axes, fixed), da.shape))
    return xr.DataArray(verdict, coords=da.coords, dims=da.dims, name="verdict",
                        attrs={"marginal_rtol": MARGINAL_RTOL})


def _wrap_output(model, names, axes, fixed_values, sa, method):
    import xarray as xr

    shape = tuple(a.size for a in axes)
    sa = sa.reshape(shape)
    coords = {n: (n, a, {"units": _UNITS[n]}) for n, a in zip(names, axes)}
    scale = _scale_of(names, axes, fixed_values)
    coords["stable"] = (tuple(names), sa < (-MARGINAL_RTOL) * scale)
    attrs = {
        "units": "1/s",
        "long_name": "spectral abscissa of the relative-frame Jacobian at the nominal equilibrium",
        "lateral": model.lateral,
        "velocity": model.velocity,
        "model": model.name,
        "method": method,
        "marginal_rtol": MARGINAL_RTOL,
    }
    for k, v in fixed_values.items():
        attrs[k] = v
        attrs[f"{k}_units"] = _UNITS[k]
    return xr.DataArray(sa, coords=coords, dims=tuple(names), name="spectral_abscissa", attrs=attrs)


# ---------------------------------------------------------------------------------------------
# Polynomials
# ---------------------------------------------------------------------------------------------


def _bcast(x, shape):
    """``x`` broadcast to ``shape``, ``x`` itself when it already has that shape.

    The cheap test comes first: :func:`numpy.broadcast_to` costs microseconds per call on the
    hot path.
    """
    if isinstance(x, np.ndarray) and x.shape == shape:
        return x
    return np.broadcast_to(x, shape)


def _take(x, shape, at):
    """``np.broadcast_to(x, shape)[at]`` without the broadcast view.

    ``at`` is a tuple of index arrays, one per axis of ``shape``; an axis of length 1 of ``x``
    is indexed by 0.
    """
    x = np.asarray(x, dtype=float)
    if x.ndim == 0:
        return np.full(at[0].shape, float(x))
    if x.ndim != len(shape):
        x = np.broadcast_to(x, shape)
    r = x[tuple(a if s != 1 else 0 for a, s in zip(at, x.shape))]
    return r if np.shape(r) == at[0].shape else np.full(at[0].shape, r)


def _kernels_on():
    """bool: the compiled kernels are used (:data:`USE_KERNELS` and numba importable)."""
    return USE_KERNELS and map_kernels.available()


def _horner(c, u):
    """Value and derivative of the polynomials (rows of ``c``, highest degree first) at ``u``."""
    p = c[:, 0].copy()
    dp = np.zeros_like(p)
    for j in range(1, c.shape[1]):
        dp = dp * u + p
        p = p * u + c[:, j]
    return p, dp


def _horner_into(c, u, p, dp):
    """In-place Horner: ``p = P(u)``, ``dp = P'(u)``.

    ``c`` is the list of coefficients, highest first, each broadcastable to ``u``.
    """
    np.multiply(c[0], u, out=p)
    p += c[1]
    np.copyto(dp, c[0])
    for cj in c[2:]:
        dp *= u
        dp += p
        p *= u
        p += cj


def _residual_ok(c, u):
    """``|P(u)| <= 1e-12 sum_j |c_j| max(|u|, 1)^(n-j)`` and ``u > 0`` (flat arrays)."""
    p = np.empty_like(u)
    dp = np.empty_like(u)
    _horner_into(c, u, p, dp)
    au = np.maximum(np.abs(u), 1.0)
    scale = np.abs(c[0]) + np.zeros_like(u)
    for cj in c[1:]:
        scale *= au
        scale += np.abs(cj)
    return np.isfinite(u) & (u > 0) & (np.abs(p) <= 1e-12 * scale)


def _halley_from_one(c, shape):
    """One Halley step from ``u = 1`` on ``sum_j c[j] u^(n-j)``, in closed form.

    With the Taylor coefficients ``T0 = P(1)``, ``T1 = P'(1)``, ``T2 = P''(1) / 2`` (sums of the
    coefficients, each kept in its broadcast shape until the last addition) the step is
    ``-(T0 / T1) / (1 - L)``, ``L = T0 T2 / T1^2``; Newton's ``-T0 / T1`` where ``|L| > 1/2``
    (Halley's correction unreliable). Non-finite results are left to the caller.

    Returns
    -------
    numpy.ndarray, shape ``shape``
        ``1 + step`` (dimensionless).
    """
    parts = map_kernels.taylor_parts(c)  # per broadcast shape, at that shape (cheap)
    T = []
    for i in range(3):
        t = parts[0][i]
        for g in parts[1:]:
            t = t + g[i]
        t = np.asarray(t, dtype=float)
        T.append(t if t.shape == shape and t.flags.writeable else np.array(np.broadcast_to(t, shape)))
    T0, T1, T2 = T
    T0 /= T1  # Newton's -step
    T2 *= T0
    T2 /= T1  # L
    np.abs(T2, out=T1)
    halley = T1 <= 0.5
    T2 -= 1.0
    np.divide(T0, T2, out=T2)  # -Newton / (1 - L)
    np.negative(T2, out=T2)
    np.copyto(T0, T2, where=halley)
    np.subtract(1.0, T0, out=T0)
    return T0


def _newton_from_one(c, shape, iters=10, extra=40, block_iters=5):
    """Newton's method from ``u = 1`` on ``sum_j c[j] u^(n-j)`` over a block.

    The first step is Halley's, in closed form (:func:`_halley_from_one`).

    Parameters
    ----------
    c : list of numpy.ndarray or float
        Coefficients, highest degree first, each broadcastable to ``shape``.
    shape : tuple of int
        Block shape.
    iters : int
        Maximum number of steps (the first Halley's); a point has converged when its last
        Newton step is below ``1e-14 |u|``.
    extra : int
        Damped steps (kept in ``u > 0``, from ``u = 1`` again) for the points that did not
        converge.
    block_iters : int
        Steps taken on the whole block (the Halley step and ``block_iters - 1`` Newton steps;
        convergence checked once, after them); the few points
        still moving continue on a compacted subset, so that they do not cost full-block steps.

    Returns
    -------
    u : numpy.ndarray, shape ``shape``
        Roots (dimensionless).
    conv : numpy.ndarray of bool, shape ``shape``
        Converged (positive, last step below the tolerance, or residual small).
    """
    p = np.empty(shape)
    dp = np.empty(shape)
    st = np.empty(shape)
    lim = np.empty(shape)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # a fixed number of steps on the whole block (from u = 1 the step sizes go as w^2,
        # w^4, w^8, ...: four or five steps converge for the usual turns), checked once. The first
        # step is Halley's from u = 1, in closed form from the Taylor coefficients there
        # (sums of the coefficients in their broadcast shapes, no Horner pass); Newton's
        # where Halley's correction factor 1 / (1 - L) is far from 1 (|L| > 1/2).
        nb = min(iters, block_iters)
        if iters > 0 and _kernels_on():  # Halley and Newton steps in one compiled pass
            u, st = map_kernels.halley_newton(c, shape, nb - 1)
        else:
            u = _halley_from_one(c, shape) if iters > 0 else np.ones(shape)
            if nb <= 1:
                st[...] = np.inf  # the convergence test needs a plain step
            for _ in range(nb - 1):
                _horner_into(c, u, p, dp)
                np.divide(p, dp, out=st)
                u -= st
        np.abs(st, out=st)
        np.multiply(u, _NEWTON_TOL, out=lim)
        conv = st <= lim  # also requires u > 0; NaN compares False
        bad = np.flatnonzero(~conv)
        if bad.size:
            at = np.unravel_index(bad, shape)
            ub = u[at]
            ub[~np.isfinite(ub)] = 1.0
            cl = [_take(x, shape, at) for x in c]  # no full-size copy
            pb = np.empty(bad.size)
            dpb = np.empty(bad.size)
            for _ in range(iters - nb):  # plain steps on the subset (the Halley step counts)
                _horner_into(cl, ub, pb, dpb)
                step = pb / dpb
                ub = ub - step
            step = np.abs(step) if iters > nb else np.full(bad.size, np.inf)
            cb = (step <= _NEWTON_TOL * np.abs(ub)) & (ub > 0)
            nc = np.flatnonzero(~cb)
            if nc.size:  # damped steps from u = 1 again, kept in u > 0
                cl2 = [x[nc] for x in cl]
                ud = np.ones(nc.size)
                pd = np.empty(nc.size)
                dpd = np.empty(nc.size)
                for _ in range(extra):
                    _horner_into(cl2, ud, pd, dpd)
                    step = pd / dpd
                    step[~np.isfinite(step)] = 0.0
                    un = ud - step
                    ud = np.where(un > 0, un, 0.5 * ud)
                ub[nc] = ud
                cb[nc] = _residual_ok(cl2, ud)
            u[at] = ub
            conv[at] = cb
    return u, conv


def _certify_closest(c, r):
    """True where the root ``r`` is strictly the closest root to 1 of ``sum_j c[j] u^(n-j)``.

    Deflates ``P(u) = (u - r) Q(u)``, shifts ``Q`` to ``t = u - 1`` (Taylor coefficients
    ``T_k`` by repeated synthetic division) and checks the Cauchy-type bound
    ``|T_0| > sum_k |T_k| d^k`` with ``d = |r - 1|``: then ``Q`` has no root in the closed disc
    ``|t| <= d``.

    Parameters
    ----------
    c : list of numpy.ndarray or float
        Coefficients, highest degree first, broadcastable to ``r``.
    r : numpy.ndarray
        Roots of the polynomials (dimensionless).

    Returns
    -------
    numpy.ndarray of bool, shape of ``r``
    """
    # deflated coefficients q_0..q_{n-1} (q_0 keeps its broadcast shape), then the in-place
    # Taylor shift: afterwards q[m - 1 - k] is the coefficient T_k of t^k
    if len(c) > 2 and _kernels_on():
        return map_kernels.certify_closest(c, r)
    q = [np.asarray(c[0], dtype=float)]
    for cj in c[1:-1]:
        q.append(q[-1] * r + cj)
    m = len(q)
    if m == 1:  # P linear: Q is the constant q_0, no root anywhere unless it vanishes
        return np.broadcast_to(q[0] != 0, r.shape).copy()
    for i in range(m - 1):
        for j in range(1, m - i):
            q[j] += q[j - 1]
    d = np.abs(r - 1.0)
    d *= 1.0 + 1e-6
    d += 1e-12
    bound = np.abs(q[0]) * d  # Horner in d: sum_{k>=1} |T_k| d^k
    for k in range(1, m - 1):
        bound += np.abs(q[k])
        bound *= d
    bound *= 1.0 + 1e-9
    return np.abs(q[m - 1]) > bound


def _roots_companion(c):
    """All roots of each polynomial (rows of ``c``), via batched companion eigenvalues.

    Leading zero coefficients are handled by grouping rows by their effective degree.
    Returns complex (N, deg) with NaN padding.
    """
    N, n1 = c.shape
    out = np.full((N, n1 - 1), np.nan + 0j)
    scale = np.max(np.abs(c), axis=1)
    lead = np.argmax(np.abs(c) > 1e-14 * np.maximum(scale, 1e-300)[:, None], axis=1)
    lead[~(scale > 0) | ~np.isfinite(scale)] = n1 - 1  # zero polynomial: no roots reported
    for L in np.unique(lead):
        idx = np.flatnonzero(lead == L)
        cc = c[idx, L:]
        deg = cc.shape[1] - 1
        if deg < 1:
            continue
        comp = np.zeros((idx.size, deg, deg))
        comp[:, 0, :] = -cc[:, 1:] / cc[:, :1]
        if deg > 1:
            comp[:, np.arange(1, deg), np.arange(deg - 1)] = 1.0
        out[idx, :deg] = np.linalg.eigvals(comp)
    return out


# ---------------------------------------------------------------------------------------------
# Equilibria over a batch (reference and small-angle paths work on flat parameter columns)
# ---------------------------------------------------------------------------------------------


def _sine_state(d, u, w, kt, ka, r_d):
    s1, s2 = d.sines(u, w, kt, ka)
    with np.errstate(invalid="ignore"):
        valid = (u > 0) & (np.abs(s1) <= 1 + 1e-12) & (np.abs(s2) <= 1 + 1e-12) & (w != 0)
    return s1, s2, valid


def _roots_closed_form(c):
    """All roots of cubics (rows of ``c``, shape (N, 4)) in closed form (:func:`cubic_roots`).

    Rows with a nearly vanishing leading coefficient, and other degrees, by companion
    eigenvalues. Complex (N, 3).
    """
    if c.shape[1] != 4:
        return _roots_companion(c)
    scale = np.max(np.abs(c), axis=1)
    good = np.abs(c[:, 0]) >= 1e-6 * scale
    out = np.empty((c.shape[0], 3), dtype=complex)
    if good.any():
        cg = c[good]
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            out[good] = cubic_roots(cg[:, 1] / cg[:, 0], cg[:, 2] / cg[:, 0], cg[:, 3] / cg[:, 0], merge=False)
    if (~good).any():
        out[~good] = _roots_companion(c[~good])
    return out


def _nominal_reference_sine(d, cols, roots_fun=None):
    """Nominal equilibrium from all roots (companion eigenvalues, or ``roots_fun``).

    Returns u, s1, s2, ok.
    """
    w = cols["omega"] * cols["r_d"] / cols["v"]
    kt, ka = cols["k_target"], cols["k_attacker"]
    c = d.coeffs(w, kt, ka)
    roots = (roots_fun or _roots_companion)(c)
    real = np.isfinite(roots) & (np.abs(roots.imag) <= 1e-7 * np.maximum(1.0, np.abs(roots.real))) & (roots.real > 0)
    N, m = roots.shape
    best_u = np.full(N, np.nan)
    best_d = np.full(N, np.inf)
    for j in range(m):
        uj = np.where(real[:, j], roots[:, j].real, 1.0)
        # polish (Newton on the polynomial, two steps)
        for _ in range(2):
            p, dp = _horner(c, uj)
            with np.errstate(divide="ignore", invalid="ignore"):
                st = np.where(dp != 0, p / dp, 0.0)
            uj = uj - np.where(np.isfinite(st), st, 0.0)
        _, _, valid = _sine_state(d, uj, w, kt, ka, cols["r_d"])
        ok = real[:, j] & valid
        dist = np.abs(uj - 1.0)
        better = ok & (dist < best_d)
        best_u[better] = uj[better]
        best_d[better] = dist[better]
    # straight flight: [0, 0, r_d] for every gain pair (RelativeModel._candidates)
    straight = w == 0
    best_u[straight] = 1.0
    ok = np.isfinite(best_u)
    u = np.where(ok, best_u, 1.0)
    s1, s2, _ = _sine_state(d, u, w, kt, ka, cols["r_d"])
    s1[straight] = 0.0
    s2[straight] = 0.0
    return u, s1, s2, ok


def _nominal_small_angle(d, cols, chunk=4000):
    """Forward-branch root of the scalar turn-rate equation closest to u = 1, batched."""
    from analysis.relative import _branch_angles

    N = cols["v"].size
    w_all = cols["omega"] * cols["r_d"] / cols["v"]
    u_out = np.full(N, np.nan)
    t_local = np.linspace(-4.0, 4.0, 801)
    g_global = np.geomspace(1e-3, 1e3, 401)

    def F(u, w, kt, ka):
        s1, s2 = d._geo(u, w)
        ok = (np.abs(s1) <= 1) & (np.abs(s2) <= 1)
        l1, l2 = _branch_angles(s1, "forward"), _branch_angles(s2, "forward")
        val = d._turn(l1, l2, np.sin(l1), np.sin(l2), u, w, kt, ka)
        return np.where(ok, np.broadcast_to(val, np.shape(u)), np.nan)

    for s in range(0, N, chunk):
        sl = slice(s, min(N, s + chunk))
        w = w_all[sl][:, None]
        kt, ka = cols["k_target"][sl][:, None], cols["k_attacker"][sl][:, None]
        n = w.shape[0]
        straight = w[:, 0] == 0
        loc = 1.0 + np.abs(w) * t_local[None, :]
        G = np.concatenate([loc, np.broadcast_to(g_global, (n, g_global.size))], axis=1)
        G = np.where(G > 0, G, np.nan)
        G.sort(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            vals = F(G, w, kt, ka)
            sg = np.sign(vals)
            br = np.isfinite(vals[:, :-1]) & np.isfinite(vals[:, 1:]) & (sg[:, :-1] * sg[:, 1:] <= 0)
        dist = np.where(br, np.abs(0.5 * (G[:, :-1] + G[:, 1:]) - 1.0), np.inf)
        j = np.argmin(dist, axis=1)
        has = np.isfinite(dist[np.arange(n), j])
        lo = G[np.arange(n), j]
        hi = G[np.arange(n), j + 1]
        flo = vals[np.arange(n), j]
        w1, kt1, ka1 = w[:, 0], kt[:, 0], ka[:, 0]
        with np.errstate(invalid="ignore", divide="ignore"):
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                fm = F(mid, w1, kt1, ka1)
                left = np.sign(fm) == np.sign(flo)
                lo = np.where(left, mid, lo)
                flo = np.where(left, fm, flo)
                hi = np.where(left, hi, mid)
        u = np.where(has, 0.5 * (lo + hi), np.nan)
        u[straight] = 1.0  # [0, 0, r_d] for every gain pair (RelativeModel._candidates)
        u_out[sl] = u
    ok = np.isfinite(u_out)
    u = np.where(ok, u_out, 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        s1, s2 = d._geo(u, w_all)
    s1 = np.where(w_all == 0, 0.0, s1)
    s2 = np.where(w_all == 0, 0.0, s2)
    return u, np.clip(s1, -1, 1), np.clip(s2, -1, 1), ok


def _polish_newton(d, x, cols, steps=3):
    """Vectorized Newton on the full 3-D system with the lambdified rhs/Jacobian."""
    args = (cols["v"], cols["r_d"], cols["omega"], cols["k_target"], cols["k_attacker"])
    for _ in range(steps):
        f = np.stack([np.broadcast_to(fi, x.shape[:1]) for fi in d._f_np(x[:, 0], x[:, 1], x[:, 2], *args)], axis=1)
        J = _jac_batch(d._J_np, x, args)
        # singular or non-finite Jacobians (e.g. straight flight with K_T + K_A = 0): no step
        with np.errstate(invalid="ignore", over="ignore"):
            norm = np.max(np.abs(J), axis=(1, 2))
            det = np.linalg.det(np.where(np.isfinite(J), J, 0.0))
            good = np.isfinite(norm) & (np.abs(det) > 1e-12 * norm**3)
        J[~good] = np.eye(3)
        rhs = np.where(good[:, None] & np.isfinite(f), -f, 0.0)
        dx = np.linalg.solve(J, rhs[..., None])[..., 0]
        xn = x + np.where(np.isfinite(dx), dx, 0.0)
        fn = np.stack([np.broadcast_to(fi, x.shape[:1]) for fi in d._f_np(xn[:, 0], xn[:, 1], xn[:, 2], *args)], axis=1)
        better = np.max(np.abs(fn), axis=1) < np.max(np.abs(f), axis=1)
        x = np.where(better[:, None], xn, x)
    f = np.stack([np.broadcast_to(fi, x.shape[:1]) for fi in d._f_np(x[:, 0], x[:, 1], x[:, 2], *args)], axis=1)
    return x, np.max(np.abs(f), axis=1)


def _jac_batch(fun, x, args):
    """Evaluate a lambdified 3x3 nested-list Jacobian over the batch -> (N, 3, 3)."""
    J = fun(x[:, 0], x[:, 1], x[:, 2], *args) if len(args) == 5 else fun(*args)
    out = np.empty((x.shape[0], 3, 3))
    for i in range(3):
        for j in range(3):
            out[:, i, j] = J[i][j]
    return out


def _nominal(model, cols, chunk=4000):
    """Nominal equilibria on flat columns.

    Companion roots (sine, reference) or the bracketed scalar equation plus Newton polish
    (small-angle, both paths; ``chunk`` points at a time).
    """
    d = _derivation(model.lateral, model.velocity)
    if model.lateral == "sine":
        u, s1, s2, ok = _nominal_reference_sine(d, cols)
        s1, s2 = np.clip(s1, -1, 1), np.clip(s2, -1, 1)
        x = np.stack([np.arcsin(s1), np.arcsin(s2), u * cols["r_d"]], axis=1)
    else:
        u, s1, s2, ok = _nominal_small_angle(d, cols, chunk=chunk)
        x = np.stack([np.arcsin(s1), np.arcsin(s2), u * cols["r_d"]], axis=1)
        x, res = _polish_newton(d, x, cols)
        ok &= res <= 1e-10
        s1, s2 = np.sin(x[:, 0]), np.sin(x[:, 1])
    c1, c2 = np.cos(x[:, 0]), np.cos(x[:, 1])
    return d, x, (s1, c1, s2, c2), ok


def _trig_args(x, trig, cols):
    s1, c1, s2, c2 = trig
    return (x[:, 0], x[:, 1], s1, c1, s2, c2, x[:, 2], cols["v"], cols["r_d"], cols["omega"],
            cols["k_target"], cols["k_attacker"])


# ---------------------------------------------------------------------------------------------
# Cubic roots, vectorized
# ---------------------------------------------------------------------------------------------


def _cubic_real_root(a2, a1, a0, polish=1):
    """One real root of ``s^3 + a2 s^2 + a1 s + a0`` (arrays of one shape), polished.

    Cardano where the discriminant of the depressed cubic is positive (one real root), the
    trigonometric form elsewhere (three real roots; it gives the largest); each formula is
    evaluated on its own points only. ``polish`` guarded Newton steps follow (the closed forms
    are accurate to ~1e-13 of the root scale: one step reaches rounding).
    """
    sh = a2 * (1.0 / 3.0)
    p = a1 - a2 * sh
    q = 2.0 * sh * sh
    q -= a1
    q *= sh
    q += a0  # 2 sh^3 - sh a1 + a0
    disc = 0.5 * q
    disc *= disc
    t = p * (1.0 / 3.0)
    disc += t * t * t
    one = disc > 0
    n1 = int(np.count_nonzero(one))
    N = one.size

    def cardano(p, q, disc):
        A = np.sqrt(disc)
        A += 0.5 * np.abs(q)
        np.cbrt(A, out=A)
        np.copysign(A, q, out=A)
        A *= -1.0  # A = -sign(q) cbrt(|q| / 2 + sqrt(disc)) != 0
        return A - p / (3.0 * A)

    def trig(p, q):
        m = np.maximum(p * (-1.0 / 3.0), 0.0)
        np.sqrt(m, out=m)
        m *= 2.0
        with np.errstate(invalid="ignore", divide="ignore"):
            arg = 3.0 * q / (p * m)
        arg[m == 0] = 0.0
        np.clip(arg, -1.0, 1.0, out=arg)
        np.arccos(arg, out=arg)
        arg *= 1.0 / 3.0
        np.cos(arg, out=arg)
        return m * arg

    if n1 == N:
        r = cardano(p, q, disc)
    elif n1 == 0:
        r = trig(p, q)
    elif n1 >= N // 2:
        with np.errstate(invalid="ignore"):
            r = cardano(p, q, disc)
        i3 = np.flatnonzero(~one.reshape(-1))
        r.reshape(-1)[i3] = trig(p.reshape(-1)[i3], q.reshape(-1)[i3])
    else:
        r = trig(p, q)
        i1 = np.flatnonzero(one.reshape(-1))
        r.reshape(-1)[i1] = cardano(p.reshape(-1)[i1], q.reshape(-1)[i1], disc.reshape(-1)[i1])
    r -= sh
    f = np.empty_like(r)
    df = np.empty_like(r)
    # At a (nearly) multiple root f and f' both vanish to rounding and their ratio is
    # meaningless: a step larger than 1e-6 of the root scale is not a polish, it is skipped.
    lim = np.abs(r)
    lim += np.abs(a2)
    lim *= 1e-6
    for _ in range(polish):
        np.add(r, a2, out=f)
        f *= r
        f += a1
        f *= r
        f += a0
        np.multiply(r, 3.0, out=df)
        df += 2.0 * a2
        df *= r
        df += a1
        f /= df
        r -= np.where(np.abs(f) <= lim, f, 0.0)  # NaN (f' = 0) compares False
    return r


def _cubic_abscissa(a2, a1, a0):
    """Largest real part of the roots of ``s^3 + a2 s^2 + a1 s + a0`` (arrays of one shape).

    Only the abscissa is formed, in the depressed variable ``y = s + a2 / 3``
    (``y^3 + p y + q``): where the discriminant ``(q / 2)^2 + (p / 3)^3`` is positive, Cardano's
    real root ``y0 = A + B`` (``A B = -p / 3``) and the complex pair's real part ``-y0 / 2``
    (the roots sum to 0), so the abscissa is ``max(y0, -y0 / 2)``; elsewhere the trigonometric
    form's largest root ``m cos(arccos(3 q / (p m)) / 3)``, ``m = 2 sqrt(-p / 3)``. Each formula
    is evaluated on its own points only. Points near a multiple root that matters (the complex
    pair's gap ``sqrt(3) |A - B|``, or the gap of the two largest real roots, at most
    ``1e-4`` of the root scale, cf. :data:`_NEAR`) go through :func:`cubic_roots`, which
    merges clusters that rounding cannot resolve (:func:`analysis.relative.merge_clusters`).
    """
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        if _kernels_on():
            top, near = map_kernels.cubic_abscissa(a2, a1, a0, _NEAR)
        else:
            top, near = _cubic_abscissa_numpy(a2, a1, a0)
        idx = np.flatnonzero(near.reshape(-1))
        if idx.size:
            at = np.unravel_index(idx, top.shape)
            sub = [_take(a, top.shape, at) for a in (a2, a1, a0)]
            top.reshape(-1)[idx] = cubic_roots(*sub)[:, 0].real
        return top


def _cubic_abscissa_numpy(a2, a1, a0):
    """The abscissa and the near-multiple flag of :func:`_cubic_abscissa` as array expressions.

    The reference of the compiled kernel :func:`analysis.map_kernels.cubic_abscissa`.
    """
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        sh = a2 * (1.0 / 3.0)
        p = a2 * sh
        np.subtract(a1, p, out=p)  # a1 - a2^2 / 3
        q = sh * sh
        q *= 2.0
        q -= a1
        q *= sh
        q += a0  # 2 sh^3 - sh a1 + a0
        disc = q * 0.5
        disc *= disc
        t = p * (1.0 / 3.0)
        t3 = t * t
        t3 *= t
        disc += t3
        one = disc > 0
        n1 = int(np.count_nonzero(one))
        N = one.size

        def cardano(p, q, disc, sh):
            A = np.sqrt(disc)
            A += 0.5 * np.abs(q)
            np.cbrt(A, out=A)
            np.copysign(A, q, out=A)
            A *= -1.0  # A = -sign(q) cbrt(|q| / 2 + sqrt(disc)) != 0
            B = p / A
            B *= -1.0 / 3.0
            y0 = A + B
            top = y0 * -0.5
            np.maximum(top, y0, out=top)
            # near: pair gap^2 = 3 (A - B)^2 against 9 (sh^2 + A^2 + B^2) >= sum |s_i|^2
            gap = A - B
            gap *= gap
            A *= A
            B *= B
            A += B
            A += sh * sh
            A *= 3.0 * _NEAR
            near = gap <= A
            return top, near

        def trig(p, q, sh):
            m = np.maximum(p * (-1.0 / 3.0), 0.0)
            np.sqrt(m, out=m)
            m *= 2.0
            arg = p * m
            np.divide(q, arg, out=arg)
            arg *= 3.0
            arg[m == 0] = 0.0
            np.clip(arg, -1.0, 1.0, out=arg)
            # near: the two largest roots' gap^2 = 3 m^2 sin^2((pi - theta) / 3)
            # >= m^2 (1 + cos theta) / 3, against 6 (sh^2 + m^2) >= sum s_i^2
            m2 = m * m
            gap = arg + 1.0
            gap *= m2
            m2 += sh * sh
            m2 *= 18.0 * _NEAR
            near = gap <= m2
            np.arccos(arg, out=arg)
            arg *= 1.0 / 3.0
            np.cos(arg, out=arg)
            arg *= m
            return arg, near

        shb = _bcast(sh, one.shape)
        if n1 == N:
            top, near = cardano(p, q, disc, shb)
        elif n1 == 0:
            top, near = trig(p, q, shb)
        else:
            top = np.empty(one.shape)
            near = np.empty(one.shape, dtype=bool)
            of, tf, nf = one.reshape(-1), top.reshape(-1), near.reshape(-1)
            pf, qf, sf = p.reshape(-1), q.reshape(-1), shb.reshape(-1)
            i1 = np.flatnonzero(of)
            i3 = np.flatnonzero(~of)
            tf[i1], nf[i1] = cardano(pf[i1], qf[i1], disc.reshape(-1)[i1], sf[i1])
            tf[i3], nf[i3] = trig(pf[i3], qf[i3], sf[i3])
        top -= sh
        return top, near


def cubic_roots(a2: ArrayLike, a1: ArrayLike, a0: ArrayLike, *, merge: bool = True) -> np.ndarray:
    """Roots of ``s^3 + a2 s^2 + a1 s + a0`` (batched), sorted by real part descending.

    This is the characteristic polynomial ``det(sI - A)`` of Eq. 19. One real root in closed
    form (Cardano where the discriminant is positive, the trigonometric form elsewhere),
    polished by two Newton steps (skipped at a multiple root, where they are meaningless); the
    other two from the deflated quadratic (numerically stable form). Roots closer than
    ``CLUSTER_RTOL`` of the root scale ``sum |s_i|`` (three of them: ``300 CLUSTER_RTOL``,
    rounding splits a triple root by ``~eps^(1/3)``) are replaced by their mean
    (:func:`analysis.relative.merge_clusters`, as for every eigenvalue of the package), which
    rounding does not move.

    Parameters
    ----------
    a2, a1, a0 : array_like, shape (N,)
        Coefficients (1/s, 1/s^2, 1/s^3).
    merge : bool
        Merge unresolvable clusters (default); ``False`` returns the raw closed-form roots.

    Returns
    -------
    numpy.ndarray, shape (N, 3), complex (1/s)
        A complex pair is ordered with the positive imaginary part first.
    """
    a2, a1, a0 = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (a2, a1, a0)))
    if a2.ndim != 1:
        raise ValueError(f"cubic_roots: a2, a1, a0 must be 1-D (N,) arrays, got shape {a2.shape}")
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        r = _cubic_real_root(a2, a1, a0, polish=2)
        b = a2 + r
        c = a1 + r * b
        d2 = 0.25 * b * b - c
        sqd = np.sqrt(np.abs(d2))
        realpair = d2 >= 0
        hb = -0.5 * b
        big = hb - np.copysign(sqd, b)
        small = np.where(big != 0, c / big, hb)
    hi = np.where(realpair, np.maximum(big, small), hb)
    lo = np.where(realpair, np.minimum(big, small), hb)
    im = np.where(realpair, 0.0, sqd)
    # order (r, hi, lo) by real part, descending; a complex pair keeps +imag first
    r_first = r >= hi
    r_last = r < lo
    out = np.empty(a2.shape + (3,), dtype=complex)
    out.real[:, 0] = np.where(r_first, r, hi)
    out.real[:, 1] = np.where(r_first, hi, np.where(r_last, lo, r))
    out.real[:, 2] = np.where(r_last, r, lo)
    out.imag[:, 0] = np.where(r_first, 0.0, im)
    out.imag[:, 1] = np.where(r_first, im, np.where(r_last, -im, 0.0))
    out.imag[:, 2] = np.where(r_last, 0.0, -im)
    # unresolvable clusters (a multiple root split by rounding) -> their mean, as for eigvals
    return merge_clusters(out) if merge else out


# ---------------------------------------------------------------------------------------------
# Fast path, sine law: one tile in broadcast form
# ---------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=None)
def _char_kernel(lateral, velocity):
    """Dimensionless characteristic cubic of one law variant, lambdified once.

    With ``rho = u r_d`` (and ``omega = w v / r_d``) the coefficients of ``det(sI - A)`` are
    ``a_k = (v / r_d)^k A_k``; returns ``(fun, uses_angles, uses_s1_c1)`` with
    ``fun(lambda_prev, lambda_k, S1, C1, S2, C2, u, w, k_target, k_attacker) -> [A2, A1, A0]``,
    or ``None`` when SymPy finds ``A_k`` depending on ``v`` or ``r_d`` (then the dimensional
    :attr:`_Derivation._char` is used).
    """
    import sympy as sp

    d = _derivation(lateral, velocity)
    l1, l2, rho = d.x
    P = d.params
    S1, C1, S2, C2 = d.trig
    v, r_d = P["v"], P["r_d"]
    sub = {rho: d.u * r_d, P["omega"]: d.w * v / r_d}
    coeffs = d.char_trig.all_coeffs()[1:]
    dimless = [sp.cancel(sp.expand(a.subs(sub)) / (v / r_d) ** (k + 1)) for k, a in enumerate(coeffs)]
    if any(e.has(v) or e.has(r_d) for e in dimless):  # pragma: no cover - not for these models
        return None
    uses_angles = any(e.has(l1) or e.has(l2) for e in dimless)
    if not uses_angles:
        # Evaluated at an equilibrium only: the closing and rho rows give S1 and C1 in terms of
        # S2, C2, u, w (e.g. downstream S1 = u (S2 + w), C1 = u C2), and C2^2 = 1 - S2^2 on the
        # remainder; the coefficients shrink from ~50 to ~15 operations.
        at = {S1: d.s1_at_equilibrium, C1: d.c1_at_equilibrium}
        circle = sp.Poly(C2**2 - (1 - S2**2), C2)
        reduced = []
        for e in dimless:
            num, den = sp.fraction(sp.cancel(sp.together(e.subs(at))))
            num = sp.rem(sp.Poly(sp.expand(num), C2), circle).as_expr()
            reduced.append(sp.factor(num) / sp.factor(den))
        dimless = reduced
    args = (l1, l2, S1, C1, S2, C2, d.u, d.w, P["k_target"], P["k_attacker"])
    uses_s1c1 = any(e.has(S1) or e.has(C1) for e in dimless)
    return sp.lambdify(args, dimless, "numpy", cse=True), uses_angles, uses_s1c1


def _full(x, shape):
    """``x`` as a writable C-contiguous float array of ``shape`` (no copy when it is one)."""
    x = np.asarray(x, dtype=float)
    if x.shape == shape and x.flags.writeable and x.flags.c_contiguous:
        return x
    return np.array(np.broadcast_to(x, shape))


def _sine_block_state(d, u, w, kt, ka, validity=True):
    """Sines of the equilibrium angles at separation ``u`` (``w != 0``) and validity.

    In broadcast form; the better conditioned formula per point (see ``_Derivation.sines``).
    ``validity=False``: the validity (``u > 0``, sines within ``1 + 1e-12``) is not formed
    (``None``; :func:`analysis.map_kernels.sine_finish` forms it).
    """
    shape = u.shape
    den = _full(d._singular(u, w, kt, ka), shape)
    if d._s2_num is not None:  # s2 = num / den, s1 from the closing row
        s2 = _full(d._s2_num(u, w, kt, ka), shape)
        s2 /= den
        s1 = _full(d._s1_eq(u, w, s2), shape)
    else:  # pragma: no cover - not for these models
        s1, s2 = (_full(s, shape) for s in d._s_sine(u, w, kt, ka))
    # linear solve loses (|K_T| u + |K_A|) / den digits, the geometric form (1 + w^2) / |w|
    if _kernels_on():
        geo = map_kernels.sine_geo_test(den, s2, u, kt, ka, w)
    else:
        np.abs(den, out=den)
        loss = np.abs(kt) * u
        loss += np.abs(ka)
        loss *= np.abs(w)
        den *= 1.0 + w * w
        geo = den < loss
        geo |= ~np.isfinite(s2)  # s1 follows from s2
    ig = np.flatnonzero(geo.reshape(-1))
    if ig.size:
        ub = u.reshape(-1)[ig]
        wb = _take(w, shape, np.unravel_index(ig, shape))
        g1, g2 = (_bcast(x, ub.shape) for x in d._geo(ub, wb))
        s1.reshape(-1)[ig] = g1
        s2.reshape(-1)[ig] = g2
    if not validity:
        return s1, s2, None
    valid = u > 0
    valid &= np.abs(s1) <= 1 + 1e-12
    valid &= np.abs(s2) <= 1 + 1e-12
    return s1, s2, valid


def _straight_tile(P, shape, full, out=None):
    """Straight flight (``w = 0``), every law variant: closed form at ``[0, 0, r_d]``.

    There the Jacobian is block diagonal for all four variants: ``-v / r_d`` (the ``rho`` row)
    and the block ``(v / r_d) [[-1, 1], [-K_T - 1, 1 - K_A]]``, so
    ``det(sI - A) = (s + 1)(s^2 + K_A s + K_A + K_T)`` in units of ``v / r_d``. The quadratic's
    roots are taken in the cancellation-free form; a double root (``K_A^2 = 4 (K_A + K_T)``)
    or a root coinciding with ``-1`` (``K_T = -1``) is exact.
    """
    kt, ka = P["k_target"], P["k_attacker"]
    scale = P["v"] / P["r_d"]
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        h = np.multiply(ka, 0.5)
        q = np.add(ka, kt)
        disc = h * h - q
        real = disc >= 0
        sq = np.sqrt(np.abs(disc))
        if not full:
            # Largest real part of the quadratic's roots, cancellation-free: for h <= 0 it is
            # -h + sqrt(max(disc, 0)) (both terms >= 0); for h > 0 it is the smaller-magnitude
            # root -q / (h + sqrt(disc)) when real, -h when complex, i.e. the larger of the two.
            sqr = np.maximum(disc, 0.0, out=disc)
            np.sqrt(sqr, out=sqr)
            hs = sqr + h
            np.divide(q, hs, out=hs)
            np.negative(hs, out=hs)
            np.maximum(hs, -h, out=hs)
            sqr -= h
            top = np.where(h > 0, hs, sqr)
            if out is None or top.shape != shape:
                out = np.empty(shape)
            np.maximum(top, -1.0, out=out)
            out *= scale
            return out, None, None, 0, None
        r1 = -(h + np.copysign(sq, h))
        r2 = np.where(r1 != 0, q / np.where(r1 != 0, r1, 1.0), 0.0)
        top = np.where(real, np.maximum(r1, r2), -h)
        sa = np.maximum(top, -1.0) * scale
    sa = np.array(np.broadcast_to(sa, shape))
    eig = state = None
    if full:
        pair_hi = np.where(real, np.maximum(r1, r2), -h) + 1j * np.where(real, 0.0, sq)
        pair_lo = np.where(real, np.minimum(r1, r2), -h) - 1j * np.where(real, 0.0, sq)
        e = np.stack(np.broadcast_arrays(pair_hi, pair_lo, np.full(np.shape(pair_hi), -1.0 + 0j)), axis=-1)
        e = e * np.asarray(scale)[..., None]
        e = np.broadcast_to(e, shape + (3,))
        idx = np.argsort(-e.real, axis=-1, kind="stable")
        eig = np.take_along_axis(e, idx, axis=-1)
        state = np.zeros(shape + (3,))
        state[..., 2] = np.broadcast_to(P["r_d"], shape)
    return sa, eig, state, 0, None


def _tile(model, tile_fun, P, shape, full, out=None):
    """One tile: straight-flight points in closed form, the others by the law's tile function.

    ``out``: optional array of ``shape`` that the straight-flight path writes into directly.
    """
    om = P["omega"]
    if isinstance(om, float):
        straight = np.asarray(om == 0.0)
    else:
        straight = np.asarray(om * P["r_d"] / P["v"]) == 0
    if straight.all():
        return _straight_tile(P, shape, full, out=out)
    out = list(tile_fun(model, P, shape, full))
    if straight.any():
        st = _straight_tile(P, shape, full)
        m = np.broadcast_to(straight, shape)
        out[0][m] = st[0][m]
        if full:
            out[1][m] = st[1][m]
            out[2][m] = st[2][m]
        if out[4] is not None:  # deferred points that are straight flight are done
            out[4] = out[4][~m.reshape(-1)[out[4]]]
    return tuple(out)


def _sine_tile(model, P, shape, full, direct=False):
    """Spectral abscissa (and, when ``full``, eigenvalues and states) of one tile, sine law.

    Parameters
    ----------
    model : RelativeModel
    P : dict of str to float or numpy.ndarray
        Parameters in broadcast form (see :func:`_tile_params`), SI units.
    shape : tuple of int
        Tile shape ``(n, m)``.
    full : bool
        Also return eigenvalues ``(n, m, 3)`` (1/s) and states ``(n, m, 3)`` (rad, rad, m).
    direct : bool
        Equilibria from all roots of the polynomial (closed form for the cubic, companion
        eigenvalues otherwise) instead of certified Newton: the fallback, called once for all
        the points that the tiles deferred.

    Returns
    -------
    tuple
        ``(sa, eig, state, fallback_points, deferred)``; ``eig, state`` are ``None`` unless
        ``full``; ``deferred`` the flat indices of the points left NaN for the fallback (``None``
        when ``direct``).
    """
    d = _derivation(model.lateral, model.velocity)
    kern = _char_kernel(model.lateral, model.velocity)
    v, r_d, om, kt, ka = (P[n] for n in ("v", "r_d", "omega", "k_target", "k_attacker"))
    w = om * r_d / v
    c = [np.asarray(ci, dtype=float) for ci in d._coeffs(w, kt, ka)]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if direct:
            # all roots in closed form for the downstream cubic, companion otherwise
            flat = {k: np.broadcast_to(x, shape) for k, x in P.items()}
            u, s1, s2, ok = _nominal_reference_sine(d, flat, roots_fun=_roots_closed_form)
            bad = None
        else:
            # the downstream cubic's unconverged points go straight to the fallback; the upstream
            # quintic first gets damped steps (its fallback is companion eigenvalues)
            u, conv = _newton_from_one(c, shape, extra=0 if len(c) == 4 else 40)
        need_c1 = full or kern is None or kern[2]
        need_angles = full or kern is None or kern[1]
        if not direct and _kernels_on():
            # validity, clipping and cosines in one compiled pass
            s1, s2, _ = _sine_block_state(d, u, w, kt, ka, validity=False)
            ok = _certify_closest(c, u)
            C1, C2 = map_kernels.sine_finish(u, conv, ok, s1, s2, need_c1 or need_angles)
            C1 = C1 if need_c1 else None
        else:
            if not direct:
                s1, s2, valid = _sine_block_state(d, u, w, kt, ka)
                ok = _certify_closest(c, u)
                ok &= conv
                ok &= valid
            if need_c1 or need_angles:
                np.clip(s1, -1.0, 1.0, out=s1)
            np.clip(s2, -1.0, 1.0, out=s2)
            C1 = np.sqrt((1.0 - s1) * (1.0 + s1)) if need_c1 else None  # forward branch: cos >= 0
            C2 = np.sqrt((1.0 - s2) * (1.0 + s2))
        if not direct:
            bad = np.flatnonzero(~ok.reshape(-1))
        l1 = np.arcsin(s1) if need_angles else None
        l2 = np.arcsin(s2) if need_angles else None
        scale = v / r_d
        if kern is not None:
            A = [_bcast(a, shape) for a in kern[0](l1, l2, s1, C1, s2, C2, u, w, kt, ka)]
        else:  # pragma: no cover - dimensional fallback
            A = [np.broadcast_to(a, shape) / scale ** (k + 1)
                 for k, a in enumerate(d._char(l1, l2, s1, C1, s2, C2, u * r_d, v, r_d, om, kt, ka))]
        sa = _cubic_abscissa(*A)
        sa *= scale
    sa[~ok] = np.nan
    eig = state = None
    if full:
        eig = cubic_roots(*(np.ravel(a) for a in A)).reshape(shape + (3,))
        eig *= np.asarray(scale)[..., None]
        eig[~ok] = np.nan
        state = np.stack(np.broadcast_arrays(l1, l2, u * r_d), axis=-1)
        state[~ok] = np.nan
    return sa, eig, state, int(np.size(bad)) if bad is not None else 0, bad


def _flat_tile(model, P, shape, full):
    """Small-angle law (any law, in fact) on flat columns of one tile: the generic path."""
    cols = {k: np.broadcast_to(x, shape).reshape(-1).astype(float) for k, x in P.items()}
    eig, x = _evaluate_block(model, cols, fast=True)
    sa = eig[:, 0].real.copy().reshape(shape)
    return sa, eig.reshape(shape + (3,)), x.reshape(shape + (3,)), 0, None


def _tile_function(model):
    """The law's tile function.

    The SymPy work (not thread-safe, cached) happens here, before any pool starts.
    """
    _derivation(model.lateral, model.velocity)
    if model.lateral != "sine":
        return _flat_tile
    _char_kernel(model.lateral, model.velocity)
    return _sine_tile


def _map_tiles(run, tiles):
    """``[run(t) for t in tiles]`` on a pool of :data:`THREADS` threads (numpy releases the GIL)."""
    nthreads = min(len(tiles), THREADS or os.cpu_count() or 1)
    if nthreads > 1:
        with ThreadPoolExecutor(max_workers=nthreads) as pool:
            return list(pool.map(run, tiles))
    return list(map(run, tiles))


def _evaluate_fast(model, grid, fixed, full):
    """Tiled, threaded fast evaluation; returns names, axes, fixed values, sa, eig, x, nfall."""
    names, axes, values, fixed_values = _validate(model, grid, fixed)
    shape = (axes[0].size, axes[1].size)
    tile_fun = _tile_function(model)
    sa = np.empty(shape)
    eig = np.empty(shape + (3,), dtype=complex) if full else None
    x = np.empty(shape + (3,)) if full else None
    tiles = _tiles(shape, CHUNK)
    # A large block allocated and released at once: glibc then raises its mmap/trim thresholds
    # above the tile temporaries' size, so they are recycled instead of being mapped, faulted
    # in and unmapped again for every operation (measured: 1.7x on the first call).
    np.empty(64 * CHUNK)

    def run(tile):
        rows, cols = tile
        P = _tile_params(names, axes, values, rows, cols)
        tshape = (rows.stop - rows.start, cols.stop - cols.start)
        view = sa[rows, cols]
        s, e, xs, nf, bad = _tile(model, tile_fun, P, tshape, full, out=view)
        if s is not view:
            view[...] = s
        if full:
            eig[rows, cols] = e
            x[rows, cols] = xs
        if bad is None or not bad.size:
            return nf, None
        i, j = np.divmod(bad, tshape[1])
        return nf, (i + rows.start, j + cols.start)

    results = _map_tiles(run, tiles)
    nfall = sum(r[0] for r in results)
    deferred = [r[1] for r in results if r[1] is not None]
    if deferred:  # one fallback call for every deferred point of every tile
        I = np.concatenate([d_[0] for d_ in deferred])
        J = np.concatenate([d_[1] for d_ in deferred])
        P = dict(values)
        P[names[0]], P[names[1]] = axes[0][I], axes[1][J]
        P = {k: np.broadcast_to(np.asarray(p_, dtype=float), I.shape) for k, p_ in P.items()}
        s, e, xs, _, _ = tile_fun(model, P, I.shape, full, direct=True)
        sa[I, J] = s
        if full:
            eig[I, J] = e
            x[I, J] = xs
    return names, axes, fixed_values, sa, eig, x, nfall


def _evaluate_points(model, params):
    """Fast path on flat parameter columns (dict of ``(N,)`` arrays): the spectral abscissa."""
    N = params["v"].size
    tile_fun = _tile_function(model)
    sa = np.empty(N)
    tiles = [slice(i, min(N, i + CHUNK)) for i in range(0, N, CHUNK)]

    def run(sl):
        P = {k: x[sl] for k, x in params.items()}
        view = sa[sl]
        s, _, _, _, bad = _tile(model, tile_fun, P, (sl.stop - sl.start,), False, out=view)
        if s is not view:
            view[...] = s
        return None if bad is None or not bad.size else bad + sl.start

    deferred = [b for b in _map_tiles(run, tiles) if b is not None]
    if deferred:  # one fallback call for every deferred point
        idx = np.concatenate(deferred)
        sa[idx] = tile_fun(model, {k: x[idx] for k, x in params.items()}, idx.shape, False, direct=True)[0]
    return sa


def _evaluate_block(model, cols, fast):
    """Eigenvalues ``(N, 3)`` and states ``(N, 3)`` on flat columns.

    The reference path (``fast=False``: eigvals of the lambdified Jacobian) or the small-angle
    fast path (characteristic cubic, :func:`cubic_roots`).
    """
    # the fast path brackets 256 points at a time: (256, 1201) temporaries stay in cache
    d, x, trig, ok = _nominal(model, cols, chunk=256 if fast else 4000)
    args = _trig_args(x, trig, cols)
    n = x.shape[0]
    if fast:
        a2, a1, a0 = (np.broadcast_to(a, (n,)) for a in d._char(*args))
        eig = cubic_roots(a2, a1, a0)
    else:
        J = _jac_batch(d._jac, x, args)
        J = np.where(np.isfinite(J), J, 0.0)
        eig = np.linalg.eigvals(J)
        idx = np.argsort(-eig.real, axis=1, kind="stable")
        eig = merge_clusters(np.take_along_axis(eig, idx, axis=1))
    eig[~ok] = np.nan
    x[~ok] = np.nan
    return eig, x


def _evaluate_reference(model, grid, fixed):
    names, axes, cols, fixed_values = _prepare(model, grid, fixed)
    eig, x = _evaluate_block(model, cols, fast=False)
    sa = eig[:, 0].real.copy()
    return names, axes, fixed_values, sa, eig, x


# ---------------------------------------------------------------------------------------------
# Public
# ---------------------------------------------------------------------------------------------


def stability_map(model: RelativeModel, grid: Mapping[str, ArrayLike], *, v: float | None = None,
                  r_d: float | None = None, omega: float | None = None, k_target: float | None = None,
                  k_attacker: float | None = None) -> xr.DataArray:
    """Spectral abscissa at the nominal equilibrium over a 2-D parameter grid (fast).

    The nominal equilibrium generalizes Eq. 16; the spectral abscissa is the largest real part
    of the roots of the characteristic polynomial ``det(sI - A)`` of the linearization
    (Eq. 17-19); the point is stable (Theorem 1) where it is negative.

    Parameters
    ----------
    model : RelativeModel
        Law variant; its gains are the defaults for ``k_target`` and ``k_attacker``.
    grid : dict of str to array_like
        Exactly two axes, names from :data:`GRID_NAMES`, each a 1-D array of shape (n,) and
        (m,) (units: gains -, ``v`` m/s, ``r_d`` m, ``omega`` rad/s). The order of the keys is
        the order of the dims.
    v : float, optional
        Speed (m/s); required unless on the grid.
    r_d : float, optional
        Desired separation (m); required unless on the grid.
    omega : float, optional
        Predecessor's turn rate (rad/s); required unless on the grid.
    k_target, k_attacker : float, optional
        Gains (-) when not on the grid; default the model's.

    Returns
    -------
    xarray.DataArray, shape (n, m)
        Named ``spectral_abscissa``, units ``1/s``, dims the two grid names, NaN where no
        nominal equilibrium exists; coordinate ``stable`` (bool, same dims: the verdict
        ``"stable"`` of :func:`stability_verdict`, i.e. abscissa below
        ``-MARGINAL_RTOL v / r_d``) and attrs holding the law variant, the fixed values,
        ``marginal_rtol`` and the number of points the certified Newton path left to the
        all-roots fallback (``fallback_points``).

    Raises
    ------
    TypeError
        ``model`` not a :class:`RelativeModel`, or a fixed value not a real number.
    ValueError
        Bad grid (not two known names, not 1-D), a parameter outside its accepted range
        (:data:`analysis.relative.PARAMETER_RANGES`: finite, ``v`` and ``r_d`` in
        [1e-6, 1e6] m/s and m, ``omega`` and the gains in [-1e6, 1e6]), a parameter both on
        the grid and fixed, or a required fixed value missing.

    Examples
    --------
    >>> import numpy as np
    >>> m = RelativeModel()
    >>> da = stability_map(m, {"k_target": [1.0, 2.0], "k_attacker": [3.0, 4.0]}, v=30.0,
    ...                    r_d=50.0, omega=np.deg2rad(3.0))
    >>> da.dims, bool(da.stable.all())
    (('k_target', 'k_attacker'), True)
    """
    fixed = {"v": v, "r_d": r_d, "omega": omega, "k_target": k_target, "k_attacker": k_attacker}
    names, axes, fv, sa, _, _, nfall = _evaluate_fast(model, grid, fixed, full=False)
    da = _wrap_output(model, names, axes, fv, sa, "fast")
    da.attrs["fallback_points"] = int(nfall)
    return da


def spectral_abscissa(model: RelativeModel, *, v: ArrayLike, r_d: ArrayLike, omega: ArrayLike,
                      k_target: ArrayLike | None = None, k_attacker: ArrayLike | None = None) -> np.ndarray:
    """Spectral abscissa at the nominal equilibrium, pointwise (fast path of the map).

    The parameters are broadcast together (numpy rules) and every resulting point is one
    sample, e.g. Monte Carlo samples of gains and speeds, not the axes of a grid (see
    :func:`stability_map` for a grid). Same computation as :func:`stability_map`: the nominal
    equilibrium (forward branch, separation closest to ``r_d``, cf. Eq. 16) and the largest
    real part of the roots of ``det(sI - A)`` (Eq. 17-19).

    Parameters
    ----------
    model : RelativeModel
        Law variant; its gains are the defaults for ``k_target`` and ``k_attacker``.
    v : float or array_like
        Speed (m/s), > 0.
    r_d : float or array_like
        Desired separation (m), > 0.
    omega : float or array_like
        Predecessor's turn rate (rad/s).
    k_target, k_attacker : float or array_like, optional
        Gains (-); default the model's.

    Returns
    -------
    numpy.ndarray, float, the broadcast shape of the parameters (1/s)
        NaN where no nominal equilibrium exists.

    Raises
    ------
    TypeError
        ``model`` not a :class:`RelativeModel`, or a parameter not numeric.
    ValueError
        Parameters that do not broadcast, are not finite, or ``v``/``r_d`` not positive.

    Examples
    --------
    >>> m = RelativeModel()
    >>> sa = spectral_abscissa(m, v=30.0, r_d=50.0, omega=0.0, k_target=[1.0, 2.0])
    >>> sa.shape, bool((sa < 0).all())
    ((2,), True)
    """
    if not isinstance(model, RelativeModel):
        raise TypeError(f"model must be an analysis.relative.RelativeModel, got {type(model).__name__}")
    raw = {"v": v, "r_d": r_d, "omega": omega,
           "k_target": model.k_target if k_target is None else k_target,
           "k_attacker": model.k_attacker if k_attacker is None else k_attacker}
    arrays = {n: check_parameter(n, val, array=True) for n, val in raw.items()}
    try:
        b = np.broadcast_arrays(*arrays.values())
    except ValueError as exc:
        shapes = {n: a.shape for n, a in arrays.items()}
        raise ValueError(f"v, r_d, omega, k_target, k_attacker must broadcast together, got shapes {shapes}") from exc
    shape = b[0].shape
    cols = {n: np.ascontiguousarray(x.reshape(-1)) for n, x in zip(arrays, b)}
    return _evaluate_points(model, cols).reshape(shape)


def stability_map_reference(model: RelativeModel, grid: Mapping[str, ArrayLike], *, v: float | None = None,
                            r_d: float | None = None, omega: float | None = None,
                            k_target: float | None = None, k_attacker: float | None = None) -> xr.DataArray:
    """Reference implementation of :func:`stability_map` (same arguments and result).

    Equilibrium separations from all roots of the equilibrium polynomial (batched companion
    matrices, :func:`numpy.linalg.eigvals`), eigenvalues by :func:`numpy.linalg.eigvals` of the
    lambdified SymPy Jacobian (Eq. 17), on full-size flat parameter arrays.
    """
    fixed = {"v": v, "r_d": r_d, "omega": omega, "k_target": k_target, "k_attacker": k_attacker}
    names, axes, fv, sa, _, _ = _evaluate_reference(model, grid, fixed)
    return _wrap_output(model, names, axes, fv, sa, "reference")


def equilibrium_map(model: RelativeModel, grid: Mapping[str, ArrayLike], *, v: float | None = None,
                    r_d: float | None = None, omega: float | None = None, k_target: float | None = None,
                    k_attacker: float | None = None) -> xr.Dataset:
    """Nominal equilibria (cf. Eq. 16) and all eigenvalues (Eq. 19) over a grid, as a Dataset.

    Same arguments as :func:`stability_map`. Variables: ``spectral_abscissa`` (1/s),
    ``eigenvalue_real`` and ``eigenvalue_imag`` (1/s, extra dim ``mode`` of size 3, sorted by
    real part descending), ``lambda_prev`` and ``lambda_k`` (rad), ``rho`` (m); NaN where no
    nominal equilibrium exists.
    """
    import xarray as xr

    fixed = {"v": v, "r_d": r_d, "omega": omega, "k_target": k_target, "k_attacker": k_attacker}
    names, axes, fv, sa, eig, x, nfall = _evaluate_fast(model, grid, fixed, full=True)
    da = _wrap_output(model, names, axes, fv, sa, "fast")
    dims = tuple(names)
    ds = xr.Dataset(
        {
            "spectral_abscissa": da,
            "eigenvalue_real": (dims + ("mode",), eig.real, {"units": "1/s"}),
            "eigenvalue_imag": (dims + ("mode",), eig.imag, {"units": "1/s"}),
            "lambda_prev": (dims, x[..., 0], {"units": "rad"}),
            "lambda_k": (dims, x[..., 1], {"units": "rad"}),
            "rho": (dims, x[..., 2], {"units": "m"}),
        },
        attrs={k: v for k, v in da.attrs.items() if k not in ("units", "long_name")},
    )
    ds.attrs["fallback_points"] = int(nfall)
    return ds
