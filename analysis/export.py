"""Export of the functions generated from :mod:`analysis.models` (serialized, C, compiled).

Every number the simulation computes from a model comes from a function generated here from the
single symbolic definition: each model of :data:`analysis.models.MODELS` (the relative-frame
dynamics, Eq. 14-15; the inertial motion model, Eq. 4; the GPS, altimeter and radar models,
Eq. 5-7; the guidance law, Algorithm 1 lines 10-21) and its ``<name>_jacobian``.

What one export writes, into one folder named by a content hash (the *key*)::

    <name>.casadi            Function.save of each function (SX, dense outputs; never an external)
    platoon_generated.c/.h   CasADi C sources of all functions (casadi_real = double)
    platoon_batch.c          batch wrappers <name>_batch(n, in0, stride0, ..., out0, ...)
    libplatoon_generated.so  the compiled library, when a C compiler is found
    manifest.json            functions, input/output names and shapes, CasADi version, key,
                             compiled or not, sha256 of every file

The key is the sha256 of a format version, the CasADi version and the bytes of
``analysis/models.py`` and of this file (the generator): an unchanged model reuses its folder,
any edit gets a new one, so stale code is never reused. The folder lives under the cache root
(:func:`cache_root`: ``PLATOON_CACHE_DIR``, else ``$XDG_CACHE_HOME/platoon-toolkit``, else
``~/.cache/platoon-toolkit``), at ``<root>/generated/<key[:16]>``; it is written in a temporary
sibling folder and renamed into place, so a reader never sees a half-written folder. A folder
is reused only after :func:`verify_folder` (the one integrity check, also run by the loader) has
found every file's sha256 equal to its manifest's; a damaged folder (truncated or missing file,
manifest that is not valid JSON) is generated again and swapped in. Generation, repair and the
addition of a library run under a per-key lock file (``<root>/locks/<key[:16]>.lock``), so of
concurrent processes one rebuilds and the others then find the folder sound.

Traps this module avoids (and the tests check):

* ``casadi.external`` resolves a bare library name through the dynamic loader's search path, not
  the working directory: :func:`load_external` always passes an absolute path.
* ``Function.save`` of an external stores only the library's path: the serialized files are
  the SX functions themselves, so they work without the library, on any machine.
* C code generated with ``casadi_real=float`` computes in single precision and is silently
  wrong when called with doubles: :func:`export_functions` accepts only ``double`` and the
  library reports ``sizeof(casadi_real)`` (``platoon_real_size``) for the loader to check.

This module imports only the standard library, NumPy-free, and CasADi lazily: it never imports
SymPy, so :mod:`platoon.loader` can use it.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import types
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from analysis.files import check_output_dir, copy_atomic, sha256_file, write_json_atomic

__all__ = [
    "FORMAT_VERSION",
    "LIBRARY_NAME",
    "MANIFEST_NAME",
    "C_SOURCE",
    "C_HEADER",
    "BATCH_SOURCE",
    "ExportResult",
    "function_names",
    "expected_signatures",
    "compute_key",
    "cache_root",
    "folder_for",
    "build_functions",
    "find_compiler",
    "export_functions",
    "compile_library",
    "read_manifest",
    "verify_folder",
    "OUT_PATTERNS",
    "load_external",
]

#: Version of the folder layout and of the batch-wrapper ABI; part of the key.
FORMAT_VERSION = 1
LIBRARY_NAME = "libplatoon_generated.so"
MANIFEST_NAME = "manifest.json"
C_SOURCE = "platoon_generated.c"
C_HEADER = "platoon_generated.h"
BATCH_SOURCE = "platoon_batch.c"
#: Compiler flags; -O2 is enough for these straight-line functions (about 1 s for all of them).
CFLAGS = ("-O2", "-fPIC", "-shared", "-std=c99")
_HASHED_SOURCES = ("models.py", "export.py")
_TMP_PREFIX = ".tmp-"
#: Glob patterns of what an export copies into ``out`` (an earlier export there is replaced).
OUT_PATTERNS = ("*.casadi", C_SOURCE, C_HEADER, BATCH_SOURCE, LIBRARY_NAME, MANIFEST_NAME)


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_functions` produced or reused.

    Attributes
    ----------
    folder : pathlib.Path
        Absolute path of the content-hashed cache folder.
    key : str
        Content hash (64 hex digits).
    manifest : dict
        The folder's ``manifest.json``.
    created : bool
        True if this call generated the folder, False if it reused a valid one.
    out : pathlib.Path or None
        The copy written for ``out``, if any.
    repaired : tuple of str
        What was wrong with the folder this call found and generated again (empty if it was
        sound or absent).
    """

    folder: Path
    key: str
    manifest: dict
    created: bool
    out: Path | None = None
    repaired: tuple = ()

    @property
    def compiled(self) -> bool:
        """Whether the folder holds a compiled library."""
        return bool(self.manifest.get("compiled"))


