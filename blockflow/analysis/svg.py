"""The drawing of a diagram as SVG text, on a figure that pyplot never sees.

What a notebook shows for a diagram (``Diagram._repr_svg_``), and what a
file of the drawing holds. The drawing itself is :func:`~blockflow.analysis.drawing.draw`'s.
"""

from __future__ import annotations

import io

from .drawing import _check_diagram, _DiagramLike, draw, figure_size


def to_svg(diagram: _DiagramLike, *, title: str | None = None, show_types: bool = True) -> str:
    """The drawing of :func:`draw` as SVG text.

    The figure is a bare ``matplotlib.figure.Figure``, never registered with
    pyplot: nothing is left open, and a notebook shows no second picture.
    Text stays text (``svg.fonttype = "none"``): the block names can be
    searched and selected, and the file is smaller.

    Parameters
    ----------
    diagram : Diagram
    title : str, optional
        Default: ``"Diagram: N blocks, M wires"``.
    show_types : bool
        Show each block's type and description under its name.

    Returns
    -------
    str
        An SVG document.
    """
    import matplotlib  # here, not at the top: importing blockflow does not import matplotlib
    from matplotlib.figure import Figure

    _check_diagram("to_svg", diagram)
    fig = Figure(figsize=figure_size(diagram), layout="constrained")
    draw(diagram, fig.add_subplot(), title=title, show_types=show_types)
    out = io.StringIO()
    with matplotlib.rc_context({"svg.fonttype": "none", "svg.hashsalt": "blockflow"}):
        fig.savefig(out, format="svg", metadata={"Date": None})   # no date: the same diagram, the same text
    return out.getvalue()
