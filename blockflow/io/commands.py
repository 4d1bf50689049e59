"""What each ``blockflow`` subcommand does, given its parsed arguments (see :mod:`blockflow.io.cli`).

Each ``run_*`` function returns the exit code: 0 ok, 1 a check failed or the
simulation did not finish. A usage or file error is raised as a
:class:`~blockflow.errors.BlockflowError`; :func:`blockflow.io.cli.main`
turns it into one ``blockflow: error: ...`` line and exit code 2.
"""

from __future__ import annotations

import ast
import difflib
import json
import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import BlockEvaluationError, BlockflowError, ParameterError
from ..model.block import Block
from ..model.diagram import Diagram

# The run settings a file may hold (blockflow.io.files); simulate takes them as keywords.
SETTINGS = ("tspan", "method", "rtol", "atol", "t_eval", "params", "keep", "dt", "seed", "n_paths", "x0")
SET_EXAMPLE = "--set feedback_loop.parameter_estimates.gamma=2.5"


# -- reading the file ------------------------------------------------------------------
def load_file(path: str) -> Diagram:
    """The diagram in ``path`` (JSON or YAML, see :func:`blockflow.load`).

    Parameters
    ----------
    path : str
        The diagram file.

    Returns
    -------
    Diagram

    Raises
    ------
    BlockflowError
        If there is no such file; :func:`blockflow.load` raises
        ``FileFormatError`` for a bad one.
    """
    from .files import load

    if not Path(path).is_file():
        where = "a folder" if Path(path).is_dir() else "no such file"
        raise BlockflowError(f"{path}: {where}; expected a diagram file (.json, .yaml or .yml) written by "
                             "blockflow.save")
    return load(path)


# -- --set and the run options -----------------------------------------------------------
def parse_value(text: str, where: str) -> float | np.ndarray:
    """A ``--set`` value: a number or a (nested) list of numbers, as JSON or a Python literal.

    Never evaluated as code: ``json.loads``, then ``ast.literal_eval``.

    Parameters
    ----------
    text : str
        What follows the ``=``: ``2.5``, ``-1e-3``, ``[1, 2, 4]``.
    where : str
        The option as given, for the message.

    Returns
    -------
    float or ndarray

    Raises
    ------
    ParameterError
        If it is not a number or a list of numbers.
    """
    value: Any = None
    try:
        value = json.loads(text)
    except ValueError:
        try:
            value = ast.literal_eval(text.strip())
        except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
            value = None
    if not _numeric(value):
        raise ParameterError(f"{where}: the value {text!r} is not a number or a list of numbers; expected "
                             f"e.g. 2.5, 1e-3 or [1, 2, 4] ({SET_EXAMPLE})", name="--set", value=text)
    return float(value) if isinstance(value, (int, float)) else np.asarray(value, dtype=float)


def _numeric(value) -> bool:
    if isinstance(value, bool):
        return False
    if isinstance(value, (int, float)):
        return True
    return (isinstance(value, (list, tuple)) and bool(value) and all(_numeric(v) for v in value)
            and len({np.shape(v) for v in value}) == 1)


def parse_sets(items: Sequence[str]) -> dict[str, float | np.ndarray]:
    """``["plant.k=2", "r.value=[1,2]"]`` as ``{"plant.k": 2.0, "r.value": array([1., 2.])}``.

    Parameters
    ----------
    items : sequence of str
        The ``--set`` options, ``BLOCK.PARAM=VALUE`` each; a later one wins.

    Returns
    -------
    dict
        For ``simulate(..., params=)``.

    Raises
    ------
    ParameterError
        An item without ``=``, a name without a block part, or a value that
        is not a number or a list of numbers.
    """
    out: dict[str, float | np.ndarray] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        where = f"--set {item!r}"
        if not sep or "." not in name or name.startswith(".") or name.endswith(".") or " " in name:
            raise ParameterError(f"{where}: expected BLOCK.PARAM=VALUE, the parameter's hierarchical name "
                                 f"and a value ({SET_EXAMPLE})", name="--set", value=item)
        out[name] = parse_value(text, where)
    return out


