"""The one place that chooses how a run goes: what the run is -> its runner, and why.

A run is keyed by four facts (:class:`RunKind`): the equation (``"ode"``,
``"sde"``, or ``"static"`` for a diagram without states), its timing
(``"smooth"``, or ``"hybrid"`` with sample hits, breakpoints, tstops or
events), its size (``"one"`` run or a ``"batch"`` of variants or paths) and
the backend that runs it (``"numba"``, the compiled loops, or ``"python"``,
the reference: scipy's integrators and blockflow's SDE loop over the numpy
plan). :data:`TABLE` maps every kind to its runner (:mod:`.runners`).

The backend is decided first, by :func:`blockflow.compiled.compiled_or_reason`:
``backend="auto"`` (the default) runs compiled wherever the diagram traces and
the method has a compiled loop, and on the reference path otherwise, with no
warning: the reason is recorded in the result (``res.backend_reason``).
``backend="numba"`` that cannot run raises
:class:`~blockflow.compiled.NotCompilable`; ``backend="python"`` runs the
reference, and so does ``"auto"`` for a system that asks for a numpy plan by
name (``System.with_backend("plain")`` or ``("fused")``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

from ..compiled import compiled_or_reason
from ..solvers.hybrid import needs_hybrid_loop
from ..solvers.ode import SCIPY_TWINS
from . import runners

__all__ = ["TABLE", "Route", "RunKind", "choose"]


class RunKind(NamedTuple):
    """What a run is: the key of :data:`TABLE`."""

    equation: str       # "ode", "sde" or "static"
    timing: str         # "smooth" or "hybrid"
    size: str           # "one" or "batch"
    backend: str        # "numba" or "python"


def _table() -> dict[RunKind, Callable]:
    table = {}
    for size in ("one", "batch"):
        for timing in ("smooth", "hybrid"):
            # Compiled: the RK kernel loop for smooth runs, the hybrid driver (instants inside the kernel) for
            # the others; the reference SDE loop takes both.
            table[RunKind("ode", timing, size, "numba")] = (
                runners.compiled_ode if timing == "smooth" else runners.compiled_hybrid)
            table[RunKind("sde", timing, size, "numba")] = runners.sde if timing == "smooth" else runners.sde_hybrid
            table[RunKind("sde", timing, size, "python")] = runners.sde
        table[RunKind("ode", "smooth", size, "python")] = runners.ode       # solve_ivp; an RK batch: a run per column
        table[RunKind("ode", "hybrid", size, "python")] = runners.hybrid
        table[RunKind("static", "smooth", size, "python")] = runners.static
    return table


#: Every kind of run -> the runner that runs it.
TABLE: dict[RunKind, Callable] = _table()


@dataclass(frozen=True)
class Route:
    """The choice for one run: its kind, runner, backend and the reason, and the compiled model.

    Attributes
    ----------
    kind : RunKind
        What the run is.
    runner : callable
        ``TABLE[kind]``.
    reason : str
        ``"compiled"``, or why the reference path runs (a sentence).
    model : CompiledModel or None
        The compiled model (None on the reference path).
    """

    kind: RunKind
    runner: Callable
    reason: str
    model: Any = None

    @property
    def backend(self) -> str:
        """``"numba"`` or ``"python"``."""
        return self.kind.backend


def choose(system, options) -> Route:
    """The route of a run of ``system`` with the resolved ``options``.

    Parameters
    ----------
    system : System
        What runs, its parameters and batch set.
    options : RunOptions
        Resolved (:meth:`~.options.RunOptions.for_system`).

    Returns
    -------
    Route

    Raises
    ------
    NotCompilable
        ``backend="numba"`` for a run the compiled loops cannot do.
    OptionalDependencyError
        ``backend="numba"`` where numba cannot be imported.
    """
    hybrid = needs_hybrid_loop(system, options.t0, options.t1, options.tstops)
    sde = options.sde
    equation = "sde" if sde else ("ode" if system.n_states or hybrid else "static")
    size = "batch" if system.param_batch or options.n_paths > 1 else "one"
    method = SCIPY_TWINS.get(options.method, options.method)      # "dopri5" runs on the RK45 loop
    if options.backend == "auto" and system.backend_kind != "auto":
        # System.with_backend("plain") / ("fused") asks for that numpy plan: the reference path.
        model, reason = None, (f"the system asks for its {system.backend_kind!r} plan (System.with_backend): "
                               "the reference path")
    else:
        model, reason = compiled_or_reason(system, options.backend, method, hybrid=hybrid)
    kind = RunKind(equation, "hybrid" if hybrid else "smooth", size, "python" if model is None else "numba")
    return Route(kind, TABLE[kind], reason, model)
