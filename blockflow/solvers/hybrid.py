"""The hybrid ODE loop: sample hits, time events and state events (see ``docs/hybrid.md``).

The continuous states are integrated in *segments* by scipy's solvers; a
segment ends at the next sample hit, breakpoint, ``tstops`` time or the end
of the span, where the solver lands exactly, and a new solver starts after
whatever jumped there (RK methods cache their last derivative and BDF a
history: both are stale after a jump). Inside a segment discrete states
(modes) and held outputs are constants, and blocks are evaluated at
``t < t_b`` only (at ``nextafter(t_b, -inf)`` for ``t_b`` itself), so a
source that jumps at ``t_b`` is seen before its jump.

The order of one instant ``t`` (the start, a hit, a breakpoint, an event):

1. the events located at ``t`` (``on_event``, all from the signals before them): a crossing
   located inside a step, or a guard that reaches zero at the hit, breakpoint or tstop ``t``
   itself (compared between ``nextafter(t, -inf)`` and ``t``, see :meth:`HybridRun._fired_at`);
2. ``on_restart`` of every block that has one, in the graph's order;
3. the sample hits due at ``t``, every rate at once: outputs ``y[k]``
   (held from now on), then updates ``x[k+1]``;
4. ``on_restart`` again, for what the hits changed.

Hit times are ``offset + k * period`` from the integer ``k``; hits of
several rates closer than a few rounding units are one instant.

After every accepted step the guards are evaluated at the step's end and
at interior points of its dense output; in the first sub-interval where
some guard crossed zero (in its direction), each crossing is located on the
dense output by bracketing (Illinois steps, bisection as the fallback) to a
few rounding units, the earliest one cuts the step, and the loop restarts
there, just past the crossing. A guard exactly zero at the start of a
segment is not armed until it has left zero. Accumulating events end the
run with status ``"zeno"`` (see :data:`ZENO_SHRINKING`, :data:`ZENO_BURST`);
a terminal event ends it with status ``"terminated"`` -- or, in a
parameter batch, freezes only its column, which reads NaN from then on. So
does, in a batch, a column that reaches the divergence bound (at its own
crossing, ``diverged_at``) or turns non-finite, as on the smooth path. A
guard that is NaN (it would never fire) is a ``BlockEvaluationError``.

Recorded samples are right-continuous at jumps: a time of ``t_eval`` that
falls on an instant gets the values just after it. Without ``t_eval``
every step is recorded, and an instant where something jumped twice: just
before and just after (``res.signal`` computes the first at ``nextafter(t,
-inf)``, so that sources are on the same side as the states, modes and held
outputs recorded there).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import BDF, DOP853, LSODA, RK23, RK45, Radau

from ..errors import BlockflowError, ParameterError
from ..runtime.hybrid import HybridModel
from . import ode as _ode
from . import status as messages
from .hybrid_columns import ColumnEndings
from .hybrid_crossings import CrossingSearch
from .instants import (  # noqa: F401  (re-exported: the shared semantics' old home)
    GUARD_FRACTIONS,
    MAX_INSTANTS,
    ZENO_BURST,
    ZENO_FRACTION,
    ZENO_SHRINKING,
    ZENO_WINDOW,
    EventRecord,
    SampleClock,
    ZenoWatch,
    crossed,
    needs_hybrid_loop,
)
from .instants import tolerance as _tolerance
from .jacobians import jacobian_options
from .ode import _check_rtol, _check_steps
from .solution import Solution

_SOLVERS = {"RK45": RK45, "RK23": RK23, "DOP853": DOP853, "LSODA": LSODA, "BDF": BDF, "Radau": Radau}
#: The compiled DOPRI codes run as their Python twins inside the hybrid loop (same method and
#: step control; scipy's ``ode`` codes offer no dense output to locate events on).
_TWINS = {"dopri5": "RK45", "dop853": "DOP853"}


@dataclass
class _Recorder:
    """Samples of ``[x; h]`` (rows) at recorded times."""

    t_eval: np.ndarray | None
    ts: list = field(default_factory=list)
    cols: list = field(default_factory=list)
    j: int = 0

    def add(self, t: float, ext: np.ndarray) -> None:
        self.ts.append(t)
        self.cols.append(ext.copy())

    def due_before(self, t: float, inclusive: bool) -> np.ndarray:
        """The requested times not recorded yet up to ``t``."""
        te, j = self.t_eval, self.j
        k = j
        while k < te.size and (te[k] < t or (inclusive and te[k] <= t)):
            k += 1
        return te[j:k]

    def take(self, times: np.ndarray, values) -> None:
        for tt, v in zip(times, values, strict=True):
            self.add(float(tt), v)
        self.j += len(times)


#: Without continuous states, guards that move with time (a source into a Saturation) are
#: checked on steps of 1/STILL_STEPS of the span (or max_step), with the points of GUARD_FRACTIONS.
STILL_STEPS = 1000


class _Still:
    """The "solver" of a segment without continuous states: steps in time only."""

    def __init__(self, t: float, t_bound: float, step: float) -> None:
        self.t, self.t_bound, self.h = t, t_bound, step
        self.y = np.zeros(0)
        self.status = "running"
        self.nfev = 0

    def step(self) -> None:
        self.t = min(self.t + self.h, self.t_bound)
        if self.t >= self.t_bound:
            self.status = "finished"

    def dense_output(self):
        return lambda t: np.zeros((0, *np.shape(t)))


class HybridRun(CrossingSearch, ColumnEndings):
    """One hybrid ODE run (see the module docstring)."""

    def __init__(self, system, tspan, x0, *, method, rtol, atol, max_step, first_step, t_eval, bound,
                 tstops, progress) -> None:
        self.system = system
        self.t0, self.t1 = tspan
        self.method = _TWINS.get(method, method)
        self.method_name = method
        self.options = {"rtol": rtol, "atol": atol, "max_step": max_step}
        self.bound = bound
        self.progress = progress
        self.model = HybridModel(system)
        self.info = self.model.info            # an empty structure when only tstops stop the run
        self.batch = system.param_batch
        x = np.asarray(x0, dtype=float)
        if self.batch:
            x = np.repeat(x[:, None], self.batch, axis=1) if x.ndim == 1 else x.copy()
        self.x = x.copy()
        self.cont = self.info.continuous
        self.h = self.model.initial_held(self.t0, self.x)
        self.alive = np.ones(self.batch, dtype=bool) if self.batch else None
        self.stopped_at = np.full(self.batch, np.nan) if self.batch else None
        self.broken: list[tuple[int, float, str]] = []     # batch columns stopped alone: (column, t, "diverged"/"failed")
        self.events: list[EventRecord] = []
        self.zeno: list[tuple[int, str]] = []          # batch columns stopped as Zeno, with why
        self.watch = ZenoWatch(self.t1 - self.t0)
        self.clock = SampleClock(self.info.sampled, self.t0, self.t1,
                                 [path for path, _ in system.leaves])
        stops = [*tstops, *self.model.breakpoints(self.t0, self.t1)]
        stops = np.unique(np.asarray([s for s in stops if self.t0 < s < self.t1] + [self.t1], dtype=float))
        self.stops = stops
        self.rec = _Recorder(t_eval)
        self._tiled: dict[int, HybridModel] = {}
        self._label = _ode._label_of(system, self.batch)
        self.nfev = self.steps = self.instants = 0
        self.last_step = first_step
        self.status, self.message, self.t_stop = "success", "integration finished", self.t1
        # Held outputs need the hybrid evaluation; modes alone (discrete states changed by events)
        # do not: the fastest backend that serves the system evaluates the right-hand side then.
        self._rhs = None if self.info.sampled else (
            system.backend(batched=bool(self.batch)).rhs)

    # -- evaluation of the continuous part ----------------------------------------------------
    def _full(self, y: np.ndarray, alive=None) -> np.ndarray:
        """The whole state from the integrated continuous part ``y`` (a stopped column of a batch
        stays where it stopped; ``alive``: the columns taken from ``y``, by default those alive)."""
        x = self.x.copy()
        y = y.reshape(self.cont.size, *self.x.shape[1:])
        alive = self.alive if alive is None else alive
        if alive is not None and not alive.all():
            y = np.where(alive, y, self.x[self.cont])
        x[self.cont] = y
        return x

    def _derivative(self, t, x: np.ndarray) -> np.ndarray:
        if self._rhs is None:
            return self.model.rhs(t, x, self.h)
        return self._rhs(t, x)

    def _segment_fun(self, t_b: float):
        """The right-hand side of the continuous part inside a segment ending at ``t_b``."""
        left = np.nextafter(t_b, -np.inf)
        cont, alive = self.cont, self.alive

        def fun(t, y):
            if t >= t_b:
                t = left
            dx = self._derivative(t, self._full(y))[cont]
            if alive is not None and not alive.all():
                dx[:, ~alive] = 0.0           # a column stopped by a terminal event stays where it is
            return dx.ravel()

        return fun

    def _guards(self, t, x: np.ndarray) -> np.ndarray:
        return self.model.guards(t, x, self.h)

    # -- the loop -----------------------------------------------------------------------------
    def run(self) -> None:
        with np.errstate(all="ignore"):
            t = self.t0
            self._record_start()
            if not self._instant(t, events=(), first=True):
                return
            while t < self.t1:
                t_b = min(self._next_stop(t), self.clock.next_time())
                t_b = min(t_b, self.t1)
                t_a = t
                t, outcome = self._integrate(t, t_b)
                if outcome != "instant":
                    if outcome == "end":
                        return
                    continue          # an event was handled at t: a new segment starts there
                if not self._arrive(t_a, t):
                    return
                if t >= self.t1 - _tolerance(self.t1):
                    break
            self._record_end()

    def _arrive(self, t_a: float, t: float) -> bool:
        """The instant ``t`` that ends the segment from ``t_a``, with the events of the guards that
        reach zero exactly there (step 1 of the instant); False ends the run."""
        fired = self._fired_at(t) if t - t_a > _tolerance(t) else []
        if not fired:
            return self._instant(t, events=())
        return self._fire(t, fired)[1] != "end"

    def _fired_at(self, t: float) -> list:
        """The events whose guard crosses zero (in its direction) at the instant ``t`` itself.

        Inside a segment blocks are seen before its end (``nextafter(t, -inf)``), so a guard
        that reaches zero at ``t`` (``g = t - 1`` at a hit at 1) is still on its old side at the
        segment's last point; here it is compared with its value at ``t``, before anything jumps."""
        if not self.info.events:
            return []
        g_before = self._guards(np.nextafter(t, -np.inf), self.x)
        g_at = self._guards(t, self.x)
        self.model.check_guards(g_at, t, self.alive)
        # Only a guard that moves continuously onto zero crosses here (over one rounding of t it changes
        # by a rounding); one that a source's jump at t throws across zero is no event: the restart
        # after the jump sets the modes (a PID's set point stepping past its limit).
        continuous = np.abs(g_at - g_before) <= 1e-9 * np.maximum(1.0, np.maximum(np.abs(g_before), np.abs(g_at)))
        found = self._crossed(g_before, g_at) & continuous
        if self.alive is not None:
            found &= self.alive
        return [(e, None if self.alive is None else found[e]) for e in range(found.shape[0]) if found[e].any()]

    def _next_stop(self, t: float) -> float:
        i = np.searchsorted(self.stops, t + _tolerance(t), side="right")
        return float(self.stops[i]) if i < self.stops.size else self.t1

    def _record_start(self) -> None:
        if self.rec.t_eval is None:
            self.rec.add(self.t0, self._ext())

    def _record_end(self) -> None:
        if self.rec.t_eval is not None:
            rest = self.rec.due_before(self.t1, inclusive=True)
            self.rec.take(rest, [self._ext()] * len(rest))
        elif self.rec.ts[-1] < self.t1:             # a run without steps (no continuous states) ends at t1 too
            self.rec.add(self.t1, self._ext())

    def _ext(self, x: np.ndarray | None = None) -> np.ndarray:
        x = self.x if x is None else x
        return np.concatenate([x, self.h]) if self.h.shape[0] else x.copy()

    def _instant(self, t: float, events, first: bool = False) -> bool:
        """Process the instant ``t`` (see the module docstring); False ends the run."""
        self.instants += 1
        if self.instants > MAX_INSTANTS:
            self._end("failed", f"more than {MAX_INSTANTS:,} sample hits, breakpoints and events", t)
            return False
        before = self._ext()
        model, x = self.model, self.x
        if events:
            x = model.fire(t, x, self.h, events)
        x = model.restart(t, x, self.h)
        due = self.clock.due(t)
        if due:
            x, self.h = model.hit(t, x, self.h, due)
            x = model.restart(t, x, self.h)
        self.x = x
        after = self._ext()
        if self.rec.t_eval is None:
            if first:
                self.rec.cols[-1] = after.copy()
            elif not np.array_equal(before, after, equal_nan=True):
                if self.rec.ts[-1] < t:                # the value just before, when no step ended here
                    self.rec.add(t, before)
                self.rec.add(t, after)
        else:
            times = self.rec.due_before(t, inclusive=True)
            self.rec.take(times, [after] * len(times))
        if self.batch:
            return self._check_columns(t, before)
        if not np.all(np.isfinite(self.x)):
            self._end("failed", messages.nonfinite(t, None), t)
            return False
        if not np.max(np.abs(self.x), initial=0.0) < self.bound:        # a discrete state past the bound
            flat = self.x.ravel()
            bad = int(np.argmax(np.abs(flat)))
            self._end("diverged", messages.diverged(t, self._label(bad), flat[bad], self.bound), t)
            return False
        return True

    def _new_solver(self, t: float, t_b: float):
        if self.cont.size == 0:
            return _Still(t, t_b, min(self.options["max_step"], (self.t1 - self.t0) / STILL_STEPS))
        y = self.x[self.cont].ravel()
        options = dict(self.options)
        span = t_b - t
        if self.last_step is not None and np.isfinite(self.last_step):
            options["first_step"] = min(float(self.last_step), span)
        # The exact Jacobian of the continuous part (held outputs and modes are constants in a segment),
        # or the sparsity pattern for a batch or a block that does not trace (solvers/jacobians.py).
        options.update(jacobian_options(self.system, self.method, self.batch, cont=self.cont, full=self._full,
                                        held=(lambda: self.h) if self.info.sampled else None,
                                        left=(t_b, np.nextafter(t_b, -np.inf))))
        return _SOLVERS[self.method](self._segment_fun(t_b), t, y, t_b, vectorized=False, **options)

    def _integrate(self, t: float, t_b: float) -> tuple[float, str]:
        """Integrate from ``t`` towards ``t_b``: returns ``(t, "instant")`` at ``t_b``,
        ``(t*, "event")`` after an event was handled, or ``(t, "end")`` when the run ended."""
        still = self.cont.size == 0 and not self.info.events
        if t_b - t <= _tolerance(t_b) or still:
            if self.rec.t_eval is not None:           # nothing moves before t_b
                times = self.rec.due_before(t_b, inclusive=False)
                self.rec.take(times, [self._ext()] * len(times))
            return t_b, "instant"
        solver = self._new_solver(t, t_b)
        self._left = np.nextafter(t_b, -np.inf)      # blocks are seen before t_b inside the segment
        armed, g_last = self._arm(t)
        self._stalled = 0
        while solver.status == "running":
            t_old = solver.t
            y_old = solver.y.copy()
            if not self._step(solver):
                return t_old, "end"
            if self.progress is not None:
                self.progress.update(solver.t)
            self.last_step = solver.t - t_old
            y_new = solver.y
            dense = solver.dense_output()
            alive_before = None if self.alive is None else self.alive.copy()
            broke = bool(self.batch) and self._break_columns(t_old, solver.t, dense, y_old)
            if broke:
                if not self.alive.any():
                    # What the step computed up to each column's crossing is kept, as on a run of one (the
                    # samples after a column's stop read NaN in the end).
                    self.nfev += solver.nfev
                    self._record_step(t_old, float(np.nanmax(self.stopped_at)), dense, y_new, end=False,
                                      alive=alive_before)
                    return self._all_broken()
                y_new = self._full(y_new)[self.cont].ravel()        # the stopped columns where they stopped
                armed = None if armed is None else armed & self.alive
            if not self.batch and not np.all(np.isfinite(y_new)):
                self.nfev += solver.nfev
                self.x = self._full(y_old)
                self._end("failed", messages.nonfinite(t_old, None), t_old)
                return t_old, "end"
            found = None
            if armed is not None:
                found, armed, g_last = self._crossing(t_old, solver.t, dense, armed, g_last)
            if found is not None:
                t_star, fired = found
                self.nfev += solver.nfev
                return self._event(t_old, t_star, dense, fired)
            if not self.batch and not np.max(np.abs(y_new), initial=0.0) < self.bound:
                self.nfev += solver.nfev
                return self._diverge(t_old, solver.t, dense)
            self._record_step(t_old, solver.t, dense, y_new, end=solver.t >= t_b, alive=alive_before if broke else None)
            self.x = self._full(y_new)
            if broke and solver.status == "running":
                self.nfev += solver.nfev
                return solver.t, "event"          # a new solver, without the stopped columns' last step
        self.nfev += solver.nfev
        return t_b, "instant"

    def _step(self, solver) -> bool:
        """One step of ``solver``; False (the run ended, saying why) when it failed or past the step limit."""
        t_old = solver.t
        self.steps += 1
        if self.steps > _ode.MAX_STEPS:           # the one step limit of every ODE run
            self._end("failed", messages.solver_failed(self.method_name, t_old, "step limit: "
                                                       + messages.ode_step_limit(_ode.MAX_STEPS)), t_old)
            return False
        try:
            msg = solver.step()
        except BlockflowError:
            raise
        except Exception as exc:
            self._end("failed", messages.solver_failed(self.method_name, t_old, f"{type(exc).__name__}: {exc}"), t_old)
            return False
        self._stalled = self._stalled + 1 if solver.t == t_old else 0
        if solver.status == "failed" or self._stalled > 100:
            detail = str(msg or "the solver failed")
            self.nfev += solver.nfev
            text = (messages.collapsed(self.method_name, t_old, detail.rstrip("."))
                    if "step size" in detail.lower() else messages.solver_failed(self.method_name, t_old, detail))
            self._end("failed", text, t_old)
            return False
        return True

    def _record_step(self, t_old, t_new, dense, y_new, end: bool, alive=None) -> None:
        """Record the step's samples; ``alive``: the columns recorded from the step (by default those
        alive; the columns alive at its start when some stopped in it: each up to its crossing)."""
        if self.rec.t_eval is None:
            self.rec.add(t_new, self._ext(self._full(y_new)))
            return
        times = self.rec.due_before(t_new, inclusive=not end)
        if times.size:
            values = dense(times).reshape(-1, times.size)
            self.rec.take(times, [self._ext(self._full(values[:, i], alive)) for i in range(times.size)])

    # -- events ---------------------------------------------------------------------------------
    def _event(self, t_old: float, t_star: float, dense, fired) -> tuple[float, str]:
        """Cut the step at ``t*``, record up to it, fire the events and restart there."""
        x_star = self._full(dense(t_star))
        if self.rec.t_eval is None:
            self.rec.add(t_star, self._ext(x_star))
        else:
            times = self.rec.due_before(t_star, inclusive=False)
            if times.size:
                values = dense(times).reshape(-1, times.size)
                self.rec.take(times, [self._ext(self._full(values[:, i])) for i in range(times.size)])
        self.x = x_star
        return self._fire(t_star, fired)

    def _fire(self, t_star: float, fired) -> tuple[float, str]:
        """Record the events ``fired`` at ``t*``, process the instant and stop what they terminate."""
        terminal = []
        for e, cols in fired:
            leaf, name, event = self.info.events[e]
            columns = [None] if cols is None else list(np.flatnonzero(cols))
            for c in columns:
                self.events.append(EventRecord(t_star, name, None if c is None else int(c)))
                if self.watch.add(e, -1 if c is None else int(c), t_star, name):
                    if c is None:
                        self._end("zeno", self.watch.text, t_star)
                        return t_star, "end"
                    self.zeno.append((int(c), self.watch.text))      # in a batch: only that column stops
                    terminal.append((name, np.arange(self.batch) == c))
            if event.terminal:
                terminal.append((name, cols))
        if not self._instant(t_star, fired):
            return t_star, "end"
        for name, cols in terminal:
            if cols is None:
                self._end("terminated", f"terminated at t = {t_star:.6g} by event '{name}'", t_star)
                return t_star, "end"
            newly = cols & self.alive
            self.stopped_at[newly] = t_star
            self.alive &= ~cols
        if self.alive is not None and not self.alive.any():
            names = sorted({name for name, _ in terminal})
            self._end("terminated", f"every column stopped by events ({', '.join(names)}); the last at "
                                    f"t = {t_star:.6g}", t_star)
            return t_star, "end"
        self.last_step = None          # after an event the solver picks its first step afresh (see _new_solver)
        return t_star, "event"

    # -- endings --------------------------------------------------------------------------------
    def solution(self) -> Solution:
        if self.batch:
            self._batch_ending()
        n_ext = self.system.n_states + self.h.shape[0]
        t = np.array(self.rec.ts)
        if self.rec.cols:
            ext = np.stack(self.rec.cols, axis=1)
        else:
            ext = np.zeros((n_ext, 0, *self.x.shape[1:]))
        if self.batch and self.stopped_at is not None:
            late = t[:, None] > self.stopped_at[None, :]        # a stopped column reads NaN after its stop
            ext = np.where(late[None], np.nan, ext)
        n = self.system.n_states
        events = sorted(self.events, key=lambda r: (r.t, -1 if r.index is None else r.index))
        diverged_at = None
        if self.batch:
            diverged_at = np.full(self.batch, np.nan)
            for c, t_c, _ in self.broken:
                diverged_at[c] = t_c
        return Solution(t, ext[:n], self.status, self.message, self.nfev, self.t_stop, n_steps=self.steps,
                        held=ext[n:], events=events, diverged_at=diverged_at)


