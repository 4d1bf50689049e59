"""The model's functions as numba source, from the blocks' traced graphs.

For a compiled :class:`~blockflow.System` this writes straight-line code
(as :mod:`blockflow.runtime.emit` does for Python floats) for::

    rhs(t, x, k, dx)                 # dx = f(t, x)
    drift_diffusion(t, x, k, dx, g)  # and g, the intensities of the noisy elements
    guards(t, x, k, g)               # every event's guard

Every block contributes the graph its numpy methods traced to
(:mod:`blockflow.compiler.tracer`: ``output``, ``deriv``, ``diffusion``,
``guards``), written out by :func:`blockflow.runtime.emit.emit` in numba's
dialect: the float operations of the numpy methods, in their order. A
user's function inside a block (``Source``, ``Function``) is one opaque
call, compiled by numba. A block whose methods do not trace cannot be
compiled (:class:`NotCompilable` names it, the method and the line where
tracing stopped).

Parameters are data: every parameter element a graph reads is a place in
``k`` (``k[j]``), never written in, so the text depends only on the
diagram's structure and a new value, batch or grid reuses the compiled
code. :attr:`ModelCode.k` is ``(V, nk)``, one row per variant of a
parameter batch.
"""

from __future__ import annotations

import inspect
import re
from dataclasses import dataclass

import numpy as np

from ..runtime.emit import emit
from .failures import guarded_body, wrap_calls, wrapper_text
from .refusals import NotCompilable, where
from .userfunc import fingerprint as _fingerprint
from .writer_hybrid import hybrid_exports, hybrid_lines, write_hybrid

#: numpy's error model: 1/0 is inf and sqrt(-1) NaN, as on the Python backend (not an exception).
_DECORATOR = '@njit(cache=True, error_model="numpy")'


@dataclass
class ModelCode:
    """The generated model source of one system and its parameter values.

    Attributes
    ----------
    source : str
        The functions' text (``N_STATES``, ``N_NOISE``, ``rhs``, ``drift_diffusion``).
    k : ndarray
        ``(V, nk)``: the values every variant's code reads (V = 1 without a batch).
    names : dict
        Global name -> Python object the code calls (a ``Source``'s
        function, say), bound into the module before it compiles.
    owners : dict
        Global name -> the block it belongs to (for messages).
    held_slots : ndarray
        Places in ``k`` that hold the held outputs of sampled blocks, one per
        element of the hybrid loop's held vector ``h`` (a segment writes ``h``
        there: held outputs are constants between sample hits).
    mode_slots : ndarray
        ``(n_states,)``: the place in ``k`` of each discrete state (a mode,
        constant between events) of a block without a sample time, -1 for
        the others (a segment writes the modes there).
    fail_slot : int
        Where a user's function raising is recorded in ``k``, -1 when no
        block calls one (see :func:`write_model`): ``k[fail_slot]`` is the
        failing leaf + 1 (0: none), then ``t`` and the continuous states.
    instants : dict
        The compiled instants (see :func:`_instants`): ``("update", leaf)``,
        ``("on_event", leaf, name)`` and ``("on_restart", leaf)`` -> the name of
        the module's function ``f(t, xb, u, k, out)`` that writes the block's
        new states into ``out`` from its states ``xb``, its inputs ``u``
        (flattened in port order) and the variant's ``k``. A hook that does
        not trace has no entry.
    users : frozenset
        The global names of users' functions (opaque calls), which numba compiles with Python's
        error model (:func:`.userfunc.compile_user`); the other names are the code's own helpers.
    k_sources : tuple
        What each column of ``k`` holds: ``(leaf, param, element)`` for a parameter's element, None
        for a place the driver fills (a mode, a held output, the failure record; 0 at the start).
        :func:`model_values` writes ``k`` for other parameters of the same pattern from it, so a
        ``with_params`` system reuses the code (its text depends on the pattern only).
    exports : dict
        The functions the kernels call by address (see :mod:`.kernels.calls`): name -> the sizes
        of its array arguments, 3 for :data:`~.kernels.calls.SIGNATURE4` (``rhs``, ``guards``)
        and 4 for ``SIGNATURE5`` (``drift_diffusion``, the instants). The module defines
        ``{name}_c(t, *pointers)``, which views the pointers as arrays of those sizes and calls
        ``name``; :meth:`~blockflow.compiled.CompiledModel.address` compiles it as a cfunc.
    guard_states : ndarray
        The continuous states (places of ``x``) that ``guards`` reads, sorted: the hybrid driver
        interpolates only these at the guard points of a step (:func:`guard_cone`).
    """

    source: str
    k: np.ndarray
    names: dict
    owners: dict
    held_slots: np.ndarray
    mode_slots: np.ndarray
    fail_slot: int = -1
    instants: dict = None
    users: frozenset = frozenset()
    exports: dict = None
    k_sources: tuple = ()
    guard_states: np.ndarray = None

    def __post_init__(self) -> None:
        if self.instants is None:
            self.instants = {}
        if self.exports is None:
            self.exports = {}
        if self.guard_states is None:
            self.guard_states = np.zeros(0, dtype=np.int64)
        self._by_leaf = None

    def columns_by_leaf(self) -> dict[int, list[tuple[int, str, int]]]:
        """Leaf -> ``(column, param, element)`` of each of its parameters' places in ``k`` (from :attr:`k_sources`)."""
        if self._by_leaf is None:
            found: dict[int, list] = {}
            for j, source in enumerate(self.k_sources):
                if source is not None:
                    found.setdefault(source[0], []).append((j, source[1], source[2]))
            self._by_leaf = found
        return self._by_leaf


