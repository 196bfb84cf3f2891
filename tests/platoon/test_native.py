"""The native lane kernel of the small-estimator update (platoon.native, native/ekf_lanes.c).

Held to the numba kernel (its fallback), to the closed form of the update and to the
batch-independence the sharded runs rely on; the build's failure modes give one warning and
the numba kernel.
"""
import shutil

import numpy as np
import pytest
from numpy.testing import assert_allclose

from platoon import kernels, native

pytestmark = pytest.mark.skipif(native.library() is None, reason="no C compiler: the numba kernel only")


def _spd(rng, B, N):
    A = rng.normal(size=(B, N, N))
    return A @ A.transpose(0, 2, 1) / N + np.eye(N)


def _case(rng, B, n, m):
    N = 4 * n
    P = _spd(rng, B, N)
    active = np.ones((B, n), bool)
    active[::3, -1] = False  # left out (unit, uncorrelated): smaller groups
    for e in range(0, B, 3):
        P[e, 4 * (n - 1):, :] = P[e, :, 4 * (n - 1):] = 0.0
        P[e, 4 * (n - 1):, 4 * (n - 1):] = np.eye(4)
    if B > 1:
        active[1, 0] = False  # inactive but correlated: kept
    b = rng.integers(0, B, m)
    a1 = rng.integers(0, n, m)
    a2 = (a1 + rng.integers(0, 2, m)) % n
    left_out = (b % 3 == 0) & ((a1 == n - 1) | (a2 == n - 1))  # rows never touch a left-out slot
    a1[left_out] = a2[left_out] = 0
    H1, H2 = rng.normal(size=(m, 4)), rng.normal(size=(m, 4))
    H2[a2 == a1] = 0.0
    nu, var = rng.normal(size=m), rng.uniform(0.5, 2.0, m)
    valid = rng.uniform(size=m) > 0.1
    return P, active, (b, a1, a2, H1, H2, nu, var, valid)


def _numba(monkeypatch, P, active, rows):
    with monkeypatch.context() as mp:
        mp.setattr(kernels, "NATIVE_MIN_ESTIMATORS", None)
        return kernels.information_update(P, active, *rows)


@pytest.mark.parametrize("B, n", [(1, 2), (7, 3), (37, 10), (20, 16)])
def test_native_equals_numba_kernel(rng, monkeypatch, B, n):
    # Groups of 8 sorted by size, a partial last group, 8 to 64 states, left-out slots.
    P, active, rows = _case(rng, B, n, 30 * B)
    got = kernels.information_update(P, active, *rows)
    want = _numba(monkeypatch, P, active, rows)
    for g, w in zip(got, want):
        assert_allclose(g, w, rtol=1e-10, atol=1e-12)
    Pn = got[0]
    np.testing.assert_array_equal(Pn, Pn.transpose(0, 2, 1))
    # left-out slots come back as the unit block, uncorrelated
    e, s = 0, n - 1
    assert_allclose(Pn[e, 4 * s:, 4 * s:], np.eye(4), rtol=0, atol=0)
    assert not Pn[e, 4 * s:, :4 * s].any()


def test_native_against_closed_form(rng):
    from tests.platoon.test_kernels import assert_closed_form

    P, active, rows = _case(rng, 11, 3, 120)
    assert_closed_form(P, rows, kernels.information_update(P, active, *rows))


def test_an_estimator_does_not_depend_on_its_group(rng):
    # Bit for bit: alone, in a group padded to a larger member, in another lane.
    P, active, rows = _case(rng, 24, 4, 600)
    b = rows[0]
    full = kernels.information_update(P, active, *rows)
    for lo, hi in ((3, 4), (0, 9), (5, 24)):
        keep = (b >= lo) & (b < hi)
        sub = [rows[0][keep] - lo] + [r[keep] for r in rows[1:]]
        part = kernels.information_update(P[lo:hi], active[lo:hi], *sub)
        for f, p in zip(full, part):
            np.testing.assert_array_equal(f[lo:hi], p)


def test_threads_give_the_same_numbers(rng, monkeypatch):
    P, active, rows = _case(rng, 200, 5, 4000)
    monkeypatch.setenv("PLATOON_KERNEL_THREADS", "1")
    one = kernels.information_update(P, active, *rows)
    monkeypatch.setenv("PLATOON_KERNEL_THREADS", "2")
    two = kernels.information_update(P, active, *rows)
    for x, y in zip(one, two):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("where, what", [(5, "P of estimator 5"), (12, "estimator 12")])
def test_not_positive_definite_raises(rng, where, what):
    P, active, rows = _case(rng, 16, 3, 200)
    rows = list(rows)
    if what.startswith("P"):
        P[where, 5, 5] = -1.0
    else:
        P[where] = np.eye(P.shape[1])
        active[where] = True
        rows[0] = np.append(rows[0], where)
        for k, v in ((1, 0), (2, 0), (3, np.ones((1, 4))), (4, np.zeros((1, 4))), (5, 1.0), (6, -0.5),
                     (7, True)):
            rows[k] = np.concatenate([rows[k], np.atleast_1d(v) if np.ndim(v) < 2 else v])
    with pytest.raises(np.linalg.LinAlgError, match=what):
        kernels.information_update(P, active, *rows)
    P[where, 5, 5] = np.nan
    with pytest.raises(np.linalg.LinAlgError):
        kernels.information_update(P, active, *rows)


