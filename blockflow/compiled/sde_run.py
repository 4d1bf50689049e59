"""An SDE run on the compiled kernels: :func:`solve_sde_compiled`, the twin of
:func:`blockflow.solvers.sde.solve_sde`.

The kernels (:mod:`.kernels.sde`) run every column (path x variant) on its
own, in parallel, on the same Brownian paths as the Python backend (the
virtual Brownian tree of :mod:`blockflow.solvers.brownian`, same seed, same
global path numbers, same grid). The kernels are compiled once per machine:
they take the model's ``rhs`` and ``drift_diffusion`` by address
(``model.addresses``) and the method's step formulas by address
(:mod:`.kernels.formulas`; the registered methods' formulas are compiled
inline, :mod:`.kernels.sde_unrolled`), so a method registered by a user runs
here too when it states its step as formulas. A fixed-step run, and an
adaptive run of one path, go in slices of about ``slices.SLICE_SECONDS``:
the progress bar moves and Ctrl-C stops the run between two. Each column hands back its record, its
counts and its stop; this module rebuilds from them what the Python loop
reports: the ending and message of its divergence guard (the first column
stopped, by step and column), the failures of the per-column adaptive loop,
the shared step count of a fixed-step run, ``nfev`` counted as the Python
loop counts its (batched) evaluations, and the recorded samples.

Hybrid runs (sample hits, breakpoints, ``tstops``, events) go to the hybrid
driver's SDE segment (:mod:`.hybrid_sde_run`), every column on its own steps
and instants. Not compiled: shared adaptive steps (``lockstep=True`` with
several columns), which raise :class:`~blockflow.runtime.backend.BackendError`.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import NamedTuple

import numpy as np

from ..errors import ParameterError
from ..runtime.backend import BackendError
from ..solvers import sde
from ..solvers import status as messages
from ..solvers.brownian import GRID_LEVEL, BrownianTree
from ..solvers.hybrid import needs_hybrid_loop
from ..solvers.sde_columns import DivergenceGuard
from ..solvers.solution import Solution
from . import call, slices
from .failures import raise_failure
from .kernels import formulas, sde_adaptive
from .kernels import sde as kernel


class _Formula(NamedTuple):
    """A method's step as the kernels take it: its formulas' addresses, the stage's time ``c``
    (NaN: no stage) and whether it asks for ``g`` at the step's end."""

    addresses: np.ndarray
    stage_c: float
    end_g: bool

    @property
    def staged(self) -> bool:
        """The step evaluates the model once more, at its stage (counted in ``nfev``)."""
        return not np.isnan(self.stage_c)

    @classmethod
    def of(cls, kind, noisy: bool, additive: bool) -> _Formula:
        """The compiled formulas of method class ``kind`` for this noise; a :class:`BackendError` for a
        method that states no formulas (one that overrides ``step`` only runs on the Python backend)."""
        form = kind.formulas(noisy, additive)
        missing = [name for name, _ in formulas.FORMULAS[:4] if getattr(form, name) is None]
        if form.stage_time is None:
            missing = [name for name in missing if not name.startswith("stage")]
        if form.embedded and (form.error_drift is None or form.error_noise is None):
            missing += ["error_drift", "error_noise"]
        if missing:
            raise BackendError(f"backend 'numba' cannot run the SDE method {kind.name!r}: it defines no "
                               f"{', '.join(missing)} (its step() runs on the Python backend)")
        stage_c = np.nan if form.stage_time is None else float(form.stage_time)
        try:
            addresses = formulas.addresses(form)
        except Exception as exc:           # numba cannot type a formula (a Python object, a call it lacks)
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            raise BackendError(f"backend 'numba' could not compile the step formulas of the SDE method "
                               f"{kind.name!r} ({type(exc).__name__}: {first}); a formula must be arithmetic "
                               "on floats and numpy's elementary functions; backend='python' runs it") from None
        return cls(addresses, stage_c, bool(form.end_diffusion))


