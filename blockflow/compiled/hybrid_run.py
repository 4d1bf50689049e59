"""Hybrid ODE runs on the compiled backend: the driver of :mod:`.kernels.hybrid`, one kernel call per column.

Sample hits, breakpoints, ``tstops`` and state events are processed inside
the compiled loop with the traced ``update``, ``on_event`` and
``on_restart`` (:attr:`.writer.ModelCode.instants`) and the signals they
read (:mod:`.writer_hybrid`), all called by address, exactly as
:class:`~blockflow.solvers.hybrid.HybridRun` (the reference) does them in
Python: the same order of an instant, the same steps, the same guard
points, location and Zeno rules, the same record, and the same
:class:`~blockflow.solvers.solution.Solution`. A parameter batch runs every
variant on its own steps, instants and events, in parallel (each column
equals a separate run of its variant), recorded at ``t_eval`` (default
:data:`~blockflow.solvers.ode_batch.DEFAULT_SAMPLES` times, as the smooth
batch); a column that diverges, fails, ends on a terminal event or as Zeno
stops alone and reads NaN from then on.

Here the model's structure becomes the driver's tables (:func:`tables`)
and its results a Solution (:func:`_one`, :func:`_batch`).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.integrate import RK45

from ..errors import ParameterError
from ..runtime.hybrid import Hybrid, HybridModel
from ..solvers import ode as _ode
from ..solvers import ode_batch as _columns
from ..solvers import status as messages
from ..solvers.hybrid import _TWINS, EventRecord, SampleClock
from ..solvers.solution import Solution
from . import CompiledModel, call, slices
from .failures import raise_failure
from .kernels import hybrid_instants as codes
from .slices import run_in_slices
from .writer import NotCompilable, where
from .writer_hybrid import instant_leaves, reported_at_run

#: The methods the driver steps, from their tables (:func:`.kernels.rk.rk_tables`).
DRIVER_METHODS = ("RK45", "RK23", "DOP853")
#: Events of a batch column copied into the results' buffer; a column with more has them read from its state.
EVENT_ROOM = 256


@njit(cache=True)
def _buffers(bufs):
    """The kernel's three record buffers (times, rows, events) out of its :class:`~.kernels.hybrid_record.Record`,
    in one cached call (indexing it from Python would call into compiled code three times)."""
    return bufs[0], bufs[1], bufs[2]


def _address(model: CompiledModel, system, leaf: int, key: tuple) -> int:
    fname = model.code.instants.get(key)
    if fname is None and reported_at_run(system._traces()[leaf].failures.get(key[0])):
        return codes.UNTRACED          # the run stops at its first call and the reference raises its error
    if fname is None:
        path, block = system.leaves[leaf]
        raise NotCompilable(f"backend='numba': {where(path, block)}: {key[0]} does not trace, and the compiled "
                            "hybrid driver runs the traced instants; make it follow the batch rule, or run "
                            "backend='python'", block=path)
    return model.address(fname)


def tables(model: CompiledModel, system, info: Hybrid, t0: float, t1: float) -> tuple[tuple, np.ndarray]:
    """The driver's model tables ``m`` (see :mod:`.kernels.hybrid`) and the rates' first counters."""
    code = model.code
    xmap = np.where(code.mode_slots >= 0, -(code.mode_slots + 1), 0).astype(np.int64)
    xmap[info.continuous] = np.arange(info.continuous.size)
    rows = {leaf: r for r, leaf in enumerate(instant_leaves(system))}
    sampled_leaves = {leaf for leaf, _ in info.sampled}
    leaves = np.zeros((max(len(rows), 1), 9), dtype=np.int64)
    for leaf, r in rows.items():
        path, block = system.leaves[leaf]
        held = list(info.held.get(leaf, {}).values())
        update = restart = live = 0
        if leaf in sampled_leaves:
            live = model.address(f"live_{leaf}")
            if block.n_states:
                update = _address(model, system, leaf, ("update", leaf))
        if leaf in info.restarts:
            restart = _address(model, system, leaf, ("on_restart", leaf))
        leaves[r] = (system.layout.blocks[path].start, block.n_states, sum(p.width for p in block.inputs.values()),
                     model.address(f"inputs_{leaf}"), update, restart, live, held[0].start if held else 0,
                     sum(s.stop - s.start for s in held))
    events = np.zeros((len(info.events), 3), dtype=np.int64)
    for e, (leaf, _, event) in enumerate(info.events):
        events[e] = (rows[leaf], _address(model, system, leaf, ("on_event", leaf, event.name)), event.terminal)
    clock = SampleClock(info.sampled, t0, t1, [path for path, _ in system.leaves])
    group_of = {leaf: g for g, (_, _, _, members) in enumerate(clock.groups) for leaf in members}
    # fns as the RK kernels read them: rhs, drift_diffusion (unused: 0), guards (0 without events); a cfunc
    # not asked for is not compiled.
    fns = np.array([model.address("rhs"), 0, model.address("guards") if info.events else 0], dtype=np.int64)
    m = (fns, xmap, np.ascontiguousarray(code.held_slots, dtype=np.int64), leaves,
         np.array([rows[leaf] for leaf in info.restarts], dtype=np.int64),
         np.array([rows[leaf] for leaf, _ in info.sampled], dtype=np.int64),
         np.array([group_of[leaf] for leaf, _ in info.sampled], dtype=np.int64), events,
         np.array([e.direction for _, _, e in info.events], dtype=float),
         np.array([g[0] for g in clock.groups], dtype=float), np.array([g[1] for g in clock.groups], dtype=float),
         np.ascontiguousarray(code.guard_states, dtype=np.int64))
    return m, np.array([g[2] for g in clock.groups], dtype=np.int64)


def _start(model: CompiledModel, system, info: Hybrid, t0: float, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(Y0, K0)`` per column: the continuous states and ``k`` with the discrete states and the held
    outputs at the start (``HybridModel.initial_held``, as the reference)."""
    batch = system.param_batch
    x = np.asarray(x0, dtype=float)
    if batch and x.ndim == 1:
        x = np.repeat(x[:, None], batch, axis=1)
    X = x.reshape(system.n_states, -1)                                  # (n, B or 1)
    h = HybridModel(system).initial_held(t0, x).reshape(info.n_held, X.shape[1])
    K = np.array(model.k, dtype=float)
    if K.shape[0] != X.shape[1]:
        K = np.repeat(K[:1], X.shape[1], axis=0)
    code = model.code
    discrete = np.flatnonzero(code.mode_slots >= 0)
    K[:, code.mode_slots[discrete]] = X[discrete].T
    if code.held_slots.size:
        K[:, code.held_slots] = h.T
    return np.ascontiguousarray(X[info.continuous].T), np.ascontiguousarray(K)


