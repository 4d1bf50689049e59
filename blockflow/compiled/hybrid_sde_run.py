"""Hybrid SDE runs on the compiled backend: the SDE segment of the hybrid driver (:mod:`.kernels.hybrid_sde`).

An SDE diagram with sample hits, breakpoints, ``tstops`` or events runs every column (a path of a
variant) on its own steps, instants and events, in one kernel call per column (a batch in parallel),
with the semantics of the reference (:func:`blockflow.solvers.sde.solve_sde` with
:class:`~blockflow.solvers.sde_hybrid.HybridSteps`; ``docs/hybrid.md``): a run of one column is the
reference's run, and path ``k`` of an ensemble is the run of ``first_path=k`` alone. The model's tables
are those of the hybrid ODE driver (:func:`.hybrid_run.tables`); this module turns the columns' results
into the reference's :class:`~blockflow.solvers.solution.Solution` (status, message, record, events).
"""

from __future__ import annotations

import numpy as np

from ..runtime.hybrid import Hybrid, HybridModel
from ..solvers import sde
from ..solvers import status as messages
from ..solvers.brownian import GRID_LEVEL, BrownianTree
from ..solvers.hybrid import EventRecord
from ..solvers.sde_columns import DivergenceGuard
from ..solvers.sde_crossings import EVENT_RESOLUTION
from ..solvers.solution import Solution
from . import call
from .failures import raise_failure
from .hybrid_run import EVENT_ROOM, tables
from .kernels import hybrid_instants as codes
from .kernels import hybrid_sde as kernel
from .slices import run_in_slices, run_sliced

#: The endings of a column that the divergence guard made.
_GUARDED = (codes.DIVERGED, codes.NONFINITE)


def solve_hybrid_sde_compiled(model, system, tspan, x0, *, formula, name: str, adaptive: bool, level: int,
                              rtol: float, atol, t_eval, n_paths: int, seed, bound: float, noisy: bool,
                              first_path: int, tstops, progress) -> Solution:
    """A hybrid SDE run of ``system`` on the compiled driver; the arguments of
    :func:`.sde_run.solve_sde_compiled`, its method's ``formula`` (``_Formula``) and grid ``level`` resolved.

    Returns
    -------
    Solution
        As :func:`blockflow.solvers.sde.solve_sde` returns it for the run, with ``held`` and ``events``.
    """
    run = _Run(model, system, tspan, x0, (formula, name, adaptive, level), (rtol, atol, bound, noisy),
               (n_paths, seed, first_path), tstops, t_eval)
    if run.untraced and run.any_nonfinite():
        # An instant whose hook did not trace came: the reference runs it and raises the Python backend's error.
        return sde.solve_sde(system, tspan, x0, method=name, dt=None if adaptive else (tspan[1] - tspan[0]) / 2**level,
                             rtol=rtol, atol=atol, t_eval=t_eval, n_paths=n_paths, seed=seed, bound=bound,
                             noise=noisy, progress=progress, tstops=tstops, first_path=first_path)
    solution = run.solution(progress)
    if progress is not None:
        progress.update(solution.t_stop)
    return solution