#: Tries of the adaptive loop whose acceptance is marked at first (for nfev); a longer run is run again.
_FIRST_TRY_MARKS = 2**20


def solve_sde_compiled(model, system, tspan, x0, *, method: str, dt: float | None, rtol: float, atol,
                       t_eval, n_paths: int, seed, bound: float, noise: bool = True, first_path: int = 0,
                       lockstep: bool = False, progress=None, tstops=(), hybrid: bool | None = None) -> Solution:
    """Integrate ``system`` as an SDE on the compiled kernels of ``model``.

    The arguments and the :class:`~blockflow.solvers.solution.Solution` are those of
    :func:`blockflow.solvers.sde.solve_sde`. A hybrid run (sample hits, breakpoints, ``tstops``,
    events) goes to the hybrid driver's SDE segment (:mod:`.hybrid_sde_run`).

    Parameters
    ----------
    model : object
        The compiled model: ``addresses(*names)`` (its functions' addresses, as
        ``CompiledModel.addresses``), ``module`` (the generated module, with ``N_STATES``),
        ``k`` ``(V, nk)`` float64, one row of parameter values per variant, and
        ``noise_index`` ``(n_noise,)`` the rows of the noisy states.
    system : System
        The compiled system (its noise, labels and parameter batch; its evaluation is used
        only to name the block of a non-finite value).
    tspan, x0, method, dt, rtol, atol, t_eval, n_paths, seed, bound, noise, first_path, lockstep
        As for :func:`~blockflow.solvers.sde.solve_sde`.
    progress : object or None
        Told ``update(t)`` at the end, and between the slices of a fixed-step run (see :func:`_in_slices`)
        or of a hybrid run of one column.
    tstops : sequence of float
        Extra step boundaries (a hybrid run).
    hybrid : bool or None
        Whether the run needs the hybrid driver, as :mod:`blockflow.run.dispatch` decided it (None: decided
        here, for a direct call).

    Returns
    -------
    Solution
        As :func:`~blockflow.solvers.sde.solve_sde` returns it.

    Raises
    ------
    BackendError
        ``lockstep=True`` for an adaptive run of several columns, or a method that states no step
        formulas (it overrides ``step``): these run on the Python backend.
    """
    noisy = bool(noise and system.has_noise)
    kind = sde._method_class(method, system, noisy)
    adaptive = kind.embedded and dt is None
    if dt is None and not adaptive:
        raise ParameterError(f"simulate: method {method!r} takes fixed steps; pass dt=...")
    formula = _Formula.of(kind, noisy, system.is_additive)
    t0, t1 = float(tspan[0]), float(tspan[1])
    span = t1 - t0
    if hybrid is None:      # a direct call: simulate()'s dispatch table says which
        hybrid = needs_hybrid_loop(system, t0, t1, tstops)
    if hybrid:
        # Sample hits, breakpoints, tstops, events: the hybrid driver's SDE segment, every column on its own.
        from .hybrid_sde_run import solve_hybrid_sde_compiled

        return solve_hybrid_sde_compiled(model, system, (t0, t1), x0, formula=formula, name=kind.name,
                                         adaptive=adaptive, level=sde._grid_level(span, dt), rtol=rtol, atol=atol,
                                         t_eval=t_eval, n_paths=n_paths, seed=seed, bound=bound, noisy=noisy,
                                         first_path=first_path, tstops=tstops, progress=progress)
    variants = system.param_batch or 1
    batch = variants * n_paths
    if adaptive and batch > 1 and lockstep:
        raise BackendError("backend 'numba' runs every column of an adaptive SDE on its own steps; lockstep=True "
                           "(steps shared by the columns) runs on the Python backend")
    repeated = system.repeat_batch(n_paths)
    x = sde._initial_columns(x0, variants, n_paths)                 # (n, B)
    level = sde._grid_level(span, dt)
    if t_eval is None:
        t_eval = sde._default_t_eval(t0, t1, level, adaptive)
    t_eval = np.ascontiguousarray(t_eval, dtype=float)
    # The tree checks first_path, and knows the seed's key and each column's global path.
    tree = BrownianTree(t0, t1, system.n_noise, n_paths, seed, first_path, variants=variants)
    columns = _Columns(model, x, t_eval, n_paths, tree)
    if adaptive:
        solution = _adaptive(columns, repeated, formula, kind.name, (t0, span), rtol, atol, bound, noisy, batch,
                             progress)
    else:
        solution = _fixed(columns, repeated, formula, (t0, span), level, bound, noisy, batch, progress)
    if progress is not None:
        progress.update(solution.t_stop)
    return solution


