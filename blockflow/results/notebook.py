"""What a Jupyter notebook shows of a block, a system and a result: small HTML tables.

Jupyter displays an object through its ``_repr_html_`` method; those of
:class:`~blockflow.Block`, :class:`~blockflow.System` and
:class:`~blockflow.SimulationResult` call the functions here. (A diagram
shows its drawing as SVG: ``Diagram._repr_svg_``.) Every text that comes from
a user -- names, descriptions, messages -- is escaped with
:func:`html.escape`. A long table is cut after ``max_rows`` rows, with a note
saying how many were left out and where to find them all.

This module reads the objects only through their attributes and imports no
other part of blockflow, so that the model and the runtime can import it
when a notebook asks for a picture without an import cycle.
"""

from __future__ import annotations

import html
from collections import Counter

import numpy as np

#: The most rows one table shows.
MAX_ROWS = 30

# Status colours of a result, readable on light and dark notebook themes (white text on them).
_STATUS_COLOUR = {"success": "#2e7d32", "diverged": "#e65100", "failed": "#c62828"}
_CELL = "text-align:left; padding:1px 8px"


def _e(text) -> str:
    return html.escape(str(text), quote=True)


def _number(value) -> str:
    return f"{float(value):.6g}"


def _array(value) -> str:
    """A parameter's or an initial state's value, short: a number, a small list, or a shape and a range."""
    arr = np.asarray(value)
    if arr.dtype.kind not in "biuf":
        return repr(value)
    if arr.size == 1:
        return _number(arr.reshape(-1)[0])
    if arr.size <= 12:
        return " ".join(np.array2string(arr, precision=4, separator=", ").split())   # a matrix on one line
    shape = " x ".join(str(n) for n in arr.shape)
    return f"{shape} array, {np.min(arr):.4g} ... {np.max(arr):.4g}"


def _table(head: list[str], rows: list[list], *, max_rows: int = MAX_ROWS, hint: str = "") -> str:
    """An HTML table of ``rows`` (every cell escaped), cut after ``max_rows`` rows with a note."""
    out = ['<table style="border-collapse:collapse">', "<thead><tr>"]
    out += [f'<th style="{_CELL}">{_e(h)}</th>' for h in head]
    out.append("</tr></thead><tbody>")
    for row in rows[:max_rows]:
        out.append("<tr>" + "".join(f'<td style="{_CELL}">{_e(cell)}</td>' for cell in row) + "</tr>")
    out.append("</tbody></table>")
    if len(rows) > max_rows:
        left = len(rows) - max_rows
        out.append(f"<p><i>{left} more row{'s' if left > 1 else ''} not shown"
                   + (f"; {_e(hint)}" if hint else "") + "</i></p>")
    return "".join(out)


def _facts(pairs: list[tuple[str, object]]) -> str:
    """A two-column table, the names in bold."""
    rows = "".join(f'<tr><th style="{_CELL}">{_e(name)}</th><td style="{_CELL}">{_e(value)}</td></tr>'
                   for name, value in pairs)
    return f'<table style="border-collapse:collapse"><tbody>{rows}</tbody></table>'


def _section(title: str, body: str) -> str:
    return f'<p style="margin:6px 0 2px 0"><b>{_e(title)}</b></p>{body}'


def _box(title: str, *parts: str) -> str:
    return f'<div class="blockflow-repr"><p style="margin:0 0 4px 0">{title}</p>{"".join(parts)}</div>'


# -- results ---------------------------------------------------------------------------
def result_html(result, *, max_rows: int = MAX_ROWS) -> str:
    """A :class:`~blockflow.SimulationResult` as HTML.

    The status (with the message when the run did not finish), the method,
    the span, the steps and evaluations, the batch (shape, grid axes,
    paths, seed), then a table of every state and signal element with its
    value at the last sample. For a batch each value is the mean ± standard
    deviation over the batch's columns (NaN columns, those that diverged,
    are left out and counted).

    Parameters
    ----------
    result : SimulationResult
        The result to show.
    max_rows : int
        The most rows of the table of values.

    Returns
    -------
    str
    """
    status = str(result.status)
    colour = _STATUS_COLOUR.get(status, "#555")
    title = (f"<b>SimulationResult</b> <span style=\"background:{colour}; color:white; padding:1px 6px; "
             f"border-radius:3px\">{_e(status)}</span>")
    rows, heading, note = _final_values(result)
    parts = [_facts(_result_facts(result))]
    if rows:
        parts.append(_section(heading, _table(["name", "kind", "value"], rows, max_rows=max_rows,
                                              hint="res.to_dict() or res.to_pandas() has them all")))
    if note:
        parts.append(f"<p><i>{_e(note)}</i></p>")
    return _box(title, *parts)