def function_names() -> tuple:
    """Names of every exported function: each model and its ``<name>_jacobian``.

    Returns
    -------
    tuple of str
    """
    from analysis.models import MODELS

    names = []
    for name in MODELS:
        names += [name, name + "_jacobian"]
    return tuple(names)


def expected_signatures(models: types.ModuleType | None = None) -> dict:
    """Input and output names and shapes of every exported function, from the model table.

    Derived from :data:`analysis.models.MODELS` without building anything (the Jacobian of the
    first output with respect to each input of ``ModelDef.jacobian_inputs()``, as
    :func:`analysis.models.build_casadi` does; :func:`build_functions` checks the two agree).

    Parameters
    ----------
    models : module, optional
        Default :mod:`analysis.models` (what the running code expects).

    Returns
    -------
    dict
        ``name -> {"inputs": [[name, [rows, cols]], ...], "outputs": [...]}``.
    """
    if models is None:
        from analysis import models
    sig = {}
    for name, m in models.MODELS.items():
        inputs = [[n, [s, 1]] for n, s in m.inputs]
        sig[name] = {"inputs": inputs, "outputs": [[n, [s, 1]] for n, s in m.outputs]}
        out0, size0 = m.outputs[0]
        jac = [[f"d{out0}_d{m.inputs[i][0]}", [size0, m.inputs[i][1]]] for i in m.jacobian_inputs()]
        sig[name + "_jacobian"] = {"inputs": inputs, "outputs": jac}
    return sig


def compute_key(sources: Iterable[str | os.PathLike] | None = None,
                casadi_version: str | None = None) -> str:
    """Content hash of the generated functions.

    Parameters
    ----------
    sources : sequence of path-like, optional
        Files whose bytes define the functions; default ``analysis/models.py`` and
        ``analysis/export.py`` beside this module.
    casadi_version : str, optional
        Default the installed ``casadi.__version__``.

    Returns
    -------
    str
        sha256 hex digest (64 characters) of the format version, the CasADi version and the
        sources' names and bytes.
    """
    if sources is None:
        sources = _default_sources()
    return _key_of({Path(p).name: Path(p).read_bytes() for p in sources}, casadi_version)


def _default_sources() -> list:
    here = Path(__file__).resolve().parent
    return [here / s for s in _HASHED_SOURCES]


def _key_of(contents: dict, casadi_version: str | None = None) -> str:
    if casadi_version is None:
        import casadi

        casadi_version = casadi.__version__
    h = hashlib.sha256()
    h.update(f"platoon-generated format {FORMAT_VERSION}\ncasadi {casadi_version}\n".encode())
    for name, data in contents.items():
        h.update(f"{name} {len(data)}\n".encode())
        h.update(data)
    return h.hexdigest()


