"""``platoon simulate NAME_OR_FILE [--seed N] [--set key=value ...] [--out DIR] [--json]``.

Runs a scenario (a shipped name or a TOML file) and writes, under ``--out``:
``result.nc`` (netCDF with provenance), ``summary.json``, ``scenario.toml`` (the effective
scenario, overrides applied) and the plots (``trajectories.png``, ``errors.png``,
``covariance.png``, ``separation.png``; ``platoon.gif`` with ``--gif``). ``--json`` prints
the summary on stdout. A progress bar goes to stderr when it is a terminal (never with
``--quiet``). Before any work: the seed (0 .. 2**64 - 1), the scenario, the memory the run needs
(:func:`platoon.memory.check_memory`) and ``--out`` (a folder: missing, empty, or holding an
earlier ``platoon simulate`` run, whose files are removed first; anything else is refused) are
checked; every file is written atomically.

A scenario with an ``[airspace]`` table runs with its separation and conformance monitors
(:func:`platoon.monitors.monitors_for`, every ``recording.monitor_interval_s``), their reports in
``summary.json``. A large fleet (``recording.stream``, by default above 1,000 agents) streams
its records while it runs into ``result.chunks/chunk-NNNNNN.nc`` (one chunk in memory; a killed
run keeps every finished chunk, read with :func:`platoon.results.open_chunks`) instead of
``result.nc``, without plots; its ``summary.json`` aggregates the fleet.
"""
from __future__ import annotations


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
    p.add_argument("--out", default=None,
                   help="output folder: new, empty, or an earlier `platoon simulate` run, which is "
                   "replaced (default: results/simulate/NAME)")
    p.add_argument("--json", action="store_true", help="print summary.json on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--gif", action="store_true", help="also write an animation platoon.gif")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="shard the platoons by region over N local Dask worker processes "
                   "(needs random_streams = \"platoon\" and estimator.scope = \"platoon\")")
    p.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="shard over the workers of a running Dask scheduler (tcp://host:8786)")
    p.set_defaults(func=run)


#: What a run writes into its ``--out`` folder (a rerun into the same folder replaces them).
OWNED = ("result.nc", "result.chunks", "summary.json", "scenario.toml", "*.png", "*.gif", "*.json",
         "*.nc")


def run(args) -> int:
    from analysis.checks import check_seed
    from analysis.files import write_text_atomic
    from platoon.cli import UsageError
    from platoon.commands import show_progress
    from platoon.config import load_scenario, parse_overrides
    from platoon.memory import check_memory
    from platoon.parallel import check_thread_environment

    check_thread_environment()
    if args.seed is not None:
        check_seed(args.seed, "--seed")
    if args.workers is not None and (args.workers < 1):
        raise UsageError(f"--workers must be an integer >= 1, got {args.workers}")
    if args.workers is not None and args.scheduler is not None:
        raise UsageError("give --workers (a local cluster) or --scheduler (an existing one), not both")
    config = load_scenario(args.scenario, parse_overrides(args.overrides))
    sharded = args.workers is not None or args.scheduler is not None
    if sharded:
        return _run_sharded(args, config)
    check_memory(config)
    out = _out_dir(args, config)

    from platoon.monitors import monitors_for
    from platoon.simulate import simulate

    progress = show_progress(args.quiet)
    monitors = monitors_for(config) if config.airspace is not None else ()
    write_text_atomic(out / "scenario.toml", config.to_toml())
    if config.streamed:
        chunks = out / "result.chunks"
        chunks.mkdir()
        result = simulate(config, seed=args.seed, progress=progress, monitors=monitors, stream_to=chunks)
        summary = result.summary()
    else:
        result = simulate(config, seed=args.seed, progress=progress, monitors=monitors)
        result.to_netcdf(out / "result.nc")
        summary = result.summary()
        if monitors:
            summary["monitors"] = result.monitors
        if not args.no_plots:
            summary["figures"] = _plots(result, out, gif=args.gif)
    written = "result.chunks/" if config.streamed else "result.nc"
    return _report(out, summary, args.json, lambda: (
        f"wrote {out}/ ({written}, summary.json); {summary['n_agents']} agents, "
        f"real-time factor {summary['real_time_factor']:.2f}; collisions: {summary['collisions']}, "
        f"min separation {_fmt_m(summary['min_separation_m'])}, "
        f"wall time {summary['wall_time_s']:.1f} s"))


def _run_sharded(args, config) -> int:
    """``--workers`` / ``--scheduler``: the run sharded by region (:mod:`platoon.shard`)."""
    from analysis.files import write_text_atomic
    from platoon.parallel import close_dask
    from platoon.shard import check_sharding, connect, simulate_sharded

    client = connect(scheduler=args.scheduler) if args.scheduler else None
    try:
        workers = args.workers
        if workers is None:
            workers = max(1, len(client.scheduler_info()["workers"]))
        check_sharding(config, workers)
        out = _out_dir(args, config)
        if client is None:
            client = connect(workers=workers)
        write_text_atomic(out / "scenario.toml", config.to_toml())
        chunks = out / "result.chunks" if config.streamed else None
        if chunks is not None:
            chunks.mkdir()
        summary = simulate_sharded(config, client, workers=workers, seed=args.seed, stream_to=chunks)
    finally:
        if client is not None:
            close_dask(client, None if args.scheduler else getattr(client, "cluster", None))
    written = "summary.json, result.chunks/shard-*/" if config.streamed else "summary.json"
    return _report(out, summary, args.json, lambda: (
        f"wrote {out}/ ({written}); {summary['n_agents']} agents on "
        f"{summary['sharding']['shards']} shards, real-time factor "
        f"{summary['real_time_factor']:.2f}; collisions: {summary['collisions']}, "
        f"wall time {summary['wall_time_s']:.1f} s"))


def _out_dir(args, config):
    """The checked ``--out`` folder (default ``results/simulate/<scenario name>``).

    Parameters
    ----------
    args : argparse.Namespace
        Parsed arguments of :func:`register` (``out``).
    config : platoon.config.ScenarioConfig
        The scenario, for the default folder's name.

    Returns
    -------
    pathlib.Path
        From :func:`analysis.files.check_output_dir` (an earlier run's files removed).
    """
    from pathlib import Path

    from analysis.files import check_output_dir

    out = Path(args.out) if args.out else Path("results") / "simulate" / config.name
    return check_output_dir(out, owned=OWNED, command="platoon simulate")


def _report(out, summary, as_json, line):
    """Write ``summary.json`` into ``out``, then print it (``--json``) or the one-line report.

    Parameters
    ----------
    out : pathlib.Path
        The output folder.
    summary : dict
        The run's summary (JSON-serializable, NumPy scalars as floats).
    as_json : bool
        Print the summary as JSON instead of the line.
    line : callable
        Returns the one-line report; called only without ``as_json``.

    Returns
    -------
    int
        Exit status (0).
    """
    import json

    from analysis.files import write_json_atomic

    write_json_atomic(out / "summary.json", summary, indent=2, default=float)
    if as_json:
        print(json.dumps(summary, indent=2, default=float))
    else:
        print(line())
    return 0


def _plots(result, out, gif=False):
    import matplotlib.pyplot as plt

    from platoon import plotting

    figures = []

    from analysis.files import atomic_path

    def save(fig, name):
        fig.tight_layout()
        with atomic_path(out / name) as tmp:
            fig.savefig(tmp, dpi=110)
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
