r"""The manual of torch_unisoma (Sphinx): ``make docs`` builds it into ``docs/_build/html``
with warnings as errors. The manifest's key reference is generated from the code that
checks a manifest, and the command line's page from its parser, so neither can drift."""
import os
import sys

sys.path.insert(0, os.path.abspath(".."))

import torch_unisoma  # noqa: E402
from torch_unisoma.datasets.manifest import manifest_reference  # noqa: E402

project = "torch_unisoma"
author = "the torch_unisoma developers"
copyright = "2026, the torch_unisoma developers"
release = torch_unisoma.__version__
version = release

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "sphinxarg.ext",
    "sphinx-mathjax-offline",        # MathJax served from the built site: no CDN
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build", "_static", "_generated"]
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3
html_theme = "furo"
html_title = f"torch_unisoma {release}"
html_static_path = ["_static/css"]  # its files land in the site's _static/
html_css_files = ["math.css"]
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "none"          # the docstrings' Args say each type, in words a reader reads
autosummary_generate = False
napoleon_google_docstring = True
napoleon_numpy_docstring = False
# the package's docstrings name torch's and PyG's classes, which this manual does not hold
nitpicky = False
suppress_warnings = ["myst.header"]


def _cell(value) -> str:
    if value is None:
        return "–"
    return f"`{value!r}`".replace("|", "\\|")


def write_manifest_reference(app) -> None:
    r"""``_generated/manifest_keys.md``: every key, its default and what it must be."""
    rows = manifest_reference()
    lines = ["| section | key | default | must be |", "|---|---|---|---|"]
    for r in rows:
        required = r["default"] is None and (r["key"] in ("file", "deformable", "folders"))
        default = "required" if required else _cell(r["default"])
        lines.append(f"| `[{r['section']}]` | `{r['key']}` | {default} | {r['expected'].replace('|', '/')} |")
    folder = os.path.join(app.srcdir, "_generated")
    os.makedirs(folder, exist_ok=True)
    text = "\n".join(lines) + "\n"
    path = os.path.join(folder, "manifest_keys.md")
    if not os.path.exists(path) or open(path).read() != text:     # unchanged: no rebuild
        with open(path, "w") as f:
            f.write(text)


def setup(app):
    app.connect("builder-inited", write_manifest_reference)
