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
read (its public ``P`` is always a new array). For a large batch (at least
:data:`platoon.sensors.KERNEL_MIN_SIZE` slots) its substep (estimates and ``Q_acc``) is one
compiled pass (:func:`platoon.fleet_kernels.invariant_substep`, the same numbers), and the
generated ``motion_exact`` runs on row parts in parallel threads
(:class:`platoon.parallel.SplitPlan`).
"""
from __future__ import annotations

import numpy as np

from platoon.ekf import CentralizedEKF, _block_transform
from platoon.parallel import MIN_ROWS, SplitPlan
from platoon.sensors import KERNEL_MIN_SIZE

__all__ = ["DeferredEKF"]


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
        P.reshape(self.B, -1)[:, self._diag_idx] += Q.reshape(self.B, -1)
        if Phi is None:
            # Identity transition (invariant), symmetric Q_d: P stays exactly symmetric, as in
            # the base class.
            self._P_now = P
            return
        Pn = np.add(P, P.transpose(0, 2, 1))
        Pn *= 0.5
        self._P_now = Pn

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
        if getattr(self, "_exact_work", None) is None and self.B * self.n >= MIN_ROWS:
            self._exact_work = self._split_exact_work()
        if self.kind == "invariant" and self.B * self.n >= KERNEL_MIN_SIZE:
            self._predict_invariant(u, h, substeps)
            return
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
        and summed, and the estimates of the inactive slots kept, by a compiled kernel of
        :mod:`platoon.fleet_kernels` on parts of the rows in parallel threads, into a buffer
        reused between reads).
        """
        from platoon.fleet_kernels import invariant_substep
        from platoon.parallel import for_row_parts

        B, n = self.B, self.n
        act = self.active.reshape(B * n)
        buf = getattr(self, "_q_acc_buf", None)
        if buf is None:
            buf = self._q_acc_buf = np.empty((B, n, 4, 4))
        acc = buf.reshape(B * n, 4, 4)
        for _ in range(substeps):
            x_next, _, qi, _ = self._exact_terms(self.x, u, h, False)
            x = self.x.reshape(B * n, 4)
            out = np.empty((B, n, 4))
            out2 = out.reshape(B * n, 4)
            first = self._pending is None

            def work(lo, hi, x_next=x_next, x=x, qi=qi, out2=out2, first=first):
                invariant_substep(x_next[lo:hi], x[lo:hi], qi[lo:hi], act[lo:hi], out2[lo:hi],
                                  acc[lo:hi], first)

            for_row_parts(B * n, work)
            self._pending = (None, buf, 1 if first else self._pending[2] + 1)
            self.x = out
            self._p_prior = None

    def _split_exact_work(self):
        """The work of :meth:`platoon.ekf.CentralizedEKF._exact_terms`, rows split in threads.

        The same buffers and keys, with :class:`platoon.parallel.SplitPlan` for the plans.
        """
        Bn = self.B * self.n
        X, U, H = np.empty((Bn, 4)), np.empty((Bn, 2)), np.empty(1)
        fns = self.functions
        return {"X": X, "U": U, "H": H,
                "f": SplitPlan(fns.motion_exact, [X, U, H, self.q]),
                "J": SplitPlan(fns.motion_exact_jacobian, [X, U, H, self.q])}

