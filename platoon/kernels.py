"""Compiled kernels of the small-estimator update (numba): one loop nest per estimator.

The information form of :mod:`platoon.ekf` (SPEC section 3, Eq. 3) for ``B`` independent
estimators of ``N = 4n <= 64`` states is, per estimator,

    J = C^T R^-1 C,  g = C^T R^-1 nu,  Y = P^-1 + J,  P+ = Y^-1,  dx = P+ g,
    NIS = nu^T R^-1 nu - g^T dx,  log det S = log det R + log det P + log det Y,

with ``P^-1`` and ``Y^-1`` from Cholesky factors (``L^-T L^-1``, a Gram matrix). numpy does
this as a sequence of batched calls, each of which costs a LAPACK call per 40 x 40 matrix plus
fancy-indexed temporaries; here each estimator is one pass over its own rows and matrices (the
estimators over :func:`threads` threads with ``prange``; one by default). The rows are read straight from the flat row
arrays (grouped by estimator with a counting sort, no padding); ``J`` is scattered from each
row's one or two 4-state agent blocks into the lower triangle, the only one the factorization
reads. Inactive slots (a unit block uncorrelated with the rest, never measured) are left out
of the factorizations and come back as the unit block: the same numbers with fewer states.

The marginal gate of each measurement (``S_i = H_i P H_i^T + R_i``, ``nu_i^T S_i^-1 nu_i`` for
a 1-, 2- or 3-row measurement, the invariant kind's rows ``H T`` first) is a second kernel,
which also writes the measurements out as the scalar rows the update reads.

The Cholesky factorization, the triangular inverse and the Gram products are written out for
these sizes (no per-call overhead: 10 us per 36 x 36 inverse against 25 us through numba's
``np.linalg.cholesky`` and ``np.linalg.inv``, measured on the 2-core machine); a matrix that is not positive definite is reported by a
status per estimator, which :mod:`platoon.ekf` turns into :class:`numpy.linalg.LinAlgError`.
numba compiles on the first call and caches the machine code next to this module
(``cache=True``); this module is imported only when a small estimator first updates.
"""
from __future__ import annotations

import numba as nb
import numpy as np

__all__ = ["information_update", "gate_rows", "warm_up", "threads", "PARALLEL_MIN_ESTIMATORS"]

#: Re-association and contraction (FMA) let the inner products vectorize; no fast-math
#: assumption about NaN or infinity (a NaN pivot must still fail the positive-definite test).
_FM = {"reassoc", "contract"}
#: Fewer estimators than this update in the calling thread alone; more spread over
#: :func:`threads` threads.
PARALLEL_MIN_ESTIMATORS = 16


@nb.njit(cache=True, error_model="numpy")
def _group(b, B):
    """Rows grouped by estimator: ``start (B + 1,)`` and ``order (m,)`` (a stable counting sort)."""
    start = np.zeros(B + 1, np.int64)
    for r in range(b.size):
        start[b[r] + 1] += 1
    for e in range(B):
        start[e + 1] += start[e]
    pos = start[:-1].copy()
    order = np.empty(b.size, np.int64)
    for r in range(b.size):
        order[pos[b[r]]] = r
        pos[b[r]] += 1
    return start, order


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def _cholesky_lower(A, K):
    """In place: the lower triangle of ``A[:K, :K]`` becomes its Cholesky factor ``L``.

    Reads the lower triangle only. Returns ``log det A``, or NaN if ``A`` is not positive
    definite (a pivot that is not > 0, NaN included).
    """
    ld = 0.0
    for j in range(K):
        s = A[j, j]
        for p in range(j):
            s -= A[j, p] * A[j, p]
        if not s > 0.0:
            return np.nan
        d = np.sqrt(s)
        A[j, j] = d
        ld += np.log(s)
        inv = 1.0 / d
        for i in range(j + 1, K):
            t = A[i, j]
            for p in range(j):
                t -= A[i, p] * A[j, p]
            A[i, j] = t * inv
    return ld


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def _lower_inverse(L, Li, K):
    """``Li[:K, :K] = L^-1`` (lower triangular; its upper triangle is set to zero), by rows."""
    for i in range(K):
        row = Li[i]
        for q in range(K):
            row[q] = 0.0
        row[i] = 1.0
        for p in range(i):
            c = L[i, p]
            prev = Li[p]
            for q in range(p + 1):
                row[q] -= c * prev[q]
        d = 1.0 / L[i, i]
        for q in range(i + 1):
            row[q] *= d


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def _gram_lower(Li, G, K):
    """Lower triangle of ``G[:K, :K] += Li^T Li`` for lower-triangular ``Li`` (rank-1 updates by rows)."""
    for i in range(K):
        row = Li[i]
        for p in range(i + 1):
            c = row[p]
            gp = G[p]
            for q in range(p + 1):
                gp[q] += c * row[q]


