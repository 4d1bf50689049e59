"""The Block base class: a description of one dynamical block.

A block declares its ports, states and parameters in ``__init__`` and
implements pure functions of ``(t, x, u, p)``:

* ``output(t, x, u, p) -> {port: array}`` -- one entry per output port;
* ``deriv(t, x, u, p) -> array`` -- the time derivative of its continuous states;
* for hybrid blocks (the "Hybrid systems" chapter of the docs, ``docs/hybrid.md``): ``update`` at its sample hits,
  ``guards`` and ``on_event`` for its events, ``on_restart`` for its modes,
  ``breakpoints`` for the times its output jumps.

``x`` is the block's own slice of the flat state vector (all its states, in
declaration order), ``u`` maps input port names to arrays and ``p`` maps
parameter names to arrays. Every array is ``(width,)`` or ``(width, B)`` with a
trailing batch axis, and ``t`` is a float or an array of shape ``(B,)`` (one
time per batch column), so block code must broadcast: no ``float()`` casts, no
Python ``if`` on signal values, no in-place writes into ``x``, ``u`` or ``p``.
Nothing is written to ``self`` while a diagram runs.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import BlockflowError, DuplicateNameError, ParameterError
from .arguments import POSITIONAL_ONLY, recording
from .checks import MAX_WIDTH, fmt, real_array


@dataclass(frozen=True)
class InputPort:
    """A declared input: its name and width.

    Parameters
    ----------
    name : str
        The port name, an identifier.
    width : int
        The number of elements.
    """

    name: str
    width: int


@dataclass(frozen=True)
class OutputPort:
    """A declared output: name, width, and its direct feedthrough.

    Parameters
    ----------
    name : str
        The port name, an identifier.
    width : int
        The number of elements.
    depends_on : tuple of str
        The inputs the output reads at the same instant (its direct
        feedthrough).
    """

    name: str
    width: int
    depends_on: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class State:
    """A declared state: name, size, initial value, offset and kind.

    Parameters
    ----------
    name : str
        The state name, an identifier.
    size : int
        The number of elements.
    initial : ndarray
        The initial value, ``(size,)``.
    offset : int
        Where the state starts inside the block's state vector.
    discrete : bool
        True for a discrete state (:meth:`Block.add_discrete_state`):
        constant between the block's sample hits and events.
    """

    name: str
    size: int
    initial: np.ndarray
    offset: int
    discrete: bool = False

    @property
    def slice(self) -> slice:
        """Where the state lies inside the block's state vector."""
        return slice(self.offset, self.offset + self.size)


@dataclass(frozen=True, eq=False)
class Param:
    """A declared parameter: name, default value and the domain it must lie in.

    Parameters
    ----------
    name : str
        The parameter name, an identifier.
    default : ndarray
        The default value (read-only).
    positive, nonnegative : bool
        The domain: every value must be > 0, or >= 0.
    """

    name: str
    default: np.ndarray
    positive: bool = False
    nonnegative: bool = False


@dataclass(frozen=True)
class SampleTime:
    """When a discrete block runs: its hits are ``offset + k * period``.

    Parameters
    ----------
    period : float
        The sample period, > 0.
    offset : float
        The time of hit ``k = 0``, ``0 <= offset < period``.
    """

    period: float
    offset: float = 0.0


@dataclass(frozen=True)
class Event:
    """A declared state event (zero crossing of a guard).

    Parameters
    ----------
    name : str
        The event name, an identifier; ``guards`` returns its guard by it.
    direction : int
        ``+1`` fires when the guard rises through zero, ``-1`` when it
        falls, ``0`` both ways.
    terminal : bool
        True ends the run (in a batch: that column) at the event.
    """

    name: str
    direction: int = 0
    terminal: bool = False


@dataclass(frozen=True, eq=False)
class LinearForm:
    """Deprecated: a block's equations when they are linear and time-invariant.

    Not read any more: the compiler traces the numpy methods and finds the
    affine structure itself. Kept so that code that builds one still runs.

    ::

        y_o = C[o] x + sum_k D[(o, k)] u_k + y0[o],
        x'  = A x + sum_k B[k] u_k + x_const.

    Missing entries are zero.

    Parameters
    ----------
    C : mapping of str to ndarray
        Output port ``o`` -> ``(width_o, n_states)`` matrix.
    D : mapping of (str, str) to ndarray
        ``(o, k)``, an output and an input port -> ``(width_o, width_k)``
        matrix (direct feedthrough).
    A : ndarray or None
        ``(n_states, n_states)``.
    B : mapping of str to ndarray or None
        Input port ``k`` -> ``(n_states, width_k)`` matrix.
    y0 : mapping of str to ndarray or None
        Output port ``o`` -> constant offset, ``(width_o,)``.
    x_const : ndarray or None
        Constant term of the derivative, ``(n_states,)``.
    """

    C: Mapping[str, np.ndarray]
    D: Mapping[tuple[str, str], np.ndarray]
    A: np.ndarray | None = None
    B: Mapping[str, np.ndarray] | None = None
    y0: Mapping[str, np.ndarray] | None = None
    x_const: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class ScalarForm:
    """Deprecated: a block's equations as Python expressions on scalars.

    Not read any more: the compiler traces the numpy methods and writes the
    code from the traced graph. Kept so that code that builds one still runs.

    ``outputs[port]`` holds one expression per element of the port and
    ``derivs`` one per state element. Expressions name inputs, states and
    time as format fields -- ``{u0[1]}``, ``{x[0]}``, ``{t}`` -- and objects
    in ``names`` (a function, say) as ``{f}``; ``math`` may be used. Numbers
    (parameter values) are written into the text. Example, ``y = k u``:
    ``ScalarForm(outputs={"y": ["2.5 * {u[0]}"]})``.

    Parameters
    ----------
    outputs : mapping of str to sequence of str
        Output port -> one expression per element.
    derivs : sequence of str
        One expression per continuous state element, the rows of ``deriv``
        (empty for a stateless block).
    names : mapping of str to object
        Objects the expressions name as format fields (``{f}``).
    """

    outputs: Mapping[str, Sequence[str]]
    derivs: Sequence[str] = ()
    names: Mapping[str, Any] = field(default_factory=dict)