def _variant_params(system) -> list[list[dict]]:
    """Each leaf's ``p`` for each variant (one entry per variant, or one for an unbatched system)."""
    V = system.param_batch or 1
    return [_leaf_variants(block, p, V) for (_, block), p in zip(system.leaves, system._p, strict=True)]


def _leaf_variants(block, p: dict, V: int) -> list[dict]:
    """One leaf's ``p`` for each of the ``V`` variants (the same dict V times when none is batched)."""
    declared = block.params
    batched = {name for name, v in p.items() if np.ndim(v) > declared[name].default.ndim}
    if not batched:
        return [p] * V
    return [{name: (v[..., j] if name in batched else v) for name, v in p.items()} for j in range(V)]


def _distinct(ps: list[dict]) -> list[dict]:
    """A leaf's parameters per variant, or just the one when they are not batched (every entry the same dict)."""
    return ps if ps[1:] and ps[1] is not ps[0] else ps[:1]


def _element(ps: list[dict], name: str, i: int, V: int) -> np.ndarray:
    """``(V,)``: element ``i`` of parameter ``name`` in each variant (one value broadcast when unbatched)."""
    values = np.array([np.ravel(np.asarray(p[name], dtype=float))[i] for p in _distinct(ps)])
    return values if values.size == V else np.broadcast_to(values[0], (V,))


def model_values(code: ModelCode, system, base: np.ndarray | None = None, leaves=None) -> np.ndarray:
    """``(V, nk)``: the ``k`` that :func:`write_model` would write for ``system``, whose pattern is the one
    ``code`` was written for (``system._leaf_values.key()``): the same text, other values.

    With ``base`` (a ``k`` of the same V) only the columns of ``leaves`` are written anew in a copy of it.
    """
    V = system.param_batch or 1
    if base is None:
        k, leaves = np.zeros((V, max(len(code.k_sources), 1))), range(len(system.leaves))
    else:
        k = np.array(base, dtype=float)
    by_leaf = code.columns_by_leaf()
    for leaf in leaves:
        places = by_leaf.get(leaf)
        if places:
            ps = _leaf_variants(system.leaves[leaf][1], system._p[leaf], V)
            for j, name, i in places:
                k[:, j] = _element(ps, name, i, V)
    return k


