"""City scale: the ``metro`` scenario at 10^3, 10^4 and 10^5 agents against real time.

For each size (platoons of 8-10 agents, per-platoon EKFs, leader GPS every 30 s, separation
and conformance monitors on, records every 1 s streamed to a temporary folder above 1,000
agents, as ``platoon simulate metro`` runs it) one child process runs ``--duration`` simulated
seconds and prints: wall time per simulated second, real-time factor (RTF, simulated s per wall
s; target >= 1 at 10^5 agents), microseconds per agent-step, peak resident memory (target
<= 4 GiB at 10^5), the setup time (scenario, initial states, filters; not in the RTF), and the
share of each stage of :meth:`platoon.simulate.Simulation.step` (truth, guidance, predict,
measurements, correct, monitor, record, ...; the recorder's chunk writes count in ``record``).

Measured in the same child, right after: the movement-only reference, the same agents'
kinematics alone in plain NumPy (Eq. 4 with constant commands, what a traffic simulator
without estimation does, one vectorized update per step), so that ``toolkit / movement`` is the
cost of guidance, sensing, estimation and monitoring as a ratio.

    python benchmarks/bench_scale.py [--sizes 1000 10000 100000] [--duration 20] [--quick]
        [--repeats 5] [--json] [--huge]

Each size runs ``--repeats`` times (the sizes in turn, each run a fresh child process, after
``--warmup`` short runs of at most 2 s): the real-time factor is that of the median wall time,
its range over the rounds; the peak memory the largest of the rounds.

``--huge`` adds 10^6 agents (``airspace.platoons = 111112``) sharded over ``--workers``
(default 2) local Dask workers (:mod:`platoon.shard`): wall time, RTF and the peak resident
memory of each worker (target <= 8 GiB each).
"""
from __future__ import annotations

import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import harness  # noqa: E402

RTF_TARGET = 1.0
RSS_TARGET_GIB = 4.0
STAGES = ("separation", "guidance", "truth", "predict", "measurements", "correct", "monitor", "record")


def add_args(ap):
    ap.add_argument("--sizes", type=int, nargs="+", default=None,
                    help="agent counts (default 1000 10000 100000; 1000 10000 with --quick)")
    ap.add_argument("--duration", type=float, default=None,
                    help="simulated time per size (s; 20, 5 with --quick)")
    ap.add_argument("--huge", action="store_true", help="also 10^6 agents sharded on Dask")
    ap.add_argument("--workers", type=int, default=2, help="Dask workers of --huge (default 2)")
    ap.add_argument("--one", type=int, default=None, help=argparse_suppress())


def argparse_suppress():
    import argparse

    return argparse.SUPPRESS


def _child(agents, duration):
    """Run one size in this process; returns a dict of measurements (printed as JSON)."""
    import resource

    import numpy as np

    from platoon.config import load_scenario
    from platoon.loader import load_functions
    from platoon.monitors import monitors_for
    from platoon.simulate import OVERLAP_MIN_SLOTS, Simulation

    fns = load_functions()
    platoons = max(1, math.ceil(agents / 9))
    t0 = time.perf_counter()
    cfg = load_scenario("metro", {"airspace.platoons": platoons, "duration_s": duration})
    folder = tempfile.mkdtemp(prefix="bench-scale-") if cfg.streamed else None
    sim = Simulation(cfg, seed=cfg.seed, monitors=monitors_for(cfg), functions=fns, stream_to=folder)
    setup = time.perf_counter() - t0
    spent = dict.fromkeys(STAGES, 0.0)
    for name in STAGES:
        fn = getattr(sim, name)

        def timed(*a, _fn=fn, _name=name, **k):
            t = time.perf_counter()
            try:
                return _fn(*a, **k)
            finally:
                spent[_name] += time.perf_counter() - t
        setattr(sim, name, timed)
    per_s = max(1, round(1.0 / cfg.dt_s))
    trace = []  # resident memory (bytes) after every simulated second
    t1 = time.perf_counter()
    for k in range(sim.T):
        sim.step()
        if (k + 1) % per_s == 0:
            trace.append(_rss_now())
    t_fin = time.perf_counter()
    sim.finish()
    finish = time.perf_counter() - t_fin
    spent["record"] += finish
    wall = time.perf_counter() - t1
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024

    # Movement only: Eq. 4 for the same agents, constant commands, one update per step.
    n, T, dt = cfg.n_agents, sim.T, cfg.dt_s
    x = np.asarray(sim.x[sim.active]).copy()
    v = np.full(n, 30.0)
    om = np.full(n, 0.01)
    t2 = time.perf_counter()
    for _ in range(T):
        psi = x[:, 3]
        x[:, 0] += dt * v * np.cos(psi)
        x[:, 1] += dt * v * np.sin(psi)
        x[:, 3] = psi + dt * om
    movement = time.perf_counter() - t2
    return {"agents": n, "platoons": cfg.n_platoons, "duration_s": duration, "steps": T,
            "setup_s": setup, "wall_s": wall, "stages_s": spent, "peak_rss_bytes": peak,
            "movement_s": movement, "streamed": cfg.streamed, "rss_trace_bytes": trace,
            "overlap": sim.B * sim.n >= OVERLAP_MIN_SLOTS and os.cpu_count() > 1}


