"""Sphinx configuration: MyST Markdown pages, autodoc for the API, and two directives of our own
(``docs/_ext/param_reach_docs.py``: env pages from the env docstrings, model cards from model.json).

    sphinx-build -W --keep-going -b html docs docs/_build/html
"""

from __future__ import annotations

import os
import sys
from importlib import metadata
from pathlib import Path

DOCS = Path(__file__).resolve().parent
sys.path[:0] = [str(DOCS.parent), str(DOCS / "_ext")]
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # nothing here opens a window

project = "param-reach"
author = "the param-reach maintainers"
copyright = "2026, the param-reach maintainers"  # noqa: A001 (Sphinx's name)
release = metadata.version("param-reach")
version = release

extensions = ["myst_parser", "sphinx.ext.autodoc", "param_reach_docs"]
source_suffix = {".md": "markdown"}
exclude_patterns = ["_build", "examples"]
myst_enable_extensions = ["colon_fence"]
myst_heading_anchors = 3

autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "show-inheritance": False}

html_theme = "furo"
html_title = f"param-reach {release}"
html_static_path: list[str] = []
