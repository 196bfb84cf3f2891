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
a 1-, 2- or 3-row measurement, the invariant kind's rows ``H T`` first) is a second kernel: one
pass per measurement kind that also forms the innovations (angles wrapped), drops the radar
rows the numpy path drops (range below the minimum, a Jacobian or prediction not finite),
writes the measurements out as the scalar rows the update reads and counts them per estimator
(:func:`gate_measurements`). It is compiled once per row count and slot count (each
measurement's rows and ``S`` held in registers), reads flat arrays directly, solves ``S`` by
``L D L^T`` (Gaussian elimination with partial pivoting, as :func:`numpy.linalg.solve`, where a
pivot is not positive, so that an exactly singular ``S`` is reported as numpy reports it) and
asks the processor for the covariance blocks of the measurements a few ahead: the blocks of a
fleet's ``P`` (100 MB) are scattered, and without the hint the loop waits for memory.

The Cholesky factorization, the triangular inverse and the Gram products are written out for
these sizes (no per-call overhead: 10 us per 36 x 36 inverse against 25 us through numba's
``np.linalg.cholesky`` and ``np.linalg.inv``, measured on the 2-core machine); a matrix that is not positive definite is reported by a
status per estimator, which :mod:`platoon.ekf` turns into :class:`numpy.linalg.LinAlgError`.
numba compiles on the first call and caches the machine code next to this module
(``cache=True``); this module is imported only when a small estimator first updates.
"""
from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from platoon.fleet_kernels import _wrap  # the one compiled angle wrap (analysis.angles.wrap_angle)

__all__ = ["information_update", "gate_rows", "gate_measurements", "GatedMeasurements", "gather_slots",
           "all_active", "warm_up", "threads", "PARALLEL_MIN_ESTIMATORS"]

#: Re-association and contraction (FMA) let the inner products vectorize; no fast-math
#: assumption about NaN or infinity (a NaN pivot must still fail the positive-definite test).
_FM = {"reassoc", "contract"}
#: Fewer estimators than this update in the calling thread alone; more spread over
#: :func:`threads` threads.
PARALLEL_MIN_ESTIMATORS = 16
#: From this many estimators on, the factorizations run in the native lane kernel
#: (:mod:`platoon.native`) when it is available; None disables it (the numba kernel only).
NATIVE_MIN_ESTIMATORS = 1
#: Largest filter the native kernel takes (its per-lane index table); larger ones run in numba.
NATIVE_MAX_STATES = 64


def _native_library(count, states=4):
    """The native library for ``count`` estimators of ``states`` states, or None.

    :func:`platoon.native.library`; None also below :data:`NATIVE_MIN_ESTIMATORS`, when that
    is None, above :data:`NATIVE_MAX_STATES` states, or when the library's lane width is not
    :data:`LANES`.
    """
    if NATIVE_MIN_ESTIMATORS is None or count < NATIVE_MIN_ESTIMATORS or states > NATIVE_MAX_STATES:
        return None
    from platoon.native import library

    lib = library()
    return lib if lib is not None and lib.platoon_lanes_width() == LANES else None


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
def _information_update(P, active, b, a1, a2, H1, H2, nu, var, valid, out):
    B, N, _ = P.shape
    start, order = _group(b, B)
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


#: Estimators factorized together by the lane kernels: one SIMD register of float64 on AVX-512
#: (two on AVX2); every scalar step of the factorizations is one vector step over the lanes.
LANES = 8


@nb.njit(cache=True, error_model="numpy")
def _kept_all(P, active):
    """:func:`_kept_states` of every estimator: positions ``(B, n)`` and kept counts ``(B,)``."""
    B, N, _ = P.shape
    n = N // 4
    pos = np.empty((B, n), np.int64)
    kept = np.empty(B, np.int64)
    for e in range(B):
        K = 0
        for s in range(n):
            keep = active[e, s] or not _unit_uncorrelated(P[e], s)
            pos[e, s] = K if keep else -1
            K += 4 if keep else 0
        kept[e] = K
    return pos, kept


#: Estimators per SIMD group of the native kernel (its ``LANES``).
LANES = 8
#: Groups per native call: the threads take contiguous ranges of groups.
_MIN_GROUPS_PER_THREAD = 8


def _aligned_zeros(n):
    """A zeroed float64 array of ``n`` elements whose data starts on a 64-byte boundary."""
    buf = np.zeros(n + 8)
    off = (-buf.ctypes.data // 8) % 8
    return buf[off:off + n]


def _information_update_native(lib, P, active, b, a1, a2, H1, H2, nu, var, valid, out):
    """:func:`_information_update` in the native lane kernel (``platoon/native/ekf_lanes.c``).

    The estimators are sorted by kept size and taken ``LANES`` at a time; contiguous ranges of
    groups run on :func:`threads` threads (ctypes releases the GIL).
    """
    B, N, _ = P.shape
    start, order = _group(b, B)
    pos, kept = _kept_all(P, active)
    by_size = np.argsort(kept, kind="stable")
    dx = np.empty((B, N))
    nis = np.empty(B)
    logdet = np.empty(B)
    status = np.empty(B, np.int64)
    ngroups = -(-B // LANES)
    S = lib.platoon_lanes_stride(N)
    fixed = [ctypes_pointer(x) for x in (P, pos, kept, by_size, start, order, a1, a2, H1, H2, nu, var, valid)]
    outs = [ctypes_pointer(x) for x in (out, dx, nis, logdet, status)]

    def work(lo, hi):
        buf = _aligned_zeros(4 * S * S * LANES + 3 * S * LANES)
        if lib.platoon_lanes_update(B, N, S, lo, hi, *fixed, ctypes_pointer(buf), *outs):
            raise ValueError(f"the native update takes 4 to {NATIVE_MAX_STATES} states, got {N}")

    nthreads = min(threads() if B >= PARALLEL_MIN_ESTIMATORS else 1, max(1, ngroups // _MIN_GROUPS_PER_THREAD))
    if nthreads <= 1:
        work(0, ngroups)
    else:
        from platoon.parallel import _pool

        edges = [round(ngroups * i / nthreads) for i in range(nthreads + 1)]
        pool = _pool(nthreads - 1)
        futures = [pool.submit(work, lo, hi) for lo, hi in zip(edges[1:-1], edges[2:])]
        try:
            work(edges[0], edges[1])
        finally:
            for f in futures:
                f.result()
    return out, dx, nis, logdet, status


def ctypes_pointer(a):
    """The address of a C-contiguous array's data, for a ctypes ``c_void_p`` argument."""
    return a.ctypes.data


def information_update(P, active, b, a1, a2, H1, H2, nu, var, valid, out=None):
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
    out : numpy.ndarray, shape (B, N, N), optional
        C-contiguous float64 buffer for ``P_new`` (recycled memory: a new array of this size
        costs its page faults); may be ``P`` itself, each estimator's ``P`` being read before
        its result is written. An estimator that fails leaves its block of ``out`` unspecified.

    Returns
    -------
    P_new : numpy.ndarray, shape (B, N, N)
        Posterior covariances ``(P^-1 + C^T R^-1 C)^-1``, exactly symmetric (``out`` if given).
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
    B, N = P.shape[:2]
    if P.shape != (B, N, N) or N % 4 or np.shape(active) != (B, N // 4):
        raise ValueError(f"P must have shape (B, 4n, 4n) and active (B, n), got {P.shape} and {np.shape(active)}")
    for name, idx, hi in (("b", b, B), ("a1", a1, N // 4), ("a2", a2, N // 4)):
        if np.size(idx) and (np.min(idx) < 0 or np.max(idx) >= hi):
            raise ValueError(f"{name} must index 0 .. {hi - 1}, got values from {np.min(idx)} to {np.max(idx)}")
    if out is None:
        out = np.empty(P.shape)
    elif out.shape != P.shape or out.dtype != np.float64 or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous float64 array of shape {P.shape}, got "
                         f"{out.dtype} {out.shape}")
    args = args + (out,)
    lib = _native_library(B, N)
    if lib is not None:
        out, dx, nis, logdet, status = _information_update_native(lib, *args)
    else:
        out, dx, nis, logdet, status = _threads_for(P.shape[0], PARALLEL_MIN_ESTIMATORS, _information_update, *args)
    bad = np.flatnonzero(status)
    if bad.size:
        e = int(bad[0])
        what = "P" if status[e] == 1 else "P^-1 + C^T R^-1 C"
        raise np.linalg.LinAlgError(f"{what} of estimator {e} is not positive definite")
    return out, dx, nis, logdet


def threads():
    """Number of threads the kernels use: ``$PLATOON_KERNEL_THREADS``, default every core.

    At most numba's pool (``NUMBA_NUM_THREADS``, default the number of cores). The default is
    the cores this process may run on (:func:`platoon.parallel.cores`): on the idle 2-core
    machine two threads took a 100,008-agent metro run from 0.94 to 0.86-0.88 s per simulated
    second (``python benchmarks/bench_scale.py --sizes 100000 --duration 10``); the workers of
    a sharded run get their share of the cores (:func:`platoon.shard.connect`). On a
    machine whose cores are busy with other processes a parallel region waits for its slowest
    thread (the update of a fleet was measured up to 3.5x slower with 2 threads than with 1 at
    load 2.7 on 2 cores): ``PLATOON_KERNEL_THREADS=1`` there. The numbers do not depend on it.

    Returns
    -------
    int
    """
    from platoon.parallel import cores, env_threads

    return min(env_threads("PLATOON_KERNEL_THREADS", default=cores()), nb.config.NUMBA_NUM_THREADS)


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


@intrinsic
def _prefetch(typingctx, arr, idx):
    """Hint the processor to fetch the cache line of ``arr[idx]`` (1-D array) for reading."""
    if not isinstance(arr, types.Array) or arr.ndim != 1 or not isinstance(idx, types.Integer):
        return None

    def codegen(context, builder, sig, args):
        ary = context.make_array(sig.args[0])(context, builder, args[0])
        ptr = cgutils.get_item_pointer(context, builder, sig.args[0], ary, [args[1]], wraparound=False)
        i8p, i32 = ir.IntType(8).as_pointer(), ir.IntType(32)
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32]),
                                            "llvm.prefetch.p0i8")
        builder.call(fn, [builder.bitcast(ptr, i8p), i32(0), i32(3), i32(1)])
        return context.get_dummy_value()

    return types.void(arr, idx), codegen


