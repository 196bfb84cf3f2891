"""Regenerate the committed figures (``docs/figures/``) and their provenance record.

``python docs/make_figures.py`` runs the full ``platoon reproduce`` (all sections, in this
process, with a fresh cache of generated functions so that the code generator runs too) into a
temporary folder, copies every PNG and ``claims.json`` into ``docs/figures/`` (the README shows
four of them, the site's claims page all of them) and writes ``docs/figures/PROVENANCE.json``.

The provenance says which code made the figures, at the granularity of functions: while the run
goes, a profile hook records every function of ``analysis/`` and ``platoon/`` that was called
and an audit hook every data file of the repository that was opened (scenario TOML files). The
record stores a hash of each such function's syntax tree, without its docstring (comments and
formatting are not in the tree), of each class body without its methods, of each module-level
constant by name, and of each data file's bytes. :func:`check` recomputes these hashes from the
working tree (no run, milliseconds) and lists what changed; ``tests/test_docs.py`` fails on any
difference. So a figure goes stale exactly when a function that ran while making it (or a
constant or file it read) is edited; new functions, new modules, docstrings, comments and edits
of code the run never called do not make it stale.
"""
from __future__ import annotations

import ast
import hashlib
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import threading
import time

DOCS = pathlib.Path(__file__).resolve().parent
ROOT = DOCS.parent
FIGURES = DOCS / "figures"
PROVENANCE = FIGURES / "PROVENANCE.json"
PACKAGES = ("analysis", "platoon")
#: The figures shown near the top of the README.
README_FIGURES = ("stability_map_gains.png", "fig11_phase_portrait.png", "fig7_gps_gap.png",
                  "fleet_layers.png")


# ---------------------------------------------------------------------------------------------
# Hashes of code and data
# ---------------------------------------------------------------------------------------------

def _strip_docstring(body):
    if body and isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None), ast.Constant) \
            and isinstance(body[0].value.value, str):
        return body[1:]
    return body


def _digest(node) -> str:
    # ast.unparse is canonical source: no comments, one formatting, and (unlike ast.dump) the
    # same text on Python versions whose trees gained fields.
    return hashlib.sha256(ast.unparse(node).encode()).hexdigest()[:20]


def _function_hash(node) -> str:
    clone = ast.parse(ast.unparse(node)).body[0]  # a copy we may edit
    clone.body = _strip_docstring(clone.body) or [ast.Pass()]
    return _digest(clone)


def _class_hash(node) -> str:
    clone = ast.parse(ast.unparse(node)).body[0]
    clone.body = [s for s in _strip_docstring(clone.body)
                  if not isinstance(s, (ast.FunctionDef, ast.AsyncFunctionDef))] or [ast.Pass()]
    return _digest(clone)


def _assigned_names(stmt):
    targets = stmt.targets if isinstance(stmt, ast.Assign) else [stmt.target]
    for t in targets:
        for n in ast.walk(t):
            if isinstance(n, ast.Name):
                yield n.id


def module_items(path: pathlib.Path) -> dict:
    """Hashes of one module's definitions, by name.

    Parameters
    ----------
    path : pathlib.Path
        A Python source file.

    Returns
    -------
    dict
        ``"def:Qual.name" -> hash`` for every function and method (nested ``def``s are part
        of their outermost function), ``"class:Qual"`` -> hash of the class body without its
        methods, ``"=NAME"`` -> hash of a module-level assignment (``__all__`` excepted).
    """
    tree = ast.parse(path.read_text())
    items = {}

    def visit(body, prefix):
        for stmt in body:
            if isinstance(stmt, (ast.FunctionDef, ast.AsyncFunctionDef)):
                items["def:" + prefix + stmt.name] = _function_hash(stmt)
            elif isinstance(stmt, ast.ClassDef):
                items["class:" + prefix + stmt.name] = _class_hash(stmt)
                visit(stmt.body, prefix + stmt.name + ".")
            elif not prefix and isinstance(stmt, (ast.Assign, ast.AnnAssign)):
                for name in _assigned_names(stmt):
                    if name != "__all__":
                        items["=" + name] = _digest(stmt)

    visit(tree.body, "")
    return items


