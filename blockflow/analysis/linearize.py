"""Linearise a diagram at an operating point into a ``control.StateSpace``.

``linearize(d, x, u, t, inputs=["plant.u"], outputs=["sensor.y"])`` returns

    dx' = A dx + B du,   dy = C dx + D du

around the operating point ``(t, x, u)``, with the states named as in the
compiled diagram (``"plant.x[0]"``), the inputs and outputs named by their
ports (``"plant.u"``, ``"sensor.y"``; ``"block.port[i]"`` for wider ports).

**Linearisation inputs open the wire.** An input ``"block.port"`` names an
input port (of a leaf block, or an exposed input of a subsystem such as
``"feedback_loop.r"``). The wire into that port is cut and the port is driven
from outside by ``ū + du``: ``ū`` is the operating value (by default what the
wire carries at ``(t, x)``; 0 for an unwired port) and ``du`` the
linearisation input. This is Simulink's *open-loop input* point: to get a
closed-loop transfer function, name the port where the reference enters the
loop (the reference source is outside the loop, so nothing is opened); to
get the loop transfer function, name a port inside the loop. A name without a
dot is an exposed input of the diagram itself (as in python-control's
``linearize``, which perturbs a system's own inputs); exposed inputs that are
not linearisation inputs are held at their value in ``u`` (default 0).

The Jacobians are exact: the diagram's Jacobian is assembled by the chain
rule from each block's partial derivatives, which come from the block's
traced graph (:mod:`blockflow.runtime.jacobian`), with the cut ports as
extra variables (their hold states). A block whose method does not trace
is differentiated by central differences with Richardson extrapolation
(:func:`blockflow.runtime.differences.central_difference`: exact up to
rounding where the block is linear, accurate to about ``step**4``
otherwise); ``lin.jacobian_method`` is ``"exact"`` when every block traced
and ``"differences"`` when some block's partials are numerical. Only the
drift is linearised: noise declared with ``add_noise`` is left out.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from ..compiler.build import compile as compile_diagram
from ..errors import BlockEvaluationError, BlockflowError, ParameterError, WiringError
from ..model.block import Block
from ..model.checks import real_array
from ..model.diagram import Diagram, input_widths

_LINEARIZED_SYSTEM = None


def _positions(key, index: dict, labels: list) -> list[int]:
    """The rows (or columns) that one half of ``lin[outputs, inputs]`` selects.

    ``key`` is a slice, a label, an integer (negative counts from the end) or a
    sequence of labels and integers; ``index`` maps labels to positions.
    """
    if isinstance(key, slice):
        return list(range(len(labels)))[key]
    items = [key] if isinstance(key, (str, int, np.integer)) else list(key)
    out = []
    for item in items:
        if isinstance(item, str):
            if item not in index:
                raise KeyError(f"no signal {item!r}; signals are {labels}")
            out.append(index[item])
        else:
            out.append(int(item) % len(labels))
    return out


class _DottedNames:
    """The methods of :class:`LinearizedSystem`, which adds ``control.StateSpace`` as a base on first use."""

    @classmethod
    def named(cls, A, B, C, D, states: Sequence[str], inputs: Sequence[str], outputs: Sequence[str],
              name: str):
        """The system ``(A, B, C, D)`` with these labels (dots allowed).

        Parameters
        ----------
        A, B, C, D : array_like
            The state-space matrices.
        states : sequence of str
            One label per state (``"plant.x[0]"``).
        inputs, outputs : sequence of str
            One label per input and per output (``"plant.u"``, ``"sensor.y"``).
        name : str
            The system's name.

        Returns
        -------
        LinearizedSystem
        """
        sys = cls(A, B, C, D, states=list(states), name=name)
        sys.input_index = {label: i for i, label in enumerate(inputs)}
        sys.output_index = {label: i for i, label in enumerate(outputs)}
        return sys

    def plain(self):
        """The same system as a plain ``control.StateSpace``, with '_' for '.' in signal names.

        Input and output names such as ``"plant.u"`` become ``"plant_u"``, as
        python-control requires.

        Returns
        -------
        control.StateSpace
        """
        import control

        return control.ss(self.A, self.B, self.C, self.D, name=self.name, states=self.state_labels,
                          inputs=[s.replace(".", "_") for s in self.input_labels],
                          outputs=[s.replace(".", "_") for s in self.output_labels])

    def frequency_response(self, omega=None, squeeze=None):
        """As ``control.StateSpace.frequency_response``, keeping the dotted names.

        Parameters
        ----------
        omega : array_like, optional
            Frequencies in rad/s (default: chosen by python-control).
        squeeze : bool, optional
            As for ``control.StateSpace.frequency_response``.

        Returns
        -------
        control.FrequencyResponseData
        """
        response = self.plain().frequency_response(omega, squeeze=squeeze)
        response.input_index = dict(self.input_index)
        response.output_index = dict(self.output_index)
        return response

    def sample(self, *args, **kwargs):
        """As ``control.StateSpace.sample``, on :meth:`plain` (names with '_').

        Parameters
        ----------
        *args, **kwargs
            Passed on to ``control.StateSpace.sample`` (``Ts``, ``method``, ...).

        Returns
        -------
        control.StateSpace
            The discrete-time system.
        """
        return self.plain().sample(*args, **kwargs)

    def __getitem__(self, key):
        if not isinstance(key, tuple) or len(key) != 2:
            raise IndexError("index a state-space system by [outputs, inputs]")
        o = _positions(key[0], self.output_index, self.output_labels)
        i = _positions(key[1], self.input_index, self.input_labels)
        return _linearized_system_class().named(
            self.A, self.B[:, i], self.C[o, :], self.D[np.ix_(o, i)], self.state_labels,
            [self.input_labels[k] for k in i], [self.output_labels[k] for k in o], self.name)


def _linearized_system_class():
    """Create the LinearizedSystem class on first use, so that importing
    blockflow does not import python-control."""
    global _LINEARIZED_SYSTEM
    if _LINEARIZED_SYSTEM is not None:
        return _LINEARIZED_SYSTEM
    import control

    class LinearizedSystem(_DottedNames, control.StateSpace):
        """A ``control.StateSpace`` that keeps blockflow's dotted signal names.

        States are named as in the compiled diagram (``"plant.x[0]"``), inputs and
        outputs by their ports (``"plant.u"``, ``"sensor.y"``). python-control's
        constructors do not accept a dot in an input or output name, so functions
        that copy names into a new system (``control.tf(lin)``, ``control.ss(lin)``)
        need :meth:`plain` first: ``control.tf(lin.plain())``. Indexing by name
        (``lin["sensor.y", "plant.u"]``), ``feedback``, ``series``, ``margin``,
        ``poles``, time responses, :meth:`frequency_response` (and so Bode plots)
        and :meth:`sample` work directly.
        """

    LinearizedSystem.__module__ = __name__
    _LINEARIZED_SYSTEM = LinearizedSystem
    return LinearizedSystem


def __getattr__(name: str):
    if name == "LinearizedSystem":
        return _linearized_system_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _labels(name: str, width: int) -> list[str]:
    return [name] if width == 1 else [f"{name}[{i}]" for i in range(width)]


def _resolve_input(diagram: Diagram, name: str) -> int:
    """Check that ``name`` is an input port (dotted path) or an exposed input; return its width."""
    if not isinstance(name, str):
        raise WiringError(f"linearize: input {name!r} is not a port name; expected 'block.port'")
    parts = name.split(".")
    if len(parts) == 1:
        if name not in diagram.exposed_inputs:
            raise WiringError(
                f"linearize: no input {name!r}; name an input port 'block.port' or an exposed input of the "
                f"diagram {list(diagram.exposed_inputs)}"
            )
        return diagram.input_widths()[name]
    node: Any = diagram
    for k, part in enumerate(parts[:-1]):
        where = ".".join(parts[:k]) or "the diagram"
        if not isinstance(node, Diagram) or part not in node.blocks:
            known = list(node.blocks) if isinstance(node, Diagram) else []
            raise WiringError(f"linearize: input {name!r}: no block {part!r} in {where}; blocks are {known}")
        node = node.blocks[part]
    widths = input_widths(node)
    port = parts[-1]
    if port not in widths:
        raise WiringError(
            f"linearize: input {name!r}: {'.'.join(parts[:-1])!r} has no input {port!r}; its inputs are "
            f"{list(widths)} (linearisation inputs are input ports; outputs go in outputs=)"
        )
    return widths[port]


class _Hold(Block):
    """Drives a cut port during linearisation: a state ``v`` with ``v' = 0`` and ``y = v``."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.add_output("y", width, depends_on=())
        self.add_state("v", width)

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return np.zeros_like(x)


