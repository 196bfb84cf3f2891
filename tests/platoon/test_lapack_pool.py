"""SciPy's LAPACK on one thread beside NumPy's separate OpenBLAS pool (platoon.lapack_pool)."""
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from platoon import lapack_pool
from platoon.ekf import _eigvalsh, _spd_inverse

threadpoolctl = pytest.importorskip("threadpoolctl")


def _blas_files():
    import numpy
    import scipy
    import scipy.linalg.lapack  # noqa: F401

    out = {}
    for d in threadpoolctl.threadpool_info():
        if d["user_api"] != "blas":
            continue
        p = Path(d["filepath"]).resolve()
        for name, mod in (("numpy", numpy), ("scipy", scipy)):
            root = Path(mod.__file__).resolve().parent
            if root in p.parents or (root.parent / f"{name}.libs") in p.parents:
                out[name] = (str(p), d["num_threads"])
    return out


def test_separate_pools_matches_the_loaded_libraries():
    files = _blas_files()
    expected = "numpy" in files and "scipy" in files and files["numpy"][0] != files["scipy"][0]
    assert lapack_pool.separate_pools() is expected


def test_single_thread_inside_restored_after():
    ctl = lapack_pool._scipy_controller()
    if ctl is None:
        with lapack_pool.scipy_lapack_single_thread():
            pass
        pytest.skip("NumPy and SciPy share one BLAS library here: nothing to limit")
    before = ctl.num_threads
    with lapack_pool.scipy_lapack_single_thread():
        assert ctl.num_threads == 1
        assert _blas_files()["scipy"][1] == 1
    assert ctl.num_threads == before
    with pytest.raises(RuntimeError), lapack_pool.scipy_lapack_single_thread():
        raise RuntimeError("restored on error too")
    assert ctl.num_threads == before


def test_large_inverse_equals_numpy(rng):
    A = rng.normal(size=(2, 60, 90))
    M = A @ A.transpose(0, 2, 1) / 90 + 0.1 * np.eye(60)
    inv, ld = _spd_inverse(M, logdet=True)
    assert_allclose(inv, np.linalg.inv(M), rtol=1e-9, atol=1e-9)
    assert_allclose(ld, np.linalg.slogdet(M)[1], rtol=1e-12, atol=1e-10)
    with pytest.raises(np.linalg.LinAlgError):
        _spd_inverse(-M)


@pytest.mark.parametrize("n, B", [(3, 4), (15, 2)])
def test_eigvalsh_block_diagonal_and_dense(rng, n, B):
    N = 4 * n
    blocks = rng.normal(size=(B, n, 4, 4))
    blocks = blocks @ blocks.transpose(0, 1, 3, 2)
    P = np.zeros((B, N, N))
    for b in range(B):
        for i in range(n):
            P[b, 4 * i:4 * i + 4, 4 * i:4 * i + 4] = blocks[b, i]
    assert_allclose(np.sort(_eigvalsh(P), axis=1), np.linalg.eigvalsh(P), rtol=1e-10, atol=1e-10)
    A = rng.normal(size=(B, N, N))
    D = A + A.transpose(0, 2, 1)  # dense, indefinite
    assert_allclose(np.sort(_eigvalsh(D), axis=1), np.linalg.eigvalsh(D), rtol=1e-10, atol=1e-10)
