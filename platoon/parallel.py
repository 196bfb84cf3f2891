"""The generated functions of a large fleet evaluated on every core, rows split between threads.

A compiled batch wrapper (:mod:`platoon.loader`) is called through :mod:`ctypes`, which
releases the GIL, and evaluates row after row with stack-allocated work space: two threads
evaluating two halves of the rows run at once and write the very numbers one call writes (each
row's arithmetic does not depend on the others). :class:`SplitPlan` is a
:class:`platoon.loader.CallPlan` over fixed buffers whose rows are cut into :func:`threads`
parts, the first evaluated by the calling thread, the others by a shared pool;
:func:`for_row_parts` does the same for any row-wise work that releases the GIL (the compiled
kernels of :mod:`platoon.fleet_kernels`, NumPy's ufuncs on large arrays).

Threads: ``PLATOON_THREADS`` (environment, an integer >= 1), default 1 (no splitting). On the
shared 2-core machine of the measurements the other jobs kept both cores busy and two threads
were 10-20 % slower in ``predict`` at 10^5 agents (``docs/scale-profile.md``); on a machine
with a core really free, ``PLATOON_THREADS=2`` runs the generated functions on both. Batches
of fewer than :data:`MIN_ROWS` rows, and the serialized (uncompiled) functions, are evaluated
in one call. The numbers never depend on the threads.
"""
from __future__ import annotations

import functools
import os
import threading

import numpy as np

__all__ = ["SplitPlan", "for_row_parts", "threads", "cores", "close_dask", "MIN_ROWS"]

#: Batches of fewer rows are evaluated in one call (a thread hand-off costs tens of us).
MIN_ROWS = 2048

_POOL = None
_LOCK = threading.Lock()


def _forget_pool():
    # A forked child inherits the pool object but not its threads: it makes its own.
    global _POOL, _LOCK
    _POOL, _LOCK = None, threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool)


def cores() -> int:
    """Number of cores this process may run on (its CPU affinity; ``os.cpu_count()`` elsewhere).

    Returns
    -------
    int
    """
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def env_threads(name: str, default: int = 1) -> int:
    """A thread count from the environment variable ``name``: an integer >= 1, else ``default``.

    Parameters
    ----------
    name : str
        ``"PLATOON_THREADS"`` or ``"PLATOON_KERNEL_THREADS"``.
    default : int
        The count when the variable is not set (or empty).

    Returns
    -------
    int

    Raises
    ------
    ValueError
        If the variable is set to anything but an integer >= 1 (one line).
    """
    value = os.environ.get(name, "")
    if not value.strip():
        return default
    try:
        k = int(value)
    except ValueError:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}") from None
    if k < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return k


def threads() -> int:
    """Threads the generated functions of a large batch are split over.

    Returns
    -------
    int
        ``PLATOON_THREADS`` if set (an integer >= 1), else 1.
    """
    return env_threads("PLATOON_THREADS")


def check_thread_environment() -> None:
    """Refuse a bad ``PLATOON_THREADS``, ``PLATOON_KERNEL_THREADS`` or ``PLATOON_NATIVE`` early.

    Called before any work starts.

    Raises
    ------
    ValueError
        From :func:`env_threads`, or ``PLATOON_NATIVE`` not 0 or 1.
    """
    for name in ("PLATOON_THREADS", "PLATOON_KERNEL_THREADS"):
        env_threads(name)
    from platoon.native import _enabled

    _enabled()


def _quiet_worker_logs():
    """On a worker: its shutdown messages off (run just before the cluster closes)."""
    import logging

    for name in ("distributed.worker", "distributed.core", "distributed.nanny", "distributed.comm"):
        logging.getLogger(name).setLevel(logging.CRITICAL)


def close_dask(client, cluster=None) -> None:
    """Close a Dask ``client`` and, when given, the local ``cluster`` started for it.

    The local workers' shutdown logging is turned off first: a heartbeat in flight while the
    scheduler closes otherwise prints an ERROR with a traceback after a run that succeeded.
    The workers of a scheduler the user runs (``cluster`` is None) are left as they are.

    Parameters
    ----------
    client : distributed.Client
    cluster : distributed.LocalCluster, optional
    """
    if cluster is not None:
        try:
            client.run(_quiet_worker_logs)
        except Exception:  # noqa: BLE001 - a worker already gone: nothing to quiet
            pass
    client.close()
    if cluster is not None:
        cluster.close()