def _operating_state(system, x: Any, keep: np.ndarray, labels: list[str]) -> np.ndarray:
    """The full state (hold states included) for the user's ``x``: None, a vector of the
    diagram's own states, or overrides by name."""
    if x is None or isinstance(x, Mapping):
        return system.initial_state(x)
    arr = real_array(x, owner="linearize", name="x", expected="the operating state: a vector or a mapping by name",
                     finite=False)
    if arr.shape != (keep.size,):
        raise ParameterError(f"linearize: x got shape {arr.shape}, expected ({keep.size},) for the states "
                             f"{labels} or a mapping by name")
    if not np.all(np.isfinite(arr)):
        raise ParameterError("linearize: x has non-finite values")
    z = np.array(system.x0)
    z[keep] = arr
    return z


class _Rebuilder:
    """Copies a diagram, replacing each cut input's wire by a hold block."""

    def __init__(self, cuts: set[str], widths: dict[str, int]) -> None:
        self.cuts = cuts
        self.widths = widths
        self.drivers: dict[str, Any] = {}       # full input name -> full source name, or ("exposed", name)
        self.constants: dict[str, str] = {}     # key (input name) -> full name of its hold block

    def build(self, d: Diagram, prefix: str = "") -> tuple[Diagram, set[str]]:
        """The copy of ``d`` (``prefix`` is its path, ``"loop."``), and the exposed inputs of ``d`` that
        the copy drops because every port they drive is cut."""
        new, gone = Diagram(), {}
        used = set(d.blocks)

        def constant(key: str, dsts: Iterable[str], width: int) -> None:
            k = 0
            while f"_lin{k}" in used:
                k += 1
            used.add(f"_lin{k}")
            new.add(f"_lin{k}", _Hold(width))
            for dst in dsts:
                new.connect(f"_lin{k}.y", dst)
            self.constants[key] = f"{prefix}_lin{k}"

        def vanished(ref: str) -> bool:
            block, port = ref.split(".")
            return port in gone.get(block, ())

        for name, node in d.blocks.items():
            if isinstance(node, Diagram):
                node, gone[name] = self.build(node, f"{prefix}{name}.")
            new.add(name, node)
        done = set()
        for src, dst in d.wires:
            full = prefix + dst
            self.drivers[full] = prefix + src
            if full in self.cuts:
                constant(full, [dst], self.widths[full])
                done.add(full)
            elif not vanished(dst):
                new.connect(src, dst)
        removed = set()
        for name, targets in d.exposed_inputs.items():
            keep = []
            for tgt in targets:
                full = prefix + tgt
                self.drivers[full] = ("exposed", prefix + name)
                if full in self.cuts:
                    constant(full, [tgt], self.widths[full])
                    done.add(full)
                elif not vanished(tgt):
                    keep.append(tgt)
            if not prefix:
                constant(name, keep, d.input_widths()[name])    # the diagram's own inputs: held or perturbed
            elif keep:
                new.expose_input(name, keep)
            else:
                removed.add(name)
        for name, source in d.exposed_outputs.items():
            new.expose_output(name, source)
        for full in self.cuts - done:
            block, _, port = full[len(prefix):].partition(".")
            if full.startswith(prefix) and "." not in port and block in d.blocks:
                if vanished(f"{block}.{port}"):
                    raise WiringError(f"linearize: input {full!r} drives only ports that are linearisation "
                                      "inputs themselves; leave it out")
                constant(full, [f"{block}.{port}"], self.widths[full])   # an unwired port
        return new, removed


