"""Sphinx configuration of the fastscc_ctrl documentation.

Build (from the repository root): ``python -m pip install -e '.[docs]'`` then
``python -m sphinx -W -b html docs docs/_build/html``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent / "_ext"))

from fastscc_ctrl import __version__  # noqa: E402

project = "fastscc_ctrl"
author = "fastscc_ctrl developers"
copyright = "2026, fastscc_ctrl developers"
release = __version__
version = ".".join(__version__.split(".")[:2])

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "numpydoc",
    "fastscc_tables",
]

templates_path = ["_templates"]
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store"]
root_doc = "index"

autosummary_generate = True
autosummary_imported_members = False
autodoc_default_options = {"members": True, "show-inheritance": True, "ignore-module-all": True}
autodoc_typehints = "none"
autodoc_member_order = "bysource"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

html_theme = "alabaster"
html_static_path = []
html_theme_options = {"description": "Control theory of fast focal-plane wavefront control",
                      "page_width": "1100px", "sidebar_width": "230px"}
