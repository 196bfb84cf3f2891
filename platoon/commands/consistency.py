"""``platoon consistency NAME_OR_FILE --runs N --seed S [--kinds ...] [--set k=v] --out DIR``.

Seeded Monte Carlo of a scenario for each estimator kind (:mod:`platoon.consistency`), in this
process or on Dask (``--workers N`` for a local cluster, ``--scheduler ADDRESS`` for an existing
one). Writes ``consistency.nc`` (ANEES over time per agent and kind, NIS per measurement kind),
``consistency.png`` (ANEES with the two-sided 95 % chi-square band, one panel per kind) and
``consistency.json`` (also on stdout with ``--json``). Before any work: the seed
(0 .. 2**64 - 1, also for the last run's ``S + N - 1``), the kinds and overrides, then ``--out``
(:func:`analysis.files.check_output_dir`: missing, empty, or holding an earlier
``platoon consistency`` run, which is replaced; anything else is refused).
"""
from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``consistency`` parser.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subparsers of the ``platoon`` command.
    """
    p = sub.add_parser(
        "consistency",
        help="Monte Carlo ANEES of the estimator kinds against the chi-square band",
        description="Run a scenario N times (seeds S..S+N-1) for each estimator kind and compare "
        "the run-averaged x-y NEES (ANEES) with its two-sided 95 %% chi-square band. Writes "
        "consistency.nc, consistency.png and consistency.json into --out.",
    )
    p.add_argument("scenario", metavar="NAME_OR_FILE", help="shipped scenario name or .toml file")
    p.add_argument("--runs", type=int, required=True, help="runs per kind (>= 2)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first run (default: %(default)s)")
    p.add_argument("--kinds", default="ekf/euler,ekf,oc-ekf,invariant",
                   help="comma-separated estimator kinds, each optionally KIND/PREDICTION "
                        "(ekf/euler is the paper's filter; default: %(default)s)")
    p.add_argument("--set", action="append", dest="overrides", default=[], metavar="KEY=VALUE",
                   help="override a scenario key for every run (repeatable)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--json", action="store_true", help="print consistency.json on stdout")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=None,
                   help="run on a local Dask cluster of N worker processes")
    g.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on an existing Dask scheduler")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


#: What one run writes into ``--out`` (a folder holding anything else is refused).
OWNED = ("consistency.nc", "consistency.png", "consistency.json")


def run(args: argparse.Namespace) -> int:
    """Run the command.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed arguments of :func:`register`.

    Returns
    -------
    int
        Exit status (0).
    """
    import json

    from analysis.checks import check_seed
    from analysis.files import check_output_dir
    from platoon.commands import check_workers, show_progress
    from platoon.config import parse_overrides
    from platoon.consistency import check_consistency_inputs, find_consistency, write_consistency

    check_seed(args.seed, "--seed")
    check_workers(args.workers)
    overrides = parse_overrides(args.overrides)
    # Every input is checked before --out is touched: a refused run creates nothing.
    check_consistency_inputs(args.scenario, runs=args.runs, seed=args.seed, kinds=args.kinds,
                             overrides=overrides)
    out = check_output_dir(args.out, owned=OWNED, command="platoon consistency")
    ds = find_consistency(args.scenario, runs=args.runs, seed=args.seed, kinds=args.kinds,
                          overrides=overrides, workers=args.workers, scheduler=args.scheduler,
                          progress=show_progress(args.no_progress))
    summary = write_consistency(ds, out)
    _plot(ds, out)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        lo, hi = summary["band"]
        print(f"wrote {out}/ (consistency.nc, consistency.png, consistency.json); "
              f"{summary['runs']} runs, band {lo:.2f}-{hi:.2f}")
        for k, v in summary["kinds"].items():
            an = [a["anees"] for a in v["agents"]]
            fr = [a["fraction_in_band"] for a in v["agents"]]
            print(f"  {k:>9}: ANEES {min(an):.2f}-{max(an):.2f}, in band "
                  f"{min(fr):.2f}-{max(fr):.2f} of the time")
    return 0


def _plot(ds, out) -> None:
    import matplotlib.pyplot as plt

    from analysis.files import save_figure_atomic
    from platoon.plotting import plot_consistency

    axes = plot_consistency(ds)
    fig = axes[0].figure
    try:
        fig.tight_layout()
        save_figure_atomic(fig, out / "consistency.png", dpi=110)
    finally:
        plt.close(fig)