#: One counter for every diagram change: each takes the next number, so a diagram's revision
#: (the largest number in it and its subsystems) grows with every change in it.
CHANGES = itertools.count(1)
#: The number of the last declaration made on a block that is already in a diagram (rare: blocks
#: are declared in their constructor); every diagram's revision includes it.
ADDED_BLOCK_CHANGED = [0]


def check_name(kind: str, name: Any) -> str:
    """Return ``name`` if it is a valid identifier, else raise.

    Parameters
    ----------
    kind : str
        What is named (``"input"``, ``"block"``, ...), for the message.
    name : object
        The name to check.

    Returns
    -------
    str
        ``name``.

    Raises
    ------
    BlockflowError
        If ``name`` is not a string that is a Python identifier.
    """
    if not isinstance(name, str) or not name.isidentifier():
        raise BlockflowError(
            f"{kind} name {name!r} is not valid; expected a Python identifier "
            "such as 'plant' or 'u0' (no dots, spaces or leading digits)"
        )
    return name


def _check_width(owner: str, what: str, width: Any) -> int:
    if isinstance(width, (bool, np.bool_)) or not isinstance(width, (int, np.integer)) or not 1 <= width <= MAX_WIDTH:
        raise ParameterError(f"{owner} {what}: width must be a positive integer (at most {MAX_WIDTH:,}), got "
                             f"{width!r}", name="width", value=width, block=owner)
    return int(width)


