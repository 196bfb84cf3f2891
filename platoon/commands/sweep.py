"""``platoon sweep SPEC.toml --out RESULTS.nc [--scheduler ADDRESS] [--workers N]``.

Exit status: 0 when every case is stored and none failed; 1 when some cases failed (the count
on stderr; their errors in the Dataset) or ``--max-cases`` left some to a later run; 2 for a
usage error found before any work (a bad spec, ``--out``, or a scheduler that does not answer).
"""
from __future__ import annotations

import sys


def register(sub):
    p = sub.add_parser(
        "sweep",
        help="run a grid or Monte Carlo sweep over scenario values on Dask",
        description="Run every case of a sweep spec (a grid and/or Monte Carlo design over "
        "scenario values, times seeds) on a Dask cluster, storing each case as it finishes in "
        "RESULTS.nc.parts/, and write one xarray Dataset (a dimension per swept value, the "
        "summary metrics as variables) to netCDF. Started again with the same command, a sweep "
        "computes only the cases not yet stored.",
    )
    p.add_argument("spec", help="sweep spec (TOML)")
    p.add_argument("--out", required=True,
                   help="netCDF file to write (RESULTS.nc; an existing one must be a sweep's result)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="address of an existing Dask scheduler (default: a local cluster)")
    p.add_argument("--workers", type=int, default=2,
                   help="worker processes of the local cluster (default: %(default)s)")
    p.add_argument("--keep-failed", action="store_true",
                   help="do not compute again the cases stored as failed by an earlier run")
    p.add_argument("--max-cases", type=int, default=None, metavar="N",
                   help="compute at most N cases in this run (the rest stay for a later run)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from platoon.commands import check_workers
    from platoon.sweep import check_scheduler, check_sweep_out, run_sweep

    check_workers(args.workers)
    check_sweep_out(args.out, what="--out")  # before any work, named as on the command line
    if args.scheduler is not None:
        check_scheduler(args.scheduler)
    outcome = run_sweep(
        args.spec, args.out, scheduler=args.scheduler, workers=args.workers,
        retry_failed=not args.keep_failed, max_cases=args.max_cases,
        progress=not args.no_progress,
    )
    print(
        f"wrote {outcome.out}: {outcome.total} cases, {outcome.computed} computed now, "
        f"{outcome.skipped} already stored, {outcome.failed} failed"
        + ("" if outcome.complete else " (incomplete: run again to finish)")
    )
    if outcome.failed:
        print(f"platoon: {outcome.failed} of {outcome.total} cases failed (their messages are in "
              f"the 'error' variable of {outcome.out}); a rerun retries them", file=sys.stderr)
    return 0 if outcome.complete and not outcome.failed else 1