def run_options(settings: Mapping[str, Any], *, t_end: float | None = None, method: str | None = None,
                sets: Mapping[str, Any] | None = None, progress: bool = False) -> dict[str, Any]:
    """The keywords of :func:`blockflow.simulate` for ``blockflow run``: the file's settings, overridden.

    Parameters
    ----------
    settings : mapping
        The diagram's run settings (``diagram.settings``).
    t_end : float, optional
        ``--t-end``: the end of the span (its start stays the file's, or 0).
        An evenly spaced ``t_eval`` of the file goes on at its spacing over
        the new span; another keeps its times inside the span, and the end.
    method : str, optional
        ``--method``, in place of the file's.
    sets : mapping, optional
        ``--set`` values, over the file's ``params``.
    progress : bool
        ``--progress``.

    Returns
    -------
    dict
        ``tspan`` and the other keywords.

    Raises
    ------
    BlockflowError
        A setting blockflow does not know, or no span (no ``tspan`` in the
        file and no ``--t-end``), or a ``--t-end`` not after the start.
    """
    unknown = sorted(set(settings) - set(SETTINGS))
    if unknown:
        raise BlockflowError(f"run: the file's settings {unknown} are not run settings; expected keys among "
                             f"{list(SETTINGS)}")
    options = dict(settings)
    tspan = options.pop("tspan", None)
    if t_end is not None:
        t0 = float(tspan[0]) if tspan is not None else 0.0
        if not math.isfinite(t_end) or t_end <= t0:
            raise ParameterError(f"--t-end {t_end!r}: expected a finite time after the span's start {t0:g}",
                                 name="--t-end", value=t_end)
        tspan = (t0, float(t_end))
        if options.get("t_eval") is not None:
            options["t_eval"] = _t_eval_over(np.asarray(options["t_eval"], dtype=float), t0, float(t_end))
    if tspan is None:
        raise BlockflowError("run: the file has no run setting 'tspan' and no --t-end was given; pass --t-end T "
                             "or save the diagram with settings={'tspan': [0, T]}")
    if method is not None:
        options["method"] = method
    if sets:
        options["params"] = {**dict(options.get("params") or {}), **dict(sets)}
    if progress:
        options["progress"] = True
    return {"tspan": tspan, **options}


def _t_eval_over(t_eval: np.ndarray, t0: float, t1: float) -> np.ndarray:
    steps = np.diff(t_eval)
    if t_eval.size > 1 and np.allclose(steps, steps[0], rtol=1e-9, atol=0.0) and steps[0] > 0:
        n = int(np.floor((t1 - t_eval[0]) / steps[0] * (1 + 1e-12)))
        return t_eval[0] + steps[0] * np.arange(n + 1)
    inside = t_eval[(t_eval >= t0) & (t_eval <= t1)]
    return inside if inside.size and inside[-1] == t1 else np.append(inside, t1)


def check_folder(path: str, option: str) -> None:
    """Refuse an output path whose folder does not exist, before any work is done.

    Parameters
    ----------
    path : str
        The file to write.
    option : str
        The option that named it, for the message.

    Raises
    ------
    BlockflowError
        If the folder is missing.
    """
    folder = Path(path).parent
    if not folder.is_dir():
        raise BlockflowError(f"{option} {path!r}: the folder {str(folder)!r} does not exist; create it first")


# -- run -----------------------------------------------------------------------------------
def run_run(args) -> int:
    """``blockflow run``: load, simulate with the file's settings and the options, report, write.

    Parameters
    ----------
    args : argparse.Namespace
        ``file``, ``t_end``, ``set``, ``method``, ``out``, ``plot``, ``signals``, ``progress``.

    Returns
    -------
    int
        0 when the run finished, 1 when it diverged or failed.
    """
    from ..simulate import simulate
    from .result_files import SUFFIXES

    if args.out is not None and Path(args.out).suffix.lower() not in SUFFIXES:
        raise BlockflowError(f"--out {args.out!r}: unknown suffix {Path(args.out).suffix!r}, expected one of "
                             f"{', '.join(SUFFIXES)}")
    if args.plot is not None:
        figure_format(args.plot, "--plot")
    for option, path in (("--out", args.out), ("--plot", args.plot)):
        if path is not None:
            check_folder(path, option)
    diagram = load_file(args.file)
    options = run_options(getattr(diagram, "settings", None) or {}, t_end=args.t_end, method=args.method,
                          sets=parse_sets(args.set or []), progress=args.progress)
    try:
        res = simulate(diagram, **options)
    except BlockEvaluationError as err:        # the model ran and a block raised: the run did not finish
        print(f"blockflow: error: {_one_line(err)}", file=sys.stderr)
        return 1
    print(summary(res))
    names = plot_names(res, diagram, args.signals) if args.plot is not None else None
    if args.out is not None:
        from .result_files import write_result

        print(f"wrote {write_result(res, args.out)}")
    if args.plot is not None:
        changed = "".join(f", {item.strip()}" for item in args.set or [])
        save_plot(res, names, args.plot, title=f"{Path(args.file).name}{changed}: {res.status}")
        print(f"wrote {args.plot}")
    return 0 if res.status == "success" else 1