def _result_facts(result) -> list[tuple[str, object]]:
    t0 = f"{float(result.t[0]):g}" if result.t.size else "-"
    t_stop = "-" if result.t_stop is None else f"{float(result.t_stop):g}"
    facts: list[tuple[str, object]] = []
    if result.status != "success":
        facts.append(("message", result.message))
    facts += [("method", result.method or "-"), ("backend", result.backend),
              ("span", f"t = {t0} ... {t_stop}"), ("samples", result.t.size)]
    if result.n_steps is not None:
        facts.append(("steps", f"{result.n_steps}"
                      + (f" accepted, {result.n_rejected} rejected" if result.n_rejected else "")))
    facts.append(("evaluations (nfev)", result.nfev))
    if result.batch_shape:
        facts.append(("batch shape", _batch_text(result)))
    if result.n_paths > 1:
        first = f", from path {result.first_path}" if result.first_path else ""
        facts.append(("paths", f"{result.n_paths}{first}"))
    if result.seed is not None:
        facts.append(("seed", result.seed))
    if result.dt is not None:
        facts.append(("fixed step dt", f"{float(result.dt):.4g}"))
    if result.diverged_at is not None:
        diverged = int(np.count_nonzero(np.isfinite(np.asarray(result.diverged_at, dtype=float))))
        if diverged:
            facts.append(("diverged columns", f"{diverged} of {np.asarray(result.diverged_at).size}"))
    if result.events:
        counts = Counter(event.name for event in result.events)
        facts.append(("events", f"{len(result.events)}: "
                      + ", ".join(f"{name} x {n}" for name, n in counts.most_common(4))
                      + (", ..." if len(counts) > 4 else "")))
    if result.kept is not None:
        facts.append(("kept", f"{len(result.kept.states)} states, {len(result.kept.signals)} signals"))
    return facts


def _batch_text(result) -> str:
    text = " x ".join(str(n) for n in result.batch_shape)
    axes = list(result.grid.names) if result.grid is not None else (
        ["variant"] if result.n_paths == 1 or len(result.batch_shape) > 1 else [])
    if result.n_paths > 1:
        axes.append("path")
    return f"{text} ({' x '.join(axes)})" if axes else text


def _final_values(result) -> tuple[list[list[str]], str, str]:
    """The rows (name, kind, value) at the last sample, the table's heading, and a note (or "")."""
    if not result.t.size:
        return [], "", "no samples were recorded"
    states = np.asarray(result.x[:, -1])
    rows = [[label, "state", _value(states[i])] for i, label in enumerate(result.state_labels)]
    note = ""
    try:
        signals = _last_signals(result)
    except Exception as exc:     # a repr never raises: say why the signals are missing
        signals, note = {}, f"signals not shown: {type(exc).__name__}: {exc}"
    for name, value in signals.items():
        value = np.asarray(value)
        if value.shape[0] == 1:
            rows.append([name, "signal", _value(value[0])])
        else:
            rows += [[f"{name}[{i}]", "signal", _value(row)] for i, row in enumerate(value)]
    heading = f"Values at t = {float(result.t[-1]):g}"
    if result.batch_shape:
        n = int(np.prod(result.batch_shape))
        heading += f" (mean ± std over the {n} columns of the batch)"
    return rows, heading, note


def _last_signals(result) -> dict[str, np.ndarray]:
    """Every signal at the last sample, ``(width, *batch_shape)``, computed from that sample alone
    (the result's own way, held outputs included) rather than from the whole run."""
    if result.kept is not None:
        return {name: value[:, -1] for name, value in result.kept.signals.items()}
    held = None if result.held is None else result.held[:, -1:]
    last = type(result)(result.t[-1:], result.x[:, -1:], result.system, result.status, result.message,
                        batch_shape=result.batch_shape, held=held, n_paths=result.n_paths)
    with np.errstate(all="ignore"):          # a diverged run's last state may overflow a block's math
        return {name: value[:, 0] for name, value in last.signals().items()}


def _value(values) -> str:
    """One element's value: the number, or over a batch the mean ± std of its finite columns."""
    v = np.asarray(values, dtype=float).reshape(-1)
    if v.size == 1:
        return _number(v[0])
    finite = v[np.isfinite(v)]
    missing = f" ({v.size - finite.size} of {v.size} NaN)" if finite.size < v.size else ""
    if finite.size == 0:
        return "nan"
    if finite.size == 1:
        return _number(finite[0]) + missing
    return f"{np.mean(finite):.6g} ± {np.std(finite, ddof=1):.3g}{missing}"


