"""Every public function and class documents itself; functions with parameters name them.

A lighter form of python-control's docstring test: each public callable of the toolkit's
modules has a docstring, and a function that takes parameters has a numpydoc ``Parameters``
section mentioning each of them (``*args``/``**kwargs`` and ``self`` excepted), or says it takes
the same arguments as a named sibling.
"""
import importlib
import inspect
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
SKIP_MODULES = {"platoon.__main__"}


def _modules():
    for pkg in ("analysis", "platoon"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            name = ".".join(rel.parts)
            if name.endswith("__init__"):
                name = name[: -len(".__init__")]
            if any(part.startswith("_") and part != "__init__" for part in rel.parts):
                continue
            if name in SKIP_MODULES or ".commands." in name:
                continue
            yield name


def _public(module):
    names = getattr(module, "__all__", None)
    if names is None:
        names = [n for n in vars(module) if not n.startswith("_")]
    for n in names:
        obj = getattr(module, n, None)
        if (inspect.isfunction(obj) or inspect.isclass(obj)) and obj.__module__ == module.__name__:
            yield n, obj


def _check_function(qualname, func, problems):
    doc = inspect.getdoc(func) or ""
    if not doc.strip():
        problems.append(f"{qualname}: no docstring")
        return
    try:
        sig = inspect.signature(func)
    except (TypeError, ValueError):
        return
    params = [
        p.name for p in sig.parameters.values()
        if p.name not in ("self", "cls") and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
    ]
    if re.search(r"same (arguments|parameters)", doc, flags=re.I):
        return  # documented by reference to a sibling with the same signature
    if params and "Parameters" not in doc:
        problems.append(f"{qualname}: parameters {params} but no 'Parameters' section")
        return
    for p in params:
        if not re.search(rf"\b{re.escape(p)}\b", doc):
            problems.append(f"{qualname}: parameter {p!r} not documented")


@pytest.mark.parametrize("modname", list(_modules()))
def test_public_api_is_documented(modname):
    module = importlib.import_module(modname)
    problems = []
    if not (module.__doc__ or "").strip():
        problems.append(f"{modname}: no module docstring")
    for name, obj in _public(module):
        qual = f"{modname}.{name}"
        if inspect.isfunction(obj):
            _check_function(qual, obj, problems)
        else:
            if not (inspect.getdoc(obj) or "").strip():
                problems.append(f"{qual}: no docstring")
            for mname, meth in vars(obj).items():
                if mname.startswith("_") or not inspect.isfunction(meth):
                    continue
                _check_function(f"{qual}.{mname}", meth, problems)
    assert problems == [], "\n".join(problems)