class _Columns:
    """The kernels' inputs and outputs, one row per column (``c = v * n_paths + p``)."""

    def __init__(self, model, x: np.ndarray, t_eval: np.ndarray, n_paths: int, tree: BrownianTree) -> None:
        self.model = model
        # The model's functions by address: the kernels are compiled once per machine, not per diagram.
        self.fns = model.addresses("rhs", "drift_diffusion")
        n, batch = x.shape
        self.n, self.batch, self.t_eval = n, batch, t_eval
        self.eval_index = np.ascontiguousarray(tree.index(t_eval), dtype=np.int64)    # for the Brownian bridge
        self.X0 = np.ascontiguousarray(x.T)
        self.K = np.ascontiguousarray(np.repeat(np.asarray(model.k, dtype=float), n_paths, axis=0))
        self.noise_index = np.ascontiguousarray(model.noise_index, dtype=np.int64)
        self.paths = np.ascontiguousarray(tree.paths, dtype=np.int64)
        self.tree = tree
        self.key = tree.key                   # the seed's two Philox key words
        self.out = np.full((batch, t_eval.size, n), np.nan)
        self.ints = np.zeros((batch, kernel.N_INTS), dtype=np.int64)
        self.floats = np.zeros((batch, kernel.N_FLOATS))
        self.points = np.zeros((batch, 2, n))

    def recorded(self, count: int) -> tuple[np.ndarray, np.ndarray]:
        """The first ``count`` times of ``t_eval`` and ``x`` ``(n, count, B)`` there."""
        return self.t_eval[:count], np.ascontiguousarray(self.out[:, :count].transpose(2, 1, 0))

    def guard(self, bound: float) -> DivergenceGuard:
        """The divergence guard as the Python loop leaves it: who stopped, when, and the first column
        stopped (by step, then stage before bound, then column) with its step's evaluation points."""
        ints, floats = self.ints, self.floats
        guard = DivergenceGuard(bound, self.batch)
        stopped = ints[:, kernel.STOP_ITER] >= 0
        guard.alive = ~stopped
        guard.at = floats[:, kernel.STOP_T].copy()
        guard.nonfinite = stopped & (ints[:, kernel.STOP_NONFINITE] == 1)
        if stopped.any():
            cols = np.flatnonzero(stopped)
            order = np.lexsort((cols, ints[cols, kernel.STOP_ORDER], ints[cols, kernel.STOP_ITER]))
            col = int(cols[order[0]])
            points = [(float(floats[col, kernel.POINT_T]), self._everywhere(self.points[col, 0]))]
            if np.isfinite(floats[col, kernel.PROBE_T]):
                points.append((float(floats[col, kernel.PROBE_T]), self._everywhere(self.points[col, 1])))
            guard.worst = (float(floats[col, kernel.STOP_T]), int(ints[col, kernel.STOP_ROW]), col,
                           bool(guard.nonfinite[col]), points)
        return guard

    def _everywhere(self, x: np.ndarray) -> np.ndarray:
        """One column's state as ``(n, B)`` (the guard's message checks only that column)."""
        return np.repeat(x[:, None], self.batch, axis=1)


