"""Sphinx configuration of the manual (``make docs-html``): Markdown pages (myst-parser) and API
pages from the docstrings (autodoc, numpydoc), built as docs.ros.org builds a Python package."""
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

project = 'backlash_control'
author = 'backlash_control developers'
extensions = ['myst_parser', 'sphinx.ext.autodoc', 'numpydoc']
source_suffix = {'.rst': 'restructuredtext', '.md': 'markdown'}
root_doc = 'index'
exclude_patterns = ['_build']
myst_heading_anchors = 3
html_theme = 'alabaster'
# a page wide enough for the reference tables and the 100-column --help blocks (the rest scrolls
# inside the page: _static/custom.css, which alabaster links by itself), a sidebar that holds the
# project's name on one line
html_theme_options = {'page_width': '1240px', 'sidebar_width': '250px'}
html_static_path = ['_static']
# numpydoc: no autosummary tables of members (autodoc lists them), no class-member cross tables
numpydoc_show_class_members = False
autodoc_member_order = 'bysource'
autodoc_typehints = 'none'
# The pages show figures and link result files that the tools write beside them.
html_extra_path = []
suppress_warnings = []
