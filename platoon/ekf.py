"""Centralized extended Kalman filters for cooperative localization (SPEC section 3, Eq. 1-3).

One estimator code serves one platoon, many platoons batched, and a fleet-wide filter: ``B``
independent estimators of ``n`` agent slots each, joint state ``x (B, n, 4)`` and covariance
``P (B, 4n, 4n)``. Three kinds share it (``kind``):

* ``"ekf"``: the paper's filter, linearized at the current estimate;
* ``"oc-ekf"``: observability-constrained EKF (Huang, Mourikis, Roumeliotis, Autonomous Robots
  2011): each agent's transition is evaluated with the displacement between successive
  *propagated* estimates ``p_{k+1|k} - p_{k|k-1}`` instead of starting from the posterior, so
  that ``H_k Phi_{k,1} N_1 = 0`` for the nullspace ``N`` of global x-y translation and rotation
  about z: between GPS fixes the filter gains no spurious information about them;
* ``"invariant"``: right-invariant EKF (Barrau, Bonnabel 2017) on SE(2) x altitude per agent.
  The covariance is that of ``delta`` with ``X = exp(delta) X_hat``, ``X = (R(psi), p_xy)``,
  ``delta = [dp_x, dp_y, dz, dtheta]``: with body-frame inputs the error dynamics are
  autonomous (transition identity, noise through ``Ad_{X_hat}``), a relative radar measurement
  depends on the error only through ``delta_i - delta_j`` (a common global transform is exactly
  unobservable), the update retracts ``X_hat <- exp(K nu) X_hat`` (generated ``se2_retract``)
  and every read-out (``P``, the x-y variances, NEES) is pushed forward to the state coordinates
  ``[px, py, pz, psi]`` with the retraction's Jacobian ``T`` (``P_state = T P T^T``).

Prediction (``prediction``), ``N`` substeps of ``h = dt / N``:

* ``"exact"``: Eq. 4 integrated in closed form for constant inputs (generated ``motion_exact``,
  Taylor series near ``omega h = 0``), ``P <- Phi P Phi^T + Q_d`` with the exact transition
  ``Phi`` and ``Q_d`` the integral of the process noise along the exact arc; invariant:
  ``P <- P + Q_d`` (identity transition);
* ``"euler"``: Eq. 2 as printed, ``x += h f``, ``P += h (A P + P A^T + Q)``.

``A P`` is a batched product of each agent's 4x4 block with its 4 rows of ``P``; no dense
``4n x 4n`` transition is formed. The noises ``zeta_v``, ``zeta_omega`` of Eq. 4 enter added to
the inputs, with spectral densities ``q_v`` (m^2/s) and ``q_omega`` (rad^2/s).

Update (Eq. 3), all rows of a step at once per estimator, rows gathered from the one or two
agents they touch (``C`` is never formed densely). Before it, each measurement (a GPS fix, an
altimeter reading, a radar pair, a landmark) gets its marginal NIS ``nu_i^T S_i^-1 nu_i``,
``S_i = H_i P H_i^T + R_i``; with ``gate_probability`` a measurement above the chi-square
quantile of its rows is not used (counted in :class:`UpdateInfo`). Two exact forms:

* covariance form (rows ``m <= 4n``): ``S = C P C^T + R``, ``K = P C^T S^-1``, Joseph update
  ``P = (I - K C) P (I - K C)^T + K R K^T`` evaluated with structured products;
* information form (rows ``m > 4n``): ``P+ = (P^-1 + C^T R^-1 C)^-1`` through Cholesky factors
  (a Gram matrix: symmetric positive semi-definite by construction), ``x += P+ C^T R^-1 nu``,
  ``NIS = nu^T R^-1 nu - g^T P+ g`` with ``g = C^T R^-1 nu`` (Woodbury) and
  ``log det S = log det R + log det P + log det (P^-1 + C^T R^-1 C)`` (determinant lemma), so
  the ``m x m`` innovation covariance is never factorized.

For small estimators (at most :data:`_DENSE_ROWS_MAX_STATES` states) the information form and
the marginal gate run as compiled loops per estimator (:mod:`platoon.kernels`, numba; the same equations); the batched numpy code
stays beside them as their reference.

Angle innovations (GPS heading, radar azimuth and elevation) are wrapped to (-pi, pi]. Radar
rows whose estimated horizontal distance is below :data:`platoon.sensors.RADAR_MIN_RANGE_M`
(where the bearing Jacobian is singular) or whose Jacobian is not finite are dropped and
counted in :attr:`UpdateInfo.dropped`, never divided by. A measurement value that is not finite
is refused (``ValueError`` naming the kind and row) before any work: drop it upstream.

A padded (inactive) slot carries a unit covariance block, uncorrelated with every other slot;
it is never propagated, never measured and reported as zero variance / NaN NEES.

:class:`DenseEKF` is the same math of each kind with dense transition and ``C`` and the
textbook Joseph form, a reference for tests and benchmarks.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from platoon.lapack_pool import scipy_lapack_single_thread
from platoon.sensors import RADAR_MIN_RANGE_M, Measurements, SensorNoise, wrap_angle

__all__ = ["CentralizedEKF", "DenseEKF", "UpdateInfo", "CovarianceError", "FORMS", "KINDS", "PREDICTIONS",
           "MEASUREMENT_KINDS", "DEFAULT_KIND", "DEFAULT_PREDICTION", "DEFAULT_GATE_PROBABILITY"]

#: Estimators of at most this many states (4 per slot) assemble the information-form
#: ``C^T R^-1 C`` from a dense ``C`` (one batched product); larger ones scatter the rows'
#: 4x4 outer products into their agents' blocks (cost linear in the rows).
_DENSE_ROWS_MAX_STATES = 64
#: Estimators of at most :data:`_DENSE_ROWS_MAX_STATES` states update through the compiled
#: kernels of :mod:`platoon.kernels` (numba); false: the batched numpy reference.
_USE_KERNELS = True

#: Update forms: ``"auto"`` picks the information form when there are more rows than states.
FORMS = ("auto", "covariance", "information")
#: Estimator kinds (module docstring).
KINDS = ("ekf", "oc-ekf", "invariant")
#: Predictions: Eq. 4 in closed form, or Eq. 2's Euler substeps.
PREDICTIONS = ("exact", "euler")
#: Measurement kinds, the keys of the per-kind dictionaries of :class:`UpdateInfo`.
MEASUREMENT_KINDS = ("gps", "alt", "radar", "radar2d", "landmark")
#: Default kind, prediction and gate (chosen from the seeded Monte Carlo of the README section
#: "Simulation and the estimator").
DEFAULT_KIND = "invariant"
DEFAULT_PREDICTION = "exact"
DEFAULT_GATE_PROBABILITY = 0.9999


class CovarianceError(ValueError):
    """The covariance of an estimator lost positive definiteness (a result is never written)."""


@dataclass
class UpdateInfo:
    """What one update did.

    Attributes
    ----------
    nis : numpy.ndarray, shape (B,)
        Normalized innovation squared ``nu^T S^-1 nu`` of each estimator over the rows used
        (0 without rows).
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
        ``"covariance"``, ``"information"``, ``"dense"`` or ``"none"`` (no rows).
    gated : dict of str to numpy.ndarray of int, shape (B,)
        Per measurement kind, measurements (vectors) of each estimator not used because their
        NIS exceeded the gate.
    gated_rows : dict of str to numpy.ndarray of bool
        Per measurement kind, which measurements were gated (shape (rows,)).
    measurement_nis : dict of str to numpy.ndarray
        Per measurement kind, ``nu_i^T S_i^-1 nu_i`` of each measurement with its marginal
        ``S_i = H_i P H_i^T + R_i`` at the prior (the gated quantity; NaN on dropped rows).
    nis_by_kind : dict of str to numpy.ndarray, shape (B,)
        Per measurement kind, the sum of ``measurement_nis`` over the measurements used.
    dof_by_kind : dict of str to numpy.ndarray of int, shape (B,)
        Per measurement kind, the scalar rows used (the expected value of ``nis_by_kind``).
    loglik : numpy.ndarray, shape (B,)
        Gaussian log-likelihood of the innovations used,
        ``-0.5 (m log 2 pi + log det S + nis)`` (0 without rows).
    """

    nis: np.ndarray
    dof: np.ndarray
    dropped: np.ndarray
    innovation: dict
    dropped_rows: dict
    form: str
    gated: dict = field(default_factory=dict)
    gated_rows: dict = field(default_factory=dict)
    measurement_nis: dict = field(default_factory=dict)
    nis_by_kind: dict = field(default_factory=dict)
    dof_by_kind: dict = field(default_factory=dict)
    loglik: np.ndarray = None


def _block_diag_index(n):
    """Flat indices of the n diagonal 4x4 blocks of a (4n, 4n) matrix, shape (n, 4, 4)."""
    N = 4 * n
    k = np.arange(n)[:, None, None]
    i = np.arange(4)[None, :, None]
    j = np.arange(4)[None, None, :]
    return (4 * k + i) * N + 4 * k + j


_UPPER_MASKS: dict = {}


def _upper_mask(k):
    m = _UPPER_MASKS.get(k)
    if m is None:
        m = _UPPER_MASKS[k] = np.triu(np.ones((k, k), bool))
    return m


def _spd_inverse(M, *, logdet=False, symmetric=True):
    """Inverse of a batch of symmetric positive definite matrices, through their Cholesky factor.

    The result ``L^-T L^-1`` is a Gram matrix, symmetric positive semi-definite by construction.
    Large matrices go to LAPACK ``potrf``/``potri`` one estimator at a time (each call is heavy),
    on one thread when NumPy and SciPy run separate OpenBLAS pools
    (:mod:`platoon.lapack_pool`); small ones to numpy's batched Cholesky.

    Parameters
    ----------
    M : numpy.ndarray, shape (B, k, k)
        Only the upper triangle is read by the LAPACK branch.
    logdet : bool
        Also return ``log det M`` (B,).
    symmetric : bool
        If false, the LAPACK branch may return only the upper triangle valid (the lower one is
        garbage): enough for a matrix that is passed on to this function again.

    Returns
    -------
    numpy.ndarray, shape (B, k, k)
        (and ``log det M``, shape (B,), if ``logdet``).

    Raises
    ------
    numpy.linalg.LinAlgError
        If a matrix is not positive definite.
    """
    B, k, _ = M.shape
    if k >= 48 and B <= 64:
        with scipy_lapack_single_thread():
            return _spd_inverse_lapack(M, logdet, symmetric)
    L = np.linalg.cholesky(M)
    ld = 2.0 * np.log(np.diagonal(L, axis1=1, axis2=2)).sum(axis=1)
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
    out = Linv.transpose(0, 2, 1) @ Linv
    return (out, ld) if logdet else out


def _spd_inverse_lapack(M, logdet, symmetric, lower=False, overwrite=False):
    """The LAPACK ``potrf``/``potri`` branch of :func:`_spd_inverse`, one matrix at a time.

    Reads the upper triangle of each ``M`` (the lower one with ``lower``); without
    ``symmetric`` only that triangle of the result is valid. ``overwrite``: ``M`` may be
    destroyed (a temporary of the caller's).

    A C-contiguous matrix goes to LAPACK as its transpose, a Fortran-contiguous view of the same
    memory whose other triangle holds the same entries, so that neither call copies its input
    (the wrappers copy any array that is not Fortran-ordered) and the result comes back
    C-ordered.
    """
    from scipy.linalg import lapack

    B, k, _ = M.shape
    out = None
    ld = np.empty(B)
    upper = _upper_mask(k)
    for b in range(B):
        A = M[b]
        flip = A.flags.c_contiguous and not A.flags.f_contiguous
        lo = (not lower) if flip else lower
        c, info = lapack.dpotrf(A.T if flip else A, lower=lo, clean=False, overwrite_a=overwrite)
        if info != 0:
            raise np.linalg.LinAlgError(f"matrix {b} is not positive definite (potrf info {info})")
        ld[b] = 2.0 * np.log(np.diagonal(c)).sum()
        inv, info = lapack.dpotri(c, lower=lo, overwrite_c=True)
        if info != 0:
            raise np.linalg.LinAlgError(f"matrix {b} is singular (potri info {info})")
        if flip:
            inv = inv.T  # back in M's orientation, its valid triangle the one read from M
        if symmetric:
            inv = np.where(upper, inv.T, inv) if lower else np.where(upper, inv, inv.T)
        if B == 1 and inv.flags.c_contiguous:  # one matrix (a platoon's or the fleet's): no copy
            out = inv[None]
        else:
            if out is None:
                out = np.empty(M.shape)  # C-ordered whatever the input's order
            out[b] = inv
    return (out, ld) if logdet else out


_KERNELS_IMPORTED: list = []


def _kernels_available():
    """Whether :mod:`platoon.kernels` imports (numba installed); else the numpy path, warned once."""
    if not _KERNELS_IMPORTED:
        try:
            import platoon.kernels  # noqa: F401
        except ImportError as e:
            import warnings

            warnings.warn(f"numba is not available ({e}); the estimator update runs in numpy (slower)",
                          RuntimeWarning, stacklevel=3)
            _KERNELS_IMPORTED.append(False)
        else:
            _KERNELS_IMPORTED.append(True)
    return _KERNELS_IMPORTED[0]


def _as_float_array(name, a, shape=None):
    try:
        a = np.array(a, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be an array of real numbers, got {type(a).__name__}") from None
    if shape is not None and a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    return a


def _block_transform(P, T):
    """``T P T^T`` for symmetric ``P`` (B, 4n, 4n) and block-diagonal ``T`` (B, n, 4, 4 blocks).

    Two batched products of each agent's 4x4 block with its 4 rows of ``P``:
    ``T (T P)^T = T P T^T``. Returns a new C-contiguous array.
    """
    B, n = T.shape[:2]
    N = 4 * n
    TP = np.matmul(T, P.reshape(B, n, 4, N)).reshape(B, N, N)  # T P
    return np.matmul(T, TP.transpose(0, 2, 1).reshape(B, n, 4, N)).reshape(B, N, N)


def _all_active(active, b, a):
    """``active[b, a].all()``, the numpy twin of :func:`platoon.kernels.all_active`."""
    return bool(active[b, a].all())


def _check_gate(gate_probability):
    if isinstance(gate_probability, str) and gate_probability == "off":
        return None
    if (isinstance(gate_probability, bool) or not isinstance(gate_probability, (int, float, np.floating))
            or not np.isfinite(gate_probability) or not 0 < gate_probability < 1):
        raise ValueError(f'gate_probability must be a probability strictly between 0 and 1, or "off", '
                         f"got {gate_probability!r}")
    return float(gate_probability)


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
    gated: dict
    gated_rows: dict
    measurement_nis: dict
    nis_by_kind: dict
    dof_by_kind: dict
    #: The buffers of the kernel path the rows and the generated functions' values are slices
    #: of, recycled by the next update (:meth:`_Base._scratch`).
    buffers: dict | None = None


def _initial_state(x0, P0):
    """Validated ``x0`` (B, n, 4) and the full initial covariance (B, 4n, 4n).

    ``P0`` is either full (B, 4n, 4n) or the per-slot blocks (B, n, 4, 4); both must be finite,
    and the full one symmetric.
    """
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
    return x0, P


def _eigvalsh(P):
    """Eigenvalues (B, N) of symmetric ``P`` (B, N, N), exploiting a block-diagonal ``P``.

    A ``P`` with no correlation between slots (the usual prior) has the eigenvalues of its 4x4
    blocks; a large dense one goes to SciPy's LAPACK one estimator at a time, under the same
    thread rule as the update (:mod:`platoon.lapack_pool`).
    """
    B, N, _ = P.shape
    n = N // 4
    blocks = P.reshape(B, -1)[:, _block_diag_index(n).ravel()].reshape(B, n, 4, 4)
    off = P.copy()
    off.reshape(B, -1)[:, _block_diag_index(n).ravel()] = 0.0
    if not off.any():
        return np.linalg.eigvalsh(blocks).reshape(B, N)
    if N >= 48 and B <= 64:
        from scipy.linalg import eigvalsh

        with scipy_lapack_single_thread():
            return np.stack([eigvalsh(P[b], check_finite=False) for b in range(B)])
    return np.linalg.eigvalsh(P)


def _check_positive_semidefinite(P):
    """Raise ``ValueError`` naming the first estimator whose symmetric ``P`` (B, N, N) is indefinite."""
    w = _eigvalsh(P)
    scale = np.abs(w).max(axis=1)
    bad = w.min(axis=1) < -1e-10 * scale
    if bad.any():
        b = int(np.argmax(bad))
        raise ValueError(f"P0 must be positive semi-definite: estimator {b} has eigenvalue "
                         f"{w[b].min():.3g} (largest {w[b].max():.3g})")


class _Base:
    """Validation, state, prediction terms and measurement-row assembly shared by both filters."""

    #: Small estimators update through :mod:`platoon.kernels` (:class:`CentralizedEKF`; the
    #: dense reference keeps numpy).
    _kernels = False
    #: Buffers of the last update, reused by the next (:meth:`_scratch`), and those of the
    #: update under way.
    _spare = None
    _in_use = None

    def __init__(self, x0: ArrayLike, P0: ArrayLike, *, q_v: float, q_omega: float,
                 noise: SensorNoise | None = None, active: ArrayLike | None = None, functions=None,
                 form: str = "auto", kind: str = DEFAULT_KIND, prediction: str = DEFAULT_PREDICTION,
                 gate_probability: float | str = DEFAULT_GATE_PROBABILITY):
        for name, value, allowed in (("kind", kind, KINDS), ("prediction", prediction, PREDICTIONS),
                                     ("form", form, FORMS)):
            if value not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
        gate = _check_gate(gate_probability)
        x0, P = _initial_state(x0, P0)
        B, n, _ = x0.shape
        N = 4 * n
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
        if functions is None:
            from platoon.loader import load_functions

            functions = load_functions()
        self.B, self.n, self.N = B, n, N
        self.kind, self.prediction, self.gate_probability = kind, prediction, gate
        self._gate_thresholds = {}
        if gate is not None:
            from scipy.special import chdtri

            self._gate_thresholds = {k: float(chdtri(k, 1.0 - gate)) for k in (1, 2, 3)}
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
        P = 0.5 * (P + P.transpose(0, 2, 1))
        _check_positive_semidefinite(P)
        self.x = x0.copy()
        # Oc-ekf: the prior (propagated) positions the next transition starts from, when an
        # update has moved the estimate since (B, n, 2); None: the current estimate.
        self._p_prior = None
        if kind == "invariant":
            P = _block_transform(P, np.linalg.inv(self._retraction_jacobian()))
            P = 0.5 * (P + P.transpose(0, 2, 1))
        self._P = P

    # -- covariance in state coordinates -------------------------------------------------------

    def _retraction_jacobian(self, x=None):
        """``T = d x / d delta`` of ``X = exp(delta) X_hat`` at ``delta = 0``, (B, n, 4, 4).

        Identity on inactive slots.
        """
        x = self.x if x is None else x
        B, n = self.B, self.n
        (T,) = self.functions.se2_retract_jacobian(x.reshape(B * n, 4), np.zeros(4))
        T = T.reshape(B, n, 4, 4)
        T[~self.active] = np.eye(4)
        return T

    @property
    def P(self) -> np.ndarray:
        """Covariance of ``[px, py, pz, psi]`` of every slot (m^2, m rad, rad^2), (B, 4n, 4n).

        For the invariant kind, the push-forward ``T P_delta T^T`` of the error covariance
        (computed on each access).
        """
        if self.kind != "invariant":
            return self._P
        P = _block_transform(self._P, self._retraction_jacobian())
        return 0.5 * (P + P.transpose(0, 2, 1))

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
        """F (B,n,4), A (B,n,4,4), G (B,n,4,2) at x, from the generated functions (Eq. 2)."""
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

    def _substep_terms(self, x, u, h):
        """One substep of every kind: next state, transition and process-noise terms.

        The next state is (B,n,4), the transition blocks (B,n,4,4) or None (identity), and
        either process-noise blocks (B,n,4,4) added after ``Phi P Phi^T`` (exact) or the Euler
        increment pieces.

        Returns ``(x_next, Phi, Qd, euler)`` where for ``prediction == "euler"`` ``Phi`` holds
        ``A`` (continuous Jacobian) and ``euler`` is true: ``P += h (A P + P A^T) + Qd``.
        """
        B, n = self.B, self.n
        m4 = self.active[:, :, None, None]
        fns = self.functions
        X = x.reshape(B * n, 4)
        if self.prediction == "exact":
            x_next, qd, qi, Phi = self._exact_terms(x, u, h, self.kind != "invariant")
            x_next = np.where(self.active[..., None], x_next.reshape(B, n, 4), x)
            if self.kind == "invariant":
                return x_next, None, qi.reshape(B, n, 4, 4) * m4, False
            Phi = Phi.reshape(B, n, 4, 4)
            if self.kind == "oc-ekf" and self._p_prior is not None:
                # Eq. 4's transition depends on the linearization point only through its heading
                # column J (p_{k+1} - p_k); OC-EKF takes p_k from the prior, not the posterior.
                d = x[..., :2] - self._p_prior
                Phi[..., 0, 3] -= d[..., 1]
                Phi[..., 1, 3] += d[..., 0]
            Phi = np.where(m4, Phi, np.eye(4))
            return x_next, Phi, qd.reshape(B, n, 4, 4) * m4, False
        f, A, G = self._motion_terms(x, u)
        x_next = x + h * f
        if self.kind == "invariant":
            # Euler on the invariant error: delta' = Ad_{X_hat} n, P += h G_inv q G_inv^T at
            # x_hat (the exact arc's integral with the arc frozen: u = 0).
            _, _, qi = fns.motion_exact(X, np.zeros(2), np.array([h]), self.q)
            return x_next, None, qi.reshape(B, n, 4, 4) * m4, False
        if self.kind == "oc-ekf" and self._p_prior is not None:
            d = (x[..., :2] - self._p_prior) / h
            A = A.copy()
            A[..., 0, 3] -= d[..., 1]
            A[..., 1, 3] += d[..., 0]
            A = A * m4
        return x_next, A, self._process_block(G, h), True

    def _exact_function(self):
        """The generated function of an exact substep.

        ``motion_exact_invariant`` (``x_next``, ``qd_invariant`` alone, faster) for the invariant
        kind, else ``motion_exact`` (``x_next``, ``qd``, ``qd_invariant``).
        """
        fns = self.functions
        return fns.motion_exact_invariant if self.kind == "invariant" else fns.motion_exact

    def _exact_outputs(self, outputs):
        """``(x_next, qd, qi)`` from the outputs of :meth:`_exact_function` (``qd`` None if absent)."""
        if self.kind == "invariant":
            x_next, qi = outputs
            return x_next, None, qi
        return tuple(outputs)

    def _exact_terms(self, x, u, h, jacobian):
        """Generated ``motion_exact`` (and its Jacobian in x if asked) at ``x``, ``u``, ``h``.

        Returns ``(x_next, qd, qi, Phi)``; ``qd`` is None for the invariant kind (see
        :meth:`_exact_function`), ``Phi`` None unless ``jacobian``.
        """
        B, n = self.B, self.n
        X, U, hh = x.reshape(B * n, 4), u.reshape(B * n, 2), np.array([h])
        x_next, qd, qi = self._exact_outputs(self._exact_function()(X, U, hh, self.q))
        Phi = self.functions.motion_exact_jacobian(X, U, hh, self.q)[0] if jacobian else None
        return x_next, qd, qi, Phi

    def _check_values(self, meas):
        for _, y_name, _ in Measurements._KINDS.values():
            y = getattr(meas, y_name)
            if y.size and not np.isfinite(y).all():
                row = int(np.nonzero(~np.isfinite(y.reshape(y.shape[0], -1)).all(axis=1))[0][0])
                raise ValueError(
                    f"Measurements.{y_name} row {row} is not finite ({y[row]}): the estimator does "
                    "not use non-finite measurements; drop the row before the update")
        if meas.landmark_pos.size and not np.isfinite(meas.landmark_pos).all():
            raise ValueError("Measurements.landmark_pos must be finite")

    def _check_indices(self, meas):
        """Estimator and slot indices of every measurement in range, on active slots, i != j."""
        B, n = self.B, self.n
        active = _all_active
        if self._gate_kernels():
            from platoon.kernels import all_active as active

        def check(kind, b, *agents):
            if b.size == 0:
                return
            if b.min() < 0 or b.max() >= B:
                raise ValueError(f"Measurements.{kind}_b must be in [0, {B}), got {b.min()}..{b.max()}")
            for a in agents:
                if a.min() < 0 or a.max() >= n:
                    raise ValueError(f"Measurements of kind {kind} touch slot {a.max()} outside [0, {n})")
                if not active(self.active, b, a):
                    raise ValueError(f"Measurements of kind {kind} touch an inactive slot")

        check("gps", meas.gps_b, meas.gps_agent)
        check("alt", meas.alt_b, meas.alt_agent)
        check("radar", meas.radar_b, meas.radar_i, meas.radar_j)
        check("radar2d", meas.radar2d_b, meas.radar2d_i, meas.radar2d_j)
        check("landmark", meas.landmark_b, meas.landmark_i)
        for kind in ("radar", "radar2d"):
            i, j = getattr(meas, kind + "_i"), getattr(meas, kind + "_j")
            if i.size and (i == j).any():
                raise ValueError(f"Measurements.{kind}_i and {kind}_j must differ (an agent does not observe itself)")

    def _rows(self, meas):
        """Measurement blocks of all kinds at the current estimate, gated, flattened to rows."""
        if not isinstance(meas, Measurements):
            raise TypeError(f"meas must be a Measurements, got {type(meas).__name__}")
        self._check_indices(meas)
        self._check_values(meas)
        kernels = self._gate_kernels()
        self._in_use = {} if kernels else None  # the buffers this update writes (_scratch)
        predicted, innovation, dropped_rows = self._predicted(meas)
        if kernels:
            rows = self._gate_and_flatten_kernels(predicted, innovation, dropped_rows)
            rows.buffers, self._in_use = self._in_use, None
        else:
            rows = self._gate_and_flatten(*self._innovations(predicted, innovation, dropped_rows))
        rows.innovation = {kind: rows.innovation[kind] for kind in MEASUREMENT_KINDS}
        rows.dropped_rows = {kind: rows.dropped_rows[kind] for kind in MEASUREMENT_KINDS[2:]}
        return rows

    def _predicted(self, meas):
        """The generated measurement functions and Jacobians at the estimate, per kind measured.

        Returns ``(predicted, innovation, dropped_rows)``: a list of ``(kind, b, a1, a2, H1
        (M,k,4), H2 (M,k,4) or None, y (M,k), y_hat (M,k), var (k,), angles (k,) bool, pair)``
        (``pair = (x_i, x_j, H_j)`` for the kinds whose rows are checked, else None), and the
        per-kind defaults of the kinds not measured.
        """
        fns, noise, x = self.functions, self.noise, self.x
        gather, evaluate = self._gather_slots, self._evaluate
        predicted = []
        innovation, dropped_rows = {}, {}
        # GPS (Eq. 5)
        b, a = meas.gps_b, meas.gps_agent
        if b.size:
            xa = gather(x, b, a, "gps")
            (yh,) = evaluate(fns.gps, (xa,), "gps")
            (H,) = evaluate(fns.gps_jacobian, (xa,), "gps_jacobian")
            predicted.append(("gps", b, a, a, H, None, meas.gps_y, yh, noise.gps_var,
                              np.array([False, False, True]), None))
        else:
            innovation["gps"] = np.zeros((0, 3))
        # Altimeter (Eq. 6)
        b, a = meas.alt_b, meas.alt_agent
        if b.size:
            xa = gather(x, b, a, "alt")
            c = noise.altimeter_constants
            (yh,) = evaluate(fns.altimeter, (xa, c), "alt")
            (H,) = evaluate(fns.altimeter_jacobian, (xa, c), "alt_jacobian")
            predicted.append(("alt", b, a, a, H, None, meas.alt_y[:, None], yh, np.array([noise.altimeter_var]),
                              np.array([False]), None))
        else:
            innovation["alt"] = np.zeros(0)
        # Radar (Eq. 7), planar radar and landmarks (SPEC 8)
        for kind, fname, var, ang in (("radar", "radar", noise.radar_var, [False, True, True]),
                                      ("radar2d", "radar2d", noise.radar2d_var, [False, True]),
                                      ("landmark", "radar2d", noise.radar2d_var, [False, True])):
            b = getattr(meas, kind + "_b")
            if b.size == 0:
                innovation[kind] = np.zeros((0, len(var)))
                dropped_rows[kind] = np.zeros(0, bool)
                continue
            i = getattr(meas, kind + "_i")
            xi = gather(x, b, i, kind + "_i")
            if kind == "landmark":
                j = i
                xj = np.zeros((b.size, 4))
                xj[:, :2] = meas.landmark_pos
            else:
                j = getattr(meas, kind + "_j")
                xj = gather(x, b, j, kind + "_j")
            (yh,) = evaluate(getattr(fns, fname), (xi, xj), kind)
            Hi, Hj = evaluate(getattr(fns, fname + "_jacobian"), (xi, xj), kind + "_jacobian")
            predicted.append((kind, b, i, j, Hi, None if kind == "landmark" else Hj, getattr(meas, kind + "_y"), yh,
                              var, np.array(ang), (xi, xj, Hj)))
        return predicted, innovation, dropped_rows

    def _scratch(self, key, M, columns):
        """Arrays ``(M,) + shape`` of ``columns ((shape, dtype), ...)``, recycled if possible.

        From the buffers of the last update (:meth:`_info`); new ones with 1/8 to spare
        otherwise (the next updates' rows, radar pairs in range, vary a little). A fleet's rows
        are about 200 MB an update, whose fresh pages cost more than the gate writing them.
        """
        bufs = self._spare.pop(key, None) if self._spare else None
        if bufs is None or bufs[0].shape[0] < M:
            bufs = tuple(np.empty((M + M // 8,) + tuple(shape), dtype) for shape, dtype in columns)
        self._in_use[key] = bufs
        return tuple(a[:M] for a in bufs)

    def _gather_slots(self, x, b, a, key):
        """``x[b, a]`` (M, 4): compiled into a recycled buffer on the kernel path."""
        if self._in_use is None:
            return x[b, a]
        from platoon.kernels import gather_slots

        (out,) = self._scratch("x_" + key, b.size, (((4,), float),))
        return gather_slots(x, b, a, out)

    def _evaluate(self, fn, inputs, key):
        """``fn(*inputs)``: into recycled buffers on the kernel path with compiled functions."""
        if self._in_use is None or getattr(self.functions, "source", None) != "compiled":
            return fn(*inputs)
        M = max(a.shape[0] for a in inputs if a.ndim == 2)
        outs = self._scratch(key, M, [(((r,) if c == 1 else (r, c)), float) for r, c in fn.output_shapes])
        return fn.plan(inputs, outs)()

    def _innovations(self, predicted, innovation, dropped_rows):
        """Innovations (angles wrapped) and the radar check of :meth:`_predicted`'s kinds (numpy).

        Rows whose horizontal distance is below :data:`platoon.sensors.RADAR_MIN_RANGE_M` or
        whose Jacobian or prediction is not finite are dropped: zero rows and innovation, not
        valid, NaN in the innovation shown.
        """
        B = self.B
        blocks = []  # (kind, b, a1, a2, H1 (M,k,4), H2 (M,k,4) or None, nu (M,k), var (k,), valid)
        dropped = np.zeros(B, dtype=np.intp)
        for kind, b, a1, a2, H1, H2, y, yh, var, angles, pair in predicted:
            nu = y - yh
            if angles.any():
                nu[:, angles] = wrap_angle(nu[:, angles])
            valid = np.ones(b.size, bool)
            if pair is None:
                innovation[kind] = nu if kind == "gps" else nu[:, 0]
            else:
                xi, xj, Hj = pair
                horizontal = np.hypot(xj[:, 0] - xi[:, 0], xj[:, 1] - xi[:, 1])
                valid = (horizontal >= RADAR_MIN_RANGE_M) & np.isfinite(H1).all(axis=(1, 2)) \
                    & np.isfinite(Hj).all(axis=(1, 2)) & np.isfinite(yh).all(axis=1)
                bad = ~valid
                if bad.any():
                    nu[bad] = 0.0
                    H1[bad] = 0.0
                    Hj[bad] = 0.0
                    dropped += np.bincount(b[bad], minlength=B)
                shown = nu.copy()
                shown[bad] = np.nan
                innovation[kind] = shown
                dropped_rows[kind] = bad
            blocks.append((kind, b, a1, a2, H1, H2, nu, var, valid))
        return blocks, innovation, dropped_rows, dropped

    def _gate_and_flatten(self, blocks, innovation, dropped_rows, dropped):
        B = self.B
        T = self._retraction_jacobian() if self.kind == "invariant" and blocks else None
        P4 = self._P.reshape(B, self.n, 4, self.n, 4)
        gated, gated_rows, mnis, nis_k, dof_k = {}, {}, {}, {}, {}
        parts = []
        for kind in MEASUREMENT_KINDS:
            gated[kind] = np.zeros(B, np.intp)
            gated_rows[kind] = np.zeros(0, bool)
            mnis[kind] = np.zeros(0)
            nis_k[kind] = np.zeros(B)
            dof_k[kind] = np.zeros(B, np.intp)
        for kind, b, a1, a2, H1, H2, nu, var, valid in blocks:
            M, k, _ = H1.shape
            try:
                H1, H2, nis = self._marginal_gate_numpy(P4, T, b, a1, a2, H1, H2, nu, var)
            except np.linalg.LinAlgError:
                raise self._lost_definiteness() from None
            nis = np.where(valid, nis, np.nan)
            g = np.zeros(M, bool)
            if self.gate_probability is not None:
                g = valid & ~(nis <= self._gate_thresholds[k])
                valid = valid & ~g
            gated[kind] = np.bincount(b[g], minlength=B).astype(np.intp)
            gated_rows[kind] = g
            mnis[kind] = nis
            nis_k[kind] = np.bincount(b[valid], weights=nis[valid], minlength=B)
            dof_k[kind] = k * np.bincount(b[valid], minlength=B).astype(np.intp)
            if H2 is None:
                H2 = np.zeros_like(H1)
            parts.append((
                np.repeat(b, k), np.repeat(a1, k), np.repeat(a2, k),
                H1.reshape(-1, 4), H2.reshape(-1, 4), nu.reshape(-1),
                np.broadcast_to(var, nu.shape).reshape(-1), np.repeat(valid, k),
            ))
        if parts:
            cols = [np.concatenate(c) for c in zip(*parts)]
        else:
            cols = [np.zeros(0, np.intp)] * 3 + [np.zeros((0, 4))] * 2 + [np.zeros(0)] * 2 + [np.zeros(0, bool)]
        b, a1, a2, H1, H2, nu, var, valid = cols
        return _Rows(b, a1, a2, H1, H2, nu, np.ascontiguousarray(var), valid, innovation,
                     dropped_rows, dropped, gated, gated_rows, mnis, nis_k, dof_k)

    def _gate_and_flatten_kernels(self, predicted, innovation, dropped_rows):
        """:meth:`_innovations` and :meth:`_gate_and_flatten` in one compiled pass per kind.

        :func:`platoon.kernels.gate_measurements` forms the innovations, checks the radar
        rows, gates and writes the rows; the same numbers as the numpy path.
        """
        from platoon.kernels import gate_measurements

        B = self.B
        T = self._retraction_jacobian() if self.kind == "invariant" and predicted else None
        dropped = np.zeros(B, dtype=np.intp)
        gated = {kind: np.zeros(B, np.intp) for kind in MEASUREMENT_KINDS}
        gated_rows = {kind: np.zeros(0, bool) for kind in MEASUREMENT_KINDS}
        mnis = {kind: np.zeros(0) for kind in MEASUREMENT_KINDS}
        nis_k = {kind: np.zeros(B) for kind in MEASUREMENT_KINDS}
        dof_k = {kind: np.zeros(B, np.intp) for kind in MEASUREMENT_KINDS}
        m = sum(H1.shape[0] * H1.shape[1] for _, _, _, _, H1, *_ in predicted)
        cols = self._scratch("rows", m, [((), np.int64)] * 3 + [((4,), float)] * 2 + [((), float)] * 2
                             + [((), bool)])
        start = 0
        P = self._P
        for kind, b, a1, a2, H1, H2, y, yh, var, angles, pair in predicted:
            M, k, _ = H1.shape
            out = tuple(c[start:start + M * k] for c in cols)
            start += M * k
            try:
                r = gate_measurements(P, T, b, a1, a2, H1, H2, y, yh, var, self._gate_thresholds.get(k), out,
                                      angles=angles, pair=pair, min_range=RADAR_MIN_RANGE_M)
            except np.linalg.LinAlgError:
                raise self._lost_definiteness() from None
            gated[kind] = r.gated_count
            gated_rows[kind] = r.gated
            mnis[kind] = r.nis
            nis_k[kind] = r.nis_sum
            dof_k[kind] = k * r.used
            if pair is None:
                innovation[kind] = r.innovation if kind == "gps" else r.innovation[:, 0]
            else:
                innovation[kind] = r.innovation
                dropped_rows[kind] = r.dropped
                dropped += r.dropped_count
        return _Rows(*cols, innovation, dropped_rows, dropped, gated, gated_rows, mnis, nis_k, dof_k)

    @staticmethod
    def _marginal_gate_numpy(P4, T, b, a1, a2, H1, H2, nu, var):
        """Rows in the filter's coordinates and marginal NIS of one kind's measurements (numpy)."""
        k = H1.shape[1]
        if T is not None:
            # Rows in the invariant error coordinates: dh/dx T(x_hat).
            H1 = H1 @ T[b, a1]
            if H2 is not None:
                H2 = H2 @ T[b, a2]
        # Marginal innovation covariance of each measurement from its agents' blocks.
        S = H1 @ P4[b, a1, :, a1] @ H1.transpose(0, 2, 1)
        if H2 is not None:
            C12 = H1 @ P4[b, a1, :, a2] @ H2.transpose(0, 2, 1)
            S += C12 + C12.transpose(0, 2, 1) + H2 @ P4[b, a2, :, a2] @ H2.transpose(0, 2, 1)
        S[:, np.arange(k), np.arange(k)] += var
        nis = np.einsum("mi,mi->m", nu, np.linalg.solve(S, nu[..., None])[..., 0])
        return H1, H2, nis

    def _small_kernels(self):
        """Whether this filter's update runs through :mod:`platoon.kernels` (small estimators)."""
        # Not by batch size: each estimator's numbers must not depend on the batch it is in
        # (a sharded fleet equals the unsharded one).
        return (self._kernels and _USE_KERNELS and self.N <= _DENSE_ROWS_MAX_STATES
                and _kernels_available())

    def _gate_kernels(self):
        """Whether the gate runs through :func:`platoon.kernels.gate_rows`.

        Any size: its work is per measurement, on the blocks of the one or two slots each touches.
        """
        return self._kernels and _USE_KERNELS and _kernels_available()

    def _lost_definiteness(self):
        w = _eigvalsh(self._P).min(axis=1)
        b = int(np.argmin(w))
        return CovarianceError(
            f"the covariance of estimator {b} is not positive definite (smallest eigenvalue "
            f"{w[b]:.3g}) at an update; with prediction = 'euler' Eq. 2's step does this for a "
            "large heading variance: use prediction = 'exact' or more substeps")

    def _info(self, rows, nis, dof, form, logdet_S=None):
        """The :class:`UpdateInfo` of an update (``logdet_S`` (B,) of the rows used).

        The update is over: the buffers its rows and predictions were written to are kept for
        the next one (:meth:`_scratch`).
        """
        self._spare = rows.buffers
        if logdet_S is None:
            loglik = np.zeros(self.B)
        else:
            loglik = -0.5 * (dof * np.log(2.0 * np.pi) + logdet_S + nis)
        return UpdateInfo(nis, dof, rows.dropped, rows.innovation, rows.dropped_rows, form,
                          rows.gated, rows.gated_rows, rows.measurement_nis, rows.nis_by_kind,
                          rows.dof_by_kind, loglik)

    def _correct(self, dx):
        """Apply the correction ``dx (B, n, 4)``: added, or retracted on SE(2) (invariant)."""
        if self.kind == "oc-ekf" and self._p_prior is None:
            self._p_prior = self.x[..., :2].copy()
        if self.kind == "invariant":
            B, n = self.B, self.n
            (xn,) = self.functions.se2_retract(self.x.reshape(B * n, 4), dx.reshape(B * n, 4))
            self.x = np.where(self.active[..., None], xn.reshape(B, n, 4), self.x)
        else:
            self.x = self.x + dx

    # -- read-outs -----------------------------------------------------------------------------

    def _blocks(self):
        """Per-agent 4x4 covariance blocks in state coordinates, (B, n, 4, 4)."""
        blocks = self._P.reshape(self.B, -1)[:, self._diag_idx].reshape(self.B, self.n, 4, 4)
        if self.kind == "invariant":
            T = self._retraction_jacobian()
            blocks = T @ blocks @ T.transpose(0, 1, 3, 2)
        return blocks

    def xy_covariance(self) -> np.ndarray:
        """``[var px, var py, cov px-py]`` of each slot (m^2), shape (B, n, 3).

        Returns
        -------
        numpy.ndarray, shape (B, n, 3)
            In state coordinates for every kind (the invariant kind's push-forward); inactive
            slots carry the unit block's ``[1, 1, 0]``.
        """
        blk = self._P.reshape(self.B, -1)[:, self._diag_idx].reshape(self.B, self.n, 4, 4)
        out = np.stack([blk[..., 0, 0], blk[..., 1, 1], blk[..., 0, 1]], axis=-1)
        if self.kind == "invariant":
            # Rows 0-1 of T are [I2, 0, t] with t = J p = (-py, px): the x-y block of T P T^T is
            # P_xy + P_x3 t^T + t P_3x + t t^T P_33, entry by entry.
            p = np.where(self.active[..., None], self.x[..., :2], 0.0)
            tx, ty = -p[..., 1], p[..., 0]
            b03, b13, b33 = blk[..., 0, 3], blk[..., 1, 3], blk[..., 3, 3]
            out[..., 0] += tx * (2.0 * b03 + tx * b33)
            out[..., 1] += ty * (2.0 * b13 + ty * b33)
            out[..., 2] += ty * b03 + tx * b13 + tx * ty * b33
        return out

    def position_variance(self) -> np.ndarray:
        """Variances of px and py of each agent (m^2); 0 for inactive slots.

        Returns
        -------
        numpy.ndarray, shape (B, n, 2)
        """
        var = self.xy_covariance()[..., :2]
        return var * self.active[..., None]

    def nees_xy(self, x_true: ArrayLike) -> np.ndarray:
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
        c = self.xy_covariance()
        Pxy = np.stack([c[..., 0], c[..., 2], c[..., 2], c[..., 1]], axis=-1).reshape(self.B, self.n, 2, 2)
        nees = np.einsum("bni,bni->bn", e, np.linalg.solve(Pxy, e[..., None])[..., 0])
        return np.where(self.active, nees, np.nan)


_PARAMETERS_DOC = """
    Parameters
    ----------
    x0 : array_like, shape (B, n, 4)
        Initial estimates ``[px, py, pz, psi]`` (m, m, m, rad) of ``B`` estimators of ``n`` slots.
    P0 : array_like, shape (B, 4n, 4n) or (B, n, 4, 4)
        Initial covariance of ``[px, py, pz, psi]`` (m^2, rad^2, ...), full or as per-agent
        blocks (block diagonal); symmetric positive semi-definite (``ValueError`` otherwise).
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
    kind : {"ekf", "oc-ekf", "invariant"}
        Estimator kind (module docstring); default :data:`DEFAULT_KIND`.
    prediction : {"exact", "euler"}
        Eq. 4 in closed form with the discrete transition and discretized Q, or Eq. 2's Euler
        substeps; default :data:`DEFAULT_PREDICTION`.
    gate_probability : float or "off"
        Chi-square gate per measurement (a probability in (0, 1)); default
        :data:`DEFAULT_GATE_PROBABILITY`.
"""


class CentralizedEKF(_Base):  # noqa: D101 - docstring assembled into __doc__ (shared parameter section)
    __doc__ = """Batched centralized EKF with block-structured prediction and row-gathered update.
""" + _PARAMETERS_DOC + """
    Attributes
    ----------
    x : numpy.ndarray, shape (B, n, 4)
    P : numpy.ndarray, shape (B, 4n, 4n)
        Covariance in state coordinates (read-only).
    kind, prediction : str
    gate_probability : float or None
    """

    _kernels = True

    def predict(self, u: ArrayLike, dt: float, substeps: int = 10) -> None:
        """Propagate estimates and covariance over ``dt`` in ``substeps`` substeps.

        Parameters
        ----------
        u : array_like, shape (B, n, 2)
            Inputs ``[v, omega]`` (m/s, rad/s), held over the step.
        dt : float
            Step length (s), >= 0.
        substeps : int
            Number ``N`` of substeps (>= 1): Euler substeps of Eq. 2, or closed-form substeps.
        """
        u = self._check_u(u, dt, substeps)
        if dt == 0:
            return
        if self.prediction == "euler" and self.kind == "ekf":
            self._predict_euler_planned(u, dt, substeps)
            return
        h = dt / substeps
        B, n, N = self.B, self.n, self.N
        P = self._P
        flat_diag = self._diag_idx
        identity = False
        for step in range(substeps):
            x_next, Phi, Qd, euler = self._substep_terms(self.x, u, h)
            if Phi is None:
                # Identity transition (invariant): P stays exactly symmetric with symmetric Q_d.
                identity = True
                P = P.copy() if step == 0 else P
                Qd = 0.5 * (Qd + Qd.transpose(0, 1, 3, 2))
            elif euler:
                AP = np.matmul(Phi, P.reshape(B, n, 4, N)).reshape(B, N, N)
                S = AP + AP.transpose(0, 2, 1)
                S *= h
                P = P + S
            else:
                P = _block_transform(P, Phi)
            P.reshape(B, -1)[:, flat_diag] += Qd.reshape(B, -1)
            self.x = x_next
            self._p_prior = None
        if identity:
            self._P = P
            return
        Pn = np.add(P, P.transpose(0, 2, 1))
        Pn *= 0.5
        self._P = Pn

    def _exact_terms(self, x, u, h, jacobian):
        """As :meth:`_Base._exact_terms`, through call plans on preallocated buffers."""
        w = getattr(self, "_exact_work", None)
        if w is None:
            Bn = self.B * self.n
            X, U, H = np.empty((Bn, 4)), np.empty((Bn, 2)), np.empty(1)
            fns = self.functions
            w = self._exact_work = {
                "X": X, "U": U, "H": H,
                "f": self._exact_function().plan([X, U, H, self.q]),
                "J": fns.motion_exact_jacobian.plan([X, U, H, self.q]),
            }
        np.copyto(w["X"], x.reshape(w["X"].shape))
        np.copyto(w["U"], u.reshape(w["U"].shape))
        w["H"][0] = h
        x_next, qd, qi = self._exact_outputs(w["f"]())
        Phi = w["J"]()[0] if jacobian else None
        return x_next, qd, qi, Phi

    def _predict_euler_planned(self, u, dt, substeps):
        """Eq. 2 for the standard EKF on preallocated buffers and call plans."""
        h = dt / substeps
        B, n, N = self.B, self.n, self.N
        w = self._predict_work()
        AP4, AP, S = w["AP4"], w["AP"], w["S"]
        flat_diag = self._diag_idx
        P = self._P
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
        self._P = Pn

    def _predict_work(self):
        """Buffers and generated-function plans of :meth:`_predict_euler_planned` (built once)."""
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

    def update(self, meas: Measurements) -> UpdateInfo:
        """Correct the estimates with all measurements of a step (Eq. 3), after gating.

        Parameters
        ----------
        meas : Measurements
            Rows for any of the ``B`` estimators; they must touch active slots only and hold
            finite values.

        Returns
        -------
        UpdateInfo
        """
        rows = self._rows(meas)
        B, N = self.B, self.N
        dof = np.bincount(rows.b[rows.valid], minlength=B).astype(np.intp)
        if not rows.valid.any():
            return self._info(rows, np.zeros(B), dof, "none")
        m = int(np.bincount(rows.b, minlength=B).max())
        form = self.form
        if form == "auto":
            form = "information" if m > N else "covariance"
        if form == "information":
            try:
                nis, dx, ld = self._update_information(rows)
            except np.linalg.LinAlgError:
                if self.form == "information":
                    raise
                form = "covariance"
        if form == "covariance":
            try:
                nis, dx, ld = self._update_covariance(self._padded(rows)[0])
            except np.linalg.LinAlgError:
                raise self._lost_definiteness() from None
        self._correct(dx.reshape(B, self.n, 4))
        return self._info(rows, nis, dof, form, ld)

    def _update_covariance(self, r):
        P = self._P
        wnu = r["nu"] * r["valid"]
        var = np.where(r["valid"], r["var"], 1.0)
        CP = self._gather(P, r["a1"], r["H1"], r["a2"], r["H2"])  # (B, m, N)
        S = self._gather(CP.transpose(0, 2, 1), r["a1"], r["H1"], r["a2"], r["H2"])
        S = 0.5 * (S + S.transpose(0, 2, 1))
        m = S.shape[1]
        S[:, np.arange(m), np.arange(m)] += var
        L = np.linalg.cholesky(S)
        logdet = 2.0 * np.log(np.diagonal(L, axis1=1, axis2=2)).sum(axis=1) \
            - np.where(r["valid"], 0.0, np.log(var)).sum(axis=1)
        KT = np.linalg.solve(S, CP)  # K^T, (B, m, N)
        nis = np.einsum("bm,bm->b", wnu, np.linalg.solve(S, wnu[..., None])[..., 0])
        dx = np.einsum("bmN,bm->bN", KT, wnu)
        K = KT.transpose(0, 2, 1)
        MP = P - K @ CP  # (I - K C) P
        CMPt = self._gather(MP.transpose(0, 2, 1), r["a1"], r["H1"], r["a2"], r["H2"])  # C (MP)^T
        Pn = MP - CMPt.transpose(0, 2, 1) @ KT + K @ (var[..., None] * KT)
        self._P = 0.5 * (Pn + Pn.transpose(0, 2, 1))
        return nis, dx, logdet

    def _update_information(self, rows):
        """The information form: the compiled kernels for small estimators, else numpy."""
        if self._small_kernels():
            from platoon.kernels import information_update

            prior = self._P
            spare, self._spare_P = getattr(self, "_spare_P", None), None
            if spare is not None and (spare.shape != prior.shape or spare is prior):
                spare = None
            Pn, dx, nis, logdet = information_update(prior, self.active, rows.b, rows.a1, rows.a2, rows.H1,
                                                     rows.H2, rows.nu, rows.var, rows.valid, out=spare)
            self._P = Pn
            # The prior's memory is the next update's output buffer when nothing else holds it
            # (a new array of this size costs its page faults: 30 ms at 11,112 platoons of 10):
            # referenced here and by getrefcount's argument only.
            if sys.getrefcount(prior) == 2:
                self._spare_P = prior
            return nis, dx, logdet
        if self._gate_kernels() and self.B <= 64:
            return self._update_information_large(rows)
        return self._update_information_numpy(self._padded(rows)[0])

    def _update_information_large(self, rows):
        """The information form of large estimators: rows scattered by a compiled kernel, LAPACK.

        ``J`` and ``g`` from :func:`platoon.kernels.rows_information` (lower triangle); ``P^-1``
        and ``(P^-1 + J)^-1`` by ``potrf``/``potri`` on lower triangles
        (:func:`_spd_inverse_lapack`), symmetrized once at the end. Same math as
        :meth:`_update_information_numpy`.
        """
        from platoon.kernels import rows_information

        B, N = self.B, self.N
        J, g, wnn, ld_R = rows_information(N, rows.b, rows.a1, rows.a2, rows.H1, rows.H2, rows.nu,
                                           rows.var, rows.valid, B)
        with scipy_lapack_single_thread():
            Y, ld_P = _spd_inverse_lapack(self._P, True, False, lower=True)
            Y += J  # lower triangles: P^-1 + C^T R^-1 C
            Pn, ld_Y = _spd_inverse_lapack(Y, True, True, lower=True, overwrite=True)
        dx = np.einsum("bij,bj->bi", Pn, g)
        nis = wnn - np.einsum("bi,bi->b", g, dx)
        self._P = Pn
        return nis, dx, ld_R + ld_P + ld_Y

    def _update_information_numpy(self, r):
        """The information form in batched numpy on padded rows (the reference of the kernels)."""
        B, N = self.B, self.N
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
        Pinv, ld_P = _spd_inverse(self._P, logdet=True, symmetric=False)
        Y = Pinv + J
        Pn, ld_Y = _spd_inverse(Y, logdet=True)
        dx = np.einsum("bij,bj->bi", Pn, g)
        nis = np.einsum("bm,bm->b", wnu, r["nu"]) - np.einsum("bi,bi->b", g, dx)
        # det S = det R det P det(P^-1 + C^T R^-1 C) (matrix determinant lemma), rows used only.
        logdet = np.where(r["valid"], np.log(np.where(r["valid"], r["var"], 1.0)), 0.0).sum(axis=1) \
            + ld_P + ld_Y
        self._P = 0.5 * (Pn + Pn.transpose(0, 2, 1))
        return nis, dx, logdet


class DenseEKF(_Base):  # noqa: D101 - docstring assembled into __doc__ (shared parameter section)
    __doc__ = """The same filters with dense ``4n x 4n`` transition and dense ``C``: the reference.

    Textbook forms: ``P <- Phi P Phi^T + Q_d`` (exact), ``P += h (A P + P A^T) + h Q``
    (Euler, Eq. 2) or ``P <- P + Q_d`` (invariant) with dense block-diagonal matrices;
    ``K = P C^T (C P C^T + R)^-1``, ``x += K nu`` (or retracted), Joseph form
    ``P = (I - K C) P (I - K C)^T + K R K^T``. ``form`` is ignored. Slow at fleet size by design.
""" + _PARAMETERS_DOC

    def dense_A(self, A_blocks: np.ndarray) -> np.ndarray:
        """Dense block-diagonal matrix from per-agent blocks.

        Parameters
        ----------
        A_blocks : ndarray, shape (B, n, 4, 4)
            Per-agent blocks (transition, Jacobian or noise).

        Returns
        -------
        ndarray, shape (B, 4n, 4n)
        """
        D = np.zeros((self.B, self.N * self.N))
        D[:, self._diag_idx] = A_blocks.reshape(self.B, -1)
        return D.reshape(self.B, self.N, self.N)

    def predict(self, u: ArrayLike, dt: float, substeps: int = 10) -> None:
        """As :meth:`CentralizedEKF.predict`, with dense matrices.

        Parameters
        ----------
        u : ndarray, shape (B, n, 2)
            Commanded ``[v, omega]`` (m/s, rad/s).
        dt : float
            Time to propagate over (s).
        substeps : int
            Number ``N`` of substeps.
        """
        u = self._check_u(u, dt, substeps)
        if dt == 0:
            return
        h = dt / substeps
        P = self._P
        for _ in range(substeps):
            x_next, Phi, Qd, euler = self._substep_terms(self.x, u, h)
            Qdd = self.dense_A(Qd)
            if Phi is None:
                P = P + Qdd
            elif euler:
                Ad = self.dense_A(Phi)
                P = P + h * (Ad @ P + P @ Ad.transpose(0, 2, 1)) + Qdd
            else:
                Ad = self.dense_A(Phi)
                P = Ad @ P @ Ad.transpose(0, 2, 1) + Qdd
            self.x = x_next
            self._p_prior = None
        self._P = 0.5 * (P + P.transpose(0, 2, 1))

    def dense_C(self, rows) -> tuple:
        """Dense ``C`` (B, m, 4n), ``R`` (B, m, m) and innovations (B, m), padded rows zero.

        Parameters
        ----------
        rows : object
            Gathered measurement rows (internal), as built from a :class:`Measurements`.

        Returns
        -------
        tuple of numpy.ndarray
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

    def update(self, meas: Measurements) -> UpdateInfo:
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
            return self._info(rows, np.zeros(B), dof, "none")
        C, R, nu = self.dense_C(rows)
        P = self._P
        S = C @ P @ C.transpose(0, 2, 1) + R
        sign, logdet = np.linalg.slogdet(S)
        if not (sign > 0).all():
            raise self._lost_definiteness()
        K = np.linalg.solve(S, C @ P).transpose(0, 2, 1)
        nis = np.einsum("bm,bm->b", nu, np.linalg.solve(S, nu[..., None])[..., 0])
        dx = np.einsum("bNm,bm->bN", K, nu).reshape(self.B, self.n, 4)
        M = np.eye(N) - K @ C
        Pn = M @ P @ M.transpose(0, 2, 1) + K @ R @ K.transpose(0, 2, 1)
        self._P = 0.5 * (Pn + Pn.transpose(0, 2, 1))
        self._correct(dx)
        return self._info(rows, nis, dof, "dense", logdet)