def _vector(what: str, value: Any, width: int) -> np.ndarray:
    try:
        arr = np.broadcast_to(real_array(value, owner="linearize", name=what, finite=False), (width,)).copy()
    except (ParameterError, ValueError):
        raise ParameterError(f"linearize: {what}: got {value!r}, expected a scalar or {width} values") from None
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"linearize: {what}: got {value!r}, expected finite values")
    return arr


def _names(what: str, value) -> list[str] | None:
    """A list of distinct names (strings), or None."""
    if value is None:
        return None
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
        raise ParameterError(f"linearize: {what} got {value!r}, expected a list of port names such as "
                             "['plant.u']", name=what, value=value)
    if len(set(value)) != len(value):
        raise ParameterError(f"linearize: {what} got {value!r}, expected distinct names", name=what, value=value)
    return list(value)


def _check_arguments(diagram, inputs, outputs, u, t, params, step, name):
    """The arguments of :func:`linearize`, checked: (inputs, outputs, u, t)."""
    if isinstance(step, bool) or not isinstance(step, (int, float, np.floating)) or not 0 < step < 1:
        raise ParameterError(f"linearize: step got {step!r}, expected a relative step between 0 and 1 (e.g. 1e-3)",
                             name="step", value=step)
    if not isinstance(name, str) or not name or "." in name:
        raise ParameterError(f"linearize: name got {name!r}, expected a system name without dots", name="name",
                             value=name)
    if params is not None and not isinstance(params, Mapping):
        raise ParameterError(f"linearize: params got {params!r}, expected a mapping by 'block.param'",
                             name="params", value=params)
    if u is not None and not (isinstance(u, Mapping) and all(isinstance(k, str) for k in u)):
        raise ParameterError(f"linearize: u got {u!r}, expected a mapping from input names to values",
                             name="u", value=u)
    inputs = _names("inputs", inputs)
    inputs = list(diagram.exposed_inputs) if inputs is None else inputs
    t = real_array(t, owner="linearize", name="t", expected="a finite time")
    if t.ndim:
        raise ParameterError(f"linearize: t got shape {t.shape}, expected one time", name="t", value=t)
    return inputs, _names("outputs", outputs), dict(u or {}), float(t)


