"""RelativeModel: derivations against independent oracles (SymPy, finite differences, fsolve)."""
import numpy as np
import pytest
import sympy as sp
from numpy.testing import assert_allclose
from scipy.optimize import fsolve

from analysis.relative import Equilibrium, RelativeModel

VARIANTS = [(lat, vel) for lat in ("sine", "small_angle") for vel in ("downstream", "upstream")]
PARAMS = [dict(v=30.0, r_d=50.0, omega=np.deg2rad(3.0)), dict(v=20.0, r_d=35.0, omega=-0.2),
          dict(v=12.0, r_d=80.0, omega=0.0)]


@pytest.mark.parametrize("lateral,velocity", VARIANTS)
def test_jacobians_sympy_casadi_fd(lateral, velocity, rng):
    m = RelativeModel(2.3, 3.7, lateral, velocity)
    x, P, f = m.sympy_rhs()
    J = m.sympy_jacobian()
    fn = sp.lambdify([list(x), [P[k] for k in ("v", "r_d", "omega", "k_target", "k_attacker")]], J, "numpy")
    X = np.column_stack([rng.uniform(-1.2, 1.2, 5), rng.uniform(-1.2, 1.2, 5), rng.uniform(20, 90, 5)])
    kw = dict(v=25.0, r_d=45.0, omega=0.07)
    Jc = m.jacobian(X, **kw)
    assert Jc.shape == (5, 3, 3)
    h = 1e-6
    for i, xi in enumerate(X):
        Js = np.array(fn(xi, [25.0, 45.0, 0.07, 2.3, 3.7]), dtype=float)
        assert_allclose(Jc[i], Js, rtol=1e-12, atol=1e-13)
        fd = np.column_stack([(m.rhs(xi + h * e, **kw) - m.rhs(xi - h * e, **kw)) / (2 * h) for e in np.eye(3)])
        assert_allclose(Jc[i], fd, rtol=1e-6, atol=1e-8)
    assert_allclose(m.jacobian(X[0], **kw), Jc[0], rtol=0, atol=0)
    assert m.rhs(X, **kw).shape == (5, 3) and m.rhs(X[0], **kw).shape == (3,)


def test_bad_inputs():
    with pytest.raises(ValueError, match="lateral"):
        RelativeModel(lateral="cosine")
    with pytest.raises(ValueError, match="velocity"):
        RelativeModel(velocity="sideways")
    with pytest.raises(TypeError, match="k_target"):
        RelativeModel(k_target="2")
    m = RelativeModel()
    with pytest.raises(ValueError, match="r_d"):
        m.equilibrium(v=30.0, r_d=-1.0, omega=0.0)
    with pytest.raises(ValueError, match="state"):
        m.rhs(np.zeros(4), v=1.0, r_d=1.0, omega=0.0)


@pytest.mark.parametrize("lateral,velocity", VARIANTS)
def test_equilibria_residual_and_fsolve(lateral, velocity):
    m = RelativeModel(2.0, 4.0, lateral, velocity)
    for kw in PARAMS[:2]:
        eqs = m.equilibria(**kw)
        assert eqs and eqs[0].branch == "forward"
        for e in eqs:
            assert e.residual < 1e-10
            assert np.max(np.abs(m.rhs(e.state, **kw))) < 1e-10
            assert -np.pi < e.state[0] <= np.pi and e.state[2] > 0
        # fsolve from many starts: every converged root in range is one of ours
        starts = [np.array([a, b, r]) for a in (-0.5, 0.0, 0.5) for b in (-0.5, 0.0, 0.5) for r in (0.7, 1.0, 1.4)]
        for x0 in starts:
            x0 = x0 * np.array([1, 1, kw["r_d"]])
            sol, info, ier, _ = fsolve(lambda z, kw=kw: m.rhs(z, **kw), x0,
                                       fprime=lambda z, kw=kw: m.jacobian(z, **kw),
                                       full_output=True, xtol=1e-13)
            sol[:2] = np.arctan2(np.sin(sol[:2]), np.cos(sol[:2]))
            if ier != 1 or sol[2] <= 0 or np.max(np.abs(m.rhs(sol, **kw))) > 1e-9:
                continue
            d = min(np.max(np.abs(sol - e.state)) for e in eqs)
            assert d < 1e-6, (sol, [e.state for e in eqs])


def test_sine_closed_form_matches_scalar_reduction():
    # Polynomial roots (sine law) vs the law-independent scalar reduction solved by bracketing.
    for vel in ("downstream", "upstream"):
        m = RelativeModel(1.5, 4.5, "sine", vel)
        d = m._d
        kw = dict(v=30.0, r_d=50.0, omega=0.25)
        w = kw["omega"] * kw["r_d"] / kw["v"]
        u = m.equilibrium(**kw).state[2] / kw["r_d"]
        s1, s2 = d._geo(u, w)
        assert_allclose(d._turn(0, 0, s1, s2, u, w, 1.5, 4.5), 0.0, rtol=0, atol=1e-12)
        assert_allclose(d._s_sine(u, w, 1.5, 4.5), [s1, s2], rtol=1e-10, atol=1e-12)


