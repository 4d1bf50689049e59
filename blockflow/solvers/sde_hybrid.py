"""Hybrid SDE runs: sample hits as step boundaries, per-path guards and events.

The one SDE loop of :mod:`.sde_loop`, with the hybrid semantics (the "Hybrid systems" chapter of the
docs, ``docs/hybrid.md``), every path (column) on its own steps and at its own instants:

* every sample hit, breakpoint and ``tstops`` time is a step boundary of every column (the
  step before it is cut there, at the nearest point of the Brownian grid,
  2^-40 of the span away at most); the instant is processed as in the ODE
  loop (restarts, hits, restarts) with blocks seeing the exact time;
* after every accepted step the guards are evaluated per path, and the
  first crossing inside the step is searched for on the path's own
  Brownian bridge (:mod:`.sde_crossings`: a path can cross and come back
  between the steps' ends), down to a short interval, on whose line it is
  located by bisection, per column at its own time;
* there ``on_event`` (and ``on_restart``) apply to the columns that fired;
  a terminal event stops its column (NaN from then on); otherwise the rest
  of the step, from ``t*`` to its end, is one Euler–Maruyama step on the
  same Brownian path (``W`` is a function of (seed, path, t), so cutting a
  step changes no realisation), and the next step starts from there.

Discrete states are part of ``x`` and have zero drift and no noise, so every
step method leaves them as they are between instants.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..runtime.hybrid import HybridModel
from .hybrid import EventRecord, SampleClock, ZenoWatch, _tolerance, crossed
from .sde_crossings import EVENT_RESOLUTION, BridgeSearch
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
    """What the SDE loop does at step boundaries and after each step of a hybrid run, every column
    at its own time: each column goes through the run's instants (sample hits, breakpoints and
    tstops, shared by the batch) in order, when its own steps get there.

    Parameters
    ----------
    system : System
        Compiled, repeated for the paths.
    model : HybridSDEModel
        The run's drift and diffusion.
    noise : _Noise
        The run's Brownian paths (``tree``: the grid; ``w_at``: ``W`` of every column).
    tstops : ndarray
        Extra step boundaries.
    """

    def __init__(self, system, model: HybridSDEModel, noise, tstops) -> None:
        self.system, self.sde, self.noise, self.tree = system, model, noise, noise.tree
        self.model: HybridModel = model.model
        self.info = self.model.info
        tree = self.tree
        t0, t1 = tree.t0, tree.t0 + tree.span
        stops = list(tstops)
        if self.info.breakpoint_leaves:
            stops.extend(self.model.breakpoints(t0, t1))
        stops = np.unique(np.asarray([s for s in stops if t0 < s < t1], dtype=float))
        self._schedule(SampleClock(self.info.sampled, t0, t1, [path for path, _ in system.leaves]), stops)
        self.events: list[EventRecord] = []
        self.watch = ZenoWatch(tree.span)
        self.has_events = bool(self.info.events)
        self.zeno_columns: list[tuple[int, str]] = []
        self.armed = self.g_last = None
        self.event_units = max(1, int(tree.n_grid * EVENT_RESOLUTION))
        self.jump: AfterEvent | None = None      # the last step's events that did not stop their column

    # -- boundaries ------------------------------------------------------------------------
    def _schedule(self, clock: SampleClock, stops: np.ndarray) -> None:
        """The run's instants in order: the hits due at ``t0`` (:attr:`first_due`), then the times
        (:attr:`times`) and the hits due (:attr:`dues`) of every later instant. The rule of one
        run on its own: the next instant after ``t`` is the earlier of the next stop past ``t``
        (by more than the instants' tolerance) and the next hit, and every hit up to it is due."""
        t = self.tree.t0
        self.first_due = clock.due(t)
        times, dues = [], []
        while True:
            i = np.searchsorted(stops, t + _tolerance(t), side="right")
            t = min(float(stops[i]) if i < stops.size else np.inf, clock.next_time())
            if not np.isfinite(t):
                break
            times.append(t)
            dues.append(clock.due(t))
        self.times = np.asarray(times, dtype=float)
        self.dues = dues
        self._k_times = self.tree.index(self.times)
        self.next = None                          # (B,): each column's next instant

    def start(self, t0: float, x: np.ndarray) -> np.ndarray:
        """The instant at ``t0`` for every column; the new ``x``."""
        batch = x.shape[1]
        self.next = np.zeros(batch, dtype=np.int64)
        if self.has_events:
            self.g_last = np.zeros((len(self.info.events), batch))
            self.armed = np.zeros((len(self.info.events), batch), dtype=bool)
        return self._instant(t0, x, self.first_due, np.ones(batch, dtype=bool))

    def boundaries(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(k, t)`` ``(B,)``: the grid index and exact time of each column's next instant after its
        time ``t`` (the end of the span, past the last)."""
        tree, n = self.tree, self.times.size
        left = self.next < n
        at = np.minimum(self.next, max(n - 1, 0))
        if n == 0:
            return np.full(t.shape, tree.n_grid, dtype=np.int64), np.full(t.shape, tree.t0 + tree.span)
        k = np.maximum(self._k_times[at], tree.index(t) + 1)
        return np.where(left, k, tree.n_grid), np.where(left, self.times[at], tree.t0 + tree.span)

    def instants(self, cols: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The instant each of ``cols`` (bool, ``(B,)``) has reached (its next one, or the end of the
        span past the last); the new ``x``. Columns at the same instant are processed together."""
        n = self.times.size
        for i in np.unique(self.next[cols]):
            at = cols & (self.next == i)
            if i < n:
                x = self._instant(float(self.times[i]), x, self.dues[i], at)
            else:
                x = self._instant(self.tree.t0 + self.tree.span, x, [], at)
        self.next = np.where(cols, self.next + 1, self.next)
        return x

    def _instant(self, t: float, x: np.ndarray, due, cols: np.ndarray) -> np.ndarray:
        """Restarts, the hits ``due`` at ``t``, restarts (see :mod:`.hybrid`) in columns ``cols``;
        the new ``x``. The model works on every column; only ``cols`` keep its result."""
        model, h = self.model, self.sde.h
        new = model.restart(t, x, h)
        if due:
            new, h_new = model.hit(t, new, h, due)
            new = model.restart(t, new, h_new)
            self.sde.h = np.where(cols, h_new, h)
        x = np.where(cols, new, x)
        if self.has_events:
            g = model.guards(t, x, self.sde.h)
            self.g_last = np.where(cols, g, self.g_last)
            self.armed = np.where(cols, g != 0, self.armed)
        return x

    # -- events ----------------------------------------------------------------------------
    def after_step(self, t_a: np.ndarray, x_a: np.ndarray, k_b: np.ndarray, t_b: np.ndarray, x_b: np.ndarray,
                   alive: np.ndarray, noise=None):
        """Events of the columns ``alive`` (bool ``(B,)``, those that took a step) on their steps
        ``t_a -> t_b`` (``(B,)`` each, every column its own): returns ``(x_b, stops)`` with ``stops``
        the ``(B,)`` times where a terminal event (or Zeno) stopped a column (NaN elsewhere).

        ``noise`` is ``(k_a, k_b, w_a, w_b, g)`` of the steps (their grid indices, ``W`` there and the
        diffusion at their starts) when they have noise: a crossing is then searched for on the path's
        Brownian bridge (:mod:`.sde_crossings`), else on the line between the step's ends."""
        batch = x_b.shape[1]
        stops = np.full(batch, np.nan)
        self.jump = None
        if not self.has_events:
            return x_b, stops
        h = self.sde.h
        g_b = self.model.guards(t_b, x_b, h)
        self._check_guards(g_b, t_b, alive)
        armed = self.armed & alive
        directions = self._directions()
        found, ends = self._first_interval((t_a, x_a, t_b, x_b, noise), g_b, armed, directions)
        found &= alive
        if not found.any():
            left = alive & (g_b != 0)                     # only the columns that stepped move on
            self.armed = self.armed | left
            self.g_last = np.where(left, g_b, self.g_last)
            return x_b, stops
        t_s, x_s, g_s, t_u, x_u, g_u = ends
        crossing = armed & crossed(directions, g_s, g_u) & found
        s_hit = np.full(crossing.shape, np.inf)          # fractions of the crossing interval [t_s, t_u]
        for e in np.flatnonzero(crossing.any(axis=1)):
            s_hit[e] = np.where(crossing[e], self._bisect(e, (t_s, x_s, t_u, x_u), g_s[e], crossing[e]), np.inf)
        s_star = s_hit.min(axis=0)                         # (B,): each column's earliest crossing
        cols = np.flatnonzero(np.isfinite(s_star))
        at_star = np.where(np.isfinite(s_star), s_star, 1.0)
        t_star = t_s + at_star * (t_u - t_s)
        t_cols = np.where(np.isfinite(s_star), t_star, t_b)
        x_star = x_s + at_star * (x_u - x_s)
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
        left = alive & (g_new != 0)
        self.g_last = np.where(left, g_new, self.g_last)
        # A column that fired is armed again where its guard has left zero by the step's end.
        self.armed = np.where(go_on, g_new != 0, self.armed | left)
        return x_new, stops

    def _check_guards(self, g: np.ndarray, t: np.ndarray, alive: np.ndarray) -> None:
        """:meth:`HybridModel.check_guards` at the time of the first column with a NaN guard."""
        bad = np.isnan(g) & alive
        if bad.any():
            self.model.check_guards(g, float(t[np.argwhere(bad)[0][1]]), alive)

    def _first_interval(self, step, g_b: np.ndarray, armed: np.ndarray, directions: np.ndarray):
        """``(found, ends)`` of :meth:`.sde_crossings.BridgeSearch.first` for the step ``(t_a, x_a, t_b,
        x_b, noise)``: on its Brownian bridge, or without noise the whole step (its line)."""
        t_a, x_a, t_b, x_b, noise = step
        if noise is None:
            found = np.any(armed & crossed(directions, self.g_last, g_b), axis=0)
            return found, (t_a, x_a, self.g_last, t_b, x_b, g_b)
        h = self.sde.h
        search = BridgeSearch(lambda t, x: self.model.guards(t, x, h), self.noise.w_at, self.sde.noise_rows,
                              directions, self.event_units)
        return search.first(step, self.g_last, g_b, armed, armed.any(axis=0))

    def _directions(self) -> np.ndarray:
        return np.array([e.direction for _, _, e in self.info.events], dtype=float)[:, None]

    def _bisect(self, e: int, interval, g_start: np.ndarray, cols) -> np.ndarray:
        """The fraction ``s`` of ``interval = (t_s, x_s, t_u, x_u)`` where guard ``e`` crossed, per
        column, on the line between its ends (``g_start``: the guard at ``t_s``)."""
        t_s, x_s, t_u, x_u = interval
        direction = self.info.events[e][2].direction
        lo = np.zeros(cols.size)
        hi = np.ones(cols.size)
        side = np.sign(g_start)
        for _ in range(60):
            if np.all((hi - lo <= 4 * np.finfo(float).eps) | ~cols):
                break
            mid = 0.5 * (lo + hi)
            t = t_s + mid * (t_u - t_s)
            g = self.model.guards(t, x_s + mid * (x_u - x_s), self.sde.h)[e]
            past = ((g == 0) | (np.sign(g) != side)) if direction == 0 else ((g >= 0) if direction > 0 else (g <= 0))
            hi = np.where(past & cols, mid, hi)
            lo = np.where(~past & cols, mid, lo)
        return hi

    def _rest_of_step(self, t_star: np.ndarray, x_plus: np.ndarray, k_b: np.ndarray, t_b: np.ndarray,
                      cols) -> np.ndarray:
        """One Euler–Maruyama step from ``(t*, x⁺)`` to ``t_b`` for ``cols``, on the run's Brownian paths;
        :attr:`jump` keeps it, for the values recorded inside it."""
        f, g = self.sde.drift_diffusion(t_star, x_plus)
        out = x_plus[:, cols] + f[:, cols] * (t_b[cols] - t_star[cols])
        rows = self.sde.noise_rows
        w_star = None
        if rows.size and self.sde.noisy:
            w_b = self.noise.w_at(k_b)
            w_star = self.noise.w_at(np.where(cols, self.tree.index(t_star), k_b))
            out[rows] += g[:, cols] * (w_b - w_star)[:, cols]
        self.jump = AfterEvent(np.where(cols, t_star, np.nan), x_plus, f, g, w_star)
        return out


class AfterEvent(NamedTuple):
    """The rest of a step after an event fired inside it, per column: from ``(t, x⁺)`` on, ``f`` and
    ``g`` there and ``W`` there (``w``, None without noise); ``t`` is NaN for a column without one.
    A time ``s`` of it is recorded as the Euler–Maruyama step ``x⁺ + f (s - t) + g (W_s - W_t)``."""

    t: np.ndarray
    x: np.ndarray
    f: np.ndarray
    g: np.ndarray
    w: np.ndarray | None

