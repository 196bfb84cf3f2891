"""Run every benchmark and print one table of every figure against its target.

Each script of ``benchmarks/`` (``bench_*.py``) is run in this process through its
``run(args, log)``, with its own defaults (or ``--quick``: fewer repeats, smaller sizes); each
figure is the median over the interleaved repeats of :mod:`harness` and the range is that of
the repeats. The exit status is 0 whatever the figures (they are informational; a failed
agreement check shows in the table), and 1 only if a script raised.

Usage: python benchmarks/run_all.py [--quick] [--repeats R] [--only stability_map ekf ...]
       [--json] [--markdown] [--verbose]

``--markdown`` prints the table with each figure's command, as the README quotes it.
"""
from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import harness  # noqa: E402

#: Scripts in the order they run, with the extra arguments of a full run.
SCRIPTS = {
    "stability_map": [],
    "ekf": ["--fleet"],
    "generated": [],
    "simulate": [],
    "fleet": [],
}
#: Tiny sizes (``--tiny``, for the self-test: checks that everything runs, measures nothing).
TINY = {
    "stability_map": ["--n", "6"],
    "ekf": ["--sizes", "3"],
    "generated": ["--n", "40", "--per-agent", "4"],
    "simulate": ["--duration", "1", "--agents", "3"],
    "fleet": ["--duration", "1", "--reference-duration", "1"],
}


def _parser():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats, smaller sizes")
    ap.add_argument("--tiny", action="store_true",
                    help="tiny sizes, 1 repeat, no warm-up: only checks that everything runs")
    ap.add_argument("--repeats", type=int, default=None, help="timed rounds of every script")
    ap.add_argument("--warmup", type=int, default=None, help="untimed rounds of every script")
    ap.add_argument("--blas-threads", type=int, default=None,
                    help="limit BLAS/OpenMP threads (threadpoolctl)")
    ap.add_argument("--only", nargs="+", choices=list(SCRIPTS), default=None,
                    help="run only these scripts")
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    ap.add_argument("--markdown", action="store_true",
                    help="print the table as Markdown, with each figure's command (for the README)")
    ap.add_argument("--verbose", action="store_true", help="also print each result in full")
    return ap


def script_argv(name, args):
    """list of str: the arguments ``run_all`` gives script ``name``."""
    argv = list(SCRIPTS[name])
    if args.quick or args.tiny:
        argv.append("--quick")
    if args.tiny:
        argv += TINY[name] + ["--repeats", "1", "--warmup", "0"]
    if args.repeats is not None:
        argv += ["--repeats", str(args.repeats)]
    if args.warmup is not None:
        argv += ["--warmup", str(args.warmup)]
    return argv


def run_script(name, args, log):
    """Run ``bench_<name>``; return ``(results, agreement ok, error text or None, seconds)``."""
    t0 = time.perf_counter()
    try:
        mod = importlib.import_module(f"bench_{name}")
        parser = harness.make_parser(mod.__doc__.splitlines()[0], mod.add_args)
        sargs = harness.parse(parser, script_argv(name, args))
        results, ok = mod.run(sargs, log)
        return results, bool(ok), None, time.perf_counter() - t0
    except Exception:  # noqa: BLE001 - reported in the table, the others still run
        return [], False, traceback.format_exc(), time.perf_counter() - t0


def command(name, args):
    """str: the command line that runs script ``name`` as ``run_all`` ran it."""
    return " ".join(["python", f"benchmarks/bench_{name}.py"] + script_argv(name, args))


def table(rows, markdown=False, commands=None):
    """str: the results table (one row per figure: script, figure, median, range, target, status).

    ``markdown``: a Markdown table whose first column is the command (``commands[script]``).
    """
    head = ("script", "figure", "median", "range", "target", "status")
    if markdown:
        head = ("command",) + head[1:]
    body = []
    for script, r, ok in rows:
        if markdown:
            script = f"`{commands[script]}`"
        if r is None:
            body.append((script, "(script raised, see above)", "-", "-", "-", "ERROR"))
            continue
        fmt = harness.fmt_value
        status = "-" if r.passed is None else ("pass" if r.passed else "FAIL")
        if not ok:
            status += " (agreement FAIL)"
        target = "-" if r.target is None else f"{r.sense} {fmt(r.target, r.unit)}"
        body.append((script, r.name, fmt(r.value, r.unit),
                     f"{fmt(r.spread[0], r.unit).split()[0]} - {fmt(r.spread[1], r.unit).split()[0]}", target, status))
    if markdown:
        return "\n".join("| " + " | ".join(map(str, cells)) + " |"
                         for cells in [head, ["---"] * len(head)] + body)
    widths = [max(len(str(x[i])) for x in [head] + body) for i in range(len(head))]
    line = lambda cells: "  ".join(str(c).ljust(w) for c, w in zip(cells, widths)).rstrip()  # noqa: E731
    return "\n".join([line(head), line(["-" * w for w in widths])] + [line(b) for b in body])


def main(argv=None):
    ap = _parser()
    args = ap.parse_args(argv)
    if (args.repeats is not None and args.repeats < 1) or (args.warmup is not None and args.warmup < 0):
        ap.error(f"--repeats must be >= 1 and --warmup >= 0, got {args.repeats} and {args.warmup}")
    log = (lambda *a, **k: None) if args.json else print
    names = args.only or list(SCRIPTS)
    rows, report, crashed = [], {}, False
    with harness.blas_limit(args.blas_threads):
        env = harness.environment()
        log(harness.format_environment(env))
        for name in names:
            log(f"== bench_{name}.py {' '.join(script_argv(name, args))}")
            results, ok, err, secs = run_script(name, args, log)
            if err is not None:
                crashed = True
                log(err)
                rows.append((name, None, False))
            for r in results:
                if args.verbose:
                    log(r.line())
                rows.append((name, r, ok))
            report[name] = {"results": [r.to_dict() for r in results], "agreement": ok,
                            "error": err, "seconds": secs}
            log(f"   ({secs:.1f} s)")
    env["loadavg_after"] = harness.loadavg()
    if args.json:
        print(json.dumps({"environment": env, "scripts": report}, indent=1))
    else:
        print()
        print(table(rows, markdown=args.markdown, commands={n: command(n, args) for n in names}))
        sizes = "tiny" if args.tiny else "quick" if args.quick else "full"
        print(f"\nfigures: medians over each script's interleaved repeats ({sizes} sizes); "
              f"range: min - max over the repeats; load average after: "
              f"{harness.fmt_load(env['loadavg_after'])}")
    return 1 if crashed else 0


if __name__ == "__main__":
    sys.exit(main())
