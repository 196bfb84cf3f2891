"""The symbolic models of the toolkit, written once (SPEC sections 1-5).

Every equation of the paper that the toolkit computes with lives in this module, as a plain
Python function of an *operator namespace* (``ops``) and symbols. The same function builds a
SymPy expression (derivations, closed forms) and a CasADi ``SX`` expression (numbers, code
generation), so the two can never drift apart. The content of this file (and of
:mod:`analysis.export`) is hashed into the key of the generated-function cache: editing a model
here invalidates every generated artifact built from it.

Conventions
-----------
* Inertial agent state ``x = [px, py, pz, psi]`` (m, m, m, rad), ``psi`` from +x,
  counter-clockwise. Inputs ``u = [v, omega]`` (m/s, rad/s). Eq. 4.
* Relative-frame state ``[lambda_prev, lambda_k, rho]`` (rad, rad, m), Eq. 14-15.
* Relative-model parameters ``p = [v, r_d, omega, k_target, k_attacker]``
  (m/s, m, rad/s, -, -): ``v`` is the speed set from outside the pair (the predecessor's under
  the downstream law, the follower's under the upstream law; the two are equal at
  ``rho = r_d``), ``omega`` is the predecessor's turn rate.

Each entry of :data:`MODELS` is a :class:`ModelDef`: input names and sizes, output names and a
body ``body(ops, *inputs) -> list of outputs`` where every input and output is a list of scalar
expressions.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

__all__ = [
    "ModelDef",
    "MODELS",
    "LATERAL_LAWS",
    "VELOCITY_LAWS",
    "RELATIVE_PARAMETERS",
    "relative_name",
    "sympy_ops",
    "casadi_ops",
    "build_sympy",
    "build_casadi",
]

#: Lateral acceleration laws: ``"sine"`` (Eq. 10, Erekson & Sharma 2016) and
#: ``"small_angle"`` (Eq. 8, Ratnoo et al. 2015).
LATERAL_LAWS = ("sine", "small_angle")
#: Velocity laws: ``"downstream"`` (Eq. 11, the paper's) and ``"upstream"`` (Eq. 9, Erekson 2016).
VELOCITY_LAWS = ("downstream", "upstream")
#: Names of the relative-model parameters, in the order of the ``p`` input.
RELATIVE_PARAMETERS = ("v", "r_d", "omega", "k_target", "k_attacker")


class _Ops:
    """Operator namespace: the elementary functions a model body may use."""

    def __init__(self, name, sin, cos, atan2, sqrt, fmin, fabs, if_else):
        self.name = name
        self.sin = sin
        self.cos = cos
        self.atan2 = atan2
        self.sqrt = sqrt
        self.fmin = fmin
        self.fabs = fabs
        #: ``if_else(condition, a, b)``: ``a`` where the condition holds, else ``b``.
        self.if_else = if_else

    def wrap(self, a):
        """Angle wrapped to (-pi, pi] as ``atan2(sin a, cos a)`` (rad)."""
        return self.atan2(self.sin(a), self.cos(a))


def sympy_ops() -> _Ops:
    """Operator namespace building SymPy expressions."""
    import sympy as sp

    return _Ops("sympy", sp.sin, sp.cos, sp.atan2, sp.sqrt, sp.Min, sp.Abs,
                lambda c, a, b: sp.Piecewise((a, c), (b, True)))


def casadi_ops() -> _Ops:
    """Operator namespace building CasADi expressions."""
    import casadi as ca

    return _Ops("casadi", ca.sin, ca.cos, ca.atan2, ca.sqrt, ca.fmin, ca.fabs, ca.if_else)


@dataclass(frozen=True)
class ModelDef:
    """One model: named vector inputs and outputs and the body that computes the outputs.

    Attributes
    ----------
    name : str
        Function name used everywhere (``motion``, ``radar``, ...).
    inputs : tuple of (str, int)
        Input names and sizes, in call order.
    outputs : tuple of (str, int)
        Output names and sizes.
    body : callable
        ``body(ops, *inputs) -> list of outputs``, each a list of scalar expressions.
    doc : str
        One line saying what it is, with the paper's equation number.
    wrt : tuple of str
        Inputs the ``<name>_jacobian`` function differentiates the first output by; empty (the
        default) means every input whose name starts with ``x``.
    """

    name: str
    inputs: tuple
    outputs: tuple
    body: Callable
    doc: str
    wrt: tuple = ()

    def jacobian_inputs(self) -> list:
        """Indices of the inputs of ``<name>_jacobian`` (see ``wrt``), in input order."""
        names = self.wrt or tuple(n for n, _ in self.inputs if n.startswith("x"))
        return [i for i, (n, _) in enumerate(self.inputs) if n in names]


# ---------------------------------------------------------------------------------------------
# Inertial kinematics and measurements (Eq. 4-7)
# ---------------------------------------------------------------------------------------------


def _motion(ops, x, u):
    # Eq. 4 without its noise: the noise enters the EKF through Q.
    _, _, _, psi = x
    v, omega = u
    return [[v * ops.cos(psi), v * ops.sin(psi), 0 * v, omega]]


#: Below this |omega h| (rad) the arc functions S(a) = sin(a)/a and C(a) = (1 - cos a)/a are
#: evaluated by their Taylor series (next term below 1e-17 relative), above it in closed form
#: (cancellation error below 1e-14): no loss of precision as omega -> 0.
ARC_TAYLOR_BELOW = 0.1

#: Gauss-Legendre nodes and weights on [0, 1] (8 points: exact for polynomials of degree 15;
#: below 1e-10 relative error for |omega h| <= 3 rad) of the process-noise integrals along the
#: exact arc.
_GL_NODES = (0.019855071751231912, 0.10166676129318664, 0.2372337950418355, 0.4082826787521751,
             0.5917173212478248, 0.7627662049581645, 0.8983332387068134, 0.9801449282487681)
_GL_WEIGHTS = (0.05061426814518853, 0.11119051722668721, 0.15685332293894344, 0.18134189168918083,
               0.18134189168918083, 0.15685332293894344, 0.11119051722668721, 0.05061426814518853)


def _divide(x, k):
    return x / k


def _times_reciprocal(x, k):
    return x * (1.0 / k)


def _arc(ops, a, fast=False):
    """``S(a) = sin(a)/a`` and ``C(a) = (1 - cos a)/a``, Taylor series below |a| < 0.1.

    ``fast``: the series' divisions by constants as products with their rounded reciprocals
    (the same values to rounding of the series' small corrections), and below the switch the
    closed form, computed and discarded, at ``2**-30`` instead of 1, where ``sin`` and ``cos``
    return at once (the same values: that branch is not selected).
    """
    d = _times_reciprocal if fast else _divide
    a2 = a * a
    s_series = 1 - d(a2, 6) * (1 - d(a2, 20) * (1 - d(a2, 42) * (1 - d(a2, 72))))
    c_series = d(a, 2) * (1 - d(a2, 12) * (1 - d(a2, 30) * (1 - d(a2, 56) * (1 - d(a2, 90)))))
    small = ops.fabs(a) < ARC_TAYLOR_BELOW
    # The closed form never divides by a small a.
    safe = ops.if_else(small, (2.0**-30 if fast else 1) + 0 * a, a)
    return (ops.if_else(small, s_series, ops.sin(safe) / safe),
            ops.if_else(small, c_series, (1 - ops.cos(safe)) / safe))


def _displacement(ops, psi, v, omega, t, cs=None, fast=False):
    """Displacement ``[dx, dy]`` along Eq. 4 over ``t`` for constant ``v``, ``omega``.

    ``[dx, dy] = v t R(psi) [S(a), C(a)]`` with ``a = omega t``: the exact arc. ``cs``:
    ``(cos psi, sin psi)`` if already built; ``fast``: see :func:`_arc`.
    """
    S, C = _arc(ops, omega * t, fast)
    c, s = (ops.cos(psi), ops.sin(psi)) if cs is None else cs
    return v * t * (c * S - s * C), v * t * (s * S + c * C)


def _motion_exact(ops, x, u, h, q):
    # Eq. 4 integrated in closed form over a substep h for constant (v, omega), and the
    # discretized process noise Q_d = int_0^h Phi(h, s) G(s) diag(q) G(s)^T Phi(h, s)^T ds along
    # the exact arc (8-point Gauss-Legendre in s; G = df/du, the noise enters added to u).
    return _exact_substep(ops, x, u, h, q, with_qd=True, fast=False)


def _motion_exact_invariant(ops, x, u, h, q):
    # motion_exact's x_next and qd_invariant alone (the invariant kind's prediction, the hot
    # path of a fleet), with the same expressions. Cheaper only where the values cannot change:
    # no qd; the nodes' series with reciprocals and their unused closed form at a tiny
    # placeholder (_arc, fast). Not by angle addition of the heading at the nodes (two trig
    # calls fewer each): that moves the small q_v terms by an ulp, which flips the rounding of
    # their sums with the large q_omega |p|^2 terms now and then, and the push-forward to state
    # coordinates (T Q T^T) amplifies such a flip by |p|^2 (measured: 1e-11 relative on a run's
    # variance sums).
    return _exact_substep(ops, x, u, h, q, with_qd=False, fast=True)


def _exact_substep(ops, x, u, h, q, with_qd, fast):
    """``[x_next, qd, qd_invariant]`` (``with_qd``) or ``[x_next, qd_invariant]`` of a substep.

    ``fast``: the quadrature nodes' arcs by :func:`_arc`'s ``fast`` form.
    """
    px, py, pz, psi = x
    v, omega = u
    (h,) = h
    q_v, q_omega = q
    cs = (ops.cos(psi), ops.sin(psi))
    dx, dy = _displacement(ops, psi, v, omega, h, cs)
    x_next = [px + dx, py + dy, pz, psi + omega * h]
    qd = [0 * h] * 16
    qi = [0 * h] * 16
    for node, weight in zip(_GL_NODES, _GL_WEIGHTS):
        s = node * h
        sx, sy = _displacement(ops, psi, v, omega, s, cs, fast)
        psi_s = psi + omega * s
        # Columns of Phi(h, s) G(s): the speed noise moves along the heading at s; a turn-rate
        # impulse at s rotates the rest of the arc, x(h) - x(s), about x(s) (d/dpsi of
        # R(psi) d is J R(psi) d), and turns the heading.
        g_v = [ops.cos(psi_s), ops.sin(psi_s), 0, 0]
        g_w = [-(dy - sy), dx - sx, 0, 1]
        # Right-invariant error (X = exp(delta) X_hat on SE(2)): delta' = Ad_{X_hat} n, n the
        # body-frame noise twist (zeta_omega, [zeta_v, 0]); Ad(w, v) = (w, R v - w J p).
        i_w = [py + sy, -(px + sx), 0, 1]
        for r in range(4):
            for c in range(4):
                if with_qd:
                    qd[4 * r + c] = qd[4 * r + c] + weight * h * (
                        q_v * g_v[r] * g_v[c] + q_omega * g_w[r] * g_w[c])
                qi[4 * r + c] = qi[4 * r + c] + weight * h * (
                    q_v * g_v[r] * g_v[c] + q_omega * i_w[r] * i_w[c])
    return [x_next, qd, qi] if with_qd else [x_next, qi]


def _se2_retract(ops, x, d):
    # X <- exp(d) X on SE(2) x altitude: d = [dp_x, dp_y, dz, dtheta] (m, m, m, rad) in the
    # right-invariant error coordinates; p <- R(dtheta) p + V(dtheta) dp, psi <- psi + dtheta.
    px, py, pz, psi = x
    ex, ey, ez, eth = d
    S, C = _arc(ops, eth)
    c, s = ops.cos(eth), ops.sin(eth)
    return [[c * px - s * py + S * ex - C * ey, s * px + c * py + C * ex + S * ey, pz + ez, psi + eth]]


def _gps(ops, x):
    # Eq. 5: leader-only absolute fix of px, py, psi.
    return [[x[0], x[1], x[3]]]


def _altimeter(ops, x, c):
    # Eq. 6, the paper's sign kept: static pressure = rho_air * g * pz (Pa).
    rho_air, g = c
    return [[rho_air * g * x[2]]]


def _radar(ops, xi, xj):
    # Eq. 7 from agent ki (observer) to kj (observed); atan2 keeps the quadrant (SPEC 2).
    dx = xj[0] - xi[0]
    dy = xj[1] - xi[1]
    dz = xj[2] - xi[2]
    horizontal = ops.sqrt(dx**2 + dy**2)
    rng = ops.sqrt(dx**2 + dy**2 + dz**2)
    azimuth = ops.atan2(dy, dx) - xi[3]
    elevation = ops.atan2(dz, horizontal)
    return [[rng, azimuth, elevation]]


def _radar2d(ops, xi, xj):
    # Range and azimuth only, for planar data sets such as MR.CLAM (SPEC 8).
    dx = xj[0] - xi[0]
    dy = xj[1] - xi[1]
    return [[ops.sqrt(dx**2 + dy**2), ops.atan2(dy, dx) - xi[3]]]


# ---------------------------------------------------------------------------------------------
# Guidance (Eq. 8-13, Algorithm 1)
# ---------------------------------------------------------------------------------------------


def _lateral_term(ops, law, lam_prev, lam_k, k_target, k_attacker):
    if law == "sine":
        return k_target * ops.sin(lam_prev) + k_attacker * ops.sin(lam_k)
    return k_target * lam_prev + k_attacker * lam_k


def _line_of_sight(ops, x_prev, x_k):
    dx = x_prev[0] - x_k[0]
    dy = x_prev[1] - x_k[1]
    dz = x_prev[2] - x_k[2]
    r_los = ops.sqrt(dx**2 + dy**2 + dz**2)
    psi_los = ops.atan2(dy, dx)
    lam_prev = ops.wrap(x_prev[3] - psi_los)
    lam_k = ops.wrap(x_k[3] - psi_los)
    return r_los, lam_prev, lam_k


def _make_guidance(law):
    def body(ops, x_prev, x_k, v_prev, p):
        # Algorithm 1 lines 10-21 for one follower, downstream speed (Eq. 11) with v_max.
        r_d, k_target, k_attacker, v_max = p
        r_los, lam_prev, lam_k = _line_of_sight(ops, x_prev, x_k)
        v = ops.fmin(v_prev[0] * r_los / r_d, v_max)
        # Eq. 13 written as -(v / r)(...) so that v -> 0 is not a division by zero (SPEC 4).
        omega = -(v / r_los) * _lateral_term(ops, law, lam_prev, lam_k, k_target, k_attacker)
        return [[v, omega], [r_los, lam_prev, lam_k]]

    return body


def _make_turn_rate(law):
    def body(ops, x_prev, x_k, v_k, gains):
        # Eq. 8 or 10 with Eq. 13, for a follower whose speed v_k is known (either velocity law).
        k_target, k_attacker = gains
        r_los, lam_prev, lam_k = _line_of_sight(ops, x_prev, x_k)
        omega = -(v_k[0] / r_los) * _lateral_term(ops, law, lam_prev, lam_k, k_target, k_attacker)
        return [[omega]]

    return body


def _speed_upstream(ops, x_prev, x_k, v_k, p):
    # Eq. 9: the predecessor's speed is set by its follower, v_prev = v_k r_d / r_LoS, capped.
    r_d, v_max = p
    r_los, _, _ = _line_of_sight(ops, x_prev, x_k)
    return [[ops.fmin(v_k[0] * r_d / r_los, v_max)]]


# ---------------------------------------------------------------------------------------------
# Relative-frame model (Eq. 14-15)
# ---------------------------------------------------------------------------------------------


def _make_relative(lateral, velocity):
    def body(ops, x, p):
        lam_prev, lam_k, rho = x
        v, r_d, omega, k_target, k_attacker = p
        if velocity == "downstream":
            v_prev, v_k = v, v * rho / r_d  # Eq. 11, unsaturated
        else:
            v_prev, v_k = v * r_d / rho, v  # Eq. 9
        omega_k = -(v_k / rho) * _lateral_term(ops, lateral, lam_prev, lam_k, k_target, k_attacker)
        closing = (v_prev * ops.sin(lam_prev) - v_k * ops.sin(lam_k)) / rho
        return [[omega - closing, omega_k - closing, v_prev * ops.cos(lam_prev) - v_k * ops.cos(lam_k)]]

    return body


def relative_name(lateral: str, velocity: str) -> str:
    """Name of the relative-frame model of a law variant, e.g. ``relative_sine_downstream``.

    Parameters
    ----------
    lateral : str
        One of :data:`LATERAL_LAWS`.
    velocity : str
        One of :data:`VELOCITY_LAWS`.

    Returns
    -------
    str
    """
    return f"relative_{lateral}_{velocity}"


def _registry() -> dict:
    models = {
        "motion": ModelDef(
            "motion", (("x", 4), ("u", 2)), (("xdot", 4),), _motion,
            "Inertial kinematics f(x, u) (Eq. 4): x = [px, py, pz, psi], u = [v, omega].",
        ),
        "motion_exact": ModelDef(
            "motion_exact", (("x", 4), ("u", 2), ("h", 1), ("q", 2)),
            (("x_next", 4), ("qd", 16), ("qd_invariant", 16)), _motion_exact,
            "Eq. 4 integrated exactly over h (s) for constant u = [v, omega]; qd: the "
            "discretized process noise (row-major 4x4) for q = [q_v (m^2/s), q_omega (rad^2/s)]; "
            "qd_invariant: the same in right-invariant SE(2) error coordinates.",
            wrt=("x", "u"),
        ),
        "motion_exact_invariant": ModelDef(
            "motion_exact_invariant", (("x", 4), ("u", 2), ("h", 1), ("q", 2)),
            (("x_next", 4), ("qd_invariant", 16)), _motion_exact_invariant,
            "motion_exact's x_next and qd_invariant alone (the right-invariant EKF's prediction; "
            "equal to motion_exact's to rounding, faster).",
        ),
        "se2_retract": ModelDef(
            "se2_retract", (("x", 4), ("d", 4)), (("x_new", 4),), _se2_retract,
            "Retraction X <- exp(d) X on SE(2) x altitude, d = [dp_x, dp_y, dz, dtheta] "
            "(right-invariant EKF); its Jacobian in d at 0 maps error to state coordinates.",
            wrt=("d",),
        ),
        "gps": ModelDef("gps", (("x", 4),), (("y", 3),), _gps, "GPS [px, py, psi] (Eq. 5)."),
        "altimeter": ModelDef(
            "altimeter", (("x", 4), ("c", 2)), (("y", 1),), _altimeter,
            "Altimeter static pressure rho_air g pz (Eq. 6); c = [rho_air (kg/m^3), g (m/s^2)].",
        ),
        "radar": ModelDef(
            "radar", (("x_i", 4), ("x_j", 4)), (("y", 3),), _radar,
            "Radar from agent i to agent j: [range, azimuth, elevation] (Eq. 7).",
        ),
        "radar2d": ModelDef(
            "radar2d", (("x_i", 4), ("x_j", 4)), (("y", 2),), _radar2d,
            "Planar range-bearing from agent i to agent j: [range, azimuth] (Eq. 7 without elevation).",
        ),
        "speed_upstream": ModelDef(
            "speed_upstream", (("x_prev", 4), ("x_k", 4), ("v_k", 1), ("p", 2)), (("v_prev", 1),),
            _speed_upstream,
            "Upstream velocity law (Eq. 9) v_prev = min(v_k r_d / r_LoS, v_max); p = [r_d, v_max].",
        ),
    }
    for law in LATERAL_LAWS:
        suffix = "" if law == "sine" else "_small_angle"
        eq = "10" if law == "sine" else "8"
        models["guidance" + suffix] = ModelDef(
            "guidance" + suffix,
            (("x_prev", 4), ("x_k", 4), ("v_prev", 1), ("p", 4)),
            (("u", 2), ("los", 3)),
            _make_guidance(law),
            f"Algorithm 1 lines 10-21 for one follower, lateral law Eq. {eq}, downstream speed "
            "Eq. 11: u = [v, omega], los = [r_LoS, lambda_prev, lambda_k]; "
            "p = [r_d, k_target, k_attacker, v_max].",
        )
        models["turn_rate" + suffix] = ModelDef(
            "turn_rate" + suffix,
            (("x_prev", 4), ("x_k", 4), ("v_k", 1), ("gains", 2)),
            (("omega", 1),),
            _make_turn_rate(law),
            f"Turn-rate command (Eq. {eq} with Eq. 13) for a follower of known speed; "
            "gains = [k_target, k_attacker].",
        )
    for lateral in LATERAL_LAWS:
        for velocity in VELOCITY_LAWS:
            name = relative_name(lateral, velocity)
            models[name] = ModelDef(
                name, (("x", 3), ("p", 5)), (("xdot", 3),), _make_relative(lateral, velocity),
                f"Relative-frame dynamics (Eq. 14-15), lateral law {lateral}, velocity law "
                f"{velocity}: x = [lambda_prev, lambda_k, rho], p = [v, r_d, omega, k_target, "
                "k_attacker].",
            )
    return models


#: All models by name.
MODELS: dict = _registry()


def _get(name: str) -> ModelDef:
    try:
        return MODELS[name]
    except KeyError:
        raise ValueError(f"unknown model {name!r}; expected one of {sorted(MODELS)}") from None


def build_sympy(name: str, symbols: Sequence | None = None):
    """SymPy form of a model.

    Parameters
    ----------
    name : str
        A key of :data:`MODELS`.
    symbols : sequence of sympy.Matrix, optional
        Column matrices to use as inputs; default fresh real symbols named ``{input}_{i}``.

    Returns
    -------
    inputs : list of sympy.Matrix
        Column matrices, one per input.
    outputs : list of sympy.Matrix
        Column matrices, one per output.
    """
    import sympy as sp

    model = _get(name)
    if symbols is None:
        symbols = [
            sp.Matrix(sp.symbols(f"{n}_0:{size}", real=True)) for n, size in model.inputs
        ]
    outs = model.body(sympy_ops(), *[list(s) for s in symbols])
    return list(symbols), [sp.Matrix(o) for o in outs]


def build_casadi(name: str, jacobian: bool = False):
    """CasADi ``SX`` function of a model, inputs and outputs named as in :data:`MODELS`.

    Parameters
    ----------
    name : str
        A key of :data:`MODELS`.
    jacobian : bool
        If true, return instead the function ``{name}_jacobian`` whose outputs are the
        Jacobians of the first output with respect to each state-like input (``x`` for
        ``motion``/``gps``/``altimeter``/relative models, both ``x_i`` and ``x_j`` for radar,
        ``x_prev`` and ``x_k`` for guidance; ``ModelDef.wrt`` where given), named
        ``d{output}_d{input}``.

    Returns
    -------
    casadi.Function
    """
    import casadi as ca

    model = _get(name)
    syms = [ca.SX.sym(n, size) for n, size in model.inputs]
    outs = model.body(casadi_ops(), *[[s[i] for i in range(s.shape[0])] for s in syms])
    outs = [ca.vertcat(*o) for o in outs]
    in_names = [n for n, _ in model.inputs]
    if not jacobian:
        return ca.Function(name, syms, outs, in_names, [n for n, _ in model.outputs])
    wrt = model.jacobian_inputs()
    out0 = model.outputs[0][0]
    jacs = [ca.jacobian(outs[0], syms[i]) for i in wrt]
    return ca.Function(
        name + "_jacobian", syms, jacs, in_names, [f"d{out0}_d{in_names[i]}" for i in wrt]
    )
