"""String stability of the platoon: whether a disturbance of the leader grows down the chain.

The pair of Eq. 14-15, linearized at its nominal equilibrium (Eq. 16-17) with the predecessor's
turn rate ``omega`` and speed ``v`` as inputs, has as outputs the follower's turn rate and
speed. They are read off the model itself: rows 1 and 2 of Eq. 14 give
``omega_k = omega + lambda_k' - lambda_prev'`` and row 3 ``v_k = (v cos lambda_prev - rho') /
cos lambda_k``. The predecessor -> follower transfer ``G(s)`` of a channel is

* ``"lateral"``: turn rate -> turn rate. At straight flight lateral and longitudinal motion
  decouple and ``y_k'' = v omega_k``, so ``G`` is also the ratio of the cross-track deviations
  ``Y_k(s) / Y_{k-1}(s)`` of consecutive agents;
* ``"spacing"``: speed -> speed (the ratio of the along-track displacements), downstream law.

A chain of identical pairs is string stable when no frequency is amplified from one agent to
the next: ``||G||_inf <= 1``. Every channel has ``G(0) = 1`` (a steady turn or speed change is
passed on), so ``||G||_inf >= 1`` and string stability means the peak sits at ``omega = 0``.

The peak is exact, not read off a grid: ``|G(j w)|^2 = P(x) / Q(x)`` with ``x = w^2`` (``P``,
``Q`` from ``N(s) N(-s)`` and ``D(s) D(-s)``), the stationary points are the positive real roots
of ``P' Q - P Q'`` (batched companion eigenvalues), and the peak is the largest of ``|G|^2``
there, at ``x = 0`` and at ``x -> inf``. The transfer coefficients come from the Jacobians
(CasADi, one mapped call over all points) by the Faddeev-LeVerrier recursion, in the
dimensionless time ``t v / r_d`` (the pair depends on ``v`` and ``r_d`` only through it and
``w = omega r_d / v``).

Straight flight in closed form (:func:`string_stability_condition`, SymPy, from the model):
``G(s) = a (a (K_T + K_A) - K_T s) / (s^2 + a K_A s + a^2 (K_T + K_A))``, ``a = v / r_d``, and
``Q - P = a^4 x^2 + a^2 (K_A + K_T)(K_A - K_T - 2) x``: where the pair is stable
(``K_A > 0``, ``K_T + K_A > 0``) the lateral chain is string stable iff ``K_A - K_T >= 2``.
The paper's ``K_T = 2, K_A = 4`` lie exactly on that boundary (``|G(j w)| < 1`` for every
``w > 0``, ``||G||_inf = 1``): the same line ``K_A - K_T = 2`` on which the paper's symmetric
equilibrium exists (see :mod:`analysis.relative`).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from analysis.checks import check_grid, check_parameter
from analysis.relative import RelativeModel, classify_abscissa

if TYPE_CHECKING:  # annotations only; imported lazily where used
    import xarray

__all__ = [
    "StringStability",
    "StringCondition",
    "CHANNELS",
    "STRING_TOL",
    "string_stability",
    "string_stability_map",
    "string_stability_condition",
    "hinf_points",
]

#: Channels: predecessor -> follower turn rate (``lateral``) or speed (``spacing``).
CHANNELS = ("lateral", "spacing")
#: ``hinf <= 1 + STRING_TOL`` counts as string stable (the peak 1 at w = 0 is exact only up to
#: rounding).
STRING_TOL = 1e-9
_UNITS = {"k_target": "1", "k_attacker": "1", "v": "m/s", "r_d": "m", "omega": "rad/s"}


def _check_model(model):
    if not isinstance(model, RelativeModel):
        raise TypeError(f"model must be an analysis.RelativeModel, got {type(model).__name__}")


def _check_channel(model, channel):
    if channel not in CHANNELS:
        raise ValueError(f"channel must be one of {CHANNELS}, got {channel!r}")
    if channel == "spacing" and model.velocity != "downstream":
        raise ValueError("channel 'spacing' (speed passed from predecessor to follower) needs the "
                         f"downstream velocity law (Eq. 11), got velocity={model.velocity!r}")


# ---------------------------------------------------------------------------------------------
# The pair as a two-input, two-output linear system
# ---------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=None)
def _pair_function(name):
    """CasADi ``(x[3], p[5]) -> (A, B, C, D)``: inputs ``[omega, v]``, outputs ``[omega_k, v_k]``."""
    import casadi as ca

    from analysis.models import build_casadi

    f = build_casadi(name)
    x, p = ca.SX.sym("x", 3), ca.SX.sym("p", 5)
    xd = f(x, p)
    y = ca.vertcat(p[2] + xd[1] - xd[0], (p[0] * ca.cos(x[0]) - xd[2]) / ca.cos(x[1]))
    jp = ca.jacobian(xd, p)
    jyp = ca.jacobian(y, p)
    B = ca.horzcat(jp[:, 2], jp[:, 0])
    D = ca.horzcat(jyp[:, 2], jyp[:, 0])
    return ca.Function("pair_linear", [x, p], [ca.jacobian(xd, x), B, ca.jacobian(y, x), D],
                       ["x", "p"], ["A", "B", "C", "D"])


def _points(model, cols):
    """Nominal equilibria and spectral abscissae on flat columns, through the map's fast path.

    The tiles of :mod:`analysis.stability` are evaluated first, then one fallback call for the
    points they defer.

    Returns ``(sa (N,), state (N, 3))``, NaN where no nominal equilibrium exists.
    """
    from analysis import stability as st

    N = cols["v"].size
    tile = st._tile_function(model)
    sa = np.empty(N)
    state = np.empty((N, 3))
    deferred = []
    for s in range(0, N, st.CHUNK):
        sl = slice(s, min(N, s + st.CHUNK))
        P = {k: x[sl] for k, x in cols.items()}
        a, _, xs, _, bad = st._tile(model, tile, P, (sl.stop - sl.start,), True)
        sa[sl] = a
        state[sl] = xs
        if bad is not None and bad.size:
            deferred.append(bad + s)
    if deferred:
        idx = np.concatenate(deferred)
        a, _, xs, _, _ = tile(model, {k: x[idx] for k, x in cols.items()}, idx.shape, True, direct=True)
        sa[idx] = a
        state[idx] = xs
    return sa, state


def _linear_pairs(model, cols, state, channel):
    """Dimensionless ``(A, B, C, D)`` of the channel, ``(N,3,3), (N,3), (N,3), (N,)``."""
    N = state.shape[0]
    f = _pair_function(model.name)
    p = np.stack([cols[n] for n in ("v", "r_d", "omega", "k_target", "k_attacker")])
    ok = np.all(np.isfinite(state), axis=1)
    X = np.where(ok[:, None], state, np.array([0.0, 0.0, 1.0])).T
    A, B, C, D = (np.asarray(m) for m in (f.map(N)(X, p) if N > 1 else f(X, p)))
    A = A.reshape(3, N, 3).transpose(1, 0, 2)
    j = CHANNELS.index(channel)
    B = B.reshape(3, N, 2)[:, :, j].T
    C = C.reshape(2, N, 3)[j]
    D = D.reshape(2, N, 2)[j, :, j]
    a = cols["v"] / cols["r_d"]
    return A / a[:, None, None], B / a[:, None], C, D, ok


def _transfer_coefficients(A, B, C, D):
    """Numerator and denominator of ``C (sI - A)^-1 B + D`` (Faddeev-LeVerrier), highest first."""
    n = A.shape[-1]
    eye = np.eye(n)
    M = np.broadcast_to(eye, A.shape).copy()
    den = [np.ones(A.shape[0])]
    num_terms = []
    for k in range(1, n + 1):
        num_terms.append(np.einsum("ni,nij,nj->n", C, M, B))
        AM = A @ M
        c = -np.trace(AM, axis1=1, axis2=2) / k
        den.append(c)
        M = AM + c[:, None, None] * eye
    den = np.stack(den, axis=1)  # (N, n + 1)
    num = np.zeros_like(den)
    num[:, 1:] = np.stack(num_terms, axis=1)
    num += D[:, None] * den
    return num, den


def _even_square(c):
    """Coefficients of ``c(j w) c(-j w)`` as a polynomial in ``x = w^2``, highest first."""
    N, m = c.shape
    low = c[:, ::-1]  # lowest first
    sign = (-1.0) ** np.arange(m)
    prod = np.zeros((N, 2 * m - 1))
    for i in range(m):
        prod[:, i:i + m] += low[:, i:i + 1] * (low * sign)
    even = prod[:, ::2]  # coefficient of s^(2k)
    even = even * (-1.0) ** np.arange(even.shape[1])  # s^2 = -x
    return even[:, ::-1]


def _polyval(c, x):
    out = np.zeros(np.broadcast_shapes(c.shape[:1], x.shape[:1]) + x.shape[1:])
    for j in range(c.shape[1]):
        out = out * x + c[:, j].reshape((-1,) + (1,) * (x.ndim - 1))
    return out


def _positive_real_roots(c, fill):
    """The positive real roots of a batch of polynomials, ``fill`` in place of the others.

    Each row is scaled by its largest coefficient and coefficients below ``1e-13`` of it are
    dropped (a vanished leading coefficient lowers the degree); a root counts as real when its
    imaginary part is within ``1e-7`` of ``max(1, |real part|)``.

    Parameters
    ----------
    c : numpy.ndarray, shape (N, d + 1)
        Coefficients, highest power first (dimensionless); not modified.
    fill : float
        Stands for each root that is not real and > 0 (``0.0``, ``numpy.nan``).

    Returns
    -------
    numpy.ndarray, shape (N, d)
        Real parts of the positive real roots, ``fill`` elsewhere.
    """
    from analysis.stability import _roots_companion

    scale = np.max(np.abs(c), axis=1, keepdims=True)
    scale[scale == 0] = 1.0
    c = c / scale
    c[np.abs(c) < 1e-13] = 0.0
    roots = _roots_companion(np.where(np.all(c == 0, axis=1, keepdims=True), 1.0, c))
    real = np.isfinite(roots) & (np.abs(roots.imag) <= 1e-7 * np.maximum(1.0, np.abs(roots.real)))
    return np.where(real & (roots.real > 0), roots.real, fill)


def _peak(num, den):
    """``(hinf, peak frequency)`` of ``num/den`` (dimensionless), batched; exact stationary points."""
    P, Q = _even_square(num), _even_square(den)
    m = Q.shape[1]
    P = np.concatenate([np.zeros((P.shape[0], m - P.shape[1])), P], axis=1)
    deg = np.arange(m - 1, -1, -1)
    dP = (P * deg)[:, :-1]
    dQ = (Q * deg)[:, :-1]
    # R = P' Q - P Q' (degree 2m - 3)
    R = np.zeros((P.shape[0], 2 * m - 2))
    for i in range(m - 1):
        R[:, i:i + m] += dP[:, i:i + 1] * Q
        R[:, i:i + m] -= dQ[:, i:i + 1] * P
    # leading coefficient of R vanishes identically (P'Q and PQ' share it up to degree)
    x = _positive_real_roots(R, 0.0)
    cand = np.concatenate([np.zeros((x.shape[0], 1)), x], axis=1)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        g2 = _polyval(P, cand) / _polyval(Q, cand)
        lead_q = Q[:, 0]
        g_inf = np.where(lead_q != 0, P[:, 0] / lead_q, np.inf)
    g2 = np.where(np.isfinite(g2), g2, -np.inf)
    j = np.argmax(g2, axis=1)
    rows = np.arange(g2.shape[0])
    best = g2[rows, j]
    xbest = cand[rows, j]
    at_inf = g_inf > best
    best = np.where(at_inf, g_inf, best)
    xbest = np.where(at_inf, np.inf, xbest)
    return np.sqrt(np.maximum(best, 0.0)), np.sqrt(xbest)


def _columns(model, params):
    raw = {"v": params["v"], "r_d": params["r_d"], "omega": params["omega"],
           "k_target": model.k_target if params.get("k_target") is None else params["k_target"],
           "k_attacker": model.k_attacker if params.get("k_attacker") is None else params["k_attacker"]}
    arrays = {n: check_parameter(n, val, array=True) for n, val in raw.items()}
    try:
        b = np.broadcast_arrays(*arrays.values())
    except ValueError as exc:
        shapes = {n: a.shape for n, a in arrays.items()}
        raise ValueError(f"v, r_d, omega, k_target, k_attacker must broadcast together, got {shapes}") from exc
    return b[0].shape, {n: np.ascontiguousarray(x.reshape(-1)) for n, x in zip(arrays, b)}


def hinf_points(model: RelativeModel, *, v, r_d, omega, k_target=None, k_attacker=None,
                channel: str = "lateral") -> tuple:
    """Peak predecessor -> follower gain ``||G||_inf`` pointwise (the fast path of the map).

    The parameters are broadcast together; each point is one sample (Monte Carlo samples, or
    a flattened grid).

    Parameters
    ----------
    model : RelativeModel
        Law variant; its gains are the defaults for ``k_target`` and ``k_attacker``.
    v : float or array_like
        Speed of the predecessor (m/s), > 0.
    r_d : float or array_like
        Desired separation (m), > 0.
    omega : float or array_like
        Turn rate (rad/s).
    k_target, k_attacker : float or array_like, optional
        Gains (-).
    channel : {"lateral", "spacing"}
        See the module docstring.

    Returns
    -------
    hinf : numpy.ndarray, broadcast shape
        ``||G||_inf`` (-), NaN where no nominal equilibrium exists.
    peak_frequency : numpy.ndarray, broadcast shape
        Frequency of the peak (rad/s); 0 for a string-stable point, ``inf`` if at infinity.
    spectral_abscissa : numpy.ndarray, broadcast shape
        Of the pair (1/s), as :func:`analysis.stability.spectral_abscissa`; the pair is stable
        where :func:`analysis.relative.classify_abscissa` says ``"stable"``.
    """
    _check_model(model)
    _check_channel(model, channel)
    shape, cols = _columns(model, {"v": v, "r_d": r_d, "omega": omega, "k_target": k_target,
                                   "k_attacker": k_attacker})
    sa, state = _points(model, cols)
    A, B, C, D, ok = _linear_pairs(model, cols, state, channel)
    num, den = _transfer_coefficients(A, B, C, D)
    h, xw = _peak(num, den)
    h[~ok] = np.nan
    xw = xw * cols["v"] / cols["r_d"]
    xw[~ok] = np.nan
    return h.reshape(shape), xw.reshape(shape), sa.reshape(shape)


# ---------------------------------------------------------------------------------------------
# One operating point
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class StringStability:
    """Predecessor -> follower frequency response of one operating point.

    Attributes
    ----------
    transfer : control.TransferFunction
        ``G(s)`` (SISO, time in s).
    frequency : numpy.ndarray, shape (m,)
        Frequencies (rad/s).
    magnitude : numpy.ndarray, shape (m,)
        ``|G(j frequency)|`` (-).
    hinf : float
        ``max_w |G(j w)|`` (-), exact (stationary points of ``|G|^2``).
    peak_frequency : float
        Where the peak is (rad/s); 0 when string stable.
    string_stable : bool
        ``hinf <= 1 + STRING_TOL`` and the pair asymptotically stable.
    pair_stable : bool
        The pair's spectral abscissa is negative.
    channel : str
        ``"lateral"`` or ``"spacing"``.
    params : dict
        ``v`` (m/s), ``r_d`` (m), ``omega`` (rad/s), ``k_target``, ``k_attacker``, law variant.
    """

    transfer: object
    frequency: np.ndarray
    magnitude: np.ndarray
    hinf: float
    peak_frequency: float
    string_stable: bool
    pair_stable: bool
    channel: str
    params: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-friendly summary (SI units)."""
        num = [float(c) for c in np.ravel(self.transfer.num[0][0])]
        den = [float(c) for c in np.ravel(self.transfer.den[0][0])]
        return {"hinf": float(self.hinf), "string_stable": bool(self.string_stable),
                "peak_frequency_rad_s": float(self.peak_frequency), "channel": self.channel,
                "pair_stable": bool(self.pair_stable), "numerator": num, "denominator": den,
                "params": dict(self.params)}

    def plot(self, *, ax=None, **kwargs):
        """Bode magnitude; see :func:`analysis.plotting.plot_string_bode`.

        Parameters
        ----------
        ax : matplotlib Axes, optional
            Default: a new figure.
        **kwargs
            Passed to :func:`analysis.plotting.plot_string_bode`.

        Returns
        -------
        analysis.plotting.BodeArtists
        """
        from analysis.plotting import plot_string_bode

        return plot_string_bode([self], ax=ax, **kwargs)


