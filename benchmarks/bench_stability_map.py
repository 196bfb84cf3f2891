"""Benchmark: fast stability map vs the reference implementation, same grid, same run.

Default: a 1000 x 1000 grid of k_target x k_attacker in [0.1, 10] at v = 30 m/s, r_d = 50 m,
omega = 3 deg/s (sine lateral law, downstream velocity law). Checks that both give the same
NaN mask and spectral abscissae within 1e-9 relative to the eigenvalue scale v / r_d, and prints
points per second of each and the speed-up.

With ``--repeat R`` each implementation is timed R times (alternating) and the best time of
each is used; the default is one run of each, fast first. The 1-minute load average is printed
before and after, since other processes on the machine change both times.

Usage: python benchmarks/bench_stability_map.py [--n 1000] [--velocity downstream]
       [--lateral sine] [--kmin 0.1] [--kmax 10] [--omega-deg 3] [--repeat 1]
"""
import argparse
import os
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from analysis.relative import RelativeModel  # noqa: E402
from analysis.stability import stability_map, stability_map_reference  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000, help="grid points per axis")
    ap.add_argument("--lateral", default="sine")
    ap.add_argument("--velocity", default="downstream")
    ap.add_argument("--kmin", type=float, default=0.1)
    ap.add_argument("--kmax", type=float, default=10.0)
    ap.add_argument("--omega-deg", type=float, default=3.0)
    ap.add_argument("--v", type=float, default=30.0)
    ap.add_argument("--r-d", type=float, default=50.0)
    ap.add_argument("--repeat", type=int, default=1, help="timed runs of each (best is used)")
    a = ap.parse_args(argv)
    if a.repeat < 1 or a.n < 1:
        ap.error(f"--repeat and --n must be >= 1, got {a.repeat} and {a.n}")
    model = RelativeModel(lateral=a.lateral, velocity=a.velocity)
    grid = {"k_target": np.linspace(a.kmin, a.kmax, a.n), "k_attacker": np.linspace(a.kmin, a.kmax, a.n)}
    kw = dict(v=a.v, r_d=a.r_d, omega=np.deg2rad(a.omega_deg))
    # warm up (SymPy derivation and lambdification happen once per law variant)
    small = {k: v[:3] for k, v in grid.items()}
    stability_map(model, small, **kw)
    stability_map_reference(model, small, **kw)
    load0 = os.getloadavg()[0]
    t_fast = t_ref = float("inf")
    for _ in range(a.repeat):
        t0 = time.perf_counter()
        fast = stability_map(model, grid, **kw)
        t_fast = min(t_fast, time.perf_counter() - t0)
        t0 = time.perf_counter()
        ref = stability_map_reference(model, grid, **kw)
        t_ref = min(t_ref, time.perf_counter() - t0)
    load1 = os.getloadavg()[0]
    F, R = fast.values, ref.values
    same_mask = bool(np.array_equal(np.isnan(F), np.isnan(R)))
    scale = a.v / a.r_d
    diff = float(np.nanmax(np.abs(F - R)) / scale) if np.isfinite(F).any() else 0.0
    npts = F.size
    print(f"grid {a.n}x{a.n} = {npts} points, {a.lateral}/{a.velocity}, omega = {a.omega_deg} deg/s, "
          f"best of {a.repeat}; load average {load0:.2f} -> {load1:.2f} on {os.cpu_count()} CPUs")
    print(f"fast:      {t_fast:8.3f} s  {npts / t_fast:12.0f} points/s  (fallback points: {fast.attrs['fallback_points']})")
    print(f"reference: {t_ref:8.3f} s  {npts / t_ref:12.0f} points/s")
    print(f"speed-up (reference time / fast time): {t_ref / t_fast:.2f}x")
    print(f"NaN masks identical: {same_mask}; NaN points: {int(np.isnan(F).sum())}")
    print(f"max |fast - reference| / (v / r_d): {diff:.3e}")
    ok = same_mask and diff <= 1e-9
    print("CHECK", "PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
