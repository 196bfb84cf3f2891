"""Evaluation speed of the generated functions, four ways, measured in the same run.

For the inertial motion model (Eq. 4) with its Jacobian over 10^5 agents, and the radar model
(Eq. 7) with its Jacobians over 10^5 pairs:

1. compiled   the exported library's batch wrappers through platoon.loader (source="compiled")
2. serialized Function.load of the .casadi files, mapped over the batch (source="serialized")
3. per-agent  the CasADi function called once per agent from Python (a subset, scaled)
4. lambdify   sympy.lambdify of the same SymPy model, vectorized NumPy over the arrays

Prints evaluations per second (one evaluation = the function and its Jacobian for one agent or
pair) and the ratios; checks that the four agree to 1e-12. Targets: compiled / per-agent >= 100
and compiled > lambdify.

Usage: python benchmarks/bench_generated.py [--n 100000] [--per-agent 2000] [--repeat 5]
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _best(fn, repeat):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _lambdified(name):
    """Vectorized NumPy evaluation of the model and its Jacobians from SymPy (stack per entry)."""
    import sympy as sp

    from analysis.models import MODELS, build_sympy

    inputs, outputs = build_sympy(name)
    wrt = [i for i, (n, _) in enumerate(MODELS[name].inputs) if n.startswith("x")]
    exprs = [outputs[0]] + [outputs[0].jacobian(inputs[i]) for i in wrt]
    flat = [s for m in inputs for s in m]
    funcs = [sp.lambdify(flat, list(e), "numpy") for e in exprs]
    shapes = [e.shape for e in exprs]

    def evaluate(*arrays):
        n = arrays[0].shape[0]
        cols = [a[:, i] for a in arrays for i in range(a.shape[1])]
        out = []
        for f, (r, c) in zip(funcs, shapes):
            entries = [np.broadcast_to(v, (n,)) for v in f(*cols)]
            out.append(np.stack(entries, axis=-1).reshape((n, r) if c == 1 else (n, r, c)))
        return out

    return evaluate


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=100_000, help="agents / pairs (default 1e5)")
    parser.add_argument("--per-agent", type=int, default=2000, help="calls timed one by one")
    parser.add_argument("--repeat", type=int, default=5, help="best of this many runs")
    parser.add_argument("--cache-dir", default=None, help="cache root (default: a temporary folder)")
    args = parser.parse_args(argv)
    if args.n < args.per_agent or args.per_agent < 1:
        parser.error(f"need 1 <= --per-agent <= --n, got {args.per_agent} and {args.n}")

    own_cache = args.cache_dir is None
    cache = args.cache_dir or tempfile.mkdtemp(prefix="platoon-bench-")
    try:
        return _bench(args, cache)
    finally:
        if own_cache:
            shutil.rmtree(cache, ignore_errors=True)


def _bench(args, cache):
    from analysis import export as ex
    from platoon.loader import load_functions

    t0 = time.perf_counter()
    result = ex.export_functions(cache_dir=cache)
    print(f"export: {result.folder} ({'generated' if result.created else 'reused'} in "
          f"{time.perf_counter() - t0:.2f} s; compile {result.manifest['build'].get('seconds', '-')} s)")
    if not result.compiled:
        print("no compiled library (no C compiler?): the compiled column cannot be measured")
        return 1
    compiled = load_functions(cache_dir=cache, source="compiled")
    serialized = load_functions(cache_dir=cache, source="serialized")

    rng = np.random.default_rng(1)
    n, m = args.n, args.per_agent
    x = np.column_stack([rng.uniform(-1e3, 1e3, (n, 3)), rng.uniform(-np.pi, np.pi, n)])
    x_j = x + rng.normal(0.0, 50.0, (n, 4))
    u = np.column_stack([rng.uniform(10, 40, n), rng.uniform(-0.1, 0.1, n)])
    cases = {"motion": (x, u), "radar": (x, x_j)}

    rows = []
    ok = True
    for name, arrays in cases.items():
        jac = name + "_jacobian"

        def run(fns):
            return list(fns[name](*arrays)) + list(fns[jac](*arrays))

        f, fj = serialized[name].function, serialized[jac].function
        sub = [a[:m] for a in arrays]

        def per_agent():
            out = []
            for k in range(m):
                row = [a[k] for a in sub]
                out.append((f(*row), fj(*row)))
            return out

        lamb = _lambdified(name)
        run(compiled), run(serialized), lamb(*arrays)  # warm up (maps, caches)
        t_c = _best(lambda: run(compiled), args.repeat)
        t_s = _best(lambda: run(serialized), args.repeat)
        t_p = _best(per_agent, max(1, args.repeat // 2)) * n / m
        t_l = _best(lambda: lamb(*arrays), args.repeat)

        ref = run(compiled)
        for label, other in (("serialized", run(serialized)), ("lambdify", lamb(*arrays))):
            for a, b in zip(ref, other):
                good = np.allclose(a, b, rtol=1e-12, atol=1e-12)
                ok &= good
                if not good:
                    print(f"MISMATCH {name} compiled vs {label}: {np.max(np.abs(a - b)):.3g}")
        for k, (val, dval) in enumerate(per_agent()[:50]):
            want = [val] + list(dval if isinstance(dval, tuple) else [dval])
            for a, b in zip((r[k] for r in ref), want):
                ok &= np.allclose(np.ravel(a), np.ravel(np.asarray(b)), rtol=1e-12, atol=1e-12)
        rows.append((name, n / t_c, n / t_s, n / t_p, n / t_l))

    print(f"\nevaluations per second (function + Jacobian), n = {n}, best of {args.repeat}")
    print(f"{'model':<8}{'compiled':>14}{'serialized':>14}{'per-agent':>14}{'lambdify':>14}"
          f"{'c/per-agent':>13}{'c/lambdify':>12}{'c/serial':>10}")
    for name, c, s, p, lam in rows:
        print(f"{name:<8}{c:>14.3e}{s:>14.3e}{p:>14.3e}{lam:>14.3e}{c / p:>13.0f}{c / lam:>12.1f}"
              f"{c / s:>10.1f}")
    targets = all(c / p >= 100 and c > lam for _, c, _, p, lam in rows)
    print(f"\nagreement to 1e-12: {'yes' if ok else 'NO'}; targets (compiled >= 100x per-agent, "
          f"> lambdify): {'met' if targets else 'NOT met'}")
    return 0 if ok and targets else 1


if __name__ == "__main__":
    sys.exit(main())