def _file_sha(path: pathlib.Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:20]


# ---------------------------------------------------------------------------------------------
# Recording a run
# ---------------------------------------------------------------------------------------------

def _machine_file(path: str) -> bool:
    """Whether ``path`` is a file of this machine, not of the repository.

    numba's and Python's caches (``__pycache__``) and the editable install's metadata
    (``*.egg-info``): a fresh clone has none of them.
    """
    parts = pathlib.PurePath(path).parts
    return "__pycache__" in parts or any(x.endswith(".egg-info") for x in parts)


class _Recorder:
    """Functions of the packages called, and repository files opened, while active."""

    def __init__(self):
        self.codes = set()
        self.files = set()
        self._roots = tuple(str(ROOT / p) + os.sep for p in PACKAGES)

    def profile(self, frame, event, arg):
        if event == "call":
            code = frame.f_code
            if code.co_filename.startswith(self._roots):
                self.codes.add((code.co_filename, code.co_qualname))

    def audit(self, event, args):
        if event == "open" and self.active and args and isinstance(args[0], (str, os.PathLike)):
            p = os.path.abspath(os.fspath(args[0]))
            if p.startswith(str(ROOT) + os.sep) and not p.endswith((".py", ".pyc")) \
                    and not _machine_file(p):
                self.files.add(p)

    active = False

    def __enter__(self):
        self.active = True
        sys.addaudithook(self.audit)  # cannot be removed; it stops recording on exit
        threading.setprofile(self.profile)
        sys.setprofile(self.profile)
        return self

    def __exit__(self, *exc):
        sys.setprofile(None)
        threading.setprofile(None)
        self.active = False


def _record(recorder: _Recorder) -> dict:
    functions, skipped = {}, set()
    by_file = {}
    for filename, qualname in recorder.codes:
        by_file.setdefault(filename, set()).add(qualname)
    for filename, quals in sorted(by_file.items()):
        path = pathlib.Path(filename)
        rel = path.relative_to(ROOT).as_posix()
        items = module_items(path)
        for q in quals:
            # Nested defs, lambdas and comprehensions belong to their outermost function.
            parts = q.split(".<locals>.")[0].split(".")
            name = ".".join(p for p in parts if not p.startswith("<"))
            if q == "<module>" or not name:
                # Module top level: its constants (class bodies run as their own code objects).
                for k, h in items.items():
                    if k.startswith("="):
                        functions[f"{rel}:{k}"] = h
                continue
            for key in ("def:" + name, "class:" + name):
                if key in items:
                    functions[f"{rel}:{key}"] = items[key]
                    break
            else:
                skipped.add(f"{rel}:{q}")
    data = {pathlib.Path(f).relative_to(ROOT).as_posix(): _file_sha(pathlib.Path(f))
            for f in sorted(recorder.files) if pathlib.Path(f).is_file()
            and not pathlib.Path(f).is_relative_to(DOCS)}
    return {"code": dict(sorted(functions.items())), "data": data, "unresolved": sorted(skipped)}


def _versions() -> dict:
    import importlib.metadata as md

    out = {"python": sys.version.split()[0]}
    for dist in ("casadi", "numpy", "scipy", "matplotlib", "xarray", "sympy"):
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            pass
    return out


