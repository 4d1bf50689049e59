"""Sphinx configuration of blockflow's documentation site.

Build it from the repository root with ``sphinx-build docs docs/_build/html``
(``-W --keep-going`` as the tests do, to turn every warning into an error;
``-D plot_gallery=0`` to show the examples without running them).
Pages are Markdown (myst-parser), the references are generated from the
numpydoc docstrings (autodoc + numpydoc), and the example gallery is built by
sphinx-gallery from ``examples/``, executing the fast examples only.
"""

from __future__ import annotations

import ast
import re
import shutil
import sys
import warnings
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
# autodoc imports blockflow and blocks, the gallery imports examples: the repository root first.
sys.path.insert(0, str(ROOT))

import blockflow  # noqa: E402

project = "blockflow"
author = "the blockflow authors"
copyright = "the blockflow authors"
release = blockflow.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
    "numpydoc",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store", "gallery/*.ipynb", "gallery/*.py", "gallery/*.zip",
                    "gallery/*.json"]
myst_heading_anchors = 3

html_theme = "furo"
html_title = "blockflow"
html_static_path: list[str] = []

# -- autodoc and numpydoc -------------------------------------------------------------------------
autodoc_member_order = "bysource"
autodoc_typehints = "none"          # the numpydoc Parameters sections give the types, in words
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

# -- the example gallery --------------------------------------------------------------------------
#: The examples the gallery executes, measured (``python examples/NAME.py --out DIR`` on the shared
#: 2-core machine, process start included; inside the build): bouncing_ball 2.7 s (0.7 s), thermostat
#: 3.5 s (0.4 s), rohrs_linear_analysis 5.9 s (2.8 s) and the flagship mrac 21 s (20 s). Not executed,
#: shown as code: digital_mrac.py (36 s), rohrs_map.py (minutes) and mrac_reference.py (a module, no
#: script); their figures are the committed ones in docs/figures/, on the pages that discuss them.
EXECUTED = ("bouncing_ball", "thermostat", "rohrs_linear_analysis", "mrac")


def example_argv(gallery_conf: dict, script_vars: dict) -> list[str]:
    """The command line an executed example gets: its figures go under the build directory.

    sphinx-gallery runs each example as ``__main__`` in ``examples/``, where
    ``--out figures`` (the examples' default) would write into the source
    tree; ``--out`` points into the build's output folder instead. It also
    blanks the module's ``__doc__`` (the examples' ``argparse`` description
    reads it) and leaves ``__file__`` undefined (``rohrs_linear_analysis``
    reads it): both are given back, as Python gives them to a script.
    """
    src = Path(script_vars["src_file"])
    script_vars["example_globals"]["__doc__"] = ast.get_docstring(ast.parse(src.read_text())) or ""
    script_vars["example_globals"]["__file__"] = str(src)
    return ["--out", str(Path(_OUTDIR[0]) / "_example_figures" / src.stem)]


_OUTDIR: list[str] = []


def example_figures(block, block_vars: dict, gallery_conf: dict) -> str:
    """An image scraper: the PNG files an executed example wrote into its ``--out`` folder.

    The examples save their figures and close them, so sphinx-gallery's
    matplotlib scraper finds none; this one shows what the script wrote
    (copied where sphinx-gallery keeps the gallery's images).
    """
    from sphinx_gallery.scrapers import figure_rst

    out = Path(_OUTDIR[0]) / "_example_figures" / Path(block_vars["src_file"]).stem
    shown = []
    # The iterator makes as many image paths as asked for: the files decide.
    for png, target in zip(sorted(out.glob("*.png")), block_vars["image_path_iterator"], strict=False):
        shutil.copyfile(png, target)
        shown.append(target)
    return figure_rst(shown, gallery_conf["src_dir"])


sphinx_gallery_conf = {
    "examples_dirs": str(ROOT / "examples"),
    "gallery_dirs": "gallery",
    "filename_pattern": "/(" + "|".join(map(re.escape, EXECUTED)) + r")\.py$",
    "ignore_pattern": r"__init__\.py",
    "reset_argv": example_argv,
    "image_scrapers": (example_figures,),
    "download_all_examples": False,
    "remove_config_comments": True,
    "show_memory": False,
    "show_signature": False,
    "within_subsection_order": "FileNameSortKey",
    "abort_on_example_error": False,
    "only_warn_on_example_error": False,
    "write_computation_times": False,       # no sg_execution_times.rst in the source tree
}
# sphinx_gallery_conf holds a function (reset_argv), so Sphinx cannot pickle the configuration: every
# build starts afresh, which is what the tests want anyway.
suppress_warnings = ["config.cache"]
# numpydoc warns (Python warnings, not Sphinx's) about the sections it does not know, before
# ports_and_states below has turned them into rubrics for the page.
warnings.filterwarnings("ignore", message=r"Unknown section (Ports|States)", category=UserWarning)

# -- Ports and States ----------------------------------------------------------------------------
_EXTRA_SECTIONS = ("Ports", "States")


def _is_header(lines: list[str], k: int) -> bool:
    """A numpydoc section header at line ``k``: a title at the left margin, dashes under it."""
    return (k + 1 < len(lines) and bool(lines[k].strip()) and not lines[k].startswith(" ")
            and bool(lines[k + 1].strip()) and set(lines[k + 1].strip()) == {"-"})


def ports_and_states(app, what, name, obj, options, lines: list[str]) -> None:
    """Render the block library's ``Ports`` and ``States`` sections, which numpydoc does not know.

    numpydoc drops sections it does not know. Before it runs, each such
    section is cut out and put back as a rubric with a bullet list at the end
    of the extended summary (before the first numpydoc section), where
    numpydoc keeps rst as written.
    """
    sections, rest, i = [], [], 0
    while i < len(lines):
        if _is_header(lines, i) and lines[i].strip() in _EXTRA_SECTIONS:
            title, i = lines[i].strip(), i + 2
            body = []
            while i < len(lines) and not _is_header(lines, i):
                body.append(lines[i])
                i += 1
            sections.append((title, body))
        else:
            rest.append(lines[i])
            i += 1
    if not sections:
        return
    first = next((k for k in range(len(rest)) if _is_header(rest, k)), len(rest))
    rendered: list[str] = []
    for title, body in sections:
        rendered += [f".. rubric:: {title}", ""]
        for line in body:
            if not line.strip():
                continue
            if line.startswith(" "):            # a description's next line: under the bullet's text
                rendered.append("  " + line.strip())
            else:
                entry, _, text = line.partition(" : ")
                rendered.append(f"* **{entry.strip()}** : {text.strip()}" if text else f"* {line.strip()}")
        rendered.append("")
    lines[:] = rest[:first] + [""] + rendered + rest[first:]


def _remember_outdir(app) -> None:
    _OUTDIR[:] = [app.outdir]


def setup(app):
    # Before sphinx-gallery's builder-inited handler, which executes the examples.
    app.connect("builder-inited", _remember_outdir, priority=100)
    # Before numpydoc's handler (priority 500), which would drop the sections.
    app.connect("autodoc-process-docstring", ports_and_states, priority=400)
    return {"parallel_read_safe": True}
