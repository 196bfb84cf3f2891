"""Centralized extended Kalman filter for cooperative localization (SPEC section 3, Eq. 1-3).

One estimator code serves one platoon, many platoons batched, and a fleet-wide filter: ``B``
independent estimators of ``n`` agent slots each, joint state ``x (B, n, 4)`` and covariance
``P (B, 4n, 4n)``.

Prediction (Eq. 2), ``N`` Euler substeps of ``h = dt / N``::

    x += h f(x, u)                      f: Eq. 4 (generated ``motion``)
    P += h (A P + P A^T + Q)            A = df/dx (generated ``motion_jacobian``), block diagonal

``A P`` is a batched product of each agent's 4x4 block with its 4 rows of ``P``; no dense
``4n x 4n`` ``A`` is formed. The noises ``zeta_v``, ``zeta_omega`` of Eq. 4 enter added to the
inputs, with spectral densities ``q_v`` (m^2/s) and ``q_omega`` (rad^2/s):
``Q = G diag(q_v, q_omega) G^T`` with ``G = df/du``. Eq. 4 is affine in ``u``, so the columns of
``G`` are exactly ``f(x, e_k) - f(x, 0)``, taken from the generated ``motion`` in the same call
as ``f(x, u)``.

Update (Eq. 3), all rows of a step at once per estimator, rows gathered from the one or two
agents they touch (``C`` is never formed densely). Two exact forms, chosen per call:

* covariance form (rows ``m <= 4n``): ``S = C P C^T + R``, ``K = P C^T S^-1``, Joseph update
  ``P = (I - K C) P (I - K C)^T + K R K^T`` evaluated with structured products;
* information form (rows ``m > 4n``, e.g. all altimeters and radars of a platoon):
  ``P+ = (P^-1 + C^T R^-1 C)^-1`` through the Cholesky factor ``L`` of the bracket,
  ``P+ = L^-T L^-1`` (a Gram matrix: symmetric positive semi-definite by construction),
  ``x += P+ C^T R^-1 nu``, ``NIS = nu^T R^-1 nu - g^T P+ g`` with ``g = C^T R^-1 nu``
  (Woodbury), so the ``m x m`` innovation covariance is never factorized.

Angle innovations (GPS heading, radar azimuth and elevation) are wrapped to (-pi, pi]. Radar
rows whose estimated horizontal distance is below :data:`platoon.sensors.RADAR_MIN_RANGE_M`
(where the bearing Jacobian is singular) or whose Jacobian is not finite are dropped and
counted in :attr:`UpdateInfo.dropped`, never divided by.

A padded (inactive) slot carries a unit covariance block, uncorrelated with every other slot;
it is never propagated, never measured and reported as zero variance / NaN NEES.

:class:`DenseEKF` is the same math with dense ``A`` and ``C`` and the textbook Joseph form, a
reference for tests and benchmarks.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from platoon.sensors import RADAR_MIN_RANGE_M, Measurements, SensorNoise, wrap_angle

__all__ = ["CentralizedEKF", "DenseEKF", "UpdateInfo", "FORMS"]

#: Estimators of at most this many states (4 per slot) assemble the information-form
#: ``C^T R^-1 C`` from a dense ``C`` (one batched product); larger ones scatter the rows'
#: 4x4 outer products into their agents' blocks (cost linear in the rows).
_DENSE_ROWS_MAX_STATES = 64

#: Update forms: ``"auto"`` picks the information form when there are more rows than states.
FORMS = ("auto", "covariance", "information")


@dataclass
class UpdateInfo:
    """What one update did.

    Attributes
    ----------
    nis : numpy.ndarray, shape (B,)
        Normalized innovation squared ``nu^T S^-1 nu`` of each estimator (0 without rows).
    dof : numpy.ndarray of int, shape (B,)
        Number of scalar rows used by each estimator (the chi-square degrees of freedom of
        ``nis``).
    dropped : numpy.ndarray of int, shape (B,)
        Radar rows (vectors) dropped because the estimated separation was below
        :data:`platoon.sensors.RADAR_MIN_RANGE_M` or the Jacobian was not finite: a collision
        or near-collision, reported rather than divided by.
    innovation : dict of str to numpy.ndarray
        Per kind (``gps (g,3)``, ``alt (a,)``, ``radar (r,3)``, ``radar2d (r2,2)``,
        ``landmark (l,2)``), ``y - h(x_prior)`` with angles wrapped (m, Pa, rad); NaN on dropped
        rows.
    dropped_rows : dict of str to numpy.ndarray of bool
        Per radar kind, which rows were dropped.
    form : str
        ``"covariance"``, ``"information"`` or ``"none"`` (no rows).
    """

    nis: np.ndarray
    dof: np.ndarray
    dropped: np.ndarray
    innovation: dict
    dropped_rows: dict
    form: str


def _block_diag_index(n):
    """Flat indices of the n diagonal 4x4 blocks of a (4n, 4n) matrix, shape (n, 4, 4)."""
    N = 4 * n
    k = np.arange(n)[:, None, None]
    i = np.arange(4)[None, :, None]
    j = np.arange(4)[None, None, :]
    return (4 * k + i) * N + 4 * k + j


def _spd_inverse(M):
    """Inverse of a batch of symmetric positive definite matrices, through their Cholesky factor.

    The result ``L^-T L^-1`` is a Gram matrix, symmetric positive semi-definite by construction.
    Large matrices go to LAPACK ``potrf``/``potri`` one estimator at a time (each call is heavy);
    small ones to numpy's batched Cholesky.

    Parameters
    ----------
    M : numpy.ndarray, shape (B, k, k)

    Returns
    -------
    numpy.ndarray, shape (B, k, k)

    Raises
    ------
    numpy.linalg.LinAlgError
        If a matrix is not positive definite.
    """
    B, k, _ = M.shape
    if k >= 48 and B <= 64:
        from scipy.linalg import lapack

        out = np.empty_like(M)
        for b in range(B):
            c, info = lapack.dpotrf(M[b], lower=False, clean=False)
            if info != 0:
                raise np.linalg.LinAlgError(f"matrix {b} is not positive definite (potrf info {info})")
            inv, info = lapack.dpotri(c, lower=False)
            if info != 0:
                raise np.linalg.LinAlgError(f"matrix {b} is singular (potri info {info})")
            upper = np.triu(inv)
            out[b] = upper + np.triu(inv, 1).T
        return out
    L = np.linalg.cholesky(M)
    if 8 <= k and B <= 64:
        # The inverse of a triangular factor by LAPACK trtri, a third of the work of the
        # general inverse (LU) numpy would do.
        from scipy.linalg import lapack

        Linv = np.empty_like(L)
        for b in range(B):
            Linv[b], info = lapack.dtrtri(L[b], lower=1)
            if info != 0:
                raise np.linalg.LinAlgError(f"matrix {b} has a singular Cholesky factor (trtri info {info})")
    else:
        Linv = np.linalg.inv(L)
    return Linv.transpose(0, 2, 1) @ Linv


def _as_float_array(name, a, shape=None):
    try:
        a = np.array(a, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be an array of real numbers, got {type(a).__name__}") from None
    if shape is not None and a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    return a


@dataclass
class _Rows:
    """Scalar measurement rows, flattened over kinds (internal)."""

    b: np.ndarray  # (m,) estimator
    a1: np.ndarray  # (m,) first agent touched
    a2: np.ndarray  # (m,) second agent (== a1 with H2 = 0 for one-agent rows)
    H1: np.ndarray  # (m, 4)
    H2: np.ndarray  # (m, 4)
    nu: np.ndarray  # (m,) innovation, angles wrapped
    var: np.ndarray  # (m,) noise variance
    valid: np.ndarray  # (m,) bool
    innovation: dict
    dropped_rows: dict
    dropped: np.ndarray  # (B,)


class _Base:
    """Validation, state and measurement-row assembly shared by both filters."""

    def __init__(self, x0, P0, *, q_v, q_omega, noise=None, active=None, functions=None,
                 form="auto"):
        x0 = _as_float_array("x0", x0)
        if x0.ndim != 3 or x0.shape[2] != 4:
            raise ValueError(f"x0 must have shape (B, n, 4), got {x0.shape}")
        B, n, _ = x0.shape
        if B < 1 or n < 1:
            raise ValueError(f"x0 must hold at least one estimator and one slot, got {x0.shape}")
        N = 4 * n
        P0 = _as_float_array("P0", P0)
        if P0.shape == (B, n, 4, 4):
            P = np.zeros((B, N, N))
            P.reshape(B, -1)[:, _block_diag_index(n).ravel()] = P0.reshape(B, -1)
        elif P0.shape == (B, N, N):
            P = P0.copy()
        else:
            raise ValueError(f"P0 must have shape ({B}, {N}, {N}) or ({B}, {n}, 4, 4), got {P0.shape}")
        for name, v in (("x0", x0), ("P0", P)):
            if not np.isfinite(v).all():
                raise ValueError(f"{name} must be finite")
        if not np.allclose(P, P.transpose(0, 2, 1), rtol=1e-10, atol=1e-12):
            raise ValueError("P0 must be symmetric")
        for name, q in (("q_v", q_v), ("q_omega", q_omega)):
            if isinstance(q, bool) or not np.isscalar(q) or not np.isfinite(q) or q < 0:
                raise ValueError(f"{name} must be a finite spectral density >= 0, got {q!r}")
        if noise is None:
            noise = SensorNoise()
        if not isinstance(noise, SensorNoise):
            raise TypeError(f"noise must be a SensorNoise, got {type(noise).__name__}")
        if active is None:
            active = np.ones((B, n), dtype=bool)
        active = np.asarray(active)
        if active.shape != (B, n) or active.dtype != bool:
            raise ValueError(f"active must be a bool array of shape ({B}, {n}), got {active.dtype} {active.shape}")
        if form not in FORMS:
            raise ValueError(f"form must be one of {FORMS}, got {form!r}")
        if functions is None:
            from platoon.loader import load_functions

            functions = load_functions()
        self.B, self.n, self.N = B, n, N
        self.q = np.array([float(q_v), float(q_omega)])
        self.noise = noise
        self.active = active.copy()
        self.functions = functions
        self.form = form
        self._diag_idx = _block_diag_index(n).ravel()
        self._amask = np.repeat(active, 4, axis=1).astype(float)  # (B, N)
        # Inactive slots: unit block, no correlation (never read, never influences anything).
        P *= self._amask[:, :, None] * self._amask[:, None, :]
        eye_inactive = np.repeat(~active, 4, axis=1).astype(float)
        P[:, np.arange(N), np.arange(N)] += eye_inactive
        self.x = x0.copy()
        self.P = 0.5 * (P + P.transpose(0, 2, 1))

    # -- shared pieces -------------------------------------------------------------------------

    def _check_u(self, u, dt, substeps):
        u = _as_float_array("u", u, (self.B, self.n, 2))
        if not np.isfinite(u).all():
            raise ValueError("u must be finite")
        if isinstance(dt, bool) or not np.isscalar(dt) or not np.isfinite(dt) or dt < 0:
            raise ValueError(f"dt must be a finite time step >= 0 (s), got {dt!r}")
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
        return u

    def _motion_terms(self, x, u):
        """f (B,n,4), A (B,n,4,4), G (B,n,4,2) at x, from the generated functions."""
        B, n = self.B, self.n
        X = x.reshape(B * n, 4)
        U = u.reshape(B * n, 2)
        e = np.zeros((3, B * n, 2))
        e[1, :, 0] = 1.0
        e[2, :, 1] = 1.0
        (F,) = self.functions.motion(np.concatenate([X, X, X, X]),
                                     np.concatenate([U, e[0], e[1], e[2]]))
        F = F.reshape(4, B, n, 4)
        (A,) = self.functions.motion_jacobian(X, U)
        m = self.active[:, :, None].astype(float)
        f = F[0] * m
        G = np.stack([F[2] - F[1], F[3] - F[1]], axis=-1) * m[..., None]
        A = A.reshape(B, n, 4, 4) * m[..., None]
        return f, A, G

    def _process_block(self, G, h):
        """Diagonal 4x4 blocks of h Q = h G diag(q) G^T, shape (B, n, 4, 4)."""
        # Elementwise, the same products and sum as einsum("bnik,k,bnjk->bnij", G, q, G).
        q = self.q
        return h * ((G[..., :, None, 0] * q[0]) * G[..., None, :, 0]
                    + (G[..., :, None, 1] * q[1]) * G[..., None, :, 1])

    def _rows(self, meas):
        """Scalar rows of all measurement kinds at the current estimate."""
        if not isinstance(meas, Measurements):
            raise TypeError(f"meas must be a Measurements, got {type(meas).__name__}")
        B, n, fns, noise, x = self.B, self.n, self.functions, self.noise, self.x
        parts = []
        innovation, dropped_rows = {}, {}
        dropped = np.zeros(B, dtype=np.intp)

        def check(kind, b, *agents):
            if b.size == 0:
                return
            if b.min() < 0 or b.max() >= B:
                raise ValueError(f"Measurements.{kind}_b must be in [0, {B}), got {b.min()}..{b.max()}")
            for a in agents:
                if a.min() < 0 or a.max() >= n:
                    raise ValueError(f"Measurements of kind {kind} touch slot {a.max()} outside [0, {n})")
                if not self.active[b, a].all():
                    raise ValueError(f"Measurements of kind {kind} touch an inactive slot")

        def add(b, a1, a2, H1, H2, nu, var, valid):
            k = nu.shape[1]
            parts.append((
                np.repeat(b, k), np.repeat(a1, k), np.repeat(a2, k),
                H1.reshape(-1, 4), H2.reshape(-1, 4), nu.reshape(-1),
                np.broadcast_to(var, nu.shape).reshape(-1), np.repeat(valid, k),
            ))

        # GPS (Eq. 5)
        b, a = meas.gps_b, meas.gps_agent
        check("gps", b, a)
        if b.size:
            xa = x[b, a]
            (yh,) = fns.gps(xa)
            (H,) = fns.gps_jacobian(xa)
            nu = meas.gps_y - yh
            nu[:, 2] = wrap_angle(nu[:, 2])
            add(b, a, a, H, np.zeros_like(H), nu, noise.gps_var, np.ones(b.size, bool))
            innovation["gps"] = nu
        else:
            innovation["gps"] = np.zeros((0, 3))
        # Altimeter (Eq. 6)
        b, a = meas.alt_b, meas.alt_agent
        check("alt", b, a)
        if b.size:
            xa = x[b, a]
            c = noise.altimeter_constants
            (yh,) = fns.altimeter(xa, c)
            (H,) = fns.altimeter_jacobian(xa, c)
            nu = meas.alt_y[:, None] - yh
            add(b, a, a, H, np.zeros_like(H), nu, noise.altimeter_var, np.ones(b.size, bool))
            innovation["alt"] = nu[:, 0]
        else:
            innovation["alt"] = np.zeros(0)
        # Radar (Eq. 7), planar radar and landmarks (SPEC 8)
        for kind, fname, var, ang in (("radar", "radar", noise.radar_var, slice(1, 3)),
                                      ("radar2d", "radar2d", noise.radar2d_var, slice(1, 2)),
                                      ("landmark", "radar2d", noise.radar2d_var, slice(1, 2))):
            k = len(var)
            b = getattr(meas, kind + "_b")
            i = getattr(meas, kind + "_i")
            if kind == "landmark":
                check(kind, b, i)
                j = i
                xi = x[b, i]
                xj = np.zeros((b.size, 4))
                xj[:, :2] = meas.landmark_pos
            else:
                j = getattr(meas, kind + "_j")
                check(kind, b, i, j)
                if b.size and (i == j).any():
                    raise ValueError(f"Measurements.{kind}_i and {kind}_j must differ (an agent does not observe itself)")
                xi, xj = x[b, i], x[b, j]
            y = getattr(meas, kind + "_y")
            if b.size == 0:
                innovation[kind] = np.zeros((0, k))
                dropped_rows[kind] = np.zeros(0, bool)
                continue
            (yh,) = fns.__getattr__(fname)(xi, xj)
            Hi, Hj = fns.__getattr__(fname + "_jacobian")(xi, xj)
            if kind == "landmark":
                Hj = np.zeros_like(Hi)
            horizontal = np.hypot(xj[:, 0] - xi[:, 0], xj[:, 1] - xi[:, 1])
            valid = (horizontal >= RADAR_MIN_RANGE_M) & np.isfinite(Hi).all(axis=(1, 2)) \
                & np.isfinite(Hj).all(axis=(1, 2)) & np.isfinite(yh).all(axis=1)
            nu = y - yh
            nu[:, ang] = wrap_angle(nu[:, ang])
            bad = ~valid
            if bad.any():
                nu[bad] = 0.0
                Hi[bad] = 0.0
                Hj[bad] = 0.0
                dropped += np.bincount(b[bad], minlength=B)
            add(b, i, j, Hi, Hj, nu, var, valid)
            shown = nu.copy()
            shown[bad] = np.nan
            innovation[kind] = shown
            dropped_rows[kind] = bad
        if parts:
            cols = [np.concatenate(c) for c in zip(*parts)]
        else:
            cols = [np.zeros(0, np.intp)] * 3 + [np.zeros((0, 4))] * 2 + [np.zeros(0)] * 2 + [np.zeros(0, bool)]
        b, a1, a2, H1, H2, nu, var, valid = cols
        return _Rows(b, a1, a2, H1, H2, nu, np.ascontiguousarray(var), valid, innovation,
                     dropped_rows, dropped)

    # -- read-outs -----------------------------------------------------------------------------

    def _blocks(self):
        return self.P.reshape(self.B, -1)[:, self._diag_idx].reshape(self.B, self.n, 4, 4)

    def position_variance(self) -> np.ndarray:
        """Variances of px and py of each agent (m^2), shape (B, n); 0 for inactive slots.

        Returns
        -------
        numpy.ndarray, shape (B, n, 2)
        """
        blocks = self._blocks()
        var = np.stack([blocks[..., 0, 0], blocks[..., 1, 1]], axis=-1)
        return var * self.active[..., None]

    def nees_xy(self, x_true) -> np.ndarray:
        """Per-agent x-y normalized estimation error squared (2 degrees of freedom).

        Parameters
        ----------
        x_true : array_like, shape (B, n, 4)
            True states (m, m, m, rad).

        Returns
        -------
        numpy.ndarray, shape (B, n)
            ``e^T P_xy^-1 e`` with ``e`` the x-y error (dimensionless); NaN for inactive slots.
        """
        x_true = _as_float_array("x_true", x_true, (self.B, self.n, 4))
        e = x_true[..., :2] - self.x[..., :2]
        Pxy = self._blocks()[..., :2, :2]
        nees = np.einsum("bni,bni->bn", e, np.linalg.solve(Pxy, e[..., None])[..., 0])
        return np.where(self.active, nees, np.nan)


class CentralizedEKF(_Base):
    """Batched centralized EKF with block-structured prediction and row-gathered update.

    Parameters
    ----------
    x0 : array_like, shape (B, n, 4)
        Initial estimates ``[px, py, pz, psi]`` (m, m, m, rad) of ``B`` estimators of ``n`` slots.
    P0 : array_like, shape (B, 4n, 4n) or (B, n, 4, 4)
        Initial covariance (m^2, rad^2, ...), full or as per-agent blocks (block diagonal);
        symmetric positive definite on the active slots.
    q_v : float
        Spectral density of the speed noise ``zeta_v`` (m^2/s), Eq. 4.
    q_omega : float
        Spectral density of the turn-rate noise ``zeta_omega`` (rad^2/s), Eq. 4.
    noise : SensorNoise, optional
        Measurement noise standard deviations; default ``SensorNoise()``.
    active : array_like of bool, shape (B, n), optional
        Slots in use (default all).
    functions : platoon.loader.GeneratedFunctions, optional
        Default :func:`platoon.loader.load_functions`.
    form : {"auto", "covariance", "information"}
        Update form; ``"auto"`` takes the information form when an estimator has more scalar
        rows than states and falls back to the covariance form if ``P`` is not positive definite.

    Attributes
    ----------
    x : numpy.ndarray, shape (B, n, 4)
    P : numpy.ndarray, shape (B, 4n, 4n)
    """

    def predict(self, u, dt, substeps=10):
        """Propagate estimates and covariance over ``dt`` (Eq. 2, ``substeps`` Euler steps).

        Parameters
        ----------
        u : array_like, shape (B, n, 2)
            Inputs ``[v, omega]`` (m/s, rad/s), held over the step.
        dt : float
            Step length (s), >= 0.
        substeps : int
            Number ``N`` of Euler substeps (>= 1).
        """
        u = self._check_u(u, dt, substeps)
        if dt == 0:
            return
        h = dt / substeps
        B, n, N = self.B, self.n, self.N
        w = self._predict_work()
        AP4, AP, S = w["AP4"], w["AP"], w["S"]
        flat_diag = self._diag_idx
        P = self.P
        for step in range(substeps):
            f, A, G = self._motion_terms_planned(w, self.x, u)
            np.matmul(A, P.reshape(B, n, 4, N), out=AP4)
            np.add(AP, AP.transpose(0, 2, 1), out=S)
            S *= h
            if step == 0:
                P = P + S  # a new array: the caller's reference to the old P stays valid
            else:
                P += S
            P.reshape(B, -1)[:, flat_diag] += self._process_block(G, h).reshape(B, -1)
            self.x = self.x + h * f
        Pn = np.add(P, P.transpose(0, 2, 1))
        Pn *= 0.5
        self.P = Pn

    def _predict_work(self):
        """Buffers and generated-function plans of :meth:`predict` (built once)."""
        w = getattr(self, "_work", None)
        if w is not None:
            return w
        B, n, N = self.B, self.n, self.N
        Bn = B * n
        XX = np.empty((4 * Bn, 4))
        UU = np.zeros((4 * Bn, 2))
        UU[2 * Bn:3 * Bn, 0] = 1.0
        UU[3 * Bn:, 1] = 1.0
        fns = self.functions
        w = {
            "XX": XX, "UU": UU,
            "f": fns.motion.plan([XX, UU]),
            "A": fns.motion_jacobian.plan([XX[:Bn], UU[:Bn]]),
            "AP4": np.empty((B, n, 4, N)),
            "S": np.empty((B, N, N)),
            "m": self.active[:, :, None].astype(float),
        }
        w["AP"] = w["AP4"].reshape(B, N, N)
        w["m4"] = w["m"][..., None]
        self._work = w
        return w

    def _motion_terms_planned(self, w, x, u):
        """As :meth:`_motion_terms`, on the preallocated buffers of :meth:`_predict_work`."""
        B, n = self.B, self.n
        Bn = B * n
        XX, UU = w["XX"], w["UU"]
        np.copyto(XX.reshape(4, Bn, 4), x.reshape(1, Bn, 4))
        np.copyto(UU[:Bn], u.reshape(Bn, 2))
        (F,) = w["f"]()
        (A,) = w["A"]()
        F = F.reshape(4, B, n, 4)
        m = w["m"]
        f = F[0] * m
        G = np.stack([F[2] - F[1], F[3] - F[1]], axis=-1) * w["m4"]
        A = A.reshape(B, n, 4, 4) * w["m4"]
        return f, A, G

    # -- update --------------------------------------------------------------------------------

    def _padded(self, rows):
        """Rows padded per estimator to the largest count: arrays of shape (B, m)."""
        B = self.B
        counts = np.bincount(rows.b, minlength=B)
        m = int(counts.max()) if rows.b.size else 0
        order = np.argsort(rows.b, kind="stable")
        b = rows.b[order]
        start = np.concatenate([[0], np.cumsum(counts)[:-1]])
        slot = np.arange(b.size) - start[b]
        out = {}
        for name, fill in (("a1", 0), ("a2", 0), ("nu", 0.0), ("var", 1.0)):
            v = getattr(rows, name)
            arr = np.full((B, m), fill, dtype=v.dtype)
            arr[b, slot] = v[order]
            out[name] = arr
        for name in ("H1", "H2"):
            arr = np.zeros((B, m, 4))
            arr[b, slot] = getattr(rows, name)[order]
            out[name] = arr
        w = np.zeros((B, m))
        w[b, slot] = np.where(rows.valid[order], 1.0 / rows.var[order], 0.0)
        out["w"] = w
        out["valid"] = w > 0
        return out, m

    def _gather(self, M, a1, H1, a2, H2):
        """``C M`` for ``M`` of shape (B, 4n, K), from the rows' agent blocks: (B, m, K)."""
        B, n = self.B, self.n
        Mr = M.reshape(B, n, 4, M.shape[-1])
        bi = np.arange(B)[:, None]
        return np.einsum("bmk,bmkc->bmc", H1, Mr[bi, a1]) + np.einsum("bmk,bmkc->bmc", H2, Mr[bi, a2])

    def update(self, meas) -> UpdateInfo:
        """Correct the estimates with all measurements of a step (Eq. 3).

        Parameters
        ----------
        meas : Measurements
            Rows for any of the ``B`` estimators; they must touch active slots only.

        Returns
        -------
        UpdateInfo
        """
        rows = self._rows(meas)
        B, n, N = self.B, self.n, self.N
        dof = np.bincount(rows.b[rows.valid], minlength=B).astype(np.intp)
        if not rows.valid.any():
            return UpdateInfo(np.zeros(B), dof, rows.dropped, rows.innovation, rows.dropped_rows, "none")
        pad, m = self._padded(rows)
        form = self.form
        if form == "auto":
            form = "information" if m > N else "covariance"
        if form == "information":
            try:
                nis = self._update_information(pad)
            except np.linalg.LinAlgError:
                if self.form == "information":
                    raise
                form = "covariance"
        if form == "covariance":
            nis = self._update_covariance(pad)
        return UpdateInfo(nis, dof, rows.dropped, rows.innovation, rows.dropped_rows, form)

    def _update_covariance(self, r):
        P = self.P
        wnu = r["nu"] * r["valid"]
        var = np.where(r["valid"], r["var"], 1.0)
        CP = self._gather(P, r["a1"], r["H1"], r["a2"], r["H2"])  # (B, m, N)
        S = self._gather(CP.transpose(0, 2, 1), r["a1"], r["H1"], r["a2"], r["H2"])
        S = 0.5 * (S + S.transpose(0, 2, 1))
        m = S.shape[1]
        S[:, np.arange(m), np.arange(m)] += var
        KT = np.linalg.solve(S, CP)  # K^T, (B, m, N)
        nis = np.einsum("bm,bm->b", wnu, np.linalg.solve(S, wnu[..., None])[..., 0])
        self.x = self.x + np.einsum("bmN,bm->bN", KT, wnu).reshape(self.B, self.n, 4)
        K = KT.transpose(0, 2, 1)
        MP = P - K @ CP  # (I - K C) P
        CMPt = self._gather(MP.transpose(0, 2, 1), r["a1"], r["H1"], r["a2"], r["H2"])  # C (MP)^T
        Pn = MP - CMPt.transpose(0, 2, 1) @ KT + K @ (var[..., None] * KT)
        self.P = 0.5 * (Pn + Pn.transpose(0, 2, 1))
        return nis

    def _update_information(self, r):
        B, n, N = self.B, self.n, self.N
        w = r["w"]
        wnu = w * r["nu"]
        m = w.shape[1]
        if N <= _DENSE_ROWS_MAX_STATES:
            # Small estimators: the rows as a dense C (B, m, N), J = C^T W C by one batched
            # product (cheaper than the scatter below at this size).
            C = np.zeros((B, m, N))
            bi = np.arange(B)[:, None, None]
            ri = np.arange(m)[None, :, None]
            k = np.arange(4)
            C[bi, ri, 4 * r["a1"][..., None] + k] = r["H1"]
            C[bi, ri, 4 * r["a2"][..., None] + k] += r["H2"]
            CT = C.transpose(0, 2, 1)
            J = CT @ (w[..., None] * C)
            g = np.einsum("bNm,bm->bN", CT, wnu)
        else:
            bidx = np.broadcast_to(np.arange(B)[:, None], w.shape)
            # J = C^T R^-1 C: scatter of each row's 4x4 outer products into its agents' blocks.
            J = np.zeros(B * N * N)
            k = np.arange(4)
            for ap, Hp in ((r["a1"], r["H1"]), (r["a2"], r["H2"])):
                rowi = (bidx * N + 4 * ap)[..., None, None] + k[:, None]  # (B, m, 4, 1)
                for aq, Hq in ((r["a1"], r["H1"]), (r["a2"], r["H2"])):
                    coli = (4 * aq)[..., None, None] + k[None, :]  # (B, m, 1, 4)
                    idx = (rowi * N + coli).ravel()
                    vals = (w[..., None, None] * Hp[..., :, None] * Hq[..., None, :]).ravel()
                    J += np.bincount(idx, weights=vals, minlength=B * N * N)
            J = J.reshape(B, N, N)
            g = np.zeros(B * N)
            for ap, Hp in ((r["a1"], r["H1"]), (r["a2"], r["H2"])):
                idx = ((bidx * N + 4 * ap)[..., None] + k).ravel()
                g += np.bincount(idx, weights=(wnu[..., None] * Hp).ravel(), minlength=B * N)
            g = g.reshape(B, N)
        Y = _spd_inverse(self.P) + J
        Pn = _spd_inverse(Y)
        dx = np.einsum("bij,bj->bi", Pn, g)
        nis = np.einsum("bm,bm->b", wnu, r["nu"]) - np.einsum("bi,bi->b", g, dx)
        self.x = self.x + dx.reshape(B, n, 4)
        self.P = 0.5 * (Pn + Pn.transpose(0, 2, 1))
        return nis


