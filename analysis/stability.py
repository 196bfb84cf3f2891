"""Gain/parameter stability maps of the relative-frame model (Eq. 15-19 over a grid).

For every point of a 2-D grid over any two of ``k_target, k_attacker, v, r_d, omega``, the
nominal equilibrium (forward branch, separation closest to ``r_d``; see
:meth:`analysis.relative.RelativeModel.equilibrium`) is found and the spectral abscissa (largest
real part of the eigenvalues of the Jacobian there, Eq. 17-19, 1/s) is returned.

Fast path (:func:`stability_map`), sine law (Eq. 10). The grid is cut into cache-sized tiles
(:data:`CHUNK` points) that are evaluated by a thread pool (numpy releases the GIL in its
loops). Inside a tile every parameter keeps its natural broadcast shape: a grid axis is an
``(n, 1)`` or ``(1, m)`` array, a fixed parameter a Python float, so nothing that depends on
the parameters alone (the equilibrium polynomial's coefficients, ``w = omega r_d / v``,
``v / r_d``) is ever built at full size. Per tile:

1. the equilibrium polynomial in ``u = rho / r_d`` (SymPy-derived closed-form coefficients in
   ``w, K_T, K_A``) is solved by Newton's method from ``u = 1``, iterated until every step is
   below ``1e-14 |u|`` (damped steps, kept in ``u > 0``, for the few that are not);
2. the root is *certified* to be the closest root to 1 by a Cauchy bound on the deflated
   polynomial (no root of ``P(u) / (u - r)`` in the disc ``|u - 1| <= |r - 1|``), and to be a
   valid forward equilibrium (``|sin lambda| <= 1``, not singular); uncertified points (rare)
   fall back to the companion-matrix roots of the reference;
3. the characteristic cubic ``det(sI - A)`` (Eq. 19) is evaluated in dimensionless form: with
   ``rho = u r_d`` its coefficients are ``a_k = (v / r_d)^k A_k(sin, cos, u, K_T, K_A)`` (SymPy
   checks that ``A_k`` is free of ``v`` and ``r_d``), so the eigenvalues are ``v / r_d`` times
   the roots of the dimensionless cubic; the cosines are ``sqrt(1 - sin^2)`` (forward branch);
4. one real root of the cubic in closed form (Cardano where the discriminant is positive, the
   trigonometric form, which gives the largest root, elsewhere; each on its own points only),
   polished by two Newton steps; the spectral abscissa is the larger of that root and the
   larger real part of the deflated quadratic's roots.

Small-angle law (Eq. 8): the equilibrium is a scalar equation in ``u`` per branch (see
:mod:`analysis.relative`), bracketed on a per-point grid and refined by vectorized bisection,
then polished by Newton on the full system; slower, tiled and threaded the same way.

Reference (:func:`stability_map_reference`): the obvious implementation, companion-matrix
roots with :func:`numpy.linalg.eigvals` for the equilibrium and :func:`numpy.linalg.eigvals` of
the lambdified Jacobian, on full-size parameter arrays.
"""
from __future__ import annotations

import functools
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from analysis.relative import RelativeModel, _derivation

__all__ = ["stability_map", "stability_map_reference", "equilibrium_map", "spectral_abscissa", "cubic_roots",
           "GRID_NAMES"]

#: Names that may be put on a grid axis.
GRID_NAMES = ("k_target", "k_attacker", "v", "r_d", "omega")
_UNITS = {"k_target": "1", "k_attacker": "1", "v": "m/s", "r_d": "m", "omega": "rad/s"}

#: Points per tile of the fast path: keeps the temporaries in cache.
CHUNK = 1 << 14
#: Worker threads of the fast path (``None``: ``os.cpu_count()``); 1 disables the pool.
THREADS = None
#: Relative Newton step below which the equilibrium separation counts as converged.
_NEWTON_TOL = 1e-14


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
        try:
            a = np.asarray(grid[n], dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"grid[{n!r}] must be a 1-D array of finite numbers, got {grid[n]!r:.100}") from exc
        if a.ndim != 1 or a.size == 0 or not np.all(np.isfinite(a)):
            raise ValueError(f"grid[{n!r}] must be a non-empty 1-D array of finite numbers, got shape {a.shape}")
        if n in ("v", "r_d") and np.any(a <= 0):
            raise ValueError(f"grid[{n!r}] must be > 0, got min {a.min()}")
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
        if isinstance(val, bool) or not isinstance(val, (int, float, np.integer, np.floating)):
            raise TypeError(f"{n} must be a real number, got {val!r}")
        if not np.isfinite(val) or (n in ("v", "r_d") and val <= 0):
            raise ValueError(f"{n} must be finite{' and > 0' if n in ('v', 'r_d') else ''}, got {val}")
        values[n] = float(val)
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


