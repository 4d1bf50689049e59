"""Hybrid SDE runs: sample hits as step boundaries, per-path guards and events.

The one SDE loop of :mod:`.sde`, with what ``HYBRID.md`` asks of it:

* every sample hit, breakpoint and ``tstops`` time is a step boundary (the
  step before it is cut there, at the nearest point of the Brownian grid,
  2^-40 of the span away at most); the instant is processed as in the ODE
  loop (restarts, hits, restarts) with blocks seeing the exact time;
* after every accepted step the guards are evaluated per path; where one
  crossed zero, the crossing is located on the step's linear interpolant
  by bisection, per column at its own time;
* there ``on_event`` (and ``on_restart``) apply to the columns that fired;
  a terminal event stops its column (NaN from then on); otherwise the rest
  of the step, from ``t*`` to its end, is one Euler–Maruyama step on the
  same Brownian path (``W`` is a function of (seed, path, t), so cutting a
  step changes no realisation), and the next step starts from there.

Discrete states are part of ``x`` and have zero drift and no noise, so every
step method leaves them as they are between instants.
"""

from __future__ import annotations

import numpy as np

from ..runtime.hybrid import HybridModel
from .hybrid import EventRecord, SampleClock, ZenoWatch, _tolerance, crossed
from .sde_methods import SDEModel


class HybridSDEModel(SDEModel):
    """:class:`~.sde_methods.SDEModel` of a hybrid system: held outputs from ``h``.

    Parameters
    ----------
    system : System
        Compiled, repeated for the paths.
    batch : int
        The columns integrated at once.
    noisy : bool
        False integrates the deterministic part.
    model : HybridModel
        The hybrid evaluation of ``system``.
    h : ndarray
        The held outputs ``(n_held, batch)``; the run replaces it at instants.
    """

    def __init__(self, system, batch: int, noisy: bool, model: HybridModel, h: np.ndarray) -> None:
        self.noise_rows = system.noise_index
        self.noisy = noisy
        self.additive = system.is_additive
        self.nfev = 0
        self._n_noise = system.n_noise
        self.model, self.h = model, h

    def drift_diffusion(self, t, x: np.ndarray):
        """``f`` and ``g`` with the held outputs ``h`` (see :class:`~.sde_methods.SDEModel`)."""
        self.nfev += 1
        f, g = self.model.drift_diffusion(t, x, self.h)
        return f, (g if self.noisy else np.zeros_like(g))

    def diffusion_at(self, t, x: np.ndarray, g_now: np.ndarray) -> np.ndarray:
        """Additive noise at ``t`` without an outputs pass."""
        if not self.noisy:
            return g_now
        return self.model.plan.additive_diffusion(t, x, self.model.params)


