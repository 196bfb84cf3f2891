"""Native kernels: C sources shipped with the package, compiled on first use, loaded by ctypes.

One kernel today, ``native/ekf_lanes.c``: the dense factorizations of the small-estimator
information update with the estimators in SIMD lanes (:func:`platoon.kernels.information_update`
uses it for large batches). numba does not vectorize across the lanes of these loops (measured:
its Cholesky of eight 40 x 40 matrices in lanes ran at the speed of eight scalar ones), a C
compiler does.

The library is built with the compiler :func:`analysis.export.find_compiler` finds (``$CC``,
``cc``, ``gcc`` or ``clang``), into ``<cache root>/native/<sha256 of source and flags>/`` under
the generated-function cache root (:func:`analysis.export.cache_root`,
``$PLATOON_CACHE_DIR``): atomically (a temporary file renamed into place), so concurrent
processes (Dask workers) never load a partial file, and once per source and compiler. On x86-64
with GCC the kernel is multiversioned (AVX-512, AVX2 or baseline, chosen at load time), so a cache
shared by different machines stays correct. Without a compiler, or if the build fails, or with
``$PLATOON_NATIVE=0``, :func:`library` returns None (once, with a warning saying why, for a failed
build) and the callers use their numba kernels, which compute the same numbers to rounding.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import subprocess
import tempfile
import threading
import warnings
from pathlib import Path

__all__ = ["library", "SOURCE_DIR", "CFLAGS"]

#: Folder of the C sources.
SOURCE_DIR = Path(__file__).resolve().with_name("native")
#: Compiler flags (-O3: the lane loops are vectorized at -O3).
CFLAGS = ("-O3", "-fPIC", "-shared", "-std=c99")
_SOURCE = "ekf_lanes.c"
_LIB = "libplatoon_native.so"

_LOCK = threading.Lock()
_STATE: dict = {}


def _enabled() -> bool:
    value = os.environ.get("PLATOON_NATIVE", "1").strip()
    if value not in ("0", "1"):
        raise ValueError(f"PLATOON_NATIVE must be 0 or 1, got {value!r}")
    return value == "1"


def _build(compiler: str, folder: Path) -> Path:
    """Compile the sources into ``folder`` (atomically); returns the library's path."""
    lib = folder / _LIB
    if lib.is_file():
        return lib
    folder.mkdir(parents=True, exist_ok=True)
    fd, partial = tempfile.mkstemp(prefix=".tmp-", suffix=".so", dir=folder)
    os.close(fd)
    try:
        cmd = [compiler, *CFLAGS, "-o", partial, str(SOURCE_DIR / _SOURCE), "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed: {(proc.stderr or proc.stdout).strip()[:500]}")
        os.replace(partial, lib)
    finally:
        if os.path.exists(partial):
            os.unlink(partial)
    return lib


def _signatures(lib):
    lp = ctypes.c_void_p
    lib.platoon_lanes_width.restype = ctypes.c_int
    lib.platoon_lanes_width.argtypes = []
    lib.platoon_lanes_stride.restype = ctypes.c_long
    lib.platoon_lanes_stride.argtypes = [ctypes.c_long]
    f = lib.platoon_lanes_update
    f.restype = ctypes.c_int
    f.argtypes = [ctypes.c_long] * 5 + [lp] * 19
    return lib


def _folder(compiler, root):
    """The library's folder under the cache root: keyed by the source, compiler and flags."""
    digest = hashlib.sha256()
    digest.update((SOURCE_DIR / _SOURCE).read_bytes())
    digest.update(" ".join((compiler, *CFLAGS)).encode())
    return Path(root) / "native" / digest.hexdigest()[:16]


def _open(compiler, folder):
    """Load the library of ``folder``, building it first; a damaged file is rebuilt once."""
    path = _build(compiler, folder)
    try:
        return _signatures(ctypes.CDLL(str(path)))
    except (OSError, AttributeError):
        path.unlink(missing_ok=True)  # truncated or foreign: build it again
        return _signatures(ctypes.CDLL(str(_build(compiler, folder))))


def library():
    """The compiled native library, or None (no compiler, build failed, ``PLATOON_NATIVE=0``).

    Returns
    -------
    ctypes.CDLL or None
        With ``platoon_lanes_width()`` and ``platoon_lanes_update(...)`` (see ``native/ekf_lanes.c``)
        typed.

    Raises
    ------
    ValueError
        If ``$PLATOON_NATIVE`` is set to anything but 0 or 1.
    """
    if not _enabled():
        return None
    with _LOCK:
        if "lib" in _STATE:
            return _STATE["lib"]
        from analysis.export import cache_root, find_compiler

        lib = None
        compiler = find_compiler()
        if compiler is not None:
            try:
                lib = _open(compiler, _folder(compiler, cache_root()))
            except (OSError, RuntimeError, subprocess.SubprocessError, AttributeError) as exc:
                warnings.warn(f"the native EKF kernel could not be built ({exc}); using the numba kernels",
                              RuntimeWarning, stacklevel=2)
                lib = None
        _STATE["lib"] = lib
        return lib


def _forget():
    """Forget the loaded library (tests)."""
    with _LOCK:
        _STATE.clear()
