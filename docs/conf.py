"""Sphinx configuration of the platoon-toolkit site.

Build (from the repository root): ``python -m sphinx -W --keep-going -b html docs docs/_build/html``
(the same as ``python docs/build.py``). The notebooks are executed headless into
``docs/executed/`` first, reusing the copies the test suite wrote (see ``docs/build.py``).
"""
import os
import pathlib
import sys

DOCS = pathlib.Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(DOCS / "_ext"))
sys.path.insert(0, str(DOCS))
os.environ.setdefault("MPLBACKEND", "Agg")

import build as _build  # noqa: E402  (docs/build.py)
import platoon_docs  # noqa: E402

_build.ensure_executed()
platoon_docs.write_api_index(DOCS)
platoon_docs.refresh_api_stubs(DOCS)
platoon_docs.write_claims_page(DOCS)
platoon_docs.write_cli_page(DOCS)
platoon_docs.write_readme_sections(DOCS)

project = "platoon-toolkit"
author = "platoon-toolkit contributors"
copyright = "platoon-toolkit contributors, MIT licence"
try:
    import platoon

    release = version = platoon.__version__
except ImportError:  # pragma: no cover
    release = version = "0"

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "sphinx.ext.intersphinx",
    "numpydoc",
    "myst_nb",
    "sphinx_design",
    "platoon_docs",
]

source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
root_doc = "index"
exclude_patterns = ["_build", "_generated", "Thumbs.db", ".DS_Store", "**.ipynb_checkpoints",
                    "executed/*.tmp"]
templates_path = ["_templates"]

# --- API reference: autosummary pages from the docstrings (numpydoc) --------------------------
autosummary_generate = True
autosummary_ignore_module_all = False  # a module's __all__ says what it documents
autosummary_imported_members = False
autodoc_default_options = {"member-order": "bysource"}
autodoc_typehints = "none"  # numpydoc sections carry the types, with units and shapes
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
numpydoc_validation_checks = set()

# --- Notebooks: executed beforehand (docs/build.py), never during the build ------------------
nb_execution_mode = "off"
nb_output_stderr = "remove"
nb_merge_streams = True
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3
suppress_warnings = ["myst.header", "mystnb.unknown_mime_type"]

intersphinx_mapping = {}  # offline builds: no inventories fetched

html_theme = "pydata_sphinx_theme"
html_title = "platoon-toolkit"
html_static_path = ["_static"]
html_css_files = ["platoon.css"]
# Pages without sub-pages get no (empty) left sidebar.
html_sidebars = {name: [] for name in ("index", "getting-started", "claims", "notebooks", "cli",
                                        "design", "ARCHITECTURE", "api/index")}
html_theme_options = {
    "navigation_depth": 2,
    "show_toc_level": 2,
    "secondary_sidebar_items": ["page-toc"],
    "footer_start": ["copyright"],
    "footer_end": [],
}
html_show_sourcelink = False
