"""matplotlib helpers: signals and states against time, labelled by name."""

from __future__ import annotations

from collections.abc import Sequence

from ..errors import ParameterError


def _prepare(result, names, ax, labels, what: str):
    """Names as a list, the figure and axes to draw on, and one label per line."""
    import matplotlib.pyplot as plt

    if isinstance(names, str):
        names = [names]
    elif isinstance(names, (list, tuple)) and all(isinstance(n, str) for n in names) and names:
        names = list(names)
    else:
        raise ParameterError(f"{what}: names got {names!r}, expected a signal or state name, or a non-empty list "
                             "of them")
    auto = [label for name in names for label in result.labels_of(name)]
    if labels is None:
        labels = auto
    elif isinstance(labels, (list, tuple)) and all(isinstance(lbl, str) for lbl in labels):
        labels = list(labels)
    else:
        raise ParameterError(f"{what}: labels got {labels!r}, expected a list of strings, one per line ({auto})",
                             name="labels", value=labels)
    if len(labels) != len(auto):
        raise ParameterError(f"{what}: {len(labels)} labels given for {len(auto)} lines ({auto})",
                             name="labels", value=labels)
    if ax is None:
        fig, ax = plt.subplots(figsize=(8, 4), layout="constrained")
    else:
        fig = ax.figure
    return names, fig, ax, labels


def _decorate(ax, names, title, ylabel) -> None:
    ax.set_xlabel("t (s)")
    ax.set_ylabel(ylabel if ylabel is not None else (names[0] if len(names) == 1 else "value"))
    ax.set_title(title if title is not None else ", ".join(names))
    ax.grid(True, alpha=0.3)
    if ax.get_legend_handles_labels()[0]:       # a result with no samples draws no labelled line
        ax.legend(loc="best")


def plot_result(result, names: str | Sequence[str], ax=None, *, title: str | None = None,
                labels: Sequence[str] | None = None, ylabel: str | None = None, **line_options):
    """Plot signals (``"block.port"``) or states (``"adapter"``) of ``result`` against t.

    Parameters
    ----------
    result : SimulationResult
    names : str or sequence of str
        What to plot; a port or state of width k gives k lines (for a batch
        result, k groups of thin lines, one per path or variant).
    ax : matplotlib Axes, optional
        Where to draw; a new figure is made when omitted.
    title : str, optional
        Axes title (default: the names).
    labels : sequence of str, optional
        Legend labels, one per line, in place of the names.
    ylabel : str, optional
        The y label (default: the name when there is one, else "value").
    **line_options
        Passed to ``Axes.plot`` (``color``, ``linestyle``, ...).

    Returns
    -------
    matplotlib.figure.Figure
    """
    names, fig, ax, labels = _prepare(result, names, ax, labels, "plot")
    rows = [row for name in names for row in result.get(name)]
    t = result.t
    for row, label in zip(rows, labels, strict=True):
        if row.ndim == 1:
            ax.plot(t, row, label=label, **line_options)
        else:   # a batch: every path or variant as a thin line of one colour
            lines = ax.plot(t, row.reshape(t.size, -1), linewidth=0.7, alpha=0.5, **line_options)
            for line in lines[1:]:
                line.set_color(lines[0].get_color())
            lines[0].set_label(f"{label} ({len(lines)} runs)")
    _decorate(ax, names, title, ylabel)
    if result.status != "success":
        ax.axvline(result.t_stop, color="0.5", linestyle=":", linewidth=1)
        ax.annotate(result.status, (result.t_stop, 0.98), xycoords=("data", "axes fraction"),
                    ha="right", va="top", fontsize=8, color="0.4")
    return fig


def plot_band(result, names: str | Sequence[str], ax=None, *, k: float = 2.0, title: str | None = None,
              labels: Sequence[str] | None = None, ylabel: str | None = None, **line_options):
    """Plot the ensemble mean of signals or states with a ±k·std band over the paths.

    Needs a result with a path axis (``n_paths > 1``).

    Parameters
    ----------
    result : SimulationResult
        An ensemble result (``simulate(..., n_paths=N)``).
    names : str or sequence of str
        What to plot; a port or state of width k gives k bands.
    ax : matplotlib Axes, optional
        Where to draw; a new figure is made when omitted.
    k : float
        The band's half-width in standard deviations.
    title : str, optional
        Axes title (default: the names).
    labels : sequence of str, optional
        Legend labels, one per mean line, in place of the names.
    ylabel : str, optional
        The y label (default: the name when there is one, else "value").
    **line_options
        Passed to ``Axes.plot`` for the mean lines.

    Returns
    -------
    matplotlib.figure.Figure
    """
    names, fig, ax, labels = _prepare(result, names, ax, labels, "plot_band")
    means = [row for name in names for row in result.mean(name)]
    stds = [row for name in names for row in result.std(name)]
    for mean, std, label in zip(means, stds, labels, strict=True):
        (line,) = ax.plot(result.t, mean, label=f"{label} (mean of {result.n_paths})", **line_options)
        ax.fill_between(result.t, mean - k * std, mean + k * std, color=line.get_color(), alpha=0.25,
                        linewidth=0, label=f"{label} ± {k:g}σ")
    _decorate(ax, names, title, ylabel)
    return fig
