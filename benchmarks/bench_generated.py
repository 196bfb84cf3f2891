"""Evaluation speed of the generated functions (motion and radar models with their Jacobians).

For the inertial motion model (Eq. 4) with its Jacobian over 10^5 agents, and the radar model
(Eq. 7) with its Jacobians over 10^5 pairs, the toolkit's path, the exported library's batch
wrappers through ``platoon.loader`` (``source="compiled"``), is timed interleaved in the same
process (:mod:`harness`) against three references:

1. lambdify    (the strongest simple thing a user would write) ``sympy.lambdify`` of the same
               SymPy model and its Jacobians, vectorized NumPy over the whole arrays; target:
               compiled faster (>= 1x);
2. serialized  ``Function.load`` of the .casadi files, mapped over the batch (CasADi's own
               vectorization, the toolkit's fallback without a C compiler); informational;
3. per-agent   the CasADi function called once per agent from Python (timed on a subset of
               ``--per-agent`` calls, compared per evaluation); target >= 100x.

One evaluation = the function and its Jacobian(s) for one agent or pair. The four must agree
to 1e-12 before any time is printed.

Usage: python benchmarks/bench_generated.py [--n 100000] [--per-agent 2000] [--repeats 5]
       [--cache-dir DIR] [--quick] [--json]

By default the functions are generated and compiled into a temporary folder (the generation
time is printed, not part of any ratio); ``--quick`` uses the default cache instead.
"""
from __future__ import annotations

import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import harness  # noqa: E402


def _lambdified(name):
    """Vectorized NumPy evaluation of the model and its Jacobians from SymPy (stack per entry)."""
    import sympy as sp

    from analysis.models import MODELS, build_sympy

    inputs, outputs = build_sympy(name)
    wrt = MODELS[name].jacobian_inputs()  # the inputs of <name>_jacobian (motion_exact: x and u)
    exprs = [outputs[0]] + [outputs[0].jacobian(inputs[i]) for i in wrt]
    flat = [s for m in inputs for s in m]
    funcs = [sp.lambdify(flat, list(e), "numpy", cse=True) for e in exprs]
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


def add_args(ap):
    ap.add_argument("--n", type=int, default=None, help="agents / pairs (1e5; 2000 quick)")
    ap.add_argument("--per-agent", type=int, default=None,
                    help="calls timed one by one (2000; 100 quick)")
    ap.add_argument("--cache-dir", default=None,
                    help="cache root (default: a temporary folder; the default cache with --quick)")


def run(args, log=print):
    n = harness.pick(args.n, 100_000, 2000, args)
    m = harness.pick(args.per_agent, 2000, 100, args)
    if not 1 <= m <= n:
        raise ValueError(f"need 1 <= --per-agent <= --n, got {m} and {n}")
    own_cache = args.cache_dir is None and not args.quick
    cache = tempfile.mkdtemp(prefix="platoon-bench-") if own_cache else args.cache_dir
    try:
        return _bench(n, m, args, cache, log)
    finally:
        if own_cache:
            shutil.rmtree(cache, ignore_errors=True)


def _bench(n, m, args, cache, log):
    from analysis import export as ex
    from platoon.loader import load_functions

    t0 = time.perf_counter()
    result = ex.export_functions(cache_dir=cache)
    log(f"export: {result.folder} ({'generated' if result.created else 'reused'} in "
        f"{time.perf_counter() - t0:.2f} s; compile {result.manifest['build'].get('seconds', '-')} s)")
    if not result.compiled:
        log("no compiled library (no C compiler?): the compiled path cannot be measured")
        return [], False
    compiled = load_functions(cache_dir=cache, source="compiled")
    serialized = load_functions(cache_dir=cache, source="serialized")

    rng = np.random.default_rng(1)
    x = np.column_stack([rng.uniform(-1e3, 1e3, (n, 3)), rng.uniform(-np.pi, np.pi, n)])
    x_j = x + rng.normal(0.0, 50.0, (n, 4))
    u = np.column_stack([rng.uniform(10, 40, n), rng.uniform(-0.1, 0.1, n)])
    cases = {"motion": (x, u), "radar": (x, x_j)}

    results, ok = [], True
    kw = dict(repeats=args.repeats, warmup=args.warmup)
    for name, arrays in cases.items():
        jac = name + "_jacobian"

        def run_fns(fns, name=name, jac=jac, arrays=arrays):
            return list(fns[name](*arrays)) + list(fns[jac](*arrays))

        f, fj = serialized[name].function, serialized[jac].function
        sub = [a[:m] for a in arrays]

        def per_agent(f=f, fj=fj, sub=sub):
            out = []
            for k in range(m):
                row = [a[k] for a in sub]
                out.append((f(*row), fj(*row)))
            return out

        lamb = _lambdified(name)
        ref = run_fns(compiled)
        good = True
        for label, other in (("serialized", run_fns(serialized)), ("lambdify", lamb(*arrays))):
            for a, b in zip(ref, other):
                if not np.allclose(a, b, rtol=1e-12, atol=1e-12):
                    good = False
                    log(f"MISMATCH {name} compiled vs {label}: {np.max(np.abs(a - b)):.3g}")
        for k, (val, dval) in enumerate(per_agent()[:50]):
            want = [val] + list(dval if isinstance(dval, tuple) else [dval])
            for a, b in zip((r[k] for r in ref), want):
                good &= np.allclose(np.ravel(a), np.ravel(np.asarray(b)), rtol=1e-12, atol=1e-12)
        ok &= good
        note = (f"n = {n}; compiled, serialized, per-agent, lambdify agree to 1e-12: "
                f"{'yes' if good else 'NO'}")
        tk = lambda run_fns=run_fns: run_fns(compiled)  # noqa: E731
        results.append(harness.compare(
            f"{name} + Jacobian, {n} evaluations: lambdify / compiled", tk,
            lambda lamb=lamb, arrays=arrays: lamb(*arrays), labels=("compiled", "lambdify"),
            target=1.0, note=note, **kw))
        results.append(harness.compare(
            f"{name} + Jacobian, {n} evaluations: serialized map / compiled", tk,
            lambda run_fns=run_fns: run_fns(serialized), labels=("compiled", "serialized"),
            target=None, **kw))
        results.append(harness.compare(
            f"{name} + Jacobian: per-agent calls / compiled (per evaluation; {m} calls timed)",
            tk, per_agent, labels=("compiled", "per-agent"), work=(n, m), target=100.0, **kw))
    return results, ok


def main(argv=None):
    return harness.main_for(__doc__.splitlines()[0], add_args, run, argv)


if __name__ == "__main__":
    sys.exit(main())