def solve_hybrid(system, tspan, x0, *, method="RK45", rtol=1e-6, atol=1e-9, max_step=np.inf, first_step=None,
                 t_eval=None, bound=1e6, tstops=(), progress=None, run_class=HybridRun) -> Solution:
    """Integrate a hybrid ``system`` over ``tspan`` (see the module docstring).

    Parameters
    ----------
    system : System
        The compiled system (with ``system.hybrid``, or only ``tstops``).
    tspan : (float, float)
        ``(t0, t1)``.
    x0 : ndarray
        ``(n,)``, or ``(n, B)`` for a parameter batch.
    method : str
        A ``solve_ivp`` method, or "dopri5" / "dop853" (run as RK45 / DOP853).
    rtol, atol, max_step, first_step
        The solver's options.
    t_eval : ndarray or None
        Times to record (None: every step, and both sides of each jump).
    bound : float
        The divergence bound.
    tstops : sequence of float
        Extra times to land on and restart at.
    progress : object or None
        Told ``update(t)`` as the run goes.
    run_class : callable
        Makes the run (:class:`HybridRun`; the compiled backend passes one whose
        segments run in compiled code, :mod:`blockflow.compiled.hybrid_run`).

    Returns
    -------
    Solution
        With ``held`` (the held outputs at the recorded times) and ``events``.
    """
    if method not in (*_SOLVERS, *_TWINS):
        raise ParameterError(f"simulate: method {method!r} is not an ODE method", name="method", value=method)
    _check_steps(first_step, max_step, tspan)
    _check_rtol(_TWINS.get(method, method), rtol)
    _ode.check_start(x0, bound)
    run = run_class(system, tspan, x0, method=method, rtol=rtol, atol=atol, max_step=max_step,
                    first_step=first_step, t_eval=t_eval, bound=bound, tstops=tstops, progress=progress)
    run.run()
    return run.solution()
