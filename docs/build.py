"""Executed copies of the notebooks for the documentation site, shared with the test suite.

The site shows every notebook of ``notebooks/`` executed, with its figures. Executing them is
the slow part of a build, and ``tests/test_notebooks.py`` executes them anyway, so both go
through :func:`executed_notebook`: it runs a notebook headless (nbclient) and writes the
executed copy to ``docs/executed/<name>`` with a *stamp* in its metadata, the SHA-256 of the
notebook's source, of every ``.py`` and ``.toml`` file of ``analysis/`` and ``platoon/`` and of
this file.
A copy whose stamp matches is reused, whoever wrote it (the docs build or the tests); any edit
of a notebook or of the code executes it again. ``docs/executed/`` is not committed.

``docs/conf.py`` calls :func:`ensure_executed`, so the one command that builds the site is
``python -m sphinx -W --keep-going -b html docs docs/_build/html``; ``python docs/build.py``
runs that same command.
"""
from __future__ import annotations

import hashlib
import json
import os
import pathlib
import subprocess
import sys
import tempfile

DOCS = pathlib.Path(__file__).resolve().parent
ROOT = DOCS.parent
NOTEBOOKS = ROOT / "notebooks"
EXECUTED = DOCS / "executed"
#: Where a child process writes a notebook it executed, before the stamp is added.
PENDING = EXECUTED / ".pending"
STAMP_KEY = "platoon_docs_stamp"
#: The build command (run from the repository root).
SPHINX_COMMAND = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-b", "html",
                  "docs", "docs/_build/html"]


def code_digest(root: pathlib.Path = ROOT) -> str:
    """SHA-256 over the packages' ``.py`` and ``.toml`` files (paths and bytes).

    Parameters
    ----------
    root : pathlib.Path
        Repository root.

    Returns
    -------
    str
        Hex digest.
    """
    h = hashlib.sha256()
    for pkg in ("analysis", "platoon"):
        for path in sorted((root / pkg).rglob("*")):
            if path.suffix in (".py", ".toml") and "__pycache__" not in path.parts:
                h.update(str(path.relative_to(root)).encode())
                h.update(path.read_bytes())
    return h.hexdigest()


def notebook_stamp(path: pathlib.Path, digest: str | None = None) -> str:
    """The stamp of a notebook: SHA-256 of its bytes, of :func:`code_digest` and of this file.

    Parameters
    ----------
    path : pathlib.Path
        The source notebook.
    digest : str, optional
        A precomputed :func:`code_digest`.

    Returns
    -------
    str
    """
    h = hashlib.sha256(path.read_bytes())
    h.update((digest or code_digest()).encode())
    h.update(pathlib.Path(__file__).read_bytes())  # how notebooks are executed
    return h.hexdigest()


#: Runs of a notebook after a cell timeout or a dead kernel before the error is raised.
RETRIES = 1


def executed_notebook(name: str, *, timeout: int = 180, digest: str | None = None):
    """The executed notebook ``notebooks/<name>``, reused from ``docs/executed/`` when current.

    Parameters
    ----------
    name : str
        File name in ``notebooks/``, e.g. ``"01_stability_analysis.ipynb"``.
    timeout : int
        Per-cell timeout (s).
    digest : str, optional
        A precomputed :func:`code_digest`.

    Returns
    -------
    nb : nbformat.NotebookNode
        The executed notebook (a failing cell, run twice, raises ``RuntimeError``).
    reused : bool
        True when a current copy was read instead of executing.
    """
    import nbformat

    src = NOTEBOOKS / name
    if not src.is_file():
        raise ValueError(f"no notebook {name!r} in {NOTEBOOKS}")
    stamp = notebook_stamp(src, digest)
    out = EXECUTED / name
    if out.is_file():
        try:
            nb = nbformat.read(out, as_version=4)
        except (OSError, ValueError, json.JSONDecodeError):
            nb = None
        if nb is not None and nb.metadata.get(STAMP_KEY) == stamp:
            return nb, True
    # Each notebook runs in a fresh Python process: run one after another in one process, the
    # fifth notebook's kernel was seen (twice) to finish a cell whose reply never reached the
    # client. A cell timeout then ends the wait and the notebook runs once more.
    for attempt in range(RETRIES + 1):
        done = subprocess.run([sys.executable, str(pathlib.Path(__file__).resolve()), "--execute", name,
                               "--timeout", str(int(timeout))], cwd=ROOT, stdin=subprocess.DEVNULL)
        if done.returncode == 0:
            break
        if attempt == RETRIES:
            raise RuntimeError(f"executing notebooks/{name} failed (exit {done.returncode}); "
                               f"run: python docs/build.py --execute {name}")
    nb = nbformat.read(PENDING / name, as_version=4)
    (PENDING / name).unlink()
    nb.metadata[STAMP_KEY] = stamp
    EXECUTED.mkdir(exist_ok=True)
    tmp = out.with_suffix(".ipynb.tmp")
    nbformat.write(nb, tmp)
    tmp.replace(out)
    return nb, False


def _execute_here(name: str, timeout: int) -> None:
    """Execute ``notebooks/<name>`` in this process into ``docs/executed/.pending/<name>``."""
    import nbclient
    import nbformat

    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    # Figures inline (as in Jupyter), whatever MPLBACKEND the caller set (tests use Agg).
    env = {**os.environ, "MPLBACKEND": "module://matplotlib_inline.backend_inline"}
    with tempfile.TemporaryDirectory(prefix="platoon-nb-") as cwd:
        client = nbclient.NotebookClient(
            nb, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": cwd}}
        )
        client.execute(env=env)
    PENDING.mkdir(parents=True, exist_ok=True)
    tmp = PENDING / (name + ".tmp")
    nbformat.write(nb, tmp)
    tmp.replace(PENDING / name)


def notebook_names() -> list[str]:
    """File names of the notebooks in ``notebooks/``, sorted.

    Returns
    -------
    list of str
    """
    return sorted(p.name for p in NOTEBOOKS.glob("*.ipynb"))


def ensure_executed() -> list[str]:
    """Execute every notebook whose executed copy is missing or stale; drop orphaned copies.

    Returns
    -------
    list of str
        The notebooks executed now (not reused).
    """
    digest = code_digest()
    names = notebook_names()
    ran = []
    for name in names:
        _, reused = executed_notebook(name, digest=digest)
        if not reused:
            ran.append(name)
    for old in EXECUTED.glob("*.ipynb"):
        if old.name not in names:
            old.unlink()
    return ran


def main() -> int:
    """Build the site: ``python -m sphinx -W --keep-going -b html docs docs/_build/html``.

    Returns
    -------
    int
        Sphinx's exit status.
    """
    ensure_executed()  # in this process first; the build inside Sphinx then reuses the copies
    return subprocess.call(SPHINX_COMMAND, cwd=ROOT)


if __name__ == "__main__":
    if len(sys.argv) >= 3 and sys.argv[1] == "--execute":
        _execute_here(sys.argv[2], int(sys.argv[4]) if len(sys.argv) >= 5 else 180)
        sys.exit(0)
    sys.exit(main())
