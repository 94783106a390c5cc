"""Sphinx configuration of the sb3_raif documentation (``make docs``; warnings are errors)."""

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MUJOCO_GL", "egl")

project = "sb3_raif"
author = "sb3_raif developers"
copyright = "2026, sb3_raif developers"
release = (ROOT / "sb3_raif" / "version.txt").read_text().strip()
version = release

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.viewcode",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
# results/: report files (table.md) that results.md shows; not pages of their own.
exclude_patterns = ["_build", "results/**/*.md"]
# The Markdown pages are also read on GitHub: headings get anchors for cross-page links.
myst_heading_anchors = 3
myst_enable_extensions = ["colon_fence"]

autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_typehints_description_target = "documented"
autodoc_default_options = {"show-inheritance": True}

html_theme = "sphinx_rtd_theme"
html_static_path = ["_static"]
html_title = f"sb3_raif {release}"
