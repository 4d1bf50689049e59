"""Imports: blockflow's module graph has no cycle, ``import blockflow`` is quiet, old paths still work."""

import ast
import importlib
import subprocess
import sys
from itertools import islice
from pathlib import Path

import networkx as nx
import pytest

import blockflow

PACKAGE = Path(blockflow.__file__).parent


def modules() -> dict[str, tuple[Path, bool]]:
    """Every module of the package: dotted name -> (file, is a package's ``__init__``)."""
    found = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        is_package = parts[-1] == "__init__"
        found[".".join(parts[:-1] if is_package else parts)] = (path, is_package)
    return found


def imported(module: str, is_package: bool, node: ast.AST, known) -> list[str]:
    """The blockflow modules one import statement of ``module`` imports.

    ``import a.b`` imports ``a.b``; ``from a import x`` imports ``a`` (its
    ``__init__`` runs) and also ``a.x`` when that is a module. Relative
    imports are resolved against ``module``'s package.
    """
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names if alias.name in known]
    package = module if is_package else module.rpartition(".")[0]
    if node.level:
        base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
        base = ".".join(p for p in (base, node.module) if p)
    else:
        base = node.module or ""
    targets = [base] if base in known else []
    targets += [f"{base}.{alias.name}" for alias in node.names if f"{base}.{alias.name}" in known]
    return targets


def import_graph() -> nx.DiGraph:
    """Module -> module, for every import statement (those inside functions and
    ``if TYPE_CHECKING:`` included); each edge keeps the lines that make it."""
    known = modules()
    g = nx.DiGraph()
    g.add_nodes_from(known)
    for module, (path, is_package) in known.items():
        source = path.read_text()
        for node in ast.walk(ast.parse(source, filename=str(path))):
            if not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            for target in imported(module, is_package, node, known):
                if target == module:
                    continue
                line = f"{path.relative_to(PACKAGE.parent)}:{node.lineno}: {ast.get_source_segment(source, node)}"
                if g.has_edge(module, target):
                    g.edges[module, target]["lines"].append(line)
                else:
                    g.add_edge(module, target, lines=[line])
    return g


def test_the_graph_sees_imports():
    """The parser finds imports at module level, inside functions, and relative ones of a package."""
    g = import_graph()
    assert g.has_edge("blockflow", "blockflow.model.diagram")                        # from .model.diagram import
    assert g.has_edge("blockflow.analysis.linearize", "blockflow.compiler.build")    # inside linearize()
    assert g.has_edge("blockflow.solvers.ode", "blockflow.solvers")                  # from . import status
    assert g.has_edge("blockflow.solvers.ode", "blockflow.solvers.status")


def test_no_import_cycle():
    g = import_graph()
    cycles = list(islice(nx.simple_cycles(g), 20))
    report = []
    for cycle in cycles:
        report.append(" -> ".join([*cycle, cycle[0]]))
        for a, b in zip(cycle, [*cycle[1:], cycle[0]], strict=True):
            report += [f"    {line}" for line in g.edges[a, b]["lines"]]
    assert not cycles, "import cycles in blockflow:\n" + "\n".join(report)


def test_import_blockflow_prints_nothing():
    done = subprocess.run([sys.executable, "-c", "import blockflow"], capture_output=True, text=True,
                          cwd=PACKAGE.parent, timeout=120)
    assert done.returncode == 0, done.stderr
    assert (done.stdout, done.stderr) == ("", "")


def test_import_blockflow_leaves_the_integrators_unloaded():
    """``import blockflow`` loads no integrator: scipy (integrate, sparse), numba, matplotlib and
    python-control come with the first run, plot or block that needs them."""
    heavy = ("scipy", "scipy.integrate", "scipy.sparse", "numba", "llvmlite", "matplotlib", "control")
    done = subprocess.run([sys.executable, "-c", f"import sys, blockflow; print([m for m in {heavy!r} if m in sys.modules])"],
                          capture_output=True, text=True, cwd=PACKAGE.parent, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_old_paths_of_unloaded_modules_load_on_first_use():
    """An old path whose module ``import blockflow`` did not load (the run pipeline) is imported by
    ``import blockflow.<old>`` and by the attribute, and is the module of its new path."""
    code = ("import sys, blockflow\n"
            "assert 'blockflow.run.local' not in sys.modules\n"
            "import blockflow.local_run as old\n"
            "import blockflow.run.local as new\n"
            "assert old is new and blockflow.local_run is new and sys.modules['blockflow.local_run'] is new\n"
            "assert blockflow._contract is sys.modules['blockflow.testing.contract']\n"
            "from blockflow.fused import FusedPlan\n"
            "import blockflow.runtime.fused as fused\n"
            "assert FusedPlan is fused.FusedPlan and blockflow.fused is fused\n"
            "try:\n"
            "    import blockflow.no_such_module\n"
            "except ModuleNotFoundError:\n"
            "    pass\n"
            "else:\n"
            "    raise AssertionError('an unknown name imported')\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=PACKAGE.parent,
                          timeout=120)
    assert done.returncode == 0, done.stderr


OLD_PATHS = {
    "block": "model.block", "checks": "model.checks", "diagram": "model.diagram",
    "shapes": "model.shapes", "sources": "model.signals", "layout": "compiler.layout",
    "system": "runtime.system", "plan": "runtime.plan", "result": "results.result",
    "plotting": "results.plotting", "progress": "results.progress", "linearize": "analysis.linearize",
    "drawing": "analysis.drawing",
}


@pytest.mark.parametrize("old", sorted(OLD_PATHS))
def test_old_flat_paths_import(old):
    module = importlib.import_module(f"blockflow.{old}")
    assert module is importlib.import_module(f"blockflow.{OLD_PATHS[old]}")
    if old != "linearize":
        assert getattr(blockflow, old) is module


def test_blockflow_linearize_is_the_function():
    import blockflow.linearize  # noqa: F401  (binds nothing over the function)
    from blockflow.linearize import linearize

    assert callable(blockflow.linearize) and blockflow.linearize is linearize
    assert blockflow.linearize is importlib.import_module("blockflow.analysis.linearize").linearize


def test_old_drawing_path_draws():
    from blockflow.drawing import draw, to_dot

    d = blockflow.Diagram()
    assert to_dot(d) == d.to_dot()
    assert draw(d).axes


def test_the_library_uses_only_the_public_api():
    """``blocks/`` imports from ``blockflow`` and ``blockflow.model`` only (the
    public API of block authors), never from the engine's inner modules."""
    public = {"blockflow", "blockflow.model"}
    library = Path(__file__).parents[2] / "blocks"
    found = []
    for path in sorted(library.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            found += [f"{path.name}:{node.lineno} {name}" for name in names
                      if name.split(".")[0] == "blockflow" and name not in public]
    assert not found, f"the library reaches into the engine: {found}"