def _wrap_output(model, names, axes, fixed_values, sa, method):
    import xarray as xr

    shape = tuple(a.size for a in axes)
    sa = sa.reshape(shape)
    coords = {n: (n, a, {"units": _UNITS[n]}) for n, a in zip(names, axes)}
    coords["stable"] = (tuple(names), sa < 0)
    attrs = {
        "units": "1/s",
        "long_name": "spectral abscissa of the relative-frame Jacobian at the nominal equilibrium",
        "lateral": model.lateral,
        "velocity": model.velocity,
        "model": model.name,
        "method": method,
    }
    for k, v in fixed_values.items():
        attrs[k] = v
        attrs[f"{k}_units"] = _UNITS[k]
    return xr.DataArray(sa, coords=coords, dims=tuple(names), name="spectral_abscissa", attrs=attrs)


# ---------------------------------------------------------------------------------------------
# Polynomials
# ---------------------------------------------------------------------------------------------


def _horner(c, u):
    """Value and derivative of the polynomials (rows of ``c``, highest degree first) at ``u``."""
    p = c[:, 0].copy()
    dp = np.zeros_like(p)
    for j in range(1, c.shape[1]):
        dp = dp * u + p
        p = p * u + c[:, j]
    return p, dp


def _horner_into(c, u, p, dp):
    """In-place Horner: ``p = P(u)``, ``dp = P'(u)`` for coefficients ``c`` (list, highest first,
    each broadcastable to ``u``)."""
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


def _newton_from_one(c, shape, iters=10, extra=40):
    """Newton's method from ``u = 1`` on ``sum_j c[j] u^(n-j)`` over a block.

    Parameters
    ----------
    c : list of numpy.ndarray or float
        Coefficients, highest degree first, each broadcastable to ``shape``.
    shape : tuple of int
        Block shape.
    iters : int
        Maximum number of plain Newton steps; the iteration stops as soon as every finite step
        is below ``1e-14 |u|``.
    extra : int
        Damped steps (kept in ``u > 0``, from ``u = 1`` again) for the points that did not
        converge.

    Returns
    -------
    u : numpy.ndarray, shape ``shape``
        Roots (dimensionless).
    conv : numpy.ndarray of bool, shape ``shape``
        Converged (positive, last step below the tolerance, or residual small).
    """
    u = np.ones(shape)
    p = np.empty(shape)
    dp = np.empty(shape)
    st = np.empty(shape)
    lim = np.empty(shape)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for it in range(iters):
            _horner_into(c, u, p, dp)
            np.divide(p, dp, out=st)
            u -= st
            if it >= 2:
                np.abs(st, out=st)
                np.abs(u, out=lim)
                lim *= _NEWTON_TOL
                np.greater(st, lim, out=p)  # NaN compares False: never blocks the stop
                if not p.any():
                    break
        conv = (st <= lim) & (u > 0)
        bad = np.flatnonzero(~conv)
        if bad.size:
            cl = [np.broadcast_to(x, shape).reshape(-1)[bad] for x in c]
            ub = np.ones(bad.size)
            pb = np.empty(bad.size)
            dpb = np.empty(bad.size)
            for _ in range(extra):
                _horner_into(cl, ub, pb, dpb)
                step = pb / dpb
                step[~np.isfinite(step)] = 0.0
                un = ub - step
                ub = np.where(un > 0, un, 0.5 * ub)
            u.reshape(-1)[bad] = ub
            conv.reshape(-1)[bad] = _residual_ok(cl, ub)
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
    with np.errstate(divide="ignore", invalid="ignore"):
        s1, s2 = d._s_sine(u, w, kt, ka)
    s1 = np.broadcast_to(s1, u.shape).astype(float)
    s2 = np.broadcast_to(s2, u.shape).astype(float)
    with np.errstate(invalid="ignore"):
        sing = np.abs(d._singular(u, w, kt, ka)) < 1e-12 * (np.abs(kt) * u + np.abs(ka) + 1)
    valid = (u > 0) & (np.abs(s1) <= 1 + 1e-12) & (np.abs(s2) <= 1 + 1e-12) & ~sing
    return s1, s2, valid