def solve_hybrid_compiled(model: CompiledModel, system, tspan, x0, *, method, rtol, atol, max_step, first_step,
                          t_eval, bound, tstops, progress) -> Solution:
    """:func:`blockflow.solvers.hybrid.solve_hybrid` in compiled code (see the module docstring)."""
    from .kernels.rk import rk_tables

    name = _TWINS.get(method, method)
    if name not in DRIVER_METHODS:
        raise ParameterError(f"simulate: method {method!r} has no compiled hybrid driver (it steps "
                             f"{list(DRIVER_METHODS)})", name="method", value=method)
    t0, t1 = float(tspan[0]), float(tspan[1])
    _ode._check_steps(first_step, max_step, tspan)
    _ode._check_rtol(name, rtol)
    _ode.check_start(np.asarray(x0, dtype=float), bound)
    info = system.hybrid if system.hybrid is not None else Hybrid.none(system.n_states)
    m, gk = tables(model, system, info, t0, t1)
    model_numpy = HybridModel(system)
    stops = [*tstops, *model_numpy.breakpoints(t0, t1)]
    stops = np.unique(np.asarray([s for s in stops if t0 < s < t1] + [t1], dtype=float))
    Y0, K0 = _start(model, system, info, t0, x0)
    atol_arr = np.asarray(atol, dtype=float)
    # A copy, always: for one continuous state the broadcast view is already contiguous, and a read-only
    # array would make numba compile a second version of every hybrid kernel.
    atol_vec = np.broadcast_to(atol_arr if atol_arr.ndim == 0 else atol_arr[info.continuous],
                               (info.continuous.size,)).copy()
    run = _Run(model, system, info, m, rk_tables(name), (t0, t1), stops, gk, float(rtol), atol_vec, float(max_step),
               -1.0 if first_step is None else float(first_step), float(bound), method)
    result = run.batch(Y0, K0, t_eval, progress) if system.param_batch else run.one(Y0[0], K0[0], t_eval, progress)
    if result.status == "failed" and _untraced(m):
        # An instant whose hook did not trace came: the reference runs it and raises the Python backend's error.
        from ..solvers.hybrid import solve_hybrid

        return solve_hybrid(system, tspan, x0, method=method, rtol=rtol, atol=atol, max_step=max_step,
                            first_step=first_step, t_eval=t_eval, bound=bound, tstops=tstops, progress=progress)
    if progress is not None:
        progress.update(result.t_stop)
    return result


