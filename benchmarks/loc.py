"""Lines of code by package between two git revisions, and the count of stepping loops (issue 21).

    python benchmarks/loc.py [A [B]]          # default: A = the merge base of main and HEAD, B = HEAD

**Lines**: ``git diff --numstat A B``, summed by package: ``blockflow/<sub>``
for the engine's subpackages (``blockflow`` for its top-level modules),
else the first path component (``blocks``, ``tests``, ``docs``,
``benchmarks``, ...); binary files are left out. B may be ``WORKTREE`` (the
working tree, uncommitted changes included).

**Stepping loops** (counted in the ``blockflow`` package at B): a stepping
loop is a ``while`` or ``for`` loop that advances the simulated time by
steps. The rule, applied with ``ast`` to every function:

* either the loop (its test and body, nested loops included, nested
  functions and classes not) calls a *step function*: one whose name (or
  method name) is ``step``, ``attempt``, ``iterate`` or ``advance``, with or
  without a leading underscore (``solver.step``, ``self._attempt``), or ends
  in ``_step`` (``sde_step``; not ``step_limit``);
* or its body assigns a *time name* (a name or attribute called ``t``,
  ``t_new``, ``t_next``, ``tn`` or ``t_k``, or a subscript of one:
  ``t[alive] = ...``; by ``=`` or ``+=``) from a value that uses a *step
  name* (``h``, ``dt``, ``h_abs``, ``step``, ``dts``, ``h_step``, ``t_new``,
  ``t_next``, ``tb``, ``t_b``: a time moved to the end of a step counts), or
  the ``while`` loop's test does.

A loop that only calls a compiled kernel which steps (``_run_kernel``) is not
one: the kernel's own loop is counted where it is written.

A loop nested in a stepping loop (the attempts of one step, the stages) is
part of it: only the outermost stepping loop of a function counts, and a
function counts at most once. Each is listed as ``path:line function``, so
the count can be checked by reading them.
"""

from __future__ import annotations

import argparse
import ast
import re
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TIME_NAMES = {"t", "t_new", "t_next", "tn", "t_k"}
STEP_NAMES = {"h", "dt", "h_abs", "step", "dts", "h_step", "t_new", "t_next", "tb", "t_b"}
STEP_FUNCTION = re.compile(r"^_?(step|attempt|iterate|advance)$|._step$")


def _git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True, check=True).stdout


def package_of(path: str) -> str:
    """``blockflow/<sub>`` for the engine's subpackages, ``blockflow`` for its modules, else the top folder."""
    parts = path.split("/")
    if parts[0] == "blockflow":
        return "blockflow/" + parts[1] if len(parts) > 2 else "blockflow"
    return parts[0] if len(parts) > 1 else "(root)"


def lines_by_package(a: str, b: str) -> dict[str, tuple[int, int]]:
    """``{package: (added, removed)}`` from ``git diff --numstat a b`` (``b="WORKTREE"``: the working tree)."""
    out = _git("diff", "--numstat", a) if b == "WORKTREE" else _git("diff", "--numstat", a, b)
    totals: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for line in out.splitlines():
        added, removed, path = line.split("\t", 2)
        if added == "-":                      # a binary file
            continue
        if " => " in path:                    # a rename: count it under its new place
            path = path.replace("{", "").replace("}", "").split(" => ")[-1]
        t = totals[package_of(path)]
        t[0] += int(added)
        t[1] += int(removed)
    return {k: (v[0], v[1]) for k, v in sorted(totals.items())}


def _name(node: ast.AST) -> str | None:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return node.attr
    if isinstance(node, ast.Subscript):
        return _name(node.value)
    return None


def _uses_step(node: ast.AST | None) -> bool:
    return node is not None and any(_name(n) in STEP_NAMES for n in ast.walk(node)
                                    if isinstance(n, ast.Name | ast.Attribute))


def _body_nodes(loop: ast.AST):
    """Every node inside ``loop``, not descending into nested functions or classes."""
    stack = list(ast.iter_child_nodes(loop))
    while stack:
        node = stack.pop()
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef | ast.Lambda):
            continue
        yield node
        stack.extend(ast.iter_child_nodes(node))


def is_stepping_loop(loop: ast.For | ast.While) -> bool:
    """The rule of the module docstring."""
    test = loop.test if isinstance(loop, ast.While) else None
    for node in _body_nodes(loop):
        if isinstance(node, ast.Call) and STEP_FUNCTION.search(_name(node.func) or ""):
            return True
        if isinstance(node, ast.Assign | ast.AugAssign | ast.AnnAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names = {_name(n) for t in targets for n in ast.walk(t)} if isinstance(node, ast.Assign) else {
                _name(node.target)}
            if names & TIME_NAMES and (_uses_step(node.value) or _uses_step(test)):
                return True
    return False


def _functions(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            yield node


def _outer_loops(fn: ast.AST):
    """The loops of ``fn`` itself (not of nested functions), outermost first."""
    stack = list(ast.iter_child_nodes(fn))
    while stack:
        node = stack.pop(0)
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef | ast.Lambda):
            continue
        if isinstance(node, ast.For | ast.While):
            yield node
        stack.extend(ast.iter_child_nodes(node))


def stepping_loops(rev: str = "HEAD", package: str = "blockflow") -> list[str]:
    """``path:line function`` of every stepping loop in ``package`` at ``rev`` (``WORKTREE``: on disk)."""
    if rev == "WORKTREE":
        files = {str(p.relative_to(REPO)): p.read_text(encoding="utf-8") for p in (REPO / package).rglob("*.py")}
    else:
        names = _git("ls-tree", "-r", "--name-only", rev, "--", package).split()
        files = {n: _git("show", f"{rev}:{n}") for n in names if n.endswith(".py")}
    found = []
    for path, text in sorted(files.items()):
        for fn in _functions(ast.parse(text)):
            for loop in _outer_loops(fn):
                if is_stepping_loop(loop):
                    found.append(f"{path}:{loop.lineno} {fn.name}")
                    break
    return found


def report(a: str, b: str) -> str:
    """The lines table (Markdown) and the stepping loops at ``a`` and at ``b``."""
    lines = [f"Lines by package, `git diff --numstat {a} {b}`:", "",
             "| package | added | removed | net |", "|---|---:|---:|---:|"]
    totals = [0, 0]
    for pkg, (added, removed) in lines_by_package(a, b).items():
        lines.append(f"| {pkg} | {added:,} | {removed:,} | {added - removed:+,} |")
        totals[0] += added
        totals[1] += removed
    lines.append(f"| **all** | {totals[0]:,} | {totals[1]:,} | {totals[0] - totals[1]:+,} |")
    for rev in dict.fromkeys((a, b)):
        loops = stepping_loops(rev)
        lines += ["", f"Stepping loops in blockflow/ at {rev}: **{len(loops)}**", ""]
        lines += [f"- `{entry}`" for entry in loops]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", nargs="?", default=None, help="from this revision (default: merge base of main, HEAD)")
    parser.add_argument("b", nargs="?", default="HEAD", help="to this revision (WORKTREE: the working tree)")
    args = parser.parse_args(argv)
    a = args.a or _git("merge-base", "main", "HEAD").strip()
    print(report(a, args.b))
    return 0


if __name__ == "__main__":
    sys.exit(main())