@nb.njit(cache=True, fastmath={"contract"}, error_model="numpy", inline="always")
def _row(H, h, T, t, invariant):
    """``H[h:h+4] T[t:t+16].reshape(4, 4)`` (a row in the invariant error coordinates), or ``H[h:h+4]``.

    In numpy's order (each product added in turn, fused where the processor can): the rows of
    the numpy path to the last bit, which the information update needs (it amplifies a
    difference in the last bits of a row of a far-off agent by 10^3). Inlined by numba: as a
    call (its floating-point flags differ from the loop's) the gate was 24 % slower.
    """
    h0, h1, h2, h3 = H[h], H[h + 1], H[h + 2], H[h + 3]
    if not invariant:
        return (h0, h1, h2, h3)
    c0 = c1 = c2 = c3 = 0.0
    c0 += h0 * T[t]
    c1 += h0 * T[t + 1]
    c2 += h0 * T[t + 2]
    c3 += h0 * T[t + 3]
    c0 += h1 * T[t + 4]
    c1 += h1 * T[t + 5]
    c2 += h1 * T[t + 6]
    c3 += h1 * T[t + 7]
    c0 += h2 * T[t + 8]
    c1 += h2 * T[t + 9]
    c2 += h2 * T[t + 10]
    c3 += h2 * T[t + 11]
    c0 += h3 * T[t + 12]
    c1 += h3 * T[t + 13]
    c2 += h3 * T[t + 14]
    c3 += h3 * T[t + 15]
    return (c0, c1, c2, c3)


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def _block_times(P, a, N, g):
    a = np.uint64(a)
    N = np.uint64(N)
    u1, u2, u3 = np.uint64(1), np.uint64(2), np.uint64(3)
    b = a + N
    c = b + N
    d = c + N
    return (P[a] * g[0] + P[a + u1] * g[1] + P[a + u2] * g[2] + P[a + u3] * g[3],
            P[b] * g[0] + P[b + u1] * g[1] + P[b + u2] * g[2] + P[b + u3] * g[3],
            P[c] * g[0] + P[c + u1] * g[1] + P[c + u2] * g[2] + P[c + u3] * g[3],
            P[d] * g[0] + P[d + u1] * g[1] + P[d + u2] * g[2] + P[d + u3] * g[3])


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def _block_t_times(P, a, N, g):
    a = np.uint64(a)
    N = np.uint64(N)
    u1, u2, u3 = np.uint64(1), np.uint64(2), np.uint64(3)
    b = a + N
    c = b + N
    d = c + N
    return (P[a] * g[0] + P[b] * g[1] + P[c] * g[2] + P[d] * g[3],
            P[a + u1] * g[0] + P[b + u1] * g[1] + P[c + u1] * g[2] + P[d + u1] * g[3],
            P[a + u2] * g[0] + P[b + u2] * g[1] + P[c + u2] * g[2] + P[d + u2] * g[3],
            P[a + u3] * g[0] + P[b + u3] * g[1] + P[c + u3] * g[2] + P[d + u3] * g[3])


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def _add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2], a[3] + b[3])


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]


