"""simulate: the one entry point that runs a diagram (here, or on an executor's workers)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .errors import ParameterError
from .model.diagram import Diagram
from .results.result import SimulationResult
from .run.options import MAX_PATHS, RunOptions
from .runtime.system import System

__all__ = ["MAX_PATHS", "simulate"]


def simulate(model: Diagram | System, tspan, *, method: str | None = None, rtol: float | None = None,
             atol: float | None = None, max_step: float = np.inf, first_step: float | None = None,
             t_eval=None, x0: Any = None, params: Mapping[str, Any] | None = None,
             inputs: Mapping[str, Any] | None = None, divergence_bound: float = 1e6,
             dt: float | None = None, seed: int | None = None, n_paths: int = 1, noise: bool = True,
             progress: bool | str = False, tstops=None, executor: Any = None, chunk_size: int | None = None,
             keep: str | Sequence[str] | None = None, first_path: int = 0, lockstep: bool = False,
             backend: str = "auto") -> SimulationResult:
    """Simulate a diagram (or a compiled system) over ``tspan``.

    It runs as an ODE, or as an Itô SDE when the diagram has noise.

    Parameters
    ----------
    model : Diagram or System
        What to run; a diagram is compiled first (once: while the diagram
        and ``inputs`` stay the same, later calls reuse that system).
    tspan : (t0, t1)
        Time span.
    method : str, optional
        ODE: a ``scipy.integrate.solve_ivp`` method, "RK45", "RK23", "DOP853",
        "LSODA", "BDF" or "Radau" (BDF and Radau get the Jacobian sparsity
        the diagram's graph implies), or "dopri5" / "dop853", the names of
        Hairer's Dormand–Prince codes, which run as RK45 / DOP853. SDE: "EM", "Milstein" or "SRA1" (see
        :mod:`blockflow.solvers.sde`). Default: "RK45" without noise;
        adaptive "SRA1" for additive noise; "Milstein" otherwise. An ODE
        method on a noisy diagram integrates its deterministic part.
    rtol, atol : float, optional
        Tolerances: for ODE methods (default 1e-6 and 1e-9) and for adaptive
        SRA1, where they bound the estimated local strong error (default 1e-3
        and 1e-3; SDE paths converge slowly, so tight tolerances cost many steps).
    max_step, first_step : float
        Passed to ``solve_ivp``.
    t_eval : array, optional
        Times to report. ODE default: every solver step. SDE default: about
        1000 points (with fixed steps, every k-th step). Between SDE steps the
        solution is interpolated linearly.
    x0 : array or mapping, optional
        Initial state: a full vector, or overrides by block, state or label
        (``{"adapter": [1.5, -1.0]}``). A value with a trailing axis of B
        columns (``(n_states, B)``, or ``(size, B)`` for one block) gives
        one initial state per variant: a batch of B variants by itself, or
        with a parameter batch of the same B (see
        :meth:`~blockflow.runtime.system.System.initial_state`).
    params : mapping or Grid, optional
        Parameter overrides by ``"block.param"`` (``{"adapter.gamma": 3.35}``).
        A value with an extra trailing axis of length B
        (``np.linspace(1, 4, 64)``) runs B variants at once;
        ``grid({"r.value": amplitudes, "n.omega": freqs})`` runs the outer
        product, and the result's batch axes are the grid's
        (see :func:`blockflow.grid`). Every variant integrates on its own
        adaptive steps (see :mod:`blockflow.solvers.ode_batch`).
    inputs : mapping, optional
        Signals for the diagram's exposed inputs: source blocks, functions of
        ``t`` or constants (only with a Diagram).
    divergence_bound : float
        The run (or, in a batch, the column) stops with status ``"diverged"``
        when a state's magnitude reaches this bound or is not finite.
    dt : float, optional
        SDE step: fixed steps are ``(t1 - t0) / 2^k``, the largest not above
        ``dt``. Default for EM and Milstein: ``(t1 - t0) / 4096``; SRA1
        without dt is adaptive.
    seed : int, optional
        Seed of the Brownian paths: the same seed gives the same paths bit
        for bit, and path k does not depend on ``n_paths``.
    n_paths : int
        Number of SDE paths, integrated at once on the batch axis.
    noise : bool
        False runs the deterministic part of a noisy diagram.
    progress : bool or "auto"
        Show a progress bar (simulated time; chunks done / total with an
        ``executor``): on stderr, or in a Jupyter notebook a ``tqdm.auto``
        bar when tqdm is installed (``pip install -e ".[notebook]"``);
        "auto" only on a terminal or in a notebook.
    tstops : array_like, optional
        Extra times the solver must land on and restart at (a user's
        ``Source`` that jumps there). Blocks' own breakpoints, sample hits
        and events need no listing: see the "Hybrid systems" chapter of the docs
        (``docs/hybrid.md``) and
        :mod:`blockflow.solvers.hybrid`.
    executor : dask.distributed.Client or concurrent.futures.Executor, optional
        Run the batch on it, split into chunks; each chunk is an ordinary
        batched run on a worker and the result is assembled into one (the
        same, to rounding, whatever the executor, chunk size or worker
        count; SDE paths bit for bit). See :mod:`blockflow.distributed`.
    chunk_size : int, optional
        Columns (variants x paths) per chunk with an ``executor`` (default:
        one chunk per worker: each chunk pays the loop's fixed cost per step).
    keep : str or sequence of str, optional
        Keep only these blocks, states or signals (computed where the run
        happened: on the workers with an ``executor``); see
        :meth:`SimulationResult.select`.
    first_path : int
        SDE runs: the paths are the seed's paths ``first_path`` ..
        ``first_path + n_paths - 1`` (a slice of a larger ensemble, bit for bit).
    lockstep : bool
        Deprecated, and does nothing: every column of a batch (variant or
        path) runs on its own steps, as a separate run of it would. True
        warns (:class:`DeprecationWarning`); a result that shared steps gave
        before may differ from the one now by the method's error (each column
        is now within its own tolerance, not the worst column's steps').
    backend : {"auto", "numba", "python"}
        "auto" (the default): compiled wherever the diagram traces and the
        method has a compiled loop, the reference otherwise, with no warning:
        ``res.backend`` says which ran and ``res.backend_reason`` why.
        "python": the reference, scipy's solvers and blockflow's own SDE
        loop on numpy. "numba": the whole loop in machine
        code (:mod:`blockflow.compiled`; methods RK45, DOP853, EM, Milstein,
        SRA1, and "dopri5" / "dop853" on the RK45 / DOP853 loop), the same
        steps and paths; what it cannot compile is refused with
        :class:`~blockflow.compiled.NotCompilable` naming the block or option.

    Returns
    -------
    SimulationResult
        ``x`` is ``(n_states, n_t)``, with trailing axes ``(n_variants,)``
        for a parameter batch and ``(n_paths,)`` for an ensemble. A diverging
        or failing integration is reported in ``status`` and ``message``, not
        raised. Errors in the model itself (wiring, a block that raises) are
        raised as :class:`BlockflowError` subclasses. ``backend`` ("numba"
        or "python") and ``backend_reason`` say which path ran and why.
    """
    options = RunOptions.build(tspan, method=method, rtol=rtol, atol=atol, max_step=max_step, first_step=first_step,
                               t_eval=t_eval, tstops=tstops, divergence_bound=divergence_bound, dt=dt, seed=seed,
                               n_paths=n_paths, first_path=first_path, noise=noise, progress=progress, keep=keep,
                               lockstep=lockstep, backend=backend, stacklevel=2)
    if executor is not None:
        from .run.distributed import run_distributed

        return run_distributed(model, options, executor=executor, chunk_size=chunk_size, params=params, x0=x0,
                               inputs=inputs)
    if chunk_size is not None:
        raise ParameterError(f"simulate: chunk_size={chunk_size!r} splits a batch over an executor; pass executor=",
                             name="chunk_size", value=chunk_size)
    # Imported here: the run pipeline pulls in the integrators (scipy.integrate, numba), which
    # ``import blockflow`` does not need.
    from .run.local import run_local

    return run_local(model, options, params=params, x0=x0, inputs=inputs)
