"""The compiled ODE run: the one explicit Runge–Kutta loop (:mod:`.kernels.ode`, any method of
:data:`~blockflow.solvers.rk_methods.RK_METHODS`) behind the same
:class:`~blockflow.solvers.solution.Solution` as the Python path.

One run is one kernel call, or several in slices of time for a long one
(:func:`.slices.run_in_slices`: the progress bar moves and Ctrl-C stops it
between two, the result the same). A run with sample hits, events,
breakpoints or ``tstops`` is the hybrid driver's (:mod:`.hybrid_run`),
which :mod:`blockflow.run.dispatch` chooses. A parameter
batch runs every variant on its own steps in parallel, recorded at
``t_eval`` (default: :data:`~blockflow.solvers.ode_batch.DEFAULT_SAMPLES`
times), as :func:`~blockflow.solvers.ode_batch.solve_batch` does; the
status and message come from the same functions as there.
"""

from __future__ import annotations

import numpy as np

from ..runtime.backend import BackendError
from ..solvers import ode as _ode
from ..solvers import ode_batch as _columns
from ..solvers.hybrid import needs_hybrid_loop
from ..solvers.solution import Solution
from . import CompiledModel, call, slices
from .failures import raise_failure
from .kernels import ode as kernels
from .kernels.rk import rk_tables
from .slices import run_in_slices

#: The kernels' codes as :mod:`~blockflow.solvers.status` endings.
_ENDINGS = (_columns.SUCCESS, _columns.DIVERGED, _columns.COLLAPSED, _columns.LIMIT)
_END_WORDS = ("success", "diverged", "failed", "limit")


def solve_ode_compiled(model: CompiledModel, system, tspan, x0, *, method="RK45", rtol=1e-6, atol=1e-9,
                       max_step=np.inf, first_step=None, t_eval=None, bound=1e6, progress=None) -> Solution:
    """Integrate ``system`` with the compiled explicit ``method`` ("RK23", "RK45" or "DOP853").

    The same arguments and result as :func:`blockflow.solvers.ode.solve_ode`, computed by the compiled
    kernels, for a smooth system (a hybrid one, or a run with ``tstops``, is the hybrid driver's:
    :func:`.hybrid_run.solve_hybrid_compiled`; :mod:`blockflow.run.dispatch` chooses).

    Raises
    ------
    BackendError
        A system that needs the hybrid loop.
    """
    t0, t1 = float(tspan[0]), float(tspan[1])
    _ode._check_steps(first_step, max_step, tspan)
    _ode._check_rtol(method, rtol)
    x0 = np.asarray(x0, dtype=float)
    _ode.check_start(x0, bound)
    n = system.n_states
    atol_vec = np.broadcast_to(np.asarray(atol, dtype=float), (n,)).copy()
    if needs_hybrid_loop(system, t0, t1, ()):
        # simulate()'s dispatch table sends these to the hybrid driver; a direct call is a mistake.
        raise BackendError("solve_ode_compiled runs smooth systems only; this one has sample hits, breakpoints "
                           "or events: call blockflow.compiled.hybrid_run.solve_hybrid_compiled (simulate() "
                           "chooses it by itself)")
    if system.param_batch:
        return _batch(model, system, (t0, t1), x0, method, rtol, atol_vec, max_step, first_step, t_eval, bound,
                      progress)
    tab = rk_tables(method)
    k = model.k[0].copy()                    # a failure of a user's function is written in it
    h0 = -1.0 if first_step is None else float(first_step)
    times = np.zeros(0) if t_eval is None else np.asarray(t_eval, dtype=float)
    fns = model.kernel_fns()
    state = []

    def advance(budget):            # one slice of the run (Ctrl-C and the progress bar between two)
        if not state:
            state[:] = call(model, kernels.ode_start, fns, tab, t0, t1, x0, k, rtol, atol_vec, max_step, h0, times,
                            t_eval is None, bound, np.inf, _ode.MAX_STEPS, budget)
        else:
            state[:] = call(model, kernels.ode_resume, fns, tab, t1, k, rtol, atol_vec, max_step, times,
                            t_eval is None, bound, np.inf, _ode.MAX_STEPS, *state, budget)
        fl, cnt = state[3], state[4]
        return float(fl[kernels.T_NOW]) if cnt[kernels.STATUS] == kernels.PAUSED else None

    run_in_slices(advance, progress)
    raise_failure(model, system, k)
    if progress is not None:
        progress.update(t1)
    ts, ys, yf, fl, cnt = state
    out = (ts, ys, cnt[kernels.N_REC], cnt[kernels.STATUS], fl[kernels.T_STOP], yf[2], cnt[kernels.NFEV],
           cnt[kernels.N_STEPS], fl[kernels.H_LAST])
    return _solution(system, out, method, t1, rtol, atol, bound)


