"""Sphinx configuration of the lbmpc API reference (``make docs``).

The reference is generated from the docstrings (numpydoc style) by ``sphinx.ext.autodoc``
and ``numpydoc``, and built with warnings as errors. The build needs no network:
intersphinx has no inventories to fetch unless ``LBMPC_INTERSPHINX=1`` is set (then links
to Python, NumPy and SciPy are made from their published inventories, downloaded at build
time).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "src"))  # the checkout's package, installed or not

import lbmpc  # noqa: E402

project = "lbmpc"
author = "the lbmpc developers"
copyright = "2026, the lbmpc developers"
release = lbmpc.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.intersphinx",
    "sphinx.ext.viewcode",
    "numpydoc",
]

exclude_patterns = ["_build"]
templates_path: list[str] = []
html_theme = "alabaster"
html_static_path: list[str] = []
html_title = f"lbmpc {release} API reference"
html_theme_options = {"page_width": "1240px", "sidebar_width": "250px"}

# autodoc: members in source order. No type hints in the signatures (as SciPy's reference):
# the numpydoc sections give the types, and the hints' aliases (ArrayLike, FloatArray)
# would print expanded.
autodoc_default_options = {
    "members": True,
    "member-order": "bysource",
    "show-inheritance": True,
}
autodoc_typehints = "none"
autodoc_class_signature = "mixed"
autoclass_content = "class"
autodoc_preserve_defaults = True

# numpydoc: no autosummary tables of members (autodoc lists them), no type cross-refs guessed.
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
numpydoc_attributes_as_param_list = True

# intersphinx: off line by default (no mapping, nothing downloaded).
intersphinx_mapping: dict[str, tuple[str, str | None]] = {}
if os.environ.get("LBMPC_INTERSPHINX") == "1":
    intersphinx_mapping = {
        "python": ("https://docs.python.org/3", None),
        "numpy": ("https://numpy.org/doc/stable", None),
        "scipy": ("https://docs.scipy.org/doc/scipy", None),
    }
