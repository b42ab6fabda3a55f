"""Sphinx configuration of the fbl-drake docs: ``sphinx-build -W docs docs/_build/html``."""

import re

project = "fbl-drake"
author = "fbl-drake authors"
copyright = "fbl-drake authors"  # noqa: A001 (Sphinx's name)
release = "0.1.0"

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",  # Google (Args:) and numpydoc (Parameters) docstrings
    "myst_parser",  # the Markdown pages
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build", "tutorial.ipynb"]

napoleon_google_docstring = True
napoleon_numpy_docstring = True
napoleon_use_rtype = False
# The systems document their ports in a "Ports:" section, written like "Args:".
napoleon_custom_sections = [("Ports", "params_style")]
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "signature"
# Only the library's own docstrings (an override of a Gymnasium or Drake method without one
# would show the base's text, whose markup is not this project's).
autodoc_inherit_docstrings = False
myst_heading_anchors = 3
# Dollar signs and arrows in the Markdown pages are text, not math.
myst_enable_extensions = ["colon_fence"]

html_theme = "alabaster"
html_title = "fbl-drake"


_BAR = re.compile(r"(?<!\\)\|")


def _escape_bars(app, what, name, obj, options, lines) -> None:
    """Docstrings write |gamma| for a sum of entries and |x| for a norm: plain text, not
    reStructuredText substitutions. Bars are escaped outside tables and line blocks."""
    for i, line in enumerate(lines):
        if not line.lstrip().startswith(("|", "+")):
            lines[i] = _BAR.sub(r"\\|", line)


def setup(app) -> None:
    app.connect("autodoc-process-docstring", _escape_bars)
