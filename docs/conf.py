"""Sphinx configuration of the docs site (`make docs`; the suite builds it with warnings as errors)."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

project = "dels3d"
author = "the dels3d developers"
# the version package.xml gives, which CHANGELOG.rst follows
version = release = re.search(r"<version>([^<]+)</version>", (ROOT / "package.xml").read_text()).group(1)

extensions = ["myst_parser"]
source_suffix = {".md": "markdown"}
myst_enable_extensions = ["colon_fence", "dollarmath", "deflist"]
myst_heading_anchors = 3          # [text](page.md#a-heading) links to a heading, checked like a page
exclude_patterns = ["_build"]
nitpicky = True
html_theme = "furo"
html_title = f"dels3d {release}"
html_static_path: list[str] = []