def _rss_now():
    """int: current resident set size of this process (bytes), from /proc (0 elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * 4096
    except OSError:  # pragma: no cover - not Linux
        return 0


def memory_growth(trace, duration):
    """Resident-memory growth over a run, from the trace of :func:`_child`.

    Parameters
    ----------
    trace : list of int
        Resident set size (bytes) after each simulated second.
    duration : float
        Simulated time (s).

    Returns
    -------
    tuple of float
        ``(rss at 10 % of the run, rss at the end, growth per simulated minute)`` in GiB, from
        the 10 % mark on (the first seconds fill the buffers of the first chunk).
    """
    if len(trace) < 2:
        return (float("nan"),) * 3
    i0 = max(0, len(trace) // 10 - 1)
    a, b = trace[i0] / 2**30, trace[-1] / 2**30
    span = (len(trace) - 1 - i0) / 60.0
    return a, b, (b - a) / span if span > 0 else float("nan")


def _child_huge(workers, duration):
    """10^6 agents sharded over ``workers`` local Dask workers; wall time and peak RSS each."""
    from distributed import Client, LocalCluster

    from platoon.config import load_scenario
    from platoon.parallel import close_dask
    from platoon.shard import simulate_sharded

    cfg = load_scenario("metro", {"airspace.platoons": 111112, "duration_s": duration})
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                           memory_limit=0)
    client = Client(cluster)
    try:
        t = time.perf_counter()
        summary = simulate_sharded(cfg, client, workers=workers)
        wall = time.perf_counter() - t

        def peak():
            import resource

            return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        peaks = list(client.run(peak).values())
    finally:
        close_dask(client, cluster)
    return {"agents": summary["n_agents"], "wall_s": wall, "worker_peak_rss_bytes": peaks,
            "duration_s": duration}


def _run_child(agents, duration):
    proc = subprocess.run([sys.executable, __file__, "--one", str(agents), "--duration", str(duration)],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{agents} agents: child failed: {proc.stderr.strip()[-400:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _describe(m, duration):
    """The note of one child's measurements (the median round's)."""
    wall, steps, n = m["wall_s"], m["steps"], m["agents"]
    shares = ", ".join(f"{k} {100 * v / wall:.0f}%" for k, v in
                       sorted(m["stages_s"].items(), key=lambda kv: -kv[1]) if v > 0)
    note = (f"{n} agents ({m['platoons']} platoons), {duration:g} s simulated, "
            f"{'streamed' if m['streamed'] else 'in memory'}: wall {wall / duration:.3f} s per "
            f"simulated s, {1e6 * wall / (n * steps):.2f} us per agent-step, peak RSS "
            f"{m['peak_rss_bytes'] / 2**30:.2f} GiB, setup {m['setup_s']:.1f} s (not timed); stages: {shares}"
            f"{' (predict on a second thread beside truth and measurements)' if m.get('overlap') else ''}; "
            f"movement-only numpy {1e6 * m['movement_s'] / (n * steps):.3f} us per agent-step, "
            f"toolkit / movement {wall / m['movement_s']:.0f}x")
    a, b, slope = memory_growth(m.get("rss_trace_bytes", []), duration)
    if a == a:
        note += (f"; resident memory {a:.2f} GiB at 10 % of the run, {b:.2f} GiB at the end "
                 f"({slope * 1024:+.1f} MiB per simulated minute)")
    return note


def run(args, log=print):
    sizes = args.sizes or ([1000, 10000] if args.quick else [1000, 10000, 100000])
    duration = harness.pick(args.duration, 20.0, 5.0, args)
    if duration <= 0 or any(s < 1 for s in sizes):
        raise ValueError(f"--duration must be > 0 and --sizes >= 1, got {duration} and {sizes}")
    from platoon.config import load_scenario

    for agents in sizes:  # the metro layout's limits, before any child starts (one line, exit 2)
        load_scenario("metro", {"airspace.platoons": max(1, math.ceil(agents / 9)), "duration_s": duration})
    # Warm-up rounds are short runs (compiled caches, generated functions on disk); the timed
    # rounds go through the sizes in turn, each a fresh child process.
    for _ in range(args.warmup):
        for agents in sizes:
            _run_child(agents, min(duration, 2.0))
    runs = {agents: [] for agents in sizes}
    for r in range(args.repeats):
        for agents in sizes:
            m = _run_child(agents, duration)
            runs[agents].append(m)
            log(f"   round {r + 1}/{args.repeats}: {m['agents']} agents, real-time factor "
                f"{duration / m['wall_s']:.2f}")
    results = []
    for agents in sizes:
        ms = sorted(runs[agents], key=lambda m: m["wall_s"])
        med = ms[(len(ms) - 1) // 2]  # the median round (the lower one of an even count)
        walls = [m["wall_s"] for m in ms]
        wall = float(statistics.median(walls))
        rtf = duration / wall
        n = med["agents"]
        big = n >= 100000
        results.append(harness.Result(
            name=f"metro {n} agents: real-time factor", target=RTF_TARGET if big else None,
            sense=">=", value=rtf, spread=(duration / walls[-1], duration / walls[0]), unit="sim s/s",
            medians={"simulate": wall}, spreads={"simulate": (walls[0], walls[-1])},
            repeats=len(walls), note=_describe(med, duration)))
        if big:
            peaks = [m["peak_rss_bytes"] / 2**30 for m in ms]
            results.append(harness.Result(
                name=f"metro {n} agents: peak resident memory", target=RSS_TARGET_GIB, sense="<=",
                value=max(peaks), spread=(min(peaks), max(peaks)), unit="GiB", repeats=len(peaks),
                note="the largest over the rounds"))
    if args.huge:
        proc = subprocess.run([sys.executable, __file__, "--one-huge", str(args.workers), "--duration",
                               str(duration)], capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"--huge: child failed: {proc.stderr.strip()[-400:]}")
        m = json.loads(proc.stdout.strip().splitlines()[-1])
        rtf = duration / m["wall_s"]
        peak = max(m["worker_peak_rss_bytes"]) / 2**30
        results.append(harness.Result(
            name=f"metro {m['agents']} agents on {args.workers} Dask workers: real-time factor",
            target=None, sense=">=", value=rtf, spread=(rtf, rtf), unit="sim s/s",
            medians={"sharded": m["wall_s"]}, spreads={"sharded": (m["wall_s"], m["wall_s"])}, repeats=1,
            note=f"wall {m['wall_s']:.1f} s for {duration:g} s simulated"))
        results.append(harness.Result(
            name=f"metro {m['agents']} agents: peak resident memory per worker", target=8.0, sense="<=",
            value=peak, spread=(peak, peak), unit="GiB", repeats=1))
        for r in results[-2:]:
            log(r.line())
    return results, True


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if "--one-huge" in argv:
        workers = int(argv[argv.index("--one-huge") + 1])
        duration = float(argv[argv.index("--duration") + 1])
        print(json.dumps(_child_huge(workers, duration)))
        return 0
    if "--one" in argv:
        i = argv.index("--one")
        agents = int(argv[i + 1])
        duration = float(argv[argv.index("--duration") + 1])
        print(json.dumps(_child(agents, duration)))
        return 0
    return harness.main_for(__doc__.splitlines()[0], add_args, run, argv)


if __name__ == "__main__":
    sys.exit(main())
