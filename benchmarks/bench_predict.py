"""The invariant fleet prediction and its flush against the code they replaced, same state.

Reference, measured in the same process, alternated with the current code on the state of a
metro run (``--platoons`` platoons, default 11,112: 100,008 agents, after ``--warm`` steps),
over its estimator blocks of the fleet path (``platoon.simulate.ESTIMATOR_BLOCK`` platoons
each, or ``--block``; blocks below ``KERNEL_MIN_SIZE`` slots, unchanged, are left out):

* predict: one substep as ``DeferredEKF._predict_invariant`` did it before ``motion_exact_invariant``
  (copies into the plan buffers, the generated ``motion_exact`` on every slot, then its compiled
  kernel ``invariant_substep``, copied below, on every slot), against
  ``DeferredEKF.predict(u, 0.1, 1)``;
* flush: ``P.reshape(B, -1)[:, diag] += Q`` (fancy indexing) against
  ``DeferredEKF._add_diagonal_blocks`` (``fleet_kernels.add_diagonal_blocks``).

Prints the median and minimum of the wall time and of the calling thread's CPU time (less
sensitive to other jobs on a shared machine), the ratios new/old, and whether the numbers are
the same (estimates, ``Q_acc`` bit for bit; ``Q_acc`` pushed forward to state coordinates).

Usage: python benchmarks/bench_predict.py [--platoons 11112] [--repeats 9] [--warm 12] [--block B]
"""
from __future__ import annotations

import argparse
import tempfile
import time

import numba
import numpy as np


@numba.njit(nogil=True)
def invariant_substep(x_next, x, qi, active, x_out, acc, first):  # pragma: no cover - compiled
    """The replaced kernel (``platoon.fleet_kernels`` before ``invariant_rows``), the reference."""
    for i in range(qi.shape[0]):
        a = active[i]
        for k in range(4):
            x_out[i, k] = x_next[i, k] if a else x[i, k]
        w = 1.0 if a else 0.0
        for r in range(4):
            for c in range(4):
                s = 0.5 * (qi[i, 4 * r + c] * w + qi[i, 4 * c + r] * w)
                if first:
                    acc[i, r, c] = s
                else:
                    acc[i, r, c] = acc[i, r, c] + s


