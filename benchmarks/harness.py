"""Shared timing harness of the benchmarks: toolkit and reference, same process, interleaved.

:func:`compare` times two callables alternately (toolkit, reference, toolkit, reference, ...)
over ``repeats`` rounds after ``warmup`` untimed rounds, so that a change of machine load
affects both alike (each call preceded by :func:`settle`, so that neither pays for the BLAS
threads the other left spinning), and returns a :class:`Result`: the median and the spread (min-max) of each
one's wall time and of their per-round ratio, with the target the ratio is held to.
:func:`environment` describes what the timings depend on: the BLAS library and its thread
count (threadpoolctl), the toolkit's own thread pool, the CPU count, the load average and the
versions of python, numpy and casadi.

Every benchmark script calls :func:`print_environment` once, :func:`compare` per measurement,
prints each result (``Result.line()``), and returns its results from ``run(args)`` so that
``run_all.py`` can collect them into one table; ``--json`` prints them for machines.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

#: Environment variables that set thread counts of BLAS / OpenMP libraries.
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


@dataclass
class Result:
    """One measured figure held to a target.

    Parameters
    ----------
    name : str
        What is measured, e.g. ``"gain map 10^6 pts, omega=0: lambdify+eigvals / toolkit"``.
    target : float or None
        The figure ``value`` must reach (``sense=">="``) or stay under (``sense="<="``);
        None for an informational figure without a target.
    sense : str
        ``">="`` or ``"<="``.
    value : float
        The measured figure: the median per-round ratio (``unit="x"``) or a throughput.
    spread : tuple of float
        (min, max) of the per-round figure.
    unit : str
        ``"x"`` for a ratio, else the unit of the figure (e.g. ``"points/s"``).
    medians : dict
        Median wall time (s) of each timed callable, by label.
    spreads : dict
        (min, max) wall time (s) of each timed callable, by label.
    repeats : int
        Timed rounds.
    note : str
        Anything the reader needs (agreement check, sizes).
    """

    name: str
    target: float | None
    sense: str
    value: float
    spread: tuple
    unit: str = "x"
    medians: dict = field(default_factory=dict)
    spreads: dict = field(default_factory=dict)
    repeats: int = 0
    note: str = ""

    @property
    def passed(self):
        """Bool or None: whether the median figure meets the target (None: no target)."""
        if self.target is None:
            return None
        return self.value >= self.target if self.sense == ">=" else self.value <= self.target

    def line(self):
        """str: one human-readable summary line of the result."""
        times = "; ".join(f"{k} median {_fmt_s(m)} [{_fmt_s(self.spreads[k][0])}, "
                          f"{_fmt_s(self.spreads[k][1])}]" for k, m in self.medians.items())
        lo, hi = self.spread
        out = (f"{self.name}: {fmt_value(self.value, self.unit)} (median of {self.repeats}; "
               f"range {fmt_value(lo, self.unit).split()[0]} - {fmt_value(hi, self.unit)}); "
               + self.target_text())
        if times:
            out += f"\n    {times}"
        if self.note:
            out += f"\n    {self.note}"
        return out

    def target_text(self):
        """str: the target and whether it is met, e.g. ``"target >= 10.00x: met"``."""
        if self.target is None:
            return "no target (informational)"
        verdict = "met" if self.passed else "NOT met"
        return f"target {self.sense} {fmt_value(self.target, self.unit)}: {verdict}"

    def to_dict(self):
        """dict: the result as JSON-serializable data (``passed`` included)."""
        d = asdict(self)
        d["passed"] = self.passed
        return d


def _fmt_s(t):
    return f"{t * 1e3:.2f} ms" if t < 1.0 else f"{t:.3f} s"


def fmt_value(v, unit):
    """str: a figure with its unit (``"12.30x"`` for a ratio, else 3 significant digits)."""
    if unit == "x":
        return f"{v:.2f}x"
    return f"{v:.3g} {unit}"


#: Seconds of busy waiting before each timed call (:func:`settle`); 0 turns it off.
SETTLE_S = 0.15


def settle(seconds=None):
    """Busy-wait ``seconds`` (default :data:`SETTLE_S`) so that BLAS workers left spinning go idle.

    After a call, an OpenBLAS pool's worker threads spin for about 0.1 s (its default
    ``THREAD_TIMEOUT``, 2^28 cycles) before they sleep. Timed right after, the next callable
    shares the cores with them: measured here, a 108-agent toolkit EKF update took 11-12 ms
    after a filterpy step with this wait, and 11-28 ms (a quarter of the calls about 23 ms)
    without. Busy, not asleep, so that the core stays at speed (after a 0.2 s sleep the same
    update took 14-17 ms). The same wait precedes every timed call of every callable, so it
    favours neither; it is not timed. ``time.monotonic`` is the clock (the tests replace
    ``perf_counter``).
    """
    seconds = SETTLE_S if seconds is None else seconds
    if seconds <= 0:
        return
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        pass


def _time(fn, setup):
    arg = setup() if setup is not None else None
    settle()
    t0 = time.perf_counter()
    fn() if setup is None else fn(arg)
    return time.perf_counter() - t0


def time_interleaved(fns, *, repeats=5, warmup=1, setups=None):
    """Wall times of several callables, timed in turn within each round.

    Parameters
    ----------
    fns : dict
        Label -> callable. Called with no argument, or with the return value of its setup.
    repeats : int
        Timed rounds (>= 1).
    warmup : int
        Untimed rounds before (>= 0).
    setups : dict, optional
        Label -> untimed callable run before each call; its return value is passed in.

    Returns
    -------
    dict
        Label -> list of ``repeats`` wall times (s).
    """
    if not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats must be an int >= 1, got {repeats!r}")
    if not isinstance(warmup, int) or warmup < 0:
        raise ValueError(f"warmup must be an int >= 0, got {warmup!r}")
    setups = setups or {}
    for _ in range(warmup):
        for k, fn in fns.items():
            _time(fn, setups.get(k))
    times = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            times[k].append(_time(fn, setups.get(k)))
    return times


def compare(name, toolkit, reference, *, target, sense=">=", repeats=5, warmup=1,
            setup_toolkit=None, setup_reference=None, labels=("toolkit", "reference"),
            ratio="reference/toolkit", work=(1.0, 1.0), note=""):
    """Time ``toolkit`` and ``reference`` interleaved and hold their per-round ratio to a target.

    Parameters
    ----------
    name : str
        What is measured.
    toolkit, reference : callable
        The two timed callables (no argument, or the return value of their setup).
    target : float or None
        Target of the median ratio (None: informational).
    sense : str
        ``">="`` (the ratio must reach ``target``) or ``"<="`` (stay under it).
    repeats, warmup : int
        Timed rounds (>= 1) and untimed rounds before them (>= 0).
    setup_toolkit, setup_reference : callable, optional
        Untimed callables run before each call (e.g. building a fresh filter).
    labels : tuple of str
        Names of the two callables in the printout.
    ratio : str
        ``"reference/toolkit"`` (a speed-up) or ``"toolkit/reference"`` (a slow-down).
    work : tuple of float
        Work done by one call of ``toolkit`` and of ``reference`` (e.g. agents evaluated):
        the ratio compares time per unit of work (the printed times stay per call).
    note : str
        Printed under the result.

    Returns
    -------
    Result
    """
    if sense not in (">=", "<="):
        raise ValueError(f"sense must be '>=' or '<=', got {sense!r}")
    if ratio not in ("reference/toolkit", "toolkit/reference"):
        raise ValueError(f"ratio must be 'reference/toolkit' or 'toolkit/reference', got {ratio!r}")
    a, b = labels
    times = time_interleaved({a: toolkit, b: reference}, repeats=repeats, warmup=warmup,
                             setups={a: setup_toolkit, b: setup_reference})
    if len(work) != 2 or min(work) <= 0:
        raise ValueError(f"work must be two positive numbers, got {work!r}")
    per = {a: [t / work[0] for t in times[a]], b: [t / work[1] for t in times[b]]}
    num, den = (b, a) if ratio == "reference/toolkit" else (a, b)
    ratios = [n / d for n, d in zip(per[num], per[den])]
    return Result(name=name, target=None if target is None else float(target), sense=sense,
                  value=statistics.median(ratios), spread=(min(ratios), max(ratios)), unit="x",
                  medians={k: statistics.median(v) for k, v in times.items()},
                  spreads={k: (min(v), max(v)) for k, v in times.items()},
                  repeats=repeats, note=note)


def throughput(name, result, label, amount, *, target, unit):
    """A throughput figure (``amount`` per second of one callable of ``result``) held to a target.

    Parameters
    ----------
    name : str
        What is measured.
    result : Result
        A result of :func:`compare` that timed ``label``.
    label : str
        Which timed callable.
    amount : float
        Work done per call (e.g. grid points).
    target : float
        Floor of the median throughput.
    unit : str
        Unit of the throughput (e.g. ``"points/s"``).

    Returns
    -------
    Result
        ``value`` is ``amount`` over the median time, ``spread`` over the slowest and fastest.
    """
    lo, hi = result.spreads[label]
    return Result(name=name, target=None if target is None else float(target), sense=">=",
                  value=amount / result.medians[label],
                  spread=(amount / hi, amount / lo), unit=unit,
                  medians={label: result.medians[label]}, spreads={label: (lo, hi)},
                  repeats=result.repeats)


def rate(name, fn, amount, *, target, unit, repeats=5, warmup=1, label="toolkit", note=""):
    """Time one callable (no reference) and hold its throughput ``amount / time`` to a floor.

    Parameters
    ----------
    name : str
        What is measured.
    fn : callable
        The timed callable (no argument).
    amount : float
        Work done per call (e.g. simulated seconds).
    target : float or None
        Floor of the median throughput (None: informational).
    unit : str
        Unit of the throughput (e.g. ``"sim s/s"``).
    repeats, warmup : int
        Timed rounds (>= 1) and untimed rounds before them (>= 0).
    label : str
        Name of the callable in the printout.
    note : str
        Printed under the result.

    Returns
    -------
    Result
    """
    t = time_interleaved({label: fn}, repeats=repeats, warmup=warmup)[label]
    med, lo, hi = statistics.median(t), min(t), max(t)
    return Result(name=name, target=None if target is None else float(target), sense=">=",
                  value=amount / med, spread=(amount / hi, amount / lo), unit=unit,
                  medians={label: med}, spreads={label: (lo, hi)}, repeats=repeats, note=note)


def toolkit_threads():
    """int: worker threads of the toolkit's own pool (the stability map's fast path)."""
    from analysis import stability as sm
    threads = getattr(sm, "THREADS", None)
    return int(threads) if threads else (os.cpu_count() or 1)


def environment():
    """What the timings depend on.

    Returns
    -------
    dict
        ``python``, ``numpy``, ``casadi``, ``platform``, ``cpu_count``, ``loadavg`` (1, 5,
        15 min), ``blas`` (threadpoolctl's list of loaded thread pools: library, API, threads),
        ``toolkit_threads``, ``estimator_lapack_single_thread`` (whether the estimator's large
        LAPACK calls run on one thread: NumPy and SciPy with separate OpenBLAS pools,
        :mod:`platoon.lapack_pool`) and the thread environment variables that are set.
    """
    import numpy as np

    try:
        import casadi
        casadi_version = casadi.__version__
    except ImportError:  # pragma: no cover - casadi is a dependency
        casadi_version = None
    try:
        import scipy.linalg.lapack  # noqa: F401 - SciPy's own BLAS pool, listed below too
        from threadpoolctl import threadpool_info
        blas = [{k: d.get(k) for k in ("internal_api", "user_api", "num_threads", "version",
                                       "prefix", "threading_layer", "filepath")} for d in threadpool_info()]
    except ImportError:
        blas = "threadpoolctl not installed (pip install threadpoolctl)"
    try:
        threads = toolkit_threads()
    except Exception as exc:  # noqa: BLE001 - informational only
        threads = f"unknown ({exc})"
    load = loadavg()
    from platoon.lapack_pool import separate_pools

    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "casadi": casadi_version,
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "loadavg": load,
        "blas": blas,
        "toolkit_threads": threads,
        "estimator_lapack_single_thread": separate_pools(),
        "thread_env": {k: os.environ[k] for k in THREAD_VARS if k in os.environ},
    }


def loadavg():
    """List of float or None: the 1, 5 and 15 minute load averages (None where unavailable)."""
    try:
        return list(os.getloadavg())
    except OSError:  # pragma: no cover - not on Windows
        return None


def fmt_load(load):
    """str: load averages as ``"a / b / c"``."""
    return "n/a" if load is None else " / ".join(f"{x:.2f}" for x in load)


def format_environment(env):
    """str: :func:`environment` as a few readable lines."""
    load = env["loadavg"]
    lines = [f"python {env['python']}, numpy {env['numpy']}, casadi {env['casadi']}; "
             f"{env['platform']}",
             f"CPUs {env['cpu_count']}; load average "
             + fmt_load(load)
             + " (1/5/15 min); toolkit thread pool "
             f"{env['toolkit_threads']}"
             + (f"; {env['thread_env']}" if env["thread_env"] else "")]
    if isinstance(env["blas"], str):
        lines.append(f"thread pools: {env['blas']}")
    else:
        for d in env["blas"]:
            where = Path(d["filepath"]).parent.name if d.get("filepath") else d["prefix"]
            lines.append(f"thread pool: {d['internal_api']} {d['version']} ({d['user_api']}, "
                         f"{where}, {d.get('threading_layer')}): {d['num_threads']} threads")
    if env.get("estimator_lapack_single_thread"):
        lines.append("estimator LAPACK (large SPD inverses): SciPy's pool on 1 thread "
                     "(NumPy and SciPy run separate OpenBLAS pools; platoon.lapack_pool)")
    return "\n".join(lines)


def print_environment(env=None):
    """Print :func:`environment` (or ``env``); return it."""
    env = environment() if env is None else env
    print(format_environment(env))
    return env


def add_common_args(parser):
    """Add ``--repeats``, ``--warmup``, ``--quick`` and ``--json`` to a benchmark's parser."""
    parser.add_argument("--repeats", "--repeat", type=int, default=None,
                        help="timed rounds of each, interleaved (default 5; 3 with --quick)")
    parser.add_argument("--warmup", type=int, default=1, help="untimed rounds before (default 1)")
    parser.add_argument("--quick", action="store_true",
                        help="fewer repeats, smaller sizes: checks that the script runs")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    parser.add_argument("--blas-threads", type=int, default=None,
                        help="limit BLAS/OpenMP threads (threadpoolctl) while timing")
    return parser


def make_parser(description, add_args):
    """An :class:`argparse.ArgumentParser` with the common and the script's own arguments.

    Parameters
    ----------
    description : str
        The parser's description.
    add_args : callable
        Adds the script's own arguments to the parser.

    Returns
    -------
    argparse.ArgumentParser
    """
    parser = argparse.ArgumentParser(description=description)
    add_common_args(parser)
    add_args(parser)
    return parser


def parse(parser, argv=None):
    """Parse ``argv``; resolve ``--repeats`` (5, or 3 with ``--quick``); reject bad counts."""
    args = parser.parse_args(argv)
    if args.repeats is None:
        args.repeats = 3 if args.quick else 5
    if args.repeats < 1 or args.warmup < 0:
        parser.error(f"--repeats must be >= 1 and --warmup >= 0, got {args.repeats} and "
                     f"{args.warmup}")
    return args


def pick(value, full, quick, args):
    """``value`` if given on the command line, else the full-size or the ``--quick`` default."""
    if value is not None:
        return value
    return quick if args.quick else full


def blas_limit(threads):
    """Context manager limiting BLAS/OpenMP threads to ``threads`` (None: no limit).

    Parameters
    ----------
    threads : int or None
        Thread count (>= 1).

    Returns
    -------
    contextlib.AbstractContextManager
    """
    import contextlib

    if threads is None:
        return contextlib.nullcontext()
    if threads < 1:
        raise ValueError(f"BLAS threads must be >= 1, got {threads}")
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=threads)