def _git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                             text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def make_figures(*, quick: bool = False) -> dict:
    """Run ``platoon reproduce`` and refresh ``docs/figures/`` and its provenance record.

    Parameters
    ----------
    quick : bool
        ``platoon reproduce --quick`` (for trying this script; commit only full runs).

    Returns
    -------
    dict
        The provenance record written.
    """
    sys.path.insert(0, str(ROOT))
    os.environ.setdefault("MPLBACKEND", "Agg")
    with tempfile.TemporaryDirectory(prefix="platoon-figures-") as tmp:
        tmp = pathlib.Path(tmp)
        os.environ["PLATOON_CACHE_DIR"] = str(tmp / "cache")  # the generator runs, recorded too
        out = tmp / "reproduce"
        t0 = time.perf_counter()
        with _Recorder() as rec:
            from platoon.reproduce import reproduce

            claims = reproduce(out, quick=quick, progress=True)
        wall = time.perf_counter() - t0
        errors = [c for c in claims if c.verdict == "error"]
        if errors:
            raise RuntimeError(f"reproduce failed in {len(errors)} section(s): "
                               + "; ".join(f"{c.where}: {c.toolkit}" for c in errors))
        FIGURES.mkdir(exist_ok=True)
        for old in FIGURES.glob("*.png"):
            old.unlink()
        for png in sorted(out.glob("*.png")):
            shutil.copy2(png, FIGURES / png.name)
        shutil.copy2(out / "claims.json", FIGURES / "claims.json")
    record = {
        "made_by": "python docs/make_figures.py" + (" --quick" if quick else ""),
        "mode": "quick" if quick else "full",
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "git_commit": _git_commit(),
        "wall_time_s": round(wall, 1),
        "versions": _versions(),
        "figures": {p.name: _file_sha(p) for p in sorted(FIGURES.glob("*.png"))},
        **_record(rec),
    }
    PROVENANCE.write_text(json.dumps(record, indent=1) + "\n")
    return record


def check(record: dict | None = None) -> list[str]:
    """What changed since the figures were made: one line per difference (empty when current).

    Parameters
    ----------
    record : dict, optional
        A provenance record; default ``docs/figures/PROVENANCE.json``.

    Returns
    -------
    list of str
    """
    if record is None:
        if not PROVENANCE.exists():
            return [f"{PROVENANCE.relative_to(ROOT)} is missing"]
        record = json.loads(PROVENANCE.read_text())
    problems = []
    modules = {}
    for key, h in record["code"].items():
        rel, name = key.split(":", 1)
        path = ROOT / rel
        if rel not in modules:
            modules[rel] = module_items(path) if path.is_file() else None
        items = modules[rel]
        if items is None:
            msg = f"{rel} was removed (it ran when the figures were made)"
            if msg not in problems:
                problems.append(msg)
        elif name not in items:
            problems.append(f"{key} no longer exists")
        elif items[name] != h:
            problems.append(f"{key} changed")
    for rel, h in record["data"].items():
        path = ROOT / rel
        if not path.is_file():
            problems.append(f"{rel} was removed")
        elif _file_sha(path) != h:
            problems.append(f"{rel} changed")
    for name, h in record.get("figures", {}).items():
        path = FIGURES / name
        if not path.is_file():
            problems.append(f"docs/figures/{name} is missing")
        elif _file_sha(path) != h:
            problems.append(f"docs/figures/{name} was edited by hand")
    return problems


def main(argv=None) -> int:
    """Command line: ``python docs/make_figures.py [--quick] [--check]``.

    Parameters
    ----------
    argv : list of str, optional
        Arguments; default ``sys.argv[1:]``.

    Returns
    -------
    int
        0 when done (or current, with ``--check``), 1 when ``--check`` finds differences.
    """
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="platoon reproduce --quick")
    parser.add_argument("--check", action="store_true",
                        help="only list what changed since the figures were made")
    args = parser.parse_args(argv)
    if args.check:
        problems = check()
        print("\n".join(problems) if problems else "docs/figures are current")
        return 1 if problems else 0
    rec = make_figures(quick=args.quick)
    print(f"wrote {len(rec['figures'])} figures and {PROVENANCE.relative_to(ROOT)} "
          f"({len(rec['code'])} code items, {len(rec['data'])} data files) in {rec['wall_time_s']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