def test_downstream_formulas_symbolic():
    m = RelativeModel()
    d = m._d
    u, w, kt, ka = d.u, d.w, d.params["k_target"], d.params["k_attacker"]
    D = kt * u + ka
    assert sp.simplify(d.s_sine[0] - w * u * (ka - 1) / D) == 0
    assert sp.simplify(d.s_sine[1] + w * (1 + kt * u) / D) == 0
    quartic = D**2 * (1 - u**2) - w**2 * u**2 * ((ka - 1) ** 2 - (1 + kt * u) ** 2)
    assert sp.simplify(sp.cancel(quartic / D) + m.equilibrium_polynomial().as_expr()) == 0 or \
        sp.simplify(sp.cancel(quartic / D) - m.equilibrium_polynomial().as_expr()) == 0


def test_paper_fig11_equilibrium():
    eq = RelativeModel().equilibrium(v=30.0, r_d=50.0, omega=np.deg2rad(3.0))
    assert isinstance(eq, Equilibrium)
    lam = np.arcsin(np.deg2rad(3.0) * 50.0 / 60.0)
    assert_allclose(eq.state, [lam, -lam, 50.0], rtol=1e-12, atol=1e-12)
    assert_allclose(np.rad2deg(lam), 2.50, rtol=0, atol=5e-3)
    assert eq.stable and eq.spectral_abscissa < 0
    assert_allclose(eq.eigenvalues, np.linalg.eigvals(eq.A)[np.argsort(-np.linalg.eigvals(eq.A).real)],
                    rtol=1e-12, atol=1e-12)
    d = eq.to_dict()
    import json
    json.dumps(d)
    assert d["branch"] == "forward"


def test_other_gains_separation_differs():
    eq = RelativeModel(2.0, 3.0).equilibrium(v=30.0, r_d=50.0, omega=0.2)
    assert abs(eq.state[2] - 50.0) > 1e-3
    assert abs(eq.state[0] + eq.state[1]) > 1e-4


def test_too_tight_turn_raises():
    m = RelativeModel()
    crit = m.critical_turn_rate(v=30.0, r_d=50.0)
    assert_allclose(crit, 2 * 30.0 / 50.0, rtol=1e-6, atol=1e-9)  # sin(lambda_eq) = 1 for K_A - K_T = 2
    m.equilibrium(v=30.0, r_d=50.0, omega=0.99 * crit)
    with pytest.raises(ValueError, match="omega=.*no forward-flight equilibrium.*must be below"):
        m.equilibrium(v=30.0, r_d=50.0, omega=1.05 * crit)


def test_characteristic_polynomial_and_routh_hurwitz(rng):
    m = RelativeModel()
    P = m.sympy_rhs()[1]
    v, r = P["v"], P["r_d"]
    cp0 = m.characteristic_polynomial(omega=0)
    s = cp0.gens[0]
    assert sp.simplify(cp0.as_expr() - (s + v / r) * (s**2 + 4 * v / r * s + 6 * v**2 / r**2)) == 0
    num = m.characteristic_polynomial(symbolic=False, v=30.0, r_d=50.0, omega=0.1)
    eq = m.equilibrium(v=30.0, r_d=50.0, omega=0.1)
    assert_allclose(np.sort_complex(np.roots([float(c) for c in num.all_coeffs()])),
                    np.sort_complex(eq.eigenvalues), rtol=1e-9, atol=1e-12)
    rh = m.routh_hurwitz()
    kt, ka = P["k_target"], P["k_attacker"]
    assert rh.straight_region.free_symbols == {kt, ka}
    region = sp.lambdify((kt, ka), rh.straight_region, "numpy")
    for KT, KA in rng.uniform(-6, 6, size=(40, 2)):
        e = RelativeModel(KT, KA).equilibria(v=30.0, r_d=50.0, omega=0.0)
        fwd = [x for x in e if x.branch == "forward" and abs(x.state[0]) < 1e-9]
        assert fwd
        assert bool(region(KT, KA)) == fwd[0].stable == (KA > 0 and KA + KT > 0)
        conds = [sp.lambdify((kt, ka, v, r), c.lhs - c.rhs if hasattr(c, "lhs") else c)(KT, KA, 30.0, 50.0)
                 for c in rh.straight_conditions]
        assert all(c > 0 for c in conds) == fwd[0].stable


def test_linearize_and_nonlinear_system():
    import control

    m = RelativeModel()
    kw = dict(v=30.0, r_d=50.0, omega=np.deg2rad(3.0))
    ss = m.linearize(**kw)
    eq = m.equilibrium(**kw)
    J = m.jacobian(eq.state, **kw)
    assert_allclose(ss.A, J, rtol=1e-12, atol=1e-12)
    assert_allclose(ss.B.ravel(), [1.0, 0.0, 0.0], rtol=1e-12, atol=1e-12)
    assert list(ss.state_labels) == list(m.state_names) and list(ss.input_labels) == ["omega"]
    sys = m.nonlinear_system(v=30.0, r_d=50.0, omega=kw["omega"])
    lin = control.linearize(sys, eq.state, [kw["omega"]])
    assert_allclose(lin.A, J, rtol=1e-12, atol=1e-12)
    assert_allclose(lin.B, ss.B, rtol=1e-12, atol=1e-12)
    x = eq.state + np.array([0.01, -0.02, 1.0])
    assert_allclose(sys.updfcn(0.0, x, [kw["omega"]], {}), m.rhs(x, **kw), rtol=1e-12, atol=1e-14)
    # finite differences (python-control default) would only agree to ~1e-6
    assert_allclose(control.NonlinearIOSystem(sys.updfcn, None, inputs=1, states=3).linearize(eq.state, [kw["omega"]]).A,
                    J, rtol=1e-4, atol=1e-5)
