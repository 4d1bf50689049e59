"""One block's partial derivatives: of its outputs and its derivative, by its states, inputs and parameters.

For a leaf block at its own ``(t, x_b, u, p)`` the diagram's Jacobian
(:mod:`~blockflow.runtime.jacobian`) needs ∂y_port/∂x_b, ∂y_port/∂u_k,
∂deriv/∂x_b, ∂deriv/∂u_k and, for sensitivities, ∂/∂p (each parameter
flattened in C order). They come from the block's traced graph
(:func:`~blockflow.compiler.tracer.trace_block`): the derivative nodes
(:func:`~blockflow.compiler.derivative.derivatives`) are made once per block
structure and evaluated at each block's numbers, so the values are exact.
The leaves of those nodes are block-local names (``("x", i)``,
``("u", port, i)``, ``("p", name, i)``, ``("t",)``): one set of nodes serves
every block of the same structure.

A hook that does not trace (a Python ``if`` on a value, ``float()``, ...)
is differentiated numerically instead, by central differences with
Richardson extrapolation of the block's own numpy method
(:func:`~blockflow.runtime.differences.central_difference`); its pattern is
then the conservative one (every state, the inputs the output declares in
``depends_on``, every parameter). :attr:`HookPartials.method` says which
was used (``"traced"`` or ``"differences"``) and :attr:`HookPartials.reason`
why a hook was not traced. An opaque call inside a traced method (a user
function, :func:`~blockflow.compiler.tracer.opaque`) is differentiated by
central differences of that function alone, in the graph
(:mod:`~blockflow.compiler.derivative`): such a hook's method is
``"traced, opaque calls by differences"``.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ..errors import BlockEvaluationError, BlockflowError
from ..model.shapes import conform
from .differences import central_difference

#: Derivative graphs kept, by (structure key, hook, with parameters): the oldest goes first.
_KEPT = 512
_cache: OrderedDict = OrderedDict()
_lock = threading.Lock()          # systems may be evaluated from several threads at once


@dataclass(frozen=True, eq=False)
class HookPartials:
    """The partial derivatives of one hook (``"output"`` or ``"deriv"``) of one block structure.

    Entry ``e`` is d(row ``rows[e]``)/d(leaf ``variables[e]``): a row is
    ``(port, i)`` for element ``i`` of an output port, or ``i`` for element
    ``i`` of what ``deriv`` returns; a variable is a leaf name (``("x", j)``,
    ``("u", port, j)``, ``("p", name, j)``). Structural zeros have no entry.

    ``nodes[e]`` is the derivative's graph node when the hook traced (``method``
    ``"traced"``, or ``"traced, opaque calls by differences"``); None for
    ``"differences"``, whose values :func:`difference_values` computes.
    ``reason`` says why the hook did not trace ("" when it did).
    """

    hook: str
    rows: tuple
    variables: tuple
    nodes: tuple | None
    method: str
    reason: str = ""

    @property
    def constant(self) -> bool:
        """True when every entry depends on parameters and constants only (an affine hook)."""
        if self.nodes is None:
            return False
        from ..compiler.graph import leaves

        return all(name[0] == "p" for name in leaves(self.nodes))


def variables(block, hook: str, kinds: tuple[str, ...], port: str | None = None) -> list[tuple]:
    """The leaf names a hook of ``block`` is differentiated by: the states (``"x"``), the inputs
    (``"u"``; for an output ``port``, those it declares in ``depends_on``) and the parameters (``"p"``)."""
    out: list[tuple] = []
    if "x" in kinds:
        out += [("x", j) for j in range(block.n_states)]
    if "u" in kinds:
        ports = block.inputs if port is None else block.outputs[port].depends_on
        out += [("u", name, j) for name in block.inputs if name in ports for j in range(block.inputs[name].width)]
    if "p" in kinds:
        out += [("p", name, j) for name, par in block.params.items() for j in range(par.default.size)]
    return out


def hook_partials(block, hook: str, kinds: tuple[str, ...] = ("x", "u")) -> HookPartials:
    """The partials of ``block.<hook>`` by the leaves of ``kinds`` (``"x"``, ``"u"``, ``"p"``).

    Parameters
    ----------
    block : Block
        A leaf block.
    hook : str
        ``"output"`` or ``"deriv"``.
    kinds : tuple of str
        Which variables: states ``"x"``, inputs ``"u"``, parameters ``"p"``.

    Returns
    -------
    HookPartials
        Traced where the hook traces, else the pattern of central differences.
    """
    if hook not in ("output", "deriv"):
        raise BlockflowError(f"hook_partials: hook {hook!r}, expected 'output' or 'deriv'")
    trace, reason = _trace(block, hook)
    if trace is None:
        return _difference_pattern(block, hook, kinds, reason)
    key = (trace.key, hook, kinds)
    with _lock:
        found = _cache.get(key)
        if found is not None:
            _cache.move_to_end(key)
            return found
    found = _traced(block, hook, kinds, trace)
    with _lock:
        found = _cache.setdefault(key, found)      # another thread may have made it meanwhile
        if len(_cache) > _KEPT:
            _cache.popitem(last=False)
    return found


def _trace(block, hook: str):
    """The block's trace if ``hook`` traced, else (None, why not)."""
    from ..compiler.tracer import trace_block

    try:
        trace = trace_block(block)
    except Exception as exc:        # the tracer failing on a block must not cost the block its Jacobian
        return None, f"the tracer raised {type(exc).__name__}: {exc}"
    if not trace.traced(hook):
        failure = trace.failures.get(hook)
        return None, str(failure) if failure is not None else f"{hook} has no trace"
    return trace, ""


