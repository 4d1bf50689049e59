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
  method name) is ``step``, ``attempt``, ``try``, ``iterate`` or
  ``advance``, with or without a leading underscore (``solver.step``,
  ``self._attempt``, the hybrid SDE's ``_try``: one try of a step), or ends
  in ``_step`` (``sde_step``; not ``step_limit``);
* or its body assigns a *time name* (a name or attribute called ``t``,
  ``t_new``, ``t_next``, ``tn`` or ``t_k``, or a subscript of one:
  ``t[alive] = ...``; by ``=`` or ``+=``) from a value that uses a *step
  name* (``h``, ``dt``, ``h_abs``, ``step``, ``dts``, ``h_step``, ``t_new``,
  ``t_next``, ``tb``, ``t_b``: a time moved to the end of a step counts), or
  the ``while`` loop's test does.

A call that passes a ``budget`` (``advance(budget)``, ``advance(a, b,
budget)``) is not a step: it runs a compiled kernel for a slice of work (at
most ``budget`` steps or tries), and the kernel's own loop is counted where
it is written. A loop whose only stepping is such calls (the slice driver,
``compiled/slices.run_in_slices``) is not a stepping loop.

A loop nested in a stepping loop (the attempts of one step, the stages) is
part of it: only the outermost stepping loop of a function counts, and a
function counts at most once. The same holds across functions: a stepping
loop in a function that is called from inside another function's stepping
loop (directly or through functions without one) runs inside it, as its
step's attempts (``rk_advance`` in the RK loop) or as the segments of a
hybrid driver (``_segment`` in ``_drive``), and is part of it. A call is
followed where its name resolves: a function of the same module (``f()``,
``self.f()``), or one imported by name (``from .rk import rk_advance``) or
through its module (``ode_stepping._step_through``); a name given as an
argument is not followed. Each counted loop is listed as ``path:line
function``, and each loop inside one as ``path:line function (in
path:line function)``, so the count can be checked by reading them.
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
STEP_FUNCTION = re.compile(r"^_?(step|attempt|try|iterate|advance)$|._step$")
#: The argument that makes a call a slice of a kernel, not a step.
BUDGET = "budget"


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


def _is_slice(call: ast.Call) -> bool:
    """Whether ``call`` passes a ``budget``: a slice of a kernel's work, not a step."""
    args = [*call.args, *(k.value for k in call.keywords)]
    return any(isinstance(a, ast.Name) and a.id == BUDGET for a in args) or any(
        k.arg == BUDGET for k in call.keywords)


def is_stepping_loop(loop: ast.For | ast.While) -> bool:
    """The rule of the module docstring."""
    test = loop.test if isinstance(loop, ast.While) else None
    for node in _body_nodes(loop):
        if isinstance(node, ast.Call) and STEP_FUNCTION.search(_name(node.func) or "") and not _is_slice(node):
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


class _Module:
    """One file's functions by name and the names it imports (``name -> module stem``)."""

    def __init__(self, path: str, text: str) -> None:
        self.path, self.stem = path, Path(path).stem
        tree = ast.parse(text)
        self.functions = {}
        for fn in _functions(tree):
            self.functions.setdefault(fn.name, fn)
        self.imported = {}                     # a function imported by name: its module's last component
        self.modules = set()                   # modules imported whole (``from . import ode_stepping``)
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                for alias in node.names:
                    if node.module:
                        self.imported[alias.asname or alias.name] = (node.module.split(".")[-1], alias.name)
                    self.modules.add(alias.asname or alias.name)

    def resolve(self, call: ast.Call, modules: dict[str, list[_Module]]):
        """``(module, function)`` that ``call`` calls, where its name resolves (see the module docstring)."""
        f = call.func
        if isinstance(f, ast.Name):
            if f.id in self.functions:
                return self, self.functions[f.id]
            if f.id in self.imported:
                stem, name = self.imported[f.id]
                return _unique(modules.get(stem, []), name)
            return None
        if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name):
            if f.value.id == "self":
                return (self, self.functions[f.attr]) if f.attr in self.functions else None
            if f.value.id in self.modules:
                stem = self.imported.get(f.value.id, (f.value.id, f.value.id))[1]
                return _unique(modules.get(stem, []), f.attr)
        return None


def _unique(candidates: list[_Module], name: str):
    found = [(m, m.functions[name]) for m in candidates if name in m.functions]
    return found[0] if len(found) == 1 else None


def _calls(node: ast.AST):
    for n in (node.body if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) else [node]):
        for c in [n, *_body_nodes(n)]:
            if isinstance(c, ast.Call):
                yield c


def stepping_loops(rev: str = "HEAD", package: str = "blockflow", nested: bool = False) -> list[str]:
    """``path:line function`` of every stepping loop in ``package`` at ``rev`` (``WORKTREE``: on disk)
    that does not run inside another one; with ``nested``, those inside one, each ``(in path:line function)``."""
    if rev == "WORKTREE":
        files = {str(p.relative_to(REPO)): p.read_text(encoding="utf-8") for p in (REPO / package).rglob("*.py")}
    else:
        names = _git("ls-tree", "-r", "--name-only", rev, "--", package).split()
        files = {n: _git("show", f"{rev}:{n}") for n in names if n.endswith(".py")}
    return loops_in(files, nested)


def loops_in(files: dict[str, str], nested: bool = False) -> list[str]:
    """:func:`stepping_loops` of the sources ``{path: text}``."""
    mods = [_Module(path, text) for path, text in sorted(files.items())]
    by_stem: dict[str, list[_Module]] = defaultdict(list)
    for m in mods:
        by_stem[m.stem].append(m)
    loops = {}                                  # (path, function node id) -> (module, function, loop)
    for m in mods:
        for fn in _functions(ast.parse(files[m.path])):
            for loop in _outer_loops(fn):
                if is_stepping_loop(loop):
                    loops[(m.path, fn.lineno, fn.name)] = (m, fn, loop)
                    break
    inside: dict[tuple, set] = {}                # a loop -> the loops it runs inside
    for key, (m, _fn, loop) in loops.items():
        seen, todo = set(), [(m, c) for c in _calls(loop)]
        while todo:                             # every function the loop reaches by calls that resolve
            mod, call = todo.pop()
            found = mod.resolve(call, by_stem)
            if found is None or (found[0].path, found[1].lineno) in seen:
                continue
            callee_mod, callee = found
            seen.add((callee_mod.path, callee.lineno))
            other = (callee_mod.path, callee.lineno, callee.name)
            if other in loops and other != key:
                inside.setdefault(other, set()).add(key)
            todo.extend((callee_mod, c) for c in _calls(callee))
    out = []
    for key, (_m, _fn, loop) in loops.items():
        entry = f"{key[0]}:{loop.lineno} {key[2]}"
        if key not in inside and not nested:
            out.append(entry)
        elif key in inside and nested:
            outers = ", ".join(f"{o[0]}:{loops[o][2].lineno} {o[2]}" for o in sorted(inside[key]))
            out.append(f"{entry} (in {outers})")
    return out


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
        inner = stepping_loops(rev, nested=True)
        if inner:
            lines += ["", "and inside them (not counted):", ""]
            lines += [f"- `{entry}`" for entry in inner]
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