class HybridSteps:
    """What the SDE loop does at step boundaries and after each step of a hybrid run.

    Parameters
    ----------
    system : System
        Compiled, repeated for the paths.
    model : HybridSDEModel
        The run's drift and diffusion.
    tree : BrownianTree
        The run's Brownian paths.
    n_paths : int
        Paths per variant (column ``c`` is path ``c % n_paths``).
    tstops : ndarray
        Extra step boundaries.
    """

    def __init__(self, system, model: HybridSDEModel, tree, n_paths: int, tstops) -> None:
        self.system, self.sde, self.tree, self.n_paths = system, model, tree, n_paths
        self.model: HybridModel = model.model
        self.info = self.model.info
        t0, t1 = tree.t0, tree.t0 + tree.span
        self.clock = SampleClock(self.info.sampled, t0, t1,
                                 [path for path, _ in system.leaves])
        stops = list(tstops)
        if self.info.breakpoint_leaves:
            stops.extend(self.model.breakpoints(t0, t1))
        self.stops = np.unique(np.asarray([s for s in stops if t0 < s < t1], dtype=float))
        self.events: list[EventRecord] = []
        self.watch = ZenoWatch(tree.span)
        self.has_events = bool(self.info.events)
        self.zeno_columns: list[tuple[int, str]] = []
        self.armed = self.g_last = None

    # -- boundaries ------------------------------------------------------------------------
    def next_boundary(self, t: float) -> tuple[int, float]:
        """The grid index and exact time of the next hit, breakpoint or tstop after ``t``."""
        i = np.searchsorted(self.stops, t + _tolerance(t), side="right")
        stop = float(self.stops[i]) if i < self.stops.size else np.inf
        t_next = min(stop, self.clock.next_time())
        if not np.isfinite(t_next):
            return self.tree.n_grid, self.tree.t0 + self.tree.span
        return max(self.tree.index(t_next), self.tree.index(t) + 1), t_next

    def instant(self, t, x: np.ndarray) -> np.ndarray:
        """Restarts, the hits due at ``t``, restarts (see :mod:`.hybrid`); the new ``x``."""
        model = self.model
        x = model.restart(t, x, self.sde.h)
        due = self.clock.due(t)
        if due:
            x, self.sde.h = model.hit(t, x, self.sde.h, due)
            x = model.restart(t, x, self.sde.h)
        if self.has_events:
            self.g_last = model.guards(t, x, self.sde.h)
            self.armed = self.g_last != 0
        return x

    # -- events ----------------------------------------------------------------------------
    def after_step(self, t_a: float, x_a: np.ndarray, k_b: int, t_b: float, x_b: np.ndarray, alive: np.ndarray):
        """Events of the step ``t_a -> t_b``: returns ``(x_b, stops)`` with ``stops`` the
        ``(B,)`` times where a terminal event (or Zeno) stopped a column (NaN elsewhere)."""
        batch = x_b.shape[1]
        stops = np.full(batch, np.nan)
        if not self.has_events:
            return x_b, stops
        h = self.sde.h
        g_b = self.model.guards(t_b, x_b, h)
        self.model.check_guards(g_b, t_b, alive)
        armed = self.armed & alive
        crossing = armed & crossed(self._directions(), self.g_last, g_b)
        if not crossing.any():
            self.armed = self.armed | (g_b != 0)
            self.g_last = np.where(g_b != 0, g_b, self.g_last)
            return x_b, stops
        s_hit = np.full(crossing.shape, np.inf)
        for e in np.flatnonzero(crossing.any(axis=1)):
            s_hit[e] = np.where(crossing[e], self._bisect(e, t_a, x_a, t_b, x_b, crossing[e]), np.inf)
        s_star = s_hit.min(axis=0)                         # (B,): each column's earliest crossing
        cols = np.flatnonzero(np.isfinite(s_star))
        t_star = t_a + s_star * (t_b - t_a)
        t_cols = np.where(np.isfinite(s_star), t_star, t_b)
        x_star = x_a + np.where(np.isfinite(s_star), s_star, 1.0) * (x_b - x_a)
        fired = []
        terminal = np.zeros(batch, dtype=bool)
        for e in range(crossing.shape[0]):
            at = np.isfinite(s_hit[e]) & (s_hit[e] <= s_star + 4 * np.finfo(float).eps)
            if not at.any():
                continue
            fired.append((e, at))
            name, event = self.info.events[e][1], self.info.events[e][2]
            for c in np.flatnonzero(at):
                self.events.append(EventRecord(float(t_star[c]), name, int(c)))
                if self.watch.add(e, int(c), float(t_star[c]), name):
                    self.zeno_columns.append((int(c), self.watch.text))
                    terminal[c] = True
            if event.terminal:
                terminal |= at
        x_plus = self.model.fire(t_cols, x_star, h, fired)
        x_plus = self.model.restart(t_cols, x_plus, h)
        go_on = np.zeros(batch, dtype=bool)
        go_on[cols] = True
        go_on &= ~terminal
        x_new = x_b.copy()
        x_new[:, terminal] = x_plus[:, terminal]
        stops[terminal] = t_star[terminal]
        if go_on.any():
            x_new[:, go_on] = self._rest_of_step(t_cols, x_plus, k_b, t_b, go_on)
        g_new = self.model.guards(t_b, x_new, h)
        self.g_last = np.where(g_new != 0, g_new, self.g_last)
        # A column that fired is armed again where its guard has left zero by the step's end.
        self.armed = np.where(go_on, g_new != 0, self.armed | (g_new != 0))
        return x_new, stops

    def _directions(self) -> np.ndarray:
        return np.array([e.direction for _, _, e in self.info.events], dtype=float)[:, None]

    def _bisect(self, e: int, t_a, x_a, t_b, x_b, cols) -> np.ndarray:
        """The fraction ``s`` of the step where guard ``e`` crossed, per column, on the linear interpolant."""
        direction = self.info.events[e][2].direction
        lo = np.zeros(cols.size)
        hi = np.ones(cols.size)
        side = np.sign(self.g_last[e])
        for _ in range(60):
            if np.all((hi - lo <= 4 * np.finfo(float).eps) | ~cols):
                break
            mid = 0.5 * (lo + hi)
            t = t_a + mid * (t_b - t_a)
            g = self.model.guards(t, x_a + mid * (x_b - x_a), self.sde.h)[e]
            past = ((g == 0) | (np.sign(g) != side)) if direction == 0 else ((g >= 0) if direction > 0 else (g <= 0))
            hi = np.where(past & cols, mid, hi)
            lo = np.where(~past & cols, mid, lo)
        return hi

    def _rest_of_step(self, t_star: np.ndarray, x_plus: np.ndarray, k_b: int, t_b: float, cols) -> np.ndarray:
        """One Euler–Maruyama step from ``(t*, x⁺)`` to ``t_b`` for ``cols``, on the run's Brownian paths."""
        f, g = self.sde.drift_diffusion(t_star, x_plus)
        out = x_plus[:, cols] + f[:, cols] * (t_b - t_star[cols])
        rows = self.sde.noise_rows
        if rows.size and self.sde.noisy:
            w_b = self.tree.at(k_b)[0].copy()
            dw = np.empty((rows.size, int(cols.sum())))
            for j, c in enumerate(np.flatnonzero(cols)):
                path = c % self.n_paths
                w_star = self.tree.at(self.tree.index(float(t_star[c])))[0]
                dw[:, j] = w_b[:, path] - w_star[:, path]
            out[rows] += g[:, cols] * dw
        return out