def _traced(block, hook: str, kinds: tuple[str, ...], trace) -> HookPartials:
    from ..compiler.derivative import derivatives

    rows, outputs = [], []
    if hook == "output":
        for port, nodes in trace.outputs.items():
            rows += [(port, i) for i in range(len(nodes))]
            outputs += list(nodes)
    else:
        rows = list(range(len(trace.deriv)))
        outputs = list(trace.deriv)
    wrt = variables(block, hook, kinds)
    entries_rows, entries_vars, nodes = [], [], []
    for row, found in zip(rows, derivatives(outputs, wrt), strict=True):
        for name in wrt:                    # the order of wrt: deterministic entries
            node = found.get(name)
            if node is not None and not (node.op == "const" and node.value == 0.0):
                entries_rows.append(row)
                entries_vars.append(name)
                nodes.append(node)
    # An opaque call (a user function inside the block) is differentiated by central differences
    # of that function alone (compiler/derivative.py): say so.
    from ..compiler.graph import order

    opaque = any(n.op == "call" for n in order(nodes))
    return HookPartials(hook, tuple(entries_rows), tuple(entries_vars), tuple(nodes),
                        "traced, opaque calls by differences" if opaque else "traced")


def _difference_pattern(block, hook: str, kinds: tuple[str, ...], reason: str) -> HookPartials:
    rows, names = [], []
    if hook == "output":
        for port, spec in block.outputs.items():
            wrt = variables(block, hook, kinds, port)
            for i in range(spec.width):
                rows += [(port, i)] * len(wrt)
                names += wrt
    else:
        wrt = variables(block, hook, kinds)
        for i in range(block.n_continuous):
            rows += [i] * len(wrt)
            names += wrt
    return HookPartials(hook, tuple(rows), tuple(names), None, "differences", reason)


def difference_values(block, partials: HookPartials, t: float, x: np.ndarray, u: Mapping[str, np.ndarray],
                      p: Mapping[str, np.ndarray], *, step: float = 1e-3, path: str = "") -> np.ndarray:
    """The values of ``partials``'s entries at ``(t, x, u, p)`` by central differences of the block's method.

    Parameters
    ----------
    block : Block
        The block.
    partials : HookPartials
        Of ``method == "differences"`` (from :func:`hook_partials`).
    t, x, u, p
        The block's operating point (one sample, no batch axis).
    step : float
        Relative base step: ``step * max(1, |z_j|)`` for variable ``z_j``.
    path : str
        The block's name, for messages.

    Returns
    -------
    ndarray
        One value per entry.
    """
    names = list(dict.fromkeys(partials.variables))
    z0 = np.array([_value(n, x, u, p) for n in names], dtype=float)
    rows = _row_positions(block, partials.hook)

    def F(z: np.ndarray) -> np.ndarray:
        xx, uu, pp = np.array(x, dtype=float), {k: np.array(v, dtype=float) for k, v in u.items()}, \
            {k: np.array(v, dtype=float) for k, v in p.items()}
        for name, value in zip(names, z, strict=True):
            _assign(name, value, xx, uu, pp)
        return _call(block, partials.hook, t, xx, uu, pp, path)

    columns = {}
    for j, name in enumerate(names):
        columns[name] = central_difference(F, z0, j, step * max(1.0, abs(z0[j])))
    return np.array([columns[v][rows[r]] for r, v in zip(partials.rows, partials.variables, strict=True)])


def _row_positions(block, hook: str) -> dict:
    if hook == "deriv":
        return {i: i for i in range(block.n_continuous)}
    out, k = {}, 0
    for port, spec in block.outputs.items():
        for i in range(spec.width):
            out[(port, i)] = k
            k += 1
    return out


def _value(name: tuple, x, u, p) -> float:
    if name[0] == "x":
        return x[name[1]]
    if name[0] == "u":
        return u[name[1]][name[2]]
    return np.asarray(p[name[1]]).reshape(-1)[name[2]]


def _assign(name: tuple, value: float, x, u, p) -> None:
    if name[0] == "x":
        x[name[1]] = value
    elif name[0] == "u":
        u[name[1]][name[2]] = value
    else:
        arr = p[name[1]]
        flat = arr.reshape(-1)
        flat[name[2]] = value
        p[name[1]] = flat.reshape(arr.shape)


def _call(block, hook: str, t, x, u, p, path: str) -> np.ndarray:
    """The hook's value, flattened (outputs concatenated in port order); errors named."""
    what = f"block '{path}' ({type(block).__name__})"
    try:
        value = getattr(block, hook)(t, x, u, p)
    except BlockflowError:
        raise
    except Exception as exc:
        raise BlockEvaluationError(f"{what} raised {type(exc).__name__} in {hook}() while its Jacobian was "
                                   f"computed by central differences at t={t}: {exc}", block=path, t=t,
                                   inputs=dict(u), stage=hook) from exc
    if hook == "deriv":
        return conform(value, block.n_continuous, (), f"{what} deriv")
    if not isinstance(value, Mapping):
        raise BlockEvaluationError(f"{what}: output() returned a {type(value).__name__}; it must return a dict "
                                   f"with every declared output {list(block.outputs)}", block=path, t=t,
                                   stage="output")
    return np.concatenate([conform(value[port], spec.width, (), f"{what} output {port!r}")
                           for port, spec in block.outputs.items()]) if block.outputs else np.zeros(0)
