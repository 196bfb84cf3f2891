"""The toolkit's one home for writing files safely: atomic writes, file hashes, output folders.

Three small rules, used by every module that writes to disk (:mod:`analysis.export`, the
``platoon`` results, sweeps, the main job and every command's ``--out``):

* **Atomic writes.** A file is written to a hidden temporary sibling in the same folder
  (``.<stem>.tmp-<pid>-<token><suffix>``: same file system, same suffix so that writers that
  pick a format from it, such as ``savefig``, still do) and renamed over the target with
  :func:`os.replace`. A reader sees the old file or the new one, never half of one; a writer
  that fails removes its temporary, so no ``*.tmp`` is left behind (:func:`atomic_path`,
  :func:`write_bytes_atomic`, :func:`write_text_atomic`, :func:`write_json_atomic`,
  :func:`copy_atomic`).
* **One hash.** :func:`sha256_file` is the sha256 of a file's bytes, read in chunks.
* **Output paths checked before any work.** :func:`check_output_dir` refuses, with one
  :class:`OutputPathError` (a ``ValueError``: the command line prints one line and exits with
  status 2), an output that is an existing file where a folder is expected (or the reverse), a
  path below a file, a folder that is not writable or on a read-only file system. A folder that
  holds one *run* (``owned`` given) must be empty, or hold only the outputs of an earlier run
  of the same command (recorded by a marker file ``.platoon-out.json``): those are removed
  before the new run, so a folder never mixes two runs; any other content is refused.

Standard library only: :mod:`analysis` and :mod:`platoon` both import it without pulling in
NumPy, SymPy or CasADi.
"""
from __future__ import annotations

import contextlib
import errno
import fnmatch
import hashlib
import json
import os
import secrets
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

__all__ = [
    "OutputPathError",
    "MARKER_NAME",
    "atomic_path",
    "write_bytes_atomic",
    "write_text_atomic",
    "write_json_atomic",
    "copy_atomic",
    "save_figure_atomic",
    "sha256_file",
    "check_output_dir",
    "is_temporary",
]

#: Marker file that :func:`check_output_dir` writes into a run folder (which command owns it).
MARKER_NAME = ".platoon-out.json"
_TMP_TAG = ".tmp-"
_CHUNK = 1 << 20


class OutputPathError(ValueError):
    """An output path that cannot be written (reported in one line before any work)."""


# ---------------------------------------------------------------------------------------------
# atomic writes
# ---------------------------------------------------------------------------------------------


def _temporary_sibling(path: Path) -> Path:
    return path.with_name(f".{path.stem}{_TMP_TAG}{os.getpid()}-{secrets.token_hex(4)}{path.suffix}")


