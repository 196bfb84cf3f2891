"""Real-time factor of the simulation loop: the 9-agent ``figure8`` scenario, 10 simulated minutes.

Prints the real-time factor (simulated seconds per wall second; target >= 100) with the full
centralized EKF (dt 0.1 s, EKF update every 1 s with N = 10 substeps between updates), and the
ratio of the loop's time per step to a reference measured in the same run: one batched call
of the generated ``motion`` function per step (the floor of any loop over the same agents).

    python benchmarks/bench_simulate.py [--duration 600] [--agents 9] [--repeat 3]
"""
import argparse
import time

import numpy as np

from platoon.config import load_scenario
from platoon.loader import load_functions
from platoon.simulate import simulate


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0, help="simulated time (s)")
    ap.add_argument("--agents", type=int, default=9)
    ap.add_argument("--repeat", type=int, default=3, help="best of this many runs")
    args = ap.parse_args()
    cfg = load_scenario("figure8", {"duration_s": args.duration, "platoons.agents": args.agents})
    simulate(load_scenario("figure8", {"duration_s": 1.0}))  # load and warm the functions
    walls = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        res = simulate(cfg, seed=1)
        walls.append(time.perf_counter() - t0)
    wall = min(walls)
    steps = cfg.n_steps
    fns = load_functions()
    x = np.zeros((args.agents, 4))
    u = np.tile([30.0, 0.01], (args.agents, 1))
    t0 = time.perf_counter()
    for _ in range(steps):
        (xd,) = fns.motion(x, u)
        x = x + 0.1 * xd
    ref = time.perf_counter() - t0
    s = res.summary()
    print(f"figure8, {args.agents} agents, {args.duration:g} s simulated, dt {cfg.dt_s:g} s, "
          f"EKF update {cfg.estimator.update_interval_s:g} s, N = {cfg.estimator.substeps}")
    print(f"wall time (best of {args.repeat}): {wall:.2f} s  ->  real-time factor {args.duration / wall:.0f}x")
    print(f"per step: {1e3 * wall / steps:.3f} ms; reference (one motion call per step): "
          f"{1e3 * ref / steps:.3f} ms; ratio loop/reference {wall / ref:.1f}")
    print(f"collisions {s['collisions']}, min separation {s['min_separation_m']:.1f} m, "
          f"max RMSE x {max(a['rmse_x_m'] for a in s['agents']):.2f} m")


if __name__ == "__main__":
    main()