# -- blocks and systems ------------------------------------------------------------------
def block_html(block, *, max_rows: int = MAX_ROWS) -> str:
    """A :class:`~blockflow.Block` as HTML.

    Its type and description, its ports with their widths (and, for each
    output, the inputs it reads at the same instant), its states with their
    sizes and initial values (continuous or discrete, noisy or not), its
    parameters with their values and domains, its sample time and its
    events.

    Parameters
    ----------
    block : Block
        The block to show.
    max_rows : int
        The most rows of each table.

    Returns
    -------
    str
    """
    if "_inputs" not in vars(block):          # its __init__ did not call Block.__init__: the repr says so
        return f"<pre>{_e(repr(block))}</pre>"
    what = block.describe()
    title = f"<b>{_e(type(block).__name__)}</b>" + (f": {_e(what)}" if what else "")
    ports = [["input", p.name, p.width, ""] for p in block.inputs.values()]
    ports += [["output", p.name, p.width, ", ".join(p.depends_on) or "- (none)"] for p in block.outputs.values()]
    parts = [_section("Ports", _table(["", "name", "width", "reads at the same instant"], ports,
                                      max_rows=max_rows) if ports else "<p>none</p>")]
    noisy = set(block.noise_states)
    if block.states:
        rows = [[s.name, s.size, _array(s.initial), "discrete" if s.discrete else "continuous",
                 "yes" if s.name in noisy else ""] for s in block.states.values()]
        parts.append(_section("States", _table(["name", "size", "initial", "kind", "noise"], rows,
                                               max_rows=max_rows)))
    if block.params:
        rows = [[p.name, _array(p.default), "> 0" if p.positive else (">= 0" if p.nonnegative else "")]
                for p in block.params.values()]
        parts.append(_section("Parameters", _table(["name", "value", "domain"], rows, max_rows=max_rows)))
    if block.sample_time is not None:
        st = block.sample_time
        parts.append(_section("Sample time", _facts([("period", f"{st.period:g}"), ("offset", f"{st.offset:g}")])))
    if block.events:
        rows = [[e.name, {1: "rising", -1: "falling"}.get(e.direction, "both"), "yes" if e.terminal else ""]
                for e in block.events.values()]
        parts.append(_section("Events", _table(["name", "direction", "terminal"], rows, max_rows=max_rows)))
    return _box(title, *parts)


def system_html(system, *, max_rows: int = MAX_ROWS) -> str:
    """A compiled :class:`~blockflow.System` as HTML.

    Its size (blocks, states, signals, parameters, noise), the backend
    asked for (and the one chosen, once a run has chosen it), the hybrid
    structure (sample times, events), the evaluation plan's size, then its
    inputs (the source blocks that drive it), its outputs (the exposed
    ports and every signal with its width), its states with their initial
    values and its parameters.

    Parameters
    ----------
    system : System
        The system to show.
    max_rows : int
        The most rows of each table.

    Returns
    -------
    str
    """
    hint = "the full lists: system.state_labels, system.signal_names, system.params"
    states = [[label, _number(x0)] for label, x0 in zip(system.state_labels, system.x0, strict=True)]
    sources = [[path, type(b).__name__, b.describe()] for path, b in system.leaves if not b.inputs]
    signals = [[name, system.signal_width(name)] for name in system.signal_index]
    exposed = [[alias, leaf] for alias, leaf in system.aliases.items()]
    params = [[name, _array(value)] for name, value in system.params.items()]
    parts = [_facts(_system_facts(system))]
    for title, head, rows in (("Inputs (source blocks)", ["block", "type", "what"], sources),
                              ("Exposed outputs", ["name", "signal"], exposed),
                              ("Signals", ["name", "width"], signals),
                              ("States", ["label", "initial"], states),
                              ("Parameters", ["name", "value"], params)):
        if rows:
            parts.append(_section(title, _table(head, rows, max_rows=max_rows, hint=hint)))
    return _box("<b>System</b>", *parts)


def _system_facts(system) -> list[tuple[str, object]]:
    facts: list[tuple[str, object]] = [("blocks", len(system.leaves)), ("states", system.n_states),
                                       ("signals", len(system.signal_index)), ("parameters", len(system.params))]
    if system.n_noise:
        facts.append(("noisy state elements", system.n_noise))
    if system.param_batch:
        facts.append(("parameter batch", f"{system.param_batch} variants"))
    # The backends a run has chosen are cached on the system; a repr only reads them, never builds one.
    chosen = sorted({b.name for b in getattr(system, "_backends", {}).values()})
    facts.append(("backend", system.backend_kind + (f" (chosen: {', '.join(chosen)})" if chosen else "")))
    hybrid = system.hybrid
    if hybrid is not None:
        periods = sorted({st.period for _, st in hybrid.sampled})
        facts.append(("sample times", ", ".join(f"{p:g}" for p in periods) or "-"))
        facts.append(("events", ", ".join(name for _, name, _ in hybrid.events) or "-"))
    plan = system.plan
    facts.append(("evaluation plan", f"{len(plan.output_steps)} output steps, {len(plan.deriv_steps)} "
                  "derivative steps"))
    return facts