@nb.njit(cache=True, error_model="numpy")
def _put(out, o, g):
    out[o], out[o + 1], out[o + 2], out[o + 3] = g[0], g[1], g[2], g[3]


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def _v(P, ii, ij, jj, N, g1, g2, two):
    """``V1 = P_ii g1 + P_ij g2`` and ``V2 = P_ij^T g1 + P_jj g2`` (``V1 = P_ii g1`` alone for one slot)."""
    v1 = _block_times(P, ii, N, g1)
    if not two:
        return v1, v1
    v1 = _add(v1, _block_times(P, ij, N, g2))
    return v1, _add(_block_t_times(P, ij, N, g1), _block_times(P, jj, N, g2))


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def _s(g1p, g2p, v1q, v2q, two):
    """``S_pq = g1_p . V1_q + g2_p . V2_q``."""
    return _dot(g1p, v1q) + _dot(g2p, v2q) if two else _dot(g1p, v1q)


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def _nis(k, S00, S01, S02, S11, S12, S22, n0, n1, n2, A, x):
    """``nu^T S^-1 nu`` of the symmetric ``S`` (``k`` rows, upper triangle given).

    ``S = L D L^T`` (no pivoting) when every pivot is > 0, the case of a positive definite
    ``S``; otherwise (an indefinite or singular ``S``: a covariance that has lost its
    definiteness) :func:`_solve_nis` on the full matrix (scratch ``A (3, 3)``, ``x (3,)``),
    NaN if ``S`` is exactly singular. One row: ``nu (nu / S)``, as the elimination does it.
    """
    if k == 1:
        if S00 == 0.0:
            return np.nan
        return n0 * (n0 / S00)
    d0 = S00
    if d0 > 0.0:
        l10 = S01 / d0
        d1 = S11 - l10 * S01
        if d1 > 0.0:
            z1 = n1 - l10 * n0
            if k == 2:
                return n0 * n0 / d0 + z1 * z1 / d1
            l20 = S02 / d0
            t = S12 - l20 * S01
            l21 = t / d1
            d2 = S22 - l20 * S02 - l21 * t
            if d2 > 0.0:
                z2 = n2 - l20 * n0 - l21 * z1
                return n0 * n0 / d0 + z1 * z1 / d1 + z2 * z2 / d2
    A[0, 0], A[0, 1], A[1, 0], A[1, 1] = S00, S01, S01, S11
    x[0], x[1] = n0, n1
    if k == 3:
        A[0, 2], A[2, 0], A[1, 2], A[2, 1], A[2, 2] = S02, S02, S12, S12, S22
        x[2] = n2
    return _solve_nis(A[:k, :k], x[:k].copy(), x)