def linearize(diagram: Diagram, x: Any = None, u: Mapping[str, Any] | None = None, t: float = 0.0,
              inputs: Sequence[str] | None = None, outputs: Sequence[str] | None = None, *,
              params: Mapping[str, Any] | None = None, step: float = 1e-3,
              name: str = "linearized"):
    """Linearise ``diagram`` at the operating point ``(t, x, u)``.

    Parameters
    ----------
    diagram : Diagram
        The diagram; it is not changed (cut wires are cut in a copy).
    x : array or mapping, optional
        Operating state: a full vector or overrides by name as in
        :func:`blockflow.simulate` (``{"adapter": [1.5, -17.0]}``); default ``x0``.
    u : mapping, optional
        Operating values of the linearisation inputs and of the diagram's
        exposed inputs, by name (scalars broadcast). Default: what the cut wire
        carries at ``(t, x)``; 0 for an unwired port or an exposed input.
    t : float
        Operating time.
    inputs : sequence of str, optional
        Linearisation inputs: input ports ``"block.port"`` (dotted through
        subsystems, ``"loop.plant.u"``, or a subsystem's exposed input
        ``"loop.r"``) whose wire is cut and driven from outside, or exposed
        inputs of the diagram. Default: the diagram's exposed inputs.
    outputs : sequence of str, optional
        Output ports ``"block.port"`` (exposed aliases like ``"loop.yp"``
        allowed) or states (``"plant.x[0]"``, ``"plant.x"``, ``"plant"``).
        Default: the diagram's exposed outputs, or every state if it has none.
    params : mapping, optional
        Parameter overrides, ``{"adapter.gamma": 0.0}``.
    step : float
        Base step of the central differences for blocks that do not trace,
        relative: ``step * max(1, |z_j|)`` for the block's state or input
        ``z_j``; steps from 1e-3 to 1e3 times it are tried. Unused when every
        block traces.
    name : str
        The system's name.

    Returns
    -------
    LinearizedSystem
        A ``control.StateSpace``; ``state_labels`` are the diagram's continuous state
        labels, ``input_labels``/``output_labels`` the names above
        (``"name[i]"`` for each element of a wider port); ``jacobian_method``
        is ``"exact"`` or ``"differences"`` (see the module docstring).

    Raises
    ------
    WiringError
        An input or output name that is not a port of the diagram.
    UnconnectedInputError, AlgebraicLoopError
        The diagram (with the cut wires) does not compile.
    BlockEvaluationError
        The Jacobian is not finite at the operating point.
    BlockflowError
        The diagram has discrete (sampled) blocks.

    Notes
    -----
    Hybrid diagrams: a diagram with discrete (sampled) blocks is refused
    (a sampled-data loop has no continuous-time linearisation; the message
    says what to do instead). The modes of blocks with events (the active
    branch of a ``Saturation``, a ``Relay``'s state) are first made
    consistent with the operating point (their ``on_restart``) and then
    frozen: they are not states of the linear model, and the model is that
    of the active branches (a saturated actuator has zero gain).
    """
    if not isinstance(diagram, Diagram):
        raise BlockflowError(f"linearize: expected a Diagram, got {type(diagram).__name__}")
    inputs, outputs, u, t = _check_arguments(diagram, inputs, outputs, u, t, params, step, name)
    widths = _input_widths(diagram, inputs, u)
    system, rebuilder = _compile_cut(diagram, inputs, widths, params)
    # The cut ports are driven by hold blocks (a state v with v' = 0, y = v): perturbing an
    # input is perturbing that state, with no new System per evaluation.
    holds = {key: system.layout.slice(path) for key, path in rebuilder.constants.items()}
    _refuse_sampled(system)
    keep, labels = _own_states(system.layout, holds)
    zfull = _operating_state(system, x, keep, labels)
    all_widths = {**diagram.input_widths(), **widths}
    given = {k: _vector(f"u[{k!r}]", v, all_widths[k]) for k, v in u.items()}
    _settle_holds(system, t, zfull, holds, given, all_widths, rebuilder.drivers)
    zfull, keep, labels = _freeze_modes(system, t, zfull, keep, labels)
    if outputs is None:
        outputs = list(diagram.exposed_outputs) or labels
    picks, out_labels = _pick_outputs(system, outputs)
    # Perturbed: the diagram's own states, then the hold states of the inputs in the order of ``inputs``.
    columns = np.concatenate([keep, *[np.arange(holds[k].start, holds[k].stop) for k in inputs]]).astype(int)
    J, exact = _jacobian(system, t, zfull, keep, columns, picks, step)
    in_labels = [lbl for k in inputs for lbl in _labels(k, widths[k])]
    if not np.all(np.isfinite(J)):
        names = [*labels, *in_labels]
        bad = sorted({names[j] for j in np.nonzero(~np.isfinite(J))[1]})
        raise BlockEvaluationError(f"linearize: the Jacobian is not finite with respect to {bad} at t={t}; "
                                   "choose another operating point")
    n = keep.size
    if not in_labels and 1 in (n, len(out_labels)):
        # python-control squeezes a (1, 0) matrix to (0, 0) and then refuses it.
        raise ParameterError(
            "linearize: python-control cannot hold a system without inputs that has one state or one output; "
            "name an input to linearise against, e.g. inputs=['plant.u']", name="inputs", value=inputs)
    lin = _linearized_system_class().named(J[:n, :n], J[:n, n:], J[n:, :n], J[n:, n:], labels,
                                           in_labels, out_labels, name)
    lin.jacobian_method = "exact" if exact else "differences"
    return lin