class DenseEKF(_Base):
    """The same filter with dense ``4n x 4n`` ``A`` and dense ``C``: the reference.

    Textbook Eq. 2-3: ``P += h (A P + P A^T + Q)`` with dense block-diagonal ``A`` and ``Q``;
    ``K = P C^T (C P C^T + R)^-1``, ``x += K nu``, Joseph form
    ``P = (I - K C) P (I - K C)^T + K R K^T``. Parameters as :class:`CentralizedEKF`
    (``form`` is ignored). Slow at fleet size by design.
    """

    def dense_A(self, A_blocks):
        """Dense block-diagonal matrix from per-agent blocks.

        Parameters
        ----------
        A_blocks : ndarray, shape (B, n, 4, 4)
            Motion Jacobian blocks (1/s).

        Returns
        -------
        ndarray, shape (B, 4n, 4n)
        """
        D = np.zeros((self.B, self.N * self.N))
        D[:, self._diag_idx] = A_blocks.reshape(self.B, -1)
        return D.reshape(self.B, self.N, self.N)

    def predict(self, u, dt, substeps=10):
        """As :meth:`CentralizedEKF.predict`, with dense matrices.

        Parameters
        ----------
        u : ndarray, shape (B, n, 2)
            Commanded ``[v, omega]`` (m/s, rad/s).
        dt : float
            Time to propagate over (s).
        substeps : int
            Number ``N`` of Euler substeps (Eq. 2).
        """
        u = self._check_u(u, dt, substeps)
        if dt == 0:
            return
        h = dt / substeps
        for _ in range(substeps):
            f, A, G = self._motion_terms(self.x, u)
            Ad = self.dense_A(A)
            Qd = self.dense_A(self._process_block(G, 1.0))
            self.P = self.P + h * (Ad @ self.P + self.P @ Ad.transpose(0, 2, 1) + Qd)
            self.x = self.x + h * f
        self.P = 0.5 * (self.P + self.P.transpose(0, 2, 1))

    def dense_C(self, rows):
        """Dense ``C`` (B, m, 4n), ``R`` (B, m, m) and innovations (B, m), padded rows zero.

        Parameters
        ----------
        rows : object
            Gathered measurement rows (internal), as built from a :class:`Measurements`.
        """
        B, N = self.B, self.N
        keep = rows.valid
        order = np.argsort(rows.b[keep], kind="stable")
        b = rows.b[keep][order]
        counts = np.bincount(b, minlength=B)
        m = int(counts.max()) if b.size else 0
        slot = np.arange(b.size) - np.concatenate([[0], np.cumsum(counts)[:-1]])[b]
        C = np.zeros((B, m, N))
        R = np.zeros((B, m, m)) + np.eye(m)
        nu = np.zeros((B, m))
        a1, a2 = rows.a1[keep][order], rows.a2[keep][order]
        H1, H2 = rows.H1[keep][order], rows.H2[keep][order]
        for c in range(4):
            C[b, slot, 4 * a1 + c] += H1[:, c]
            C[b, slot, 4 * a2 + c] += H2[:, c]
        R[b, slot, slot] = rows.var[keep][order]
        nu[b, slot] = rows.nu[keep][order]
        return C, R, nu

    def update(self, meas) -> UpdateInfo:
        """As :meth:`CentralizedEKF.update`, with dense ``C`` and the textbook Joseph form.

        Parameters
        ----------
        meas : Measurements
            All measurements of the step.

        Returns
        -------
        UpdateInfo
        """
        rows = self._rows(meas)
        B, N = self.B, self.N
        dof = np.bincount(rows.b[rows.valid], minlength=B).astype(np.intp)
        if not rows.valid.any():
            return UpdateInfo(np.zeros(B), dof, rows.dropped, rows.innovation, rows.dropped_rows, "none")
        C, R, nu = self.dense_C(rows)
        P = self.P
        S = C @ P @ C.transpose(0, 2, 1) + R
        K = np.linalg.solve(S, C @ P).transpose(0, 2, 1)
        nis = np.einsum("bm,bm->b", nu, np.linalg.solve(S, nu[..., None])[..., 0])
        self.x = self.x + np.einsum("bNm,bm->bN", K, nu).reshape(self.B, self.n, 4)
        M = np.eye(N) - K @ C
        Pn = M @ P @ M.transpose(0, 2, 1) + K @ R @ K.transpose(0, 2, 1)
        self.P = 0.5 * (Pn + Pn.transpose(0, 2, 1))
        return UpdateInfo(nis, dof, rows.dropped, rows.innovation, rows.dropped_rows, "dense")
