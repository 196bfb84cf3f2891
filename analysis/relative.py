"""Relative-frame model of a predecessor/follower pair: equilibria, linearization, stability.

The model is the relative-frame dynamics of the paper (Eq. 14-15) with the guidance law
substituted, state ``x = [lambda_prev, lambda_k, rho]`` (rad, rad, m), parameters
``v`` (m/s), ``r_d`` (m), ``omega`` (rad/s, the predecessor's turn rate) and the gains
``k_target`` (K_T), ``k_attacker`` (K_A). The equations come from :mod:`analysis.models`
(one body, SymPy and CasADi); nothing in this module retypes them.

Equilibria (generalizing Eq. 16)
--------------------------------
With ``u = rho / r_d`` and ``w = omega r_d / v``, the equilibrium conditions
``lambda_prev' = lambda_k' = rho' = 0`` read (derived with SymPy in :func:`_derivation`):

* closing speed = ``omega rho`` (first row), linear in ``s1 = sin lambda_prev``,
  ``s2 = sin lambda_k``;
* follower's turn rate = ``omega`` (second minus first row): for the sine law (Eq. 10) linear
  in ``s1, s2``, for the small-angle law (Eq. 8) linear in the angles;
* ``rho' = 0``: ``v_prev cos lambda_prev = v_k cos lambda_k``, so both cosines have the same
  sign: a *forward* branch (both ``|lambda| < pi/2``) and a *backward* branch.

Sine law: solving the two linear rows for ``s1, s2`` and squaring the third gives a polynomial
in ``u`` (a cubic for the downstream law, a quintic for the upstream law, after SymPy cancels
the spurious factor ``K_T u + K_A``), see :meth:`RelativeModel.equilibrium_polynomial`.
Downstream: ``s1 = w u (K_A - 1) / (K_T u + K_A)``, ``s2 = -w (1 + K_T u) / (K_T u + K_A)``.
``u = 1`` is a root for ``w != 0`` only when ``K_A - K_T = 2``: the paper's symmetric
equilibrium ``[lambda_eq, -lambda_eq, r_d]`` (Eq. 16) exists only for such gains (true for the
paper's ``K_T = 2, K_A = 4``), with ``sin lambda_eq = omega r_d / (2 v)``; for other gains the
equilibrium separation differs from ``r_d``.

Small-angle law: the first and third rows alone fix ``s2`` as a rational function of ``u``
(the ``s2**2`` terms cancel), ``s1`` follows, and the turn-rate row is a scalar equation in
``u`` per branch, solved by bracketing on a dense grid and Brent's method.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from analysis.angles import wrap_angle
from analysis.checks import PARAMETER_RANGES, check_parameter
from analysis.models import LATERAL_LAWS, VELOCITY_LAWS, build_casadi, build_sympy, relative_name

# check_parameter and PARAMETER_RANGES live in analysis.checks; re-exported here.
__all__ = ["RelativeModel", "Equilibrium", "RouthHurwitz", "classify_abscissa", "check_parameter",
           "merge_clusters", "PARAMETER_RANGES", "MARGINAL_RTOL", "CLUSTER_RTOL", "VERDICTS"]

STATE_NAMES = ("lambda_prev", "lambda_k", "rho")
PARAMETER_NAMES = ("v", "r_d", "omega")
#: Residual (max |f|, rad/s or m/s) below which a point is accepted as an equilibrium.
RESIDUAL_TOL = 1e-10

#: Relative tolerance of the stability verdict: ``|spectral abscissa| <= MARGINAL_RTOL * v / r_d``
#: is "marginal". Eigenvalues are computed to ~1e-13 of ``v / r_d``; a defective (Jordan) double
#: eigenvalue moves by up to ``sqrt(eps) ~ 1.5e-8`` of it under rounding, below this tolerance.
MARGINAL_RTOL = 1e-7
#: Eigenvalues closer than ``CLUSTER_RTOL * sum |eig|`` are one multiple eigenvalue: rounding
#: splits a defective (Jordan) double eigenvalue by ``~sqrt(eps)`` of the scale (1.5e-8), so each
#: is wrong by that much while their mean, the trace of the invariant subspace, is accurate to
#: rounding. Every eigenvalue computation of the package replaces such a cluster by its mean.
CLUSTER_RTOL = 1e-7
#: The three verdicts of :func:`classify_abscissa`.
VERDICTS = ("stable", "marginal", "unstable")


# ---------------------------------------------------------------------------------------------
# Symbolic derivation, once per law variant
# ---------------------------------------------------------------------------------------------


class _Derivation:
    """SymPy derivations of one law variant, and their numpy (lambdified) forms."""

    def __init__(self, lateral, velocity):
        import sympy as sp

        self.lateral, self.velocity = lateral, velocity
        l1, l2 = sp.symbols("lambda_prev lambda_k", real=True)
        rho = sp.Symbol("rho", positive=True)
        v, r_d = sp.symbols("v r_d", positive=True)
        omega, kt, ka = sp.symbols("omega k_target k_attacker", real=True)
        u = sp.Symbol("u", positive=True)
        w = sp.Symbol("w", real=True)
        S1, S2, C1, C2 = sp.symbols("S1 S2 C1 C2", real=True)
        s = sp.Symbol("s")
        self.x = sp.Matrix([l1, l2, rho])
        self.params = {"v": v, "r_d": r_d, "omega": omega, "k_target": kt, "k_attacker": ka}
        self.u, self.w, self.s = u, w, s
        self.trig = (S1, C1, S2, C2)
        _, (f,) = build_sympy(relative_name(lateral, velocity), [self.x, sp.Matrix([v, r_d, omega, kt, ka])])
        self.f = f
        self.J = f.jacobian(self.x)

        rep = {sp.sin(l1): S1, sp.sin(l2): S2, sp.cos(l1): C1, sp.cos(l2): C2}
        dimless = {rho: u * r_d, omega: w * v / r_d}
        g = [sp.expand(fi.xreplace(rep).subs(dimless)) for fi in f]
        a = sp.diff(g[2], C1)  # rho' = a C1 - b C2: a = v_prev, b = v_k (m/s)
        b = -sp.diff(g[2], C2)
        if sp.simplify(g[2] - (a * C1 - b * C2)) != 0:  # pragma: no cover - model changed
            raise RuntimeError("rho' is not of the form v_prev cos(l1) - v_k cos(l2)")
        closing_row, turn_row = g[0], sp.expand(g[1] - g[0])
        # Law-independent reduction (rows 1 and 3): s1 from row 1, then the squared row 3 is
        # linear in s2 (its s2**2 terms cancel).
        s1_of_s2 = sp.solve(closing_row, S1)[0]
        # At any equilibrium (every law): S1 from the closing row, C1 from the rho row.
        self.s1_at_equilibrium = sp.simplify(s1_of_s2)
        self.c1_at_equilibrium = sp.simplify(b * C2 / a)
        sq = sp.expand(a**2 * (1 - s1_of_s2**2) - b**2 * (1 - S2**2))
        if sp.Poly(sq, S2).degree() != 1:  # pragma: no cover
            raise RuntimeError("geometric reduction is not linear in sin(lambda_k)")
        s2_geo = sp.simplify(sp.solve(sq, S2)[0])
        s1_geo = sp.simplify(s1_of_s2.subs(S2, s2_geo))
        self.s_geometric = (s1_geo, s2_geo)
        # Turn-rate row made dimensionless (times r_d / v), a function of the angles/sines.
        turn = sp.simplify(turn_row * r_d / v)
        self.turn_row = turn
        mods = "numpy"
        self._geo = sp.lambdify((u, w), [s1_geo, s2_geo], mods)
        self._turn = sp.lambdify((l1, l2, S1, S2, u, w, kt, ka), turn, mods)

        self.poly = None
        if lateral == "sine":
            sol = sp.solve([closing_row, turn_row], [S1, S2], dict=True)[0]
            self.s_sine = (sp.factor(sol[S1]), sp.factor(sol[S2]))
            num, _ = sp.fraction(sp.cancel(a**2 * (1 - sol[S1] ** 2) - b**2 * (1 - sol[S2] ** 2)))
            factors = [fa for fa in sp.Mul.make_args(sp.factor(num)) if fa.has(u)]
            poly = sp.Poly(sp.expand(sp.Mul(*factors)), u)
            self.poly = poly
            coeffs = poly.all_coeffs()  # highest degree first
            self.poly_coeffs = coeffs
            self._coeffs = sp.lambdify((w, kt, ka), coeffs, mods)
            self._s_sine = sp.lambdify((u, w, kt, ka), list(self.s_sine), mods)
            self.singular = sp.fraction(sp.together(sol[S1]))[1]
            self._singular = sp.lambdify((u, w, kt, ka), self.singular, mods)
            # fast path: s2 = num / singular, then s1 from the closing row (one division)
            num2 = sp.cancel(self.s_sine[1] * self.singular)
            self._s2_num = None
            if sp.fraction(sp.together(num2))[1] == 1:
                self._s2_num = sp.lambdify((u, w, kt, ka), num2, mods)
            self._s1_eq = sp.lambdify((u, w, S2), self.s1_at_equilibrium, mods)

        # Jacobian at an equilibrium given by its sines, cosines and rho: the characteristic
        # polynomial det(sI - A) = s^3 + a2 s^2 + a1 s + a0.
        Jt = self.J.xreplace(rep)
        if lateral == "small_angle":
            Jt = Jt  # the angles stay as symbols l1, l2
        self.J_trig = Jt
        M = s * sp.eye(3) - Jt
        cp = sp.Poly(sp.expand(M.det()), s)
        self.char_trig = cp
        a2, a1, a0 = cp.all_coeffs()[1:]
        args = (l1, l2, S1, C1, S2, C2, rho, v, r_d, omega, kt, ka)
        self.trig_args = args
        self._char = sp.lambdify(args, [a2, a1, a0], mods, cse=True)
        self._jac = sp.lambdify(args, Jt.tolist(), mods, cse=True)
        self._f_np = sp.lambdify((l1, l2, rho, v, r_d, omega, kt, ka), list(f), mods, cse=True)
        self._J_np = sp.lambdify((l1, l2, rho, v, r_d, omega, kt, ka), self.J.tolist(), mods, cse=True)

    # numpy helpers -----------------------------------------------------------------------
    def sines(self, u, w, kt, ka):
        """Sine law: ``(s1, s2)`` of the equilibrium at separation ``u``, for ``w != 0``.

        ``u`` is a root of the polynomial; the arrays broadcast.

        Two exact formulas: the linear solve of the closing and turn-rate rows
        (``s_sine``, denominator ``K_A + K_T u``) and the geometric one from the closing and
        ``rho`` rows (``s_geometric``, denominator ``2 w u^k``). Each point takes the better
        conditioned: the linear solve loses ``(|K_T| u + |K_A|) / |K_A + K_T u|`` digits, the
        geometric form ``(1 + w^2) / |w|``. At the special gains where ``K_A + K_T u = 0``
        (e.g. ``K_A = 1, K_T = -1``, ``u = 1``) only the geometric form exists.
        """
        with np.errstate(divide="ignore", invalid="ignore"):
            u, w, kt, ka = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (u, w, kt, ka)))
            s1, s2 = (np.broadcast_to(x, u.shape).astype(float) for x in self._s_sine(u, w, kt, ka))
            den = np.abs(self._singular(u, w, kt, ka))
            lin_loss = (np.abs(kt) * u + np.abs(ka) + 1e-300) / den
            geo_loss = (1.0 + w * w) / np.abs(w)
            use_geo = ~(lin_loss <= geo_loss) & (w != 0)
            if use_geo.any():
                ug = u[use_geo]
                g1, g2 = (np.broadcast_to(x, ug.shape) for x in self._geo(ug, w[use_geo]))
                s1[use_geo], s2[use_geo] = g1, g2
        return s1, s2

    def coeffs(self, w, kt, ka):
        """Coefficients of the equilibrium polynomial in u, highest first, broadcast."""
        w, kt, ka = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (w, kt, ka)))
        return np.stack([np.broadcast_to(c, w.shape).astype(float) for c in self._coeffs(w, kt, ka)], axis=-1)


@functools.lru_cache(maxsize=None)
def _derivation(lateral, velocity) -> _Derivation:
    return _Derivation(lateral, velocity)


# ---------------------------------------------------------------------------------------------
# Data objects
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Equilibrium:
    """One equilibrium of the relative-frame model and its linearization (Eq. 16-17).

    Attributes
    ----------
    state : numpy.ndarray, shape (3,)
        ``[lambda_prev, lambda_k, rho]`` (rad, rad, m).
    A : numpy.ndarray, shape (3, 3)
        Jacobian of the relative dynamics at ``state`` (1/s, 1/s, 1/(m s); m/s ...).
    eigenvalues : numpy.ndarray, shape (3,), complex
        Eigenvalues of ``A`` (1/s), sorted by real part, descending.
    stable : bool
        True when the verdict is ``"stable"``: every eigenvalue has a real part below
        ``-MARGINAL_RTOL v / r_d`` (Theorem 1 of the paper, tolerance-aware).
    spectral_abscissa : float
        Largest real part of the eigenvalues (1/s).
    verdict : str
        ``"stable"``, ``"marginal"`` or ``"unstable"`` (:func:`classify_abscissa` with the
        scale ``v / r_d``).
    params : dict
        ``v`` (m/s), ``r_d`` (m), ``omega`` (rad/s), ``k_target``, ``k_attacker`` and the law
        variant (``lateral``, ``velocity``).
    residual : float
        ``max |f(state)|`` (rad/s or m/s).
    branch : str
        ``"forward"`` (both ``|lambda| < pi/2``) or ``"backward"`` (both ``> pi/2``).
    """

    state: np.ndarray
    A: np.ndarray
    eigenvalues: np.ndarray
    stable: bool
    spectral_abscissa: float
    params: dict = field(default_factory=dict)
    residual: float = 0.0
    branch: str = "forward"
    verdict: str = ""

    def to_dict(self) -> dict:
        """JSON-friendly form; angles also in degrees, eigenvalues as ``[re, im]`` pairs."""
        return {
            "state": [float(a) for a in self.state],
            "state_names": list(STATE_NAMES),
            "state_deg_m": [float(np.rad2deg(self.state[0])), float(np.rad2deg(self.state[1])), float(self.state[2])],
            "A": self.A.tolist(),
            "eigenvalues": [[float(e.real), float(e.imag)] for e in self.eigenvalues],
            "stable": bool(self.stable),
            "verdict": self.verdict,
            "spectral_abscissa": float(self.spectral_abscissa),
            "params": {k: (float(v) if isinstance(v, (int, float, np.floating)) else v) for k, v in self.params.items()},
            "residual": float(self.residual),
            "branch": self.branch,
        }


@dataclass(frozen=True)
class RouthHurwitz:
    """Routh-Hurwitz conditions of the characteristic cubic ``s^3 + a2 s^2 + a1 s + a0``.

    Attributes
    ----------
    coefficients : tuple of sympy.Expr
        ``(a2, a1, a0)`` at a general equilibrium, in the symbols of
        :meth:`RelativeModel.sympy_rhs` and ``S1, C1, S2, C2`` (the sines and cosines of the
        equilibrium angles) and ``rho`` (the equilibrium separation).
    conditions : tuple of sympy.Expr
        ``a2 > 0``, ``a0 > 0``, ``a2 a1 - a0 > 0``, as relationals, general equilibrium.
    straight_coefficients : tuple of sympy.Expr
        ``(a2, a1, a0)`` at the straight-flight equilibrium ``[0, 0, r_d]`` (omega = 0).
    straight_conditions : tuple of sympy.Expr
        The three conditions there, factored, positive factors ``v, r_d`` removed.
    straight_region : sympy.Expr
        The stable gain region at straight flight, a condition on ``k_target`` and
        ``k_attacker`` derived from the conditions by SymPy (e.g. ``K_A > 0 & K_T > -K_A``).
    """

    coefficients: tuple
    conditions: tuple
    straight_coefficients: tuple
    straight_conditions: tuple
    straight_region: object


# ---------------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------------


def classify_abscissa(abscissa: ArrayLike, scale: ArrayLike) -> str | np.ndarray:
    """Tolerance-aware stability verdict from a spectral abscissa (Theorem 1 of the paper).

    ``"stable"`` where ``abscissa < -MARGINAL_RTOL * scale``, ``"unstable"`` where
    ``abscissa > MARGINAL_RTOL * scale``, ``"marginal"`` in between (e.g. a pure imaginary pair
    or a zero eigenvalue: the linearization does not decide), ``""`` where the abscissa is NaN
    (no equilibrium). :class:`Equilibrium` and :func:`analysis.stability.stability_map` both use
    it; ``MARGINAL_RTOL = 1e-7`` (see :data:`MARGINAL_RTOL`).

    Parameters
    ----------
    abscissa : float or array_like
        Largest real part of the eigenvalues (1/s).
    scale : float or array_like
        Eigenvalue scale ``v / r_d`` (1/s), broadcast with ``abscissa``.

    Returns
    -------
    str or numpy.ndarray of str
        A str for scalar input, else an array of the broadcast shape.

    Examples
    --------
    >>> classify_abscissa([-0.6, -2e-17, 0.01], 0.6).tolist()
    ['stable', 'marginal', 'unstable']
    """
    a, sc = np.broadcast_arrays(np.asarray(abscissa, dtype=float), np.asarray(scale, dtype=float))
    tol = MARGINAL_RTOL * np.abs(sc)
    out = np.full(a.shape, "marginal", dtype="<U8")
    out[a < -tol] = "stable"
    out[a > tol] = "unstable"
    out[np.isnan(a)] = ""
    return str(out) if out.ndim == 0 else out


def merge_clusters(eig: ArrayLike, tol: ArrayLike | None = None, tol3: ArrayLike | None = None) -> np.ndarray:
    """Replace clusters of (up to three) eigenvalues closer than ``tol`` by their mean.

    The default ``tol`` is ``CLUSTER_RTOL`` times the eigenvalue scale ``sum |eig|`` (not the
    matrix entries: the Jacobian mixes units, 1/s, 1/(m s), m/s). Three eigenvalues all within
    ``tol3`` (default ``300 tol``: rounding splits a triple eigenvalue by ``~eps^(1/3)``, 6e-6
    of the scale) are one triple eigenvalue.

    Parameters
    ----------
    eig : numpy.ndarray, shape (..., 3), complex
        Eigenvalues sorted by real part, descending (1/s).
    tol : float or numpy.ndarray, optional, broadcastable to ``eig.shape[:-1]``
        Cluster distance (1/s), see :data:`CLUSTER_RTOL`.
    tol3 : float or numpy.ndarray, optional
        Cluster distance of three eigenvalues (1/s).

    Returns
    -------
    numpy.ndarray, shape (..., 3), complex
        Sorted by real part descending (a pair with the positive imaginary part first).
    """
    e = np.array(eig, dtype=complex)
    if tol is None:
        with np.errstate(invalid="ignore"):
            tol = CLUSTER_RTOL * np.abs(e).sum(axis=-1)
    tol = np.asarray(tol, dtype=float)
    tol3 = 300.0 * tol if tol3 is None else np.asarray(tol3, dtype=float)
    with np.errstate(invalid="ignore"):
        a01, a12, a02 = (np.abs(e[..., i] - e[..., j]) for i, j in ((0, 1), (1, 2), (0, 2)))
        d01, d12 = a01 <= tol, a12 <= tol
        three = (a01 <= tol3) & (a12 <= tol3) & (a02 <= tol3)
    m3 = e.mean(axis=-1)
    m01 = 0.5 * (e[..., 0] + e[..., 1])
    m12 = 0.5 * (e[..., 1] + e[..., 2])
    only01 = d01 & ~three
    only12 = d12 & ~three & ~d01
    for k in range(3):
        e[..., k] = np.where(three, m3, e[..., k])
    e[..., 0] = np.where(only01, m01, e[..., 0])
    e[..., 1] = np.where(only01, m01, np.where(only12, m12, e[..., 1]))
    e[..., 2] = np.where(only12, m12, e[..., 2])
    idx = np.lexsort((-e.imag, -e.real), axis=-1)
    return np.take_along_axis(e, idx, axis=-1)


def _branch_angles(s, branch):
    """Angle (rad) from its sine on a branch: forward ``asin s``, backward ``+-pi - asin s``."""
    s = np.clip(np.asarray(s, dtype=float), -1.0, 1.0)
    base = np.arcsin(s)
    if branch != "forward":
        base = np.where(s >= 0, np.pi - base, -np.pi - base)
    return base if base.ndim else float(base)


def _sort_eigs(e):
    e = np.asarray(e, dtype=complex)
    order = np.lexsort((-e.imag, -e.real), axis=-1) if e.ndim == 1 else None
    if e.ndim == 1:
        return e[order]
    idx = np.argsort(-e.real, axis=-1, kind="stable")
    return np.take_along_axis(e, idx, axis=-1)


class _ExactNonlinearIOSystem:  # built lazily (python-control import is slow-ish)
    pass


def _exact_system_class():
    import control

    class ExactNonlinearIOSystem(control.NonlinearIOSystem):
        """NonlinearIOSystem whose ``linearize`` uses exact (CasADi) Jacobians.

        python-control's default ``linearize`` uses forward finite differences; here ``A`` and
        ``B`` come from automatic differentiation of the same CasADi expression as the update
        function, so the linearization is exact to rounding.
        """

        def __init__(self, updfcn, jacfcn, **kwargs):
            super().__init__(updfcn, None, **kwargs)
            self._jacfcn = jacfcn

        def linearize(self, x0, u0=None, t=0, params=None, eps=1e-6, copy_names=False, **kwargs):
            """Exact linearization at ``(x0, u0)``: ``A = df/dx``, ``B = df/du``, ``C = I``, ``D = 0``."""
            if isinstance(x0, control.OperatingPoint):
                u0 = x0.inputs if u0 is None else u0
                x0 = x0.states
            x0 = np.asarray(x0, dtype=float).reshape(-1)
            if x0.shape != (self.nstates,):
                raise ValueError(f"x0 must have {self.nstates} entries, got shape {x0.shape}")
            u0 = np.zeros(self.ninputs) if u0 is None else np.asarray(u0, dtype=float).reshape(-1)
            if u0.shape != (self.ninputs,):
                raise ValueError(f"u0 must have {self.ninputs} entries, got shape {u0.shape}")
            A, B = self._jacfcn(x0, u0)
            n = self.nstates
            lin = control.StateSpace(A, B, np.eye(n), np.zeros((n, self.ninputs)), self.dt,
                                     remove_useless_states=False)
            if copy_names:
                lin._copy_names(self, prefix_suffix_name="linearized")
            else:
                lin = control.StateSpace(lin, states=list(self.state_labels),
                                         inputs=list(self.input_labels),
                                         outputs=list(self.output_labels))
            return control.StateSpace(lin, **kwargs) if kwargs else lin

    return ExactNonlinearIOSystem


# ---------------------------------------------------------------------------------------------
# The model
# ---------------------------------------------------------------------------------------------


class RelativeModel:
    """Relative-frame dynamics of a predecessor/follower pair (Eq. 14-15) with its analysis.

    Parameters
    ----------
    k_target : float
        Gain ``K_T`` on ``sin lambda_prev`` (Eq. 10) or ``lambda_prev`` (Eq. 8); paper: 2.
    k_attacker : float
        Gain ``K_A`` on ``sin lambda_k`` or ``lambda_k``; paper: 4.
    lateral : {"sine", "small_angle"}
        Lateral law: Eq. 10 (sine, default) or Eq. 8 (small-angle).
    velocity : {"downstream", "upstream"}
        Velocity law: Eq. 11 (downstream, default: ``v_k = v_prev rho / r_d``) or Eq. 9
        (upstream: ``v_prev = v_k r_d / rho``). ``v`` is the speed set from outside the pair.

    Examples
    --------
    >>> import numpy as np
    >>> m = RelativeModel()
    >>> eq = m.equilibrium(v=30.0, r_d=50.0, omega=np.deg2rad(3.0))
    >>> np.round(np.rad2deg(eq.state[:2]), 2).tolist(), round(float(eq.state[2]), 6)
    ([2.5, -2.5], 50.0)
    """

    state_names = STATE_NAMES
    parameter_names = PARAMETER_NAMES

    def __init__(self, k_target: float = 2.0, k_attacker: float = 4.0, lateral: str = "sine",
                 velocity: str = "downstream") -> None:
        if lateral not in LATERAL_LAWS:
            raise ValueError(f"lateral must be one of {LATERAL_LAWS}, got {lateral!r}")
        if velocity not in VELOCITY_LAWS:
            raise ValueError(f"velocity must be one of {VELOCITY_LAWS}, got {velocity!r}")
        self.k_target = check_parameter("k_target", k_target)
        self.k_attacker = check_parameter("k_attacker", k_attacker)
        self.lateral = lateral
        self.velocity = velocity
        self.name = relative_name(lateral, velocity)

    def __repr__(self):
        return (f"RelativeModel(k_target={self.k_target!r}, k_attacker={self.k_attacker!r}, "
                f"lateral={self.lateral!r}, velocity={self.velocity!r})")

    # -- symbolic ----------------------------------------------------------------------------
    @property
    def _d(self) -> _Derivation:
        return _derivation(self.lateral, self.velocity)

    def sympy_rhs(self):
        """SymPy form of the dynamics (Eq. 15), gains kept symbolic.

        Returns
        -------
        x : sympy.Matrix, shape (3, 1)
            ``[lambda_prev, lambda_k, rho]``.
        params : dict of str to sympy.Symbol
            ``v, r_d, omega, k_target, k_attacker``.
        f : sympy.Matrix, shape (3, 1)
            ``x'`` (rad/s, rad/s, m/s).
        """
        d = self._d
        return d.x, dict(d.params), d.f

    def sympy_jacobian(self):
        """SymPy Jacobian ``df/dx`` of :meth:`sympy_rhs`, shape (3, 3) (Eq. 17 before evaluation)."""
        return self._d.J

    def equilibrium_polynomial(self):
        """Polynomial in ``u = rho / r_d`` whose positive roots are the equilibrium separations.

        Sine law only. Coefficients in ``w = omega r_d / v`` and the gains; derived by SymPy
        from the model (see the module docstring).

        Returns
        -------
        sympy.Poly
        """
        if self.lateral != "sine":
            raise ValueError(f"equilibrium_polynomial exists for lateral='sine' only, got {self.lateral!r}")
        return self._d.poly

    @functools.cached_property
    def casadi_rhs(self):
        """CasADi function ``(x[3], p[5]) -> xdot[3]``, ``p = [v, r_d, omega, k_target, k_attacker]``."""
        return build_casadi(self.name)

    @functools.cached_property
    def casadi_jacobian(self):
        """CasADi function ``(x[3], p[5]) -> dxdot_dx[3x3]``."""
        return build_casadi(self.name, jacobian=True)

    @functools.cached_property
    def _casadi_dfdomega(self):
        import casadi as ca

        x, p = ca.SX.sym("x", 3), ca.SX.sym("p", 5)
        out = self.casadi_rhs(x, p)
        return ca.Function("dxdot_domega", [x, p], [ca.jacobian(out, p[2])], ["x", "p"], ["dxdot_domega"])

    # -- numbers -----------------------------------------------------------------------------
    def _pvec(self, v, r_d, omega):
        v = check_parameter("v", v)
        r_d = check_parameter("r_d", r_d)
        omega = check_parameter("omega", omega)
        return v, r_d, omega, np.array([v, r_d, omega, self.k_target, self.k_attacker])

    @staticmethod
    def _state_batch(state):
        a = np.asarray(state, dtype=float)
        if a.ndim not in (1, 2) or a.shape[-1] != 3:
            raise ValueError(f"state must have shape (3,) or (n, 3), got {a.shape}")
        return a, a.reshape(-1, 3)

    def rhs(self, state: ArrayLike, *, v: float, r_d: float, omega: float) -> np.ndarray:
        """Relative dynamics ``x'`` (Eq. 15) evaluated in one mapped CasADi call.

        Parameters
        ----------
        state : array_like, shape (3,) or (n, 3)
            ``[lambda_prev, lambda_k, rho]`` (rad, rad, m).
        v : float
            Speed set from outside the pair (m/s).
        r_d : float
            Desired separation (m).
        omega : float
            Predecessor's turn rate (rad/s).

        Returns
        -------
        numpy.ndarray, same shape as ``state`` (rad/s, rad/s, m/s).
        """
        *_, p = self._pvec(v, r_d, omega)
        a, X = self._state_batch(state)
        n = X.shape[0]
        f = self.casadi_rhs if n == 1 else self.casadi_rhs.map(n, "serial")
        out = np.asarray(f(X.T, np.repeat(p[:, None], n, axis=1)) if n > 1 else f(X[0], p))
        return out.T.reshape(a.shape) if n > 1 else out.reshape(a.shape)

    def jacobian(self, state: ArrayLike, *, v: float, r_d: float, omega: float) -> np.ndarray:
        """Exact Jacobian ``df/dx`` of Eq. 15 (CasADi).

        Parameters
        ----------
        state : array_like, shape (3,) or (n, 3)
            ``[lambda_prev, lambda_k, rho]`` (rad, rad, m).
        v : float
            Reference speed (m/s).
        r_d : float
            Desired separation (m).
        omega : float
            Predecessor's turn rate (rad/s).

        Returns
        -------
        ndarray, shape (3, 3) or (n, 3, 3)
        """
        *_, p = self._pvec(v, r_d, omega)
        a, X = self._state_batch(state)
        n = X.shape[0]
        if n == 1:
            J = np.asarray(self.casadi_jacobian(X[0], p))
            return J if a.ndim == 1 else J[None]
        f = self.casadi_jacobian.map(n, "serial")
        J = np.asarray(f(X.T, np.repeat(p[:, None], n, axis=1)))  # (3, 3n)
        return J.reshape(3, n, 3).transpose(1, 0, 2)

    # -- equilibria --------------------------------------------------------------------------
    def _candidates(self, v, r_d, omega):
        """(u, s1, s2) candidates on both branches as a list of (state, branch)."""
        w = omega * r_d / v
        if w == 0.0:
            return self._straight_candidates(r_d)
        if self.lateral == "sine":
            return self._sine_candidates(w, r_d)
        return self._small_angle_candidates(w, r_d)

    def _straight_candidates(self, r_d):
        """Candidates at straight flight (``w = 0``), every law, as a list of (state, branch)."""
        kt, ka = self.k_target, self.k_attacker
        out = []
        # Straight flight, every law: rows 1 and 3 give s1 = u s2 and c1 = u c2, hence
        # u = 1 and lambda_prev = lambda_k = l; the turn row is (K_T + K_A) sin l = 0 (sine)
        # or (K_T + K_A) l = 0 (small-angle). l = 0 always; l = pi for the sine law (and for
        # the small-angle law when K_T + K_A = 0, where every l is an equilibrium: a
        # continuum of which l = 0 is the nominal one).
        out.append((np.array([0.0, 0.0, r_d]), "forward"))
        if self.lateral == "sine" or kt + ka == 0.0:
            out.append((np.array([np.pi, np.pi, r_d]), "backward"))
        return out

    def _sine_candidates(self, w, r_d):
        """Sine-law candidates at ``w != 0``: positive real roots of the polynomial in ``u``."""
        d = self._d
        kt, ka = self.k_target, self.k_attacker
        out = []
        c = np.asarray(d.coeffs(w, kt, ka), dtype=float)
        nz = np.flatnonzero(np.abs(c) > 1e-300)
        if nz.size == 0:
            return out
        c = c[nz[0]:]
        roots = np.roots(c) if c.size > 1 else np.array([])
        for r in roots:
            if abs(r.imag) > 1e-7 * max(1.0, abs(r.real)) or r.real <= 0:
                continue
            u = r.real
            for _ in range(3):  # Newton polish on the polynomial
                pv = np.polyval(c, u)
                dp = np.polyval(np.polyder(c), u)
                if dp == 0:
                    break
                u -= pv / dp
            if u <= 0:
                continue
            s1, s2 = (float(x) for x in d.sines(u, w, kt, ka))
            if not (abs(s1) <= 1 + 1e-9 and abs(s2) <= 1 + 1e-9):
                continue
            for branch in ("forward", "backward"):
                out.append((np.array([_branch_angles(s1, branch), _branch_angles(s2, branch), u * r_d]), branch))
        return out

    def _small_angle_candidates(self, w, r_d):
        """Small-angle-law candidates at ``w != 0``: sign changes of the turn row, refined by Brent."""
        from scipy.optimize import brentq

        d = self._d
        kt, ka = self.k_target, self.k_attacker
        out = []
        # The admissible u (|s1|, |s2| <= 1) shrinks to a band of width ~|w| around u = 1 for
        # small turns: a local grid at that scale, and a global one.
        local = 1.0 + abs(w) * np.linspace(-4.0, 4.0, 2001)
        grid = np.unique(np.concatenate([np.geomspace(1e-3, 1e3, 6001), local[local > 0]]))
        for branch in ("forward", "backward"):
            def F(u, branch=branch):
                s1, s2 = d._geo(u, w)
                with np.errstate(invalid="ignore"):
                    ok = (np.abs(s1) <= 1) & (np.abs(s2) <= 1)
                    l1 = _branch_angles(s1, branch)
                    l2 = _branch_angles(s2, branch)
                    val = d._turn(l1, l2, np.sin(l1), np.sin(l2), u, w, kt, ka)
                return np.where(ok, val, np.nan)

            vals = F(grid)
            sign = np.sign(vals)
            idx = np.flatnonzero(np.isfinite(vals[:-1]) & np.isfinite(vals[1:]) & (sign[:-1] * sign[1:] <= 0))
            for i in idx:
                if vals[i] == 0.0:
                    u = grid[i]
                elif vals[i + 1] == 0.0:
                    continue
                else:
                    u = brentq(lambda z: float(F(z)), grid[i], grid[i + 1], xtol=1e-15, rtol=1e-15)
                s1, s2 = (float(np.clip(x, -1, 1)) for x in d._geo(u, w))
                out.append((np.array([_branch_angles(s1, branch), _branch_angles(s2, branch), u * r_d]), branch))
        return out

    def _polish(self, state, p, steps=8):
        """Newton steps on the full 3-D system (CasADi), keeps the better of start and result."""
        x = state.copy()
        fx = np.asarray(self.casadi_rhs(x, p)).ravel()
        for _ in range(steps):
            J = np.asarray(self.casadi_jacobian(x, p))
            try:
                dx = np.linalg.solve(J, -fx)
            except np.linalg.LinAlgError:
                break
            xn = x + dx
            fn = np.asarray(self.casadi_rhs(xn, p)).ravel()
            if not np.all(np.isfinite(fn)) or np.max(np.abs(fn)) >= np.max(np.abs(fx)):
                break
            x, fx = xn, fn
        # The sine law is 2 pi-periodic in the angles, the small-angle law is not: the residual
        # is taken at the wrapped state, so an out-of-range small-angle root is rejected.
        x[:2] = wrap_angle(x[:2])
        fx = np.asarray(self.casadi_rhs(x, p)).ravel()
        return x, float(np.max(np.abs(fx)))

    def _make_equilibrium(self, state, branch, v, r_d, omega, p, residual):
        A = np.asarray(self.casadi_jacobian(state, p))
        eig = merge_clusters(_sort_eigs(np.linalg.eigvals(A)))
        sa = float(np.max(eig.real))
        params = {"v": v, "r_d": r_d, "omega": omega, "k_target": self.k_target,
                  "k_attacker": self.k_attacker, "lateral": self.lateral, "velocity": self.velocity}
        verdict = classify_abscissa(sa, v / r_d)
        return Equilibrium(state=state, A=A, eigenvalues=eig, stable=verdict == "stable", spectral_abscissa=sa,
                           params=params, residual=residual, branch=branch, verdict=verdict)

    def equilibria(self, *, v: float, r_d: float, omega: float) -> list[Equilibrium]:
        """All equilibria with ``lambda`` in (-pi, pi] and ``rho > 0``, deduplicated.

        Parameters
        ----------
        v : float
            Speed set from outside the pair (m/s), > 0.
        r_d : float
            Desired separation (m), > 0.
        omega : float
            Predecessor's turn rate (rad/s).

        Returns
        -------
        list of Equilibrium
            Sorted by ``|rho - r_d|``, forward branch first; every residual below 1e-10. At
            straight flight (``omega = 0``) ``[0, 0, r_d]`` for every gain pair and law (with
            ``K_T + K_A = 0`` a continuum ``lambda_prev = lambda_k``, ``rho = r_d``, of which
            ``[0, 0, r_d]`` is returned).

        Raises
        ------
        TypeError
            A parameter that is not a real number.
        ValueError
            A parameter outside :data:`PARAMETER_RANGES` (not finite, ``v`` or ``r_d`` outside
            [1e-6, 1e6] m/s, m, ``|omega|`` above 1e6 rad/s); the message names it.
        """
        v, r_d, omega, p = self._pvec(v, r_d, omega)
        found = []
        for state, branch in self._candidates(v, r_d, omega):
            x, res = self._polish(state, p)
            if res > RESIDUAL_TOL or x[2] <= 0:
                continue
            if any(np.allclose(x, y.state, rtol=0, atol=1e-8 * max(1.0, r_d)) for y in found):
                continue
            found.append(self._make_equilibrium(x, branch, v, r_d, omega, p, res))
        found.sort(key=lambda e: (e.branch != "forward", abs(e.state[2] - r_d)))
        return found

    def equilibrium(self, *, v: float, r_d: float, omega: float) -> Equilibrium:
        """The nominal equilibrium: forward branch, separation closest to ``r_d`` (Eq. 16).

        Parameters
        ----------
        v, r_d, omega : float
            As in :meth:`equilibria` (m/s, m, rad/s).

        Returns
        -------
        Equilibrium

        Raises
        ------
        ValueError
            If no forward-flight equilibrium exists (turn too tight for the speed and
            separation), or a parameter outside :data:`PARAMETER_RANGES` (named).
        """
        eqs = [e for e in self.equilibria(v=v, r_d=r_d, omega=omega) if e.branch == "forward"]
        if not eqs:
            try:
                crit = self.critical_turn_rate(v=v, r_d=r_d)
                hint = f"; |omega| must be below {crit:.6g} rad/s ({np.rad2deg(crit):.4g} deg/s) for v={v}, r_d={r_d}"
            except ValueError:
                hint = ""
            raise ValueError(
                f"omega={omega} rad/s: no forward-flight equilibrium for {self!r}{hint}"
            )
        return eqs[0]

    def critical_turn_rate(self, *, v: float, r_d: float, w_max: float = 50.0) -> float:
        """Largest ``|omega|`` (rad/s) up to which a forward equilibrium exists for every smaller turn.

        The existence depends on ``w = omega r_d / v`` only (and the gains), and is symmetric in
        the sign of ``omega``; the critical ``w`` is found by a scan and bisection.

        Parameters
        ----------
        v : float
            Speed (m/s), > 0.
        r_d : float
            Desired separation (m), > 0.
        w_max : float
            Largest dimensionless turn ``omega r_d / v`` searched.

        Returns
        -------
        float
            ``omega_crit`` (rad/s); ``inf`` if an equilibrium exists up to ``w_max``.
        """
        v = check_parameter("v", v)
        r_d = check_parameter("r_d", r_d)

        def exists(w):
            return any(b == "forward" for _, b in self._candidates(1.0, 1.0, w))

        if not exists(1e-3):
            raise ValueError(f"{self!r}: no forward equilibrium even for a vanishing turn rate")
        grid = np.concatenate([np.linspace(1e-6, 2.5, 126)[1:], np.geomspace(2.5, w_max, 40)[1:]])
        lo = 1e-6
        for w in grid:
            if not exists(w):
                hi = w
                break
            lo = w
        else:
            return float("inf")
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if exists(mid) else (lo, mid)
        return lo * v / r_d

    # -- polynomial, Routh-Hurwitz -----------------------------------------------------------
    def characteristic_polynomial(self, symbolic: bool = True, *, v: float | None = None, r_d: float | None = None,
                                  omega: float | None = None):
        """Characteristic polynomial ``det(sI - A)`` at the nominal equilibrium (cf. Eq. 19).

        Parameters
        ----------
        symbolic : bool
            True: a polynomial with symbolic coefficients. The gains are the model's numbers
            (exact rationals); ``v, r_d`` are symbols unless given. For straight flight
            (``omega=0``) the equilibrium is exact, ``[0, 0, r_d]``;
            for a sine-law model with ``K_A - K_T = 2`` and symbolic ``omega`` it is the
            symmetric ``[l_eq, -l_eq, r_d]`` with ``sin l_eq = omega r_d / (2 v)``; otherwise
            the coefficients are in the equilibrium's sines ``S1, S2``, cosines ``C1, C2`` and
            separation ``rho``. False: ``v, r_d, omega`` required; float coefficients from
            the CasADi Jacobian at the numerically found nominal equilibrium.
        v, r_d : float, optional
            Speed (m/s), separation (m).
        omega : float, optional
            Turn rate (rad/s). ``None`` keeps it symbolic; ``0`` is straight flight.

        Returns
        -------
        sympy.Poly
            Monic cubic in ``s``.
        """
        import sympy as sp

        d = self._d
        s = d.s
        if not symbolic:
            if v is None or r_d is None or omega is None:
                raise ValueError("characteristic_polynomial(symbolic=False) needs v, r_d and omega")
            eq = self.equilibrium(v=v, r_d=r_d, omega=omega)
            c = np.real(np.poly(eq.A))
            return sp.Poly([sp.Float(x) for x in c], s)
        l1, l2, rho = d.x
        P = d.params
        sub = {P["k_target"]: sp.nsimplify(self.k_target), P["k_attacker"]: sp.nsimplify(self.k_attacker)}
        if v is not None:
            sub[P["v"]] = sp.nsimplify(check_parameter("v", v))
        if r_d is not None:
            sub[P["r_d"]] = sp.nsimplify(check_parameter("r_d", r_d))
        J = d.J.subs(sub)
        if omega is not None and float(omega) == 0.0:
            at = {l1: 0, l2: 0, rho: P["r_d"], P["omega"]: 0}
            J = J.subs(at).subs(sub)
        elif omega is None and self.lateral == "sine" and self.k_attacker - self.k_target == 2:
            leq = sp.asin(P["omega"] * P["r_d"] / (2 * P["v"]))
            J = J.subs({l1: leq, l2: -leq, rho: P["r_d"]}).subs(sub)
        else:
            if omega is not None:
                sub[P["omega"]] = sp.nsimplify(check_parameter("omega", omega))
            S1, C1, S2, C2 = d.trig
            rep = {sp.sin(l1): S1, sp.sin(l2): S2, sp.cos(l1): C1, sp.cos(l2): C2}
            J = d.J.xreplace(rep).subs(sub)
        poly = sp.Poly(sp.simplify(sp.expand((s * sp.eye(3) - J).det())), s)
        return sp.Poly([sp.simplify(c) for c in poly.all_coeffs()], s)

    def routh_hurwitz(self) -> RouthHurwitz:
        """Routh-Hurwitz conditions of the characteristic cubic, symbolically.

        For ``s^3 + a2 s^2 + a1 s + a0`` all roots have negative real parts iff ``a2 > 0``,
        ``a0 > 0`` and ``a2 a1 > a0``. At straight flight (``omega = 0``, equilibrium
        ``[0, 0, r_d]``) the conditions are polynomials in the gains, and the stable gain region
        is derived by SymPy (case split on the sign of ``k_attacker``, each condition solved
        for ``k_target``).

        Returns
        -------
        RouthHurwitz
        """
        import sympy as sp

        d = self._d
        a2, a1, a0 = d.char_trig.all_coeffs()[1:]
        general = (a2 > 0, a0 > 0, sp.simplify(a2 * a1 - a0) > 0)
        l1, l2, rho = d.x
        P = d.params
        J0 = d.J.subs({l1: 0, l2: 0, rho: P["r_d"], P["omega"]: 0})
        cp = sp.Poly(sp.expand((d.s * sp.eye(3) - J0).det()), d.s)
        b2, b1, b0 = (sp.factor(c) for c in cp.all_coeffs()[1:])
        pos = {P["v"], P["r_d"]}

        def strip(e):
            e = sp.factor(e)
            keep = [f for f in sp.Mul.make_args(e) if not (f.free_symbols <= pos and f.is_positive)]
            return sp.factor(sp.Mul(*keep))

        straight = tuple(strip(e) for e in (b2, b0, sp.expand(b2 * b1 - b0)))
        region = _gain_region(straight, P["k_target"], P["k_attacker"])
        return RouthHurwitz(
            coefficients=(a2, a1, a0),
            conditions=general,
            straight_coefficients=(b2, b1, b0),
            straight_conditions=tuple(e > 0 for e in straight),
            straight_region=region,
        )

    # -- control systems ---------------------------------------------------------------------
    def linearize(self, *, v: float, r_d: float, omega: float):
        """Linearization at the nominal equilibrium as a ``control.StateSpace`` (Eq. 17).

        ``A`` is the CasADi Jacobian at the equilibrium, ``B = df/domega`` (input: the
        predecessor's turn rate, rad/s), ``C = I``, ``D = 0``.

        Parameters
        ----------
        v, r_d, omega : float
            Speed (m/s), separation (m), predecessor's turn rate (rad/s).

        Returns
        -------
        control.StateSpace
        """
        import control

        eq = self.equilibrium(v=v, r_d=r_d, omega=omega)
        p = np.array([v, r_d, omega, self.k_target, self.k_attacker], dtype=float)
        B = np.asarray(self._casadi_dfdomega(eq.state, p)).reshape(3, 1)
        return control.StateSpace(eq.A, B, np.eye(3), np.zeros((3, 1)), states=list(STATE_NAMES),
                                  inputs=["omega"], outputs=list(STATE_NAMES), name=f"{self.name}_linearized",
                                  remove_useless_states=False)

    def nonlinear_system(self, *, v: float, r_d: float, omega: float | None = None):
        """The relative dynamics as a ``control.NonlinearIOSystem`` with exact linearization.

        Input ``omega`` (predecessor's turn rate, rad/s), states and outputs
        ``lambda_prev, lambda_k, rho``. ``linearize(x0, u0)`` returns the CasADi Jacobians
        (not finite differences).

        Parameters
        ----------
        v : float
            Speed (m/s).
        r_d : float
            Separation (m).
        omega : float, optional
            Nominal turn rate (rad/s), stored as ``sys.nominal_omega`` (and the nominal
            equilibrium as ``sys.nominal_equilibrium`` when it exists).

        Returns
        -------
        control.NonlinearIOSystem
        """
        v = check_parameter("v", v)
        r_d = check_parameter("r_d", r_d)
        if omega is not None:
            omega = check_parameter("omega", omega)
        f, J, dfdw = self.casadi_rhs, self.casadi_jacobian, self._casadi_dfdomega
        kt, ka = self.k_target, self.k_attacker

        def pvec(u):
            return np.array([v, r_d, float(np.asarray(u).reshape(-1)[0]), kt, ka])

        def updfcn(t, x, u, params=None):
            return np.asarray(f(np.asarray(x, dtype=float), pvec(u))).ravel()

        def jacfcn(x, u):
            p = pvec(u)
            return np.asarray(J(x, p)), np.asarray(dfdw(x, p)).reshape(3, 1)

        cls = _exact_system_class()
        sys = cls(updfcn, jacfcn, inputs=["omega"], outputs=list(STATE_NAMES), states=list(STATE_NAMES),
                  name=self.name)
        sys.nominal_omega = omega
        sys.nominal_equilibrium = None
        if omega is not None:
            try:
                sys.nominal_equilibrium = self.equilibrium(v=v, r_d=r_d, omega=omega)
            except ValueError:
                pass
        return sys


def _gain_region(conditions, kt, ka):
    """Stable region ``And(c > 0 for c in conditions)`` as a condition on the gains.

    Case split on the sign of ``ka``; in each case every condition is solved for ``kt`` with
    :func:`sympy.solve_univariate_inequality`; an empty ``kt`` interval removes the case.
    Returns the unsimplified conjunction when SymPy cannot reduce it.
    """
    import sympy as sp

    pieces = []
    try:
        for sign in ("positive", "negative"):
            k = sp.Symbol("k_a_case", **{sign: True})
            lower, upper, ka_conds = _kt_bounds(conditions, kt, ka, k)
            ka_set = sp.Interval.open(0, sp.oo) if sign == "positive" else sp.Interval.open(-sp.oo, 0)
            for s_ in ka_conds:
                ka_set = ka_set.intersect(s_)
            for lo in lower:
                for hi in upper:
                    ka_set = ka_set.intersect(
                        sp.solve_univariate_inequality((hi - lo).subs(k, ka) > 0, ka, relational=False))
            if ka_set is sp.S.EmptySet:
                continue
            lower = _prune_bounds(lower, lambda o, b: o - b, ka_set, k, ka)
            upper = _prune_bounds(upper, lambda o, b: b - o, ka_set, k, ka)
            rel = [ka_set.as_relational(ka)]
            rel += [kt > lo.subs(k, ka) for lo in lower] + [kt < hi.subs(k, ka) for hi in upper]
            pieces.append(sp.And(*rel))
        return sp.simplify(sp.Or(*pieces))
    except (NotImplementedError, TypeError, ValueError):
        return sp.And(*(c > 0 for c in conditions))


def _kt_bounds(conditions, kt, ka, k):
    """Each condition ``c > 0`` solved for ``kt``, with ``ka`` replaced by the signed symbol ``k``.

    Returns ``(lower, upper, ka_conds)``: the lower and upper bounds on ``kt`` (expressions in
    ``k``) and the sets of ``ka`` allowed by the conditions free of ``kt``. Raises
    ``NotImplementedError`` where a condition is not linear in ``kt`` with a coefficient of known
    sign.
    """
    import sympy as sp

    lower, upper, ka_conds = [], [], []
    for c in conditions:
        e = sp.factor(c.subs(ka, k))
        if not e.has(kt):
            ka_conds.append(sp.solve_univariate_inequality(e.subs(k, ka) > 0, ka, relational=False))
            continue
        if sp.Poly(e, kt).degree() != 1:
            raise NotImplementedError
        cf, c0 = sp.Poly(e, kt).all_coeffs()
        bound = sp.simplify(-c0 / cf)
        if cf.is_positive:
            lower.append(bound)
        elif cf.is_negative:
            upper.append(bound)
        else:
            raise NotImplementedError
    return lower, upper, ka_conds


def _prune_bounds(bounds, tighter, ka_set, k, ka):
    """``bounds`` without those that another bound dominates everywhere on ``ka_set``.

    ``tighter(o, b) >= 0`` says that bound ``o`` is at least as tight as ``b``.
    """
    import sympy as sp

    kept = list(bounds)
    for b in bounds:
        for o in kept:
            if o is b:
                continue
            dom = sp.solve_univariate_inequality(tighter(o, b).subs(k, ka) >= 0, ka, relational=False)
            if ka_set.is_subset(dom):
                kept.remove(b)
                break
    return kept