def _input_widths(diagram: Diagram, inputs: list[str], u: dict[str, Any]) -> dict[str, int]:
    """The width of each linearisation input (each checked to name an input port), once ``u`` is
    checked to name only linearisation inputs and exposed inputs of the diagram."""
    widths = {ref: _resolve_input(diagram, ref) for ref in inputs}
    exposed = diagram.input_widths()
    unknown = sorted(set(u) - set(inputs) - set(exposed))
    if unknown:
        raise ParameterError(f"linearize: u names {unknown}, which are neither linearisation inputs {inputs} nor "
                             f"exposed inputs of the diagram {list(exposed)}")
    return widths


def _compile_cut(diagram: Diagram, inputs: list[str], widths: dict[str, int],
                 params: Mapping[str, Any] | None) -> tuple[Any, _Rebuilder]:
    """The compiled copy of ``diagram`` whose cut ports and own inputs are driven by hold blocks,
    with ``params`` applied; and the rebuilder, which knows the hold blocks (``constants``) and
    what drove each port (``drivers``)."""
    rebuilder = _Rebuilder({ref for ref in inputs if "." in ref}, widths)
    copy, _ = rebuilder.build(diagram)
    system = compile_diagram(copy)
    if params is not None:
        system = system.with_params(params)
    if getattr(system, "param_batch", 0):
        raise ParameterError("linearize: params must not be batched; linearise one parameter set at a time")
    return system, rebuilder


def _own_states(layout, holds: dict[str, slice]) -> tuple[np.ndarray, list[str]]:
    """Indices and labels of the diagram's own states (all but the hold blocks'), in its own order."""
    in_hold = np.zeros(layout.n, dtype=bool)
    for sl in holds.values():
        in_hold[sl] = True
    keep = np.nonzero(~in_hold)[0]
    return keep, [layout.labels[i] for i in keep]


def _refuse_sampled(system) -> None:
    """A diagram with sample times has no continuous-time linearisation: say what to do instead."""
    if system.hybrid is None or not system.hybrid.sampled:
        return
    named = [f"'{system.leaves[i][0]}' (period {st.period:g})" for i, st in system.hybrid.sampled]
    raise BlockflowError(
        f"linearize: blocks {', '.join(named)} are discrete (sampled): a sampled-data loop has no "
        "continuous-time linearisation; linearise the continuous part alone (a diagram without the discrete "
        "blocks: the plant by itself, or a copy with them removed), discretise it with "
        "control.sample_system(lin, period), "
        "and close the loop with the discrete blocks' own models (e.g. DiscreteStateSpace.to_control())")