#: Measurements ahead whose covariance blocks are fetched while one is gated (the blocks of
#: ``P`` are scattered over a 100 MB array: without the hint the loop waits for memory).
_PREFETCH_AHEAD = 8


@nb.njit(cache=True, error_model="numpy")
def _prefetch_blocks(P, T, N, n, e, i, j, two, invariant):
    """The cache lines of the ``P`` blocks and ``T`` blocks measurement ``(e, i, j)`` reads."""
    ii = e * N * N + 4 * i * N + 4 * i
    for d in range(4):
        _prefetch(P, ii + d * N)
    if invariant:
        _prefetch(T, (e * n + i) * 16)
        _prefetch(T, (e * n + i) * 16 + 8)
    if two:
        ij = e * N * N + 4 * i * N + 4 * j
        jj = e * N * N + 4 * j * N + 4 * j
        for d in range(4):
            _prefetch(P, ij + d * N)
            _prefetch(P, jj + d * N)
        if invariant:
            _prefetch(T, (e * n + j) * 16)
            _prefetch(T, (e * n + j) * 16 + 8)


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def _kept(k, r, xi, xj, H1, Hc, yh, far, near, min_range):
    """The check of the numpy path: horizontal range >= ``min_range``, finite Jacobians and prediction."""
    nb.literally(k)
    dx, dy = xj[4 * r] - xi[4 * r], xj[4 * r + 1] - xi[4 * r + 1]
    d2 = dx * dx + dy * dy
    # hypot's decision, which the squared distance settles away from the boundary.
    if d2 > far:
        fine = True
    elif d2 < near:
        fine = False
    else:
        fine = np.hypot(dx, dy) >= min_range
    # v * 0 is 0 for a finite v and NaN for an infinite or NaN one (no overflow).
    o = r * k
    z = 0.0
    for p in range(k):
        z += yh[o + p] * 0.0
    for c in range(4 * o, 4 * o + 4 * k):
        z += H1[c] * 0.0 + Hc[c] * 0.0
    return fine and z == 0.0


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def _innovation(k, r, y, yh, angles, fine, shown):
    """``(nu_0, nu_1, nu_2)``: ``y - y_hat``, angles wrapped, zero if not ``fine``; shown (NaN if not) written."""
    nb.literally(k)
    o = r * k
    has_yh = yh.size > 0
    n0 = n1 = n2 = 0.0
    for p in range(k):
        v = y[o + p] - yh[o + p] if has_yh else y[o + p]
        if angles[p]:
            v = _wrap(v)
        if shown.size > 0:
            shown[o + p] = v if fine else np.nan
        if not fine:
            v = 0.0
        if p == 0:
            n0 = v
        elif p == 1:
            n1 = v
        else:
            n2 = v
    return n0, n1, n2