def _fixed(columns: _Columns, system, formula: _Formula, start, level: int, bound: float, noisy: bool,
           batch: int, progress=None) -> Solution:
    """Fixed steps of ``span / 2^level``: the columns share them in the Python loop, which goes on
    while a column is alive; so its step count is the most steps of any column. The columns run in
    slices of time (:func:`_in_slices`), each resumed where it stopped, so the values are those of one call."""
    t0, span = start
    units = (1 << GRID_LEVEL) >> level
    c, f = columns, formula
    X, F, G = c.X0.copy(), np.empty_like(c.X0), np.empty((batch, c.noise_index.size))
    call(c.model, kernel.sde_fixed_batch_open, c.fns, t0, c.K, noisy, c.t_eval, c.out, c.ints, c.floats, X, F, G)
    _in_slices(batch, 1 << level, 1 << min(level, kernel.SWEEP_LEVELS), lambda a, b, budget: call(
        c.model, kernel.sde_fixed_batch_advance, c.fns, f.addresses, f.stage_c, f.end_g, t0, span, units, c.K[a:b],
        c.noise_index, noisy, c.paths[a:b], c.key[0], c.key[1], float(bound), c.t_eval, c.eval_index, c.out[a:b],
        c.ints[a:b], c.floats[a:b], c.points[a:b], X[a:b], F[a:b], G[a:b], budget),
        progress, (t0, span), lambda: float(c.floats[0, kernel.T_END]))
    raise_failure(c.model, system, c.K)
    n_steps = int(c.ints[:, kernel.STEPS].max())
    guard = c.guard(bound)
    status, message = (guard.ending(system, batch) if guard.worst is not None
                       else ("success", "integration finished"))
    end = min(n_steps * units, 1 << GRID_LEVEL)
    t_stop = c.tree.time(end) if guard.worst is None or batch > 1 else guard.worst[0]
    # One evaluation at the start and after every step but the last one of the span, and one
    # per step where the step has a stage (SRA1, Milstein with multiplicative noise).
    nfev = 1 + n_steps * int(formula.staged) + n_steps - int(end == 1 << GRID_LEVEL)
    t_out, x_out = c.recorded(int(c.ints[:, kernel.RECORDED].max()))
    return Solution(t_out, x_out, status, message, nfev, t_stop, n_steps, 0, span / 2**level, guard.at)


