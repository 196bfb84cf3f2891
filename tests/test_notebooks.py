"""The notebooks run top to bottom (they are committed without outputs).

Every notebook of ``notebooks/`` is executed headless through ``docs/build.py``'s
``executed_notebook``, which writes the executed copy that the documentation site shows
(``docs/executed/``) and reuses a copy made from the same notebook and the same code (the docs
build, ``tests/test_docs.py``, may have run it already in this session).
"""
import importlib.util
import json
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted(p.name for p in (ROOT / "notebooks").glob("*.ipynb"))


def _docs_build():
    spec = importlib.util.spec_from_file_location("platoon_docs_build", ROOT / "docs" / "build.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_notebooks_are_found():
    assert {"01_stability_analysis.ipynb", "05_interactive_explorers.ipynb"} <= set(NOTEBOOKS)


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_committed_without_outputs(name):
    nb = json.loads((ROOT / "notebooks" / name).read_text())
    dirty = [i for i, c in enumerate(nb["cells"]) if c.get("outputs") or c.get("execution_count")]
    assert dirty == [], f"{name}: cells {dirty} carry outputs"
    assert all(c.get("id") for c in nb["cells"]), f"{name}: cells without ids"


@pytest.mark.slow
@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_executes(name):
    pytest.importorskip("nbformat")
    pytest.importorskip("nbclient")
    nb, _ = _docs_build().executed_notebook(name)  # a failing cell raises RuntimeError
    errors = [
        o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
        if o.get("output_type") == "error"
    ]
    assert errors == []
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(c.get("execution_count") for c in code), f"{name}: not every cell ran"
