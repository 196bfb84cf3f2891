"""Docstring examples run: a doctest pass over every public module, and the sweep spec example.

Every ``>>>`` example in :mod:`analysis` and :mod:`platoon` is executed (``doctest``, with
``ELLIPSIS`` and ``NORMALIZE_WHITESPACE``); the TOML example of the :mod:`platoon.sweep`
module docstring is parsed and its first case loaded, so its keys are keys the scenarios have.
"""
import doctest
import importlib
import pathlib
import re
import tomllib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE


def _modules_with_examples():
    for pkg in ("analysis", "platoon"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            if any(part.startswith("_") and part != "__init__" for part in rel.parts):
                continue
            if ">>>" in path.read_text():
                name = ".".join(rel.parts)
                yield name[: -len(".__init__")] if name.endswith(".__init__") else name


MODULES = list(_modules_with_examples())


def test_there_are_examples():
    assert len(MODULES) >= 5, MODULES


@pytest.mark.parametrize("modname", MODULES)
def test_docstring_examples_run(modname):
    module = importlib.import_module(modname)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=FLAGS)
    tests = [t for t in finder.find(module, module.__name__) if t.examples]
    assert tests, f"{modname} has '>>>' in its source but doctest finds no example"
    for test in tests:
        runner.run(test, clear_globs=True)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {modname}"


def test_sweep_spec_example_uses_keys_the_scenarios_have():
    from platoon import sweep
    from platoon.config import load_scenario

    doc = sweep.__doc__
    block = re.search(r"::\n\n((?:    .*\n|\n)+)", doc).group(1)
    text = "\n".join(line[4:] for line in block.splitlines())
    spec = sweep.load_sweep(tomllib.loads(text))
    assert spec.grid and spec.samples
    first = {**spec.overrides, **{k: v[0] for k, v in spec.grid.items()},
             **{k: v[0] for k, v in spec.samples.items()}}
    # Every key of the example is a scenario key (load_scenario rejects unknown keys).
    for key, value in first.items():
        load_scenario(spec.base, overrides={key: value})
    load_scenario(spec.base, overrides=first)