@nb.njit(cache=True, error_model="numpy")
def _write_rows(k, r, e, i, j, var, use, ob, oa1, oa2, ovar, ovalid):
    """Measurement ``r``'s ``k`` scalar rows' indices, variances and use."""
    nb.literally(k)
    o = r * k
    for p in range(k):
        ob[o + p] = e
        oa1[o + p] = i
        oa2[o + p] = j
        ovar[o + p] = var[p]
        ovalid[o + p] = use


@nb.njit(cache=True, error_model="numpy")
def _write_filter_rows(k, o, g10, g11, g12, g20, g21, g22, n0, n1, n2, oH1, oH2, onu):
    """The ``k`` rows from ``o`` on: ``H1 <- g1_p``, ``H2 <- g2_p``, ``nu <- n_p``."""
    nb.literally(k)
    _put(oH1, 4 * o, g10)
    _put(oH2, 4 * o, g20)
    onu[o] = n0
    if k >= 2:
        _put(oH1, 4 * o + 4, g11)
        _put(oH2, 4 * o + 4, g21)
        onu[o + 1] = n1
    if k == 3:
        _put(oH1, 4 * o + 8, g12)
        _put(oH2, 4 * o + 8, g22)
        onu[o + 2] = n2


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def _gate_span(k, two, r0, r1, P, N, T, n, b, a1, a2, H1, H2, Hc,
               y, yh, angles, var, valid, xi, xj, min_range,
               threshold, gate, ob, oa1, oa2, oH1, oH2, onu, ovar, ovalid, nis, gated, bad, shown):
    """Measurements ``r0 .. r1 - 1`` of :func:`_gate_kind`; returns the first singular + 1 (0: none).

    ``k`` (rows per measurement) and ``two`` (two slots) are compile-time constants: one copy
    of the loop per case, each measurement's rows and ``S`` in registers. Every array is flat
    (C order), indexed directly.
    """
    nb.literally(k)
    nb.literally(two)
    invariant = T.size > 0
    check = xi.size > 0
    A = np.empty((3, 3))
    x = np.empty(3)
    zero = (0.0, 0.0, 0.0, 0.0)
    far, near = min_range * min_range * (1.0 + 1e-6), min_range * min_range * (1.0 - 1e-6)
    first_bad = 0
    for r in range(r0, r1):
        if r + _PREFETCH_AHEAD < r1:
            s = r + _PREFETCH_AHEAD
            _prefetch_blocks(P, T, N, n, b[s], a1[s], a2[s], two, invariant)
        e, i, j = b[r], a1[r], a2[r]
        o = r * k
        fine = True
        if check:
            fine = _kept(k, r, xi, xj, H1, Hc, yh, far, near, min_range)
            bad[r] = not fine
        ok = valid[r] and fine
        n0, n1, n2 = _innovation(k, r, y, yh, angles, fine, shown)
        # Rows in the filter's coordinates (zero for a dropped measurement), then
        # S = G1 V1 + G2 V2 (upper triangle), V1 = P_ii G1^T + P_ij G2^T, V2 = P_ij^T G1^T + P_jj G2^T.
        g10 = g11 = g12 = g20 = g21 = g22 = zero
        S00 = S01 = S02 = S11 = S12 = S22 = 0.0
        if fine:
            pe = e * N * N
            ii, ij, jj = pe + 4 * i * N + 4 * i, pe + 4 * i * N + 4 * j, pe + 4 * j * N + 4 * j
            ti, tj = (e * n + i) * 16, (e * n + j) * 16
            h = 4 * o
            g10 = _row(H1, h, T, ti, invariant)
            if two:
                g20 = _row(H2, h, T, tj, invariant)
            v10, v20 = _v(P, ii, ij, jj, N, g10, g20, two)
            S00 = _s(g10, g20, v10, v20, two)
            if k >= 2:
                g11 = _row(H1, h + 4, T, ti, invariant)
                if two:
                    g21 = _row(H2, h + 4, T, tj, invariant)
                v11, v21 = _v(P, ii, ij, jj, N, g11, g21, two)
                S01 = _s(g10, g20, v11, v21, two)
                S11 = _s(g11, g21, v11, v21, two)
            if k == 3:
                g12 = _row(H1, h + 8, T, ti, invariant)
                if two:
                    g22 = _row(H2, h + 8, T, tj, invariant)
                v12, v22 = _v(P, ii, ij, jj, N, g12, g22, two)
                S02 = _s(g10, g20, v12, v22, two)
                S12 = _s(g11, g21, v12, v22, two)
                S22 = _s(g12, g22, v12, v22, two)
        S00 += var[0]
        if k >= 2:
            S11 += var[1]
        if k == 3:
            S22 += var[2]
        v = _nis(k, S00, S01, S02, S11, S12, S22, n0, n1, n2, A, x)
        if v != v and first_bad == 0:
            first_bad = r + 1
        nis[r] = v if ok else np.nan
        g = gate and ok and not v <= threshold
        gated[r] = g
        use = ok and not g
        _write_rows(k, r, e, i, j, var, use, ob, oa1, oa2, ovar, ovalid)
        _write_filter_rows(k, o, g10, g11, g12, g20, g21, g22, n0, n1, n2, oH1, oH2, onu)
    return first_bad


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def _gate_dispatch(k, r0, r1, P, N, T, n, b, a1, a2, H1, H2, Hc,
                   y, yh, angles, var, valid, xi, xj, min_range, threshold,
                   gate, ob, oa1, oa2, oH1, oH2, onu, ovar, ovalid, nis, gated, bad, shown):
    """:func:`_gate_span` over ``r0 .. r1 - 1`` compiled for this row count and slot count."""
    two = H2.size > 0
    if k == 1 and two:
        return _gate_span(1, True, r0, r1, P, N, T, n, b, a1, a2, H1, H2, Hc,
                          y, yh, angles, var, valid, xi, xj, min_range, threshold,
                          gate, ob, oa1, oa2, oH1, oH2, onu, ovar, ovalid, nis, gated, bad, shown)
    if k == 1 and not two:
        return _gate_span(1, False, r0, r1, P, N, T, n, b, a1, a2, H1, H2, Hc,
                          y, yh, angles, var, valid, xi, xj, min_range, threshold,
                          gate, ob, oa1, oa2, oH1, oH2, onu, ovar, ovalid, nis, gated, bad, shown)
    if k == 2 and two:
        return _gate_span(2, True, r0, r1, P, N, T, n, b, a1, a2, H1, H2, Hc,
                          y, yh, angles, var, valid, xi, xj, min_range, threshold,
                          gate, ob, oa1, oa2, oH1, oH2, onu, ovar, ovalid, nis, gated, bad, shown)
    if k == 2 and not two:
        return _gate_span(2, False, r0, r1, P, N, T, n, b, a1, a2, H1, H2, Hc,
                          y, yh, angles, var, valid, xi, xj, min_range, threshold,
                          gate, ob, oa1, oa2, oH1, oH2, onu, ovar, ovalid, nis, gated, bad, shown)
    if k == 3 and two:
        return _gate_span(3, True, r0, r1, P, N, T, n, b, a1, a2, H1, H2, Hc,
                          y, yh, angles, var, valid, xi, xj, min_range, threshold,
                          gate, ob, oa1, oa2, oH1, oH2, onu, ovar, ovalid, nis, gated, bad, shown)
    if k == 3 and not two:
        return _gate_span(3, False, r0, r1, P, N, T, n, b, a1, a2, H1, H2, Hc,
                          y, yh, angles, var, valid, xi, xj, min_range, threshold,
                          gate, ob, oa1, oa2, oH1, oH2, onu, ovar, ovalid, nis, gated, bad, shown)
    raise ValueError("a measurement has 1 to 3 rows")


