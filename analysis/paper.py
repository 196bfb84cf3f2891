"""The paper's stability equations as printed (Eq. 17-19), and their check against ours.

This is the ONE place where equations are typed from the paper: they are what is under test.
Everything they are compared with is derived by :mod:`analysis.relative` from the single model
definition of :mod:`analysis.models`.

Findings (computed by :func:`check_paper_equations`; see its ``statements``):

* The paper's equilibrium ``[lambda_eq, -lambda_eq, r_d]`` (Eq. 16) exists for a turning
  platoon only when ``K_A - K_T = 2`` (sine law, either velocity law); the paper's gains 2, 4
  satisfy it, with ``sin lambda_eq = omega r_d / (2 v)``. It does not exist for the small-angle
  law (Eq. 8) when ``omega != 0``: there the equilibrium is slightly asymmetric and
  ``rho != r_d``.
* ``lambda_eq`` is not free: ``lambda_eq = 15 deg`` means ``omega = 2 v sin(15 deg) / r_d``
  (17.8 deg/s at 30 m/s, 50 m).
* Eq. 19 is ``det(A - sI)`` (leading ``-s^3``), i.e. ``-det(sI - A)``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "paper_A",
    "paper_A_alpha_beta",
    "paper_characteristic_polynomial",
    "paper_eigenvalues",
    "check_paper_equations",
    "PaperCheck",
    "EquationCheck",
]

#: Paper's gains (Eq. 15) and evaluation point (Sec. 3.2).
K_T, K_A = 2, 4
V_D, R_D, LAMBDA_EQ_DEG = 30.0, 50.0, 15.0


def _symbols():
    import sympy as sp

    v_d, r_d = sp.symbols("v r_d", positive=True)
    lam = sp.Symbol("lambda_eq", real=True)
    alpha, beta = sp.symbols("alpha beta", real=True)
    s = sp.Symbol("s")
    return v_d, r_d, lam, alpha, beta, s


def paper_A():
    """Eq. 17 as printed: the system matrix at ``[lambda_eq, -lambda_eq, r_d]``.

    Returns
    -------
    sympy.Matrix, shape (3, 3)
        In the symbols ``v`` (v_d, m/s), ``r_d`` (m), ``lambda_eq`` (rad).
    """
    import sympy as sp

    v, r, lam, *_ = _symbols()
    c, s_ = sp.cos(lam), sp.sin(lam)
    return sp.Matrix([
        [-v / r * c, v / r * c, v / r**2 * s_],
        [-3 * v / r * c, -3 * v / r * c, v / r**2 * s_],
        [-v * s_, -v * s_, -v / r * c],
    ])


def paper_A_alpha_beta():
    """Eq. 18 as printed: Eq. 17 with ``alpha = v_d cos lambda_eq``, ``beta = v_d sin lambda_eq``.

    Returns
    -------
    sympy.Matrix, shape (3, 3)
        In ``alpha`` (m/s), ``beta`` (m/s), ``r_d`` (m).
    """
    import sympy as sp

    _, r, _, a, b, _ = _symbols()
    return sp.Matrix([
        [-a / r, a / r, b / r**2],
        [-3 * a / r, -3 * a / r, b / r**2],
        [-b, -b, -a / r],
    ])


def paper_characteristic_polynomial():
    """Eq. 19 as printed: ``f(s) = det(A - sI)`` in ``alpha, beta, r_d``.

    Returns
    -------
    sympy.Expr
    """
    _, r, _, a, b, s = _symbols()
    return -s**3 - 5 * a / r * s**2 - 2 * (5 * a**2 + b**2) / r**2 * s - 2 * a * (3 * a**2 + b**2) / r**3


def paper_eigenvalues(v=V_D, r_d=R_D, lambda_eq_deg=LAMBDA_EQ_DEG):
    """Roots of Eq. 19 at the paper's evaluation point (Sec. 3.2).

    Parameters
    ----------
    v : float
        Desired speed ``v_d`` (m/s).
    r_d : float
        Desired separation (m).
    lambda_eq_deg : float
        Equilibrium relative heading (deg, at the edge).

    Returns
    -------
    numpy.ndarray, shape (3,), complex
        Eigenvalues (1/s), sorted by real part descending.
    """
    for name, val in (("v", v), ("r_d", r_d), ("lambda_eq_deg", lambda_eq_deg)):
        if isinstance(val, bool) or not isinstance(val, (int, float, np.integer, np.floating)) or not np.isfinite(val):
            raise ValueError(f"{name} must be a finite real number, got {val!r}")
    if v <= 0 or r_d <= 0:
        raise ValueError(f"v and r_d must be > 0, got v={v}, r_d={r_d}")
    import sympy as sp

    _, r, _, a, b, s = _symbols()
    lam = np.deg2rad(lambda_eq_deg)
    f = paper_characteristic_polynomial().subs({a: v * np.cos(lam), b: v * np.sin(lam), r: r_d})
    c = [float(x) for x in sp.Poly(sp.expand(f), s).all_coeffs()]
    e = np.roots(c).astype(complex)
    return e[np.argsort(-e.real, kind="stable")]


@dataclass(frozen=True)
class EquationCheck:
    """Comparison of one printed equation with the toolkit's derivation.

    Attributes
    ----------
    equation : str
        ``"17"``, ``"18"`` or ``"19"``.
    matches : bool
        True when ``sympy.simplify(paper - ours) == 0`` under the stated conditions.
    conditions : str
        Under which conditions the comparison is made.
    difference : str
        The simplified difference (``"0"`` when it matches).
    statement : str
        Where the equation holds and where it does not.
    """

    equation: str
    matches: bool
    conditions: str
    difference: str
    statement: str


@dataclass(frozen=True)
class PaperCheck:
    """Result of :func:`check_paper_equations`.

    Attributes
    ----------
    equations : dict of str to EquationCheck
        Keys ``"17"``, ``"18"``, ``"19"``.
    symmetric_equilibrium_condition : str
        Condition on the gains for ``[l_eq, -l_eq, r_d]`` to be an equilibrium when turning.
    omega_for_lambda_eq : float
        Turn rate (rad/s) that the paper's ``lambda_eq`` implies at its ``v_d, r_d``.
    eigenvalues : numpy.ndarray, complex
        Roots of Eq. 19 at ``v_d = 30 m/s, r_d = 50 m, lambda_eq = 15 deg`` (1/s).
    eigenvalues_toolkit : numpy.ndarray, complex
        Eigenvalues of the toolkit's Jacobian at the nominal equilibrium for that omega (1/s).
    all_negative : bool
        The paper's Sec. 3.2 claim: every eigenvalue has a negative real part.
    sign_convention : str
        What Eq. 19 is relative to ``det(sI - A)``.
    statements : list of str
        Textual findings.
    """

    equations: dict
    symmetric_equilibrium_condition: str
    omega_for_lambda_eq: float
    eigenvalues: np.ndarray
    eigenvalues_toolkit: np.ndarray
    all_negative: bool
    sign_convention: str
    statements: list = field(default_factory=list)

    @property
    def all_match(self) -> bool:
        """True when Eq. 17, 18 and 19 all equal the toolkit's derivation."""
        return all(e.matches for e in self.equations.values())

    def to_dict(self) -> dict:
        """JSON-friendly form."""
        return {
            "equations": {k: vars(e).copy() for k, e in self.equations.items()},
            "symmetric_equilibrium_condition": self.symmetric_equilibrium_condition,
            "omega_for_lambda_eq": self.omega_for_lambda_eq,
            "omega_for_lambda_eq_deg_s": float(np.rad2deg(self.omega_for_lambda_eq)),
            "eigenvalues": [[float(e.real), float(e.imag)] for e in self.eigenvalues],
            "eigenvalues_toolkit": [[float(e.real), float(e.imag)] for e in self.eigenvalues_toolkit],
            "all_negative": bool(self.all_negative),
            "sign_convention": self.sign_convention,
            "statements": list(self.statements),
            "all_match": self.all_match,
        }