def _in_slices(batch: int, total: int, width: int, advance, progress, span: tuple[float, float], reached) -> int:
    """Run ``batch`` columns of ``total`` fixed steps each by calls ``advance(a, b, budget)`` (columns
    ``[a, b)``, at most ``budget`` more steps each), every call sized to take about ``SLICE_SECONDS``.

    The one slice driver, :func:`.slices.run_in_slices`, sizes each call's work in path-steps; this
    turns the work into columns and steps. Columns that fit go whole, several per thread; longer ones
    go a thread's worth at a time, in budgets of whole subtrees of the sweep (multiples of ``width``
    steps: a resumed column then sweeps no subtree twice). Between two calls the progress bar moves
    (one column: to its time, ``reached()``; a batch: by the share of the steps done) and a pending
    Ctrl-C is raised (:func:`.call` defers it to the call's end). Returns the number of calls.
    """
    import numba

    threads = max(1, int(numba.get_num_threads()))
    t0, length = span
    group = [0, 0, 0]                      # the columns [a, b) of the call, and the steps they made

    def one_call(work: int) -> float | None:
        a, b, position = group
        if position == 0:                  # a new group of columns: as many whole ones as the work covers
            whole = int(work // total) // threads * threads
            b = min(batch, a + max(whole, threads))
        budget = _aligned(work / (b - a), width, total)
        advance(a, b, budget)
        position += budget
        if position >= total:
            a, position = b, 0
        group[:] = [a, b, position]
        if a >= batch:
            return None
        return reached() if batch == 1 else t0 + length * (a * total + (b - a) * position) / (batch * total)

    first = min(batch, threads) * _aligned(slices.FIRST_BUDGET, width, total)
    return slices.run_in_slices(one_call, progress, first_budget=first)


def _aligned(steps: float, width: int, total: int) -> int:
    """``steps`` rounded down to whole subtrees of ``width`` steps (one at least), at most ``total``."""
    return min(total, max(width, int(steps) // width * width))


def _adaptive(columns: _Columns, system, formula: _Formula, name: str, start, rtol: float, atol, bound: float,
              noisy: bool, batch: int, progress=None) -> Solution:
    """Adaptive steps of an embedded method (SRA1), every column on its own steps (one column: the
    shared loop of one column, which differs only in what it records and counts after a stop; it
    runs in slices of time, :func:`_one_adaptive_column`)."""
    t0, span = start
    c = columns
    # A copy, always: for one state the broadcast view is already contiguous, and a read-only array
    # would make numba compile a second version of every kernel.
    atol = np.broadcast_to(np.asarray(atol, dtype=float), (c.n,)).copy()
    first_units = sde._quantise(2**GRID_LEVEL // 1000)
    marks = _FIRST_TRY_MARKS
    while True:
        accepted_at = np.zeros(marks, dtype=np.uint8)
        c.out[:] = np.nan
        if batch == 1:
            _one_adaptive_column(c, formula, (t0, span), first_units, rtol, atol, bound, noisy, accepted_at, progress)
        else:
            _adaptive_batch(c, formula, (t0, span), first_units, rtol, atol, bound, noisy, accepted_at, progress)
        raise_failure(c.model, system, c.K)
        tries = c.ints[:, kernel.ATTEMPTS]
        iterations = int(tries.max())
        if iterations <= marks or batch == 1:
            break
        marks = iterations                 # rare: a run of more tries than marked, run again (the same run)
    steps, rejected = c.ints[:, kernel.STEPS].copy(), c.ints[:, kernel.REJECTED].copy()
    guard = c.guard(bound)
    t_end = c.floats[:, kernel.T_END].copy()
    failures = _failures(c, name, span)
    n_grid = 1 << GRID_LEVEL
    if batch == 1:
        # The loop of one column: a stage per try, and an evaluation after every accepted step that
        # does not end the span (the one that crossed the bound too).
        nfev = 1 + iterations * int(formula.staged) + int(steps[0]) - int(c.ints[0, kernel.LAST_END] == n_grid)
        if guard.worst is not None:
            status, message = guard.ending(system, batch)
        elif failures:
            status, message = "failed", failures[0][2]
        else:
            status, message = "success", "integration finished"
        t_stop = float(t_end[0]) if guard.worst is None else guard.worst[0]
        iterations = int(steps[0] + rejected[0])
    else:
        # The per-column loop: one stage evaluation per pass, and one after every pass in which some
        # column accepted its step, unless it was the last pass.
        nfev = 1 + iterations * int(formula.staged) + int(np.count_nonzero(accepted_at[:max(iterations - 1, 0)]))
        ending = sde._ColumnRun.ending(SimpleNamespace(guard=guard, t=t_end, failures=failures), system, batch)
        status, message, t_stop = ending
    t_out, x_out = c.recorded(int(c.ints[:, kernel.RECORDED].max()))
    solution = Solution(t_out, x_out, status, message, nfev, t_stop, int(steps.max()), int(rejected.max()), None,
                        guard.at)
    solution.steps_per_column = steps
    solution.rejected_per_column = rejected
    solution.iterations = iterations
    return solution


def _one_adaptive_column(c: _Columns, formula: _Formula, start, first_units: int, rtol: float, atol: np.ndarray,
                         bound: float, noisy: bool, accepted_at: np.ndarray, progress) -> int:
    """The adaptive run of one column in slices of tries (:func:`.slices.run_in_slices`): the progress
    bar moves and a Ctrl-C stops it between two; the values those of one call. Returns the calls made."""
    t0, span = start
    f = formula
    x, fx, g = c.X0[0].copy(), np.empty(c.n), np.empty(c.noise_index.size)
    ints, floats = c.ints[0], c.floats[0]
    call(c.model, sde_adaptive.adaptive_open, c.fns, t0, first_units, c.K[0], noisy, c.t_eval, c.out[0], ints, floats, x,
         fx, g)

    def advance(budget: int) -> float | None:
        call(c.model, sde_adaptive.adaptive_advance, c.fns, f.addresses, f.stage_c, f.end_g, t0, span, c.K[0],
             c.noise_index, noisy, c.paths[0], c.key[0], c.key[1], float(bound), float(rtol), atol, c.t_eval,
             c.eval_index, True, c.out[0], ints, floats, c.points[0], accepted_at, x, fx, g, budget)
        ended = (ints[kernel.LAST_END] >= 1 << GRID_LEVEL or ints[kernel.STOP_ITER] >= 0
                 or ints[kernel.FAIL_ITER] >= 0)
        return None if ended else float(floats[kernel.T_END])

    return slices.run_in_slices(advance, progress)


def _adaptive_batch(c: _Columns, formula: _Formula, start, first_units: int, rtol: float, atol: np.ndarray,
                    bound: float, noisy: bool, accepted_at: np.ndarray, progress) -> int:
    """The adaptive batch, every column at most a budget of tries a call (:func:`.slices.run_in_slices`,
    :func:`.slices.batch_budget`): the progress bar moves and a Ctrl-C stops it between two, even for a few
    long columns; the values those of one call. Returns the calls made."""
    t0, span = start
    f = formula
    B = c.X0.shape[0]
    XS, FS, GS = np.empty((B, c.n)), np.empty((B, c.n)), np.empty((B, c.noise_index.size))
    call(c.model, sde_adaptive.sde_adaptive_batch_open, c.fns, t0, first_units, c.X0, c.K, noisy, c.t_eval, c.out,
         c.ints, c.floats, XS, FS, GS)

    def advance(budget: int) -> float | None:
        reached = call(c.model, sde_adaptive.sde_adaptive_batch_resume, c.fns, f.addresses, f.stage_c, f.end_g, t0,
                       span, c.K, c.noise_index, noisy, c.paths, c.key[0], c.key[1], float(bound), float(rtol), atol,
                       c.t_eval, c.eval_index, False, c.out, c.ints, c.floats, c.points, accepted_at, XS, FS, GS,
                       budget)
        return float(reached) if np.isfinite(reached) else None

    return slices.run_in_slices(advance, progress, first_budget=slices.batch_budget(B))


def _failures(columns: _Columns, name: str, span: float) -> list[tuple[int, float, str]]:
    """The columns that failed, as ``_ColumnRun.failures``: in the order of the pass in which they
    failed (the step limit, checked first in a pass, before a collapse), then of column."""
    ints, floats = columns.ints, columns.floats
    cols = np.flatnonzero(ints[:, kernel.FAIL_ITER] >= 0)
    if cols.size == 0:
        return []
    kinds = ints[cols, kernel.FAIL_KIND]
    order = np.lexsort((cols, kinds != kernel.FAIL_STEP_LIMIT, ints[cols, kernel.FAIL_ITER]))
    finest = messages.grid_floor(span / 2**GRID_LEVEL * kernel.FINEST_UNITS)
    failures = []
    for col, fail in zip(cols[order].tolist(), kinds[order].tolist(), strict=True):
        t = float(floats[col, kernel.T_END])
        if fail == kernel.FAIL_STEP_LIMIT:
            text = messages.step_limit(name, t, sde.MAX_FIXED_STEPS, "blockflow.solvers.sde.MAX_FIXED_STEPS")
        else:
            text = messages.collapsed(name, t, finest)
        failures.append((col, t, text))
    return failures