def string_stability(model: RelativeModel, *, v: float, r_d: float, omega: float = 0.0,
                     channel: str = "lateral", frequencies=None) -> StringStability:
    """String stability of a chain of identical pairs at one operating point.

    Parameters
    ----------
    model : RelativeModel
        Gains and law variant.
    v : float
        Speed of the predecessor (m/s), > 0.
    r_d : float
        Desired separation (m), > 0.
    omega : float
        Turn rate (rad/s); 0 is straight flight.
    channel : {"lateral", "spacing"}
        Turn rate -> turn rate (= cross-track -> cross-track at straight flight) or speed ->
        speed (downstream law).
    frequencies : array_like, shape (m,), optional
        Where to evaluate ``magnitude`` (rad/s, > 0); default 400 log-spaced points over
        ``[1e-3, 1e3] v / r_d`` plus the peak.

    Returns
    -------
    StringStability

    Raises
    ------
    ValueError
        Non-positive ``v`` or ``r_d``, unknown channel, bad frequencies, no equilibrium.

    Examples
    --------
    >>> ss = string_stability(RelativeModel(k_target=2.0, k_attacker=4.0), v=30.0, r_d=50.0)
    >>> round(ss.hinf, 9), ss.string_stable
    (1.0, True)
    """
    import control

    _check_model(model)
    _check_channel(model, channel)
    v = check_parameter("v", v)
    r_d = check_parameter("r_d", r_d)
    omega = check_parameter("omega", omega)
    a = v / r_d
    if frequencies is not None:
        fr = np.asarray(frequencies, dtype=float)
        if fr.ndim != 1 or fr.size == 0 or not np.all(np.isfinite(fr)) or np.any(fr <= 0):
            raise ValueError(f"frequencies must be a non-empty 1-D array of finite numbers > 0 (rad/s), "
                             f"got {frequencies!r:.100}")
    eq = model.equilibrium(v=v, r_d=r_d, omega=omega)  # a clear error when there is none
    cols = {"v": np.array([v]), "r_d": np.array([r_d]), "omega": np.array([omega]),
            "k_target": np.array([model.k_target]), "k_attacker": np.array([model.k_attacker])}
    A, B, C, D, _ = _linear_pairs(model, cols, eq.state[None, :], channel)
    num, den = _transfer_coefficients(A, B, C, D)
    h, xw = _peak(num, den)
    # back to seconds: s = a sigma
    k = np.arange(num.shape[1])
    tf = control.tf(num[0] * a**k, den[0] * a**k)
    tf = control.minreal(tf, tol=1e-9 * max(1.0, a), verbose=False)
    peak = float(xw[0] * a)
    if frequencies is None:
        fr = np.geomspace(1e-3 * a, 1e3 * a, 400)
        if np.isfinite(peak) and peak > 0:
            fr = np.unique(np.append(fr, peak))
    mag = np.abs(tf(1j * fr))
    pair_stable = bool(eq.stable)
    params = {"v": v, "r_d": r_d, "omega": omega, "k_target": model.k_target,
              "k_attacker": model.k_attacker, "lateral": model.lateral, "velocity": model.velocity}
    hinf = float(h[0])
    return StringStability(transfer=tf, frequency=fr, magnitude=mag, hinf=hinf, peak_frequency=peak,
                           string_stable=bool(pair_stable and hinf <= 1 + STRING_TOL),
                           pair_stable=pair_stable, channel=channel, params=params)


