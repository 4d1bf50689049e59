"""The ``blockflow`` command line (also ``python -m blockflow``).

::

    blockflow run FILE [--t-end T] [--set block.param=value ...] [--method M]
                  [--out results.(csv|nc|npz)] [--plot signals.png] [--signals a,b] [--progress]
    blockflow check FILE
    blockflow draw FILE -o diagram.svg
    blockflow blocks [NAME]
    blockflow convert FILE [-o script.py]
    blockflow serve FILE [--port N] [--open]

Every command also takes ``--import MODULE`` (import a module that registers
its own blocks first) and ``--debug``.

Exit codes: 0 ok; 1 a check failed or the simulation did not finish
(diverged, failed, or a block raised while it ran); 2 a usage or file error
(a missing or bad file, an unknown block or parameter in ``--set``, a wrong
suffix, a port in use). ``serve`` runs until Ctrl-C, then exits with 0. Errors are one line on stderr starting with ``blockflow: error:``;
``--debug`` shows the traceback instead. What each command does is in
:mod:`blockflow.io.commands`.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from ..errors import BlockflowError
from . import commands

EXAMPLE_FILE = "examples/files/rohrs.json"

_COMMANDS = {
    "run": ("simulate a diagram file with its run settings; print a summary, write results and plots",
            f"blockflow run {EXAMPLE_FILE} --t-end 50 --set feedback_loop.parameter_estimates.gamma=1.0 \\\n"
            "      --out rohrs.csv --plot rohrs.png --signals reference_model.y,feedback_loop.yp"),
    "check": ("compile a diagram file and run check_block on every block; exit code 1 on a failure",
              f"blockflow check {EXAMPLE_FILE}"),
    "draw": ("draw a diagram file to a picture (.svg, .png, .pdf, ...)",
             f"blockflow draw {EXAMPLE_FILE} -o rohrs.svg"),
    "blocks": ("list the registered block types with their ports and parameters, or show one",
               "blockflow blocks TransferFunction"),
    "convert": ("write the Python script that builds the same diagram (with its run settings)",
                f"blockflow convert {EXAMPLE_FILE} -o rohrs.py"),
    "serve": ("open a diagram file in the browser: edit it, run it, plot the results (on this machine only)",
              f"blockflow serve {EXAMPLE_FILE} --port 8050"),
}


class _Parser(argparse.ArgumentParser):
    """argparse, with a usage error as one ``blockflow: error:`` line and exit code 2."""

    def error(self, message: str):
        sys.stderr.write(f"blockflow: error: {message} (see {self.prog} --help)\n")
        raise SystemExit(2)


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number (seconds), got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``blockflow`` and its subcommands.

    Returns
    -------
    argparse.ArgumentParser
    """
    from .. import __version__

    parser = _Parser(prog="blockflow", description="Block diagrams of dynamical systems from files: run, check, "
                     "draw, list blocks, convert to Python, serve to a browser.",
                     epilog="exit codes: 0 ok, 1 a check failed or the simulation did not finish, "
                     "2 a usage or file error. 'blockflow COMMAND --help' explains each command.")
    parser.add_argument("--version", action="version", version=f"blockflow {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    def command(name: str) -> argparse.ArgumentParser:
        description, example = _COMMANDS[name]
        p = sub.add_parser(name, help=description, description=description[0].upper() + description[1:] + ".",
                           epilog=f"example:\n  {example}", formatter_class=argparse.RawDescriptionHelpFormatter)
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show the traceback of an error")
        p.add_argument("--import", dest="imports", action="append", default=[], metavar="MODULE",
                       help="import this Python module first (repeatable): one that registers its own blocks "
                       "or functions (blockflow.register_block), e.g. --import examples.thermostat")
        return p

    p = command("run")
    p.add_argument("file", help="the diagram file (.json, .yaml)")
    p.add_argument("--t-end", type=_float, metavar="T", help="end of the time span (overrides the file's tspan)")
    p.add_argument("--set", action="append", metavar="BLOCK.PARAM=VALUE",
                   help="override a parameter (repeatable); VALUE a number or a list [1, 2] (a list gives a batch)")
    p.add_argument("--method", metavar="M", help="the solver method (RK45, LSODA, BDF, SRA1, ...)")
    p.add_argument("--out", metavar="RESULTS", help="write the result: .csv, .npz or .nc (netCDF)")
    p.add_argument("--plot", metavar="PICTURE", help="plot signals or states against t (.png, .svg, .pdf)")
    p.add_argument("--signals", metavar="A,B", help="what --plot draws, comma separated "
                   "(default: the diagram's exposed outputs, else every state)")
    p.add_argument("--progress", action="store_true", help="show a progress bar on stderr")
    p.set_defaults(func=commands.run_run)

    p = command("check")
    p.add_argument("file", help="the diagram file")
    p.set_defaults(func=commands.run_check)

    p = command("draw")
    p.add_argument("file", help="the diagram file")
    p.add_argument("-o", "--output", required=True, metavar="PICTURE", help="the picture (.svg, .png, .pdf)")
    p.set_defaults(func=commands.run_draw)

    p = command("blocks")
    p.add_argument("name", nargs="?", help="a block type to show in detail")
    p.set_defaults(func=commands.run_blocks)

    p = command("convert")
    p.add_argument("file", help="the diagram file")
    p.add_argument("-o", "--output", metavar="SCRIPT", help="the Python file to write (default: print it)")
    p.set_defaults(func=commands.run_convert)

    p = command("serve")
    p.add_argument("file", help="the diagram file (Save writes it back)")
    p.add_argument("--port", type=int, default=0, metavar="N", help="the port on 127.0.0.1 (default: a free one)")
    p.add_argument("--open", action="store_true", help="open the page in the default browser")
    p.set_defaults(func=commands.run_serve)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``blockflow`` command line.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments after the program name (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit code: 0 ok, 1 a check failed or the simulation did not
        finish, 2 a usage or file error.
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:            # --help, --version, or a usage error already reported
        return stop.code if isinstance(stop.code, int) else 2
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        commands.import_modules(args.imports)
        return args.func(args)
    except BrokenPipeError:               # the reader went away (blockflow blocks | head): stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except (BlockflowError, OSError) as err:
        if args.debug:
            raise
        message = " ".join(str(err).split()) or type(err).__name__
        if isinstance(err, OSError) and not isinstance(err, BlockflowError):
            message = f"{err.strerror or type(err).__name__}: {err.filename or message}"
        sys.stderr.write(f"blockflow: error: {message}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("blockflow: interrupted\n")
        return 130