class _Writer:
    def __init__(self, system) -> None:
        self.system = system
        self.leaves, self.wires, self.layout = system.leaves, system.wires, system.layout
        self.params = _variant_params(system)
        self.V = system.param_batch or 1
        self.sig: dict[str, list[str]] = {}
        self.out_lines: list[str] = []
        self.deriv_lines: list[str] = []
        self.noise_lines: list[str] = []
        self.columns: list[np.ndarray] = []          # each (V,) column of k, in order
        self.sources: list[tuple | None] = []        # what each column holds (ModelCode.k_sources)
        self.names: dict[str, object] = {}
        self.owners: dict[str, str] = {}
        self.comments: list[str] = []
        self.counter = 0
        self.param_places: dict[tuple, str] = {}        # (leaf, param, element) -> its place in k
        self.counter_s = 0
        info = system.hybrid
        self.held = dict(info.held) if info is not None else {}
        self.held_slots = np.full(info.n_held if info is not None else 0, -1, dtype=np.int64)
        # The compiled functions see the continuous states only (discrete ones are the hybrid loop's).
        continuous = info.continuous if info is not None else np.arange(self.layout.n)
        self.position = {int(i): j for j, i in enumerate(continuous)}
        self.mode_slots = np.full(self.layout.n, -1, dtype=np.int64)
        self.xs = []
        for i in range(self.layout.n):
            if i in self.position:
                self.xs.append(f"x{self.position[i]}")
                continue
            self.xs.append(self.k_of(np.zeros(self.V)))          # a mode: constant between events
            self.mode_slots[i] = len(self.columns) - 1
        self.guard_lines: list[str] = []
        self.users: dict[str, int] = {}             # global name -> leaf of every user's Python function

    def mark(self, leaf: int, lines: list[str]) -> None:
        # Which block a failure inside the model's functions came from (see write_model).
        if leaf in self.users.values():
            lines.append(f"    at = {leaf}")

    def k_of(self, values, source: tuple | None = None) -> str:
        """A new place in ``k`` holding ``values`` (one per variant): parameter element ``source``
        (``(leaf, param, element)``), or None for a place the driver fills."""
        self.columns.append(np.broadcast_to(np.asarray(values, dtype=float), (self.V,)))
        self.sources.append(source)
        return f"k[{len(self.columns) - 1}]"

    # -- the traced graphs ---------------------------------------------------------------------
    def traced(self, leaf: int, hook: str):
        """The leaf's traced ``hook`` (its nodes), or :class:`NotCompilable` saying why it did not trace."""
        path, block = self.leaves[leaf]
        trace = self.system._traces()[leaf]
        nodes = getattr(trace, hook)
        if nodes is None:
            why = trace.failures.get("output" if hook == "outputs" else hook)
            where_ = f"{why.line} -- {why.reason}" if why is not None and why.line else (
                why.reason if why is not None else "no trace")
            raise NotCompilable(
                f"{where(path, block)}: {'output' if hook == 'outputs' else hook} does not trace ({where_}), and the "
                "compiled backend runs the traced graph of a block's methods; make the method follow the batch "
                "rule (no float(), no Python if on values, no in-place writes into inputs), or run the diagram "
                "with backend='python'", block=path)
        return nodes

    def param_text(self, leaf: int, name: str, i: int) -> str:
        """The place in ``k`` of element ``i`` of parameter ``name`` of ``leaf`` (one value per variant)."""
        key = (leaf, name, i)
        found = self.param_places.get(key)
        if found is None:
            found = self.param_places[key] = self.k_of(_element(self.params[leaf], name, i, self.V), key)
        return found

    def write(self, leaf: int, nodes, targets: list[str], u, xb, lines: list[str]) -> None:
        """``targets = nodes`` of ``leaf`` as numba statements into ``lines``."""
        path, _ = self.leaves[leaf]

        def name_of(sym: tuple) -> str:
            kind = sym[0]
            if kind == "t":
                return "t"
            if kind == "x":
                return xb[sym[1]]
            if kind == "u":
                return u[sym[1]][sym[2]]
            return self.param_text(leaf, sym[1], sym[2])

        self.counter += 1
        code_prefix = f"_e{self.counter}_"
        code = emit(nodes, name_of, prefix=code_prefix, dialect="numba")
        opaque = re.compile(rf"{re.escape(code_prefix)}f\d+$")
        for name, obj in code.globals.items():
            self.names[name] = obj
            self.owners[name] = path
            if inspect.isfunction(obj) or hasattr(obj, "py_func"):
                if opaque.match(name):             # an opaque call: a user's function (emit's helpers are not)
                    self.users[name] = leaf
                self.comments.append(f"# {name}: {_fingerprint(obj)}")
        self.mark(leaf, lines)
        lines.extend(f"    {line}" for line in code.lines)
        lines.extend(f"    {target} = {text}" for target, text in zip(targets, code.results, strict=True))

    # -- code -----------------------------------------------------------------------------------
    def inputs_of(self, path, block) -> dict[str, list[str]]:
        sources = {port: ".".join(self.wires[(path, port)]) for port in block.inputs}
        return {port: self.sig[src] for port, src in sources.items() if src in self.sig}

    def outputs(self, step) -> None:
        path, block = self.leaves[step.leaf]
        if step.leaf in self.held:
            self.held_outputs(step.leaf, path, block)
            return
        nodes = self.traced(step.leaf, "outputs")
        xb = self.xs[self.layout.blocks[path]]
        targets = []
        for port, out in block.outputs.items():
            names = [f"s{self.counter_s + i}" for i in range(out.width)]
            self.counter_s += out.width
            self.sig[f"{path}.{port}"] = names
            targets += names
        ports = list(block.outputs)
        self.write(step.leaf, [n for port in ports for n in nodes[port]], targets, self.inputs_of(path, block), xb,
                   self.out_lines)

    def held_outputs(self, leaf, path, block) -> None:
        """A sampled block's outputs are held between its hits: places of ``k`` the hybrid loop fills."""
        for port in block.outputs:
            rows = range(*self.held[leaf][port].indices(self.held_slots.size))
            names = []
            for row in rows:
                place = self.k_of(np.zeros(self.V))
                self.held_slots[row] = len(self.columns) - 1
                names.append(place)
            self.sig[f"{path}.{port}"] = names

    def derivs(self, step) -> None:
        path, block = self.leaves[step.leaf]
        if step.n == 0:               # a block with discrete states only: nothing moves between its hits
            return
        nodes = self.traced(step.leaf, "deriv")
        sl = self.layout.blocks[path]
        xb = self.xs[sl]
        u = self.inputs_of(path, block)
        targets = [f"dx[{self.position[i]}]" for i in range(sl.start, sl.stop) if i in self.position]
        self.write(step.leaf, nodes, targets, u, xb, self.deriv_lines)
        if step.m:
            noise = self.traced(step.leaf, "diffusion")
            start = step.noise.start
            self.write(step.leaf, noise, [f"g[{start + i}]" for i in range(step.m)], u, xb, self.noise_lines)