# ---------------------------------------------------------------------------------------------
# Map
# ---------------------------------------------------------------------------------------------


def _grid_points(grid, fixed):
    """A map's grid checked (:func:`analysis.checks.check_grid`) and in broadcast form.

    Parameters
    ----------
    grid : dict of str to array_like
        Exactly two axes, shapes (n,) and (m,) (gains -, ``v`` m/s, ``r_d`` m, ``omega`` rad/s).
    fixed : dict of str to float or None
        The values of the parameters not on the grid (same units), None where not given.

    Returns
    -------
    names : list of str
        The two axis names.
    axes : list of numpy.ndarray
        The axes, shapes (n,) and (m,).
    P : dict of str to float or numpy.ndarray
        Keyword arguments of the point functions: the fixed values (None: the model's gain),
        the first axis as shape (n, 1), the second as (1, m).
    """
    names, axes = check_grid(grid, fixed)
    P = {k: val for k, val in fixed.items() if k not in names}
    P[names[0]] = axes[0][:, None]
    P[names[1]] = axes[1][None, :]
    return names, axes, P


def _fixed_attrs(model, names, fixed):
    """Attributes of a map naming the value and unit of each parameter not on its grid.

    Parameters
    ----------
    model : RelativeModel
        Gives the gains not fixed.
    names : list of str
        The grid's axis names.
    fixed : dict of str to float or None
        The fixed values (m/s, m, rad/s, -, -), None for the model's gain.

    Returns
    -------
    dict
        ``{name: float, name + "_units": str}`` for every name not on the grid.
    """
    attrs = {}
    for k, val in fixed.items():
        if k not in names:
            attrs[k] = float(getattr(model, k) if val is None else val)
            attrs[f"{k}_units"] = _UNITS[k]
    return attrs


