"""``platoon simulate NAME_OR_FILE [--seed N] [--set key=value ...] [--out DIR] [--json]``.

Runs a scenario (a shipped name or a TOML file) and writes, under ``--out``:
``result.nc`` (netCDF with provenance), ``summary.json``, ``scenario.toml`` (the effective
scenario, overrides applied) and the plots (``trajectories.png``, ``errors.png``,
``covariance.png``, ``separation.png``; ``platoon.gif`` with ``--gif``). ``--json`` prints
the summary on stdout. A progress bar goes to stderr when it is a terminal (never with
``--quiet``).
"""
from __future__ import annotations

import sys


def register(sub):
    p = sub.add_parser(
        "simulate",
        help="run a scenario (truth, sensors, EKF, guidance) and write results and plots",
        description="Run a scenario: a shipped name (figure8, gps-gap, separation, leader-stop, "
        "dynamic-separation, ...) or a TOML file. Writes result.nc, summary.json, "
        "scenario.toml and PNG plots into --out.",
    )
    p.add_argument("scenario", metavar="NAME_OR_FILE", help="shipped scenario name or .toml file")
    p.add_argument("--seed", type=int, default=None, help="seed (default: the scenario's)")
    p.add_argument("--set", action="append", dest="overrides", default=[], metavar="KEY=VALUE",
                   help="override a scenario key, e.g. guidance.velocity=upstream (repeatable)")
    p.add_argument("--out", default=None, help="output folder (default: results/simulate/NAME)")
    p.add_argument("--json", action="store_true", help="print summary.json on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--gif", action="store_true", help="also write an animation platoon.gif")
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    from pathlib import Path

    from platoon.cli import UsageError
    from platoon.config import load_scenario, parse_overrides

    if args.seed is not None and args.seed < 0:
        raise UsageError(f"--seed must be an integer >= 0, got {args.seed}")
    config = load_scenario(args.scenario, parse_overrides(args.overrides))
    out = Path(args.out) if args.out else Path("results") / "simulate" / config.name
    out.mkdir(parents=True, exist_ok=True)

    from platoon.simulate import simulate

    progress = (not args.quiet) and sys.stderr.isatty()
    result = simulate(config, seed=args.seed, progress=progress)
    result.to_netcdf(out / "result.nc")
    (out / "scenario.toml").write_text(config.to_toml())
    summary = result.summary()
    if not args.no_plots:
        summary["figures"] = _plots(result, out, gif=args.gif)
    tmp = out / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2, default=float))
    tmp.replace(out / "summary.json")
    if args.json:
        print(json.dumps(summary, indent=2, default=float))
    else:
        print(f"wrote {out}/ (result.nc, summary.json); collisions: {summary['collisions']}, "
              f"min separation {_fmt_m(summary['min_separation_m'])}, "
              f"wall time {summary['wall_time_s']:.1f} s")
    return 0


def _plots(result, out, gif=False):
    import matplotlib.pyplot as plt

    from platoon import plotting

    figures = []

    def save(fig, name):
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        figures.append(name)

    ax = plotting.plot_trajectories(result)
    save(ax.figure, "trajectories.png")
    save(plotting.plot_errors(result, platoon=0).figure, "errors.png")
    ax = plotting.plot_covariance(result, platoon=0, quantity="sigma", axis="x")
    save(ax.figure, "covariance.png")
    if result.dataset.sizes["agent"] > 1:
        save(plotting.plot_separation(result, platoon=0).figure, "separation.png")
    if gif:
        plotting.animate_platoon(result, out / "platoon.gif")
        figures.append("platoon.gif")
    return figures


def _fmt_m(value):
    """A distance for the one-line report (m), or "n/a" for a single agent (no pair)."""
    try:
        return f"{float(value):.2f} m"
    except (TypeError, ValueError):
        return "n/a"