def _freeze_modes(system, t: float, z: np.ndarray, keep: np.ndarray, labels: list[str]):
    """Modes made consistent with the operating point (``on_restart``), then dropped from the
    perturbed states: the linear model is that of the active branches."""
    info = system.hybrid
    if info is None or not info.n_discrete:
        return z, keep, labels
    from ..runtime.hybrid import HybridModel

    z = HybridModel(system).restart(t, z, np.zeros(0))
    continuous = np.zeros(system.n_states, dtype=bool)
    continuous[info.continuous] = True
    mask = continuous[keep]
    return z, keep[mask], [label for label, m in zip(labels, mask, strict=True) if m]


def _set_holds(z: np.ndarray, holds: dict[str, slice], values: dict[str, np.ndarray]) -> None:
    for k, sl in holds.items():
        z[sl] = values[k]


def _settle_holds(system, t: float, z: np.ndarray, holds: dict[str, slice], given: dict[str, np.ndarray],
                  widths: dict[str, int], drivers: dict[str, Any]) -> None:
    """Write the operating value ū of every hold state into ``z``.

    A value given in ``u`` is used as is. Otherwise a cut port holds what its
    wire carries at ``(t, z)``, 0 for an unwired port, and an exposed input of
    the diagram holds 0. What a cut wire carries may depend on the value held
    at another cut, so the values are iterated until they stop changing; a
    chain of cuts settles in at most one pass per hold.
    """
    values = {k: given.get(k, np.zeros(widths[k])) for k in holds}

    def carried(key: str, sig) -> np.ndarray:
        if key in given or "." not in key:
            return values[key]
        d = drivers.get(key)
        while isinstance(d, tuple):         # ("exposed", name): driven through an exposed input
            if "." not in d[1]:
                return values[d[1]]         # an exposed input of the diagram itself
            d = drivers.get(d[1])
        if d is None:
            return np.zeros(widths[key])    # an unwired port
        return np.asarray(sig[system.resolve_signal(d)], dtype=float).reshape(widths[key])

    for _ in range(len(holds) + 1):
        _set_holds(z, holds, values)
        sig = system.signals(t, z)
        new = {k: carried(k, sig) for k in values}
        if all(np.array_equal(new[k], values[k]) for k in values):
            break
        values = new
    _set_holds(z, holds, values)


def _pick_outputs(system, outputs: Sequence[str]) -> tuple[list[tuple[str, Any]], list[str]]:
    """What each output reads, ``("signal", leaf signal)`` for a port or ``("state", slice)`` for a
    state, and the output labels (one per element)."""
    picks, out_labels = [], []
    for ref in outputs:
        try:
            leaf = system.resolve_signal(ref)
            picks.append(("signal", leaf))
            out_labels += _labels(ref, system.signal_width(leaf))
        except BlockflowError as exc:
            try:
                sl = system.layout.slice(ref)
            except BlockflowError:
                raise WiringError(f"linearize: output {ref!r}: {exc}; or name a state") from None
            picks.append(("state", sl))
            out_labels += list(system.layout.labels[sl])
    return picks, out_labels


def _jacobian(system, t: float, zfull: np.ndarray, keep: np.ndarray, columns: np.ndarray,
              picks: list[tuple[str, Any]], step: float) -> tuple[np.ndarray, bool]:
    r"""The Jacobian of :math:`F(z) = (\dot x_{keep}, y)` at ``zfull`` with respect to the entries
    ``columns`` of the full state: rows are the own states' derivatives then the outputs; and
    whether it is exact (every block traced) rather than partly central differences."""
    import scipy.sparse as sp  # here: ``import blockflow`` does not load scipy

    from ..runtime.jacobian import assembly, derivatives_at

    with np.errstate(all="ignore"):          # a non-finite Jacobian is reported by linearize
        dS, dF = derivatives_at(system, t, zfull, step=step)
    structure = assembly(system)
    rows = [dF[keep]]
    for kind, leaf in picks:
        if kind == "signal":
            start = structure.signal_start[system.signal_index[leaf]]
            rows.append(dS[start:start + system.signal_width(leaf)])
        else:                                # a state as an output: its own row of the identity
            rows.append(sp.identity(system.n_states, format="csr")[leaf])
    return sp.vstack(rows).tocsc()[:, columns].toarray(), structure.exact
