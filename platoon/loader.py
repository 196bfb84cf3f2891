"""The one door through which :mod:`platoon` receives functions generated from the models.

The functions are exported by :mod:`analysis.export` into a content-hashed cache folder (built
on first use if missing). The loader takes the compiled library when the folder has one (batch
wrappers called through :mod:`ctypes` on the NumPy buffers, zero copy) and the serialized
CasADi functions otherwise (mapped over the batch, evaluated through ``Function.buffer`` on the
NumPy buffers), so everything runs on a machine with no C compiler. Before using a folder it
runs the one integrity check, :func:`analysis.export.verify_folder` (key, format, CasADi
version, every function's input/output names and shapes, the sha256 of every file): a damaged
folder (truncated or missing file, manifest that is not valid JSON) is generated again,
atomically and under the export's lock, with a warning; where that is impossible (a read-only
cache) :class:`GeneratedCodeError` says what is wrong and how to fix it. A sound library that
cannot be used (not loadable, wrong ``casadi_real``, other key) is not used: the loader warns
and falls back to the serialized functions (or raises with ``source="compiled"``).

API
---
``load_functions(names=None) -> GeneratedFunctions``: a mapping ``name -> BatchFunction``,
also reachable as attributes (``fns.motion_jacobian``), with ``.key`` (content hash),
``.source`` (``"compiled"`` or ``"serialized"``) and ``.folder``.

``BatchFunction(*args)``: every argument is an array whose *leading* axis is the batch
(shape ``(n, size)``), or a 1-D array of shape ``(size,)`` broadcast over the batch (at least one
argument must be batched, or all are 1-D and n = 1). Returns a tuple with one array per output:
``(n, size)`` for vector outputs, ``(n, rows, cols)`` for matrix outputs (Jacobians).

``BatchFunction.plan(inputs, outputs=None) -> CallPlan``: the fast path of hot loops (the
simulation). The buffers are validated once; ``plan()`` then evaluates on their current content
with no per-call checks or allocations (rows of an input may be strided, e.g. one column block
of a wider array). ``__call__`` keeps validating every call.

This module imports NumPy and CasADi only; :mod:`analysis.export` (standard library and CasADi)
is imported inside :func:`load_functions`. SymPy is never imported.
"""
from __future__ import annotations

import ctypes
import os
import threading
import warnings
from collections import OrderedDict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "BatchFunction",
    "CallPlan",
    "GeneratedFunctions",
    "GeneratedCodeError",
    "CacheInfo",
    "load_functions",
    "cache_info",
    "clear_loaded",
]

_SOURCES = ("auto", "compiled", "serialized")
_MAX_MAPS = 64


class GeneratedCodeError(RuntimeError):
    """A generated folder does not match what this version of the toolkit expects.

    The message is one line naming the folder, what is wrong and the fix; the command line
    prints it without a traceback (``user_facing``) and exits with status 2.
    """

    user_facing = True


