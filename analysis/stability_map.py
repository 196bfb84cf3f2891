"""Gain/parameter stability maps of the relative-frame model (Eq. 15-19 over a grid).

For every point of a 2-D grid over any two of ``k_target, k_attacker, v, r_d, omega``, the
nominal equilibrium (forward branch, separation closest to ``r_d``; see
:meth:`analysis.relative.RelativeModel.equilibrium`) is found and the spectral abscissa (largest
real part of the eigenvalues of the Jacobian there, 1/s) is returned.

Fast path (:func:`stability_map`), sine law: the equilibrium polynomial in ``u = rho / r_d``
(SymPy-derived, closed-form coefficients evaluated with numpy) is solved by a vectorized Newton
iteration from ``u = 1``; the root is *certified* to be the closest root to 1 by a Cauchy bound
on the deflated polynomial (no root of ``P(u) / (u - r)`` in the disc ``|u - 1| <= |r - 1|``);
uncertified points (rare) fall back to the companion-matrix roots. The characteristic cubic's
coefficients come from SymPy expressions lambdified once, its roots from a closed-form real
root (Cardano or trigonometric), polished by Newton, and the deflated quadratic. Small-angle
law: the equilibrium is a scalar equation in ``u`` per branch (see :mod:`analysis.relative`),
bracketed on a per-point grid and refined by vectorized bisection, then polished by Newton on
the full system; slower.

Reference (:func:`stability_map_reference`): the obvious implementation, companion-matrix
roots with :func:`numpy.linalg.eigvals` for the equilibrium and :func:`numpy.linalg.eigvals` of
the lambdified Jacobian.
"""
from __future__ import annotations

import numpy as np

from analysis.relative import RelativeModel, _derivation

__all__ = ["stability_map", "stability_map_reference", "equilibrium_map", "GRID_NAMES"]

#: Names that may be put on a grid axis.
GRID_NAMES = ("k_target", "k_attacker", "v", "r_d", "omega")
_UNITS = {"k_target": "1", "k_attacker": "1", "v": "m/s", "r_d": "m", "omega": "rad/s"}


# ---------------------------------------------------------------------------------------------
# Input handling
# ---------------------------------------------------------------------------------------------


def _prepare(model, grid, fixed):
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
        a = np.asarray(grid[n], dtype=float)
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
    A, B = np.meshgrid(axes[0], axes[1], indexing="ij")
    cols = {}
    for n in GRID_NAMES:
        if n == names[0]:
            cols[n] = A.ravel()
        elif n == names[1]:
            cols[n] = B.ravel()
        else:
            cols[n] = np.full(A.size, values[n])
    fixed_values = {n: values[n] for n in GRID_NAMES if n not in names}
    return names, axes, cols, fixed_values


def _wrap_output(model, names, axes, fixed_values, sa, eig, state, method):
    import xarray as xr

    shape = tuple(a.size for a in axes)
    coords = {n: (n, a, {"units": _UNITS[n]}) for n, a in zip(names, axes)}
    stable = sa < 0
    coords["stable"] = (tuple(names), stable.reshape(shape))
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
    return xr.DataArray(sa.reshape(shape), coords=coords, dims=tuple(names), name="spectral_abscissa",
                        attrs=attrs), eig.reshape(shape + (3,)), state.reshape(shape + (3,))


# ---------------------------------------------------------------------------------------------
# Polynomials (coefficients highest degree first, shape (N, n + 1))
# ---------------------------------------------------------------------------------------------


def _horner(c, u):
    p = c[:, 0].copy()
    dp = np.zeros_like(p)
    for j in range(1, c.shape[1]):
        dp = dp * u + p
        p = p * u + c[:, j]
    return p, dp


def _newton_from_one(c, iters=6, extra=40):
    """Newton from u = 1 on each polynomial (rows of ``c``); returns (u, converged).

    ``iters`` plain steps for everybody, then damped steps (kept in u > 0) for the few that have
    not converged.
    """
    cols = [np.ascontiguousarray(c[:, j]) for j in range(c.shape[1])]

    def horner(cl, u):
        p = cl[0].copy()
        dp = np.zeros_like(u)
        for cj in cl[1:]:
            dp *= u
            dp += p
            p *= u
            p += cj
        return p, dp

    def residual_ok(cl, u):
        p, _ = horner(cl, u)
        au = np.maximum(np.abs(u), 1.0)
        scale = np.abs(cl[-1]).copy()
        pw = np.ones_like(u)
        for cj in cl[-2::-1]:
            pw *= au
            scale += np.abs(cj) * pw
        return np.isfinite(u) & (u > 0) & (np.abs(p) <= 1e-12 * scale)

    u = np.ones(c.shape[0])
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for _ in range(iters):
            p, dp = horner(cols, u)
            u -= p / dp
        p, dp = horner(cols, u)  # one more step, reused as the convergence check's polish
        u -= p / dp
        conv = residual_ok(cols, u)
        bad = np.flatnonzero(~conv)
        if bad.size:
            cl = [x[bad] for x in cols]
            ub = np.ones(bad.size)
            for _ in range(extra):
                p, dp = horner(cl, ub)
                st = p / dp
                st = np.where(np.isfinite(st), st, 0.0)
                un = ub - st
                ub = np.where(un > 0, un, 0.5 * ub)
            u[bad] = ub
            conv[bad] = residual_ok(cl, ub)
    return u, conv