def _untraced(m) -> bool:
    """Whether some instant's hook did not trace (its address is :data:`~.kernels.hybrid_instants.UNTRACED`)."""
    leaves, events = m[3], m[7]
    return bool((leaves[:, [codes.UPDATE, codes.RESTART]] == codes.UNTRACED).any()
                or (events[:, 1] == codes.UNTRACED).any())


class _Run:
    """The driver's calls for one system and span, and their results as a Solution."""

    def __init__(self, model, system, info, m, tab, span, stops, gk, rtol, atol, max_step, first_step, bound,
                 method) -> None:
        self.model, self.system, self.info, self.m, self.tab = model, system, info, m, tab
        self.t0, self.t1 = span
        self.stops, self.gk, self.rtol, self.atol = stops, gk, rtol, atol
        self.max_step, self.first_step, self.bound, self.method = max_step, first_step, bound, method
        self.n = system.n_states

    def _column(self, y0, k0, times, record_steps, batch, progress=None):
        """One column's run, in slices of time (:func:`.slices.run_in_slices`: the progress bar moves and
        Ctrl-C stops it between two; the result is the same as in one call)."""
        from .kernels.hybrid import hybrid_resume, hybrid_start

        state = []

        def advance(budget):
            if not state:
                state[:] = [call(self.model, hybrid_start, self.m, self.tab, self.t0, self.t1, y0, k0, self.rtol,
                                 self.atol, self.max_step, self.first_step, times, record_steps, self.bound,
                                 _ode.MAX_STEPS, self.stops, self.gk, batch, budget)]
            else:
                state[:] = [call(self.model, hybrid_resume, self.m, self.tab, self.t1, self.rtol, self.atol,
                                 self.max_step, times, record_steps, self.bound, _ode.MAX_STEPS, self.stops, batch,
                                 state[0], budget)]
            cnt, fl = state[0][3], state[0][4]
            return float(fl[codes.T_NOW]) if cnt[codes.STATUS] == codes.RUNNING else None

        run_in_slices(advance, progress)
        # hybrid_result's results, read here: a kernel call would spend ~0.2 ms typing the state.
        y, k, gk, cnt, fl, detail, detail_f, bufs = state[0][:8]
        ts, rows, evs = _buffers(bufs)
        r, ne = cnt[codes.N_REC], cnt[codes.N_EV]
        raise_failure(self.model, self.system, k)
        return ts[:r, 0].copy(), rows[:r].copy(), evs[:ne].copy(), cnt, fl, y, k, detail, detail_f

    def _x(self, y, k) -> np.ndarray:
        """The whole state from the continuous part ``y`` and the values ``k``."""
        x = np.empty(self.n)
        x[self.info.continuous] = y
        discrete = np.flatnonzero(self.model.code.mode_slots >= 0)
        x[discrete] = k[self.model.code.mode_slots[discrete]]
        return x

    def one(self, y0, k0, t_eval, progress=None) -> Solution:
        times = np.zeros(0) if t_eval is None else np.ascontiguousarray(t_eval, dtype=float)
        ts, rows, evs, cnt, fl, y, k, detail, detail_f = self._column(y0, k0, times, t_eval is None, False,
                                                                       progress)
        status, message = self._ending(int(cnt[codes.STATUS]), float(fl[codes.T_STOP]), self._x(y, k), detail,
                                       detail_f, None)
        names = [name for _, name, _ in self.info.events]
        # From Python floats: unpacking the rows of the array would cost ~1 us an event (a third of a ball's run).
        events = [EventRecord(t, names[int(e)], None) for t, e in evs.tolist()]
        ext = rows.T
        return Solution(ts, ext[:self.n], status, message, int(cnt[codes.NFEV]), float(fl[codes.T_STOP]),
                        n_steps=int(cnt[codes.N_STEPS]), held=ext[self.n:], events=events)

    def _ending(self, code: int, t: float, x: np.ndarray, detail, detail_f, column) -> tuple[str, str]:
        """The status and message of a column's ending (those of ``HybridRun``); a NaN guard raises."""
        if code == codes.SUCCESS:
            return "success", "integration finished"
        names = [name for _, name, _ in self.info.events]
        label = _ode._label_of(self.system, 0)
        where_ = "" if column is None else f" (column {column})"
        if code == codes.GUARD_NAN:
            g = np.zeros(len(names))
            g[int(detail[0])] = np.nan
            HybridModel(self.system).check_guards(g, float(detail_f[0]))      # raises its BlockEvaluationError
        if code in (codes.DIVERGED, codes.INSTANT_DIVERGED):
            bad = int(np.argmax(np.where(np.isfinite(x), np.abs(x), np.inf)))
            return "diverged", messages.diverged(t, label(bad), x[bad], self.bound)
        if code in (codes.NONFINITE, codes.INSTANT_NONFINITE):
            return "failed", messages.nonfinite(t, None)
        if code == codes.TOO_SMALL:
            return "failed", messages.collapsed(self.method, t, RK45.TOO_SMALL_STEP.rstrip("."))
        if code == codes.STEP_LIMIT:
            return "failed", messages.solver_failed(self.method, t, "step limit: "
                                                    + messages.ode_step_limit(_ode.MAX_STEPS))
        if code == codes.INSTANT_LIMIT:
            return "failed", f"more than {codes.MAX_INSTANTS:,} sample hits, breakpoints and events"
        if code == codes.TERMINATED:
            return "terminated", f"terminated at t = {t:.6g} by event '{names[int(detail[2])]}'"
        name = names[int(detail[0])]
        if int(detail[1]) == 0:
            return "zeno", (f"Zeno behaviour at t = {t:.9g}: event '{name}'{where_} fired {codes.ZENO_SHRINKING} "
                            f"times in a row at ever shorter intervals, the last {detail_f[0]:.3g} s; the events "
                            "accumulate, so the run stops here (everything up to now is kept)")
        return "zeno", (f"Zeno behaviour (chattering) at t = {t:.9g}: {codes.ZENO_BURST} events within "
                        f"{detail_f[0]:.3g} s, the last '{name}'{where_}; the run stops here (everything up to now "
                        "is kept)")

    def _batch_states(self, Y0, K0, times, progress):
        """Every column's ended run (:mod:`.kernels.hybrid_batch`), in slices of time (:func:`.slices.batch_budget`:
        the progress bar moves and Ctrl-C stops the run between two; the result is the same as in one call)."""
        from .kernels.hybrid_batch import hybrid_batch_resume, hybrid_batch_start

        state = []

        def advance(budget):
            if not state:
                states, reached = call(self.model, hybrid_batch_start, self.m, self.tab, self.t0, self.t1, Y0, K0,
                                       self.rtol, self.atol, self.max_step, self.first_step, times, self.bound,
                                       _ode.MAX_STEPS, self.stops, self.gk, budget)
                state[:] = [states]
            else:
                reached = call(self.model, hybrid_batch_resume, self.m, self.tab, self.t1, self.rtol, self.atol,
                               self.max_step, times, self.bound, _ode.MAX_STEPS, self.stops, state[0], budget)
            return float(reached) if np.isfinite(reached) else None

        run_in_slices(advance, progress, first_budget=slices.batch_budget(Y0.shape[0]))
        return state[0]

    def batch(self, Y0, K0, t_eval, progress=None) -> Solution:
        from .kernels.hybrid_batch import column_events, hybrid_batch_result

        B = Y0.shape[0]
        times = np.linspace(self.t0, self.t1, _columns.DEFAULT_SAMPLES) if t_eval is None else np.ascontiguousarray(
            t_eval, dtype=float)
        states = self._batch_states(Y0, K0, times, progress)
        R, EV, CNT, FL, Y, KF, D, DF = call(self.model, hybrid_batch_result, states, times.size, EVENT_ROOM)
        raise_failure(self.model, self.system, KF)
        nan = np.flatnonzero(CNT[:, codes.STATUS] == codes.GUARD_NAN)
        if nan.size:                    # the earliest NaN guard of any column, as the reference raises it
            c = int(nan[np.argmin(DF[nan, 0])])
            g = np.zeros((len(self.info.events), B))
            g[int(D[c, 0]), c] = np.nan
            HybridModel(self.system).check_guards(g, float(DF[c, 0]))
        events = []
        for c in range(B):
            count = int(CNT[c, codes.N_EV])
            evs = EV[c, :count] if count <= EVENT_ROOM else call(self.model, column_events, states, c)
            events += [EventRecord(float(t), self.info.events[int(e)][1], c) for t, e in evs]
        events.sort(key=lambda r: (r.t, r.index))
        endings = [self._ending(int(CNT[c, codes.STATUS]), float(FL[c, codes.T_STOP]), self._x(Y[c], KF[c]), D[c],
                                DF[c], c) for c in range(B)]
        status, message, t_stop, diverged_at = self._batch_status(CNT[:, codes.STATUS], FL[:, codes.T_STOP],
                                                                  endings, Y, KF)
        ext = R.transpose(2, 1, 0)                          # (n_ext, n_t, B)
        if t_stop < self.t1:            # every column stopped early: the run ends at the last stop, as the reference's
            kept = times <= t_stop
            times, ext = times[kept], ext[:, kept]
        return Solution(times, ext[:self.n], status, message, int(CNT[:, codes.NFEV].max()), t_stop,
                        n_steps=int(CNT[:, codes.N_STEPS].max()), held=ext[self.n:], events=events,
                        diverged_at=diverged_at)

    def _batch_status(self, code, t_stop, endings, Y, KF):
        """A batch's status (``HybridRun._batch_ending``, ``_broken_status``) from its columns' endings."""
        B = code.size
        broken = np.isin(code, (codes.DIVERGED, codes.INSTANT_DIVERGED, codes.NONFINITE, codes.INSTANT_NONFINITE))
        failed_run = np.isin(code, (codes.TOO_SMALL, codes.STEP_LIMIT, codes.INSTANT_LIMIT))
        diverged_at = np.where(broken, t_stop, np.nan)
        stopped = code != codes.SUCCESS
        t_end = float(self.t1) if (~stopped).any() else float(np.max(t_stop))
        if failed_run.any():
            c = int(np.flatnonzero(failed_run)[0])
            return "failed", f"variant {c}: {endings[c][1]}", t_end, diverged_at
        if broken.any():
            failed = [(t_stop[c], c) for c in np.flatnonzero(np.isin(code, (codes.NONFINITE,
                                                                           codes.INSTANT_NONFINITE)))]
            diverged = [(t_stop[c], c) for c in np.flatnonzero(np.isin(code, (codes.DIVERGED,
                                                                             codes.INSTANT_DIVERGED)))]
            also = _columns.stopped_variants(len(diverged), len(failed), B, self.t1)
            if failed:
                t, c = min(failed)
                return "failed", f"variant {c}: " + messages.nonfinite(t, None) + also, t_end, diverged_at
            t, c = min(diverged)
            x = self._x(Y[c], KF[c])
            row = int(np.argmax(np.abs(x)))
            label = _ode._label_of(self.system, B)(row * B + c)
            return "diverged", messages.diverged(t, label, x[row], self.bound) + also, t_end, diverged_at
        zeno = np.flatnonzero(code == codes.ZENO)
        if zeno.size:
            return "zeno", (f"{zeno.size} column(s) stopped as Zeno {zeno.tolist()}; the first: "
                            f"{endings[int(zeno[0])][1]}"), t_end, diverged_at
        terminated = np.flatnonzero(code == codes.TERMINATED)
        if terminated.size == B:
            names = sorted({endings[c][1].split("'")[1] for c in terminated})
            return "terminated", (f"every column stopped by events ({', '.join(names)}); the last at "
                                  f"t = {float(np.max(t_stop)):.6g}"), t_end, diverged_at
        if terminated.size:
            return "success", (f"integration finished; columns {terminated.tolist()} were stopped by terminal "
                               "events"), t_end, diverged_at
        return "success", "integration finished", t_end, diverged_at
