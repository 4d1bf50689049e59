"""DOP853 hybrid runs until the driver takes its tableau: the hybrid loop with compiled segments.

The compiled hybrid driver (:mod:`.hybrid_run`) runs RK45 and RK23; a DOP853 run still takes
this loop, whose instants run in Python.

:class:`~blockflow.solvers.hybrid.HybridRun` keeps what happens *at* an
instant -- sample hits (held outputs, discrete updates), events fired,
restarts, breakpoints, ``tstops``, the recording of both sides of a jump
-- exactly as on the Python backend (the "Hybrid systems" chapter of the docs, ``docs/hybrid.md``); between two instants
the continuous states are integrated by compiled kernel calls instead of a
scipy solver: the same method and step control, a new solver at every
instant (its first step the last accepted one, cut to the segment), the
blocks seen before the jump at the segment's end (``t_limit =
nextafter(t_b, -inf)``), held outputs and modes written into the places
of ``k`` the generated code reads for them
(:attr:`~blockflow.compiled.writer.ModelCode.held_slots`, ``mode_slots``).

With events the kernel checks every accepted step's guards as the hybrid
loop does (the same points of the step, arming and directions) and stops
at the first step where one crossed; the loop then locates the crossing
on that step's dense output and fires the event, with its own code
(:meth:`~blockflow.solvers.hybrid.HybridRun._crossing`, ``_event``).
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import RK45

from ..solvers import ode as _ode
from ..solvers import status as messages
from ..solvers.hybrid import HybridRun, _tolerance
from . import CompiledModel, call
from .failures import raise_failure

_SUCCESS, _DIVERGED, _TOO_SMALL, _LIMIT, _EVENT = range(5)


class StepDense:
    """The dense output of one kernel step, as a callable of ``t`` (a float or an array of times).

    RK45: ``y_old + h Q [x, x^2, x^3, x^4]``; DOP853: scipy's nested
    polynomial in ``x`` and ``1 - x`` with coefficients ``F``.
    """

    def __init__(self, method: str, t_old: float, t_new: float, y_old: np.ndarray, coefficients: np.ndarray) -> None:
        self.method, self.t_old, self.h = method, t_old, t_new - t_old
        self.y_old, self.c = y_old.copy(), coefficients.copy()

    def __call__(self, t):
        x = (np.asarray(t, dtype=float) - self.t_old) / self.h
        if self.method == "RK45":
            powers = np.stack([x, x**2, x**3, x**4])                       # (4, ...)
            y = self.h * np.tensordot(self.c, powers, axes=(1, 0))
        else:
            y = np.zeros((self.y_old.size, *x.shape))
            for i, f in enumerate(self.c[::-1]):
                y = (y + f.reshape(-1, *([1] * x.ndim))) * (x if i % 2 == 0 else 1 - x)
        return y + self.y_old.reshape(-1, *([1] * x.ndim))


class CompiledHybridRun(HybridRun):
    """A :class:`~blockflow.solvers.hybrid.HybridRun` whose segments run in compiled code."""

    def __init__(self, model: CompiledModel, system, tspan, x0, **options) -> None:
        super().__init__(system, tspan, x0, **options)
        self.compiled = model
        module = model.module
        self.kernel = module.dopri5_column if self.method == "RK45" else module.dop853_column
        self.k = model.k[0].copy()
        self.atol = np.broadcast_to(np.asarray(self.options["atol"], dtype=float), (self.cont.size,)).copy()
        self.directions = np.array([e.direction for _, _, e in self.info.events], dtype=float)
        self.dense_shape = (self.cont.size, 4) if self.method == "RK45" else (7, self.cont.size)

    def _values(self) -> np.ndarray:
        """``k`` with the held outputs and the modes of now (constants until the next instant)."""
        k = self.k.copy()
        code = self.compiled.code
        if code.held_slots.size:
            k[code.held_slots] = self.h
        modes = code.mode_slots >= 0
        if modes.any():
            k[code.mode_slots[modes]] = self.x[modes]
        return k

    def _integrate(self, t: float, t_b: float) -> tuple[float, str]:
        if t_b - t <= _tolerance(t_b) or self.cont.size == 0:
            return super()._integrate(t, t_b)          # nothing to integrate: the loop's own bookkeeping
        self._left = np.nextafter(t_b, -np.inf)      # blocks are seen before t_b inside the segment
        armed, g_last = self._arm(t)
        armed = np.zeros(0, dtype=bool) if armed is None else np.array(armed, dtype=bool)
        g_last = np.zeros(0) if g_last is None else np.array(g_last, dtype=float)
        k = self._values()
        first = -1.0
        if self.last_step is not None and np.isfinite(self.last_step):
            first = min(float(self.last_step), t_b - t)
        while True:
            outcome = self._run_kernel(t, t_b, k, first, armed, g_last)
            if outcome is not None:
                return outcome
            t = self._t_resume                         # a guard the kernel saw cross, that the loop did not
            first = self.last_step

    def _run_kernel(self, t, t_b, k, first, armed, g_last):
        every_step = self.rec.t_eval is None
        times = np.zeros(0) if every_step else np.ascontiguousarray(self.rec.due_before(t_b, inclusive=False))
        dense_out, event_step = np.empty(self.dense_shape), np.empty(2)
        ts, ys, n_rec, status, t_stop, y_stop, nfev, n_steps, h_last = call(
            self.compiled, self.kernel, t, t_b, np.ascontiguousarray(self.x[self.cont]), k, self.options["rtol"],
            self.atol, self.options["max_step"], first, times, every_step, self.bound, self._left,
            _ode.MAX_STEPS - self.steps, self.directions, armed, g_last, dense_out, event_step)
        raise_failure(self.compiled, self.system, k)
        self.nfev += int(nfev)
        self.steps += int(n_steps)
        if n_steps:
            self.last_step = float(h_last)
        for i in range(1, n_rec) if every_step else range(n_rec):      # row 0 of a step record is the start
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
        if status == _EVENT:
            return self._on_event(float(event_step[0]), float(event_step[1]), y_stop, dense_out, t_b, armed, g_last)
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

    def _on_event(self, t_old, t_new, y_old, coefficients, t_b, armed, g_last):
        """The step where the kernel saw a guard cross: the loop's own location and firing."""
        dense = StepDense(self.method, t_old, t_new, y_old, coefficients)
        found, armed_now, g_now = self._crossing(t_old, t_new, dense, armed, g_last)
        if found is not None:
            t_star, fired = found
            return self._event(t_old, t_star, dense, fired)
        # The guards are one traced graph on both sides, but the step's dense output is evaluated twice (the
        # kernel's polynomial in numba, StepDense here), which may differ in the last bit on a touch of zero:
        # take the step as the loop would and go on from its end. (Not reached in the hybrid tests and evals;
        # the engine issue locates events in the kernel, on one dense output, and this goes.)
        y_new = dense(t_new)
        self._record_step(t_old, t_new, dense, y_new, end=t_new >= t_b)
        self.x = self._full(y_new)
        armed[:], g_last[:] = armed_now, g_now
        self._t_resume = t_new
        return None