def _models_from_bytes(data: bytes, filename: str):
    """A private module executed from exactly the bytes that were hashed into the key.

    Generating from the already-imported :mod:`analysis.models` would put the code of the
    module as it was at import time into a folder named after the file as it is now, if the
    file was edited in between; executing the hashed bytes rules that stale code out.
    """
    name = "analysis._models_for_export"
    module = types.ModuleType(name)
    module.__file__ = filename
    sys.modules[name] = module  # dataclasses looks the module up while the body runs
    try:
        exec(compile(data, filename, "exec"), module.__dict__)
    finally:
        sys.modules.pop(name, None)
    return module


def cache_root(cache_dir: str | os.PathLike | None = None) -> Path:
    """Root of the cache of generated functions.

    Parameters
    ----------
    cache_dir : path-like, optional
        Explicit root; default ``$PLATOON_CACHE_DIR``, else ``$XDG_CACHE_HOME/platoon-toolkit``,
        else ``~/.cache/platoon-toolkit``.

    Returns
    -------
    pathlib.Path
        Absolute path (resolved against the current directory once, here, so that later
        changes of directory do not matter).
    """
    if cache_dir is None:
        cache_dir = os.environ.get("PLATOON_CACHE_DIR") or None
    if cache_dir is None:
        xdg = os.environ.get("XDG_CACHE_HOME")
        base = Path(xdg) if xdg else Path.home() / ".cache"
        cache_dir = base / "platoon-toolkit"
    if not isinstance(cache_dir, (str, os.PathLike)):
        raise TypeError(f"cache_dir must be a path, got {type(cache_dir).__name__}")
    return Path(cache_dir).expanduser().resolve()


def folder_for(key: str, cache_dir: str | os.PathLike | None = None) -> Path:
    """Cache folder of a key.

    Parameters
    ----------
    key : str
        Content hash from :func:`compute_key` (64 hex digits).
    cache_dir : path-like, optional
        Cache root; default as :func:`cache_root`.

    Returns
    -------
    pathlib.Path
        ``<root>/generated/<key[:16]>``, absolute.
    """
    return cache_root(cache_dir) / "generated" / key[:16]


def build_functions(models: types.ModuleType | None = None) -> dict:
    """Build every exported function in memory, with dense outputs.

    Parameters
    ----------
    models : module, optional
        The models module to build from (a module with ``MODELS`` and ``build_casadi``);
        default :mod:`analysis.models`. :func:`export_functions` passes the module executed
        from the bytes it hashed.

    Returns
    -------
    dict
        ``name -> casadi.Function`` (SX), in :func:`function_names` order. Outputs are dense
        (structural zeros of the Jacobians made explicit) so that every consumer (the batch
        wrappers, the mapped serialized functions, a user's ``Function.load``) sees full
        column-major matrices.
    """
    import casadi as ca

    if models is None:
        from analysis import models
    expected = expected_signatures(models)
    out = {}
    for name in models.MODELS:
        for jac in (False, True):
            f = models.build_casadi(name, jacobian=jac)
            syms = f.sx_in()
            dense = ca.Function(
                f.name(), syms, [ca.densify(o) for o in f.call(syms)], f.name_in(), f.name_out()
            )
            sig = _signature(dense)
            if sig != expected[dense.name()]:
                raise RuntimeError(
                    f"analysis.export.expected_signatures() disagrees with build_casadi for "
                    f"{dense.name()}: {expected[dense.name()]} vs {sig}"
                )
            out[dense.name()] = dense
    return out


def _signature(f) -> dict:
    return {
        "inputs": [[f.name_in(i), [f.size1_in(i), f.size2_in(i)]] for i in range(f.n_in())],
        "outputs": [[f.name_out(i), [f.size1_out(i), f.size2_out(i)]] for i in range(f.n_out())],
    }


def find_compiler() -> str | None:
    """The C compiler to use: ``$CC`` if set and found, else ``cc``, ``gcc`` or ``clang`` on PATH.

    Returns
    -------
    str or None
        Absolute path of the compiler, or None if there is none.
    """
    candidates = [os.environ["CC"]] if os.environ.get("CC") else []
    candidates += ["cc", "gcc", "clang"]
    for c in candidates:
        found = shutil.which(c)
        if found:
            return found
    return None