@nb.njit(cache=True, error_model="numpy")
def _gate_counts(b, nis, gated, ovalid, bad, k, n_used, nis_sum, n_gated, n_bad):
    """Per estimator, in measurement order (the sums of :func:`numpy.bincount`)."""
    check = bad.shape[0] > 0
    for r in range(b.size):
        e = b[r]
        if ovalid[r * k]:
            n_used[e] += 1
            nis_sum[e] += nis[r]
        if gated[r]:
            n_gated[e] += 1
        if check and bad[r]:
            n_bad[e] += 1


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def _gate_kind(k, P, N, T, n, b, a1, a2, H1, H2, Hc, y, yh, angles, var, valid, xi, xj, min_range, threshold,
               gate, ob, oa1, oa2, oH1, oH2, onu, ovar, ovalid, nis, gated, bad, shown):
    return _gate_dispatch(k, 0, b.size, P, N, T, n, b, a1, a2, H1, H2, Hc,
                          y, yh, angles, var, valid, xi, xj, min_range, threshold,
                          gate, ob, oa1, oa2, oH1, oH2, onu, ovar, ovalid, nis, gated, bad, shown)


class GatedMeasurements(NamedTuple):
    """What :func:`gate_measurements` returns besides the rows it writes.

    Attributes
    ----------
    nis : numpy.ndarray, shape (M,)
        Marginal NIS of each measurement (NaN where not valid or dropped).
    gated : numpy.ndarray of bool, shape (M,)
        Valid measurements above the gate.
    dropped : numpy.ndarray of bool, shape (M,)
        Measurements dropped by the range and finiteness check (all False without ``pair``).
    innovation : numpy.ndarray, shape (M, k)
        ``y - y_hat`` with the angle columns wrapped (m, Pa or rad); NaN on dropped measurements.
    used, gated_count, dropped_count : numpy.ndarray of int, shape (B,)
        Per estimator: measurements used (valid, not gated), gated, dropped.
    nis_sum : numpy.ndarray, shape (B,)
        Per estimator: the sum of the NIS of the measurements used, in their order.
    """

    nis: np.ndarray
    gated: np.ndarray
    dropped: np.ndarray
    innovation: np.ndarray
    used: np.ndarray
    gated_count: np.ndarray
    dropped_count: np.ndarray
    nis_sum: np.ndarray