def _certify_closest(c, r):
    """True where ``r`` is strictly the closest root to 1 of the polynomial ``c``.

    Deflates ``P(u) = (u - r) Q(u)``, shifts ``Q`` to ``t = u - 1`` and checks the Cauchy-type
    bound ``|q_0| > sum_j |q_j| d^j`` with ``d = |r - 1|``: then ``Q`` has no root in the
    closed disc ``|t| <= d``.
    """
    n1 = c.shape[1]
    q = np.empty((c.shape[0], n1 - 1))
    q[:, 0] = c[:, 0]
    for j in range(1, n1 - 1):
        q[:, j] = c[:, j] + r * q[:, j - 1]
    # Taylor shift of q to t = u - 1 (repeated synthetic division by (u - 1))
    m = q.shape[1]
    a = q.copy()
    taylor = np.empty_like(a)  # taylor[:, k] = coefficient of t^k
    for k in range(m):
        # synthetic division of a (degree m-1-k) by (u - 1): remainder = value at 1
        b = a[:, 0].copy()
        newa = np.empty((a.shape[0], a.shape[1] - 1)) if a.shape[1] > 1 else None
        for j in range(1, a.shape[1]):
            newa[:, j - 1] = b
            b = b * 1.0 + a[:, j]
        taylor[:, k] = b
        if newa is None:
            break
        a = newa
    d = np.abs(r - 1.0) * (1.0 + 1e-6) + 1e-12
    bound = np.zeros(c.shape[0])
    for k in range(1, m):
        bound += np.abs(taylor[:, k]) * d**k
    return np.abs(taylor[:, 0]) > bound * (1.0 + 1e-9)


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
# Equilibria over a batch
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


def _nominal_fast_sine(d, cols):
    w = cols["omega"] * cols["r_d"] / cols["v"]
    kt, ka = cols["k_target"], cols["k_attacker"]
    c = d.coeffs(w, kt, ka)
    u, conv = _newton_from_one(c)
    s1, s2, valid = _sine_state(d, u, w, kt, ka, cols["r_d"])
    cert = conv & _certify_closest(c, u) & valid
    bad = np.flatnonzero(~cert)
    ok = cert.copy()
    if bad.size:
        sub = {k: v[bad] for k, v in cols.items()}
        ub, s1b, s2b, okb = _nominal_reference_sine(d, sub)
        u[bad], s1[bad], s2[bad], ok[bad] = ub, s1b, s2b, okb
    return u, s1, s2, ok, bad.size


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


def _nominal(model, cols, fast):
    d = _derivation(model.lateral, model.velocity)
    nfall = 0
    if model.lateral == "sine":
        if fast:
            u, s1, s2, ok, nfall = _nominal_fast_sine(d, cols)
        else:
            u, s1, s2, ok = _nominal_reference_sine(d, cols)
        s1, s2 = np.clip(s1, -1, 1), np.clip(s2, -1, 1)
        x = np.stack([np.arcsin(s1), np.arcsin(s2), u * cols["r_d"]], axis=1)
    else:
        u, s1, s2, ok = _nominal_small_angle(d, cols)
        x = np.stack([np.arcsin(s1), np.arcsin(s2), u * cols["r_d"]], axis=1)
        x, res = _polish_newton(d, x, cols)
        ok &= res <= 1e-10
        s1, s2 = np.sin(x[:, 0]), np.sin(x[:, 1])
    c1, c2 = np.cos(x[:, 0]), np.cos(x[:, 1])
    return d, x, (s1, c1, s2, c2), ok, nfall


def _trig_args(x, trig, cols):
    s1, c1, s2, c2 = trig
    return (x[:, 0], x[:, 1], s1, c1, s2, c2, x[:, 2], cols["v"], cols["r_d"], cols["omega"],
            cols["k_target"], cols["k_attacker"])


# ---------------------------------------------------------------------------------------------
# Cubic roots, vectorized
# ---------------------------------------------------------------------------------------------