# ---------------------------------------------------------------------------------------------
# C sources
# ---------------------------------------------------------------------------------------------


def _batch_wrapper(name: str, sig: dict) -> str:
    ins, outs = sig["inputs"], sig["outputs"]
    params = ["casadi_int n"]
    params += [f"const casadi_real* in{k}, casadi_int s{k}" for k in range(len(ins))]
    params += [f"casadi_real* out{k}" for k in range(len(outs))]
    lines = [
        f"/* {name} over a batch: input k of item i at in_k + i*s_k (s_k = size, or 0 to",
        "   broadcast), output k of item i dense and row-major at out_k + i*rows*cols. */",
        f"int {name}_batch({', '.join(params)}) {{",
        "  casadi_int i;",
        f"  const casadi_real* arg[{name}_SZ_ARG + 1];",
        f"  casadi_real* res[{name}_SZ_RES + 1];",
        f"  casadi_int iw[{name}_SZ_IW + 1];",
        f"  casadi_real w[{name}_SZ_W + 1];",
    ]
    for k, (_, (r, c)) in enumerate(outs):
        if c > 1:
            lines.append(f"  casadi_real t{k}[{r * c}];")
    lines += [f"  int flag = 0, mem = {name}_checkout();", "  for (i = 0; i < n; ++i) {"]
    lines += [f"    arg[{k}] = in{k} + i * s{k};" for k in range(len(ins))]
    for k, (_, (r, c)) in enumerate(outs):
        lines.append(f"    res[{k}] = " + (f"out{k} + i * {r};" if c == 1 else f"t{k};"))
    lines += [f"    if ({name}(arg, res, iw, w, mem)) {{ flag = 1; break; }}"]
    for k, (_, (r, c)) in enumerate(outs):
        if c > 1:  # CasADi writes column-major; the batch layout is row-major per item
            lines += [
                "    {",
                "      casadi_int r, c;",
                f"      casadi_real* o = out{k} + i * {r * c};",
                f"      for (r = 0; r < {r}; ++r) for (c = 0; c < {c}; ++c)",
                f"        o[r * {c} + c] = t{k}[c * {r} + r];",
                "    }",
            ]
    lines += ["  }", f"  {name}_release(mem);", "  return flag;", "}", ""]
    return "\n".join(lines)


def _write_c_sources(functions: dict, folder: Path, key: str, casadi_real: str = "double"):
    # casadi_real is a parameter only so that a test can demonstrate the float trap; the public
    # export_functions accepts "double" alone.
    import casadi as ca

    cg = ca.CodeGenerator(
        C_SOURCE, {"with_header": True, "casadi_real": casadi_real, "casadi_int": "long long int"}
    )
    for f in functions.values():
        cg.add(f)
    # generate(prefix) writes <prefix><name>: the folder, never the working directory.
    cg.generate(str(folder) + os.sep)
    parts = [
        f"/* Batch wrappers of the platoon-toolkit generated functions (format {FORMAT_VERSION}).",
        f"   Key {key}. Generated by analysis/export.py; do not edit. */",
        "#include <stddef.h>",
        f'#include "{C_HEADER}"',
        "",
        "/* The loader checks these before trusting the library (casadi_real must be double). */",
        "int platoon_real_size(void) { return (int) sizeof(casadi_real); }",
        "int platoon_int_size(void) { return (int) sizeof(casadi_int); }",
        f"int platoon_format_version(void) {{ return {FORMAT_VERSION}; }}",
        f'const char* platoon_generated_key(void) {{ return "{key}"; }}',
        "",
    ]
    for name, f in functions.items():
        parts.append(_batch_wrapper(name, _signature(f)))
    (folder / BATCH_SOURCE).write_text("\n".join(parts))