def _gate(P, T, b, a1, a2, H1, H2, Hc, y, yh, angles, var, valid, xi, xj, min_range, threshold, out, shown):
    """Both gates through :func:`_gate_kind` on flat arrays; returns ``nis, gated, bad`` after the singular check."""
    def flat(a, dtype=float):
        return np.ascontiguousarray(a, dtype).reshape(-1)

    M, k = np.shape(y)
    if not 1 <= k <= 3:
        raise ValueError(f"a measurement has 1 to 3 rows, got {k}")
    none = np.zeros(0)
    P = np.ascontiguousarray(P, float)
    Tf = none if T is None else flat(T)
    ob, oa1, oa2, oH1, oH2, onu, ovar, ovalid = out
    nis = np.empty(M)
    gated = np.empty(M, np.bool_)
    bad = np.zeros(M if xi is not None else 0, np.bool_)
    # Serial: a chunked prange version of this loop was not faster on 2 threads of the shared
    # 2-core machine (69 against 76 ms at load 1.3; the old per-estimator gate, as well).
    first_bad = _gate_kind(
        k, P.reshape(-1), P.shape[-1], Tf, 0 if T is None else T.shape[1],
        flat(b, np.int64), flat(a1, np.int64), flat(a2, np.int64), flat(H1), none if H2 is None else flat(H2),
        none if Hc is None else flat(Hc), flat(y), none if yh is None else flat(yh),
        np.zeros(k, np.bool_) if angles is None else flat(angles, np.bool_), flat(var), flat(valid, np.bool_),
        none if xi is None else flat(xi), none if xj is None else flat(xj), float(min_range),
        np.inf if threshold is None else float(threshold), threshold is not None, ob, oa1, oa2, oH1.reshape(-1),
        oH2.reshape(-1), onu, ovar, ovalid, nis, gated, bad, shown.reshape(-1))
    if first_bad:
        r = first_bad - 1
        raise np.linalg.LinAlgError(f"the innovation covariance of measurement {r} is singular")
    return nis, gated, bad


@nb.njit(cache=True, error_model="numpy")
def _gather_slots(x, b, a, out):
    for r in range(b.size):
        for c in range(4):
            out[r, c] = x[b[r], a[r], c]


@nb.njit(cache=True, error_model="numpy")
def _all_active(active, b, a):
    for r in range(b.size):
        if not active[b[r], a[r]]:
            return False
    return True


def all_active(active, b, a):
    """``active[b, a].all()`` in one pass (indices already checked in range).

    Parameters
    ----------
    active : numpy.ndarray of bool, shape (B, n)
    b, a : numpy.ndarray of int, shape (M,)

    Returns
    -------
    bool
    """
    return bool(_all_active(np.ascontiguousarray(active, np.bool_), np.ascontiguousarray(b, np.int64),
                            np.ascontiguousarray(a, np.int64)))