def _guards(w: _Writer, system) -> None:
    """The guard expressions of every event, in the order of ``Hybrid.events`` (``g[e]``)."""
    info = system.hybrid
    if info is None or not info.events:
        return
    by_leaf: dict[int, list[tuple[int, str]]] = {}
    for e, (leaf, name, _) in enumerate(info.events):
        by_leaf.setdefault(leaf, []).append((e, name.rsplit(".", 1)[1]))
    for leaf, events in by_leaf.items():
        path, block = w.leaves[leaf]
        guards = w.traced(leaf, "guards")
        w.write(leaf, [guards[short] for _, short in events], [f"g[{e}]" for e, _ in events],
                w.inputs_of(path, block), w.xs[w.layout.blocks[path]], w.guard_lines)


def _instants(w: _Writer, system) -> tuple[list[str], dict]:
    """The hybrid blocks' instants as numba functions ``f(t, xb, u, k, out)`` (see :attr:`ModelCode.instants`).

    At a sample hit, an event or a restart the engine calls the block with its own states ``xb`` and its
    inputs at that instant; the function writes ``x+`` (every state, unchanged ones as they were).
    """
    lines, found = [], {}
    info = system.hybrid
    if info is None:
        return lines, found
    traces = system._traces()
    for leaf, (_, block) in enumerate(w.leaves):
        hooks = []
        if block.sample_time is not None and block.n_states:
            hooks.append((("update", leaf), traces[leaf].update, f"update_{leaf}"))
        for j, name in enumerate(block.events):
            nodes = traces[leaf].on_event.get(name) if traces[leaf].on_event is not None else None
            hooks.append((("on_event", leaf, name), nodes, f"on_event_{leaf}_{j}"))
        if block.has_restart:
            hooks.append((("on_restart", leaf), traces[leaf].on_restart, f"on_restart_{leaf}"))
        widths = [(port, ip.width) for port, ip in block.inputs.items()]
        starts = np.cumsum([0] + [width for _, width in widths])
        u = {port: [f"u[{starts[i] + j}]" for j in range(width)] for i, (port, width) in enumerate(widths)}
        xb = [f"xb[{i}]" for i in range(block.n_states)]
        for key, nodes, fname in hooks:
            if nodes is None:
                continue
            body: list[str] = []
            w.write(leaf, nodes, [f"out[{i}]" for i in range(block.n_states)], u, xb, body)
            body = [ln for ln in body if not ln.startswith("    at = ")] or ["    pass"]
            lines += ["", _DECORATOR, f"def {fname}(t, xb, u, k, out):", *body]
            found[key] = fname
    return lines, found