def summary(res) -> str:
    """The lines ``blockflow run`` prints: status, span, samples, steps, nfev.

    Parameters
    ----------
    res : SimulationResult

    Returns
    -------
    str
    """
    t0 = float(res.t[0]) if res.t.size else float("nan")
    batch = f", batch {res.batch_shape}" if res.batch_shape else ""
    steps = "-" if res.n_steps is None else str(res.n_steps)
    return "\n".join([f"status: {res.status} ({res.message})",
                      f"span:   {t0:g} .. {res.t_stop:g} s, {res.t.size} samples{batch}",
                      f"method: {res.method}",
                      f"steps:  {steps}",
                      f"nfev:   {res.nfev}"])


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split()) or type(err).__name__


# -- plots and pictures ----------------------------------------------------------------------
def figure_format(path: str, option: str) -> str:
    """The image format a figure path names by its suffix (``svg``, ``png``, ``pdf``, ...).

    Parameters
    ----------
    path : str
        The file to write.
    option : str
        The option that named it, for the message.

    Returns
    -------
    str

    Raises
    ------
    BlockflowError
        If matplotlib cannot write that suffix.
    """
    from matplotlib.backend_bases import FigureCanvasBase

    formats = FigureCanvasBase.get_supported_filetypes()
    suffix = Path(path).suffix.lower().lstrip(".")
    if suffix not in formats:
        raise BlockflowError(f"{option} {path!r}: unknown image suffix {Path(path).suffix!r}, expected one of "
                             f"{', '.join('.' + f for f in sorted(formats))} (e.g. .svg, .png, .pdf)")
    return suffix


def plot_names(res, diagram: Diagram, signals: str | None) -> tuple[list[str], list[str] | None]:
    """What ``--plot`` draws: ``--signals`` (comma separated), else the exposed outputs, else the states.

    Parameters
    ----------
    res : SimulationResult
    diagram : Diagram
    signals : str or None
        ``--signals``: signals (``"block.port"``) or states, comma separated.

    Returns
    -------
    names : list of str
    labels : list of str or None
        Legend labels (the exposed outputs' names), None for the default labels.

    Raises
    ------
    BlockflowError
        A name that is neither a signal nor a state of the result.
    """
    if signals is not None:
        names = [n.strip() for n in signals.split(",") if n.strip()]
        if not names:
            raise ParameterError(f"--signals {signals!r}: expected signal or state names, comma separated "
                                 "(--signals reference_model.y,feedback_loop.yp)", name="--signals", value=signals)
        for name in names:
            res.get(name)                   # a name the result does not have: its message lists what it has
        return names, None
    exposed = diagram.exposed_outputs
    if exposed and res.kept is None:
        labels = [label for name, source in exposed.items() for label in _exposed_labels(res, name, source)]
        return list(exposed.values()), labels
    names = list(res.state_labels) or (list(res.kept.signals) if res.kept is not None else [])
    if not names:
        raise BlockflowError("--plot: the result has no states and no exposed outputs; name what to plot with "
                             "--signals block.port,...")
    return names, None


def _exposed_labels(res, name: str, source: str) -> list[str]:
    width = len(res.labels_of(source))
    return [name] if width == 1 else [f"{name}[{i}]" for i in range(width)]


def save_plot(res, names: tuple[list[str], list[str] | None], path: str, *, title: str) -> None:
    """The result's plot of ``names`` against t, written to ``path``.

    Parameters
    ----------
    res : SimulationResult
    names : (list of str, list of str or None)
        What :func:`plot_names` returns.
    path : str
        The image file; its suffix is the format.
    title : str
        The axes title.
    """
    import matplotlib.pyplot as plt

    what, labels = names
    fig = res.plot(what, title=title, labels=labels, ylabel="value")
    try:
        fig.savefig(path, format=figure_format(path, "--plot"), dpi=110)
    finally:
        plt.close(fig)


