"""Sphinx configuration of the flexform-drake API reference (``make docs``; warnings are errors)."""

import os
import re
import sys

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
sys.path.insert(0, ROOT)
os.environ.setdefault("MPLBACKEND", "Agg")

project = "flexform-drake"
author = "the flexform-drake authors"
copyright = "2026, the flexform-drake authors"  # noqa: A001 - Sphinx's name

extensions = ["sphinx.ext.autodoc", "sphinx.ext.napoleon"]
napoleon_google_docstring = True
napoleon_numpy_docstring = False
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False}
autodoc_member_order = "bysource"
autodoc_typehints = "none"  # the signatures show the names; types are in the docstrings
default_role = "code"  # `x` and ``x`` both read as code, as the docstrings use them
exclude_patterns = ["_build"]
html_theme = "alabaster"
html_title = "flexform-drake API reference"
napoleon_use_ivar = True  # "Attributes:" sections as fields, not a second description of each attribute

# The docstrings are plain text with mathematical notation: |x| is an absolute value and *x* a
# product or emphasis. Escape the bars outside inline literals, so that reStructuredText does not
# read |x| as a substitution reference.
_LITERAL = re.compile(r"(``.*?``)")


def _escape_bars(app, what, name, obj, options, lines):
    for k, line in enumerate(lines):
        parts = _LITERAL.split(line)
        lines[k] = "".join(p if p.startswith("``") else p.replace("|", r"\|") for p in parts)


def setup(app):
    app.connect("autodoc-process-docstring", _escape_bars)
