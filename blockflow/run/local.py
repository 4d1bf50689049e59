"""A run in this process: the diagram compiled (once), its parameters and initial state set, the options
completed for it, and the run handed to the runner the dispatch table chooses (:mod:`.dispatch`).

Each chunk of a distributed run is one such run on a worker (:mod:`blockflow.distributed.worker`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from ..compiler.build import compile as compile_diagram
from ..errors import BlockflowError, ParameterError
from ..model.block import Block
from ..model.diagram import Diagram
from ..model.grid import Grid
from ..results.progress import Progress
from ..results.result import SimulationResult
from ..runtime.system import System
from .dispatch import choose
from .options import RunOptions

__all__ = ["flat_params", "run_local", "system_of"]


def run_local(model: Diagram | System, options: RunOptions, *, params=None, x0: Any = None,
              inputs: Mapping[str, Any] | None = None) -> SimulationResult:
    """:func:`blockflow.simulate` in this process, from checked options.

    Parameters
    ----------
    model : Diagram or System
        What to run.
    options : RunOptions
        From :meth:`RunOptions.build` (completed here for the system).
    params : mapping or Grid, optional
        Parameter overrides (a grid: its flat batch, and the result's axes).
    x0 : array or mapping, optional
        The initial state (see :meth:`~blockflow.runtime.system.System.initial_state`).
    inputs : mapping, optional
        Signals for a diagram's exposed inputs.

    Returns
    -------
    SimulationResult
        With ``backend`` and ``backend_reason`` saying which path ran and why.
    """
    params, grid = flat_params(params)
    system = with_params(system_of(model, inputs), params, grid)
    start = system.initial_state(x0)
    if start.ndim == 2 and not system.param_batch:     # a batch of initial states is a batch by itself
        system = system.with_batch(start.shape[1])
    options = options.for_system(system)
    variant_shape = grid.shape if grid is not None else ((system.param_batch,) if system.param_batch else ())
    batch_shape = variant_shape + ((options.n_paths,) if options.n_paths > 1 else ())
    bar = Progress.make(options.progress, options.t0, options.t1, f"simulate ({options.method})")
    try:
        route = choose(system, options)
        result = route.runner(system, options, start, batch_shape, bar, route.model)
        if bar is not None:         # the bar ends where the run did: t1, or where it diverged or failed
            bar.update(result.t_stop)
    finally:
        if bar is not None:
            bar.close()
    result.backend, result.backend_reason = route.backend, route.reason
    if grid is not None:
        result.grid = grid
        result._check_batch_axes()
    return result if options.keep is None else result.select(options.keep)


def flat_params(params):
    """``(params, grid)``: a :class:`~blockflow.model.grid.Grid` as its flat batch
    (the point index on a trailing axis, C order) and the grid itself;
    anything else as it is, with no grid."""
    if isinstance(params, Grid):
        return params.flat(), params
    return params, None


def with_params(system: System, params, grid) -> System:
    """``system.with_params(params)``; a variant refused in a grid sweep is named by its grid point too."""
    try:
        return system.with_params(params)
    except ParameterError as exc:
        if grid is None or exc.variant is None:
            raise
        point = ", ".join(f"{name}={value:g}" if isinstance(value, float) else f"{name}={value.tolist()}"
                          for name, value in grid.point(exc.variant).items())
        raise ParameterError(f"{exc} (grid point {grid.index(exc.variant)}: {point})", name=exc.name,
                             value=exc.value, block=exc.block, variant=exc.variant) from None


def system_of(model, inputs) -> System:
    """The compiled system to run: ``model`` itself, or the diagram compiled
    (once per revision of the diagram and set of inputs)."""
    if isinstance(model, System):
        if inputs:
            raise ParameterError("simulate: inputs= needs a Diagram; a compiled System has its inputs already",
                                 name="inputs", value=inputs)
        return model
    if not isinstance(model, Diagram):
        raise BlockflowError(f"simulate: expected a Diagram or System, got {type(model).__name__}")
    key = _inputs_key(inputs)
    if key is None:                    # inputs that may change in place (arrays, lists): compile anew
        return compile_diagram(model, inputs=inputs)
    revision = model.revision
    cached = model._compiled            # kept on the diagram: it lives and goes with it
    if cached is not None and cached[0] == revision and cached[1] == key:
        return cached[2]
    system = compile_diagram(model, inputs=inputs)
    model._compiled = (revision, key, system, inputs)     # inputs kept alive: their ids are in the key
    return system


def _inputs_key(inputs):
    """What identifies ``inputs`` for the compile cache, or None when a value could
    change unseen (an array or list may be changed in place). A block or function is
    identified by itself: a block's declarations are fixed once it feeds a compile,
    and a function is called anew at every time."""
    if inputs is None or (isinstance(inputs, Mapping) and not inputs):
        return ()
    if not isinstance(inputs, Mapping):
        return None                    # compile raises the error
    key = []
    for name, value in inputs.items():
        if isinstance(value, Block) or callable(value):
            key.append((name, "object", id(value)))
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            key.append((name, "number", value))
        else:
            return None
    return tuple(key)