def _nominal_reference_sine(d, cols):
    """Nominal equilibrium from all roots (companion eigenvalues); returns u, s1, s2, ok."""
    w = cols["omega"] * cols["r_d"] / cols["v"]
    kt, ka = cols["k_target"], cols["k_attacker"]
    c = d.coeffs(w, kt, ka)
    roots = _roots_companion(c)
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
    ok = np.isfinite(best_u)
    u = np.where(ok, best_u, 1.0)
    s1, s2, _ = _sine_state(d, u, w, kt, ka, cols["r_d"])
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
        u[straight & ((kt1 + ka1) != 0)] = 1.0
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
        try:
            dx = np.linalg.solve(J, -f[..., None])[..., 0]
        except np.linalg.LinAlgError:
            break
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
    """Nominal equilibria on flat columns: companion roots (sine, reference) or the bracketed
    scalar equation plus Newton polish (small-angle, both paths; ``chunk`` points at a time)."""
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


def _cubic_real_root(a2, a1, a0):
    """One real root of ``s^3 + a2 s^2 + a1 s + a0`` (arrays of one shape), polished.

    Cardano where the discriminant of the depressed cubic is positive (one real root), the
    trigonometric form elsewhere (three real roots; it gives the largest); each formula is
    evaluated on its own points only. Two Newton steps follow.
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
    for _ in range(2):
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
        if not np.isfinite(f).all():
            f[~np.isfinite(f)] = 0.0
        r -= f
    return r


def _cubic_abscissa(a2, a1, a0):
    """Largest real part of the roots of ``s^3 + a2 s^2 + a1 s + a0`` (arrays of one shape).

    With the real root ``r`` the others are the roots of ``s^2 + b s + c``, ``b = a2 + r``,
    ``c = a1 + r b``; their largest real part is ``-b / 2 + sqrt(max(b^2 / 4 - c, 0))``.
    """
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        r = _cubic_real_root(a2, a1, a0)
        b = a2 + r
        c = r * b
        c += a1
        top = 0.25 * b * b
        top -= c
        np.maximum(top, 0.0, out=top)
        np.sqrt(top, out=top)
        b *= 0.5
        top -= b
        return np.maximum(top, r, out=top)


def cubic_roots(a2, a1, a0):
    """Roots of ``s^3 + a2 s^2 + a1 s + a0`` (batched), sorted by real part descending.

    This is the characteristic polynomial ``det(sI - A)`` of Eq. 19. One real root in closed
    form (Cardano where the discriminant is positive, the trigonometric form elsewhere),
    polished by two Newton steps; the other two from the deflated quadratic (numerically
    stable form).

    Parameters
    ----------
    a2, a1, a0 : array_like, shape (N,)
        Coefficients (1/s, 1/s^2, 1/s^3).

    Returns
    -------
    numpy.ndarray, shape (N, 3), complex (1/s)
        A complex pair is ordered with the positive imaginary part first.
    """
    a2, a1, a0 = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (a2, a1, a0)))
    if a2.ndim != 1:
        raise ValueError(f"cubic_roots: a2, a1, a0 must be 1-D (N,) arrays, got shape {a2.shape}")
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        r = _cubic_real_root(a2, a1, a0)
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
    return out


# ---------------------------------------------------------------------------------------------
# Fast path, sine law: one tile in broadcast form
# ---------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=None)
def _char_kernel(lateral, velocity):
    """Dimensionless characteristic cubic of one law variant, lambdified once.

    With ``rho = u r_d`` (and ``omega = w v / r_d``) the coefficients of ``det(sI - A)`` are
    ``a_k = (v / r_d)^k A_k``; returns ``(fun, uses_angles)`` with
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
    args = (l1, l2, S1, C1, S2, C2, d.u, d.w, P["k_target"], P["k_attacker"])
    return sp.lambdify(args, dimless, "numpy", cse=True), uses_angles


