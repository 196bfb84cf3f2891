"""Benchmark of one EKF step: the toolkit's estimator vs filterpy (and a dense numpy EKF).

One step = prediction over 1 s with 10 Euler substeps (Eq. 2), then one update with every
measurement (leader GPS, an altimeter per agent, radar ``predecessor_successor`` within 55 m;
Eq. 3, 5-7), for a platoon line of 9 and of 108 agents (one estimator, ``B = 1``). Construction
of the filters is not timed (an untimed setup builds a fresh filter before each timed step);
the filters are timed interleaved in the same process (:mod:`harness`).

Reference: filterpy's ``ExtendedKalmanFilter`` used as its documentation intends, which is
what a user of filterpy would write: ``predict_x`` overridden for the nonlinear state
prediction, ``F = I + h A`` and ``Q = h G q G^T`` built per substep as vectorized
block-diagonal scatters (no per-agent loop), ``predict()``, then ``update(z, HJacobian, Hx, R,
residual=...)`` with a residual that wraps the angle rows. Its covariance prediction
``F P F^T + Q`` differs from Eq. 2b's Euler step ``P + h (A P + P A^T + Q)`` by the
``h^2 A P A^T`` term, so the agreement check (1e-9 relative to the largest entry, on ``x`` and
``P``, before any time is printed) runs filterpy with ``Q = h Q - h^2 A P A^T`` (exact), the
toolkit and a dense numpy EKF; the timed filterpy step is the plain one (one dense product
fewer per substep: the stronger reference).

Toolkit: ``CentralizedEKF`` with its defaults. When the filter accepts ``kind=`` and
``prediction=`` (the consistent-estimation change), its defaults are the consistent estimator
and the step of the original filter is ``kind="ekf", prediction="euler"`` (and no gating, if
the filter takes ``gate_probability=``): the script then also
prints the ratio default / original (target <= 1.5x) and checks agreement on the original.

Targets: filterpy / toolkit >= 10x at 108 agents (median); default / original <= 1.5x.

Run::

    python benchmarks/bench_ekf.py [--repeats 5] [--sizes 9 108] [--fleet] [--quick] [--json]

``--fleet`` also times the toolkit on 12 platoons of 9 (``B = 12``, one batched filter) against
12 single-platoon toolkit filters stepped one after the other.

Always: the update alone of ``--update-platoons`` (default 1,112, 128 with ``--quick``)
platoons of 9 in one filter, as the ``metro`` scenario has them (default kind and prediction,
radar ``all`` within 105 m, an altimeter per agent, leader GPS: about 100 rows for 36 states,
the information form), through the compiled kernels of :mod:`platoon.kernels` against the
batched numpy path (``_update_information_numpy`` and the numpy marginal gate, the strongest
simple thing a user would write). Agreement (x and P, relative to the largest entry) is checked
before any time is printed. No target (informational): the target of this work is the
real-time factor of `bench_scale.py`.
"""
from __future__ import annotations

import inspect
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import harness  # noqa: E402