def gather_slots(x, b, a, out=None):
    """``x[b, a]``: the states of slots ``a`` of estimators ``b`` (one pass, no index temporaries).

    Parameters
    ----------
    x : numpy.ndarray, shape (B, n, 4)
        Estimates.
    b, a : numpy.ndarray of int, shape (M,)
        Estimator and slot of each row (in range).
    out : numpy.ndarray, shape (M, 4), optional
        C-contiguous array to write (default new).

    Returns
    -------
    numpy.ndarray, shape (M, 4)
        ``out``.
    """
    if out is None:
        out = np.empty((np.size(b), 4))
    _gather_slots(np.ascontiguousarray(x, float), np.ascontiguousarray(b, np.int64), np.ascontiguousarray(a, np.int64),
                  out)
    return out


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
    nis, gated, _ = _gate(P, T, b, a1, a2, H1, H2, None, nu, None, None, var, valid, None, None, 0.0, threshold,
                          out, np.zeros((0, np.shape(nu)[1])))
    return nis, gated


def gate_measurements(P, T, b, a1, a2, H1, H2, y, yh, var, threshold, out, *, angles=None, pair=None,
                      min_range=0.0):
    """:func:`gate_rows` from the measurements and their predictions, in one pass.

    The innovation ``nu = y - y_hat`` (the ``angles`` columns wrapped to (-pi, pi]) and, with
    ``pair``, the check of :mod:`platoon.ekf` (a measurement is dropped if its horizontal
    distance is below ``min_range`` or a Jacobian or prediction is not finite: zero rows and
    innovation, not used) are done in the gate's loop, and the per-estimator counts and NIS
    sums after it, with the numbers of the numpy path.

    Parameters
    ----------
    P, T, b, a1, a2, H1, H2, var, threshold, out
        As in :func:`gate_rows`.
    y, yh : numpy.ndarray, shape (M, k)
        Measurements and their predictions at the estimate (m, Pa or rad).
    angles : numpy.ndarray of bool, shape (k,), optional
        Columns that are angles (rad); default none.
    pair : tuple of numpy.ndarray, optional
        ``(x_i, x_j, H_j)``: the states (M, 4) whose horizontal distance is checked and the
        Jacobian (M, k, 4) checked finite with ``H1`` and ``yh`` (``H_j`` even where ``H2`` is
        None, a landmark's). None: no check.
    min_range : float
        Smallest horizontal distance used (m).

    Returns
    -------
    GatedMeasurements
        Counts over ``B = P.shape[0]`` estimators.

    Raises
    ------
    numpy.linalg.LinAlgError
        If an ``S_i`` is exactly singular.
    """
    M, k = np.shape(y)
    xi, xj, Hc = (None, None, None) if pair is None else pair
    shown = np.empty((M, k))
    nis, gated, bad = _gate(P, T, b, a1, a2, H1, H2, Hc, y, yh, angles, var, np.ones(M, np.bool_), xi, xj,
                            min_range, threshold, out, shown)
    B = P.shape[0]
    used, gated_count, dropped_count = (np.zeros(B, np.intp) for _ in range(3))
    nis_sum = np.zeros(B)
    _gate_counts(np.ascontiguousarray(b, np.int64), nis, gated, out[-1], bad, k, used, nis_sum, gated_count,
                 dropped_count)
    return GatedMeasurements(nis, gated, bad if pair is not None else np.zeros(M, np.bool_), shown, used,
                             gated_count, dropped_count, nis_sum)


def warm_up():
    """Compile (or load from numba's cache) every kernel now, on tiny inputs.

    The first call of each kernel in a process costs its compilation (seconds, once per
    machine) or the load of the cached machine code (about a second); a long run calls this
    in its setup so that the first update is not the slow one.
    """
    _native_library(NATIVE_MIN_ESTIMATORS or 1)  # compiled once per machine, loaded here
    P = np.broadcast_to(np.eye(8), (2, 8, 8)).copy()
    one = np.zeros(1, np.int64)
    gather_slots(np.zeros((2, 2, 4)), one, one)
    all_active(np.ones((2, 2), bool), one, one)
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
                gate_measurements(P, T, one, one, one + 1, Hk, H2, np.ones((1, k)), np.zeros((1, k)), np.ones(k), 9.0,
                                  out, angles=np.ones(k, bool), pair=(np.zeros((1, 4)), np.ones((1, 4)), Hk))
