"""SciPy's LAPACK on one thread when NumPy and SciPy ship separate OpenBLAS copies.

The PyPI wheels of NumPy and SciPy each bundle their own OpenBLAS, each with its own thread
pool. After a call, an OpenBLAS pool's worker threads keep spinning for a while (about 0.1 s)
before they sleep; a two-thread LAPACK call of the other copy made in that window shares the
cores with them. Measured on the 2-core machine of the benchmarks (432 x 432 SPD inverse by
``dpotrf`` + ``dpotri``): 2.9 ms alone with two threads, 5.5 ms right after a NumPy product,
4.1-4.3 ms on one thread in both cases; a whole 108-agent EKF update 10.6 ms alone and 21 ms
right after a NumPy product. The large-matrix LAPACK calls of the estimator
(:func:`platoon.ekf._spd_inverse`) therefore run inside :func:`scipy_lapack_single_thread`,
which limits SciPy's pool to one thread (restored on exit) when the two libraries load
different BLAS files, and does nothing when they share one (e.g. a conda build on a system
OpenBLAS or MKL): then there is one pool and no cross-pool interference.
"""
from __future__ import annotations

import contextlib
from pathlib import Path

__all__ = ["scipy_lapack_single_thread", "separate_pools"]

_STATE: dict = {}


def _scipy_controller():
    """The threadpoolctl controller of SciPy's own BLAS when NumPy's is another file, or None."""
    if "ctl" in _STATE:
        return _STATE["ctl"]
    ctl = None
    try:
        import numpy
        import scipy
        import scipy.linalg.lapack  # noqa: F401 - loads SciPy's BLAS before the scan
        from threadpoolctl import ThreadpoolController
    except ImportError:  # threadpoolctl missing: nothing to limit
        _STATE["ctl"] = None
        return None
    roots = {name: Path(mod.__file__).resolve().parent for name, mod in
             (("numpy", numpy), ("scipy", scipy))}

    def owner(path):
        p = Path(path).resolve()
        for name, root in roots.items():
            # Wheels put the library in <site>/<name>.libs or inside the package.
            if root in p.parents or (root.parent / f"{name}.libs") in p.parents:
                return name
        return None

    blas = [c for c in ThreadpoolController().lib_controllers if c.user_api == "blas"]
    by_owner = {owner(c.filepath): c for c in blas}
    if "scipy" in by_owner and "numpy" in by_owner \
            and by_owner["scipy"].filepath != by_owner["numpy"].filepath:
        ctl = by_owner["scipy"]
    _STATE["ctl"] = ctl
    return ctl


def separate_pools() -> bool:
    """bool: whether NumPy and SciPy run separate OpenBLAS thread pools in this process."""
    return _scipy_controller() is not None


def scipy_lapack_single_thread():
    """Context manager: SciPy's BLAS/LAPACK limited to one thread if the pools are separate.

    Returns
    -------
    contextlib.AbstractContextManager
        The previous thread count is restored on exit. A no-op when NumPy and SciPy share one
        BLAS library or threadpoolctl is not installed.
    """
    ctl = _scipy_controller()
    if ctl is None or ctl.num_threads <= 1:
        return contextlib.nullcontext()
    return _limited(ctl)


@contextlib.contextmanager
def _limited(ctl):
    before = ctl.num_threads
    ctl.set_num_threads(1)
    try:
        yield
    finally:
        ctl.set_num_threads(before)
