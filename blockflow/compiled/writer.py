"""The model's functions as numba source, from the blocks' forms.

For a compiled :class:`~blockflow.System` this writes straight-line code
(as :mod:`blockflow.runtime.codegen` does for Python floats) for::

    rhs(t, x, k, dx)                 # dx = f(t, x)
    drift_diffusion(t, x, k, dx, g)  # and g, the intensities of the noisy elements

Every block contributes its equations through one of its forms, tried in
this order: :meth:`~blockflow.model.block.Block.linear_form` (sums of
products), :meth:`~blockflow.model.block.Block.compiled_form` (a scalar
form for compiled code only, which may call a Python function numba
compiles: ``Source``, ``Function``), :meth:`~blockflow.model.block.Block.scalar_form`
(its expressions); a noisy block gives its noise
intensities by :meth:`~blockflow.model.block.Block.diffusion_form`. A
block with none of them cannot be compiled (:class:`NotCompilable` names
it).

Parameters are data: every coefficient of a linear form and every
parameter of a scalar form is read from ``k`` (``k[j]``), never written
in, so the text depends only on the diagram's structure and a new value,
batch or grid reuses the compiled code. For a parameter batch each
variant's forms are taken at its own parameters; a linear coefficient
that is nonzero in any variant has a place in ``k`` (:attr:`ModelCode.k`
is ``(V, nk)``, one row per variant).
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass

import numpy as np

from ..errors import BlockflowError
from ..model import forms
from ..model.forms import FormError, where
from .failures import guarded_body, wrap_calls, wrapper_text
from .userfunc import fingerprint as _fingerprint

#: Matrices of a linear form with at most this many entries are written whole, zeros too: a parameter
#: that becomes 0 (a gain swept through it) then changes no code. Larger ones keep their sparsity.
DENSE_PART = 64
#: numpy's error model: 1/0 is inf and sqrt(-1) NaN, as on the Python backend (not an exception).
_DECORATOR = '@njit(cache=True, error_model="numpy")'


class NotCompilable(BlockflowError):
    """A diagram (a block of it) that the compiled backend cannot evaluate; the message says which and why.

    Attributes
    ----------
    block : str or None
        The block's name, where one block is the reason.
    """

    def __init__(self, message: str, *, block: str | None = None) -> None:
        super().__init__(message)
        self.block = block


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
    """

    source: str
    k: np.ndarray
    names: dict
    owners: dict
    held_slots: np.ndarray
    mode_slots: np.ndarray
    fail_slot: int = -1


def _variant_params(system) -> list[list[dict]]:
    """Each leaf's ``p`` for each variant (one entry per variant, or one for an unbatched system)."""
    per_leaf = system._p
    V = system.param_batch or 1
    out = []
    for (_, block), p in zip(system.leaves, per_leaf, strict=True):
        declared = block.params
        batched = {name for name, v in p.items() if np.ndim(v) > declared[name].default.ndim}
        if not batched:
            out.append([p] * V)
        else:
            out.append([{name: (v[..., j] if name in batched else v) for name, v in p.items()} for j in range(V)])
    return out


def _distinct(ps: list[dict]) -> list[dict]:
    """A leaf's parameters per variant, or just the one when they are not batched (every entry the same dict)."""
    return ps if ps[1:] and ps[1] is not ps[0] else ps[:1]


