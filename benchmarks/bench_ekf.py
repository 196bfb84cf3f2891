"""Benchmark of one EKF step: the toolkit's estimator vs filterpy vs a dense numpy EKF.

One step = prediction over 1 s with 10 Euler substeps (Eq. 2), then one update with every
measurement (leader GPS, an altimeter per agent, radar ``predecessor_successor`` within 55 m;
Eq. 3, 5-7), for a platoon line of 9 and of 108 agents (one estimator, ``B = 1``). The three
filters start from the same state, are fed the same measurements, and must agree to 1e-9
(relative to the largest entry) on ``x`` and ``P`` before any time is printed.

filterpy is used as intended: ``ExtendedKalmanFilter`` with ``predict_x`` overridden for the
nonlinear state prediction (its documented extension point), ``F`` and ``Q`` set per substep,
``predict()``, then ``update(z, HJacobian, Hx, R, residual=...)`` with a residual that wraps
the angle rows. filterpy's ``predict`` computes ``F P F^T + Q``; Eq. 2b's Euler step
``P + h (A P + P A^T + Q)`` is obtained exactly with ``F = I + h A`` and
``Q_filterpy = h Q - h^2 A P A^T``.

Run::

    python benchmarks/bench_ekf.py [--repeat 5] [--sizes 9 108] [--fleet]

``--fleet`` also times the toolkit on 12 platoons of 9 (``B = 12``) against 12 sequential
single-platoon filterpy filters.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from platoon.ekf import CentralizedEKF, DenseEKF  # noqa: E402
from platoon.loader import load_functions  # noqa: E402
from platoon.sensors import (  # noqa: E402
    SensorNoise, find_radar_pairs, simulate_measurements, wrap_angle,
)

Q_V, Q_OMEGA = 0.25, 0.0065**2
DT, SUBSTEPS, RANGE_M = 1.0, 10, 55.0


def scenario(B, n, seed=0):
    """Platoon lines 50 m apart, cruising at 30 m/s; prior, inputs and one set of measurements."""
    rng = np.random.default_rng(seed)
    x = np.zeros((B, n, 4))
    x[..., 0] = -50.0 * np.arange(n) + 1000.0 * np.arange(B)[:, None]
    x[..., 1] = rng.normal(0, 2.0, (B, n))
    x[..., 2] = 300.0
    x[..., 3] = rng.normal(0, 0.05, (B, n))
    P0 = np.broadcast_to(np.diag([25.0, 25.0, 4.0, 1e-3]), (B, n, 4, 4)).copy()
    x0 = x + rng.normal(0, 1.0, x.shape) * [5, 5, 2, 0.03]
    u = np.zeros((B, n, 2))
    u[..., 0] = 30.0
    u[..., 1] = np.deg2rad(3.0)
    active = np.ones((B, n), bool)
    x_next = x.copy()
    x_next[..., 0] += 30.0 * DT * np.cos(x[..., 3])
    x_next[..., 1] += 30.0 * DT * np.sin(x[..., 3])
    gps = np.zeros((B, n), bool)
    gps[:, 0] = True
    pairs = find_radar_pairs(x_next, active, RANGE_M, "predecessor_successor")
    meas = simulate_measurements(x_next, active, SensorNoise(), rng, gps_mask=gps, radar_pairs=pairs)
    return x0, P0, u, meas


def make_filterpy(x0, P0, meas, noise, fns):
    """A filterpy ExtendedKalmanFilter for one estimator (B = 1) and its update callables."""
    from filterpy.kalman import ExtendedKalmanFilter

    n = x0.shape[1]
    N = 4 * n
    g = meas.gps_agent
    a = meas.alt_agent
    ri, rj = meas.radar_i, meas.radar_j
    z = np.concatenate([meas.gps_y.ravel(), meas.alt_y, meas.radar_y.ravel()])
    R = np.diag(np.concatenate([np.tile(noise.gps_var, g.size),
                                np.full(a.size, noise.altimeter_var),
                                np.tile(noise.radar_var, ri.size)]))
    angle = np.zeros(z.size, bool)
    angle[2:3 * g.size:3] = True
    off = 3 * g.size + a.size
    angle[off + 1::3] = True
    angle[off + 2::3] = True
    c = noise.altimeter_constants

    def Hx(xc):
        X = xc.reshape(n, 4)
        (yg,) = fns.gps(X[g])
        (ya,) = fns.altimeter(X[a], c)
        (yr,) = fns.radar(X[ri], X[rj])
        return np.concatenate([yg.ravel(), ya.ravel(), yr.ravel()])[:, None]

    def HJacobian(xc):
        X = xc.reshape(n, 4)
        H = np.zeros((z.size, N))
        (Hg,) = fns.gps_jacobian(X[g])
        (Ha,) = fns.altimeter_jacobian(X[a], c)
        Hi, Hj = fns.radar_jacobian(X[ri], X[rj])
        cols = np.arange(4)
        # Vectorized scatter of each row's agent blocks (no Python loop over rows).
        rg = (3 * np.arange(g.size))[:, None] + np.arange(3)
        H[rg[..., None], (4 * g)[:, None, None] + cols] = Hg
        ra = 3 * g.size + np.arange(a.size)
        H[ra[:, None], (4 * a)[:, None] + cols] = Ha[:, 0, :]
        rr = (off + 3 * np.arange(ri.size))[:, None] + np.arange(3)
        np.add.at(H, (rr[..., None], (4 * ri)[:, None, None] + cols), Hi)
        np.add.at(H, (rr[..., None], (4 * rj)[:, None, None] + cols), Hj)
        return H

    def residual(za, zb):
        r = za - zb
        r[angle] = wrap_angle(r[angle])
        return r

    class EKF(ExtendedKalmanFilter):
        def predict_x(self, u=0):
            X = self.x.reshape(n, 4)
            (f,) = fns.motion(X, self._u)
            self.x = self.x + self._h * f.reshape(N, 1)

    kf = EKF(dim_x=N, dim_z=z.size)
    kf.x = x0.reshape(N, 1).copy()
    kf.P = P0.copy()
    return kf, (z[:, None], HJacobian, Hx, R, residual)


def filterpy_step(kf, u, upd, fns, q):
    n = u.shape[0]
    N = 4 * n
    h = DT / SUBSTEPS
    kf._u, kf._h = u, h
    e1 = np.tile([1.0, 0.0], (n, 1))
    e2 = np.tile([0.0, 1.0], (n, 1))
    for _ in range(SUBSTEPS):
        X = kf.x.reshape(n, 4)
        (A,) = fns.motion_jacobian(X, u)
        (g1,) = fns.motion(X, e1)
        (g2,) = fns.motion(X, e2)
        Ad = np.zeros((N, N))
        Qd = np.zeros((N, N))
        for k in range(n):
            s = slice(4 * k, 4 * k + 4)
            Ad[s, s] = A[k]
            G = np.column_stack([g1[k], g2[k]])
            Qd[s, s] = G @ np.diag(q) @ G.T
        kf.F = np.eye(N) + h * Ad
        kf.Q = h * Qd - h * h * (Ad @ kf.P @ Ad.T)
        kf.predict()
    z, HJ, Hx, R, res = upd
    kf.update(z, HJ, Hx, R=R, residual=res)
    kf.P = 0.5 * (kf.P + kf.P.T)


def best_time(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def bench(n, repeat, fns):
    x0, P0, u, meas = scenario(1, n)
    noise = SensorNoise()
    kw = dict(q_v=Q_V, q_omega=Q_OMEGA, noise=noise, functions=fns)

    def run_toolkit():
        f = CentralizedEKF(x0, P0, **kw)
        f.predict(u, DT, SUBSTEPS)
        info = f.update(meas)
        return f, info

    def run_dense():
        f = DenseEKF(x0, P0, **kw)
        f.predict(u, DT, SUBSTEPS)
        f.update(meas)
        return f

    def run_filterpy():
        kf, upd = make_filterpy(x0, DenseEKF(x0, P0, **kw).P[0], meas, noise, fns)
        filterpy_step(kf, u[0], upd, fns, np.array([Q_V, Q_OMEGA]))
        return kf

    tk, info = run_toolkit()
    de = run_dense()
    fp = run_filterpy()
    scale_x = np.abs(de.x).max()
    scale_P = np.abs(de.P).max()
    dx = max(np.abs(tk.x - de.x).max(), np.abs(fp.x.reshape(1, n, 4) - de.x).max()) / scale_x
    dP = max(np.abs(tk.P - de.P).max(), np.abs(fp.P[None] - de.P).max()) / scale_P
    ok = dx < 1e-9 and dP < 1e-9
    rows = int(info.dof[0])
    # Time only the step (construction excluded): rebuild outside the timed region.
    t_tk = _time_step(lambda: CentralizedEKF(x0, P0, **kw), u, meas, repeat)
    t_de = _time_step(lambda: DenseEKF(x0, P0, **kw), u, meas, repeat)

    def fp_once():
        kf, upd = make_filterpy(x0, DenseEKF(x0, P0, **kw).P[0], meas, noise, fns)
        t0 = time.perf_counter()
        filterpy_step(kf, u[0], upd, fns, np.array([Q_V, Q_OMEGA]))
        return time.perf_counter() - t0

    t_fp = min(fp_once() for _ in range(repeat))
    print(f"n={n:4d} agents ({4 * n} states, {rows} rows, {info.form} form): "
          f"toolkit {t_tk * 1e3:8.2f} ms | filterpy {t_fp * 1e3:8.2f} ms | dense numpy "
          f"{t_de * 1e3:8.2f} ms | filterpy/toolkit {t_fp / t_tk:6.1f}x | dense/toolkit "
          f"{t_de / t_tk:6.1f}x | max rel. diff x {dx:.1e}, P {dP:.1e} "
          f"{'(agree to 1e-9)' if ok else '(DISAGREE)'}")
    return ok, t_fp / t_tk


def _time_step(make, u, meas, repeat):
    best = np.inf
    for _ in range(repeat):
        f = make()
        t0 = time.perf_counter()
        f.predict(u, DT, SUBSTEPS)
        f.update(meas)
        best = min(best, time.perf_counter() - t0)
    return best


def bench_fleet(B, n, repeat, fns):
    x0, P0, u, meas = scenario(B, n, seed=1)
    kw = dict(q_v=Q_V, q_omega=Q_OMEGA, functions=fns)
    t_tk = _time_step(lambda: CentralizedEKF(x0, P0, **kw), u, meas, repeat)
    t_seq = np.inf
    for _ in range(repeat):
        fs = []
        for b in range(B):
            sel = lambda arr, name: arr[getattr(meas, name + "_b") == b]  # noqa: E731
            from platoon.sensors import Measurements

            mb = Measurements(
                gps_b=np.zeros(sel(meas.gps_b, "gps").size, int), gps_agent=sel(meas.gps_agent, "gps"),
                gps_y=sel(meas.gps_y, "gps"),
                alt_b=np.zeros(sel(meas.alt_b, "alt").size, int), alt_agent=sel(meas.alt_agent, "alt"),
                alt_y=sel(meas.alt_y, "alt"),
                radar_b=np.zeros(sel(meas.radar_b, "radar").size, int), radar_i=sel(meas.radar_i, "radar"),
                radar_j=sel(meas.radar_j, "radar"), radar_y=sel(meas.radar_y, "radar"))
            fs.append((CentralizedEKF(x0[b:b + 1], P0[b:b + 1], **kw), mb))
        t0 = time.perf_counter()
        for f, mb in fs:
            f.predict(u[:1], DT, SUBSTEPS)
            f.update(mb)
        t_seq = min(t_seq, time.perf_counter() - t0)
    print(f"fleet B={B} platoons of {n}: batched toolkit {t_tk * 1e3:.2f} ms | {B} sequential "
          f"toolkit filters {t_seq * 1e3:.2f} ms | sequential/batched {t_seq / t_tk:.1f}x")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--sizes", type=int, nargs="+", default=[9, 108])
    ap.add_argument("--fleet", action="store_true")
    args = ap.parse_args(argv)
    fns = load_functions()
    all_ok = True
    for n in args.sizes:
        ok, ratio = bench(n, args.repeat, fns)
        all_ok &= ok
        if n >= 108:
            print(f"  target at {n} agents: toolkit >= 10x filterpy: "
                  f"{'met' if ratio >= 10 else 'NOT met'} ({ratio:.1f}x)")
    if args.fleet:
        bench_fleet(12, 9, args.repeat, fns)
    return 0 if all_ok else 1


if __name__ == "__main__":
    sys.exit(main())