class BatchFunction:
    """A generated function evaluated over a batch in one call.

    Parameters
    ----------
    function : casadi.Function
        Function of column-vector inputs (outputs made dense if they are not).
    batch : ctypes function, optional
        The compiled batch wrapper ``<name>_batch(n, in0, s0, ..., out0, ...)`` of
        :mod:`analysis.export`; if given, calls go through it, else through ``function``
        mapped over the batch.

    Attributes
    ----------
    name : str
    input_names, output_names : tuple of str
    input_sizes : tuple of int
    output_shapes : tuple of (int, int)
        ``(rows, cols)`` of each output for one item.
    source : str
        ``"compiled"`` or ``"serialized"``.
    """

    def __init__(self, function: "casadi.Function", *, batch: Callable | None = None):  # noqa: F821
        function = _dense_outputs(function)
        self.function = function
        self.name = function.name()
        self.input_names = tuple(function.name_in())
        self.output_names = tuple(function.name_out())
        self.input_sizes = tuple(function.size1_in(i) for i in range(function.n_in()))
        self.output_shapes = tuple(
            (function.size1_out(i), function.size2_out(i)) for i in range(function.n_out())
        )
        self._batch = batch
        self.source = "compiled" if batch is not None else "serialized"
        self._maps: OrderedDict = OrderedDict()
        self._lock = threading.Lock()

    def __repr__(self):
        ins = ", ".join(f"{n}[{s}]" for n, s in zip(self.input_names, self.input_sizes))
        outs = ", ".join(f"{n}[{r}x{c}]" for n, (r, c) in zip(self.output_names, self.output_shapes))
        return f"<BatchFunction {self.name}({ins}) -> ({outs}), {self.source}>"

    def _prepare(self, args):
        if len(args) != len(self.input_sizes):
            raise TypeError(
                f"{self.name} takes {len(self.input_sizes)} inputs {self.input_names}, "
                f"got {len(args)}"
            )
        arrays = [np.asarray(a, dtype=np.float64) for a in args]
        n = max((a.shape[0] for a in arrays if a.ndim == 2), default=1)
        prepared, broadcast = [], []
        for a, size, name in zip(arrays, self.input_sizes, self.input_names):
            if a.ndim == 1:
                if a.shape[0] != size:
                    raise ValueError(
                        f"{self.name}: input {name} must have shape ({size},) or (n, {size}), "
                        f"got {a.shape}"
                    )
                broadcast.append(True)
            elif a.ndim == 2 and a.shape == (n, size):
                broadcast.append(False)
            else:
                raise ValueError(
                    f"{self.name}: input {name} must have shape ({n}, {size}) or ({size},), "
                    f"got {a.shape}"
                )
            prepared.append(np.ascontiguousarray(a))
        return n, prepared, tuple(broadcast)

    def __call__(self, *args) -> tuple:
        """Evaluate over the batch (shapes as in the module docstring; checked every call).

        Returns
        -------
        tuple of numpy.ndarray
            One per output: ``(n, rows)`` or ``(n, rows, cols)``.
        """
        n, arrays, broadcast = self._prepare(args)
        if n == 0:
            return tuple(np.zeros((0, r) if c == 1 else (0, r, c)) for r, c in self.output_shapes)
        if self._batch is not None:
            return self._call_compiled(n, arrays, broadcast)
        return self._call_serialized(n, arrays, broadcast)

    def _call_compiled(self, n, arrays, broadcast):
        outs = [np.empty((n, r) if c == 1 else (n, r, c)) for r, c in self.output_shapes]
        cargs = [n]
        for a, size, b in zip(arrays, self.input_sizes, broadcast):
            cargs += [a.ctypes.data, 0 if b else size]
        cargs += [o.ctypes.data for o in outs]
        if self._batch(*cargs) != 0:
            raise RuntimeError(f"{self.name}: the compiled function reported an error")
        return tuple(outs)

    def plan(self, inputs: Sequence[np.ndarray],
             outputs: Sequence[np.ndarray] | None = None) -> "CallPlan":
        """A prepared call on fixed buffers, for hot loops (see :class:`CallPlan`).

        Parameters
        ----------
        inputs : sequence of numpy.ndarray
            One per input: float64, shape ``(n, size)`` with a contiguous last axis (rows may be
            strided, e.g. a column block of a wider array), or ``(size,)`` contiguous (broadcast
            over the batch).
        outputs : sequence of numpy.ndarray, optional
            C-contiguous float64 arrays of shape ``(n, rows)`` / ``(n, rows, cols)`` to write
            into; default freshly allocated.

        Returns
        -------
        CallPlan
        """
        return CallPlan(self, inputs, outputs)

    def _mapped(self, n, broadcast):
        key = (n, broadcast)
        with self._lock:
            f = self._maps.get(key)
            if f is not None:
                self._maps.move_to_end(key)
                return f
        reduce_in = [i for i, b in enumerate(broadcast) if b]
        f = self.function.map(f"{self.name}_map{n}", "serial", n, reduce_in, [])
        with self._lock:
            self._maps[key] = f
            while len(self._maps) > _MAX_MAPS:
                self._maps.popitem(last=False)
        return f

    def _call_serialized(self, n, arrays, broadcast):
        buf, evaluate = self._mapped(n, broadcast).buffer()  # a fresh buffer: thread safe
        for i, a in enumerate(arrays):
            buf.set_arg(i, memoryview(a))
        # A mapped output is (rows, cols * n) column-major: item i's column-major block is
        # contiguous, i.e. a C array (n, cols, rows).
        raw = [np.empty((n, r) if c == 1 else (n, c, r)) for r, c in self.output_shapes]
        for k, o in enumerate(raw):
            buf.set_res(k, memoryview(o))
        evaluate()
        return tuple(o if o.ndim == 2 else np.ascontiguousarray(o.transpose(0, 2, 1)) for o in raw)