from platoon.ekf import CentralizedEKF, DenseEKF  # noqa: E402
from platoon.loader import load_functions  # noqa: E402
from platoon.sensors import (  # noqa: E402
    Measurements,
    SensorNoise,
    find_radar_pairs,
    simulate_measurements,
    wrap_angle,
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


def filterpy_step(kf, u, upd, fns, q, exact=False):
    """One step of the filterpy filter: 10 Euler substeps of prediction, one update.

    ``exact``: ``Q = h Q - h^2 A P A^T`` so that ``F P F^T + Q`` is Eq. 2b's Euler step exactly
    (for the agreement check); otherwise the usual ``Q = h G q G^T``.
    """
    n = u.shape[0]
    N = 4 * n
    h = DT / SUBSTEPS
    kf._u, kf._h = u, h
    e1 = np.tile([1.0, 0.0], (n, 1))
    e2 = np.tile([0.0, 1.0], (n, 1))
    k = np.arange(n)
    eye = np.eye(N)
    for _ in range(SUBSTEPS):
        X = kf.x.reshape(n, 4)
        (A,) = fns.motion_jacobian(X, u)
        (g1,) = fns.motion(X, e1)
        (g2,) = fns.motion(X, e2)
        G = np.stack([g1, g2], axis=-1)  # (n, 4, 2)
        Ad = np.zeros((N, N))
        Qd = np.zeros((N, N))
        Ad.reshape(n, 4, n, 4)[k, :, k, :] = A  # block-diagonal scatter
        Qd.reshape(n, 4, n, 4)[k, :, k, :] = (G * q) @ G.transpose(0, 2, 1)
        kf.F = eye + h * Ad
        kf.Q = h * Qd - h * h * (Ad @ kf.P @ Ad.T) if exact else h * Qd
        kf.predict()
    z, HJ, Hx, R, res = upd
    kf.update(z, HJ, Hx, R=R, residual=res)
    kf.P = 0.5 * (kf.P + kf.P.T)


def original_keywords(x0, P0, kw):
    """Keywords that make ``CentralizedEKF`` the original filter (Euler EKF, no gating).

    ``{}`` when the filter has no ``kind=`` / ``prediction=`` keywords (it is the original);
    ``gate_probability`` is switched off (``"off"``, else ``None``) when the filter takes it.
    """
    if not has_consistency_keywords():
        return {}
    out = dict(kind="ekf", prediction="euler")
    params = inspect.signature(CentralizedEKF).parameters
    if "gate_probability" in params:
        for off in ("off", None):
            try:
                CentralizedEKF(x0, P0, **kw, **out, gate_probability=off)
            except (TypeError, ValueError):
                continue
            out["gate_probability"] = off
            break
    return out


def has_consistency_keywords():
    """bool: whether ``CentralizedEKF`` and ``DenseEKF`` take ``kind=`` and ``prediction=``."""
    return all({"kind", "prediction"} <= set(inspect.signature(cls).parameters)
               for cls in (CentralizedEKF, DenseEKF))


def add_args(ap):
    ap.add_argument("--sizes", type=int, nargs="+", default=None,
                    help="agents per platoon line (default 9 108)")
    ap.add_argument("--fleet", action="store_true", help="also B = 12 platoons of 9")
    ap.add_argument("--update-platoons", type=int, default=None,
                    help="platoons of 9 of the update comparison (default 1112, 128 with --quick)")


def _step(f, u, meas):
    f.predict(u, DT, SUBSTEPS)
    return f.update(meas)


def bench(n, args, fns, log):
    x0, P0, u, meas = scenario(1, n)
    noise = SensorNoise()
    q = np.array([Q_V, Q_OMEGA])
    kw = dict(q_v=Q_V, q_omega=Q_OMEGA, noise=noise, functions=fns)
    consistent = has_consistency_keywords()
    original = original_keywords(x0, P0, kw)

    def fresh_filterpy():
        return make_filterpy(x0, DenseEKF(x0, P0, **kw, **original).P[0], meas, noise, fns)

    # Agreement (before any timing): the original toolkit step, the dense EKF, exact filterpy.
    tk = CentralizedEKF(x0, P0, **kw, **original)
    info = _step(tk, u, meas)
    de = DenseEKF(x0, P0, **kw, **original)
    _step(de, u, meas)
    kf, upd = fresh_filterpy()
    filterpy_step(kf, u[0], upd, fns, q, exact=True)
    kf_plain, upd_plain = fresh_filterpy()
    filterpy_step(kf_plain, u[0], upd_plain, fns, q)
    sx, sP = np.abs(de.x).max(), np.abs(de.P).max()
    dx = max(np.abs(tk.x - de.x).max(), np.abs(kf.x.reshape(1, n, 4) - de.x).max()) / sx
    dP = max(np.abs(tk.P - de.P).max(), np.abs(kf.P[None] - de.P).max()) / sP
    dP_plain = np.abs(kf_plain.P[None] - de.P).max() / sP
    ok = bool(dx < 1e-9 and dP < 1e-9)
    rows = int(info.dof[0])
    desc = (f"{n} agents ({4 * n} states, {rows} rows, {info.form} form); toolkit, dense, exact "
            f"filterpy agree: max rel. diff x {dx:.1e}, P {dP:.1e} "
            f"{'(<= 1e-9)' if ok else '(DISAGREE)'}; timed filterpy (plain Q) P differs by "
            f"{dP_plain:.1e} (the h^2 A P A^T term)")
    log(desc)
    target = 10.0 if n >= 108 else None
    results = [harness.compare(
        f"EKF step, {n} agents: filterpy / toolkit", _step_timed(u, meas),
        lambda a: filterpy_step(a[0], u[0], a[1], fns, q),
        setup_toolkit=lambda: CentralizedEKF(x0, P0, **kw), setup_reference=fresh_filterpy,
        labels=("toolkit", "filterpy"), target=target, repeats=args.repeats,
        warmup=args.warmup, note=desc)]
    results.append(harness.compare(
        f"EKF step, {n} agents: dense numpy EKF / toolkit", _step_timed(u, meas),
        _step_timed(u, meas), setup_toolkit=lambda: CentralizedEKF(x0, P0, **kw),
        setup_reference=lambda: DenseEKF(x0, P0, **kw), labels=("toolkit", "dense"),
        target=None, repeats=args.repeats, warmup=args.warmup))
    if consistent:
        results.append(harness.compare(
            f"EKF step, {n} agents: default (consistent) / original "
            f"({', '.join(f'{k}={v}' for k, v in original.items())})",
            _step_timed(u, meas), _step_timed(u, meas),
            setup_toolkit=lambda: CentralizedEKF(x0, P0, **kw),
            setup_reference=lambda: CentralizedEKF(x0, P0, **kw, **original),
            labels=("default", "original"), ratio="toolkit/reference", sense="<=",
            target=1.5, repeats=args.repeats, warmup=args.warmup))
    elif n >= 108:
        log("  CentralizedEKF has no kind=/prediction= keywords yet: the default / original "
            "ratio is not measured")
    return results, ok


def _step_timed(u, meas):
    return lambda f: _step(f, u, meas)


def bench_fleet(B, n, args, fns):
    x0, P0, u, meas = scenario(B, n, seed=1)
    kw = dict(q_v=Q_V, q_omega=Q_OMEGA, functions=fns)
    parts = []
    for b in range(B):
        keep = {k: getattr(meas, k + "_b") == b for k in ("gps", "alt", "radar")}
        parts.append(Measurements(
            gps_b=np.zeros(keep["gps"].sum(), int), gps_agent=meas.gps_agent[keep["gps"]],
            gps_y=meas.gps_y[keep["gps"]],
            alt_b=np.zeros(keep["alt"].sum(), int), alt_agent=meas.alt_agent[keep["alt"]],
            alt_y=meas.alt_y[keep["alt"]],
            radar_b=np.zeros(keep["radar"].sum(), int), radar_i=meas.radar_i[keep["radar"]],
            radar_j=meas.radar_j[keep["radar"]], radar_y=meas.radar_y[keep["radar"]]))

    def sequential(fs):
        for f, mb in zip(fs, parts):
            _step(f, u[:1], mb)

    return harness.compare(
        f"EKF fleet step, B={B} platoons of {n}: {B} sequential filters / one batched",
        _step_timed(u, meas), sequential, setup_toolkit=lambda: CentralizedEKF(x0, P0, **kw),
        setup_reference=lambda: [CentralizedEKF(x0[b:b + 1], P0[b:b + 1], **kw) for b in range(B)],
        labels=("batched", "sequential"), target=None, repeats=args.repeats, warmup=args.warmup)


def metro_update_scenario(B, n=9, seed=2):
    """``B`` platoon lines of ``n`` on a city grid around the origin, one set of measurements.

    Lines 50 m apart within a platoon, radar ``all`` within 105 m, an altimeter per agent,
    leader GPS; the prior one predicted second ahead. Returns ``(x0, P0, u, meas)``.
    """
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(B)))
    gx, gy = np.divmod(np.arange(B), side)
    x = np.zeros((B, n, 4))
    x[..., 0] = -50.0 * np.arange(n) + 600.0 * (gx - side / 2)[:, None]
    x[..., 1] = rng.normal(0, 2.0, (B, n)) + 300.0 * (gy - side / 2)[:, None]
    x[..., 2] = 300.0 + rng.normal(0, 1.0, (B, n))
    x[..., 3] = rng.normal(0, 0.05, (B, n))
    P0 = np.broadcast_to(np.diag([25.0, 25.0, 4.0, 1e-3]), (B, n, 4, 4)).copy()
    x0 = x + rng.normal(0, 1.0, x.shape) * [5, 5, 2, 0.03]
    u = np.zeros((B, n, 2))
    u[..., 0] = 30.0
    active = np.ones((B, n), bool)
    x_next = x.copy()
    x_next[..., 0] += 30.0 * DT * np.cos(x[..., 3])
    x_next[..., 1] += 30.0 * DT * np.sin(x[..., 3])
    gps = np.zeros((B, n), bool)
    gps[:, 0] = True
    pairs = find_radar_pairs(x_next, active, 105.0, "all")
    meas = simulate_measurements(x_next, active, SensorNoise(), rng, gps_mask=gps, radar_pairs=pairs)
    return x0, P0, u, meas