def _solution(system, out, method, t1, rtol, atol, bound) -> Solution:
    """The Solution of one column kernel's ``out`` (status and message as :func:`.solvers.ode._ending`)."""
    ts, ys, n_rec, status, t_stop, x_stop, nfev, n_steps, _ = out
    end = _ode._End(_END_WORDS[status], "step size too small" if status == 2 else "", float(t_stop), x_stop)

    def rhs(t, y):        # the reference rhs, built only where a failure is replayed (most runs succeed)
        return system.backend(batched=False).rhs(t, y)

    words, message = _ode._ending(system, end, method, rhs, lambda y: y, t1, rtol, atol, bound,
                                  _ode._label_of(system, 0))
    return Solution(ts[:n_rec].copy(), ys[:n_rec].T.copy(), words, message, int(nfev),
                    float(t_stop) if status else t1, n_steps=int(n_steps))


def _batch(model, system, tspan, x0, method, rtol, atol, max_step, first_step, t_eval, bound, progress) -> Solution:
    """Every variant on its own steps, in parallel, in slices of time (:func:`.kernels.ode.ode_batch_start`,
    ``ode_batch_resume``: the progress bar moves and Ctrl-C stops the run between two; the result is that of
    one call)."""
    t0, t1 = tspan
    n, batch = system.n_states, system.param_batch
    X0 = np.ascontiguousarray(np.repeat(x0[None], batch, axis=0) if x0.ndim == 1 else x0.reshape(n, batch).T)
    times = np.linspace(t0, t1, _columns.DEFAULT_SAMPLES) if t_eval is None else np.asarray(t_eval, dtype=float)
    K = model.k.copy()
    h0 = -1.0 if first_step is None else float(first_step)
    fns, tab = model.kernel_fns(), rk_tables(method)

    state = []

    def advance(budget):            # every column for one slice (Ctrl-C and the progress bar between two)
        if not state:
            state[:] = call(model, kernels.ode_batch_start, fns, tab, t0, t1, X0, K, rtol, atol, max_step, h0, times,
                            bound, np.inf, _ode.MAX_STEPS, budget)
        else:
            state[:] = call(model, kernels.ode_batch_resume, fns, tab, t1, K, rtol, atol, max_step, times, bound,
                            np.inf, _ode.MAX_STEPS, *state, budget)
        fl, cnt = state[3], state[4]
        paused = cnt[:, kernels.STATUS] == kernels.PAUSED
        return float(fl[paused, kernels.T_NOW].min()) if paused.any() else None

    run_in_slices(advance, progress, first_budget=slices.batch_budget(batch))
    _, YS, YF, FL, CNT = state
    status, t_stop, X_stop = CNT[:, kernels.STATUS], FL[:, kernels.T_STOP], YF[:, 2]
    nfev, n_steps = CNT[:, kernels.NFEV], CNT[:, kernels.N_STEPS]
    raise_failure(model, system, K)
    if progress is not None:
        progress.update(t1)
    ended = np.asarray(_ENDINGS)[status]
    # nfev: the most evaluations of any column, as the Python batch counts calls of its batched rhs.
    run = _columns.ColumnRun(times, YS.transpose(2, 1, 0), ended, np.where(status == 0, t1, t_stop), X_stop.T,
                             n_steps, np.zeros(batch, dtype=int), int(nfev.max()))

    def rhs(t, x):        # the reference batched rhs, built only where a failed column is replayed
        return system.backend(batched=True).rhs(t, x)

    words, message = _columns._batch_ending(system, run, method, rhs, t1, rtol, float(atol[0]), bound, True,
                                            _ode.MAX_STEPS)
    stopped = ended != _columns.SUCCESS
    t_end = t1 if (~stopped).any() else float(np.max(run.t_stop))
    return Solution(times, run.x, words, message, run.nfev, t_end, n_steps=int(n_steps.max()),
                    diverged_at=np.where(stopped, run.t_stop, np.nan))