class CallPlan:
    """A call of a :class:`BatchFunction` bound once to fixed input and output buffers.

    The shapes, dtypes and layouts are validated here, once; :meth:`__call__` then evaluates
    the function on whatever the buffers hold at that time, with no per-call checks or
    allocations (the compiled library is called through cached pointers and strides; the
    serialized functions through one reused ``Function.buffer``). Write the inputs in place
    (``plan.inputs[k][...] = value``) and read ``plan.outputs`` after the call; the buffers
    must stay alive as long as the plan (the plan holds references to them).

    Parameters
    ----------
    function : BatchFunction
    inputs : sequence of numpy.ndarray
        As :meth:`BatchFunction.plan`.
    outputs : sequence of numpy.ndarray, optional
        As :meth:`BatchFunction.plan`.

    Attributes
    ----------
    n : int
        Batch size.
    inputs, outputs : tuple of numpy.ndarray
        The bound buffers (outputs of matrices: ``(n, rows, cols)``).
    """

    __slots__ = ("function", "n", "inputs", "outputs", "_run", "_args", "_copies", "_raw",
                 "_compiled")

    def __init__(self, function: BatchFunction, inputs: Sequence[np.ndarray],
                 outputs: Sequence[np.ndarray] | None = None):
        if not isinstance(function, BatchFunction):
            raise TypeError(f"function must be a BatchFunction, got {type(function).__name__}")
        inputs = tuple(inputs)
        name = function.name
        if len(inputs) != len(function.input_sizes):
            raise TypeError(f"{name} takes {len(function.input_sizes)} inputs {function.input_names}, "
                            f"got {len(inputs)}")
        n = max((a.shape[0] for a in inputs if isinstance(a, np.ndarray) and a.ndim == 2), default=1)
        broadcast = _plan_broadcast(function, inputs, n)
        outputs = _plan_outputs(function, outputs, n)
        self.function, self.n, self.inputs, self.outputs = function, n, inputs, outputs
        self._copies, self._raw = (), ()
        self._compiled = function._batch is not None and n > 0
        if n == 0:
            self._run, self._args = None, ()
        elif self._compiled:
            args = [n]
            for a, b in zip(inputs, broadcast):
                args += [a.ctypes.data, 0 if b else a.strides[0] // 8]
            args += [o.ctypes.data for o in outputs]
            self._run, self._args = function._batch, tuple(args)
        else:
            buf, evaluate = function._mapped(n, tuple(broadcast)).buffer()
            copies = []
            for i, a in enumerate(inputs):
                if not a.flags.c_contiguous:
                    c = np.ascontiguousarray(a)
                    copies.append((a, c))
                    a = c
                buf.set_arg(i, memoryview(a))
            raw = []
            for k, (o, (r, c)) in enumerate(zip(outputs, function.output_shapes)):
                t = o if c == 1 else np.empty((n, c, r))
                if c > 1:
                    raw.append((t, o))
                buf.set_res(k, memoryview(t))
            self._copies, self._raw = tuple(copies), tuple(raw)
            self._args = (buf,)  # keeps the buffer alive
            self._run = evaluate

    def __call__(self) -> tuple:
        """Evaluate on the current content of the input buffers into the output buffers.

        Returns
        -------
        tuple of numpy.ndarray
            :attr:`outputs`.
        """
        if self._compiled:
            if self._run(*self._args):
                raise RuntimeError(f"{self.function.name}: the compiled function reported an error")
            return self.outputs
        if self._run is None:  # empty batch
            return self.outputs
        for a, c in self._copies:
            np.copyto(c, a)
        self._run()
        for t, o in self._raw:
            np.copyto(o, t.transpose(0, 2, 1))
        return self.outputs


def _plan_broadcast(function: BatchFunction, inputs: tuple, n: int) -> list:
    """Which plan inputs are broadcast (1-D); raises for a buffer the plan cannot use."""
    name = function.name
    broadcast = []
    for a, size, iname in zip(inputs, function.input_sizes, function.input_names):
        if not isinstance(a, np.ndarray) or a.dtype != np.float64:
            raise TypeError(f"{name}: input {iname} of a plan must be a float64 numpy array, "
                            f"got {getattr(a, 'dtype', type(a).__name__)}")
        if a.ndim == 1 and a.shape == (size,) and a.flags.c_contiguous:
            broadcast.append(True)
        elif (a.ndim == 2 and a.shape == (n, size)
              and (n == 0 or ((a.strides[1] == 8 or size == 1)
                              and a.strides[0] % 8 == 0 and a.strides[0] >= 0))):
            broadcast.append(False)
        else:
            raise ValueError(f"{name}: input {iname} of a plan must have shape ({n}, {size}) with "
                             f"a contiguous last axis, or ({size},) contiguous; got shape "
                             f"{a.shape}, strides {a.strides}")
    return broadcast


def _plan_outputs(function: BatchFunction, outputs, n: int) -> tuple:
    """The plan's output buffers, allocated or checked."""
    name = function.name
    shapes = [(n, r) if c == 1 else (n, r, c) for r, c in function.output_shapes]
    if outputs is None:
        outputs = [np.empty(sh) for sh in shapes]
    outputs = tuple(outputs)
    if len(outputs) != len(shapes):
        raise TypeError(f"{name} has {len(shapes)} outputs, got {len(outputs)} buffers")
    for o, sh, oname in zip(outputs, shapes, function.output_names):
        if not (isinstance(o, np.ndarray) and o.dtype == np.float64 and o.shape == sh
                and o.flags.c_contiguous):
            raise ValueError(f"{name}: output {oname} of a plan must be a C-contiguous float64 "
                             f"array of shape {sh}, got {getattr(o, 'shape', type(o).__name__)}")
    return outputs


def _dense_outputs(function):
    if all(function.sparsity_out(i).is_dense() for i in range(function.n_out())):
        return function
    import casadi as ca

    syms = function.sx_in() if function.is_a("SXFunction") else function.mx_in()
    return ca.Function(
        function.name(), syms, [ca.densify(o) for o in function.call(syms)],
        function.name_in(), function.name_out(),
    )


class GeneratedFunctions(dict):
    """Mapping of function name to :class:`BatchFunction`, with attribute access.

    Attributes
    ----------
    key : str
        Content hash of the models and generator (64 hex digits).
    source : str
        ``"compiled"`` or ``"serialized"``.
    folder : pathlib.Path or None
        The cache folder the functions were loaded from.
    """

    key = "memory"
    source = "memory"
    folder = None

    def __getattr__(self, name):
        try:
            return self[name]
        except KeyError:
            raise AttributeError(name) from None


@dataclass(frozen=True)
class CacheInfo:
    """Where the generated functions of this installation live.

    Attributes
    ----------
    root : pathlib.Path
        Cache root.
    key : str
        Expected content hash.
    folder : pathlib.Path
        ``<root>/generated/<key[:16]>``.
    exists : bool
        Whether the folder holds a manifest.
    compiled : bool
        Whether its manifest says it holds a compiled library.
    loaded_source : str or None
        ``"compiled"``/``"serialized"`` if this process has loaded the folder, else None.
    """

    root: Path
    key: str
    folder: Path
    exists: bool
    compiled: bool
    loaded_source: str | None


_LOADED: dict = {}
_LOAD_LOCK = threading.Lock()


def cache_info(cache_dir: str | os.PathLike | None = None) -> CacheInfo:
    """Describe the cache folder the loader uses (for tests and ``platoon export``).

    Parameters
    ----------
    cache_dir : path-like, optional
        Cache root; default as :func:`analysis.export.cache_root`.

    Returns
    -------
    CacheInfo
    """
    from analysis import export as ex

    key = ex.compute_key()
    folder = ex.folder_for(key, cache_dir)
    manifest_path = folder / ex.MANIFEST_NAME
    compiled = False
    if manifest_path.is_file():
        try:
            compiled = bool(ex.read_manifest(folder).get("compiled"))
        except ValueError:
            compiled = False
    loaded = [fns.source for (f, _), fns in _LOADED.items() if f == folder]
    return CacheInfo(
        root=ex.cache_root(cache_dir), key=key, folder=folder, exists=manifest_path.is_file(),
        compiled=compiled, loaded_source=loaded[0] if loaded else None,
    )


def clear_loaded() -> None:
    """Forget the functions loaded in this process (the next load reads the folder again)."""
    with _LOAD_LOCK:
        _LOADED.clear()


def load_functions(names: Iterable[str] | str | None = None, *,
                   cache_dir: str | os.PathLike | None = None,
                   source: str = "auto") -> GeneratedFunctions:
    """Load the generated functions.

    Parameters
    ----------
    names : iterable of str, optional
        Which functions; default all (each model of :data:`analysis.models.MODELS` and its
        ``*_jacobian``).
    cache_dir : path-like, optional
        Cache root; default ``$PLATOON_CACHE_DIR``, else the user cache folder.
    source : {"auto", "compiled", "serialized"}
        ``"auto"``: the compiled library if the folder has a sound one, else the serialized
        functions. ``"compiled"``: the library or an error. ``"serialized"``: never the library.

    Returns
    -------
    GeneratedFunctions

    Raises
    ------
    ValueError
        Unknown function name or ``source``.
    GeneratedCodeError
        The folder is damaged and cannot be generated again here, or disagrees with what is
        expected after that (the message names the folder, what differs and the fix).
    """
    if source not in _SOURCES:
        raise ValueError(f"source must be one of {_SOURCES}, got {source!r}")
    from analysis import export as ex

    if names is not None:
        if isinstance(names, str):
            names = [names]
        names = list(names)
        known = set(ex.function_names())
        unknown = [n for n in names if n not in known]
        if unknown:
            raise ValueError(f"unknown generated function(s) {unknown}; expected names among {sorted(known)}")
    key = ex.compute_key()
    folder = ex.folder_for(key, cache_dir)
    with _LOAD_LOCK:
        fns = _LOADED.get((folder, source))
        if fns is None:
            fns = _load_folder(ex, folder, key, source, cache_dir)
            _LOADED[(folder, source)] = fns
    if names is None:
        return fns
    sub = GeneratedFunctions({n: fns[n] for n in names})
    sub.key, sub.source, sub.folder = fns.key, fns.source, fns.folder
    return sub


def _fix(folder) -> str:
    return f"run `platoon export --force` or delete {folder} to rebuild it"


def _sound_manifest(ex, folder: Path, key: str, source: str, cache_dir) -> dict:
    """The manifest of a folder that :func:`analysis.export.verify_folder` finds sound.

    A missing folder is exported; a damaged one (any file whose sha256 differs from the
    manifest's, a missing file, a manifest that is not valid JSON or disagrees with this toolkit)
    is generated again by :func:`analysis.export.export_functions` (atomically, under its lock)
    with a warning saying what was wrong. If that is impossible (a read-only cache), or the
    rebuilt folder is still not sound, :class:`GeneratedCodeError` says what and how to fix it.
    """
    problems = ex.verify_folder(folder, key)
    if problems:
        existed = folder.exists()
        try:
            result = ex.export_functions(cache_dir=cache_dir,
                                         compile=False if source == "serialized" else None)
        except OSError as exc:
            state = f"damaged ({problems[0]})" if existed else "missing"
            raise GeneratedCodeError(
                f"generated folder {folder} is {state} and cannot be rebuilt there "
                f"({exc.strerror or exc}); set PLATOON_CACHE_DIR to a writable folder, or run "
                f"`platoon export --force` where {folder.parent} is writable"
            ) from None
        if result.repaired:
            warnings.warn(f"generated folder {folder} was damaged ({'; '.join(result.repaired)}); "
                          "it was generated again", RuntimeWarning, stacklevel=4)
        problems = ex.verify_folder(folder, key)
        if problems:
            raise GeneratedCodeError(
                f"generated folder {folder} does not match this toolkit: " + "; ".join(problems)
                + f"; {_fix(folder)}"
            )
    return ex.read_manifest(folder)


def _open_library(ex, folder: Path, manifest: dict, key: str):
    """The compiled library, checked, or a string saying why it cannot be used."""
    lib_path = (folder / ex.LIBRARY_NAME).resolve()  # dlopen needs an absolute path
    if not lib_path.is_file():
        return None, f"{lib_path} is missing"
    try:
        lib = ctypes.CDLL(str(lib_path))
        lib.platoon_real_size.restype = ctypes.c_int
        lib.platoon_int_size.restype = ctypes.c_int
        lib.platoon_format_version.restype = ctypes.c_int
        lib.platoon_generated_key.restype = ctypes.c_char_p
        real, integer = lib.platoon_real_size(), lib.platoon_int_size()
        fmt, lib_key = lib.platoon_format_version(), lib.platoon_generated_key().decode()
    except (OSError, AttributeError) as exc:
        return None, f"{lib_path} cannot be loaded ({exc})"
    if real != 8:
        return None, f"{lib_path} was built with sizeof(casadi_real) = {real}, not 8 (double)"
    if integer != ctypes.sizeof(ctypes.c_longlong):
        return None, f"{lib_path} was built with sizeof(casadi_int) = {integer}, not 8"
    if fmt != ex.FORMAT_VERSION or lib_key != key:
        return None, f"{lib_path} was built for format {fmt}, key {lib_key[:16]}..., not this one"
    return lib, None


def _batch_symbol(lib, entry):
    fn = getattr(lib, entry["batch_symbol"])
    argtypes = [ctypes.c_longlong]
    argtypes += [ctypes.c_void_p, ctypes.c_longlong] * len(entry["inputs"])
    argtypes += [ctypes.c_void_p] * len(entry["outputs"])
    fn.argtypes = argtypes
    fn.restype = ctypes.c_int
    return fn


def _load_folder(ex, folder: Path, key: str, source: str, cache_dir) -> GeneratedFunctions:
    import casadi

    manifest = _sound_manifest(ex, folder, key, source, cache_dir)
    lib = None
    if source != "serialized":
        if manifest.get("compiled"):
            lib, why = _open_library(ex, folder, manifest, key)
        else:
            why = f"{folder} holds no compiled library (exported without a C compiler)"
        if lib is None:
            if source == "compiled":
                raise GeneratedCodeError(f"{why}; run `platoon export --compile --force`")
            if manifest.get("compiled"):
                warnings.warn(f"{why}; using the serialized functions", RuntimeWarning, stacklevel=3)
    fns = GeneratedFunctions()
    for entry in manifest["functions"]:
        path = (folder / entry["file"]).resolve()
        try:
            f = casadi.Function.load(str(path))
        except RuntimeError as exc:  # hash-checked above: only a file changed since then
            raise GeneratedCodeError(f"{path} cannot be loaded ({str(exc).strip()[:200]}); "
                                     f"{_fix(folder)}") from None
        fns[entry["name"]] = BatchFunction(f, batch=_batch_symbol(lib, entry) if lib else None)
    fns.key = key
    fns.source = "compiled" if lib is not None else "serialized"
    fns.folder = folder
    fns.manifest = manifest
    return fns
