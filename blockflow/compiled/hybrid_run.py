"""The hybrid loop with compiled segments: sample hits, breakpoints and tstops on the compiled backend.

:class:`~blockflow.solvers.hybrid.HybridRun` keeps what happens *at* an
instant -- sample hits (held outputs, discrete updates), breakpoints,
``tstops``, the recording of both sides of a jump -- exactly as on the
Python backend (``HYBRID.md``); between two instants the continuous states
are integrated by one call of a compiled kernel instead of a scipy solver:
the same method and step control, a new solver at every instant (its
first step the last accepted one, cut to the segment), the blocks seen
before the jump at the segment's end (``t_limit = nextafter(t_b, -inf)``),
and the held outputs written into the places of ``k`` that the generated
code reads for them (:attr:`~blockflow.compiled.writer.ModelCode.held_slots`).

State events and restarts are not located in compiled code (such a
diagram is refused when the backend is chosen).
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import RK45

from ..solvers import ode as _ode
from ..solvers import status as messages
from ..solvers.hybrid import HybridRun, _tolerance
from ..solvers.solution import Solution
from . import CompiledModel, call

_SUCCESS, _DIVERGED, _TOO_SMALL, _LIMIT = range(4)


class CompiledHybridRun(HybridRun):
    """A :class:`~blockflow.solvers.hybrid.HybridRun` whose segments run in compiled code."""

    def __init__(self, model: CompiledModel, system, tspan, x0, **options) -> None:
        super().__init__(system, tspan, x0, **options)
        self.compiled = model
        module = model.module
        self.kernel = module.dopri5_column if self.method == "RK45" else module.dop853_column
        self.k = np.ascontiguousarray(model.k[0])
        self.atol = np.broadcast_to(np.asarray(self.options["atol"], dtype=float), (self.cont.size,)).copy()

    def _integrate(self, t: float, t_b: float) -> tuple[float, str]:
        if t_b - t <= _tolerance(t_b) or self.cont.size == 0:
            return super()._integrate(t, t_b)          # nothing to integrate: the loop's own bookkeeping
        k = self.k.copy()
        slots = self.compiled.code.held_slots
        if slots.size:
            k[slots] = self.h                           # held outputs: constants until the next hit
        first = -1.0
        if self.last_step is not None and np.isfinite(self.last_step):
            first = min(float(self.last_step), t_b - t)
        every_step = self.rec.t_eval is None
        times = np.zeros(0) if every_step else np.ascontiguousarray(self.rec.due_before(t_b, inclusive=False))
        y0 = np.ascontiguousarray(self.x[self.cont])
        ts, ys, n_rec, status, t_stop, y_stop, nfev, n_steps, h_last = call(
            self.compiled, self.kernel, t, t_b, y0, k, self.options["rtol"], self.atol, self.options["max_step"],
            first, times, every_step, self.bound, float(np.nextafter(t_b, -np.inf)), _ode.MAX_STEPS - self.steps)
        self.nfev += int(nfev)
        self.steps += int(n_steps)
        if n_steps:
            self.last_step = float(h_last)
        rows = range(1, n_rec) if every_step else range(n_rec)      # row 0 of a step record is the start
        for i in rows:
            value = self._ext(self._full(ys[i]))
            if every_step:
                self.rec.add(float(ts[i]), value)
            else:
                self.rec.take(np.array([ts[i]]), [value])
        if self.progress is not None:
            self.progress.update(float(t_stop) if status else t_b)
        self.x = self._full(y_stop)
        if status == _SUCCESS:
            return t_b, "instant"
        t_stop = float(t_stop)
        if status == _DIVERGED:
            flat = self.x.ravel()
            bad = int(np.argmax(np.where(np.isfinite(flat), np.abs(flat), np.inf)))
            self._end("diverged", messages.diverged(t_stop, self._label(bad), flat[bad], self.bound), t_stop)
        elif status == _TOO_SMALL:
            self._end("failed", messages.collapsed(self.method_name, t_stop, RK45.TOO_SMALL_STEP.rstrip(".")),
                      t_stop)
        else:
            self._end("failed", messages.solver_failed(self.method_name, t_stop, "step limit: "
                                                       + messages.ode_step_limit(_ode.MAX_STEPS)), t_stop)
        return t_stop, "end"


def solve_hybrid_compiled(model: CompiledModel, system, tspan, x0, *, method, rtol, atol, max_step, first_step,
                          t_eval, bound, tstops, progress) -> Solution:
    """:func:`blockflow.solvers.hybrid.solve_hybrid` with compiled segments (see the module docstring)."""
    from ..solvers.hybrid import solve_hybrid

    return solve_hybrid(system, tspan, x0, method=method, rtol=rtol, atol=atol, max_step=max_step,
                        first_step=first_step, t_eval=t_eval, bound=bound, tstops=tstops, progress=progress,
                        run_class=lambda *a, **o: CompiledHybridRun(model, *a, **o))