def _form(path: str, block, p):
    """``("linear", parts)``, ``("scalar", form)`` or ``("none", None)`` for parameters ``p``."""
    linear, scalar = forms.check(path, block, p)
    if linear is not None:
        return "linear", forms.linear_parts(block, linear)
    try:
        compiled = block.compiled_form(p)
    except BlockflowError:
        raise
    except Exception as exc:
        raise FormError(f"{where(path, block)}: compiled_form(p) raised {type(exc).__name__}: {exc}",
                        block=path) from exc
    scalar = compiled if compiled is not None else scalar
    if scalar is not None:
        return "scalar", scalar
    return "none", None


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
        self.names: dict[str, object] = {}
        self.owners: dict[str, str] = {}
        self.comments: list[str] = []
        self.counter = 0
        self.forms: dict[int, tuple] = {}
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

    def k_of(self, values) -> str:
        """A new place in ``k`` holding ``values`` (one per variant)."""
        self.columns.append(np.broadcast_to(np.asarray(values, dtype=float), (self.V,)))
        return f"k[{len(self.columns) - 1}]"

    # -- forms ------------------------------------------------------------------------------
    def form(self, leaf: int):
        """The leaf's form, the same in every variant (else :class:`NotCompilable`)."""
        found = self.forms.get(leaf)
        if found is not None:
            return found
        path, block = self.leaves[leaf]
        ps = self.params[leaf]
        kinds = [_form(path, block, p) for p in _distinct(ps)]
        first = kinds[0]
        if first[0] == "none":
            raise NotCompilable(
                f"{where(path, block)} gives no linear_form, scalar_form or compiled_form, so the compiled "
                "backend cannot evaluate it; give the block one of them (see blockflow.compiled), or run it with "
                "backend='auto', which runs such a diagram on the Python backend", block=path)
        if any(kind[0] != first[0] for kind in kinds):
            raise NotCompilable(f"{where(path, block)}: its variants give different kinds of forms (linear in "
                                "some, not in others); the compiled backend needs one structure for a batch",
                                block=path)
        if first[0] == "linear":
            keys = [key for key, _ in first[1]]
            stacks = {}
            for kind in kinds:
                if [key for key, _ in kind[1]] != keys:
                    raise NotCompilable(f"{where(path, block)}: its variants give linear forms of different "
                                        "parts", block=path)
            for i, key in enumerate(keys):
                stacks[key] = np.stack([kind[1][i][1] for kind in kinds], axis=-1)      # (r, c, V')
            found = ("linear", stacks)
        else:
            found = ("scalar", [kind[1] for kind in kinds])
        self.forms[leaf] = found
        return found

    def linear_terms(self, stack, names_in, row: int) -> list[str]:
        """``sum_c M[row, c] * names_in[c]``: every entry of a small matrix (so that a coefficient that
        becomes 0 changes no code), the entries nonzero in some variant of a large one."""
        if stack.shape[0] * stack.shape[1] <= DENSE_PART:
            columns = range(stack.shape[1])
        else:
            columns = np.flatnonzero(np.any(stack[row] != 0, axis=-1))
        terms = []
        for c in columns:
            terms.append(f"{self.k_of(self._per_variant(stack[row, c]))} * {names_in[c]}")
        return terms

    def _per_variant(self, values: np.ndarray) -> np.ndarray:
        return values if values.size == self.V else np.broadcast_to(values[0], (self.V,))

    def scalar_fields(self, leaf: int, form_list, u, xb) -> dict:
        """Format fields of a scalar form: parameters as places of ``k``, names as globals."""
        path, block = self.leaves[leaf]
        ps = self.params[leaf]
        local = {}
        for key, obj in form_list[0].names.items():
            name = f"n{leaf}_{key}"
            objs = [f.names.get(key) for f in form_list]
            if any(o is not obj for o in objs):
                raise NotCompilable(f"{where(path, block)}: its variants' forms name different objects for "
                                    f"{key!r}", block=path)
            self.names[name] = obj
            self.owners[name] = path
            if inspect.isfunction(obj) or hasattr(obj, "py_func"):
                self.users[name] = leaf
            self.comments.append(f"# {name}: {_fingerprint(obj)}")
            local[key] = name
        params = {}
        for pname in block.params:
            values = np.stack([np.reshape(np.asarray(p[pname], dtype=float), -1) for p in ps], axis=-1)  # (s, V')
            texts = [self.k_of(self._per_variant(values[i])) for i in range(values.shape[0])]
            params[pname] = texts[0] if np.ndim(ps[0][pname]) == 0 else texts
        return forms.fields(path, block, form_list[0], u, xb, "t", local, params)

    def render(self, leaf, form_list, exprs_of, width, values, what) -> list[str]:
        path, block = self.leaves[leaf]
        texts = forms.render(path, block, exprs_of(form_list[0]), width, values, what)
        for other in form_list[1:]:
            if list(exprs_of(other)) != list(exprs_of(form_list[0])):
                raise NotCompilable(f"{where(path, block)}: its variants give different scalar_form expressions "
                                    f"for {what}; the compiled backend needs one structure for a batch", block=path)
        return texts

    # -- code -----------------------------------------------------------------------------------
    def inputs_of(self, path, block) -> dict[str, list[str]]:
        sources = {port: ".".join(self.wires[(path, port)]) for port in block.inputs}
        return {port: self.sig[src] for port, src in sources.items() if src in self.sig}

    def outputs(self, step) -> None:
        path, block = self.leaves[step.leaf]
        if step.leaf in self.held:
            self.held_outputs(step.leaf, path, block)
            return
        kind, data = self.form(step.leaf)
        xb = self.xs[self.layout.blocks[path]]
        u = self.inputs_of(path, block)
        values = self.scalar_fields(step.leaf, data, u, xb) if kind == "scalar" else None
        self.mark(step.leaf, self.out_lines)
        for port, out in block.outputs.items():
            names = [f"s{self.counter + i}" for i in range(out.width)]
            self.counter += out.width
            self.sig[f"{path}.{port}"] = names
            if kind == "linear":
                for i, name in enumerate(names):
                    terms = self.linear_terms(data[("C", port)], xb, i) if ("C", port) in data else []
                    for key, stack in data.items():
                        if key[0] == "D" and key[1][0] == port:
                            terms += self.linear_terms(stack, u[key[1][1]], i)
                    if ("y0", port) in data:
                        terms += [self.k_of(self._per_variant(data[("y0", port)][i, 0]))]
                    self.out_lines.append(f"    {name} = {' + '.join(terms) if terms else '0.0'}")
            else:
                exprs = self.render(step.leaf, data, lambda f, port=port: f.outputs.get(port, ()), out.width,
                                    values, f"output {port!r}")
                self.out_lines.extend(f"    {name} = {expr}" for name, expr in zip(names, exprs, strict=True))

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
        kind, data = self.form(step.leaf)
        sl = self.layout.blocks[path]
        xb = self.xs[sl]
        u = self.inputs_of(path, block)
        targets = [f"dx[{self.position[i]}]" for i in range(sl.start, sl.stop) if i in self.position]
        if kind == "linear":
            if ("A", None) not in data and block.n_states:
                raise NotCompilable(f"{where(path, block)}: its linear_form has states but no A", block=path)
            for i, target in enumerate(targets):
                terms = self.linear_terms(data[("A", None)], xb, i)
                for key, stack in data.items():
                    if key[0] == "B":
                        terms += self.linear_terms(stack, u[key[1]], i)
                if ("x_const", None) in data:
                    terms += [self.k_of(self._per_variant(data[("x_const", None)][i, 0]))]
                self.deriv_lines.append(f"    {target} = {' + '.join(terms) if terms else '0.0'}")
        else:
            if not data[0].derivs:
                raise NotCompilable(f"{where(path, block)}: its form gives no derivs for its {block.n_continuous} "
                                    "continuous states", block=path)
            values = self.scalar_fields(step.leaf, data, u, xb)
            self.mark(step.leaf, self.deriv_lines)
            exprs = self.render(step.leaf, data, lambda f: f.derivs, block.n_continuous, values, "derivs")
            self.deriv_lines.extend(f"    {target} = {expr}" for target, expr in zip(targets, exprs, strict=True))
        if step.m:
            self.noise(step, path, block, u, xb)

    def noise(self, step, path, block, u, xb) -> None:
        ps = self.params[step.leaf]
        exprs = [block.diffusion_form(p) for p in _distinct(ps)]
        if exprs[0] is None:
            raise NotCompilable(f"{where(path, block)} declares noise but gives no diffusion_form, so the compiled "
                                "backend cannot evaluate its noise intensities; give it one (see blockflow.compiled)",
                                block=path)
        forms_ = [forms.ScalarFormLike(outputs={}, derivs=list(e)) for e in exprs]
        values = self.scalar_fields(step.leaf, forms_, u, xb)
        self.mark(step.leaf, self.noise_lines)
        texts = self.render(step.leaf, forms_, lambda f: f.derivs, step.m, values, "diffusion_form")
        start = step.noise.start
        self.noise_lines.extend(f"    g[{start + i}] = {text}" for i, text in enumerate(texts))