def string_stability_map(model: RelativeModel, grid: dict, *, channel: str = "lateral", v=None,
                         r_d=None, omega=None, k_target=None, k_attacker=None) -> "xarray.DataArray":
    """``||G||_inf`` over a 2-D grid of any two of ``k_target, k_attacker, v, r_d, omega``.

    Vectorized over the grid (one equilibrium solve through the stability map's fast path,
    one mapped CasADi call for the Jacobians, batched transfer coefficients and stationary
    points).

    Parameters
    ----------
    model : RelativeModel
        Law variant; its gains are the defaults.
    grid : dict of str to array_like
        Exactly two axes, shapes (n,) and (m,) (gains -, ``v`` m/s, ``r_d`` m, ``omega`` rad/s).
    channel : {"lateral", "spacing"}
        See :func:`string_stability`.
    v, r_d, omega : float, optional
        Fixed values (m/s, m, rad/s) of the parameters not on the grid (required).
    k_target, k_attacker : float, optional
        Fixed gains when not on the grid; default the model's.

    Returns
    -------
    xarray.DataArray, shape (n, m)
        Named ``hinf`` (-), NaN where no nominal equilibrium exists; coordinates
        ``string_stable`` (bool: pair stable and ``hinf <= 1 + STRING_TOL``), ``pair_stable``
        (bool) and ``peak_frequency`` (rad/s); attrs: channel, law variant, fixed values.

    Examples
    --------
    >>> da = string_stability_map(RelativeModel(), {"k_target": [1.0, 3.0], "k_attacker": [4.0]},
    ...                           v=30.0, r_d=50.0, omega=0.0)
    >>> da.string_stable.values.ravel().tolist()
    [True, False]
    """
    import xarray as xr

    _check_model(model)
    _check_channel(model, channel)
    fixed = {"v": v, "r_d": r_d, "omega": omega, "k_target": k_target, "k_attacker": k_attacker}
    names, axes, P = _grid_points(grid, fixed)
    h, peak, sa = hinf_points(model, channel=channel, **P)
    shape = (axes[0].size, axes[1].size)
    h, peak, sa = (np.broadcast_to(a, shape) for a in (h, peak, sa))
    dims = tuple(names)
    coords = {n: (n, a, {"units": _UNITS[n]}) for n, a in zip(names, axes)}
    pair_stable = classify_abscissa(sa, np.broadcast_to(P["v"], shape) / np.broadcast_to(P["r_d"], shape)) == "stable"
    coords["pair_stable"] = (dims, pair_stable)
    coords["string_stable"] = (dims, pair_stable & (h <= 1 + STRING_TOL))
    coords["peak_frequency"] = (dims, peak, {"units": "rad/s"})
    attrs = {"units": "1", "long_name": f"peak predecessor-to-follower gain ||G||_inf ({channel})",
             "channel": channel, "lateral": model.lateral, "velocity": model.velocity, "model": model.name,
             **_fixed_attrs(model, names, fixed)}
    return xr.DataArray(np.array(h), coords=coords, dims=dims, name="hinf", attrs=attrs)