def compile_library(folder: str | os.PathLike, compiler: str | None = None, *,
                    extra_flags: Sequence[str] = ()) -> tuple:
    """Compile the C sources of a folder into its shared library.

    Parameters
    ----------
    folder : path-like
        Folder holding ``platoon_generated.c`` and ``platoon_batch.c``.
    compiler : str, optional
        Compiler command; default :func:`find_compiler`.
    extra_flags : sequence of str
        Flags added after :data:`CFLAGS` (tests use ``-Dcasadi_real=float`` to build a
        deliberately wrong library).

    Returns
    -------
    path : pathlib.Path
        The library, ``<folder>/libplatoon_generated.so``.
    info : dict
        ``command`` (list of str) and ``seconds`` (float, s) taken by the compiler.

    Raises
    ------
    RuntimeError
        If there is no compiler or compilation fails (with the compiler's message).
    """
    folder = Path(folder).resolve()
    compiler = compiler or find_compiler()
    if compiler is None:
        raise RuntimeError("no C compiler found (set CC or put cc/gcc/clang on PATH)")
    target = folder / LIBRARY_NAME
    partial = folder / (LIBRARY_NAME + f".{os.getpid()}.part")
    # Run in the folder with relative names, so the recorded command holds no temporary path.
    cmd = [compiler, *CFLAGS, *extra_flags, "-o", partial.name, C_SOURCE, BATCH_SOURCE, "-lm"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=folder, timeout=600)
    seconds = time.perf_counter() - t0
    if proc.returncode != 0:
        partial.unlink(missing_ok=True)
        raise RuntimeError(f"compiling {folder} failed ({' '.join(cmd)}):\n{proc.stderr[-2000:]}")
    os.replace(partial, target)
    cmd[cmd.index(partial.name)] = LIBRARY_NAME
    return target, {"command": [Path(cmd[0]).name, *cmd[1:]], "seconds": round(seconds, 3)}


# ---------------------------------------------------------------------------------------------
# Manifest and export
# ---------------------------------------------------------------------------------------------