class Block:
    """Base class of every block.

    Subclasses call ``super().__init__()`` and then declare their interface
    with :meth:`add_input`, :meth:`add_output`, :meth:`add_state` and
    :meth:`add_param`, and implement :meth:`output` and (if they have states)
    :meth:`deriv`.

    Examples
    --------
    >>> class Lag(Block):
    ...     '''First-order lag  x' = (u - x)/tau,  y = x.'''
    ...     def __init__(self, tau=1.0):
    ...         super().__init__()
    ...         self.add_input("u", 1)
    ...         self.add_output("y", 1, depends_on=())
    ...         self.add_state("x", 1, initial=0.0)
    ...         self.add_param("tau", tau, positive=True)
    ...     def output(self, t, x, u, p):
    ...         return {"y": x}
    ...     def deriv(self, t, x, u, p):
    ...         return (u["u"] - x) / p["tau"]
    """

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "__init__" in cls.__dict__:        # record the constructor's arguments (see arguments())
            cls.__init__ = recording(cls.__dict__["__init__"])

    def __init__(self) -> None:
        self._inputs: dict[str, InputPort] = {}
        self._outputs: dict[str, OutputPort] = {}
        self._states: dict[str, State] = {}
        self._params: dict[str, Param] = {}
        self._n_states = 0
        self._noise: dict[str, bool] = {}   # noisy state name -> additive
        self._events: dict[str, Event] = {}
        self._sample_time: SampleTime | None = None
        self._added = False                  # set once a diagram holds the block

    def arguments(self) -> dict[str, Any]:
        """The constructor's keyword arguments that rebuild the block: ``type(b)(**b.arguments())``.

        Recorded for every Block subclass as the block is made (the
        arguments given to the outermost ``__init__``, by name; defaults
        that were not given are left out). A diagram file stores them
        (:func:`blockflow.save`). A block whose constructor keeps something
        the call does not show overrides this method.

        Returns
        -------
        dict of str to object
            A new dict each call.

        Raises
        ------
        BlockflowError
            If the constructor was called with arguments that cannot be
            passed by keyword (``*args``): override ``arguments()``.
        """
        found = self.__dict__.get("_arguments", {})
        if found is POSITIONAL_ONLY:
            raise BlockflowError(
                f"{type(self).__name__}.arguments(): the block was made with positional-only or *args "
                "arguments, which cannot be given by keyword; override arguments() to return keyword "
                "arguments that rebuild it")
        return dict(found)

    def _replace_defaults(self, params: Mapping[str, Any], initial: Mapping[str, Any]) -> None:
        """Make ``params`` the parameters' defaults and ``initial`` the states' initial values.

        For a block just built (a loaded file's edited values); each value is
        checked as an override is (:meth:`check_param_value`, :meth:`check_params`,
        :meth:`derived_params`) and an initial value as ``add_state`` checks it.
        """
        if params:
            values = {name: self.check_param_value(name, value) for name, value in params.items()}
            p = {**self.param_values(), **values}
            derived = self.derived_params(p, set(values))
            p.update({name: self.check_param_value(name, value) for name, value in derived.items()})
            self.check_params(p)
            for name, value in p.items():
                old = self._params[name]
                self._params[name] = Param(name, value, old.positive, old.nonnegative)
        for name, value in initial.items():
            if name not in self._states:
                raise BlockflowError(f"{type(self).__name__}: no state {name!r}; states are {list(self._states)}")
            old = self._states[name]
            owner = type(self).__name__
            init = real_array(value, owner=owner, name="initial", finite=False,
                              expected=f"a real initial value for state {name!r} of shape ({old.size},)")
            if init.shape != (old.size,) or not np.all(np.isfinite(init)):
                raise ParameterError(f"{owner} state {name!r}: initial value {value!r}, expected {old.size} finite "
                                     "values", name="initial", value=value, block=owner)
            init.setflags(write=False)
            self._states[name] = State(name, old.size, init, old.offset, old.discrete)

    # -- declarations -----------------------------------------------------
    def _declarations(self) -> None:
        if "_inputs" not in self.__dict__:
            raise BlockflowError(
                f"{type(self).__name__}.__init__ must call super().__init__() "
                "before declaring ports, states or parameters"
            )
        # A declaration on a block a diagram holds changes that diagram (see Diagram.revision).
        if self.__dict__.get("_added"):
            ADDED_BLOCK_CHANGED[0] = next(CHANGES)

    def _check_free(self, kind: str, name: str) -> None:
        # Ports share one namespace (so 'block.name' is never ambiguous);
        # states and parameters each have their own.
        tables = {"input": (self._inputs, self._outputs), "output": (self._inputs, self._outputs),
                  "state": (self._states,), "parameter": (self._params,), "event": (self._events,)}[kind]
        if any(name in table for table in tables):
            raise DuplicateNameError(
                f"{type(self).__name__}: {kind} name {name!r} is already declared; "
                "port, state and parameter names must each be unique"
            )

    def add_input(self, name: str, width: int) -> InputPort:
        """Declare an input port ``name`` of ``width`` elements.

        Parameters
        ----------
        name : str
            The port name, an identifier not used by another port.
        width : int
            The number of elements, 1 to :data:`~blockflow.model.MAX_WIDTH`.

        Returns
        -------
        InputPort
            The declared port.
        """
        self._declarations()
        check_name("input", name)
        self._check_free("input", name)
        port = InputPort(name, _check_width(type(self).__name__, f"input {name!r}", width))
        self._inputs[name] = port
        return port

    def add_output(self, name: str, width: int, depends_on: tuple[str, ...] | list[str] | None = None) -> OutputPort:
        """Declare an output port ``name`` of ``width`` elements.

        Parameters
        ----------
        name : str
            The port name, an identifier not used by another port.
        width : int
            The number of elements, 1 to :data:`~blockflow.model.MAX_WIDTH`.
        depends_on : tuple or list of str, str or None
            The inputs this output reads at the same instant (direct
            feedthrough). ``None`` (the default) is the conservative choice:
            every input declared so far. A block whose output is a function
            of its state only declares ``depends_on=()``.

        Returns
        -------
        OutputPort
            The declared port.
        """
        self._declarations()
        check_name("output", name)
        self._check_free("output", name)
        if depends_on is None:
            deps = tuple(self._inputs)
        else:
            if isinstance(depends_on, str):
                depends_on = (depends_on,)
            deps = tuple(depends_on)
            unknown = [d for d in deps if d not in self._inputs]
            if unknown:
                raise BlockflowError(
                    f"{type(self).__name__} output {name!r}: depends_on names unknown "
                    f"input(s) {unknown}; declared inputs are {list(self._inputs)} "
                    "(declare inputs before the outputs that read them)"
                )
        port = OutputPort(name, _check_width(type(self).__name__, f"output {name!r}", width), deps)
        self._outputs[name] = port
        return port

    def add_state(self, name: str, size: int, initial: Any = 0.0) -> State:
        """Declare a continuous state ``name`` of ``size`` elements.

        Parameters
        ----------
        name : str
            The state name, an identifier not used by another state.
        size : int
            The number of elements.
        initial : float or array_like
            A scalar (broadcast) or an array of ``size`` values, finite.

        Returns
        -------
        State
            The declared state.
        """
        return self._add_state(name, size, initial, discrete=False)

    def add_discrete_state(self, name: str, size: int, initial: Any = 0.0) -> State:
        """Declare a discrete state ``name`` of ``size`` elements.

        A discrete state is constant between the instants where the block
        changes it: its sample hits (:meth:`update`, with
        :meth:`set_sample_time`) and its events (:meth:`on_event`). A mode
        (the active branch of a saturation, a relay's on/off) is one. It is
        part of the block's ``x``, in declaration order with the continuous
        states, so ``res.state`` and ``x0=`` treat both kinds alike.

        Parameters
        ----------
        name : str
            The state name, an identifier not used by another state.
        size : int
            The number of elements.
        initial : float or array_like
            A scalar (broadcast) or an array of ``size`` values, finite.

        Returns
        -------
        State
            The declared state.
        """
        return self._add_state(name, size, initial, discrete=True)

    def _add_state(self, name: str, size: int, initial: Any, *, discrete: bool) -> State:
        self._declarations()
        check_name("state", name)
        self._check_free("state", name)
        size = _check_width(type(self).__name__, f"state {name!r}", size)
        owner = type(self).__name__
        init = real_array(initial, owner=owner, name="initial", finite=False,
                          expected=f"a real initial value for state {name!r}, a scalar or shape ({size},)")
        if init.ndim == 0:
            init = np.full(size, float(init))
        if init.shape != (size,):
            raise ParameterError(
                f"{owner} state {name!r}: initial value has shape {init.shape}, "
                f"expected a scalar or shape ({size},)",
                name="initial", value=initial, block=owner,
            )
        if not np.all(np.isfinite(init)):
            raise ParameterError(f"{owner} state {name!r}: initial value {init} is not finite",
                                 name="initial", value=initial, block=owner)
        init.setflags(write=False)
        state = State(name, size, init, self._n_states, discrete)
        self._states[name] = state
        self._n_states += size
        return state

    def set_sample_time(self, period: float, offset: float = 0.0) -> SampleTime:
        """Make the block discrete: it runs at ``t_k = offset + k * period``.

        At each hit ``t_k`` inside the time span, with every input at its
        value there, the engine evaluates ``y[k] = output(t_k, x[k], u[k], p)``
        and then ``x[k+1] = update(t_k, x[k], u[k], p)``. The outputs are
        held at ``y[k]`` until the next hit (Simulink's and python-control's
        convention). Hit times come from the integer ``k``, so the
        millionth is as exact as the first. A discrete block has discrete
        states only (or none: a zero-order hold).

        Parameters
        ----------
        period : float
            The sample period, finite and > 0.
        offset : float
            The time of the hit ``k = 0``, ``0 <= offset < period``.

        Returns
        -------
        SampleTime
        """
        self._declarations()
        owner = type(self).__name__
        per = real_array(period, owner=owner, name="period", finite=False, expected="a sample period > 0")
        off = real_array(offset, owner=owner, name="offset", finite=False, expected="an offset >= 0")
        if per.ndim != 0 or not (np.isfinite(per) and per > 0):
            raise ParameterError(f"{owner}: sample period got {period!r}, expected a finite number > 0",
                                 name="period", value=period, block=owner)
        if off.ndim != 0 or not (np.isfinite(off) and 0 <= off < per):
            raise ParameterError(f"{owner}: sample offset got {offset!r}, expected 0 <= offset < period "
                                 f"({float(per):g})", name="offset", value=offset, block=owner)
        self._sample_time = SampleTime(float(per), float(off))
        return self._sample_time

    def add_event(self, name: str, direction: int = 0, terminal: bool = False) -> Event:
        """Declare a state event: a zero crossing of the guard ``name``.

        The block returns the guard from :meth:`guards` and, where the event
        changes its state, the new state from :meth:`on_event`. Within a
        solver step discrete states (modes) are frozen; after each accepted
        step the guards are checked, the earliest crossing is located on the
        step's dense output, and the run restarts there after
        :meth:`on_event`. Every event is recorded in ``res.events``.

        Parameters
        ----------
        name : str
            The event name, an identifier not used by another event.
        direction : int
            ``+1``: the guard rises through zero; ``-1``: it falls; ``0``: either.
        terminal : bool
            True ends the run (in a batch, that column) at the event.

        Returns
        -------
        Event
        """
        self._declarations()
        check_name("event", name)
        self._check_free("event", name)
        owner = type(self).__name__
        if isinstance(direction, bool) or direction not in (-1, 0, 1):
            raise ParameterError(f"{owner} event {name!r}: direction got {direction!r}, expected -1, 0 or +1",
                                 name="direction", value=direction, block=owner)
        if not isinstance(terminal, bool | np.bool_):
            raise ParameterError(f"{owner} event {name!r}: terminal got {terminal!r}, expected True or False",
                                 name="terminal", value=terminal, block=owner)
        event = Event(name, int(direction), bool(terminal))
        self._events[name] = event
        return event

    def add_noise(self, state: str, *, additive: bool = True) -> None:
        """Declare that state ``state`` is driven by white noise.

        Each element of the state gets its own independent Wiener process
        (diagonal noise): ``d x_i = f_i dt + g_i dW_i``, with ``g`` returned by
        :meth:`diffusion`.

        Parameters
        ----------
        state : str
            A declared state.
        additive : bool
            ``True`` promises that ``g`` depends on ``t`` and parameters only,
            never on ``x`` or ``u``; solvers of higher order for additive
            noise rely on it.
        """
        self._declarations()
        if state not in self._states:
            raise BlockflowError(
                f"{type(self).__name__}: add_noise names unknown state {state!r}; states are {list(self._states)}"
            )
        if self._states[state].discrete:
            raise BlockflowError(f"{type(self).__name__}: add_noise names discrete state {state!r}; "
                                 "only continuous states take noise")
        if state in self._noise:
            raise DuplicateNameError(f"{type(self).__name__}: noise on state {state!r} is already declared")
        self._noise[state] = bool(additive)

    def add_param(self, name: str, value: Any, *, positive: bool = False, nonnegative: bool = False) -> Param:
        """Declare a parameter ``name`` with default ``value`` (number or array).

        Parameters reach :meth:`output` and :meth:`deriv` through ``p`` and
        can be overridden at simulate time (``params={"block.name": v}``).

        Parameters
        ----------
        name : str
            The parameter name, an identifier not used by another parameter.
        value : float or array_like
            The default value, real and finite.
        positive, nonnegative : bool
            The domain that every value, the default included, is checked
            against: > 0, or >= 0.

        Returns
        -------
        Param
            The declared parameter.
        """
        self._declarations()
        check_name("parameter", name)
        self._check_free("parameter", name)
        domain = Param(name, np.empty(0), positive, nonnegative)
        value = self._validated(domain, value, shape=None)
        param = Param(name, value, positive, nonnegative)
        self._params[name] = param
        return param

    def check_param_value(self, name: str, value: Any, *, batch: bool = False) -> np.ndarray:
        """Validate an override for parameter ``name``; return it as a read-only array.

        The value must be real and finite, lie in the declared domain and have
        the shape of the default -- or, with ``batch=True``, that shape plus
        one trailing batch axis (a scalar swept over B values is ``(B,)``, a
        matrix ``(m, n, B)``).

        Parameters
        ----------
        name : str
            A declared parameter.
        value : float or array_like
            The override.
        batch : bool
            Accept one trailing batch axis.

        Returns
        -------
        ndarray
            The value, read-only.

        Raises
        ------
        ParameterError
            If there is no such parameter or the value breaks a rule.
        """
        if name not in self._params:
            raise ParameterError(
                f"{type(self).__name__}: no parameter {name!r}; parameters are {list(self._params)}",
                name=name, value=value, block=type(self).__name__,
            )
        param = self._params[name]
        shape = param.default.shape
        try:
            given = np.shape(value)
        except ValueError:      # ragged nesting: _validated refuses it
            given = None
        batched = batch and given is not None and len(given) == len(shape) + 1 and given[:-1] == shape and given[-1]
        if batched:
            shape = given
        try:
            return self._validated(param, value, shape=shape, batched=bool(batched))
        except ParameterError as exc:
            if batch and "expected shape" in str(exc):
                raise ParameterError(f"{exc} or {(*shape, 'B')} for a batch",
                                     name=exc.name, value=exc.value, block=exc.block) from None
            raise

    def check_params(self, p: Mapping[str, np.ndarray]) -> None:
        """Refuse parameter values that break the block's rules between parameters (default: none).

        A block whose parameters must keep an order (a saturation's
        ``lower < upper``) or otherwise hold together writes the rule here,
        once, and calls this method from its constructor on its own values
        (``self.check_params(self.param_values())``);
        :meth:`System.with_params <blockflow.System.with_params>` calls it
        for every block with overrides -- one value, a batch, a grid -- after
        each value has passed :meth:`check_param_value`, so that an override
        is held to the constructor's rules. Report a broken rule with
        :meth:`require_params`, which names the variant of a batch.

        Parameters
        ----------
        p : mapping of str to ndarray
            Every parameter of the block. In a batch the batched values carry
            a trailing batch axis of B variants (scalars ``(B,)``, arrays
            ``(*shape, B)``); the others have their declared shape. The rule
            must broadcast over that axis, as the block's math does.

        Raises
        ------
        ParameterError
            If the values break a rule (in some variant).
        """

    def require_params(self, p: Mapping[str, np.ndarray], ok: Any, names: Sequence[str], expected: str) -> None:
        """Raise a :class:`ParameterError` unless ``ok`` holds everywhere: the tool of :meth:`check_params`.

        Parameters
        ----------
        p : mapping of str to ndarray
            The block's parameters, as :meth:`check_params` got them.
        ok : array_like of bool
            The rule, element by element. When one of ``names`` is batched
            in ``p``, the last axis of ``ok`` is the batch axis.
        names : sequence of str
            The parameters the rule reads; the message shows their values
            (those of the first variant that breaks it, in a batch) and the
            error's ``name`` is the last of them.
        expected : str
            What the rule asks, for the message (``"lower < upper"``).

        Raises
        ------
        ParameterError
            ``"Saturation: got lower=2 and upper=1 in variant 3, expected
            lower < upper"``, with ``variant`` the flat variant index (None
            outside a batch).
        """
        ok = np.asarray(ok, dtype=bool)
        if ok.all():
            return
        owner = type(self).__name__
        batched = {n for n in names if np.ndim(p[n]) > self._params[n].default.ndim}
        variant = None
        if batched and ok.ndim:
            variant = int(np.flatnonzero(~ok.reshape(-1, ok.shape[-1]).all(axis=0))[0])
        values = {n: (p[n] if variant is None or n not in batched else p[n][..., variant]) for n in names}
        got = " and ".join(f"{n}={fmt(v)}" for n, v in values.items())
        where = "" if variant is None else f" in variant {variant}"
        raise ParameterError(f"{owner}: got {got}{where}, expected {expected}", name=names[-1],
                             value=values[names[-1]], block=owner, variant=variant)

    def derived_params(self, p: Mapping[str, np.ndarray], changed: set[str]) -> dict[str, Any]:
        """The parameters that follow from those just overridden (default: none).

        :meth:`System.with_params <blockflow.System.with_params>` calls it
        for every block with overrides, after checking each one with
        :meth:`check_param_value`. A block whose parameters describe one
        thing in two ways (a transfer function's coefficients and the
        matrices of its realisation) keeps them consistent here; the values
        returned replace those in ``p`` and are checked the same way.

        Parameters
        ----------
        p : mapping of str to ndarray
            Every parameter of the block, the overrides included (values may
            carry a trailing batch axis).
        changed : set of str
            The names overridden in this call.

        Returns
        -------
        dict of str to array_like
            Parameter name -> its new value; ``{}`` when nothing follows.

        Raises
        ------
        ParameterError
            If the overrides contradict each other.
        """
        return {}

    def _validated(self, param: Param, value: Any, shape: tuple[int, ...] | None,
                   batched: bool = False) -> np.ndarray:
        """``value`` checked against ``param``'s domain; ``batched``: its last axis is a batch's (the
        message then names the first variant that breaks the rule)."""
        owner = type(self).__name__
        where = f"{owner} parameter {param.name!r}"
        attrs = {"name": param.name, "value": value, "block": owner}
        # Real numbers only (no bools, strings, complex, None or objects); finite is checked below,
        # after the shape, so that a wrong shape is reported as such.
        arr = real_array(value, owner=owner, name=param.name, finite=False)
        if shape is not None and arr.shape != shape:
            raise ParameterError(f"{where}: got shape {arr.shape}, expected shape {shape}", **attrs)
        with np.errstate(invalid="ignore"):
            rules = [(np.isfinite(arr), "finite values"), (arr > 0 if param.positive else None, "a value > 0"),
                     (arr >= 0 if param.nonnegative else None, "a value >= 0")]
        for ok, expected in rules:
            if ok is None or np.all(ok):
                continue
            if not batched:
                raise ParameterError(f"{where}: got {value!r}, expected {expected}", **attrs)
            v = int(np.flatnonzero(~ok.reshape(-1, ok.shape[-1]).all(axis=0))[0])
            raise ParameterError(f"{where}: got {fmt(arr[..., v])} in variant {v}, expected {expected}",
                                 **{**attrs, "value": arr[..., v]}, variant=v)
        arr.setflags(write=False)
        return arr

    # -- the interface a diagram reads ------------------------------------
    @property
    def inputs(self) -> Mapping[str, InputPort]:
        """Declared input ports by name, in declaration order."""
        return dict(self._inputs)

    @property
    def outputs(self) -> Mapping[str, OutputPort]:
        """Declared output ports by name, in declaration order."""
        return dict(self._outputs)

    @property
    def states(self) -> Mapping[str, State]:
        """Declared states by name, in declaration order."""
        return dict(self._states)

    @property
    def params(self) -> Mapping[str, Param]:
        """Declared parameters by name, in declaration order."""
        return dict(self._params)

    @property
    def n_states(self) -> int:
        """Total number of state elements."""
        return self._n_states

    @property
    def x0(self) -> np.ndarray:
        """The block's initial state vector (a copy)."""
        if not self._states:
            return np.zeros(0)
        return np.concatenate([s.initial for s in self._states.values()])

    @property
    def state_labels(self) -> list[str]:
        """Labels of the state elements, ``"name[i]"``, in vector order."""
        return [f"{s.name}[{i}]" for s in self._states.values() for i in range(s.size)]

    @property
    def sample_time(self) -> SampleTime | None:
        """The block's sample time (see :meth:`set_sample_time`), None for a continuous block."""
        return self._sample_time

    @property
    def events(self) -> Mapping[str, Event]:
        """Declared state events by name, in declaration order (see :meth:`add_event`)."""
        return dict(self._events)

    @property
    def n_continuous(self) -> int:
        """Number of continuous state elements (the length of what :meth:`deriv` returns)."""
        return sum(s.size for s in self._states.values() if not s.discrete)

    def continuous_index(self) -> np.ndarray:
        """Positions in ``x`` of the continuous elements, in the order :meth:`deriv` returns them."""
        parts = [np.arange(s.offset, s.offset + s.size) for s in self._states.values() if not s.discrete]
        return np.concatenate(parts) if parts else np.zeros(0, dtype=int)

    @property
    def is_hybrid(self) -> bool:
        """True when the solver must stop for the block: a sample time, discrete states, events, breakpoints or restarts."""
        discrete = self.n_continuous != self._n_states
        # on_restart changes discrete states only: without them it is no reason to stop.
        return (self._sample_time is not None or bool(self._events) or discrete or self.has_breakpoints)

    @property
    def has_breakpoints(self) -> bool:
        """True when the block implements :meth:`breakpoints`."""
        return type(self).breakpoints is not Block.breakpoints

    @property
    def has_restart(self) -> bool:
        """True when the block implements :meth:`on_restart`."""
        return type(self).on_restart is not Block.on_restart

    @property
    def noise_states(self) -> tuple[str, ...]:
        """States driven by noise (declared with :meth:`add_noise`), in state order."""
        return tuple(name for name in self._states if name in self._noise)

    @property
    def n_noise(self) -> int:
        """Number of independent Wiener processes: the size of the noisy states."""
        return sum(self._states[name].size for name in self.noise_states)

    @property
    def noise_additive(self) -> bool:
        """True when every noisy state was declared additive (or there is no noise)."""
        return all(self._noise.values())

    def noise_index(self) -> np.ndarray:
        """Positions in ``x`` of the noisy elements, in the order ``diffusion`` returns them."""
        if not self._noise:
            return np.zeros(0, dtype=int)
        return np.concatenate([np.arange(self._states[n].offset, self._states[n].offset + self._states[n].size)
                               for n in self.noise_states])

    def param_values(self) -> dict[str, np.ndarray]:
        """Default parameter values by name: the ``p`` a block sees."""
        return {name: prm.default for name, prm in self._params.items()}

    def state_slice(self, name: str) -> slice:
        """Slice of state ``name`` inside the block's state vector ``x``.

        Parameters
        ----------
        name : str
            A declared state.
        """
        if name not in self._states:
            raise BlockflowError(
                f"{type(self).__name__}: no state {name!r}; states are {list(self._states)}"
            )
        return self._states[name].slice

    # -- the functions a block implements ----------------------------------
    def output(self, t, x, u: Mapping[str, np.ndarray], p: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Return every output port's value, ``{name: (width,) or (width, B)}``.

        An output reads only the inputs it declares in ``depends_on``.

        Parameters
        ----------
        t : float or ndarray
            Time, a float or ``(B,)``.
        x : ndarray
            The block's states, ``(n_states,)`` or ``(n_states, B)``.
        u : mapping of str to ndarray
            Input port -> ``(width,)`` or ``(width, B)``.
        p : mapping of str to ndarray
            Parameter name -> value (with a trailing batch axis in a batch).

        Returns
        -------
        dict of str to ndarray
            One entry per output port.
        """
        if self._outputs:
            raise BlockflowError(
                f"{type(self).__name__} declares outputs {list(self._outputs)} "
                "but does not implement output(t, x, u, p)"
            )
        return {}

    def deriv(self, t, x, u: Mapping[str, np.ndarray], p: Mapping[str, np.ndarray]) -> np.ndarray:
        """Return the derivative of the continuous states (all of ``x`` unless some are discrete).

        Parameters
        ----------
        t : float or ndarray
            Time, a float or ``(B,)``.
        x : ndarray
            The block's states, ``(n_states,)`` or ``(n_states, B)``.
        u : mapping of str to ndarray
            Input port -> ``(width,)`` or ``(width, B)``.
        p : mapping of str to ndarray
            Parameter name -> value (with a trailing batch axis in a batch).

        Returns
        -------
        ndarray
            ``x'`` of the continuous states, in order: of the shape of ``x``
            when the block has no discrete states, ``(n_continuous, ...)``
            otherwise (see :meth:`continuous_index`).
        """
        if self.n_continuous:
            raise BlockflowError(
                f"{type(self).__name__} declares states {list(self._states)} "
                "but does not implement deriv(t, x, u, p)"
            )
        return np.zeros((0, *np.shape(x)[1:]))

    def update(self, t, x, u: Mapping[str, np.ndarray], p: Mapping[str, np.ndarray]) -> np.ndarray:
        """At a sample hit: the block's new state vector ``x[k+1]``.

        Called at every hit ``t_k`` (see :meth:`set_sample_time`) after the
        outputs ``y[k]``, with the inputs ``u[k]`` sampled at ``t_k``.

        Parameters
        ----------
        t : float or ndarray
            The hit time ``t_k``.
        x : ndarray
            The block's states ``x[k]``, ``(n_states,)`` or ``(n_states, B)``.
        u : mapping of str to ndarray
            Input port -> its value at ``t_k``.
        p : mapping of str to ndarray
            Parameter name -> value.

        Returns
        -------
        ndarray
            ``x[k+1]``, of the shape of ``x`` (every state, unchanged ones as they were).
        """
        if self._sample_time is not None and self._n_states:
            raise BlockflowError(f"{type(self).__name__} declares a sample time and states "
                                 f"{list(self._states)} but does not implement update(t, x, u, p)")
        return x

    def guards(self, t, x, u: Mapping[str, np.ndarray], p: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The guard of every declared event, ``{name: g}``: an event fires where ``g`` crosses zero.

        Parameters
        ----------
        t : float or ndarray
            Time, a float or ``(B,)``.
        x : ndarray
            The block's states, ``(n_states,)`` or ``(n_states, B)``.
        u : mapping of str to ndarray
            Input port -> ``(width,)`` or ``(width, B)``.
        p : mapping of str to ndarray
            Parameter name -> value.

        Returns
        -------
        dict of str to ndarray
            Event name -> a scalar, or ``(B,)`` in a batch.
        """
        if self._events:
            raise BlockflowError(f"{type(self).__name__} declares events {list(self._events)} "
                                 "but does not implement guards(t, x, u, p)")
        return {}

    def on_event(self, t, x, u: Mapping[str, np.ndarray], p: Mapping[str, np.ndarray], name: str) -> np.ndarray:
        """At event ``name``: the block's new state vector ``x⁺``.

        Called at the located crossing ``t*`` (just past it, where the
        guard has changed sign). The default changes nothing: the event is
        only recorded (or ends the run, when terminal).

        Parameters
        ----------
        t : float or ndarray
            The event time.
        x : ndarray
            The block's states just before the event.
        u : mapping of str to ndarray
            Input port -> its value at ``t``.
        p : mapping of str to ndarray
            Parameter name -> value.
        name : str
            The event that fired.

        Returns
        -------
        ndarray
            ``x⁺``, of the shape of ``x``.
        """
        return x

    def on_restart(self, t, x, u: Mapping[str, np.ndarray], p: Mapping[str, np.ndarray]) -> np.ndarray:
        """Make the block's modes agree with its inputs; return ``x⁺``.

        Optional. A block that implements it is called at the start of the
        run and at every instant where the integration restarts (after a
        sample hit, a breakpoint or an event), in the graph's order, so
        that a mode (a saturation's active branch) follows an input that
        jumped. Continuous states should be returned unchanged.

        Parameters
        ----------
        t : float or ndarray
            The restart time.
        x : ndarray
            The block's states.
        u : mapping of str to ndarray
            Input port -> its value at ``t``.
        p : mapping of str to ndarray
            Parameter name -> value.

        Returns
        -------
        ndarray
            ``x⁺``, of the shape of ``x``.
        """
        return x

    def breakpoints(self, t0: float, t1: float, p: Mapping[str, np.ndarray]):
        """The times in ``(t0, t1]`` where the block's output jumps (time events).

        A source with known discontinuities (a step, a pulse train)
        declares them: the solver lands on each and restarts there, so a
        short pulse is never stepped over.

        Parameters
        ----------
        t0, t1 : float
            The time span.
        p : mapping of str to ndarray
            Parameter name -> value (with a trailing batch axis in a batch:
            return the times of every variant).

        Returns
        -------
        array_like of float
        """
        return ()

    def diffusion(self, t, x, u: Mapping[str, np.ndarray], p: Mapping[str, np.ndarray]) -> np.ndarray:
        """Noise intensity ``g`` of the noisy state elements (see :meth:`add_noise`).

        Parameters
        ----------
        t : float or ndarray
            Time, a float or ``(B,)``.
        x : ndarray
            The block's states, ``(n_states,)`` or ``(n_states, B)``.
        u : mapping of str to ndarray
            Input port -> ``(width,)`` or ``(width, B)``.
        p : mapping of str to ndarray
            Parameter name -> value (with a trailing batch axis in a batch).

        Returns
        -------
        ndarray
            ``(n_noise,)`` or ``(n_noise, B)``, in state order.
        """
        if self._noise:
            raise BlockflowError(
                f"{type(self).__name__} declares noise on {list(self.noise_states)} "
                "but does not implement diffusion(t, x, u, p)"
            )
        return np.zeros((0, *np.shape(x)[1:]))

    # -- forms: deprecated ---------------------------------------------------------------
    # Blocks once restated their math for the fast paths. The numpy methods above are now traced
    # (blockflow.compiler.tracer) and every backend runs the traced graph; these hooks are not read,
    # and a class that defines one gets a DeprecationWarning at compile.

    def linear_form(self, p: Mapping[str, np.ndarray]) -> LinearForm | None:
        """Deprecated, not read: the traced numpy methods give the affine structure.

        Parameters
        ----------
        p : mapping of str to ndarray
            Parameter name -> value.

        Returns
        -------
        LinearForm or None
            None here; a block that overrides it gets a ``DeprecationWarning`` at compile.
        """
        return None

    def scalar_form(self, p: Mapping[str, np.ndarray]) -> ScalarForm | None:
        """Deprecated, not read: the traced numpy methods give the generated code.

        Parameters
        ----------
        p : mapping of str to ndarray
            Parameter name -> value.

        Returns
        -------
        ScalarForm or None
            None here; a block that overrides it gets a ``DeprecationWarning`` at compile.
        """
        return None

    def compiled_form(self, p: Mapping[str, np.ndarray]) -> ScalarForm | None:
        """Deprecated, not read: the traced numpy methods give the compiled code.

        Parameters
        ----------
        p : mapping of str to ndarray
            Parameter name -> value.

        Returns
        -------
        ScalarForm or None
            None here; a block that overrides it gets a ``DeprecationWarning`` at compile.
        """
        return None

    def guard_form(self, p: Mapping[str, np.ndarray]) -> Mapping[str, str] | None:
        """Deprecated, not read: the traced :meth:`guards` give the compiled guards.

        Parameters
        ----------
        p : mapping of str to ndarray
            Parameter name -> value.

        Returns
        -------
        mapping of str to str, or None
            None here; a block that overrides it gets a ``DeprecationWarning`` at compile.
        """
        return None

    def diffusion_form(self, p: Mapping[str, np.ndarray]) -> Sequence[str] | None:
        """Deprecated, not read: the traced :meth:`diffusion` gives the compiled noise.

        Parameters
        ----------
        p : mapping of str to ndarray
            Parameter name -> value.

        Returns
        -------
        sequence of str, or None
            None here; a block that overrides it gets a ``DeprecationWarning`` at compile.
        """
        return None

    def describe(self) -> str:
        """One line saying what the block is (used by ``repr``).

        Blocks with a natural notation (a transfer function, a gain) override
        it; the default is ``""``.
        """
        return ""

    def _repr_html_(self) -> str:
        """The block as HTML tables, what Jupyter shows (:func:`blockflow.results.notebook.block_html`)."""
        from ..results.notebook import block_html

        return block_html(self)

    def __repr__(self) -> str:
        if "_inputs" not in self.__dict__:
            return f"{type(self).__name__}(not initialised: its __init__ must call super().__init__())"
        ins = ", ".join(f"{p.name}[{p.width}]" for p in self._inputs.values())
        outs = ", ".join(
            f"{p.name}[{p.width}]" for p in self._outputs.values()
        )
        parts = [f"{ins or '-'} -> {outs or '-'}"]
        if self._states:
            parts.append("states " + ", ".join(f"{s.name}[{s.size}]" for s in self._states.values()))
        what = self.describe()
        if what:
            parts.insert(0, what)
        return f"{type(self).__name__}({'; '.join(parts)})"


def input_widths(node) -> dict[str, int]:
    """Input port widths of a block or (exposed inputs of) a diagram.

    Parameters
    ----------
    node : Block or Diagram
        The block, or the diagram whose exposed inputs are read.

    Returns
    -------
    dict of str to int
        Port name -> width, in declaration order.
    """
    if not isinstance(node, Block):       # a diagram (not imported here: diagrams import this module)
        return node.input_widths()
    return {name: port.width for name, port in node.inputs.items()}


def output_widths(node) -> dict[str, int]:
    """Output port widths of a block or (exposed outputs of) a diagram.

    Parameters
    ----------
    node : Block or Diagram
        The block, or the diagram whose exposed outputs are read.

    Returns
    -------
    dict of str to int
        Port name -> width, in declaration order.
    """
    if not isinstance(node, Block):
        return node.output_widths()
    return {name: port.width for name, port in node.outputs.items()}
