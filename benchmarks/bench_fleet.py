"""Fleet speed: the ``layers`` scenario (12 platoons, 108 agents, full EKF) against real time.

Prints the wall time and the real-time factor (simulated s per wall s; the issue's target is
>= 100 on a 2-core machine), and, as a reference measured in the same run, the same 12
platoons simulated one at a time (a Python loop over platoons), to show what batching the
per-platoon filters gains. Also the fleet-wide filter (one EKF over all agents).

    python benchmarks/bench_fleet.py [--duration 600] [--reference-duration 60]
"""
import argparse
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
    args = ap.parse_args(argv)
    load_functions()  # not timed: generated functions are loaded once per process
    cfg = load_scenario(args.scenario, overrides={"duration_s": args.duration})
    agents = sum(p.agents for p in cfg.platoons)
    wall, res = _run(cfg, monitors_for(cfg))
    rtf = args.duration / wall
    print(f"{args.scenario}: {cfg.n_platoons} platoons, {agents} agents, {args.duration:g} s "
          f"simulated, dt {cfg.dt_s:g} s, per-platoon EKFs batched, monitors on")
    print(f"  wall {wall:.2f} s   real-time factor {rtf:.1f}x   target 100x: "
          f"{'met' if rtf >= 100 else 'NOT met'} (ratio to target {rtf / 100:.2f})")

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
