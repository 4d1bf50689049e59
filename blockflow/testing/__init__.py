"""The block test harness: test one block on its own, without building a diagram.

* :func:`eval_output`, :func:`eval_deriv` -- evaluate a block at one point
  (one-line unit tests); for the hybrid contract :func:`eval_update`,
  :func:`eval_guards`, :func:`eval_event`, :func:`eval_restart` and
  :func:`eval_breakpoints`;
* :func:`check_block` -- run every contract check on a block (declarations,
  shapes, ``depends_on``, the batch axis, purity, diffusion, tracing, the
  hybrid methods) and fail with a :class:`BlockCheckError` that names the
  broken rule and how to fix it; :func:`check_feedthrough`,
  :func:`check_batch` and :func:`check_traceable` are three of its checks
  on their own;
* :func:`run_block` -- simulate one block alone, driven by given input signals;
* :func:`step_response` -- the unit step response of a SISO block, laid out as
  python-control's ``step_response(...).time`` and ``.outputs``.

>>> from blockflow.testing import eval_output, check_block
>>> eval_output(Gain(2.0), u=1.5)["y"]
array([3.])
>>> check_block(Gain(2.0))          # raises BlockCheckError if a rule is broken
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from ..errors import BlockEvaluationError, BlockflowError, ParameterError, UnconnectedInputError, WiringError
from ..model.block import Block
from ..model.shapes import conform
from .contract import RULES, BlockCheckError, _Checker, _guard_value

__all__ = [
    "RULES",
    "BlockCheckError",
    "check_batch",
    "check_block",
    "check_feedthrough",
    "check_traceable",
    "eval_breakpoints",
    "eval_deriv",
    "eval_event",
    "eval_guards",
    "eval_output",
    "eval_restart",
    "eval_update",
    "run_block",
    "step_response",
]


def _batch_of(arrays) -> tuple[int, ...]:
    batches = {a.shape[1:] for a in arrays if a.ndim == 2}
    if len(batches) > 1:
        raise BlockflowError(f"inputs and state have different batch sizes {sorted(batches)}")
    return batches.pop() if batches else ()


def _prepare(block: Block, t, x, params: Mapping[str, Any] | None, u: Mapping[str, Any]):
    """Check names and widths, and return (t, x, u, p) as a diagram would pass them."""
    unknown = sorted(set(u) - set(block.inputs))
    if unknown:
        raise BlockflowError(
            f"{type(block).__name__}: no input port(s) {unknown}; inputs are {list(block.inputs)}"
        )
    missing = [name for name in block.inputs if name not in u]
    if missing:
        raise BlockflowError(
            f"{type(block).__name__}: input(s) {missing} not given; pass them as keywords, e.g. {missing[0]}=0.0"
        )
    x = block.x0 if x is None else np.asarray(x, dtype=float)
    if x.ndim not in (1, 2) or x.shape[:1] != (block.n_states,):
        raise BlockflowError(
            f"{type(block).__name__}: x has shape {x.shape}, expected ({block.n_states},) or ({block.n_states}, B)"
        )
    arrays = {name: np.asarray(value, dtype=float) for name, value in u.items()}
    t_arr = np.asarray(t, dtype=float)
    if t_arr.ndim > 1:
        raise BlockflowError(f"t has shape {t_arr.shape}, expected a float or shape (B,)")
    batch = _batch_of([x, *arrays.values(), *([t_arr[None, :]] if t_arr.ndim == 1 else [])])
    if batch and x.ndim == 1:
        x = np.broadcast_to(x[:, None], (x.shape[0], *batch))
    inputs = {
        name: conform(arrays[name], port.width, batch, f"{type(block).__name__} input {name!r}",
                      broadcast=True)
        for name, port in block.inputs.items()
    }
    p = block.param_values()
    for name, value in (params or {}).items():
        if name not in p:
            raise ParameterError(
                f"{type(block).__name__}: no parameter {name!r}; parameters are {list(p)}"
            )
        p[name] = block.check_param_value(name, value)
    # Parameters that follow from those given (a TransferFunction's A, B, C from num, den), as with_params does.
    for name, value in block.derived_params(p, set(params or {})).items():
        p[name] = block.check_param_value(name, value)
    return t, x, inputs, p, batch


def eval_output(block: Block, t: Any = 0.0, x: Any = None, params: Mapping[str, Any] | None = None,
                **u: Any) -> dict[str, np.ndarray]:
    """Evaluate ``block.output`` at ``t``, state ``x`` (default: ``x0``) and inputs ``u``.

    Inputs are keywords by port name; a scalar is broadcast to the port width.
    Any of ``t`` (shape ``(B,)``), ``x`` (``(n, B)``) or the inputs
    (``(width, B)``) may carry the batch axis; the others are broadcast.

    Parameters
    ----------
    block : Block
        The block under test.
    t : float or array_like
        Time, a float or ``(B,)``.
    x : array_like, optional
        The block's state, ``(n_states,)`` or ``(n_states, B)``; default ``x0``.
    params : mapping, optional
        Parameter overrides by name (``{"k": 2.0}``); default the declared values.
    **u
        The inputs, by port name; a scalar is broadcast to the port width.

    Returns
    -------
    dict of str to ndarray
        Every output as an array of its declared width (and batch).

    Raises
    ------
    BlockflowError
        If an input is unknown or missing, or an argument has the wrong shape.
    BlockEvaluationError
        If ``output`` leaves out a port or returns a wrong shape.
    """
    t, x, inputs, p, batch = _prepare(block, t, x, params, u)
    y = block.output(t, x, inputs, p)
    missing = [name for name in block.outputs if name not in y]
    if missing:
        raise BlockEvaluationError(f"{type(block).__name__}.output did not return port(s) {missing}")
    return {
        name: np.array(conform(y[name], port.width, batch, f"{type(block).__name__} output {name!r}"))
        for name, port in block.outputs.items()
    }


def eval_deriv(block: Block, t: Any = 0.0, x: Any = None, params: Mapping[str, Any] | None = None,
               **u: Any) -> np.ndarray:
    """Evaluate ``block.deriv`` at ``t``, state ``x`` (default: ``x0``) and inputs ``u``.

    The arguments are those of :func:`eval_output`.

    Parameters
    ----------
    block : Block
        The block under test.
    t : float or array_like
        Time, a float or ``(B,)``.
    x : array_like, optional
        The block's state, ``(n_states,)`` or ``(n_states, B)``; default ``x0``.
    params : mapping, optional
        Parameter overrides by name (``{"k": 2.0}``); default the declared values.
    **u
        The inputs, by port name; a scalar is broadcast to the port width.

    Returns
    -------
    ndarray
        The derivatives of the continuous states (``x`` holds every state,
        discrete ones included), ``(n_continuous,)`` or ``(n_continuous, B)``.
    """
    t, x, inputs, p, batch = _prepare(block, t, x, params, u)
    dx = block.deriv(t, x, inputs, p)
    return np.array(conform(dx, block.n_continuous, batch, f"{type(block).__name__}.deriv"))


def _new_state(block: Block, method: str, t, x, params, u, event: str | None = None) -> np.ndarray:
    t, x, inputs, p, batch = _prepare(block, t, x, params, u)
    fn = getattr(block, method)
    value = fn(t, x, inputs, p, event) if method == "on_event" else fn(t, x, inputs, p)
    return np.array(conform(value, block.n_states, batch, f"{type(block).__name__}.{method}"))


def eval_update(block: Block, t: Any = 0.0, x: Any = None, params: Mapping[str, Any] | None = None,
                **u: Any) -> np.ndarray:
    """Evaluate ``block.update`` (a sample hit): the new state vector ``x[k+1]``.

    The arguments are those of :func:`eval_output`; ``t`` is the hit ``t_k``
    and ``u`` the inputs sampled there. ``eval_output`` at the same point
    gives ``y[k]``.

    Parameters
    ----------
    block : Block
        The block under test (one with a sample time).
    t : float or array_like
        The hit time, a float or ``(B,)``.
    x : array_like, optional
        ``x[k]``, ``(n_states,)`` or ``(n_states, B)``; default ``x0``.
    params : mapping, optional
        Parameter overrides by name; default the declared values.
    **u
        The inputs, by port name; a scalar is broadcast to the port width.

    Returns
    -------
    ndarray
        ``x[k+1]``, ``(n_states,)`` or ``(n_states, B)``.
    """
    return _new_state(block, "update", t, x, params, u)


def eval_guards(block: Block, t: Any = 0.0, x: Any = None, params: Mapping[str, Any] | None = None,
                **u: Any) -> dict[str, np.ndarray]:
    """Evaluate ``block.guards``: one guard per declared event, as the engine reads it.

    The arguments are those of :func:`eval_output`.

    Parameters
    ----------
    block : Block
        The block under test.
    t : float or array_like
        Time, a float or ``(B,)``.
    x : array_like, optional
        The block's state, ``(n_states,)`` or ``(n_states, B)``; default ``x0``.
    params : mapping, optional
        Parameter overrides by name; default the declared values.
    **u
        The inputs, by port name; a scalar is broadcast to the port width.

    Returns
    -------
    dict of str to ndarray
        Event name -> guard, shape ``()`` (or ``(B,)`` in a batch).

    Raises
    ------
    BlockEvaluationError
        If ``guards`` leaves out a declared event, names an undeclared one,
        or returns a guard of another shape (or a boolean).
    """
    t, x, inputs, p, batch = _prepare(block, t, x, params, u)
    g = block.guards(t, x, inputs, p)
    name = type(block).__name__
    if not isinstance(g, Mapping) or sorted(g) != sorted(block.events):
        got = list(g) if isinstance(g, Mapping) else type(g).__name__
        raise BlockEvaluationError(f"{name}.guards returned {got}, expected one guard per declared event "
                                   f"{list(block.events)}")
    return {ev: np.array(_guard_value(g[ev], batch, f"{name}.guards {ev!r}")) for ev in block.events}


def eval_event(block: Block, event: str, t: Any = 0.0, x: Any = None, params: Mapping[str, Any] | None = None,
               **u: Any) -> np.ndarray:
    """Evaluate ``block.on_event`` for the event ``event``: the new state vector ``x⁺``.

    The other arguments are those of :func:`eval_output`.

    Parameters
    ----------
    block : Block
        The block under test.
    event : str
        A declared event (see :meth:`~blockflow.Block.add_event`).
    t : float or array_like
        The event time, a float or ``(B,)``.
    x : array_like, optional
        The state just before the event; default ``x0``.
    params : mapping, optional
        Parameter overrides by name; default the declared values.
    **u
        The inputs, by port name; a scalar is broadcast to the port width.

    Returns
    -------
    ndarray
        ``x⁺``, ``(n_states,)`` or ``(n_states, B)``.

    Raises
    ------
    BlockflowError
        If the block declares no event ``event``.
    """
    if event not in block.events:
        raise BlockflowError(f"{type(block).__name__}: no event {event!r}; events are {list(block.events)}")
    return _new_state(block, "on_event", t, x, params, u, event)


def eval_restart(block: Block, t: Any = 0.0, x: Any = None, params: Mapping[str, Any] | None = None,
                 **u: Any) -> np.ndarray:
    """Evaluate ``block.on_restart``: the state with its modes made to agree with the inputs.

    The arguments are those of :func:`eval_output`.

    Parameters
    ----------
    block : Block
        The block under test.
    t : float or array_like
        The restart time, a float or ``(B,)``.
    x : array_like, optional
        The block's state; default ``x0``.
    params : mapping, optional
        Parameter overrides by name; default the declared values.
    **u
        The inputs, by port name; a scalar is broadcast to the port width.

    Returns
    -------
    ndarray
        ``x⁺``, ``(n_states,)`` or ``(n_states, B)``.
    """
    return _new_state(block, "on_restart", t, x, params, u)


def eval_breakpoints(block: Block, t0: float, t1: float, params: Mapping[str, Any] | None = None) -> np.ndarray:
    """Evaluate ``block.breakpoints(t0, t1, p)``: the times in ``(t0, t1]`` where its output jumps.

    Parameters
    ----------
    block : Block
        The block under test.
    t0, t1 : float
        The span, ``t0 < t1``.
    params : mapping, optional
        Parameter overrides by name; default the declared values.

    Returns
    -------
    ndarray
        The distinct times, sorted, 1-D.

    Raises
    ------
    BlockCheckError
        If the block returns something other than finite times inside
        ``(t0, t1]`` (the ``hybrid`` rule of :func:`check_block`).
    """
    c = _Checker(block, 0.0, None, {}, params, 0, 1, 0, 0.0, 0.0)
    return np.unique(c.breaks("hybrid", float(t0), float(t1), c.params()))


# -- the contract ------------------------------------------------------------------
def check_block(block: Block, *, t: float = 0.0, x: Any = None, u: Mapping[str, Any] | None = None,
                params: Mapping[str, Any] | None = None, discrete: Mapping[str, Any] | None = None,
                n_points: int = 3, batch: int = 7, seed: int = 0, rtol: float = 1e-10, atol: float = 1e-12,
                rules: tuple[str, ...] = RULES) -> None:
    """Check that ``block`` keeps the block contract; raise on the first broken rule.

    The rules (:data:`RULES`), each failing with what was seen and how to fix it:

    * ``declarations``: ports, widths, states, events, the sample time and
      parameters are consistent; ``output``/``deriv`` are implemented where
      outputs/continuous states are declared; a block with a sample time
      has discrete states only and implements ``update`` when it has any;
      a block with events implements ``guards``; a discrete state can
      change (a sample time, an event with ``on_event``, or ``on_restart``);
      ``check_params`` accepts the defaults, alone and as a batch;
    * ``shapes``: ``output`` returns exactly the declared ports, each
      ``(width,)``; ``deriv`` the continuous states' derivatives,
      ``(n_continuous,)``; ``diffusion`` ``(n_noise,)``;
    * ``depends_on``: ``output`` works when given only the inputs its ports
      declare (as the engine calls it), and an output does not change when an
      input outside its ``depends_on`` is perturbed (also to NaN);
    * ``batch``: with a trailing batch axis (B = 1 and B = ``batch``; ``t`` a
      float or ``(B,)``; parameters swept) each column equals one sample;
    * ``purity``: the same arguments give the same result, the arguments are
      not written to (they are passed read-only once), nothing on the block
      changes;
    * ``diffusion``: noise declared additive does not depend on ``x`` or ``u``;
    * ``traceable``: every method the engine calls on the block (``output``,
      ``deriv``, ``diffusion``, ``guards``, ``update``, ``on_event`` for each
      event, ``on_restart``) traces into an expression graph (the compiler
      runs it once on symbolic values; the compiled backend, the affine
      structure and the Jacobians come from the graph), and at every point
      the graph gives the numbers of the method bit for bit. A method that
      does not trace is named with the line of the block's source where
      tracing stopped and why (a Python ``if`` on a value, ``float()``, a
      write into an input);
    * ``hybrid``: ``update`` (a block with a sample time), ``on_event``
      (called with each declared event) and ``on_restart`` return the
      block's whole state vector, ``(n_states,)``; ``guards`` returns
      exactly the declared events, each a finite scalar; ``on_restart``
      keeps the continuous states and is idempotent; ``breakpoints(t0, t1,
      p)`` (asked about ``(t - 5, t + 10]``) returns a 1-D array of finite
      times inside ``(t0, t1]``, a sub-span the same times, and ``output``
      jumps at each one (the value before the jump for every time below it,
      the value after at it), not beside it.

    ``purity`` and ``batch`` cover the hybrid methods too.

    The block is evaluated at a base point (``t``, ``x`` (default ``x0``),
    inputs ``u`` (default 0)) and ``n_points`` random points around it (``t``
    up to 5 later, continuous states and ``u`` plus standard normal noise;
    discrete states keep their base value unless ``discrete`` gives the
    values to draw from).

    Parameters
    ----------
    block : Block
        The block under test.
    t, x, u, params
        The base point; give them when the block's domain needs it
        (``u={"u1": 2.0}`` keeps a divisor away from zero). ``u`` maps input
        names to values, scalars broadcast to the width.
    discrete : mapping, optional
        Discrete state name -> the values its elements take at the random
        points, drawn independently (``{"mode": (-1, 0, 1)}``); by default a
        discrete state (a mode, a counter) keeps its base value there.
    n_points : int
        Random points besides the base point.
    batch : int
        The batch size compared against single samples (besides B = 1).
    seed : int
        Seed of the random points.
    rtol, atol : float
        Tolerance of the batch comparison (the other rules compare exactly).
    rules : tuple of str
        The rules to run (``declarations``, ``shapes`` and ``hybrid`` always
        run: the others rely on them).

    Raises
    ------
    BlockCheckError
        A rule is broken; an ``AssertionError``, so pytest shows it as a failure.
        ``err.rule`` names the rule.
    """
    unknown = [r for r in rules if r not in RULES]
    if unknown:
        raise BlockflowError(f"check_block: unknown rule(s) {unknown}; rules are {list(RULES)}")
    _Checker(block, t, x, u, params, n_points, batch, seed, rtol, atol, discrete).run(rules)


def check_feedthrough(block: Block, t: float = 0.0, x: Any = None, *, params: Mapping[str, Any] | None = None,
                      exact: bool = False, **u: Any) -> None:
    """The ``depends_on`` rule at one point you choose (inputs as keywords).

    Parameters
    ----------
    block : Block
        The block under test.
    t : float
        Time.
    x : array_like, optional
        The block's state; default ``x0``.
    params : mapping, optional
        Parameter overrides by name.
    exact : bool
        An output must also change when an input it declares is perturbed
        (the declaration is not only conservative).
    **u
        The inputs, by port name (default 0).

    Raises
    ------
    BlockCheckError
        If the rule is broken.
    """
    c = _Checker(block, t, x, u, params, 0, 1, 0, 0.0, 0.0)
    c.declarations()
    pts, p = c.points(), c.params()
    c.depends_on(pts, p, exact=exact)


def check_batch(block: Block, t: Any, x: Any, *, params: Mapping[str, Any] | None = None,
                rtol: float = 1e-12, atol: float = 1e-12, **u: Any) -> None:
    """The batch rule on arrays you give.

    Each column of ``output`` and ``deriv`` (and of ``update``, ``guards``,
    ``on_event`` and ``on_restart`` where the block has them) must equal the
    single-sample result.

    Parameters
    ----------
    block : Block
        The block under test.
    t : float or array_like
        A float or ``(B,)``.
    x : array_like or None
        ``(n_states, B)``, or None for zeros.
    params : mapping, optional
        Parameter overrides by name.
    rtol, atol : float
        Tolerance of the comparison.
    **u
        Every input, by port name, ``(width, B)`` (or without the batch axis).

    Raises
    ------
    BlockCheckError
        If a column differs from the single-sample result.
    """
    c = _Checker(block, 0.0, None, {}, params, 0, 1, 0, rtol, atol)
    c.declarations()
    p = c.params()
    U = {n: np.asarray(v, dtype=float) for n, v in u.items()}
    if sorted(U) != sorted(block.inputs):
        raise BlockflowError(f"check_batch: give every input of {c.name}: {list(block.inputs)}, got {sorted(U)}")
    sizes = {v.shape[-1] for v in U.values() if v.ndim == 2} | ({np.shape(x)[1]} if x is not None else set())
    sizes |= {np.shape(t)[0]} if np.ndim(t) else set()
    if len(sizes) != 1:
        raise BlockflowError(f"check_batch: give batched arrays of one batch size, got sizes {sorted(sizes)}")
    B = sizes.pop()
    X = np.zeros((block.n_states, B)) if x is None else np.asarray(x, dtype=float)
    U = {n: np.broadcast_to(v if v.ndim == 2 else np.atleast_1d(v)[:, None], (block.inputs[n].width, B))
         for n, v in U.items()}
    ts = [t[j] if np.ndim(t) else t for j in range(B)]
    c.compare_batch(t, X, U, p, ts, [p] * B, f"B = {B}")


def check_traceable(block: Block, *, t: float = 0.0, x: Any = None, u: Mapping[str, Any] | None = None,
                    params: Mapping[str, Any] | None = None, discrete: Mapping[str, Any] | None = None,
                    n_points: int = 3, seed: int = 0) -> None:
    """The ``traceable`` rule alone, at the base point and ``n_points`` random ones.

    Every hook of the block traces, and the traced graph gives the numbers
    of the numpy method bit for bit (see :func:`check_block`).

    Parameters
    ----------
    block : Block
        The block under test.
    t, x, u, params, discrete
        The base point and the values of discrete states, as for :func:`check_block`.
    n_points : int
        Random points.
    seed : int
        Seed of the random points.

    Raises
    ------
    BlockCheckError
        If a hook does not trace (the message gives the method, the line of
        the block's source where tracing stopped and why), or a graph gives
        other numbers than its method.
    """
    c = _Checker(block, t, x, u, params, n_points, 1, seed, 0.0, 0.0, discrete)
    c.declarations()
    c.traceable(c.points(), c.params())


# -- one block, simulated ---------------------------------------------------------
def _one_block_diagram(block: Block, inputs: Mapping[str, Any] | None, name: str):
    from ..model.diagram import Diagram
    from ..model.signals import as_source

    if not isinstance(block, Block):
        raise BlockflowError(f"run_block: expected a Block, got {type(block).__name__}")
    inputs = dict(inputs or {})
    unknown = sorted(set(inputs) - set(block.inputs))
    if unknown:
        raise WiringError(
            f"run_block: {type(block).__name__} has no input(s) {unknown}; its inputs are {list(block.inputs)}"
        )
    missing = [p for p in block.inputs if p not in inputs]
    if missing:
        raise UnconnectedInputError(
            f"run_block: unconnected input{'s' if len(missing) > 1 else ''} "
            + ", ".join(f"'{name}.{p}'" for p in missing)
            + f"; give {'them' if len(missing) > 1 else 'it'} in inputs={{{missing[0]!r}: ...}} "
            "(a function of t, a constant or a source block)"
        )
    d = Diagram()
    d.add(name, block)
    for port, value in inputs.items():
        if port == name:
            raise WiringError(
                f"run_block: input {port!r} would name its source like the block {name!r}; pass name=... "
                "to call the block something else"
            )
        d.add(port, as_source(port, value, block.inputs[port].width))
        d.connect(f"{port}.y", f"{name}.{port}")
    return d


def run_block(block: Block, tspan, inputs: Mapping[str, Callable | Any | Block] | None = None, *,
              name: str = "block", **simulate_options: Any):
    """Simulate ``block`` alone, driven by the given input signals.

    A one-block diagram is built: the block is called ``name`` and each input
    ``port`` is fed by a source block called ``port`` (so ``res.signal("u.y")``
    is the input and ``res.signal("block.y")`` the output).

    Parameters
    ----------
    block : Block
        The block to run.
    tspan : (t0, t1)
        Time span.
    inputs : mapping, optional
        One signal per input port: a function of ``t``, a constant, or a
        source block (no inputs, an output ``y`` of the port's width).
    name : str
        What to call the block in the result (default ``"block"``).
    **simulate_options
        Passed to :func:`blockflow.simulate` (``t_eval``, ``method``,
        ``rtol``, ...; an unknown one raises ``TypeError``). ``params`` may
        name the block's parameters without the prefix (``{"tau": 2.0}``) and
        ``x0`` may be the block's own state vector.

    Returns
    -------
    SimulationResult

    Raises
    ------
    UnconnectedInputError
        An input port has no signal in ``inputs`` (all such ports are named).
    WiringError
        ``inputs`` names a port the block does not have.
    """
    from ..simulate import simulate

    d = _one_block_diagram(block, inputs, name)
    params = simulate_options.pop("params", None)
    if params:
        simulate_options["params"] = {(k if "." in k else f"{name}.{k}"): v for k, v in params.items()}
    x0 = simulate_options.pop("x0", None)
    if x0 is not None:
        simulate_options["x0"] = x0 if isinstance(x0, Mapping) else {name: x0}
    return simulate(d, tspan, **simulate_options)


def step_response(block: Block, T: Any = None, *, rtol: float = 1e-10, atol: float = 1e-12,
                  method: str = "DOP853", params: Mapping[str, Any] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Unit step response of a SISO block, from its initial state ``x0``.

    The input is 1 for ``t >= 0``. Comparable to python-control:
    ``t, y = step_response(block)`` matches
    ``r = control.step_response(sys); r.time, r.outputs`` for a block that
    realises ``sys`` (with ``x0 = 0``).

    Parameters
    ----------
    block : Block
        One input port and one output port, both of width 1.
    T : array or float, optional
        Times (starting at 0), or the final time. By default, and for a float,
        the time vector is the one python-control chooses for the block's
        linearisation at ``x0`` (see :func:`blockflow.linearize`).
    rtol, atol, method : solver settings passed to :func:`blockflow.simulate`
    params : mapping, optional
        Parameter overrides by name (``{"tau": 2.0}``).

    Returns
    -------
    t : ndarray, (n_t,)
    y : ndarray, (n_t,)
    """
    import control

    from ..analysis.linearize import linearize

    if not isinstance(block, Block):
        raise BlockflowError(f"step_response: expected a Block, got {type(block).__name__}")
    ins, outs = list(block.inputs.values()), list(block.outputs.values())
    if len(ins) != 1 or len(outs) != 1 or ins[0].width != 1 or outs[0].width != 1:
        raise ParameterError(
            f"step_response: {type(block).__name__} has inputs {[f'{p.name}[{p.width}]' for p in ins]} and "
            f"outputs {[f'{p.name}[{p.width}]' for p in outs]}; expected a SISO block (one input and one "
            "output, both of width 1)"
        )
    port, out = ins[0].name, outs[0].name
    prm = {f"block.{k}": v for k, v in (params or {}).items()}
    if T is None or np.ndim(T) == 0:
        d = _one_block_diagram(block, {port: 1.0}, "block")
        # At u = 0 (and x0): exact for a linear block started from rest, whose time scale it is.
        lin = linearize(d, inputs=[f"block.{port}"], outputs=[f"block.{out}"], u={f"block.{port}": 0.0},
                        params=prm)
        times = control.step_response(lin, T=T).time
    else:
        times = np.asarray(T, dtype=float)
        if times.ndim != 1 or times.size < 2 or times[0] != 0 or np.any(np.diff(times) <= 0):
            raise ParameterError("step_response: T must be a final time or increasing times starting at 0")
    res = run_block(block, (0.0, float(times[-1])), {port: 1.0}, t_eval=times, rtol=rtol, atol=atol,
                    method=method, params=prm)
    if not res.success:
        raise BlockflowError(f"step_response: the simulation did not finish: {res.message}")
    return res.t, res.signal(f"block.{out}")[0]
