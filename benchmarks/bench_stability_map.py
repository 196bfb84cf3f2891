"""Benchmark: the gain stability map (spectral abscissa over k_target x k_attacker) vs a reference.

Default: a 1000 x 1000 grid (10^6 points) of k_target x k_attacker in [0.1, 10] at v = 30 m/s,
r_d = 50 m (sine lateral law, downstream velocity law), at omega = 0 and at omega = 3 deg/s.
The toolkit (``stability_map``) and the reference are timed interleaved in the same process
(:mod:`harness`); the NaN masks must agree and the spectral abscissae agree to ``--tol``
relative to the eigenvalue scale v / r_d (the max difference is printed).

References (the strongest simple thing a user would write; SymPy work done once, untimed):

- omega = 0: the equilibrium is known, [0, 0, r_d]; the user lambdifies the SymPy Jacobian
  (``RelativeModel.sympy_jacobian``, ``cse=True``), evaluates it on the whole grid at once and
  takes one batched ``numpy.linalg.eigvals`` of the (n, m, 3, 3) stack.
- omega != 0: the equilibrium is not known; the user runs Newton's method on the whole grid at
  once from [0, 0, r_d] (lambdified right-hand side and Jacobian, one batched
  ``numpy.linalg.solve`` per iteration on the points whose last step was not yet below 1e-13,
  at most 50 iterations), marks NaN where the residual is not below 1e-9, then
  takes one batched ``eigvals`` of the Jacobian there. (``stability_map_reference``, the tested
  reference with companion-matrix roots of the equilibrium polynomial, is slower.)

Targets: toolkit >= 10x the reference at the median; >= 3e7 points/s at omega = 0 and >= 1e7
points/s at omega != 0.

Usage: python benchmarks/bench_stability_map.py [--n 1000] [--omega-deg 0 3] [--repeats 5]
       [--lateral sine] [--velocity downstream] [--kmin 0.1] [--kmax 10] [--quick] [--json]
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import harness  # noqa: E402

from analysis import stability as _sm  # noqa: E402
from analysis.relative import RelativeModel  # noqa: E402

SPEEDUP_TARGET = 10.0
FLOOR_ZERO, FLOOR_TURN = 3e7, 1e7


def add_args(ap):
    ap.add_argument("--n", type=int, default=None, help="grid points per axis (1000; 300 quick)")
    ap.add_argument("--omega-deg", type=float, nargs="+", default=[0.0, 3.0],
                    help="turn rates to measure (deg/s)")
    ap.add_argument("--lateral", default="sine")
    ap.add_argument("--velocity", default="downstream")
    ap.add_argument("--kmin", type=float, default=0.1)
    ap.add_argument("--kmax", type=float, default=10.0)
    ap.add_argument("--v", type=float, default=30.0)
    ap.add_argument("--r-d", type=float, default=50.0)
    ap.add_argument("--tol", type=float, default=1e-9,
                    help="agreement tolerance, relative to v / r_d (default 1e-9)")


def _lambdified(model):
    """The SymPy right-hand side and Jacobian, lambdified once into one call on grid arrays."""
    import sympy as sp

    x, p, f = model.sympy_rhs()
    args = [*x, p["v"], p["r_d"], p["omega"], p["k_target"], p["k_attacker"]]
    both = sp.lambdify(args, [list(f), model.sympy_jacobian().tolist()], "numpy", cse=True)

    def evaluate(X, v, r_d, omega, KT, KA):
        F, J = both(X[..., 0], X[..., 1], X[..., 2], v, r_d, omega, KT, KA)
        F = np.stack([np.broadcast_to(e, KT.shape) for e in F], -1)
        A = np.stack([np.stack([np.broadcast_to(e, KT.shape) for e in r], -1) for r in J], -2)
        return F, A

    return evaluate


def lambdify_at_zero_turn(model):
    """The omega = 0 reference: lambdified Jacobian at [0, 0, r_d] on the grid, batched eigvals."""
    evaluate = _lambdified(model)

    def reference(kt, ka, v, r_d):
        KT, KA = np.meshgrid(kt, ka, indexing="ij")
        X = np.zeros(KT.shape + (3,))
        X[..., 2] = r_d
        _, A = evaluate(X, v, r_d, 0.0, KT, KA)
        return np.linalg.eigvals(A).real.max(axis=-1)

    return reference


def newton_lambdify(model, tol=1e-13, max_iter=50):
    """The omega != 0 reference: batched Newton from [0, 0, r_d], then batched eigvals."""
    evaluate = _lambdified(model)

    def reference(kt, ka, v, r_d, omega):
        KT, KA = (a.ravel() for a in np.meshgrid(kt, ka, indexing="ij"))
        X = np.zeros((KT.size, 3))
        X[:, 2] = r_d
        scale = np.array([1.0, 1.0, r_d])
        todo = np.arange(KT.size)  # points whose Newton step is not yet below tol
        with np.errstate(all="ignore"):
            for _ in range(max_iter):
                F, A = evaluate(X[todo], v, r_d, omega, KT[todo], KA[todo])
                dx = np.linalg.solve(A, F[..., None])[..., 0]
                X[todo] -= dx
                todo = todo[~(np.max(np.abs(dx) / scale, axis=-1) < tol)]
                if todo.size == 0:
                    break
            F, A = evaluate(X, v, r_d, omega, KT, KA)
            ok = np.max(np.abs(F), axis=-1) <= 1e-9
            A[~ok] = 0.0
        sa = np.linalg.eigvals(A).real.max(axis=-1)
        sa[~ok] = np.nan
        return sa.reshape(kt.size, ka.size)

    return reference


def run(args, log=print):
    n = harness.pick(args.n, 1000, 300, args)
    if n < 1:
        raise ValueError(f"--n must be >= 1, got {n}")
    model = RelativeModel(lateral=args.lateral, velocity=args.velocity)
    kt = np.linspace(args.kmin, args.kmax, n)
    ka = np.linspace(args.kmin, args.kmax, n)
    grid = {"k_target": kt, "k_attacker": ka}
    zero_ref = lambdify_at_zero_turn(model)
    turn_ref = newton_lambdify(model)
    scale = args.v / args.r_d
    results, ok = [], True
    for omega_deg in args.omega_deg:
        omega = float(np.deg2rad(omega_deg))
        kw = dict(v=args.v, r_d=args.r_d, omega=omega)
        if omega == 0.0:
            label = "lambdify+eigvals at [0, 0, r_d]"

            def reference():
                return zero_ref(kt, ka, args.v, args.r_d)
        else:
            label = "batched Newton from [0, 0, r_d] + lambdify+eigvals"

            def reference(omega=omega):
                return turn_ref(kt, ka, args.v, args.r_d, omega)
        fast = _sm.stability_map(model, grid, **kw).values
        ref = reference()
        same_mask = bool(np.array_equal(np.isnan(fast), np.isnan(ref)))
        both = np.isfinite(fast) & np.isfinite(ref)
        diff = float(np.max(np.abs(fast[both] - ref[both])) / scale) if both.any() else 0.0
        good = same_mask and diff <= args.tol
        ok &= good
        note = (f"{n}x{n} = {n * n} points, {args.lateral}/{args.velocity}, omega = {omega_deg:g} "
                f"deg/s; reference: {label}; NaN masks agree: {same_mask} "
                f"({int(np.isnan(fast).sum())} NaN); max |toolkit - reference| / (v/r_d) = "
                f"{diff:.2e} ({'<=' if diff <= args.tol else '>'} {args.tol:g})")
        res = harness.compare(
            f"gain map {n}x{n}, omega={omega_deg:g} deg/s: reference / toolkit",
            lambda kw=kw: _sm.stability_map(model, grid, **kw), reference,
            target=SPEEDUP_TARGET, repeats=args.repeats, warmup=args.warmup, note=note)
        floor = FLOOR_ZERO if omega == 0.0 else FLOOR_TURN
        tp = harness.throughput(f"gain map {n}x{n}, omega={omega_deg:g} deg/s: toolkit points/s",
                                res, "toolkit", n * n, target=floor, unit="points/s")
        results += [res, tp]
    return results, ok


def main(argv=None):
    return harness.main_for(__doc__.splitlines()[0], add_args, run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