def read_manifest(folder: str | os.PathLike) -> dict:
    """Read ``manifest.json`` of a generated folder.

    Parameters
    ----------
    folder : path-like

    Returns
    -------
    dict

    Raises
    ------
    FileNotFoundError
        If the folder has no manifest.
    ValueError
        If the manifest is not valid JSON (or not an object).
    """
    path = Path(folder) / MANIFEST_NAME
    try:
        manifest = json.loads(path.read_bytes().decode("utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path} is not valid JSON ({exc}); delete {Path(folder)} to rebuild it") from None
    if not isinstance(manifest, dict):
        raise ValueError(f"{path} is not a JSON object; delete {Path(folder)} to rebuild it")
    return manifest


def _manifest(folder: Path, functions: dict, key: str, compiled: bool, build: dict) -> dict:
    import casadi as ca

    files = sorted(p.name for p in folder.iterdir() if p.is_file() and p.name != MANIFEST_NAME)
    return {
        "format_version": FORMAT_VERSION,
        "key": key,
        "casadi_version": ca.__version__,
        "casadi_real": "double",
        "casadi_int": "long long int",
        "python": sys.version.split()[0],
        "created_unix": round(time.time(), 3),
        "compiled": compiled,
        "library": LIBRARY_NAME if compiled else None,
        "build": build,
        "functions": [
            {
                "name": name,
                "file": f"{name}.casadi",
                "c_symbol": name,
                "batch_symbol": f"{name}_batch",
                **_signature(f),
            }
            for name, f in functions.items()
        ],
        "files": {name: sha256_file(folder / name) for name in files},
    }


def _generate(folder: Path, key: str, compile: bool, casadi_real: str = "double",
              models=None) -> dict:
    functions = build_functions(models)
    for name, f in functions.items():
        f.save(str(folder / f"{name}.casadi"))
    _write_c_sources(functions, folder, key, casadi_real)
    build = {}
    compiled = False
    if compile:
        try:
            _, build = compile_library(folder)
            compiled = True
        except (RuntimeError, OSError, subprocess.SubprocessError) as exc:
            # As acados does: a failed compilation leaves the serialized functions usable.
            warnings.warn(f"{exc}; the serialized functions will be used", RuntimeWarning, stacklevel=3)
            build = {"error": str(exc)[-500:]}
    manifest = _manifest(folder, functions, key, compiled, build)
    write_json_atomic(folder / MANIFEST_NAME, manifest)
    return manifest


def verify_folder(folder: str | os.PathLike, key: str | None = None) -> list:
    """Check a generated folder against its manifest and against what this toolkit expects.

    The one integrity check of generated code, run by :func:`export_functions` before it
    reuses a folder and by :func:`platoon.loader.load_functions` before it loads one.

    Parameters
    ----------
    folder : path-like
        A generated folder.
    key : str, optional
        Expected key (default :func:`compute_key` of the running code).

    Returns
    -------
    list of str
        What is wrong, empty for a sound folder: a missing or unreadable manifest; a format
        version, key, CasADi version, ``casadi_real`` or function signature other than
        expected; a function without its file; a file listed in the manifest that is missing
        or whose sha256 differs (a truncated ``motion.casadi``, a damaged library).
    """
    folder = Path(folder)
    key = compute_key() if key is None else key
    try:
        manifest = read_manifest(folder)
    except FileNotFoundError:
        return [f"{folder / MANIFEST_NAME} is missing"]
    except (ValueError, OSError) as exc:
        return [str(exc).split("; delete")[0]]
    problems = _header_problems(manifest, key)
    functions, files = manifest.get("functions"), manifest.get("files")
    if not isinstance(functions, list) or not all(isinstance(f, dict) for f in functions):
        return problems + ["the manifest lists no functions"]
    if not isinstance(files, dict):
        return problems + ["the manifest lists no file hashes"]
    problems += _function_problems(functions, files)
    if manifest.get("compiled") and LIBRARY_NAME not in files:
        problems.append(f"{LIBRARY_NAME} has no hash in the manifest")
    for name, digest in sorted(files.items()):
        path = folder / str(name)
        if Path(str(name)).name != name:
            problems.append(f"file {name!r} is not a plain file name")
        elif not path.is_file():
            problems.append(f"{path} is missing")
        elif sha256_file(path) != digest:
            problems.append(f"{path} does not match the sha256 in its manifest")
    return problems


def _header_problems(manifest: dict, key: str) -> list:
    import casadi

    problems = []
    checks = (("format_version", FORMAT_VERSION), ("key", key),
              ("casadi_version", casadi.__version__), ("casadi_real", "double"))
    for name, want in checks:
        got = manifest.get(name)
        if got != want:
            shown = (lambda v: f"{str(v)[:16]}...") if name == "key" else repr
            problems.append(f"{name} {shown(got)} != expected {shown(want)}")
    return problems


def _function_problems(functions: list, files: dict) -> list:
    expected = expected_signatures()
    listed = {f.get("name"): f for f in functions}
    problems = []
    missing = sorted(set(expected) - set(listed))
    extra = sorted(set(listed) - set(expected), key=str)
    if missing:
        problems.append(f"functions missing: {missing}")
    if extra:
        problems.append(f"unexpected functions: {extra}")
    for name in sorted(set(expected) & set(listed)):
        for part in ("inputs", "outputs"):
            try:
                got = [[n, list(s)] for n, s in listed[name].get(part, [])]
            except (TypeError, ValueError):
                got = listed[name].get(part)
            if got != expected[name][part]:
                problems.append(f"{name} {part} {got} != expected {expected[name][part]}")
        if listed[name].get("file") not in files:
            problems.append(f"{name}: its file {listed[name].get('file')!r} has no hash in the manifest")
    return problems


@contextlib.contextmanager
def _folder_lock(folder: Path):
    """Exclusive lock of one key's folder, across processes (POSIX ``flock``).

    Held while a folder is checked and, if needed, generated, repaired or given its library:
    of two processes finding the same damaged folder, one rebuilds it and the other then finds
    it sound. The lock files live in ``<root>/locks/``, beside the folders, never inside one.
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: the rename race below still holds
        yield
        return
    locks = folder.parent.parent / "locks"
    try:
        locks.mkdir(parents=True, exist_ok=True)
        fh = open(locks / f"{folder.name}.lock", "a+b")  # noqa: SIM115 - closed below
    except OSError:  # a read-only cache: nobody writes it through us, a sound folder is reused
        yield
        return
    with fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def _clean_stale_temporaries(parent: Path, max_age: float = 3600.0):
    now = time.time()
    for p in parent.glob(_TMP_PREFIX + "*"):
        try:
            if now - p.stat().st_mtime > max_age:
                shutil.rmtree(p, ignore_errors=True)
        except OSError:
            pass


def export_functions(out: str | os.PathLike | None = None, *,
                     cache_dir: str | os.PathLike | None = None, compile: bool | None = None,
                     force: bool = False, casadi_real: str = "double") -> ExportResult:
    """Export every generated function (the one call behind ``platoon export``).

    A folder that exists is reused only if :func:`verify_folder` finds it sound (every file's
    sha256 as in its manifest); a damaged one (a truncated file, a missing file, a manifest that
    is not valid JSON) is generated again in a temporary folder and swapped in, under a lock, so
    that concurrent processes rebuild it once and never see half of it.

    Parameters
    ----------
    out : path-like, optional
        Also copy the folder's files here (a folder the user can take away). It is checked
        before any work (:func:`analysis.files.check_output_dir`): it must be empty or hold an
        earlier export only (replaced); each file is copied atomically and its sha256 checked
        against the manifest, so a damaged file is never copied.
    cache_dir : path-like, optional
        Cache root; default :func:`cache_root`.
    compile : bool, optional
        Compile the C sources into a shared library. None (default): if a compiler is found.
        True: a missing compiler is an error. False: do not compile.
    force : bool
        Regenerate even if a valid folder exists (the old one is replaced atomically).
    casadi_real : str
        Must be ``"double"``: CasADi's ``casadi_real=float`` gives silently wrong numbers when
        called with doubles, so any other value is refused.

    Returns
    -------
    ExportResult

    Raises
    ------
    ValueError
        If ``casadi_real`` is not ``"double"``, ``compile=True`` and no compiler is found, or
        ``out`` cannot be written (:class:`analysis.files.OutputPathError`).
    TypeError
        If ``compile`` or ``force`` is not a bool.
    """
    if casadi_real != "double":
        raise ValueError(
            f"casadi_real must be 'double' (got {casadi_real!r}): code generated for another "
            "real type returns silently wrong numbers when called with float64 arrays"
        )
    if compile is not None and not isinstance(compile, bool):
        raise TypeError(f"compile must be True, False or None, got {compile!r}")
    if not isinstance(force, bool):
        raise TypeError(f"force must be a bool, got {force!r}")
    if out is not None and not isinstance(out, (str, os.PathLike)):
        raise TypeError(f"out must be a path, got {type(out).__name__}")
    if compile is True and find_compiler() is None:
        raise ValueError("compile=True but no C compiler was found (set CC or put cc/gcc on PATH)")
    if out is not None:
        out = check_output_dir(out, owned=OUT_PATTERNS, command="platoon export", what="out")
    want_compile = compile if compile is not None else find_compiler() is not None

    sources = _default_sources()
    contents = {p.name: p.read_bytes() for p in sources}
    key = _key_of(contents)
    folder = folder_for(key, cache_dir)
    parent = folder.parent
    parent.mkdir(parents=True, exist_ok=True)
    with _folder_lock(folder):
        problems = () if force else tuple(verify_folder(folder, key))
        repaired = problems if folder.exists() else ()
        manifest = None if force or problems else read_manifest(folder)
        created = False
        if manifest is not None and want_compile and not manifest.get("compiled"):
            manifest = _add_library(folder, manifest)
        if manifest is None:
            manifest, created = _generate_into(folder, key, contents, sources, want_compile)
    copied = None
    if out is not None:
        copied = out
        for name in sorted(manifest["files"]):
            copy_atomic(folder / name, copied / name, sha256=manifest["files"][name])
        write_json_atomic(copied / MANIFEST_NAME, manifest)
    return ExportResult(folder=folder, key=key, manifest=manifest, created=created, out=copied,
                        repaired=repaired)


def _generate_into(folder: Path, key: str, contents: dict, sources: list,
                   want_compile: bool) -> tuple:
    """Generate in a temporary sibling, then swap it in place of ``folder`` (absent or damaged)."""
    parent = folder.parent
    replace = folder.exists()  # damaged, or regeneration forced: checked under the lock
    _clean_stale_temporaries(parent)
    tmp = Path(tempfile.mkdtemp(prefix=f"{_TMP_PREFIX}{key[:16]}-", dir=parent))
    try:
        models = _models_from_bytes(contents["models.py"], str(sources[0]))
        manifest = _generate(tmp, key, want_compile, models=models)
        if replace and folder.exists():  # set the damaged folder aside, then remove it
            old = Path(tempfile.mkdtemp(prefix=f"{_TMP_PREFIX}old-", dir=parent))
            os.replace(folder, old / "folder")
            shutil.rmtree(old, ignore_errors=True)
        try:
            os.rename(tmp, folder)
            return manifest, True
        except OSError:
            # Another writer (one that took no lock) won the race: its folder is as good as
            # ours if it is sound; discard ours.
            shutil.rmtree(tmp, ignore_errors=True)
            problems = verify_folder(folder, key)
            if problems:
                raise RuntimeError(
                    f"{folder} exists but is not sound ({'; '.join(problems)}); "
                    "delete it or run `platoon export --force`"
                ) from None
            return read_manifest(folder), False
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _add_library(folder: Path, manifest: dict) -> dict:
    # A folder exported with --no-compile, later used where a compiler exists.
    try:
        _, build = compile_library(folder)
    except (RuntimeError, OSError, subprocess.SubprocessError) as exc:
        warnings.warn(f"{exc}; the serialized functions will be used", RuntimeWarning, stacklevel=3)
        return manifest
    manifest = dict(manifest)
    manifest["compiled"] = True
    manifest["library"] = LIBRARY_NAME
    manifest["build"] = build
    files = dict(manifest["files"])
    files[LIBRARY_NAME] = sha256_file(folder / LIBRARY_NAME)
    manifest["files"] = files
    write_json_atomic(folder / MANIFEST_NAME, manifest)
    return manifest


def load_external(name: str, folder: str | os.PathLike) -> "casadi.Function":  # noqa: F821
    """A compiled function as a ``casadi.external``, by absolute path.

    Parameters
    ----------
    name : str
        Function name (``motion``, ``radar_jacobian``, ...).
    folder : path-like
        A generated folder holding ``libplatoon_generated.so``.

    Returns
    -------
    casadi.Function

    Notes
    -----
    ``casadi.external(name, "libplatoon_generated.so")`` with a bare or relative name is
    resolved by the dynamic loader (``LD_LIBRARY_PATH``, system folders), not against the
    working directory, hence the absolute path. Do not ``save`` the result: a saved external
    holds only the library's path; save or copy the ``.casadi`` files instead.
    """
    import casadi as ca

    lib = (Path(folder).expanduser().resolve()) / LIBRARY_NAME
    if not lib.is_file():
        raise FileNotFoundError(f"{lib} not found: export with a C compiler (`platoon export --compile`)")
    return ca.external(name, str(lib))