def is_temporary(name: str) -> bool:
    """Whether a file name is one of :func:`atomic_path`'s temporaries (a leftover of a killed writer).

    Parameters
    ----------
    name : str
        A file name (no folder).

    Returns
    -------
    bool
    """
    return name.startswith(".") and _TMP_TAG in name


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path to write ``path`` through; renamed over ``path`` if the block succeeds.

    Parameters
    ----------
    path : path-like
        The file to (re)write. Its folder must exist.

    Yields
    ------
    pathlib.Path
        A hidden sibling of ``path`` with the same suffix. Write it completely inside the
        ``with`` block; on normal exit it replaces ``path`` atomically, on an exception it is
        removed and the exception propagates (``path`` is left as it was).

    Examples
    --------
    >>> import pathlib, tempfile
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     target = pathlib.Path(folder) / "a.txt"
    ...     with atomic_path(target) as tmp:
    ...         _ = tmp.write_text("complete")
    ...     print(target.read_text(), sorted(p.name for p in target.parent.iterdir()))
    complete ['a.txt']
    """
    path = Path(path)
    tmp = _temporary_sibling(path)
    try:
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(f"nothing was written to the temporary file for {path}")
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            if tmp.is_dir():
                shutil.rmtree(tmp, ignore_errors=True)
            else:
                tmp.unlink()
        raise


def save_figure_atomic(figure: Any, path: str | os.PathLike, **savefig_kw: Any) -> Path:
    """Save a matplotlib figure to ``path`` through :func:`atomic_path` (never half-written).

    Parameters
    ----------
    figure : matplotlib.figure.Figure
        Anything with a ``savefig(path, **kw)`` method (matplotlib is not imported here).
    path : path-like
        The image file; its suffix picks the format. Its folder must exist.
    **savefig_kw
        Passed to ``figure.savefig`` (``dpi=...``).

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    path = Path(path)
    with atomic_path(path) as tmp:
        figure.savefig(tmp, **savefig_kw)
    return path


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    """Write bytes to ``path`` atomically (see :func:`atomic_path`).

    Parameters
    ----------
    path : path-like
        Target file; its folder must exist.
    data : bytes

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    return path


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write text (UTF-8) to ``path`` atomically.

    Parameters
    ----------
    path : path-like
    text : str

    Returns
    -------
    pathlib.Path
    """
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | os.PathLike, obj: Any, *, indent: int | None = 1,
                      default: Callable | None = None, sort_keys: bool = False) -> Path:
    """Write ``obj`` as JSON to ``path`` atomically.

    The text is built before the file is opened, so an object that cannot be serialized leaves
    nothing behind.

    Parameters
    ----------
    path : path-like
    obj : object
        JSON-serializable (with ``default``).
    indent : int or None
        As :func:`json.dumps`.
    default : callable, optional
        As :func:`json.dumps`.
    sort_keys : bool
        As :func:`json.dumps`.

    Returns
    -------
    pathlib.Path
    """
    text = json.dumps(obj, indent=indent, default=default, sort_keys=sort_keys) + "\n"
    return write_text_atomic(path, text)


def copy_atomic(src: str | os.PathLike, dst: str | os.PathLike, *,
                sha256: str | None = None) -> Path:
    """Copy a file atomically, checking the copy's sha256 when one is given.

    Parameters
    ----------
    src, dst : path-like
        Source file and target file (the target's folder must exist).
    sha256 : str, optional
        Expected hex digest; a copy with another digest is removed and nothing replaces
        ``dst``.

    Returns
    -------
    pathlib.Path
        ``dst``.

    Raises
    ------
    ValueError
        If the copy's digest differs from ``sha256``.
    """
    dst = Path(dst)
    with atomic_path(dst) as tmp:
        shutil.copyfile(src, tmp)
        if sha256 is not None:
            got = sha256_file(tmp)
            if got != sha256:
                raise ValueError(f"{src} has sha256 {got[:16]}..., expected {sha256[:16]}...; "
                                 "not copied")
    return dst


# ---------------------------------------------------------------------------------------------
# hashing
# ---------------------------------------------------------------------------------------------


def sha256_file(path: str | os.PathLike) -> str:
    """sha256 of a file's bytes.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    str
        64 hex digits.
    """
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(_CHUNK), b""):
            h.update(chunk)
    return h.hexdigest()


# ---------------------------------------------------------------------------------------------
# output paths
# ---------------------------------------------------------------------------------------------


def _probe(folder: Path, what: str, shown: Path) -> None:
    # os.access alone is not enough: root passes it on a read-only file system.
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputPathError(f"{what} {shown}: the folder {folder} is not writable")
    try:
        fd, name = tempfile.mkstemp(prefix=".platoon-probe-", dir=folder)
    except OSError as exc:
        reason = "is on a read-only file system" if exc.errno == errno.EROFS else \
            f"cannot be written ({exc.strerror or exc})"
        raise OutputPathError(f"{what} {shown}: the folder {folder} {reason}") from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(name)


def _existing_ancestor(path: Path, what: str, shown: Path) -> Path:
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise OutputPathError(f"{what} {shown}: {parent} is a file, not a folder")
            return parent
    return Path(path.anchor or ".")


def _make_folder(folder: Path, what: str, shown: Path) -> None:
    if folder.is_dir():
        return
    if folder.exists():
        raise OutputPathError(f"{what} {shown}: {folder} exists and is a file, not a folder")
    ancestor = _existing_ancestor(folder, what, shown)
    _probe(ancestor, what, shown)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputPathError(f"{what} {shown}: cannot create {folder} ({exc.strerror or exc})") from None