def bench_update(B, args, fns, log):
    """The update of ``B`` platoons of 9: compiled kernels against the batched numpy path."""
    x0, P0, u, meas = metro_update_scenario(B)
    kw = dict(q_v=Q_V, q_omega=Q_OMEGA, functions=fns)
    base = CentralizedEKF(x0, P0, **kw)
    base.predict(u, DT, SUBSTEPS)
    x_prior, P_prior = base.x.copy(), base._P.copy()

    def fresh(kernels):
        def make():
            f = CentralizedEKF(x0, P0, **kw)
            f._kernels = kernels  # False: the batched numpy reference path
            f.x, f._P = x_prior.copy(), P_prior.copy()
            return f
        return make

    fast, ref = fresh(True)(), fresh(False)()
    info = fast.update(meas)  # also the first call: numba compiles or loads its cache here
    ref.update(meas)
    dx = np.abs(fast.x - ref.x).max() / np.abs(ref.x).max()
    dP = np.abs(fast.P - ref.P).max() / np.abs(ref.P).max()
    ok = bool(dx < 1e-9 and dP < 1e-9)
    desc = (f"B={B} platoons of 9 ({int(info.dof.mean())} rows per platoon on average, 36 states, "
            f"{info.form} form, kind {fast.kind}); kernels and numpy path agree: max rel. diff x "
            f"{dx:.1e}, P {dP:.1e} {'(<= 1e-9)' if ok else '(DISAGREE)'}")
    log(desc)
    res = harness.compare(
        f"EKF update, B={B} platoons of 9: numpy path / kernels", lambda f: f.update(meas),
        lambda f: f.update(meas), setup_toolkit=fresh(True), setup_reference=fresh(False),
        labels=("kernels", "numpy"), target=None, repeats=args.repeats, warmup=args.warmup, note=desc)
    return res, ok


def run(args, log=print):
    sizes = harness.pick(args.sizes, [9, 108], [9, 108], args)
    if min(sizes) < 2:
        raise ValueError(f"--sizes must be >= 2 agents, got {sizes}")
    fns = load_functions()
    results, ok = [], True
    for n in sizes:
        res, good = bench(n, args, fns, log)
        results += res
        ok &= good
    if args.fleet:
        results.append(bench_fleet(12, 9, args, fns))
    B = harness.pick(args.update_platoons, 1112, 128, args)
    if B < 1:
        raise ValueError(f"--update-platoons must be >= 1, got {B}")
    res, good = bench_update(B, args, fns, log)
    results.append(res)
    return results, ok and good


def main(argv=None):
    return harness.main_for(__doc__.splitlines()[0], add_args, run, argv)


if __name__ == "__main__":
    sys.exit(main())