class _Old:
    """The replaced substep of one estimator block, on its own buffers."""

    def __init__(self, ekf, fns, u, h):
        from platoon.parallel import SplitPlan

        self.B, self.n = ekf.B, ekf.n
        Bn = self.B * self.n
        self.X, self.U, self.H = np.empty((Bn, 4)), np.empty((Bn, 2)), np.array([h])
        self.plan = SplitPlan(fns.motion_exact, [self.X, self.U, self.H, ekf.q])
        self.acc = np.empty((Bn, 4, 4))
        self.act = ekf.active.reshape(Bn)
        self.u = u

    def predict(self, x):
        from platoon.parallel import for_row_parts

        Bn = self.B * self.n
        np.copyto(self.X, x.reshape(Bn, 4))
        np.copyto(self.U, self.u.reshape(Bn, 2))
        x_next, _, qi = self.plan()
        out = np.empty((self.B, self.n, 4))
        out2, x2, act, acc = out.reshape(Bn, 4), x.reshape(Bn, 4), self.act, self.acc
        for_row_parts(Bn, lambda lo, hi: invariant_substep(
            x_next[lo:hi], x2[lo:hi], qi[lo:hi], act[lo:hi], out2[lo:hi], acc[lo:hi], True))
        return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--platoons", type=int, default=11112)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--warm", type=int, default=12, help="simulation steps before timing")
    ap.add_argument("--block", type=int, default=None,
                    help="platoons per estimator (default 256, the block of the fleet path before one batch)")
    args = ap.parse_args(argv)

    import platoon.simulate as S
    from platoon.config import load_scenario
    from platoon.loader import load_functions
    from platoon.monitors import monitors_for
    from platoon.sensors import KERNEL_MIN_SIZE

    fns = load_functions()
    S.ESTIMATOR_BLOCK = args.block if args.block is not None else 256
    cfg = load_scenario("metro", {"airspace.platoons": args.platoons, "duration_s": 3.0})
    with tempfile.TemporaryDirectory() as tmp:
        sim = S.Simulation(cfg, seed=cfg.seed, monitors=monitors_for(cfg), functions=fns, stream_to=tmp)
        for _ in range(args.warm):
            sim.step()
    blocks = getattr(sim.ekf, "blocks", [sim.ekf])
    # The fleet path (the one changed): blocks of at least KERNEL_MIN_SIZE slots.
    blocks = [e for e in blocks if e.B * e.n >= KERNEL_MIN_SIZE and e.kind == "invariant"]
    rng = np.random.default_rng(0)
    h = 0.1
    us = [np.stack([np.full((e.B, e.n), 30.0), rng.normal(0.0, 0.02, (e.B, e.n))], axis=-1) for e in blocks]
    olds = [_Old(e, fns, u, h) for e, u in zip(blocks, us)]
    x0s = [e.x.copy() for e in blocks]
    e0 = blocks[0]
    print(f"{len(blocks)} estimator blocks of B={e0.B} x n={e0.n} slots (kind={e0.kind}, "
          f"prediction={e0.prediction}), {sum(int(e.active.sum()) for e in blocks)} agents, "
          f"functions {fns.source}")

    def old_predict():
        return [o.predict(x.copy()) for o, x in zip(olds, x0s)]

    def new_predict():
        for e, u, x in zip(blocks, us, x0s):
            e.x = x.copy()
            e._pending = None  # one substep from the same state, Q_acc overwritten
            e.predict(u, h, 1)

    new_predict()
    old_predict()
    Qs = [e._inv_work["buf"] for e in blocks]
    P_old = [e._P_now.copy() for e in blocks]
    P_new = [p.copy() for p in P_old]

    def old_flush():
        for e, P, Q in zip(blocks, P_old, Qs):
            P.reshape(e.B, -1)[:, e._diag_idx] += Q.reshape(e.B, -1)

    def new_flush():
        for e, P, Q in zip(blocks, P_new, Qs):
            e._add_diagonal_blocks(P, Q)

    wall = {k: [] for k in ("old predict", "new predict", "old flush", "new flush")}
    cpu = {k: [] for k in wall}

    def timed(key, f):
        c0, t0 = time.thread_time(), time.perf_counter()
        r = f()
        wall[key].append(time.perf_counter() - t0)
        cpu[key].append(time.thread_time() - c0)
        return r

    x_old = None
    for _ in range(args.repeats):
        x_old = timed("old predict", old_predict)
        timed("new predict", new_predict)
        timed("old flush", old_flush)
        timed("new flush", new_flush)

    same_x = all(np.array_equal(a, e.x) for a, e in zip(x_old, blocks))
    same_q, worst = [], 0.0
    for o, e, Q in zip(olds, blocks, Qs):
        Bn = e.B * e.n
        act = o.act
        qo, qn = o.acc.reshape(Bn, 16)[act], Q.reshape(Bn, 16)[act]
        same_q.append(np.mean(qo == qn))
        (T,) = fns.se2_retract_jacobian(e.x.reshape(Bn, 4)[act], np.zeros(4))
        po, pn = (T @ q.reshape(-1, 4, 4) @ T.transpose(0, 2, 1) for q in (qo, qn))
        scale = np.maximum(np.abs(po).reshape(-1, 16).max(1), 1e-300)
        worst = max(worst, float((np.abs(po - pn).reshape(-1, 16).max(1) / scale).max()))
    same_p = all(np.array_equal(a, b) for a, b in zip(P_old, P_new))
    print(f"estimates bit for bit: {same_x}; Q_acc bit for bit: {min(same_q):.6f} of the active "
          f"entries; in state coordinates max |diff|/slot scale {worst:.1e}; flush bit for bit: {same_p}")
    for k in wall:
        print(f"{k:12s} wall median {1e3 * np.median(wall[k]):7.2f} ms min {1e3 * min(wall[k]):7.2f} | "
              f"thread CPU median {1e3 * np.median(cpu[k]):7.2f} ms min {1e3 * min(cpu[k]):7.2f}  (n={len(wall[k])})")
    for what in ("predict", "flush"):
        print(f"{what} new/old: wall medians {np.median(wall['new ' + what]) / np.median(wall['old ' + what]):.3f}, "
              f"CPU medians {np.median(cpu['new ' + what]) / np.median(cpu['old ' + what]):.3f}")


if __name__ == "__main__":
    main()