def test_disabled_by_environment(monkeypatch):
    monkeypatch.setenv("PLATOON_NATIVE", "0")
    assert native.library() is None
    monkeypatch.setenv("PLATOON_NATIVE", "yes")
    with pytest.raises(ValueError, match="PLATOON_NATIVE must be 0 or 1, got 'yes'"):
        native.library()


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PLATOON_CACHE_DIR", str(tmp_path))
    native._forget()
    yield tmp_path
    native._forget()


def test_no_compiler_gives_none(fresh_cache, monkeypatch):
    import analysis.export as ex

    monkeypatch.setattr(ex, "find_compiler", lambda: None)
    assert native.library() is None
    assert not (fresh_cache / "native").exists()


def test_failing_compiler_warns_once_and_falls_back(fresh_cache, monkeypatch, rng):
    import analysis.export as ex

    monkeypatch.setattr(ex, "find_compiler", lambda: shutil.which("false"))
    with pytest.warns(RuntimeWarning, match="native EKF kernel could not be built"):
        assert native.library() is None
    assert native.library() is None  # remembered: no second build, no second warning
    P, active, rows = _case(rng, 9, 2, 50)
    got = kernels.information_update(P, active, *rows)  # the numba kernel
    assert np.isfinite(got[0]).all()


def test_damaged_library_is_rebuilt(fresh_cache):
    from analysis.export import find_compiler

    folder = native._folder(find_compiler(), fresh_cache)
    folder.mkdir(parents=True)
    path = folder / "libplatoon_native.so"
    path.write_bytes(b"not a shared object")  # e.g. a build killed half-way by hand
    assert native.library() is not None
    assert path.stat().st_size > 1000


def test_unusable_cache_falls_back_with_a_warning(tmp_path, monkeypatch):
    blocker = tmp_path / "cache"
    blocker.write_text("a file where the cache folder should be")
    monkeypatch.setenv("PLATOON_CACHE_DIR", str(blocker))
    native._forget()
    try:
        with pytest.warns(RuntimeWarning, match="could not be built"):
            assert native.library() is None
    finally:
        native._forget()


def test_the_prior_buffer_is_recycled_only_when_unreferenced(rng):
    # The update writes into the memory of the covariance two updates back when nothing else
    # holds it; an array the caller keeps is never written.
    from platoon.deferred import DeferredEKF
    from tests.platoon.test_kernels import FNS, P0, Q, _measurements, _scene

    x, active = _scene(rng, 12, 5)
    # The fleet's filter: its covariance is propagated in place between updates, so the
    # updates alternate between two buffers.
    f = DeferredEKF(x, np.broadcast_to(P0, (12, 5, 4, 4)), **Q, active=active, functions=FNS, kind="invariant",
                    form="information")
    addresses = []
    for _ in range(4):
        f.predict(np.tile([30.0, 0.0], (12, 5, 1)), 0.1, 1)
        f.update(_measurements(rng, f.x, active, bad_gps=False))
        addresses.append(f._P.ctypes.data)
    assert addresses[2] == addresses[0] and addresses[3] == addresses[1] != addresses[0]
    kept, copies = [], []
    for _ in range(3):
        f.predict(np.tile([30.0, 0.0], (12, 5, 1)), 0.1, 1)
        f.update(_measurements(rng, f.x, active, bad_gps=False))
        kept.append(f.P)
        copies.append(f.P.copy())
    for k, c in zip(kept, copies):
        np.testing.assert_array_equal(k, c)
    assert len({k.ctypes.data for k in kept}) == 3


def test_large_filters_run_in_numba_and_bad_shapes_are_refused(rng, monkeypatch):
    # 72 states: beyond the native kernel's index table, the numba kernel gives the numbers.
    P, active, rows = _case(rng, 9, 18, 300)
    got = kernels.information_update(P, active, *rows)
    want = _numba(monkeypatch, P, active, rows)
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, w)
    with pytest.raises(ValueError, match=r"a1 must index 0 .. 17, got values from"):
        kernels.information_update(P, active, rows[0], rows[1] + 18, *rows[2:])
    with pytest.raises(ValueError, match=r"b must index 0 .. 8"):
        kernels.information_update(P, active, rows[0] - 1, *rows[1:])
    with pytest.raises(ValueError, match=r"active \(B, n\)"):
        kernels.information_update(P, active[:, 1:], *rows)
    with pytest.raises(ValueError, match="out must be a C-contiguous float64 array"):
        kernels.information_update(P, active, *rows, out=np.empty((9, 72, 71)))
