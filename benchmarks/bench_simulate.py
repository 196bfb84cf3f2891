"""Real-time factor of the simulation loop: the 9-agent ``figure8`` scenario, 10 simulated minutes.

Prints the real-time factor (simulated seconds per wall second; target >= 100, by the median)
of ``simulate()`` with the full centralized EKF (dt 0.1 s, EKF update every 1 s with N = 10
substeps between updates), and its time per step against a floor timed interleaved in the same
process (:mod:`harness`).

Reference (a floor, not a competitor): the cheapest loop any simulator of the same agents must
run, one batched call of the generated ``motion`` function and an Euler update per step, no
estimator, guidance or bookkeeping. The ratio loop / floor (informational) says how much of the
loop's time is overhead on top of integrating the motion.

    python benchmarks/bench_simulate.py [--duration 600] [--agents 9] [--repeats 5] [--quick]
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import harness  # noqa: E402

from platoon.config import load_scenario  # noqa: E402
from platoon.loader import load_functions  # noqa: E402
from platoon.simulate import simulate  # noqa: E402

RTF_TARGET = 100.0


def add_args(ap):
    ap.add_argument("--duration", type=float, default=None, help="simulated time (s; 600, 20 quick)")
    ap.add_argument("--agents", type=int, default=9)


def run(args, log=print):
    duration = harness.pick(args.duration, 600.0, 20.0, args)
    if duration <= 0 or args.agents < 1:
        raise ValueError(f"--duration must be > 0 and --agents >= 1, got {duration}, {args.agents}")
    cfg = load_scenario("figure8", {"duration_s": duration, "platoons.agents": args.agents})
    steps = cfg.n_steps
    fns = load_functions()
    u = np.tile([30.0, 0.01], (args.agents, 1))
    last = {}

    def loop():
        last["res"] = simulate(cfg, seed=1)

    def floor():
        x = np.zeros((args.agents, 4))
        for _ in range(steps):
            (xd,) = fns.motion(x, u)
            x = x + 0.1 * xd
        return x

    head = (f"figure8, {args.agents} agents, {duration:g} s simulated ({steps} steps), dt "
            f"{cfg.dt_s:g} s, EKF update {cfg.estimator.update_interval_s:g} s, N = "
            f"{cfg.estimator.substeps}")
    res = harness.compare(f"simulate figure8 ({args.agents} agents): loop / motion-only floor",
                          loop, floor, labels=("simulate", "floor"), ratio="toolkit/reference",
                          sense="<=", target=None, repeats=args.repeats, warmup=args.warmup,
                          note=head)
    s = last["res"].summary()
    log(f"{head}: collisions {s['collisions']}, min separation {s['min_separation_m']:.1f} m, "
        f"max RMSE x {max(a['rmse_x_m'] for a in s['agents']):.2f} m")
    rtf = harness.throughput(f"simulate figure8 ({args.agents} agents, {duration:g} s): "
                             "real-time factor", res, "simulate", duration, target=RTF_TARGET,
                             unit="sim s/s")
    return [rtf, res], True


def main(argv=None):
    return harness.main_for(__doc__.splitlines()[0], add_args, run, argv)


if __name__ == "__main__":
    sys.exit(main())