def cubic_roots(a2, a1, a0):
    """Roots of ``s^3 + a2 s^2 + a1 s + a0`` (batched), sorted by real part descending.

    One real root in closed form (Cardano where the discriminant is positive, the
    trigonometric form elsewhere), polished by two Newton steps; the other two from the
    deflated quadratic (numerically stable form).

    Parameters
    ----------
    a2, a1, a0 : numpy.ndarray, shape (N,)
        Coefficients (1/s, 1/s^2, 1/s^3).

    Returns
    -------
    numpy.ndarray, shape (N, 3), complex (1/s)
    """
    a2, a1, a0 = (np.asarray(a, dtype=float) for a in (a2, a1, a0))
    sh = a2 / 3.0
    p = a1 - a2 * sh
    q = 2.0 * sh**3 - sh * a1 + a0
    disc = (0.5 * q) ** 2 + (p / 3.0) ** 3
    r = np.empty_like(a2)
    with np.errstate(invalid="ignore", divide="ignore"):
        one = disc > 0
        i1 = np.flatnonzero(one)
        q1 = q[i1]
        A = np.cbrt(0.5 * np.abs(q1) + np.sqrt(disc[i1]))
        A = np.where(q1 > 0, -A, A)
        r[i1] = A - np.where(A != 0, p[i1] / (3.0 * A), 0.0)
        i3 = np.flatnonzero(~one)
        p3 = p[i3]
        m = 2.0 * np.sqrt(np.maximum(-p3 / 3.0, 0.0))
        arg = np.clip(np.where(m != 0, 3.0 * q[i3] / (p3 * m), 0.0), -1.0, 1.0)
        r[i3] = m * np.cos(np.arccos(arg) / 3.0)
        r -= sh
        for _ in range(2):
            f = ((r + a2) * r + a1) * r + a0
            df = (3.0 * r + 2.0 * a2) * r + a1
            st = f / df
            r -= np.where(np.isfinite(st), st, 0.0)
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
# Public
# ---------------------------------------------------------------------------------------------


#: Points per block of the fast path: keeps the temporaries in cache and the allocator warm.
CHUNK = 1 << 15


def _evaluate_block(model, cols, fast):
    d, x, trig, ok, nfall = _nominal(model, cols, fast)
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
    return eig, x, nfall


def _evaluate(model, grid, fixed, fast):
    names, axes, cols, fixed_values = _prepare(model, grid, fixed)
    N = cols["v"].size
    step = CHUNK if fast else N
    eig = np.empty((N, 3), dtype=complex)
    x = np.empty((N, 3))
    nfall = 0
    for s in range(0, N, step):
        sl = slice(s, min(N, s + step))
        e, xs, nf = _evaluate_block(model, {k: c[sl] for k, c in cols.items()}, fast)
        eig[sl], x[sl] = e, xs
        nfall += nf
    sa = eig[:, 0].real.copy()
    return names, axes, fixed_values, sa, eig, x, nfall


def stability_map(model, grid, *, v=None, r_d=None, omega=None, k_target=None, k_attacker=None):
    """Spectral abscissa at the nominal equilibrium over a 2-D parameter grid (fast).

    Parameters
    ----------
    model : RelativeModel
        Law variant; its gains are the defaults for ``k_target`` and ``k_attacker``.
    grid : dict of str to array_like
        Exactly two axes, names from :data:`GRID_NAMES`, each a 1-D array (units: gains -,
        ``v`` m/s, ``r_d`` m, ``omega`` rad/s). The order of the keys is the order of the dims.
    v : float, optional
        Speed (m/s); required unless on the grid.
    r_d : float, optional
        Desired separation (m); required unless on the grid.
    omega : float, optional
        Predecessor's turn rate (rad/s); required unless on the grid.
    k_target, k_attacker : float, optional
        Gains when not on the grid; default the model's.

    Returns
    -------
    xarray.DataArray
        Named ``spectral_abscissa``, units ``1/s``, dims the two grid names, NaN where no
        nominal equilibrium exists; coordinate ``stable`` (bool, same dims) and attrs holding
        the law variant, the fixed values and the number of fallback points
        (``fallback_points``).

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
    names, axes, fv, sa, eig, x, nfall = _evaluate(model, grid, fixed, fast=True)
    da, _, _ = _wrap_output(model, names, axes, fv, sa, eig, x, "fast")
    da.attrs["fallback_points"] = int(nfall)
    return da


def stability_map_reference(model, grid, *, v=None, r_d=None, omega=None, k_target=None, k_attacker=None):
    """Reference implementation of :func:`stability_map` (same arguments and result).

    Equilibrium separations from all roots of the equilibrium polynomial (batched companion
    matrices, :func:`numpy.linalg.eigvals`), eigenvalues by :func:`numpy.linalg.eigvals` of the
    lambdified SymPy Jacobian.
    """
    fixed = {"v": v, "r_d": r_d, "omega": omega, "k_target": k_target, "k_attacker": k_attacker}
    names, axes, fv, sa, eig, x, _ = _evaluate(model, grid, fixed, fast=False)
    da, _, _ = _wrap_output(model, names, axes, fv, sa, eig, x, "reference")
    return da


def equilibrium_map(model, grid, *, v=None, r_d=None, omega=None, k_target=None, k_attacker=None):
    """Nominal equilibria and all eigenvalues over a grid, as an ``xarray.Dataset``.

    Same arguments as :func:`stability_map`. Variables: ``spectral_abscissa`` (1/s),
    ``eigenvalue_real`` and ``eigenvalue_imag`` (1/s, extra dim ``mode`` of size 3, sorted by
    real part descending), ``lambda_prev`` and ``lambda_k`` (rad), ``rho`` (m).
    """
    import xarray as xr

    fixed = {"v": v, "r_d": r_d, "omega": omega, "k_target": k_target, "k_attacker": k_attacker}
    names, axes, fv, sa, eig, x, nfall = _evaluate(model, grid, fixed, fast=True)
    da, eig, x = _wrap_output(model, names, axes, fv, sa, eig, x, "fast")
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