def _pool(k):
    global _POOL
    with _LOCK:
        if _POOL is None or _POOL._max_workers < k:
            from concurrent.futures import ThreadPoolExecutor

            _POOL = ThreadPoolExecutor(max_workers=k, thread_name_prefix="platoon-rows")
        return _POOL


def _parts(n, k=None):
    """Row bounds ``[(lo, hi), ...]`` of ``n`` rows in at most ``k`` parts.

    Default ``k`` :func:`threads`; parts of at least ``MIN_ROWS // 2`` rows; one part below
    :data:`MIN_ROWS`.
    """
    k = threads() if k is None else int(k)
    return list(_bounds(int(n), k, MIN_ROWS))


@functools.lru_cache(maxsize=256)
def _bounds(n, k, min_rows):
    # Cached: called on every kernel pass of every estimator block (np.linspace costs tens of us).
    if n < min_rows:
        k = 1
    k = max(1, min(k, n // max(1, min_rows // 2)))
    edges = np.linspace(0, n, k + 1).round().astype(int)
    return tuple(zip(edges[:-1].tolist(), edges[1:].tolist()))


def for_row_parts(n: int, work) -> None:
    """Call ``work(lo, hi)`` on parts of ``range(n)``, in parallel threads (module docstring).

    ``work`` must release the GIL to gain anything (compiled ``nogil`` kernels, NumPy ufuncs
    on large arrays) and must write only rows ``lo:hi`` of its outputs.

    Parameters
    ----------
    n : int
        Number of rows.
    work : callable
        ``work(lo, hi)``.
    """
    parts = _parts(n)
    if len(parts) == 1:
        work(0, n)
        return
    pool = _pool(len(parts) - 1)
    futures = [pool.submit(work, lo, hi) for lo, hi in parts[1:]]
    try:
        work(*parts[0])
    finally:
        for f in futures:
            f.result()


class SplitPlan:
    """A call plan whose rows are evaluated in parts by several threads (module docstring).

    Parameters
    ----------
    function : platoon.loader.BatchFunction
    inputs : sequence of numpy.ndarray
        As :meth:`platoon.loader.BatchFunction.plan`: ``(n, size)`` (rows may be strided) or
        ``(size,)`` broadcast.
    outputs : sequence of numpy.ndarray, optional
        C-contiguous ``(n, rows)`` / ``(n, rows, cols)`` buffers; default allocated.
    parts : int, optional
        Number of parts (default :func:`threads`; 1 for small or serialized batches).

    Attributes
    ----------
    n : int
        Batch size.
    inputs, outputs : tuple of numpy.ndarray
        The bound buffers, as :class:`platoon.loader.CallPlan`.
    """

    def __init__(self, function, inputs, outputs=None, parts=None):
        from platoon.loader import CallPlan

        whole = CallPlan(function, inputs, outputs)  # validates the buffers, allocates outputs
        self.n, self.inputs, self.outputs = whole.n, whole.inputs, whole.outputs
        parts = _parts(self.n, parts) if function.source == "compiled" else [(0, self.n)]
        if len(parts) == 1:
            self._plans = (whole,)
            return
        self._plans = tuple(
            CallPlan(function, [a[lo:hi] if a.ndim == 2 else a for a in self.inputs],
                     [o[lo:hi] for o in self.outputs])
            for lo, hi in parts
        )
        self._pool = _pool(len(parts) - 1)

    @property
    def parts(self) -> int:
        """Number of parts the rows are evaluated in."""
        return len(self._plans)

    def __call__(self) -> tuple:
        """Evaluate every part on the current content of the input buffers.

        Returns
        -------
        tuple of numpy.ndarray
            :attr:`outputs`.
        """
        plans = self._plans
        if len(plans) == 1:
            plans[0]()
            return self.outputs
        futures = [self._pool.submit(p) for p in plans[1:]]
        try:
            plans[0]()
        finally:
            for f in futures:
                f.result()  # re-raises a part's error
        return self.outputs