def run_draw(args) -> int:
    """``blockflow draw FILE -o PICTURE``: :meth:`Diagram.draw` written to a file.

    Parameters
    ----------
    args : argparse.Namespace
        ``file`` and ``output``.

    Returns
    -------
    int
        0.
    """
    import matplotlib.pyplot as plt

    fmt = figure_format(args.output, "-o")
    check_folder(args.output, "-o")
    diagram = load_file(args.file)
    fig = diagram.draw()
    try:
        fig.savefig(args.output, format=fmt)
    finally:
        plt.close(fig)
    print(f"wrote {args.output}")
    return 0


# -- check -------------------------------------------------------------------------------------
def leaf_blocks(diagram: Diagram, prefix: str = "") -> list[tuple[str, Block]]:
    """Every leaf block with its hierarchical name, depth first in insertion order.

    Parameters
    ----------
    diagram : Diagram
    prefix : str
        Prepended to the names (the path of a subsystem).

    Returns
    -------
    list of (str, Block)
    """
    out: list[tuple[str, Block]] = []
    for name, node in diagram.blocks.items():
        if isinstance(node, Diagram):
            out += leaf_blocks(node, f"{prefix}{name}.")
        else:
            out.append((f"{prefix}{name}", node))
    return out


def run_check(args) -> int:
    """``blockflow check FILE``: compile, then :func:`blockflow.testing.check_block` on every leaf block.

    Parameters
    ----------
    args : argparse.Namespace
        ``file``.

    Returns
    -------
    int
        0 when everything passed, 1 on any failure.
    """
    from ..compiler.build import compile
    from ..testing import check_block

    diagram = load_file(args.file)
    failures = 0
    try:
        system = compile(diagram)
        print(f"ok    compile: {len(system.leaves)} blocks, {system.n_states} states")
    except BlockflowError as err:
        failures += 1
        print(f"FAIL  compile: {_one_line(err)}")
    leaves = leaf_blocks(diagram)
    for path, block in leaves:
        try:
            check_block(block)
        except Exception as err:          # any exception is a broken contract, reported per block
            failures += 1
            print(f"FAIL  {path} ({type(block).__name__}): {_one_line(err)}")
        else:
            print(f"ok    {path} ({type(block).__name__})")
    print(f"{len(leaves)} blocks checked, {failures} failure{'s' if failures != 1 else ''}")
    return 1 if failures else 0


# -- blocks, convert ----------------------------------------------------------------------------
def run_blocks(args) -> int:
    """``blockflow blocks [NAME]``: the registry, or one type in detail.

    Parameters
    ----------
    args : argparse.Namespace
        ``name`` (None for the whole registry).

    Returns
    -------
    int
        0.
    """
    from .catalog import describe, details, one_entry
    from .registry import registered_blocks

    registry = registered_blocks()
    if args.name is None:
        print("\n\n".join(one_entry(describe(name, cls)) for name, cls in sorted(registry.items())))
        print(f"\n{len(registry)} block types; blockflow blocks NAME shows one in detail")
        return 0
    if args.name not in registry:
        close = difflib.get_close_matches(args.name, list(registry), n=3)
        hint = f"did you mean {', '.join(close)}? " if close else ""
        raise BlockflowError(f"blocks: no block type {args.name!r} is registered; {hint}blockflow blocks lists "
                             "them all (register your own with blockflow.register_block)")
    print(details(describe(args.name, registry[args.name])))
    return 0


def run_convert(args) -> int:
    """``blockflow convert FILE [-o SCRIPT]``: the Python source that builds the same diagram.

    Parameters
    ----------
    args : argparse.Namespace
        ``file`` and ``output`` (None: print the source).

    Returns
    -------
    int
        0.
    """
    if args.output is not None and Path(args.output).suffix != ".py":
        raise BlockflowError(f"-o {args.output!r}: expected a Python file name ending in .py")
    if args.output is not None:
        check_folder(args.output, "-o")
    from .convert import to_python

    source = to_python(load_file(args.file))
    if args.output is None:
        sys.stdout.write(source if source.endswith("\n") else source + "\n")
        return 0
    Path(args.output).write_text(source if source.endswith("\n") else source + "\n")
    print(f"wrote {args.output}")
    return 0
