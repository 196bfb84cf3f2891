"""The centralized EKF with its covariance prediction composed between reads (fleet speed).

With the exact prediction of :mod:`platoon.ekf` every substep maps the covariance by
``P <- Phi P Phi^T + Q_d`` with a block-diagonal ``Phi`` (one 4x4 block per agent) and a
block-diagonal ``Q_d``. A sequence of substeps composes exactly:

    Phi_acc <- Phi Phi_acc,      Q_acc <- Phi Q_acc Phi^T + Q_d,
    P_k = Phi_acc P_0 Phi_acc^T + Q_acc,

so the estimates are propagated every simulation step (the controller flies on them) while the
full ``(B, 4n, 4n)`` covariance is transformed once, when it is next read (an update, a record,
Eq. 12's dynamic separation), from 4x4 products per agent accumulated in between. The
invariant kind has the identity transition: ``Q_acc`` is a sum of the symmetrized ``Q_d``.
The result is the same discrete model
(equal in exact arithmetic, equal to rounding in floating point); read every step it is the
per-step prediction bit for bit. Eq. 2's Euler prediction is not a product of transitions: with
``prediction = "euler"`` every predict is applied at once, as in the base class.

The invariant kind's ``Q_acc`` is added to the diagonal blocks of its own ``P`` in place when
read (its public ``P`` is always a new array; for a fleet by the compiled
:func:`platoon.fleet_kernels.add_diagonal_blocks`). For a large batch (at least
:data:`platoon.sensors.KERNEL_MIN_SIZE` slots) its substep (estimates and ``Q_acc``) is one
compiled pass (:func:`platoon.fleet_kernels.invariant_rows`, the same numbers) over chunks of
active rows evaluated by the generated ``motion_exact_invariant`` (``motion_exact``'s ``x_next``
and ``qd_invariant`` alone, with the same expressions: the same numbers for about 0.8 of the
cost), on row parts in parallel threads (:func:`platoon.parallel.for_row_parts`).
"""
from __future__ import annotations

import numpy as np

from platoon.ekf import CentralizedEKF, _block_transform
from platoon.parallel import MIN_ROWS, SplitPlan, threads
from platoon.sensors import KERNEL_MIN_SIZE

__all__ = ["DeferredEKF", "CHUNK_ROWS"]

#: Rows of one evaluation of the generated function in the invariant fleet prediction: its
#: outputs (20 doubles a row, 320 KiB) stay in the core's cache for the kernel that reads them.
CHUNK_ROWS = 2048