# ---------------------------------------------------------------------------------------------
# Symbolic condition at straight flight
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StringCondition:
    """The lateral string-stability condition at straight flight, derived by SymPy.

    Attributes
    ----------
    transfer : sympy.Expr
        ``G(s)`` in ``s``, ``v``, ``r_d``, ``k_target``, ``k_attacker``.
    gap : sympy.Poly
        ``Q(x) - P(x)`` in ``x = w^2`` (``|G(j w)|^2 = P / Q``): string stable iff it is
        ``>= 0`` for every ``x >= 0``.
    condition : sympy.Expr
        The condition on the gains, given that the pair is stable (``K_A > 0``,
        ``K_T + K_A > 0``): e.g. ``k_attacker - k_target - 2 >= 0``.
    boundary : sympy.Expr
        The expression that is zero on the boundary (e.g. ``k_attacker - k_target - 2``).
    symbols : dict of str to sympy.Symbol
    """

    transfer: object
    gap: object
    condition: object
    boundary: object
    symbols: dict

    def margin(self, k_target: float, k_attacker: float) -> float:
        """Value of :attr:`boundary` at the given gains (>= 0: string stable; 0: on it).

        Parameters
        ----------
        k_target, k_attacker : float
            Gains K_T, K_A (-).

        Returns
        -------
        float
        """
        s = self.symbols
        return float(self.boundary.subs({s["k_target"]: k_target, s["k_attacker"]: k_attacker}))