def write_model(system) -> ModelCode:
    """The generated model source and values of ``system`` (see the module docstring).

    Raises
    ------
    NotCompilable
        A block whose output, deriv, diffusion or guards does not trace.
    """
    if system._staged():
        raise NotCompilable("some block is evaluated in stages (an output with direct feedthrough and one "
                            "without, inside a loop); the compiled backend writes each block once")
    w = _Writer(system)
    plan = system.plan
    for step in plan.output_steps:
        w.outputs(step)
    for step in plan.deriv_steps:
        w.derivs(step)
    _guards(w, system)
    instant_lines, instants = _instants(w, system)
    hybrid_functions = write_hybrid(w, system, instants)          # the hybrid driver's inputs and live outputs
    n, m = len(w.position), system.n_noise
    unpack = [f"    x{j} = x[{j}]" for j in range(n)]
    body = unpack + w.out_lines + w.deriv_lines
    guard_body, guard_states = guard_cone(w, n)
    n_guards = len(system.hybrid.events) if system.hybrid is not None else 0
    fail, wrappers = -1, []
    if w.users:                     # a user's function: its raise is caught (see .failures)
        fail = len(w.columns)
        for _ in range(2 + n):
            w.k_of(np.zeros(w.V))
        wrappers = [wrapper_text(name) for name in w.users]
    guard = _plain if fail < 0 else _user_guard(w)
    lines = [*w.comments, f"N_STATES = {n}", f"N_NOISE = {m}", f"N_GUARDS = {n_guards}", f"FAIL_SLOT = {fail}",
             "", "", *wrappers, "", _DECORATOR, "def rhs(t, x, k, dx):", *guard(body, ["dx"]), "", "",
             _DECORATOR, "def drift_diffusion(t, x, k, dx, g):", *guard(body + w.noise_lines, ["dx", "g"]), "", "",
             _DECORATOR, "def guards(t, x, k, g):", *guard(guard_body, ["g"]), "",
             *instant_lines, *hybrid_lines(w, hybrid_functions, guard)]
    k = np.stack(w.columns, axis=-1) if w.columns else np.zeros((w.V, 1))
    nk = k.shape[-1]
    exports = {"rhs": (n, nk, n), "drift_diffusion": (n, nk, n, m), "guards": (n, nk, n_guards)}
    for key, fname in instants.items():
        block = w.leaves[key[1]][1]
        exports[fname] = (block.n_states, sum(ip.width for ip in block.inputs.values()), nk, block.n_states)
    exports.update(hybrid_exports(hybrid_functions, n, nk))
    lines += export_lines(exports)
    return ModelCode("\n".join(lines), np.ascontiguousarray(k, dtype=float), w.names, w.owners, w.held_slots,
                     w.mode_slots, fail, instants, frozenset(w.users), exports, tuple(w.sources), guard_states)


_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def guard_cone(w: _Writer, n: int) -> tuple[list[str], np.ndarray]:
    """The body of ``guards`` and the continuous states it reads: the guard lines and only the output
    lines they depend on (a backward slice over the names the lines assign), with only the states read.

    The hybrid driver evaluates the guards at every guard point of every step, each after interpolating
    the states it reads, so an output the guards do not need (an integrator behind a ``Saturation``'s
    input, say) costs nothing there. A diagram that calls a user's function keeps every line and state:
    the reference evaluates every output at a guard point, and a user's function may raise there.
    """
    if w.users:
        return [f"    x{j} = x[{j}]" for j in range(n)] + w.out_lines + w.guard_lines, np.arange(n, dtype=np.int64)
    needed = {name for line in w.guard_lines for name in _NAME.findall(line.split(" = ", 1)[1])}
    kept = []
    for line in reversed(w.out_lines):
        target, expression = line.strip().split(" = ", 1)
        if target in needed:
            kept.append(line)
            needed.update(_NAME.findall(expression))
    states = [j for j in range(n) if f"x{j}" in needed]
    body = [f"    x{j} = x[{j}]" for j in states] + kept[::-1] + w.guard_lines
    return body, np.array(states, dtype=np.int64)


def export_lines(exports: dict) -> list[str]:
    """The ``{name}_c`` functions of :attr:`ModelCode.exports`: pointers viewed as arrays, then ``name``.

    They are plain functions in the text: :meth:`~blockflow.compiled.CompiledModel.address` makes
    each a cfunc once the module's globals (users' functions) are bound, since a cfunc compiles
    when it is made.
    """
    lines = []
    for name, sizes in exports.items():
        pointers = [f"p{i}" for i in range(len(sizes))]
        views = ", ".join(f"carray({p}, ({size},))" for p, size in zip(pointers, sizes, strict=True))
        lines += ["", "", f"def {name}_c(t, {', '.join(pointers)}):", f"    {name}(t, {views})"]
    return lines


def _plain(lines: list[str], outputs: list[str]) -> list[str]:
    return lines or ["    pass"]


def _user_guard(w: _Writer):
    """A model function's body with its user's function calls wrapped (see :mod:`.failures`)."""
    def guard(lines: list[str], outputs: list[str]) -> list[str]:
        wrapped = [wrap_calls(line, w.users) for line in lines]
        whole = any(left for _, left in wrapped)
        return guarded_body([line for line, _ in wrapped], outputs, whole)
    return guard
