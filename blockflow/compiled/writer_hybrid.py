"""The model functions the compiled hybrid driver needs at an instant, from the traced graphs.

:mod:`.writer` writes the continuous part (``rhs``, ``guards``) and each
hybrid block's instants (``update``, ``on_event``, ``on_restart`` as
``f(t, xb, u, k, out)``). At an instant the driver
(:mod:`.kernels.hybrid`) also needs, for a block whose instant it runs:

``inputs_<leaf>(t, x, k, u)``
    the leaf's inputs at ``t`` (flattened in port order), computed from the
    continuous states ``x`` and ``k``, which holds the modes and the held
    outputs of now: the signals that :meth:`~blockflow.runtime.hybrid.HybridModel.inputs_of`
    reads on the Python backend;
``live_<leaf>(t, x, k, y)``
    a sampled leaf's outputs computed at ``t`` (the value it holds from
    its hit on), every other sampled leaf read from its held places: the
    outputs of :meth:`~blockflow.runtime.hybrid.HybridModel.hit`.

Each is added to :attr:`.writer.ModelCode.exports` (``SIGNATURE4``), so
the driver calls it by address.
"""

from __future__ import annotations

#: The numba decorator of the model's functions (as in :mod:`.writer`).
_DECORATOR = '@njit(cache=True, error_model="numpy")'


def instant_leaves(system) -> list[int]:
    """The leaves whose instants the driver runs (events, restarts, sampled blocks), sorted."""
    info = system.hybrid
    if info is None:
        return []
    found = {leaf for leaf, _, _ in info.events} | set(info.restarts) | {leaf for leaf, _ in info.sampled}
    return sorted(found)


def write_hybrid(w, system, instants: dict) -> list[tuple[str, list[str], str, int]]:
    """The bodies of ``inputs_<leaf>`` and ``live_<leaf>`` (see the module docstring) as
    ``(name, body lines, output array, its size)``; written before :func:`hybrid_lines` wraps them,
    since a live output may add places to ``k``.

    Raises
    ------
    NotCompilable
        An instant the driver runs (``instants``: :attr:`.writer.ModelCode.instants`) did not trace.
    """
    info = system.hybrid
    if info is None:
        return []
    _check_instants(system, instants)
    functions = []
    for leaf in instant_leaves(system):
        path, block = w.leaves[leaf]
        u = w.inputs_of(path, block)
        flat = [name for port in block.inputs for name in u.get(port, [])]
        body = [f"    u[{i}] = {name}" for i, name in enumerate(flat)]
        functions.append((f"inputs_{leaf}", body, "u", len(flat)))
    for leaf, _ in info.sampled:
        path, block = w.leaves[leaf]
        nodes = w.traced(leaf, "outputs")
        flat_nodes = [node for port in block.outputs for node in nodes[port]]
        body: list[str] = []
        w.write(leaf, flat_nodes, [f"y[{i}]" for i in range(len(flat_nodes))], w.inputs_of(path, block),
                w.xs[w.layout.blocks[path]], body)
        functions.append((f"live_{leaf}", body, "y", len(flat_nodes)))
    return functions


def reported_at_run(why) -> bool:
    """Whether a hook that did not trace for ``why`` is a mistake the Python backend reports when the
    instant comes (a missing return, a wrong shape): the driver stops there and the reference, run
    again, raises its error, naming the block, the method and ``t``."""
    reason = "" if why is None else str(why.reason)
    return "returned None" in reason or "returned shape" in reason


def _check_instants(system, instants: dict) -> None:
    """Every instant the driver runs has its compiled function (the hook traced)."""
    from .refusals import NotCompilable, where

    info = system.hybrid
    needed = [("update", leaf) for leaf, _ in info.sampled if system.leaves[leaf][1].n_states]
    needed += [("on_event", leaf, event.name) for leaf, _, event in info.events]
    needed += [("on_restart", leaf) for leaf in info.restarts]
    for key in needed:
        if key in instants:
            continue
        path, block = system.leaves[key[1]]
        why = system._traces()[key[1]].failures.get(key[0])
        if reported_at_run(why):
            continue
        detail = f" ({why.line} -- {why.reason})" if why is not None and why.line else (
            f" ({why.reason})" if why is not None else "")
        raise NotCompilable(f"{where(path, block)}: {key[0]} does not trace{detail}, and the compiled hybrid "
                            "driver runs the traced instants; make it follow the batch rule (no float(), no Python "
                            "if on values, no in-place writes into inputs), or run the diagram with "
                            "backend='python'", block=path)


def hybrid_lines(w, functions, guard) -> list[str]:
    """The text of :func:`write_hybrid`'s functions, each after the model's outputs pass (``guard``:
    the writer's wrapping of a body that calls users' functions)."""
    n = len(w.position)
    unpack = [f"    x{j} = x[{j}]" for j in range(n)]
    lines = []
    for name, body, out, _ in functions:
        lines += ["", "", _DECORATOR, f"def {name}(t, x, k, {out}):", *guard(unpack + w.out_lines + body, [out])]
    return lines


def hybrid_exports(functions, n: int, nk: int) -> dict:
    """The :attr:`.writer.ModelCode.exports` entries of :func:`write_hybrid`'s functions."""
    return {name: (n, nk, size) for name, _, _, size in functions}
