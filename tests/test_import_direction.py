"""The import direction of STYLE.md: analysis never imports platoon; platoon stays light."""
import ast
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _imports(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module


def test_analysis_never_imports_platoon():
    offenders = [
        (str(p.relative_to(ROOT)), m)
        for p in (ROOT / "analysis").rglob("*.py")
        for m in _imports(p)
        if m == "platoon" or m.startswith("platoon.")
    ]
    assert offenders == []


def test_import_platoon_is_light():
    code = (
        "import sys, platoon, platoon.loader, platoon.cli\n"
        "heavy = [m for m in ('sympy', 'matplotlib', 'matplotlib.pyplot') if m in sys.modules]\n"
        "print(','.join(heavy))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ""
