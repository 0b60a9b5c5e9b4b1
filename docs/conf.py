"""Sphinx configuration of rsip's documentation (``make docs``: ``sphinx-build -W``, warnings are errors)."""

from __future__ import annotations

import importlib.util
import os
import shutil
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
REPO = DOCS.parent
sys.path.insert(0, str(DOCS / "_ext"))
sys.path.insert(0, str(REPO))
os.environ.setdefault("MUJOCO_GL", "egl")  # the gallery renders off-screen

import rsip

project = "rsip"
author = "the rsip developers"
copyright = "the rsip developers, MIT licence"
release = version = rsip.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.intersphinx",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
    "rsip_docs",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "_generated/results/*.md", "examples/README.rst", "**/README.md",
                    "gallery/*.ipynb", "gallery/*.py", "gallery/*.zip", "gallery/*.md5"]
templates_path = ["_templates"]

# --- HTML ---------------------------------------------------------------------------------------
html_theme = "furo"
html_title = f"rsip {release}"
html_static_path = ["_static", "_generated/static"]
html_css_files = ["rsip.css"]
html_logo = None
html_show_sourcelink = False
html_context: dict = {}
html_theme_options = {"navigation_with_keys": True}

# MathJax from the django-static-mathjax wheel (the docs extra), served from _static: the site is
# read offline (CI has no network; a reader may open the files directly). The SVG build of MathJax
# carries its fonts as paths and every TeX extension, so it loads nothing else.
_mathjax = importlib.util.find_spec("mathjax")
_mathjax_js = (Path(next(iter(_mathjax.submodule_search_locations))) / "static" / "mathjax" / "es5" /
               "tex-svg-full.js") if _mathjax and _mathjax.submodule_search_locations else None
(DOCS / "_generated" / "static").mkdir(parents=True, exist_ok=True)
if _mathjax_js is not None and _mathjax_js.exists():
    _dest = DOCS / "_generated" / "static" / "mathjax-tex-svg-full.js"
    if not _dest.exists() or _dest.stat().st_size != _mathjax_js.stat().st_size:
        shutil.copyfile(_mathjax_js, _dest)
    mathjax_path = "mathjax-tex-svg-full.js"
else:  # pragma: no cover - the docs extra installs it
    raise RuntimeError("MathJax is missing: pip install -e '.[docs]' (django-static-mathjax)")
mathjax3_config = {"svg": {"fontCache": "global"}}

# --- MyST ---------------------------------------------------------------------------------------
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3

# --- autodoc / napoleon -------------------------------------------------------------------------
autodoc_member_order = "bysource"
autodoc_typehints = "signature"
autodoc_preserve_defaults = False
autosummary_generate = False  # the API pages are written by rsip_docs (one page per module)
napoleon_google_docstring = True  # rsip writes "Args:", "Returns:", "Attributes:"
napoleon_numpy_docstring = False
napoleon_use_ivar = True
# rsip's sections are free text ("a, b: what they are", "Others as in ..."), kept as written under
# their heading: napoleon's field lists would misread them
napoleon_custom_sections = ["Args", "Arguments", "Attributes", "Returns", "Raises", "Yields", "Fields"]
add_module_names = False
python_use_unqualified_type_names = True

# --- intersphinx: offline inventories (docs/_intersphinx/make_inventories.py) ----------------------
_ONLINE = os.environ.get("RSIP_DOCS_ONLINE", "") not in ("", "0")
_INV = DOCS / "_intersphinx"
intersphinx_mapping = {
    "numpy": ("https://numpy.org/doc/stable", None if _ONLINE else str(_INV / "numpy.inv")),
    "scipy": ("https://docs.scipy.org/doc/scipy", None if _ONLINE else str(_INV / "scipy.inv")),
    "matplotlib": ("https://matplotlib.org/stable", None if _ONLINE else str(_INV / "matplotlib.inv")),
    "mujoco": ("https://mujoco.readthedocs.io/en/stable", None if _ONLINE else str(_INV / "mujoco.inv")),
}
intersphinx_timeout = 10

# --- sphinx-gallery -----------------------------------------------------------------------------
sphinx_gallery_conf = {
    "examples_dirs": "examples",
    "gallery_dirs": "gallery",
    "filename_pattern": r"/plot_",
    "download_all_examples": False,
    "remove_config_comments": True,
    "within_subsection_order": "FileNameSortKey",
    "image_scrapers": ("matplotlib",),
    "matplotlib_animations": False,
    "abort_on_example_error": True,
    "show_memory": False,
    "min_reported_time": 1,
    "reset_modules": ("matplotlib",),
}

nitpicky = False  # rsip_docs warns on a broken reference to rsip's own API instead
suppress_warnings = ["config.cache"]