def _full(x, shape):
    """``x`` as a writable C-contiguous float array of ``shape`` (no copy when it is one)."""
    x = np.asarray(x, dtype=float)
    if x.shape == shape and x.flags.writeable and x.flags.c_contiguous:
        return x
    return np.array(np.broadcast_to(x, shape))


def _sine_block_state(d, u, w, kt, ka):
    """Sines of the equilibrium angles at separation ``u`` and validity, in broadcast form."""
    shape = u.shape
    s1, s2 = (_full(s, shape) for s in d._s_sine(u, w, kt, ka))
    sing = np.abs(np.broadcast_to(d._singular(u, w, kt, ka), shape))
    lim = np.abs(kt) * u
    lim += np.abs(ka) + 1.0
    lim *= 1e-12
    valid = sing >= lim
    valid &= u > 0
    valid &= np.abs(s1) <= 1 + 1e-12
    valid &= np.abs(s2) <= 1 + 1e-12
    return s1, s2, valid


def _sine_tile(model, P, shape, full):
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

    Returns
    -------
    tuple
        ``(sa, eig, state, fallback_points)``; ``eig, state`` are ``None`` unless ``full``.
    """
    d = _derivation(model.lateral, model.velocity)
    kern = _char_kernel(model.lateral, model.velocity)
    v, r_d, om, kt, ka = (P[n] for n in ("v", "r_d", "omega", "k_target", "k_attacker"))
    w = om * r_d / v
    c = [np.asarray(ci, dtype=float) for ci in d._coeffs(w, kt, ka)]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        u, conv = _newton_from_one(c, shape)
        s1, s2, valid = _sine_block_state(d, u, w, kt, ka)
        ok = _certify_closest(c, u)
        ok &= conv
        ok &= valid
        bad = np.flatnonzero(~ok.reshape(-1))
        if bad.size:
            sub = {k: np.broadcast_to(x, shape).reshape(-1)[bad] for k, x in P.items()}
            ub, s1b, s2b, okb = _nominal_reference_sine(d, sub)
            u.reshape(-1)[bad], s1.reshape(-1)[bad], s2.reshape(-1)[bad] = ub, s1b, s2b
            ok.reshape(-1)[bad] = okb
        np.clip(s1, -1.0, 1.0, out=s1)
        np.clip(s2, -1.0, 1.0, out=s2)
        C1 = np.sqrt((1.0 - s1) * (1.0 + s1))  # forward branch: cos >= 0
        C2 = np.sqrt((1.0 - s2) * (1.0 + s2))
        need_angles = full or kern is None or kern[1]
        l1 = np.arcsin(s1) if need_angles else None
        l2 = np.arcsin(s2) if need_angles else None
        scale = v / r_d
        if kern is not None:
            A = [np.broadcast_to(a, shape) for a in kern[0](l1, l2, s1, C1, s2, C2, u, w, kt, ka)]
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
    return sa, eig, state, int(bad.size)


def _flat_tile(model, P, shape, full):
    """Small-angle law (any law, in fact) on flat columns of one tile: the generic path."""
    cols = {k: np.broadcast_to(x, shape).reshape(-1).astype(float) for k, x in P.items()}
    eig, x = _evaluate_block(model, cols, fast=True)
    sa = eig[:, 0].real.copy().reshape(shape)
    return sa, eig.reshape(shape + (3,)), x.reshape(shape + (3,)), 0


def _evaluate_fast(model, grid, fixed, full):
    """Tiled, threaded fast evaluation; returns names, axes, fixed values, sa, eig, x, nfall."""
    names, axes, values, fixed_values = _validate(model, grid, fixed)
    shape = (axes[0].size, axes[1].size)
    # SymPy work (not thread-safe, cached) happens here, before the pool starts
    _derivation(model.lateral, model.velocity)
    tile_fun = _flat_tile
    if model.lateral == "sine":
        _char_kernel(model.lateral, model.velocity)
        tile_fun = _sine_tile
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
        s, e, xs, nf = tile_fun(model, P, tshape, full)
        sa[rows, cols] = s
        if full:
            eig[rows, cols] = e
            x[rows, cols] = xs
        return nf

    nthreads = min(len(tiles), THREADS or os.cpu_count() or 1)
    if nthreads > 1:
        with ThreadPoolExecutor(max_workers=nthreads) as pool:
            nfall = sum(pool.map(run, tiles))
    else:
        nfall = sum(map(run, tiles))
    return names, axes, fixed_values, sa, eig, x, nfall


def _evaluate_points(model, params):
    """Fast path on flat parameter columns (dict of ``(N,)`` arrays): the spectral abscissa."""
    N = params["v"].size
    _derivation(model.lateral, model.velocity)
    tile_fun = _flat_tile
    if model.lateral == "sine":
        _char_kernel(model.lateral, model.velocity)
        tile_fun = _sine_tile
    sa = np.empty(N)
    tiles = [slice(i, min(N, i + CHUNK)) for i in range(0, N, CHUNK)]

    def run(sl):
        P = {k: x[sl] for k, x in params.items()}
        sa[sl] = tile_fun(model, P, (sl.stop - sl.start,), False)[0]

    nthreads = min(len(tiles), THREADS or os.cpu_count() or 1)
    if nthreads > 1:
        with ThreadPoolExecutor(max_workers=nthreads) as pool:
            list(pool.map(run, tiles))
    else:
        list(map(run, tiles))
    return sa


def _evaluate_block(model, cols, fast):
    """Eigenvalues ``(N, 3)`` and states ``(N, 3)`` on flat columns: the reference path
    (``fast=False``: eigvals of the lambdified Jacobian) or the small-angle fast path
    (characteristic cubic, :func:`cubic_roots`)."""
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
        eig = np.take_along_axis(eig, idx, axis=1)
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


def stability_map(model, grid, *, v=None, r_d=None, omega=None, k_target=None, k_attacker=None):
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
        nominal equilibrium exists; coordinate ``stable`` (bool, same dims) and attrs holding
        the law variant, the fixed values and the number of fallback points
        (``fallback_points``).

    Raises
    ------
    TypeError
        ``model`` not a :class:`RelativeModel`, or a fixed value not a real number.
    ValueError
        Bad grid (not two known names, not 1-D finite, ``v``/``r_d`` not positive), a
        parameter both on the grid and fixed, or a required fixed value missing.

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


def spectral_abscissa(model: RelativeModel, *, v, r_d, omega, k_target=None, k_attacker=None) -> np.ndarray:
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
    arrays = {}
    for n, val in raw.items():
        try:
            a = np.asarray(val, dtype=float)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"{n} must be a real number or an array of them, got {val!r:.100}") from exc
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{n} must be finite, got {val!r:.100}")
        if n in ("v", "r_d") and np.any(a <= 0):
            raise ValueError(f"{n} must be > 0, got min {a.min()}")
        arrays[n] = a
    try:
        b = np.broadcast_arrays(*arrays.values())
    except ValueError as exc:
        shapes = {n: a.shape for n, a in arrays.items()}
        raise ValueError(f"v, r_d, omega, k_target, k_attacker must broadcast together, got shapes {shapes}") from exc
    shape = b[0].shape
    cols = {n: np.ascontiguousarray(x.reshape(-1)) for n, x in zip(arrays, b)}
    return _evaluate_points(model, cols).reshape(shape)


def stability_map_reference(model, grid, *, v=None, r_d=None, omega=None, k_target=None, k_attacker=None):
    """Reference implementation of :func:`stability_map` (same arguments and result).

    Equilibrium separations from all roots of the equilibrium polynomial (batched companion
    matrices, :func:`numpy.linalg.eigvals`), eigenvalues by :func:`numpy.linalg.eigvals` of the
    lambdified SymPy Jacobian (Eq. 17), on full-size flat parameter arrays.
    """
    fixed = {"v": v, "r_d": r_d, "omega": omega, "k_target": k_target, "k_attacker": k_attacker}
    names, axes, fv, sa, _, _ = _evaluate_reference(model, grid, fixed)
    return _wrap_output(model, names, axes, fv, sa, "reference")


def equilibrium_map(model, grid, *, v=None, r_d=None, omega=None, k_target=None, k_attacker=None):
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