class DeferredEKF(CentralizedEKF):
    """:class:`platoon.ekf.CentralizedEKF` whose covariance is propagated when read.

    Same parameters, attributes and results as :class:`platoon.ekf.CentralizedEKF`; see the
    module docstring for the composition of the substeps' transitions.
    """

    @property
    def _P(self):
        if self._pending is not None:
            self._flush()
        return self._P_now

    @_P.setter
    def _P(self, value):
        self._P_now = value
        self._pending = None

    @property
    def pending_substeps(self) -> int:
        """Number of substeps predicted since the covariance was last propagated."""
        return 0 if self._pending is None else self._pending[2]

    def _flush(self):
        Phi, Q, _ = self._pending
        self._pending = None
        P = self._P_now
        if Phi is None and self.kind == "invariant" and P.flags.c_contiguous:
            # In place: the invariant kind's public P is always a new array (the push-forward),
            # and the filter's own P is never shared (every update makes a new one).
            pass
        else:
            P = P.copy() if Phi is None else _block_transform(P, Phi)
        self._add_diagonal_blocks(P, Q)
        if Phi is None:
            # Identity transition (invariant), symmetric Q_d: P stays exactly symmetric, as in
            # the base class.
            self._P_now = P
            return
        Pn = np.add(P, P.transpose(0, 2, 1))
        Pn *= 0.5
        self._P_now = Pn

    def _add_diagonal_blocks(self, P, Q):
        """``P``'s diagonal 4x4 blocks ``+= Q`` (B, n, 4, 4), in place (the same additions).

        A fleet (at least :data:`platoon.sensors.KERNEL_MIN_SIZE` slots, ``P`` C-contiguous):
        :func:`platoon.fleet_kernels.add_diagonal_blocks` on parts of the estimators in
        parallel threads, else one fancy-indexed NumPy addition.
        """
        B = self.B
        if B * self.n >= KERNEL_MIN_SIZE and P.flags.c_contiguous and Q.flags.c_contiguous:
            from platoon.fleet_kernels import add_diagonal_blocks
            from platoon.parallel import for_row_parts

            for_row_parts(B, lambda lo, hi: add_diagonal_blocks(P[lo:hi], Q[lo:hi]))
            return
        P.reshape(B, -1)[:, self._diag_idx] += Q.reshape(B, -1)

    def predict(self, u, dt: float, substeps: int = 10) -> None:
        """Propagate the estimates now and compose the covariance's transition (module doc).

        Parameters
        ----------
        u : array_like, shape (B, n, 2)
            Inputs ``[v, omega]`` (m/s, rad/s), held over the step.
        dt : float
            Step length (s), >= 0.
        substeps : int
            Number ``N`` of substeps (>= 1).
        """
        if self.prediction != "exact":
            super().predict(u, dt, substeps)
            return
        u = self._check_u(u, dt, substeps)
        if dt == 0:
            return
        h = dt / substeps
        if self.kind == "invariant" and self.B * self.n >= KERNEL_MIN_SIZE:
            self._predict_invariant(u, h, substeps)
            return
        if getattr(self, "_exact_work", None) is None and self.B * self.n >= MIN_ROWS:
            self._exact_work = self._split_exact_work()
        for _ in range(substeps):
            x_next, Phi, Qd, _ = self._substep_terms(self.x, u, h)
            if Phi is None:
                Qd = 0.5 * (Qd + Qd.transpose(0, 1, 3, 2))
            if self._pending is None:
                self._pending = (Phi, Qd, 1)
            else:
                Phi_acc, Q_acc, count = self._pending
                if Phi is None:
                    Q_acc = Q_acc + Qd
                else:
                    Q_acc = Phi @ Q_acc @ Phi.transpose(0, 1, 3, 2) + Qd
                    Phi_acc = Phi @ Phi_acc
                self._pending = (Phi_acc, Q_acc, count + 1)
            self.x = x_next
            self._p_prior = None

    def _predict_invariant(self, u, h, substeps):
        """The invariant kind's substeps: the estimates and ``Q_acc`` (a sum) in place.

        The same numbers as the general loop of :meth:`predict` (``Qd`` masked, symmetrized
        and summed, and the estimates of the inactive slots kept) by a compiled kernel of
        :mod:`platoon.fleet_kernels`, into a buffer reused between reads. The generated
        ``motion_exact_invariant`` is evaluated on the active slots only (an inactive slot's
        ``Q_d`` is masked to zero, its estimate kept), in chunks of :data:`CHUNK_ROWS` rows
        whose outputs stay in cache for the kernel that consumes them (instead of writing all
        rows' ``Q_d`` to memory and reading them back), on parts of the rows in parallel threads.
        """
        from platoon.fleet_kernels import invariant_idle, invariant_rows, take_rows
        from platoon.parallel import for_row_parts

        B, n = self.B, self.n
        w = self._invariant_work()
        X, U, rows, idle, acc = w["X"], w["U"], w["rows"], w["idle"], w["acc"]
        u2 = np.ascontiguousarray(u.reshape(B * n, 2))
        w["H"][0] = h
        for _ in range(substeps):
            x = np.ascontiguousarray(self.x.reshape(B * n, 4))
            out = np.empty((B, n, 4))
            out2 = out.reshape(B * n, 4)
            first = self._pending is None
            invariant_idle(x, idle, out2, acc, first)

            def chunk(a, b, plan, x=x, out2=out2, first=first):
                take_rows(x, rows[a:b], X[a:b])  # the chunk's inputs, into the cache
                take_rows(u2, rows[a:b], U[a:b])
                x_next, qi = plan()
                invariant_rows(x_next, qi, rows[a:b], out2, acc, first)

            def work(lo, hi):
                for a, b, plan in self._part_chunks(w, lo, hi):
                    chunk(a, b, plan)

            if rows.size and threads() == 1 and rows.size >= 2 * CHUNK_ROWS:
                self._shared_chunks(w, rows.size, chunk)
            elif rows.size:
                for_row_parts(rows.size, work)
            self._pending = (None, w["buf"], 1 if first else self._pending[2] + 1)
            self.x = out
            self._p_prior = None

    def _shared_chunks(self, w, m, chunk):
        """Run ``chunk(a, b, plan)`` over the chunks of ``m`` rows, shared with :meth:`assist`.

        The chunks are taken in order from a counter; a thread that calls :meth:`assist`
        meanwhile (the simulation's main thread, once its own stage is done) takes chunks too,
        each thread with output buffers of its own. Each chunk writes its own rows: the numbers
        do not depend on which thread ran it.
        """
        import threading

        plans = w["parts"].get(("shared", m))
        if plans is None:
            plans = w["parts"][("shared", m)] = [
                [(a, b, p) for (a, b, p) in self._part_chunks(w, 0, m, key=("slot", s))] for s in range(2)]
        n = len(plans[0])
        state = {"next": 0, "done": 0, "error": None}
        lock, finished = threading.Lock(), threading.Event()

        def drain(slot):
            while True:
                with lock:
                    c = state["next"]
                    if c >= n or state["error"] is not None:
                        return
                    state["next"] = c + 1
                try:
                    chunk(*plans[slot][c])
                except BaseException as exc:  # noqa: BLE001 - handed to the owner
                    with lock:
                        state["error"] = exc
                    finished.set()
                    return
                with lock:
                    state["done"] += 1
                    if state["done"] == n:
                        finished.set()

        self._assist = lambda: drain(1)
        try:
            drain(0)
            finished.wait()
        finally:
            self._assist = None
        if state["error"] is not None:
            raise state["error"]

    def assist(self) -> None:
        """Take part in a prediction running on another thread (a no-op when none is).

        :meth:`platoon.simulate.Simulation.step` calls it from the main thread once the truth
        and the measurements are done, while this filter predicts on its second thread.
        """
        help_now = getattr(self, "_assist", None)
        if help_now is not None:
            help_now()

    def _invariant_work(self):
        """Buffers of the active rows, ``Q_acc`` and chunk plans of :meth:`_predict_invariant`."""
        w = getattr(self, "_inv_work", None)
        if w is None:
            act = self.active.reshape(-1)
            rows, m = np.flatnonzero(act), int(act.sum())
            buf = np.empty((self.B, self.n, 4, 4))
            w = self._inv_work = {"X": np.empty((m, 4)), "U": np.empty((m, 2)), "H": np.empty(1),
                                  "rows": rows, "idle": np.flatnonzero(~act), "buf": buf,
                                  "acc": buf.reshape(-1, 4, 4), "parts": {}}
        return w

    def _part_chunks(self, w, lo, hi, key=None):
        """``[(a, b, plan), ...]``: plans of the rows ``a:b`` of the part ``lo:hi`` (built once).

        The chunks of one part share one small pair of output buffers (a part runs its chunks
        one after the other; parts run at once, each with its own buffers).
        """
        key = (lo, hi) if key is None else key
        chunks = w["parts"].get(key)
        if chunks is None:
            from platoon.loader import CallPlan

            m = min(CHUNK_ROWS, hi - lo)
            x_next, qi = np.empty((m, 4)), np.empty((m, 16))
            f, edges = self._exact_function(), list(range(lo, hi, m)) + [hi]
            chunks = [(a, b, CallPlan(f, [w["X"][a:b], w["U"][a:b], w["H"], self.q],
                                      [x_next[:b - a], qi[:b - a]]))
                      for a, b in zip(edges[:-1], edges[1:])]
            w["parts"][key] = chunks
        return chunks

    def _split_exact_work(self):
        """The work of :meth:`platoon.ekf.CentralizedEKF._exact_terms`, rows split in threads.

        The same buffers and keys, with :class:`platoon.parallel.SplitPlan` for the plans.
        """
        Bn = self.B * self.n
        X, U, H = np.empty((Bn, 4)), np.empty((Bn, 2)), np.empty(1)
        fns = self.functions
        return {"X": X, "U": U, "H": H,
                "f": SplitPlan(self._exact_function(), [X, U, H, self.q]),
                "J": SplitPlan(fns.motion_exact_jacobian, [X, U, H, self.q])}

