"""Lint and hygiene of the whole repository: ``ruff check`` clean, no machine-specific paths.

The rules (pyflakes, bugbear, import order, numpydoc docstrings, complexity) and the reason for
every ignore are in ``pyproject.toml`` (``[tool.ruff]``); ruff comes with the ``test`` extra.
"""
import pathlib
import re
import subprocess

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_ruff_check_is_clean():
    try:
        from ruff.__main__ import find_ruff_bin
    except ImportError:  # pragma: no cover - the test extra installs it
        raise AssertionError("ruff is not installed: python -m pip install -e '.[test]'") from None
    out = subprocess.run([find_ruff_bin(), "check", "--no-cache", "--output-format", "concise",
                          str(ROOT)], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, f"ruff check found problems:\n{out.stdout}{out.stderr}"


#: An absolute path of one machine: a home folder, a work or shared mount, a temp folder.
_MACHINE_PATH = re.compile(r"(?<![\w.~])/(?:" + "|".join(
    ["work", "home", "Users", "root", "mnt", "tmp"]) + r")(?:/[\w.-]|[\"'])")


def test_no_machine_paths():
    files = [ROOT / "README.md", ROOT / ".ci" / "run", *sorted((ROOT / "docs").rglob("*.md")),
             *sorted((ROOT / "notebooks").glob("*.ipynb"))]
    for folder in ("tests", "platoon", "analysis", "benchmarks"):
        files += sorted((ROOT / folder).rglob("*.py"))
    found = []
    for path in files:
        for k, line in enumerate(path.read_text().splitlines(), 1):
            if _MACHINE_PATH.search(line) and path != pathlib.Path(__file__).resolve():
                found.append(f"{path.relative_to(ROOT)}:{k}: {line.strip()[:100]}")
    assert found == [], "paths of one machine (use a path relative to the repository or an " \
                        "environment variable):\n" + "\n".join(found)



def test_library_apart_from_the_reproduction_app():
    # The app (platoon/claims, loaded by platoon.reproduce) calls the library, never the other
    # way; notebooks use the library as a reader would, from an installed package.
    import json

    offenders = []
    for path in sorted((ROOT / "platoon").rglob("*.py")) + sorted((ROOT / "analysis").rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        text = path.read_text()
        if "matplotlib.use(" in text:
            offenders.append(f"{rel}: selects a matplotlib backend (the CLI sets MPLBACKEND)")
        if not rel.startswith("platoon/claims/") and re.search(r"^\s*(from|import) platoon\.claims", text, re.M):
            offenders.append(f"{rel}: imports platoon.claims")
    for path in sorted((ROOT / "notebooks").glob("*.ipynb")):
        code = "\n".join("".join(c["source"]) for c in json.loads(path.read_text())["cells"]
                         if c["cell_type"] == "code")
        if "platoon.claims" in code:
            offenders.append(f"{path.name}: imports platoon.claims")
        if "sys.path" in code:
            offenders.append(f"{path.name}: edits sys.path")
    assert offenders == []
