"""Sphinx configuration of the sb3-dsac documentation (MyST Markdown, Read the Docs theme)."""

import os
import sys
from pathlib import Path

# The package is imported from this checkout, as sb3-contrib's docs do
sys.path.insert(0, os.path.abspath(".."))

__version__ = (Path(__file__).parent.parent / "sb3_dsac" / "version.txt").read_text().strip()

project = "sb3-dsac"
copyright = "2026, sb3-dsac contributors"
author = "sb3-dsac contributors"
version = __version__
release = __version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx-mathjax-offline",  # MathJax ships with the built site: the formulas render offline too
    "sphinx.ext.intersphinx",
    "sphinx.ext.viewcode",
    "myst_parser",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
master_doc = "index"
language = "en"
# scores.md, q_bias.md and swimmer_100k/scores.md are tables that the guides include
exclude_patterns = [
    "_build",
    "README.md",
    "results/scores.md",
    "results/q_bias.md",
    "results/swimmer_100k/*.md",
]
# The generated results pages put their protocols' tables under level-3 headings
suppress_warnings = ["myst.header"]

autodoc_typehints = "description"
autodoc_member_order = "bysource"

# Each mapping tries the live inventory first and falls back to a copy in _intersphinx/, built
# from the projects' own documentation sources, so that an offline build stays warning-free
intersphinx_mapping = {
    "stable_baselines3": ("https://stable-baselines3.readthedocs.io/en/master/", (None, "_intersphinx/stable_baselines3.inv")),
    "gymnasium": ("https://gymnasium.farama.org/", (None, "_intersphinx/gymnasium.inv")),
}
intersphinx_timeout = 5
# References that none of the inventories resolves stay plain text instead of failing the build
nitpicky = False

myst_heading_anchors = 4
myst_enable_extensions = ["colon_fence", "deflist", "dollarmath", "fieldlist", "attrs_inline"]

html_theme = "sphinx_rtd_theme"
html_title = f"sb3-dsac {__version__}"
html_static_path = ["_static"]
html_css_files = ["css/custom.css"]
