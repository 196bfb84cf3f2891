"""Fleet speed: the ``layers`` scenario (12 platoons, 108 agents, full EKF) against real time.

Prints the wall time of ``simulate()`` (monitors on, the dataset assembled: as a user runs
it) and the real-time factor (simulated s per wall s; the issue's target is >= 100 on a
2-core machine) of each of ``--repeat`` runs, their best and median, and, as a reference
measured in the same run, the same 12 platoons simulated one at a time (a Python loop over
platoons), to show what batching the per-platoon filters gains. Also the fleet-wide filter
(one EKF over all agents). Not timed: one warm-up run of 1 simulated second, which loads the
generated functions and imports what the dataset assembly needs (xarray imports dask on its
first Dataset, ~0.4 s once per process); its wall time is printed as the cold-start cost.

    python benchmarks/bench_fleet.py [--duration 600] [--repeat 3] [--reference-duration 60]
"""
import argparse
import statistics
import time

from platoon.config import load_scenario
from platoon.loader import load_functions
from platoon.monitors import monitors_for
from platoon.simulate import simulate


def _run(cfg, monitors=()):
    t0 = time.perf_counter()
    res = simulate(cfg, monitors=monitors)
    return time.perf_counter() - t0, res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0, help="simulated time (s)")
    ap.add_argument("--reference-duration", type=float, default=60.0,
                    help="simulated time of the per-platoon loop reference (s)")
    ap.add_argument("--scenario", default="layers")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs of the main measurement")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    load_functions()  # not timed: generated functions are loaded once per process
    warm = load_scenario(args.scenario, overrides={"duration_s": 1.0})
    _run(warm, monitors_for(warm))
    cold = time.perf_counter() - t0
    cfg = load_scenario(args.scenario, overrides={"duration_s": args.duration})
    agents = sum(p.agents for p in cfg.platoons)
    print(f"{args.scenario}: {cfg.n_platoons} platoons, {agents} agents, {args.duration:g} s "
          f"simulated, dt {cfg.dt_s:g} s, EKF update {cfg.estimator.update_interval_s:g} s, "
          f"radar topology {cfg.sensors.topology!r}, per-platoon EKFs batched, monitors on")
    print(f"  warm-up (load functions, imports, 1 s simulated; not timed): {cold:.2f} s")
    walls = []
    for k in range(args.repeat):
        wall, res = _run(cfg, monitors_for(cfg))
        walls.append(wall)
        print(f"  run {k + 1}: wall {wall:.2f} s   real-time factor {args.duration / wall:.1f}x")
    best, med = min(walls), statistics.median(walls)
    rtf = args.duration / med
    print(f"  best {best:.2f} s ({args.duration / best:.1f}x), median {med:.2f} s ({rtf:.1f}x); "
          f"target 100x: {'met' if rtf >= 100 else 'NOT met'} by the median "
          f"(ratio to target {rtf / 100:.2f})")

    ref_cfg = load_scenario(args.scenario, overrides={"duration_s": args.reference_duration})
    batched, _ = _run(ref_cfg)
    looped = 0.0
    import dataclasses

    for p in ref_cfg.platoons:
        one = dataclasses.replace(ref_cfg, platoons=(p,), airspace=None)
        w, _ = _run(one)
        looped += w
    print(f"  reference ({args.reference_duration:g} s): batched {batched:.2f} s, one platoon at "
          f"a time {looped:.2f} s -> batching speed-up {looped / batched:.2f}x")

    fleet_cfg = load_scenario(args.scenario, overrides={"duration_s": args.reference_duration,
                                                        "estimator.scope": "fleet"})
    wf, _ = _run(fleet_cfg)
    print(f"  fleet-wide EKF ({args.reference_duration:g} s): wall {wf:.2f} s, real-time factor "
          f"{args.reference_duration / wf:.1f}x, {wf / batched:.2f}x the per-platoon filters")


if __name__ == "__main__":
    main()