class _Run:
    """The kernel's inputs for one system and span, its calls, and their results as a Solution."""

    def __init__(self, model, system, tspan, x0, method, steps, paths, tstops, t_eval) -> None:
        formula, self.name, self.adaptive, self.level = method
        rtol, atol, self.bound, noisy = steps
        n_paths, seed, first_path = paths
        self.model, self.system = model, system
        t0, t1 = float(tspan[0]), float(tspan[1])
        self.t0, self.t1, self.span = t0, t1, t1 - t0
        variants = system.param_batch or 1
        self.repeated = system.repeat_batch(n_paths)
        self.batch = variants * n_paths
        info = system.hybrid if system.hybrid is not None else Hybrid.none(system.n_states)
        self.info, self.n = info, system.n_states
        m, self.gk = tables(model, system, info, t0, t1)
        self.m = (model.kernel_fns(sde=True, events=bool(info.events)), *m[1:])
        stops = [float(s) for s in tstops]
        if info.breakpoint_leaves:
            stops.extend(HybridModel(system).breakpoints(t0, t1).tolist())
        stops = np.unique(np.asarray([s for s in stops if t0 < s < t1], dtype=float))
        if t_eval is None:
            t_eval = sde._default_t_eval(t0, t1, self.level, self.adaptive)
        self.t_eval = np.ascontiguousarray(t_eval, dtype=float)
        tree = BrownianTree(t0, t1, system.n_noise, n_paths, seed, first_path, variants=variants)
        self.paths = np.ascontiguousarray(tree.paths, dtype=np.int64)
        position = {int(i): j for j, i in enumerate(info.continuous)}
        rows = np.array([position[int(i)] for i in system.noise_index], dtype=np.int64)
        atol_full = np.broadcast_to(np.asarray(atol, dtype=float), (self.n,))
        units = sde._quantise(2**GRID_LEVEL // 1000) if self.adaptive else (1 << GRID_LEVEL) >> self.level
        resolution = max(1, int(tree.n_grid * EVENT_RESOLUTION))
        self.P = (formula.addresses, formula.stage_c, formula.end_g, self.adaptive, units, float(rtol),
                  np.ascontiguousarray(atol_full[info.continuous]), float(self.n), t0, self.span, t1, rows,
                  bool(noisy), tree.key[0], tree.key[1], float(self.bound), self.t_eval, stops, resolution)
        self.Y0, self.K0 = self._start(sde._initial_columns(x0, variants, n_paths), n_paths)
        leaves, events = self.m[3], self.m[7]
        self.untraced = bool((leaves[:, [codes.UPDATE, codes.RESTART]] == codes.UNTRACED).any()
                             or (events[:, 1] == codes.UNTRACED).any())
        self._results = None

    def _start(self, X: np.ndarray, n_paths: int) -> tuple[np.ndarray, np.ndarray]:
        """``(Y0, K0)`` per column: the continuous states, and ``k`` with the modes and the held outputs at
        the start (``HybridModel.initial_held`` of the repeated system, as the reference)."""
        h = HybridModel(self.repeated).initial_held(self.t0, X).reshape(self.info.n_held, X.shape[1])
        K = np.repeat(np.asarray(self.model.k, dtype=float), n_paths, axis=0)
        if K.shape[0] != X.shape[1]:
            K = np.repeat(K[:1], X.shape[1], axis=0)
        code = self.model.code
        discrete = np.flatnonzero(code.mode_slots >= 0)
        K[:, code.mode_slots[discrete]] = X[discrete].T
        if code.held_slots.size:
            K[:, code.held_slots] = h.T
        return np.ascontiguousarray(X[self.info.continuous].T), np.ascontiguousarray(K)

    # -- the kernel's calls ---------------------------------------------------------------------------
    def _column(self, c: int, progress=None):
        """Column ``c`` alone, in slices of tries (the progress bar moves, Ctrl-C stops it between two)."""
        state = []

        def advance(budget):
            if not state:
                state[:] = [call(self.model, kernel.hybrid_sde_start, self.P, self.m, self.Y0[c], self.K0[c],
                                 self.gk, int(self.paths[c]), budget)]
            else:
                state[:] = [call(self.model, kernel.hybrid_sde_resume, self.P, self.m, state[0], budget)]
            cnt, fl = state[0][3], state[0][4]
            return float(fl[codes.T_NOW]) if cnt[codes.STATUS] == codes.RUNNING else None

        run_in_slices(advance, progress)
        return state[0]

    def results(self, progress=None):
        """Every column's ``(R, EV, CNT, FL, SI, SF, Y, KF, D, DF, PTS)`` (see :func:`.kernels.hybrid_sde.hybrid_sde_batch`)."""
        if self._results is not None:
            return self._results
        if self.batch == 1:
            st = self._column(0, progress)
            cnt = st[3]
            found = (st[11][None], st[7][2][None, :cnt[codes.N_EV]], cnt[None], st[4][None], st[5][None],
                     st[6][None], st[0][None], st[1][None], st[9][None], st[10][None], st[22][None])
        else:
            parts = run_sliced(self.batch, lambda a, b: call(
                self.model, kernel.hybrid_sde_batch, self.P, self.m, self.Y0[a:b], self.K0[a:b], self.gk,
                self.paths[a:b], EVENT_ROOM))
            found = tuple(np.concatenate(p) for p in zip(*parts, strict=True))
        raise_failure(self.model, self.repeated, found[7])
        self._results = found
        return found

    def any_nonfinite(self) -> bool:
        return bool(np.any(self.results()[2][:, codes.STATUS] == codes.NONFINITE))

    # -- the Solution ----------------------------------------------------------------------------------
    def solution(self, progress=None) -> Solution:
        R, EV, CNT, FL, SI, SF, Y, KF, D, DF, PTS = self.results(progress)
        B, status_codes = self.batch, CNT[:, codes.STATUS]
        nan = np.flatnonzero(status_codes == codes.GUARD_NAN)
        if nan.size:                # the earliest NaN guard of any column, as the reference raises it
            c = int(nan[np.argmin(DF[nan, 0])])
            g = np.zeros((len(self.info.events), B))
            g[int(D[c, 0]), c] = np.nan
            HybridModel(self.repeated).check_guards(g, float(DF[c, 0]))
        events = []
        for c in range(B):
            count = int(CNT[c, codes.N_EV])
            evs = EV[c, :count] if count <= EV.shape[1] else self._column(c)[7][2][:count]
            events += [EventRecord(float(t), self.info.events[int(e)][1], c) for t, e in evs]
        events.sort(key=lambda r: (r.t, r.index))
        guard = self._guard(status_codes, SI, SF, PTS)
        status, message = self._ending(status_codes, FL, D, DF, guard, events)
        t_end = FL[:, codes.T_NOW]
        t_stop = float(t_end.max())
        if B == 1 and guard.worst is not None:
            t_stop = float(guard.worst[0])
        ext = R.transpose(2, 1, 0)                                  # (n_ext, n_t, B)
        count = int(SI[:, kernel.J_REC].max())
        steps, rejected = CNT[:, codes.N_STEPS].copy(), SI[:, kernel.REJECTED].copy()
        solution = Solution(self.t_eval[:count], ext[:self.n, :count], status, message, int(CNT[:, codes.NFEV].max()),
                            t_stop, int(steps.max()), int(rejected.max()),
                            None if self.adaptive else self.span / 2**self.level, guard.at,
                            held=ext[self.n:, :count], events=events)
        if self.adaptive:
            solution.steps_per_column = steps
            solution.rejected_per_column = rejected
            solution.iterations = int((steps + rejected).max())
        return solution

    def _guard(self, status_codes, SI, SF, PTS) -> DivergenceGuard:
        """The divergence guard as the reference leaves it: who stopped, when, and the first column stopped
        (by time, then column) with its step's evaluation points."""
        guard = DivergenceGuard(self.bound, self.batch)
        stopped = np.isin(status_codes, _GUARDED)
        guard.alive = ~stopped
        guard.at = np.where(stopped, SF[:, kernel.STOP_T], np.nan)
        guard.nonfinite = stopped & (SI[:, kernel.STOP_NONFINITE] == 1)
        if stopped.any():
            cols = np.flatnonzero(stopped)
            col = int(cols[np.lexsort((cols, guard.at[cols]))[0]])
            points = [(float(SF[col, kernel.POINT_T]), self._everywhere(PTS[col, 0]))]
            if np.isfinite(SF[col, kernel.PROBE_T]):
                points.append((float(SF[col, kernel.PROBE_T]), self._everywhere(PTS[col, 1])))
            guard.worst = (float(guard.at[col]), int(SI[col, kernel.STOP_ROW]), col, bool(guard.nonfinite[col]),
                           points)
        return guard

    def _everywhere(self, x: np.ndarray) -> np.ndarray:
        """One column's state as ``(n, B)`` (the guard's message checks only that column)."""
        return np.repeat(x[:, None], self.batch, axis=1)

    def _ending(self, status_codes, FL, D, DF, guard: DivergenceGuard, events) -> tuple[str, str]:
        """The run's status and message (those of the reference for one column; a batch's as the
        per-column SDE loop words them)."""
        B = self.batch
        failed = np.flatnonzero(np.isin(status_codes, (codes.TOO_SMALL, codes.STEP_LIMIT)))
        if failed.size:
            col = int(failed[np.lexsort((failed, FL[failed, codes.T_STOP]))[0]])
            t = float(FL[col, codes.T_STOP])
            if status_codes[col] == codes.STEP_LIMIT:
                text = messages.step_limit(self.name, t, sde.MAX_FIXED_STEPS, "blockflow.solvers.sde.MAX_FIXED_STEPS")
            else:
                finest = messages.grid_floor(self.span / 2**GRID_LEVEL * kernel.FINEST_UNITS)
                text = messages.collapsed(self.name, t, finest)
            if B > 1:
                n_nonfinite = int(np.sum(guard.nonfinite))
                text += (f"; in column {col} of {B}, the first of {failed.size} that failed alone"
                         + messages.stopped_columns(int(np.sum(~guard.alive)) - n_nonfinite, n_nonfinite, B))
            return "failed", text
        if guard.worst is not None:
            return guard.ending(self.repeated, B)
        zeno = np.flatnonzero(status_codes == codes.ZENO)
        if zeno.size:
            c = int(zeno[np.lexsort((zeno, FL[zeno, codes.T_STOP]))[0]])
            return "zeno", f"{zeno.size} path(s) stopped as Zeno; the first: {self._zeno_text(c, FL, D, DF)}"
        stopped = int(np.sum(np.isin(status_codes, (codes.TERMINATED, codes.ZENO))))
        if stopped == B:
            return "terminated", (f"every one of the {B} columns was stopped by a terminal event; the last at "
                                  f"t = {max(e.t for e in events):.6g}")
        if stopped:
            return "success", f"integration finished; {stopped} of {B} columns were stopped by terminal events"
        return "success", "integration finished"

    def _zeno_text(self, c: int, FL, D, DF) -> str:
        """``ZenoWatch.text`` of column ``c``."""
        t, name, value = float(FL[c, codes.T_STOP]), self.info.events[int(D[c, 0])][1], float(DF[c, 0])
        if int(D[c, 1]) == 0:
            return (f"Zeno behaviour at t = {t:.9g}: event '{name}' (column {c}) fired {codes.ZENO_SHRINKING} "
                    f"times in a row at ever shorter intervals, the last {value:.3g} s; the events "
                    "accumulate, so the run stops here (everything up to now is kept)")
        return (f"Zeno behaviour (chattering) at t = {t:.9g}: {codes.ZENO_BURST} events within {value:.3g} s, "
                f"the last '{name}' (column {c}); the run stops here (everything up to now is kept)")
