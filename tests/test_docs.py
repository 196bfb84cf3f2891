"""The documentation site builds with no warning, covers the code, and its figures are current.

The build is the documented command (``python -m sphinx -W --keep-going -b html docs
docs/_build/html``); it executes the notebooks into ``docs/executed/`` first, and
``tests/test_notebooks.py`` (later in the run) reuses those executed copies.
"""
import argparse
import importlib
import importlib.util
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
HTML = DOCS / "_build" / "html"


def _load(name):
    spec = importlib.util.spec_from_file_location(f"platoon_docs_{name}", DOCS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# ---------------------------------------------------------------------------------------------
# Committed figures and their provenance
# ---------------------------------------------------------------------------------------------

def test_committed_figures_are_current():
    problems = _load("make_figures").check()
    assert problems == [], (
        "docs/figures/ was made by code that has changed since; regenerate with "
        "`python docs/make_figures.py` (about two minutes) and commit docs/figures/:\n"
        + "\n".join(problems[:40])
    )


def test_provenance_ignores_docstrings_comments_and_new_code(tmp_path):
    mf = _load("make_figures")
    src = tmp_path / "m.py"
    base = (
        'X = 1\n__all__ = ["f"]\n\n'
        'class C:\n    """Doc."""\n    a: int = 1\n\n    def m(self):\n        return self.a\n\n'
        'def f(x):\n    """Doc."""\n    return x + X  # comment\n'
    )
    src.write_text(base)
    ref = mf.module_items(src)
    assert set(ref) == {"=X", "class:C", "def:C.m", "def:f"}
    src.write_text(base.replace('"""Doc."""', '"""Other words."""').replace("# comment", "# other")
                   .replace('__all__ = ["f"]', '__all__ = ["f", "g"]')
                   + "\n\ndef g():\n    return 2\n\nY = 3\n")
    now = mf.module_items(src)
    assert all(now[k] == ref[k] for k in ref)  # docstrings, comments, __all__, new names: same
    for old, new, key in [("return x + X", "return x - X", "def:f"), ("a: int = 1", "a: int = 2", "class:C"),
                          ("X = 1", "X = 2", "=X"), ("return self.a", "return -self.a", "def:C.m")]:
        src.write_text(base.replace(old, new))
        changed = mf.module_items(src)
        assert [k for k in ref if changed[k] != ref[k]] == [key]


def test_check_reports_an_edited_function(tmp_path):
    mf = _load("make_figures")
    record = {"code": {"docs/make_figures.py:def:check": "0" * 20,
                       "docs/make_figures.py:def:no_such_function": "0" * 20,
                       "docs/no_such_module.py:def:f": "0" * 20},
              "data": {"README.md": "0" * 20}, "figures": {}}
    problems = mf.check(record)
    assert problems == [
        "docs/make_figures.py:def:check changed",
        "docs/make_figures.py:def:no_such_function no longer exists",
        "docs/no_such_module.py was removed (it ran when the figures were made)",
        "README.md changed",
    ]


def test_readme_shows_the_figures_near_its_top():
    mf = _load("make_figures")
    text = (ROOT / "README.md").read_text()
    top = text.split("\n## ", 1)[0]
    for name in mf.README_FIGURES:
        assert f"docs/figures/{name}" in top, f"README's top does not show {name}"
        assert (DOCS / "figures" / name).is_file()


# ---------------------------------------------------------------------------------------------
# The site
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def site():
    build = _load("build")
    # The notebooks run here, in the test process (as tests/test_notebooks.py runs them): run
    # from inside the Sphinx subprocess, whose output this test captures, notebook 05's kernel
    # was seen to finish a cell whose reply never reached the client. Sphinx then reuses them.
    build.ensure_executed()
    out = subprocess.run(build.SPHINX_COMMAND, cwd=ROOT, capture_output=True, text=True,
                         stdin=subprocess.DEVNULL)
    log = out.stdout + out.stderr
    # Sphinx's own warnings and errors (-W makes them fatal too); the notebook kernels' log
    # lines ("[IPKernelApp] WARNING | ...") are not the site's.
    warnings = [ln for ln in log.splitlines()
                if any(w in ln for w in ("WARNING", "ERROR", "CRITICAL"))
                and not ln.startswith("[IPKernelApp]")]
    assert out.returncode == 0 and not warnings, "docs build failed:\n" + "\n".join(warnings or [log[-3000:]])
    return HTML


def _all_parsers(parser):
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _all_parsers(sub)


def test_every_command_and_option_is_in_the_cli_reference(site):
    from platoon.cli import build_parser

    html = (site / "cli.html").read_text()
    parsers = list(_all_parsers(build_parser()))
    assert len(parsers) > 5
    for p in parsers:
        assert f'id="cli-{p.prog.replace(" ", "-")}"' in html, f"{p.prog} missing from cli.html"
        for action in p._actions:
            for flag in action.option_strings:
                assert flag in html, f"{p.prog} {flag} missing from cli.html"


def test_every_public_name_has_a_reference_page(site):
    docs_ext = _load("_ext/platoon_docs")
    missing = []
    for modname in docs_ext.public_modules(ROOT):
        if not (site / "api" / "generated" / f"{modname}.html").is_file():
            missing.append(modname)
            continue
        module = importlib.import_module(modname)
        for name in getattr(module, "__all__", []):
            obj = getattr(module, name, None)
            if callable(obj) and getattr(obj, "__module__", None) == modname:
                if not (site / "api" / "generated" / f"{modname}.{name}.html").is_file():
                    missing.append(f"{modname}.{name}")
    assert missing == []


def test_every_notebook_is_rendered_with_its_outputs(site):
    for nb in sorted((ROOT / "notebooks").glob("*.ipynb")):
        page = site / "executed" / f"{nb.stem}.html"
        assert page.is_file(), f"{nb.name} is not on the site"
        assert "<img" in page.read_text(), f"{nb.name}: no figure on its page"


def test_every_readme_section_is_on_the_site(site):
    ext = _load("_ext/platoon_docs")
    sources = "".join(p.read_text() for p in DOCS.rglob("*.md")
                      if not {"_build", "_generated", "more", "executed"} & set(p.relative_to(DOCS).parts))
    sections = ext.readme_sections(ROOT)
    assert len(sections) > 4
    for heading in sections:
        name = ext.slug(heading)
        written = f"_generated/readme/{name}.md" in sources
        auto = (site / "guide" / "more" / f"{name}.html").is_file()
        assert written != auto, f"README section {heading!r}: page {written=} {auto=}"


def test_a_new_readme_section_gets_a_page_of_its_own(tmp_path):
    ext = _load("_ext/platoon_docs")
    (tmp_path / "README.md").write_text("# t\n\nintro\n\n## Known one\n\ntext A\n\n## Brand new: thing\n\ntext B\n")
    docs = tmp_path / "docs"
    (docs / "guide").mkdir(parents=True)
    (docs / "guide" / "known.md").write_text("```{include} ../_generated/readme/known-one.md\n```\n")
    assert ext.write_readme_sections(docs) == ["Brand new: thing"]
    assert (docs / "_generated" / "readme" / "known-one.md").read_text() == "text A\n"
    page = (docs / "guide" / "more" / "brand-new-thing.md").read_text()
    assert page.startswith("# Brand new: thing") and "_generated/readme/brand-new-thing.md" in page
    assert "more/brand-new-thing" in (docs / "_generated" / "guide_more.md").read_text()
    (docs / "guide" / "new.md").write_text("```{include} ../_generated/readme/brand-new-thing.md\n```\n")
    assert ext.write_readme_sections(docs) == []  # a hand-written page took it over
    assert not (docs / "guide" / "more" / "brand-new-thing.md").exists()
    assert (docs / "_generated" / "guide_more.md").read_text() == ""


def test_docstring_bars_are_escaped_outside_literals():
    ext = _load("_ext/platoon_docs")
    lines = ["limit |omega| <= w_max (rad/s)", "``|x|`` and `|y|` stay", "| a | b |", "no bars"]
    ext.escape_bars(None, None, None, None, None, lines)
    assert lines == ["limit \\|omega\\| <= w_max (rad/s)", "``|x|`` and `|y|` stay", "| a | b |", "no bars"]


def test_claims_page_shows_every_claim_and_figure(site):
    import json

    claims = json.loads((DOCS / "figures" / "claims.json").read_text())["claims"]
    html = (site / "claims.html").read_text()
    for i, c in enumerate(claims, 1):
        assert f'id="claim-{i}"' in html
        if c.get("figure"):
            assert c["figure"] in html


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))


def test_provenance_ignores_machine_files():
    mf = _load("make_figures")
    assert mf._machine_file("/r/platoon/__pycache__/kernels._gate_rows-454.py311.nbi")
    assert mf._machine_file("/r/platoon_toolkit.egg-info/entry_points.txt")
    assert not mf._machine_file("/r/platoon/scenarios/metro.toml")