@nb.njit(cache=True, error_model="numpy")
def _unit_uncorrelated(P, s):
    """Whether the rows of slot ``s`` in ``P`` are those of a unit block with no correlation."""
    for i in range(4 * s, 4 * s + 4):
        for j in range(P.shape[1]):
            if P[i, j] != (1.0 if i == j else 0.0):
                return False
    return True


@nb.njit(cache=True, error_model="numpy")
def _kept_states(P, active):
    """Compressed index of each slot's first state (-1: left out) and the kept states' indices.

    An inactive slot whose block is the unit block with no correlation (as the filter keeps
    it) is left out; any other slot is kept.
    """
    N = P.shape[0]
    n = N // 4
    pos = np.empty(n, np.int64)
    K = 0
    for s in range(n):
        keep = active[s] or not _unit_uncorrelated(P, s)
        pos[s] = K if keep else -1
        K += 4 if keep else 0
    sel = np.empty(K, np.int64)
    for s in range(n):
        for c in range(4):
            if pos[s] >= 0:
                sel[pos[s] + c] = 4 * s + c
    return pos, sel


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def _add_rows(rows, pos, a1, a2, H1, H2, nu, var, valid, Y, g):
    """``Y += C^T R^-1 C`` (lower triangle) and ``g += C^T R^-1 nu`` from the rows' agent blocks.

    Returns ``(nu^T R^-1 nu, log det R)`` of the rows used.
    """
    wnn = 0.0
    ld_R = 0.0
    col = np.empty(8, np.int64)
    h = np.empty(8)
    for r in rows:
        if not valid[r]:
            continue
        w = 1.0 / var[r]
        wnu = w * nu[r]
        wnn += wnu * nu[r]
        ld_R += np.log(var[r])
        for c in range(4):
            col[c] = pos[a1[r]] + c
            h[c] = H1[r, c]
            col[4 + c] = pos[a2[r]] + c
            h[4 + c] = H2[r, c]
        for u in range(8):
            if h[u] == 0.0:
                continue
            cu = col[u]
            g[cu] += wnu * h[u]
            whu = w * h[u]
            for v in range(8):
                if col[v] <= cu:
                    Y[cu, col[v]] += whu * h[v]
    return wnn, ld_R


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def _rows_information(N, start, order, a1, a2, H1, H2, nu, var, valid):
    """Per estimator: lower triangle of ``J = C^T R^-1 C``, ``g``, ``nu^T R^-1 nu``, ``log det R``.

    Shapes (B, N, N), (B, N), (B,), (B,); rows used only.
    """
    B = start.size - 1
    J = np.zeros((B, N, N))
    g = np.zeros((B, N))
    wnn = np.zeros(B)
    ld_R = np.zeros(B)
    pos = np.arange(N // 4) * 4
    for e in range(B):
        wnn[e], ld_R[e] = _add_rows(order[start[e]:start[e + 1]], pos, a1, a2, H1, H2, nu, var, valid,
                                    J[e], g[e])
    return J, g, wnn, ld_R


def rows_information(N, b, a1, a2, H1, H2, nu, var, valid, B):
    """``C^T R^-1 C`` (lower triangle), ``C^T R^-1 nu``, ``nu^T R^-1 nu``, ``log det R`` of the rows.

    The sums of each row's 4x4 (or 8x8, two slots) outer products into the blocks of its
    slots, for estimators too large for :func:`information_update` (which does this itself).

    Parameters
    ----------
    N : int
        States per estimator (4 per slot).
    b, a1, a2, H1, H2, nu, var, valid : numpy.ndarray
        The flat rows, as in :func:`information_update`.
    B : int
        Number of estimators.

    Returns
    -------
    J : numpy.ndarray, shape (B, N, N)
        Lower triangle of the information of the rows (upper triangle zero).
    g : numpy.ndarray, shape (B, N)
    wnn, logdet_R : numpy.ndarray, shape (B,)
    """
    c = np.ascontiguousarray
    start, order = _group(c(b, np.int64), B)
    return _rows_information(int(N), start, order, c(a1, np.int64), c(a2, np.int64), c(H1, float),
                             c(H2, float), c(nu, float), c(var, float), c(valid, np.bool_))


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def _spd_inverse_lower(A, K, work, out):
    """Add the lower triangle of ``A^-1`` to ``out``; returns ``log det A``.

    Reads the lower triangle of ``A`` and overwrites it with its Cholesky factor. NaN: not
    positive definite, ``out`` untouched.
    """
    ld = _cholesky_lower(A, K)
    if ld == ld:
        _lower_inverse(A, work, K)
        _gram_lower(work, out, K)
    return ld


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def _scatter_result(G, g, pos, sel, out, dx):
    """Write ``out`` and ``dx = G g`` from the kept states' ``G``; returns ``g^T dx``.

    ``G`` holds its lower triangle (mirrored here); ``out`` is the full symmetric matrix with
    unit blocks on the slots left out.
    """
    K = sel.size
    for i in range(K):
        for j in range(i):
            G[j, i] = G[i, j]
    out[:, :] = 0.0
    dx[:] = 0.0
    for s in range(pos.size):
        for c in range(4):
            if pos[s] < 0:
                out[4 * s + c, 4 * s + c] = 1.0
    gd = 0.0
    for i in range(K):
        t = 0.0
        for j in range(K):
            t += G[i, j] * g[j]
            out[sel[i], sel[j]] = G[i, j]
        dx[sel[i]] = t
        gd += g[i] * t
    return gd


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def _one_estimator(P, active, rows, a1, a2, H1, H2, nu, var, valid, out, dx):
    """The information update of one estimator; writes ``out`` (N, N) and ``dx`` (N,).

    Returns ``(status, nis, logdet)``: status 0, or 1 if ``P`` and 2 if ``P^-1 + J`` is not
    positive definite.
    """
    pos, sel = _kept_states(P, active)
    K = sel.size
    A = np.empty((K, K))
    for i in range(K):
        for j in range(i + 1):
            A[i, j] = P[sel[i], sel[j]]
    work = np.empty((K, K))
    Y = np.zeros((K, K))
    g = np.zeros(K)
    wnn, ld_R = _add_rows(rows, pos, a1, a2, H1, H2, nu, var, valid, Y, g)  # J, g
    ld_P = _spd_inverse_lower(A, K, work, Y)  # Y = P^-1 + J
    if ld_P != ld_P:
        return 1, 0.0, 0.0
    G = np.zeros((K, K))
    ld_Y = _spd_inverse_lower(Y, K, work, G)  # P+ = Y^-1
    if ld_Y != ld_Y:
        return 2, 0.0, 0.0
    gd = _scatter_result(G, g, pos, sel, out, dx)
    return 0, wnn - gd, ld_R + ld_P + ld_Y


@nb.njit(cache=True, parallel=True, error_model="numpy")
def _information_update(P, active, b, a1, a2, H1, H2, nu, var, valid):
    B, N, _ = P.shape
    start, order = _group(b, B)
    out = np.empty_like(P)
    dx = np.empty((B, N))
    nis = np.empty(B)
    logdet = np.empty(B)
    status = np.empty(B, np.int64)
    for e in nb.prange(B):
        st, v, ld = _one_estimator(P[e], active[e], order[start[e]:start[e + 1]], a1, a2, H1, H2, nu,
                                   var, valid, out[e], dx[e])
        status[e] = st
        nis[e] = v
        logdet[e] = ld
    return out, dx, nis, logdet, status


def information_update(P, active, b, a1, a2, H1, H2, nu, var, valid):
    """The information-form update of ``B`` estimators from their flat measurement rows.

    Parameters
    ----------
    P : numpy.ndarray, shape (B, N, N)
        Prior covariances (symmetric; only the lower triangle is read), N = 4n states
        (m^2, m rad, rad^2 entries).
    active : numpy.ndarray of bool, shape (B, n)
        Slots in use.
    b : numpy.ndarray of int, shape (m,)
        Estimator of each scalar row.
    a1, a2 : numpy.ndarray of int, shape (m,)
        The one or two slots each row touches (``a2 == a1`` with ``H2 = 0`` for one slot).
    H1, H2 : numpy.ndarray, shape (m, 4)
        Each row's Jacobian with respect to the states of ``a1`` and ``a2``.
    nu : numpy.ndarray, shape (m,)
        Innovations (m, Pa or rad, angles wrapped).
    var : numpy.ndarray, shape (m,)
        Noise variances of the rows (> 0; squared units of ``nu``).
    valid : numpy.ndarray of bool, shape (m,)
        Rows used (gated and dropped rows are not).

    Returns
    -------
    P_new : numpy.ndarray, shape (B, N, N)
        Posterior covariances ``(P^-1 + C^T R^-1 C)^-1``, exactly symmetric.
    dx : numpy.ndarray, shape (B, N)
        Corrections ``P+ C^T R^-1 nu``.
    nis : numpy.ndarray, shape (B,)
        ``nu^T S^-1 nu`` over the rows used (Woodbury).
    logdet : numpy.ndarray, shape (B,)
        ``log det S`` of the rows used (matrix determinant lemma).

    Raises
    ------
    numpy.linalg.LinAlgError
        If a ``P`` or a ``P^-1 + C^T R^-1 C`` is not positive definite.
    """
    c = np.ascontiguousarray
    args = (c(P, float), c(active, np.bool_), c(b, np.int64), c(a1, np.int64), c(a2, np.int64), c(H1, float),
            c(H2, float), c(nu, float), c(var, float), c(valid, np.bool_))
    out, dx, nis, logdet, status = _threads_for(P.shape[0], PARALLEL_MIN_ESTIMATORS, _information_update, *args)
    bad = np.flatnonzero(status)
    if bad.size:
        e = int(bad[0])
        what = "P" if status[e] == 1 else "P^-1 + C^T R^-1 C"
        raise np.linalg.LinAlgError(f"{what} of estimator {e} is not positive definite")
    return out, dx, nis, logdet


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def _filter_rows(H, T, e, a, G, invariant):
    """``G (k, 4) = H T[e, a]`` (invariant kind: the rows in the error coordinates), else ``H``."""
    for p in range(H.shape[0]):
        for c in range(4):
            if invariant:
                t = 0.0
                for d in range(4):
                    t += H[p, d] * T[e, a, d, c]
                G[p, c] = t
            else:
                G[p, c] = H[p, c]


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def _quadratic(Ga, Pe, ra, Gb, rb, C, tmp):
    """``C (k, k) = Ga Pe[ra:ra+4, rb:rb+4] Gb^T``."""
    k = Ga.shape[0]
    for p in range(k):
        for c in range(4):
            t = 0.0
            for d in range(4):
                t += Ga[p, d] * Pe[ra + d, rb + c]
            tmp[c] = t
        for q in range(k):
            t = 0.0
            for c in range(4):
                t += tmp[c] * Gb[q, c]
            C[p, q] = t


@nb.njit(cache=True, error_model="numpy")
def _solve_nis(S, nu, x):
    """``nu^T S^-1 nu`` by Gaussian elimination with partial pivoting (LAPACK getrf's pivots).

    NaN for an exactly zero pivot: a singular ``S``, as :func:`numpy.linalg.solve` reports it.
    ``S`` is overwritten.
    """
    k = nu.size
    x[:k] = nu
    for c in range(k):
        piv = c
        for p in range(c + 1, k):
            if abs(S[p, c]) > abs(S[piv, c]):
                piv = p
        if S[piv, c] == 0.0:
            return np.nan
        for q in range(k):
            S[c, q], S[piv, q] = S[piv, q], S[c, q]
        x[c], x[piv] = x[piv], x[c]
        for p in range(c + 1, k):
            f = S[p, c] / S[c, c]
            for q in range(c, k):
                S[p, q] -= f * S[c, q]
            x[p] -= f * x[c]
    v = 0.0
    for c in range(k - 1, -1, -1):
        t = x[c]
        for q in range(c + 1, k):
            t -= S[c, q] * x[q]
        x[c] = t / S[c, c]
        v += nu[c] * x[c]
    return v


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def _gate_one(P, T, e, i, j, H1, H2, G1, G2, nu, var, two, invariant, S, C, tmp, x):
    """One measurement of :func:`marginal_gate`: writes ``G1``, ``G2``; returns its NIS (NaN: singular)."""
    k = H1.shape[0]
    _filter_rows(H1, T, e, i, G1, invariant)
    _quadratic(G1, P[e], 4 * i, G1, 4 * i, S, tmp)
    if two:
        _filter_rows(H2, T, e, j, G2, invariant)
        _quadratic(G1, P[e], 4 * i, G2, 4 * j, C, tmp)
        for p in range(k):
            for q in range(k):
                S[p, q] += C[p, q] + C[q, p]
        _quadratic(G2, P[e], 4 * j, G2, 4 * j, C, tmp)
        for p in range(k):
            for q in range(k):
                S[p, q] += C[p, q]
    for p in range(k):
        S[p, p] += var[p]
    return _solve_nis(S, nu, x)


@nb.njit(cache=True, error_model="numpy")
def _gate_rows(P, T, b, a1, a2, H1, H2, nu, var, valid, threshold, gate, out_b, out_a1, out_a2, out_H1, out_H2,
               out_nu, out_var, out_valid):
    # Serial: a few hundred nanoseconds per measurement, and a parallel version of this loop was
    # measured slower on 2 threads than on 1.
    M, k, _ = H1.shape
    two = H2.shape[0] > 0
    invariant = T.shape[0] > 0
    nis = np.empty(M)
    gated = np.zeros(M, np.bool_)
    first_bad = 0
    S = np.empty((k, k))
    C = np.empty((k, k))
    tmp = np.empty(4)
    x = np.empty(k)
    for r in range(M):
        G1, G2 = out_H1[r], out_H2[r]
        v = _gate_one(P, T, b[r], a1[r], a2[r], H1[r], H2[r] if two else H1[r], G1, G2, nu[r], var, two,
                      invariant, S, C, tmp, x)
        if not two:
            for p in range(k):
                for q in range(4):
                    G2[p, q] = 0.0
        if v != v and first_bad == 0:
            first_bad = r + 1
        use = valid[r]
        nis[r] = v if use else np.nan
        g = gate and use and not v <= threshold
        gated[r] = g
        for p in range(k):
            i = r * k + p
            out_b[i] = b[r]
            out_a1[i] = a1[r]
            out_a2[i] = a2[r]
            out_nu[i] = nu[r, p]
            out_var[i] = var[p]
            out_valid[i] = use and not g
    return nis, gated, first_bad


def threads():
    """Number of threads the kernels use: ``$PLATOON_KERNEL_THREADS``, default 1.

    At most numba's pool (``NUMBA_NUM_THREADS``, default the number of cores). One thread by
    default: on a machine whose cores are busy with other processes, a parallel region waits
    for its slowest thread: the update of a fleet was measured up to 3.5x slower with 2 threads
    than with 1 (load 2.7 on 2 cores; not measured on an idle machine).

    Returns
    -------
    int
    """
    from platoon.parallel import env_threads

    return min(env_threads("PLATOON_KERNEL_THREADS"), nb.config.NUMBA_NUM_THREADS)


def _threads_for(count, minimum, kernel, *args):
    """``kernel(*args)`` over :func:`threads` threads; below ``minimum`` items on one thread.

    Waking the pool for a few items costs more than it saves.
    """
    want = threads() if count >= minimum else 1
    before = nb.get_num_threads()
    if want == before:
        return kernel(*args)
    nb.set_num_threads(want)
    try:
        return kernel(*args)
    finally:
        nb.set_num_threads(before)


def gate_rows(P, T, b, a1, a2, H1, H2, nu, var, valid, threshold, out):
    """Gate one kind's measurements on their marginal NIS and write them as scalar rows.

    ``S_i = H1 P_aa H1^T + H1 P_ab H2^T + (H1 P_ab H2^T)^T + H2 P_bb H2^T + R``,
    ``NIS_i = nu_i^T S_i^-1 nu_i``, with ``H <- H T(x_hat)`` first for the invariant kind; a
    valid measurement whose NIS is not <= ``threshold`` is gated.

    Parameters
    ----------
    P : numpy.ndarray, shape (B, N, N)
        Prior covariances, N = 4n states.
    T : numpy.ndarray, shape (B, n, 4, 4), or None
        Retraction Jacobians of the invariant kind (None: rows used as given).
    b, a1, a2 : numpy.ndarray of int, shape (M,)
        Estimator and slots of each measurement (``a2`` unused without ``H2``).
    H1, H2 : numpy.ndarray, shape (M, k, 4)
        Jacobians with respect to the states of ``a1`` and ``a2``; ``H2`` None for a one-slot
        measurement. ``k`` in 1..3 rows per measurement.
    nu : numpy.ndarray, shape (M, k)
        Innovations (m, Pa or rad).
    var : numpy.ndarray, shape (k,)
        Noise variances of the rows.
    valid : numpy.ndarray of bool, shape (M,)
        Measurements not dropped.
    threshold : float or None
        Chi-square gate of ``k`` degrees of freedom; None: no gate.
    out : tuple of numpy.ndarray
        The ``M k`` scalar rows to write (C-contiguous, e.g. slices of the step's row arrays):
        ``b, a1, a2 (int64)``, ``H1, H2 (M k, 4)`` in the filter's coordinates (``H2`` zero
        without), ``nu, var (M k,)``, ``valid (bool)`` (used: valid and not gated).

    Returns
    -------
    nis : numpy.ndarray, shape (M,)
        Marginal NIS (NaN where not valid).
    gated : numpy.ndarray of bool, shape (M,)

    Raises
    ------
    numpy.linalg.LinAlgError
        If an ``S_i`` is exactly singular.
    """
    c = np.ascontiguousarray
    H1 = c(H1, float)
    M, k = H1.shape[:2]
    H2c = np.zeros((0, k, 4)) if H2 is None else c(H2, float)
    Tc = np.zeros((0, 1, 4, 4)) if T is None else c(T, float)
    ob, oa1, oa2, oH1, oH2, onu, ovar, ovalid = out
    nis, gated, first_bad = _gate_rows(
        c(P, float), Tc, c(b, np.int64), c(a1, np.int64), c(a2, np.int64), H1, H2c, c(nu, float), c(var, float),
        c(valid, np.bool_), np.inf if threshold is None else float(threshold), threshold is not None,
        ob, oa1, oa2, oH1.reshape(M, k, 4), oH2.reshape(M, k, 4), onu, ovar, ovalid)
    if first_bad:
        r = first_bad - 1
        raise np.linalg.LinAlgError(f"the innovation covariance of measurement {r} is singular")
    return nis, gated


def warm_up():
    """Compile (or load from numba's cache) every kernel now, on tiny inputs.

    The first call of each kernel in a process costs its compilation (seconds, once per
    machine) or the load of the cached machine code (about a second); a long run calls this
    in its setup so that the first update is not the slow one.
    """
    P = np.broadcast_to(np.eye(8), (2, 8, 8)).copy()
    one = np.zeros(1, np.int64)
    H = np.ones((1, 4))
    information_update(P, np.ones((2, 2), bool), one, one, one, H, np.zeros((1, 4)), np.ones(1), np.ones(1),
                       np.ones(1, bool))
    for k in (1, 3):
        Hk = np.ones((1, k, 4))
        out = (np.empty(k, np.int64), np.empty(k, np.int64), np.empty(k, np.int64), np.empty((k, 4)),
               np.empty((k, 4)), np.empty(k), np.empty(k), np.empty(k, bool))
        for T in (None, np.broadcast_to(np.eye(4), (2, 2, 4, 4))):
            for H2 in (None, Hk):
                gate_rows(P, T, one, one, one + 1, Hk, H2, np.ones((1, k)), np.ones(k), np.ones(1, bool), 9.0, out)