def _matches(name: str, patterns: Iterable[str]) -> bool:
    return is_temporary(name) or any(fnmatch.fnmatchcase(name, p) for p in patterns)


def check_output_dir(path: str | os.PathLike, *, kind: str = "folder",
                     owned: Iterable[str] | None = None, command: str | None = None,
                     what: str = "--out") -> Path:
    """Check (and prepare) an output path before any work, so that a run never fails at its end.

    Parameters
    ----------
    path : path-like
        The output: a folder (``kind="folder"``) or a file (``kind="file"``).
    kind : {"folder", "file"}
        What ``path`` must be. ``"folder"``: created if missing. ``"file"``: it must not be a
        folder, and its folder (or the nearest existing one above it, which the writer extends)
        must be writable; nothing is created and an existing file is left in place (the writer
        replaces it atomically at the end).
    owned : iterable of str, optional
        Only for ``kind="folder"``: the folder holds one run, and these glob patterns
        (``"result.nc"``, ``"*.png"``) are the files and folders that run writes. The folder
        must then be empty, or hold only such entries left by an earlier run of the same
        ``command`` (as its marker file says): they are removed now. Anything else is refused.
        None (default): the folder collects independent, fully named files (``platoon analyze
        map``), which are replaced one by one; only writability is checked.
    command : str, optional
        Name recorded in the marker of a run folder (default ``what``); a folder written by
        another command is refused.
    what : str
        How the path is named in messages (``"--out"``, ``"out"``).

    Returns
    -------
    pathlib.Path
        The absolute path (a folder: created).

    Raises
    ------
    OutputPathError
        A ``ValueError`` with a one-line message saying what is wrong and what to do.
    TypeError
        If ``path`` is not a path.
    """
    if not isinstance(path, (str, os.PathLike)) or isinstance(path, bytes):
        raise TypeError(f"{what} must be a path, got {type(path).__name__}")
    if kind not in ("folder", "file"):
        raise ValueError(f"kind must be 'folder' or 'file', got {kind!r}")
    if owned is not None and kind != "folder":
        raise ValueError("owned applies to kind='folder' only")
    shown = Path(path)
    if str(path) == "":
        raise OutputPathError(f"{what} must not be empty")
    target = Path(os.path.abspath(os.path.expanduser(path)))
    if kind == "file":
        if target.is_dir():
            raise OutputPathError(f"{what} {shown} is a folder; give a file name")
        folder = target.parent if target.parent.is_dir() else _existing_ancestor(target, what, shown)
        _probe(folder, what, shown)  # the writer creates the missing folders
        return target
    if target.exists() and not target.is_dir():
        raise OutputPathError(f"{what} {shown} is an existing file; give a folder")
    _make_folder(target, what, shown)
    _probe(target, what, shown)
    if owned is not None:
        _claim_run_folder(target, tuple(owned), command or what, what, shown)
    return target


def _claim_run_folder(folder: Path, owned: tuple, command: str, what: str, shown: Path) -> None:
    entries = sorted(p.name for p in folder.iterdir())
    marker = folder / MARKER_NAME
    if entries:
        previous = None
        if marker.is_file():
            try:
                previous = json.loads(marker.read_text()).get("command")
            except (OSError, ValueError, AttributeError):
                previous = None
        foreign = [n for n in entries if n != MARKER_NAME and not _matches(n, owned)]
        if previous != command or foreign:
            listed = foreign or [n for n in entries if n != MARKER_NAME]
            shown_names = ", ".join(listed[:4]) + (f" and {len(listed) - 4} more" if len(listed) > 4 else "")
            whose = (f"the outputs of `{previous}`" if previous and previous != command
                     else f"files not recorded as the outputs of an earlier `{command}`")
            raise OutputPathError(
                f"{what} {shown} already holds {whose} ({shown_names}); choose another folder "
                "or empty it (a folder never mixes two runs)"
            )
        for name in entries:
            if name == MARKER_NAME:
                continue
            p = folder / name
            try:
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p)
                else:
                    p.unlink()
            except OSError as exc:
                raise OutputPathError(f"{what} {shown}: cannot clear {p} of the earlier run "
                                      f"({exc.strerror or exc})") from None
    write_json_atomic(marker, {"command": command})
