"""What each ``blockflow`` subcommand does, given its parsed arguments (see :mod:`blockflow.io.cli`).

Each ``run_*`` function returns the exit code: 0 ok, 1 a check failed or the
simulation did not finish. A usage or file error is raised as a
:class:`~blockflow.errors.BlockflowError`; :func:`blockflow.io.cli.main`
turns it into one ``blockflow: error: ...`` line and exit code 2.
"""

from __future__ import annotations

import difflib
import sys
from pathlib import Path

from ..errors import BlockEvaluationError, BlockflowError, ParameterError
from ..model.block import Block
from ..model.diagram import Diagram
from .run_options import parse_sets, run_options


# -- reading the file ------------------------------------------------------------------
def import_modules(names) -> None:
    """Import the modules ``--import`` names, so that the blocks and functions they register are known.

    This is code the user asks for on the command line, never code a file
    names (loading a file imports nothing). The working folder is searched
    first, as ``python -m`` does, also when run as the ``blockflow`` script.

    Parameters
    ----------
    names : sequence of str
        Module names, ``"examples.thermostat"`` or ``"myblocks"``.

    Raises
    ------
    BlockflowError
        If a module cannot be imported (the reason is named).
    """
    if not names:
        return
    import importlib
    import os

    if os.getcwd() not in sys.path and "" not in sys.path:
        sys.path.insert(0, os.getcwd())
    for name in names:
        try:
            importlib.import_module(name)
        except ImportError as err:
            raise BlockflowError(f"--import {name!r}: cannot import it ({type(err).__name__}: {err}); expected a "
                                 "module on the Python path or in the working folder, e.g. --import myblocks for "
                                 "myblocks.py") from None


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


# -- serve --------------------------------------------------------------------------------------------
def run_serve(args) -> int:
    """``blockflow serve FILE [--port N] [--open]``: the diagram in the browser until Ctrl-C.

    Parameters
    ----------
    args : argparse.Namespace
        ``file``, ``port`` and ``open``.

    Returns
    -------
    int
        0 once stopped with Ctrl-C.
    """
    from .serve import serve

    load_file(args.file)                 # a missing or bad file: exit code 2 before anything listens
    try:
        serve(args.file, args.port, open_browser=args.open)
    except KeyboardInterrupt:
        print("blockflow serve: stopped")
    return 0
