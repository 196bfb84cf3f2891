"""Fleet speed: the ``layers`` scenario (12 platoons, 108 agents, full EKF) against real time.

Prints the real-time factor (simulated s per wall s; target >= 100 on a 2-core machine, by the
median) of ``simulate()`` as a user runs it (monitors on, the dataset assembled), over
``--repeats`` runs after one untimed warm-up run of 1 simulated second (it loads the generated
functions and imports what the dataset assembly needs; its wall time is printed as the
cold-start cost). Timed interleaved with it in the same process (:mod:`harness`), over
``--reference-duration`` simulated seconds:

- reference: the same 12 platoons simulated one at a time (a Python loop over platoons, each
  its own ``simulate()``), the simple thing a user would write without the batched fleet; the
  ratio loop / batched is the gain of batching the per-platoon filters (informational);
- the fleet-wide filter (one EKF over all 108 agents, ``estimator.scope = "fleet"``) against
  the per-platoon filters (informational).

    python benchmarks/bench_fleet.py [--duration 600] [--repeats 5] [--reference-duration 60]
        [--quick] [--json]
"""
from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import harness  # noqa: E402

from platoon.config import load_scenario  # noqa: E402
from platoon.loader import load_functions  # noqa: E402
from platoon.monitors import monitors_for  # noqa: E402
from platoon.simulate import simulate  # noqa: E402

RTF_TARGET = 100.0


def add_args(ap):
    ap.add_argument("--duration", type=float, default=None,
                    help="simulated time of the real-time-factor runs (s; 600, 5 quick)")
    ap.add_argument("--reference-duration", type=float, default=None,
                    help="simulated time of the loop / fleet-wide comparisons (s; 60, 3 quick)")
    ap.add_argument("--scenario", default="layers")


def run(args, log=print):
    duration = harness.pick(args.duration, 600.0, 5.0, args)
    ref_duration = harness.pick(args.reference_duration, 60.0, 3.0, args)
    if duration <= 0 or ref_duration <= 0:
        raise ValueError(f"durations must be > 0, got {duration} and {ref_duration}")
    t0 = time.perf_counter()
    load_functions()
    warm = load_scenario(args.scenario, overrides={"duration_s": 1.0})
    simulate(warm, monitors=monitors_for(warm))
    cold = time.perf_counter() - t0
    cfg = load_scenario(args.scenario, overrides={"duration_s": duration})
    agents = sum(p.agents for p in cfg.platoons)
    head = (f"{args.scenario}: {cfg.n_platoons} platoons, {agents} agents, dt {cfg.dt_s:g} s, "
            f"EKF update {cfg.estimator.update_interval_s:g} s, radar topology "
            f"{cfg.sensors.topology!r}, per-platoon EKFs batched, monitors on; cold start "
            f"(load, imports, 1 s simulated; not timed) {cold:.2f} s")
    rtf = harness.rate(f"simulate {args.scenario} ({agents} agents, {duration:g} s): "
                       "real-time factor", lambda: simulate(cfg, monitors=monitors_for(cfg)),
                       duration, target=RTF_TARGET, unit="sim s/s", repeats=args.repeats,
                       warmup=0, label="simulate", note=head)

    ref_cfg = load_scenario(args.scenario, overrides={"duration_s": ref_duration})
    singles = [dataclasses.replace(ref_cfg, platoons=(p,), airspace=None) for p in ref_cfg.platoons]
    fleet_cfg = load_scenario(args.scenario, overrides={"duration_s": ref_duration,
                                                        "estimator.scope": "fleet"})

    def batched():
        simulate(ref_cfg)

    def looped():
        for one in singles:
            simulate(one)

    kw = dict(repeats=args.repeats, warmup=args.warmup)
    loop = harness.compare(
        f"{args.scenario} {ref_duration:g} s: one platoon at a time / batched", batched, looped,
        labels=("batched", "one at a time"), target=None,
        note="monitors off, the loop's platoons without the shared airspace", **kw)
    fleet = harness.compare(
        f"{args.scenario} {ref_duration:g} s: fleet-wide EKF / per-platoon EKFs", batched,
        lambda: simulate(fleet_cfg), labels=("per-platoon", "fleet-wide"),
        ratio="reference/toolkit", target=None, **kw)
    return [rtf, loop, fleet], True


def main(argv=None):
    return harness.main_for(__doc__.splitlines()[0], add_args, run, argv)


if __name__ == "__main__":
    sys.exit(main())