def _symmetric_condition():
    """Gain condition for u = 1 to be an equilibrium separation with w != 0 (sine laws)."""
    import sympy as sp

    from analysis.relative import RelativeModel

    conds = []
    for vel in ("downstream", "upstream"):
        m = RelativeModel(lateral="sine", velocity=vel)
        poly = m.equilibrium_polynomial()
        d = m._d
        at1 = sp.factor(poly.as_expr().subs(d.u, 1))
        factors = [f for f in sp.Mul.make_args(at1) if f.has(d.params["k_target"]) or f.has(d.params["k_attacker"])]
        conds.append(sp.Eq(sp.Mul(*factors), 0))
    return conds


def check_paper_equations(v=V_D, r_d=R_D, lambda_eq_deg=LAMBDA_EQ_DEG) -> PaperCheck:
    """Compare Eq. 17, 18 and 19 with the toolkit's own derivation.

    The toolkit's Jacobian of the sine/downstream model (gains 2, 4) is evaluated at
    ``[lambda_eq, -lambda_eq, r_d]`` with ``omega = 2 v sin(lambda_eq) / r_d`` (the turn rate
    that makes this an equilibrium); each printed equation is compared with ``sympy.simplify``
    of the difference. Eigenvalues are computed at the paper's evaluation point.

    Parameters
    ----------
    v : float
        ``v_d`` (m/s) for the numerical part.
    r_d : float
        ``r_d`` (m) for the numerical part.
    lambda_eq_deg : float
        ``lambda_eq`` (deg) for the numerical part.

    Returns
    -------
    PaperCheck
    """
    import sympy as sp

    from analysis.relative import RelativeModel

    eig_paper = paper_eigenvalues(v, r_d, lambda_eq_deg)
    m = RelativeModel(k_target=K_T, k_attacker=K_A, lateral="sine", velocity="downstream")
    x, P, f = m.sympy_rhs()
    J = m.sympy_jacobian()
    vs, rs, lam, a, b, s = _symbols()
    at = {x[0]: lam, x[1]: -lam, x[2]: rs, P["omega"]: 2 * vs * sp.sin(lam) / rs,
          P["k_target"]: K_T, P["k_attacker"]: K_A, P["v"]: vs, P["r_d"]: rs}
    ours = sp.simplify(J.subs(at))
    residual = sp.simplify(f.subs(at))
    cond = ("sine lateral law (Eq. 10), downstream velocity law (Eq. 11), K_T = 2, K_A = 4, "
            "state [lambda_eq, -lambda_eq, r_d], omega = 2 v sin(lambda_eq) / r_d")
    statements = []
    eqs = {}

    d17 = sp.simplify(paper_A() - ours)
    eqs["17"] = EquationCheck(
        "17", d17 == sp.zeros(3, 3), cond, str(d17),
        "Eq. 17 equals the Jacobian of Eq. 15 at [lambda_eq, -lambda_eq, r_d]; it applies only where "
        "that point is an equilibrium: sine law with K_A - K_T = 2 and sin(lambda_eq) = omega r_d / (2 v). "
        f"f there simplifies to {list(residual)} (must be [0, 0, 0]). For other gains or the small-angle "
        "law the equilibrium is elsewhere (rho != r_d, |lambda_prev| != |lambda_k|) and Eq. 17 does not apply.",
    )
    to_ab = {a: vs * sp.cos(lam), b: vs * sp.sin(lam)}
    d18 = sp.simplify(paper_A_alpha_beta().subs(to_ab) - ours)
    eqs["18"] = EquationCheck(
        "18", d18 == sp.zeros(3, 3), cond + "; alpha = v cos(lambda_eq), beta = v sin(lambda_eq)", str(d18),
        "Eq. 18 is Eq. 17 rewritten with alpha, beta; it holds exactly where Eq. 17 does.",
    )
    ours_det = sp.expand((ours - s * sp.eye(3)).det())
    d19 = sp.simplify(sp.expand(paper_characteristic_polynomial().subs(to_ab)) - ours_det)
    d19_other = sp.simplify(sp.expand(paper_characteristic_polynomial().subs(to_ab)) - sp.expand((s * sp.eye(3) - ours).det()))
    sign = ("det(A - sI) = -det(sI - A): Eq. 19 matches det(A - sI) of the toolkit's A"
            if d19 == 0 else "Eq. 19 does not equal det(A - sI) of the toolkit's A")
    if d19 != 0 and d19_other == 0:
        sign = "Eq. 19 equals det(sI - A), not det(A - sI) as the paper states"
    eqs["19"] = EquationCheck(
        "19", d19 == 0, cond + "; f(s) = det(A - sI)", str(d19),
        f"Eq. 19 is the characteristic polynomial of Eq. 18 ({sign}); it has the same domain of validity as Eq. 17.",
    )
    sym = _symmetric_condition()
    sym_text = " and ".join(f"{c.lhs} = 0" for c in sym[:1]) + " (the same for both velocity laws)"
    omega_leq = 2 * v * np.sin(np.deg2rad(lambda_eq_deg)) / r_d
    eq_t = m.equilibrium(v=v, r_d=r_d, omega=omega_leq)
    eig_t = eq_t.eigenvalues
    all_neg = bool(np.all(eig_paper.real < 0))
    statements += [
        f"The symmetric equilibrium [lambda_eq, -lambda_eq, r_d] exists for omega != 0 only if {sym_text}, "
        "i.e. K_A - K_T = 2 (true for the paper's K_T = 2, K_A = 4); then sin(lambda_eq) = omega r_d / (2 v).",
        "For the small-angle law (Eq. 8) and omega != 0 there is no symmetric equilibrium at rho = r_d.",
        f"lambda_eq = {lambda_eq_deg:g} deg at v = {v:g} m/s, r_d = {r_d:g} m means omega = 2 v sin(lambda_eq) / r_d "
        f"= {omega_leq:.6g} rad/s = {np.rad2deg(omega_leq):.4g} deg/s; Fig. 11's omega = 3 deg/s gives "
        f"lambda_eq = {np.rad2deg(np.arcsin(np.deg2rad(3.0) * 50.0 / 60.0)):.4f} deg.",
        f"Eq. 19 sign convention: {sign}.",
        f"Eigenvalues of Eq. 19 at v = {v:g} m/s, r_d = {r_d:g} m, lambda_eq = {lambda_eq_deg:g} deg: "
        + ", ".join(f"{e.real:.6g}{e.imag:+.6g}j" for e in eig_paper)
        + (" - all real parts negative (the paper's claim holds)." if all_neg else " - NOT all negative."),
        "The toolkit's eigenvalues at its own nominal equilibrium for that omega: "
        + ", ".join(f"{e.real:.6g}{e.imag:+.6g}j" for e in eig_t) + ".",
    ]
    return PaperCheck(
        equations=eqs,
        symmetric_equilibrium_condition=sym_text,
        omega_for_lambda_eq=float(omega_leq),
        eigenvalues=eig_paper,
        eigenvalues_toolkit=eig_t,
        all_negative=all_neg,
        sign_convention=sign,
        statements=statements,
    )