def _guards(w: _Writer, system) -> None:
    """The guard expressions of every event, in the order of ``Hybrid.events`` (``g[e]``)."""
    info = system.hybrid
    if info is None or not info.events:
        return
    written: dict[int, dict] = {}
    for e, (leaf, name, _) in enumerate(info.events):
        path, block = w.leaves[leaf]
        if leaf not in written:
            ps = w.params[leaf]
            exprs = [block.guard_form(p) for p in _distinct(ps)]
            if exprs[0] is None:
                raise NotCompilable(f"{where(path, block)} has events but gives no guard_form, so the compiled "
                                    "backend cannot locate them; give it one (see blockflow.Block.guard_form), or "
                                    "run it with backend='auto'", block=path)
            names = list(block.events)
            form_list = [forms.ScalarFormLike(outputs={}, derivs=[ex[n] for n in names]) for ex in exprs]
            values = w.scalar_fields(leaf, form_list, w.inputs_of(path, block), w.xs[w.layout.blocks[path]])
            texts = w.render(leaf, form_list, lambda f: f.derivs, len(names), values, "guard_form")
            written[leaf] = dict(zip(names, texts, strict=True))
        short = name.rsplit(".", 1)[1]
        w.mark(leaf, w.guard_lines)
        w.guard_lines.append(f"    g[{e}] = {written[leaf][short]}")


def write_model(system) -> ModelCode:
    """The generated model source and values of ``system`` (see the module docstring).

    Raises
    ------
    NotCompilable
        A block gives no form the compiled backend can use, or a batch's
        variants differ in structure.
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
    n, m = len(w.position), system.n_noise
    unpack = [f"    x{j} = x[{j}]" for j in range(n)]
    body = unpack + w.out_lines + w.deriv_lines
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
             _DECORATOR, "def guards(t, x, k, g):", *guard(unpack + w.out_lines + w.guard_lines, ["g"]), ""]
    k = np.stack(w.columns, axis=-1) if w.columns else np.zeros((w.V, 1))
    return ModelCode("\n".join(lines), np.ascontiguousarray(k, dtype=float), w.names, w.owners, w.held_slots,
                     w.mode_slots, fail)


def _plain(lines: list[str], outputs: list[str]) -> list[str]:
    return lines or ["    pass"]


def _user_guard(w: _Writer):
    """A model function's body with its user's function calls wrapped (see :mod:`.failures`)."""
    def guard(lines: list[str], outputs: list[str]) -> list[str]:
        wrapped = [wrap_calls(line, w.users) for line in lines]
        whole = any(left for _, left in wrapped)
        return guarded_body([line for line, _ in wrapped], outputs, whole)
    return guard
