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
    ["work", "home", "Users", "root", "mnt", "tmp"]) + r")/[\w.-]")


def test_no_machine_paths_in_docs_notebooks_and_tests():
    files = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md")),
             *sorted((ROOT / "notebooks").glob("*.ipynb")), *sorted((ROOT / "tests").rglob("*.py"))]
    found = []
    for path in files:
        for k, line in enumerate(path.read_text().splitlines(), 1):
            if _MACHINE_PATH.search(line) and path != pathlib.Path(__file__).resolve():
                found.append(f"{path.relative_to(ROOT)}:{k}: {line.strip()[:100]}")
    assert found == [], "paths of one machine (use a path relative to the repository or an " \
                        "environment variable):\n" + "\n".join(found)