def main_for(description, add_args, run, argv=None):
    """Parse arguments, run a benchmark, print its results (text, or JSON with ``--json``).

    Parameters
    ----------
    description : str
        The parser's description.
    add_args : callable
        Adds the script's own arguments to an :class:`argparse.ArgumentParser`.
    run : callable
        ``run(args, log) -> (list of Result, ok)``; ``log`` prints (silenced by ``--json``).
    argv : list of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        0 when every agreement check passed, else 1 (targets are informational); 2 for a bad
        argument (a ``ValueError`` of ``run``, printed as one line).
    """
    parser = make_parser(description, add_args)
    args = parse(parser, argv)
    log = (lambda *a, **k: None) if args.json else print
    with blas_limit(args.blas_threads):
        env = environment()
        log(format_environment(env))
        try:
            results, ok = run(args, log)
        except ValueError as exc:  # the scripts check their arguments first: one line, exit 2
            msg = str(exc).splitlines()[0] if str(exc) else repr(exc)
            print(f"{parser.prog}: error: {msg}", file=sys.stderr)
            return 2
    env["loadavg_after"] = loadavg()
    if args.json:
        print(json.dumps({"environment": env, "results": [r.to_dict() for r in results],
                          "agreement": bool(ok)}, indent=1))
    else:
        for r in results:
            print(r.line())
        print(f"load average after: {fmt_load(env['loadavg_after'])}; agreement checks: "
              f"{'PASS' if ok else 'FAIL'}")
    return 0 if ok else 1


if __name__ == "__main__":  # a self-check on two trivial functions
    import numpy as np

    a = np.random.default_rng(0).normal(size=200_000)
    res = compare("np.sort vs sorted (200k floats)", lambda: np.sort(a), lambda: sorted(a),
                  target=10)
    print_environment()
    print(res.line())