@functools.lru_cache(maxsize=None)
def string_stability_condition(lateral: str = "sine", velocity: str = "downstream") -> StringCondition:
    """Derive the straight-flight lateral string-stability condition from the model (SymPy).

    The Jacobian of Eq. 15 at ``[0, 0, r_d]``, ``omega = 0`` (Eq. 17), the input
    ``df/domega``, the output ``omega_k = omega + lambda_k' - lambda_prev'``; then
    ``G(s) = C (sI - A)^-1 B + D`` and ``Q(x) - P(x)``.

    Parameters
    ----------
    lateral : {"sine", "small_angle"}
        Lateral law (identical at straight flight).
    velocity : {"downstream", "upstream"}
        Velocity law.

    Returns
    -------
    StringCondition
    """
    import sympy as sp

    from analysis.relative import _derivation

    d = _derivation(lateral, velocity)
    P = d.params
    l1, l2, rho = d.x
    s, x = sp.symbols("s x")
    at = {l1: 0, l2: 0, rho: P["r_d"], P["omega"]: 0}
    A = d.J.subs(at)
    B = d.f.diff(P["omega"]).subs(at)
    C = (d.J[1, :] - d.J[0, :]).subs(at)
    D = (1 + (d.f[1] - d.f[0]).diff(P["omega"])).subs(at)
    G = sp.factor(sp.simplify((C * (s * sp.eye(3) - A).inv() * B)[0, 0] + D))
    num, den = sp.fraction(sp.cancel(G))
    w = sp.Symbol("w", positive=True)

    def sq(e):
        e = sp.expand(e.subs(s, sp.I * w) * e.subs(s, -sp.I * w))
        return sp.Poly(e.subs(w, sp.sqrt(x)), x)

    gap = sq(den) - sq(num)
    coeffs = gap.all_coeffs()
    kt, ka = P["k_target"], P["k_attacker"]
    positive = {P["v"], P["r_d"]}
    if gap.degree() != 2 or coeffs[-1] != 0 or not sp.factor(coeffs[0]).is_positive:
        raise RuntimeError(f"unexpected string-stability gap {gap}")  # pragma: no cover
    lin = sp.factor(coeffs[1])
    keep = [f for f in sp.Mul.make_args(lin) if not (f.free_symbols <= positive and f.is_positive)]
    # the factor k_target + k_attacker is positive wherever the pair is stable (Routh-Hurwitz)
    stable_factor = sp.expand(kt + ka)
    rest = [f for f in keep if sp.expand(f) != stable_factor]
    boundary = sp.expand(sp.Mul(*rest))
    if len(rest) != 1 or not boundary.is_polynomial(kt, ka):  # pragma: no cover
        raise RuntimeError(f"cannot reduce the condition {lin} >= 0")
    symbols = {"s": s, "x": x, **P}
    return StringCondition(transfer=G, gap=gap, condition=sp.Ge(boundary, 0), boundary=boundary,
                           symbols=symbols)
