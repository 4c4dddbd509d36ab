"""Sphinx configuration: the docs as rosdoc2 expects them (docs/ with a conf.py), in MyST Markdown.

python -m sphinx -W -b html docs docs/_build/html      # warnings are errors, as in test_docs.py
"""

from __future__ import annotations

project = "flexjoint_ros"
author = "flexjoint_ros maintainers"
copyright = "flexjoint_ros maintainers, Apache-2.0"

extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.napoleon"]
source_suffix = {".md": "markdown"}
master_doc = "index"
exclude_patterns = ["_build"]
# GitHub's heading anchors, so that a page's #section links work here and on the repository alike.
myst_heading_anchors = 3
myst_enable_extensions = ["dollarmath"]

autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False}
autodoc_typehints = "description"
autodoc_member_order = "bysource"
# Imported for its docstrings only: the nodes need rclpy, which the pip venv has and a colcon
# workspace sources; nothing is started.
html_theme = "alabaster"
html_static_path: list[str] = []
