"""Per-column bookkeeping of the SDE loop: recording at ``t_eval`` and the
divergence guard.

A time of ``t_eval`` inside a step is recorded on the path's own Brownian
motion (:class:`BrownianBridge`), never on a straight line between the
step's ends: the line has the right mean but too small a variance (for
``dX = μ dt + σ dW`` on a step of length ``h`` it misses ``σ² θ (1 - θ) h``).

Every column of ``x`` ``(n, B)`` is one path of one parameter variant, on
steps of its own, at a time of its own (:class:`ColumnRecorder`; the guard
takes ``(B,)`` times). A column that leaves the bound (or is no longer
finite) is stopped on its own and the others go on.
"""

from __future__ import annotations

import numpy as np

from . import status as messages


class BrownianBridge:
    """The state at a time ``s`` inside a step ``[t_a, t_b]``, on the run's Brownian paths.

    With ``θ = (s - t_a) / (t_b - t_a)`` and ``g_a`` the diffusion at the step's start,

        x(s) = x_a + θ (x_b - x_a) + g_a (W_s - W_a - θ (W_b - W_a)),

    the line between the step's ends plus the Brownian bridge of the path's own ``W``
    (the virtual tree gives ``W`` at any grid point). For Euler–Maruyama this is
    exactly the step from ``t_a`` to ``s``; for the other methods it differs from
    their step to ``s`` by their local error. So a recorded value has the law of the
    SDE at ``s`` (to the method's order), and recording changes no step and no path.

    Parameters
    ----------
    tree : BrownianTree
        The run's paths.
    noise_rows : ndarray
        The rows of ``x`` the diffusion's rows act on.
    w_at : callable
        ``w_at(k)``: ``W`` ``(m, B)`` at grid index ``k`` (an int, or ``(B,)`` per column).
    """

    def __init__(self, tree, noise_rows: np.ndarray, w_at) -> None:
        self.tree, self.rows, self.w_at = tree, noise_rows, w_at

    def parts(self, s: np.ndarray, theta: np.ndarray, noise, columns: np.ndarray):
        """What the bridge at ``s`` needs besides ``W_s``, for samples of ``columns``.

        Parameters
        ----------
        s, theta : ndarray
            ``(C,)`` the samples' times and their fractions of their steps.
        noise : tuple
            ``(ka, kb, w_a, w_b, g)``: the grid indices of the steps' ends ``(B,)``, ``W`` there
            and the diffusion at the steps' starts (each ``(m, B)``).
        columns : ndarray
            ``(C,)`` the column of each sample.

        Returns
        -------
        inside : ndarray
            ``(C,)`` bool: ``s`` lies strictly inside its step's grid points (else the line is the
            value there: it rounds onto a node).
        w_a, d, g : ndarray
            ``(m, C)``: ``W_a``, ``θ (W_b - W_a)`` and ``g_a`` of each sample.
        """
        ka, kb, w_a, w_b, g = noise
        ks = self.tree.index(s)
        inside = (ka[columns] < ks) & (ks < kb[columns])
        w_a = w_a[:, columns]
        return inside, w_a, theta * (w_b[:, columns] - w_a), g[:, columns]

    @staticmethod
    def term(w_s: np.ndarray, w_a: np.ndarray, d: np.ndarray, g: np.ndarray) -> np.ndarray:
        """``g_a (W_s - W_a - θ (W_b - W_a))``, with ``d = θ (W_b - W_a)`` (see :meth:`parts`)."""
        return g * ((w_s - w_a) - d)


class ColumnRecorder:
    """Samples the solution at ``t_eval`` between steps, each column on steps of its own: each
    column keeps its own place in ``t_eval`` and samples it linearly between the ends of its
    steps, plus the Brownian bridge of its path where there is noise (:class:`BrownianBridge`).

    Parameters
    ----------
    t_eval : ndarray
        The times to record, increasing.
    t0 : float
        The start of the run; the times up to it get ``x0``.
    x0 : ndarray
        ``(n, B)`` initial state.
    bridge : BrownianBridge or None
        The run's Brownian paths; None records the line (no noise).
    """

    def __init__(self, t_eval: np.ndarray, t0: float, x0: np.ndarray, bridge: BrownianBridge | None = None) -> None:
        self.t_eval = t_eval
        self.bridge = bridge
        self.out = np.full((x0.shape[0], t_eval.size, x0.shape[1]), np.nan)
        first = int(np.searchsorted(t_eval, t0, side="right"))      # the times <= t0
        self.out[:, :first] = x0[:, None, :]
        self.j = np.full(x0.shape[1], first)
        # The next time each column records (inf when it has recorded them all), widened as the
        # test of a step's end is (a step that ends a rounding short of a time records it).
        self._next = np.full(x0.shape[1], t_eval[first] if first < t_eval.size else np.inf)
        # The bridge terms still to add, per (time, column): W_s of a time is then read once for every
        # column that needs it (one index for all: one descent of the tree, not one per column).
        self._pending = None

    def step(self, ta: np.ndarray, xa: np.ndarray, tb: np.ndarray, xb: np.ndarray, moved: np.ndarray,
             stops=None, noise=None, jump=None, dead=None) -> None:
        """Record, for each column that moved, the times of ``t_eval`` in its step ``(ta, tb]``.

        A column that did not move (rejected, stopped, done) records nothing, so a stopped
        column reads NaN after its last step.

        Parameters
        ----------
        ta, xa : ndarray
            ``(B,)`` and ``(n, B)``: the start of each column's step.
        tb, xb : ndarray
            Their ends.
        moved : ndarray
            ``(B,)`` bool, the columns that took their step.
        stops : ndarray or None
            ``(B,)`` times inside the step where a column stopped (a terminal event), NaN
            elsewhere: its later samples are NaN.
        noise : tuple or None
            ``(ka, kb, w_a, w_b, g)`` of the columns' steps (indices ``(B,)``), for the bridge
            (see :meth:`BrownianBridge.parts`).
        jump : AfterEvent or None
            Columns where an event fired inside the step without stopping them: ``xb`` is the
            step's path before it, and the times after it are recorded on the rest of the step
            (see :class:`~.sde_hybrid.AfterEvent`).
        dead : ndarray or None
            ``(B,)`` bool: columns stopped by this step (past the bound, or not finite), recorded
            as NaN through it (a run of fixed steps, or of one column, passes over their samples).
        """
        reach = tb * (1 + 1e-14) + 1e-300
        if dead is not None:
            moved = moved | dead
        cols = np.flatnonzero(moved & (self._next <= reach))
        if cols.size == 0:
            return
        t_eval = self.t_eval
        end = np.searchsorted(t_eval, reach[cols], side="right")
        count = np.maximum(end - self.j[cols], 0)                 # samples in each column's step
        total = int(count.sum())
        if total:
            owner = np.repeat(np.arange(cols.size), count)
            c = cols[owner]
            rank = np.arange(total) - (np.cumsum(count) - count)[owner]
            j = self.j[c] + rank
            a, b = ta[c], tb[c]
            w = np.where(b == a, 1.0, (t_eval[j] - a) / np.where(b == a, 1.0, b - a))
            x_a = xa.take(c, axis=1)
            w = np.minimum(w, 1.0)
            sample = x_a + w * (xb.take(c, axis=1) - x_a)
            after = np.zeros(total, dtype=bool)
            if jump is not None:
                after = self._after_event(sample, t_eval[j], c, jump, noise)
            if noise is not None and self.bridge is not None:
                self._defer(j, t_eval[j], w, c, noise, ~after)
            if stops is not None:
                sample[:, t_eval[j] > stops[c]] = np.nan
            if dead is not None:
                sample[:, dead[c]] = np.nan
            self.out[:, j, c] = sample
            self.j[cols] += count
            last = self.j[cols]
            self._next[cols] = np.where(last < t_eval.size, t_eval[np.minimum(last, t_eval.size - 1)], np.inf)

    def _after_event(self, sample: np.ndarray, s: np.ndarray, c: np.ndarray, jump, noise) -> np.ndarray:
        """Samples (of columns ``c``, at times ``s``) after their column's event: the rest of the step,
        ``x⁺ + f (s - t*) + g (W_s - W_t*)``, in the state rows; returns which samples those are."""
        after = jump.t[c] < s                                  # NaN (no event) compares False
        if not after.any():
            return after
        n = jump.x.shape[0]
        rank = np.zeros(c.size, dtype=np.int64)                # the r-th such sample of its column
        for col in np.unique(c[after]):
            mine = np.flatnonzero(after & (c == col))
            rank[mine] = np.arange(mine.size)
        for r in range(int(rank[after].max()) + 1):           # one tree query per column at a time
            at = np.flatnonzero(after & (rank == r))
            cols, times = c[at], s[at]
            value = jump.x[:, cols] + jump.f[:, cols] * (times - jump.t[cols])
            if jump.w is not None and self.bridge is not None:
                query = noise[1].copy()                        # the others re-read the end of their step
                query[cols] = self.bridge.tree.index(times)
                w_s = self.bridge.w_at(query)
                value[self.bridge.rows] += jump.g[:, cols] * (w_s[:, cols] - jump.w[:, cols])
            sample[:n, at] = value
        return after

    def _defer(self, j: np.ndarray, s: np.ndarray, theta: np.ndarray, c: np.ndarray, noise, keep: np.ndarray) -> None:
        """Keep the bridge terms of samples ``(j, c)`` (those of ``keep`` inside their steps) for :meth:`recorded`."""
        inside, w_a, d, g = self.bridge.parts(s, theta, noise, c)
        inside &= keep
        if not inside.any():
            return
        if self._pending is None:
            m, shape = w_a.shape[0], (self.t_eval.size, self.out.shape[2])
            self._pending = (np.zeros(shape, dtype=bool), *(np.zeros((m, *shape)) for _ in range(3)))
        mask, p_w, p_d, p_g = self._pending
        j, c = j[inside], c[inside]
        mask[j, c] = True
        p_w[:, j, c], p_d[:, j, c], p_g[:, j, c] = w_a[:, inside], d[:, inside], g[:, inside]

    def _add_bridges(self) -> None:
        """Add the deferred bridge terms, a time at a time, ``W_s`` read once for every column."""
        mask, p_w, p_d, p_g = self._pending
        self._pending = None
        rows, tree = self.bridge.rows, self.bridge.tree
        for j in np.flatnonzero(mask.any(axis=1)):
            cols = np.flatnonzero(mask[j])
            w_s = self.bridge.w_at(int(tree.index(float(self.t_eval[j]))))[:, cols]
            term = self.bridge.term(w_s, p_w[:, j, cols], p_d[:, j, cols], p_g[:, j, cols])
            self.out[np.ix_(rows, [j], cols)] += term[:, None, :]

    def overwrite(self, t: np.ndarray, x: np.ndarray, cols: np.ndarray) -> None:
        """Record ``x`` again in columns ``cols`` (bool) whose last time recorded is their ``t``
        ``(B,)`` (the values just after a jump there)."""
        last = self.j - 1
        cols = cols & (last >= 0)
        cols &= self.t_eval[np.maximum(last, 0)] == t
        c = np.flatnonzero(cols)
        if c.size:
            old = self.out[:, last[c], c]
            self.out[:, last[c], c] = np.where(np.isnan(old), np.nan, x[:, c])

    def recorded(self) -> tuple[np.ndarray, np.ndarray]:
        """The times recorded by any column and ``x`` ``(n, n_t, B)`` at them (NaN where a column
        did not get there)."""
        if self._pending is not None:
            self._add_bridges()
        last = int(self.j.max()) if self.j.size else 0
        return self.t_eval[:last], self.out[:, :last]


class DivergenceGuard:
    """Per-column checks of the state: the bound, and finite values.

    A column that leaves the bound, or whose state is no longer finite, is
    frozen at its last value.

    Parameters
    ----------
    bound : float
        The divergence bound on ``|x|``.
    batch : int
        The number of columns.

    Attributes
    ----------
    alive : ndarray
        ``(B,)`` bool, the columns still integrated.
    at : ndarray
        ``(B,)`` time each column was stopped, NaN if it was not.
    worst : tuple or None
        The first column ever stopped, as (time, state row, column,
        non-finite?, the step's evaluation points ``[(t, x), ...]``).
    """

    def __init__(self, bound: float, batch: int) -> None:
        self.bound = bound
        self.alive = np.ones(batch, dtype=bool)
        self.at = np.full(batch, np.nan)
        self.nonfinite = np.zeros(batch, dtype=bool)
        self.worst: tuple | None = None

    def check(self, t_old, t, x_old: np.ndarray, x_new: np.ndarray, probes=(), columns=None) -> None:
        """Stop the columns of ``x_new`` past the bound or not finite.

        Parameters
        ----------
        t_old, t : float or ndarray
            The start and the end of the step (``(B,)`` when every column has its own).
        x_old, x_new : ndarray
            ``(n, B)`` states there; stopped columns of ``x_new`` are set back to ``x_old``.
        probes : sequence of (t, x)
            The step's other evaluation points (stages), where a non-finite
            value may have arisen.
        columns : ndarray or None
            ``(B,)`` bool: check only these columns (those that took a step); None checks all.
        """
        magnitude = np.abs(x_new)
        bad = self.alive & ~(np.all(magnitude < self.bound, axis=0))   # NaN fails the test too
        if columns is not None:
            bad &= columns
        if np.any(bad):
            cols = np.flatnonzero(bad)
            finite = np.all(np.isfinite(x_new[:, cols]), axis=0)
            row = int(np.argmax(np.where(np.isfinite(x_new[:, cols[0]]), magnitude[:, cols[0]], np.inf)))
            self._stop(cols, np.where(finite, self._at(t, cols), self._at(t_old, cols)), ~finite, row,
                       [(t_old, x_old), *probes])
            x_new[:, cols] = x_old[:, cols]

    def stop_nonfinite(self, t: float, x: np.ndarray, cols: np.ndarray, probes) -> None:
        """Stop columns whose step could not be computed (a non-finite stage).

        Parameters
        ----------
        t, x : float or ndarray, ndarray
            The start of the step (``t`` ``(B,)`` when every column has its own).
        cols : ndarray
            The column indices to stop.
        probes : sequence of (t, x)
            The step's other evaluation points.
        """
        self._stop(cols, self._at(t, cols), np.ones(cols.size, dtype=bool), 0, [(t, x), *probes])

    def _at(self, t, cols: np.ndarray) -> np.ndarray:
        """The times of ``cols``: ``t`` is one time for every column, or ``(B,)``."""
        return np.full(cols.size, t, dtype=float) if np.ndim(t) == 0 else np.asarray(t, dtype=float)[cols]

    def _stop(self, cols, times, nonfinite, row: int, points) -> None:
        """Stop ``cols`` at ``times``; the first column ever stopped is kept in ``worst``."""
        self.at[cols] = times
        self.alive[cols] = False
        self.nonfinite[cols] = nonfinite
        if self.worst is None:
            self.worst = (float(times[0]), row, int(cols[0]), bool(nonfinite[0]), points)

    def ending(self, system, batch: int) -> tuple[str, str]:
        """Status and message (see :mod:`.status`) from the first column that stopped.

        Parameters
        ----------
        system : System
            For the state labels, and to find the block that made a value non-finite.
        batch : int
            The number of columns.

        Returns
        -------
        status, message : str
        """
        t_bad, row, col, nonfinite, points = self.worst
        n_nonfinite = int(np.sum(self.nonfinite))
        n_diverged = int(np.sum(~self.alive)) - n_nonfinite
        which = messages.column(col, batch)
        also = messages.stopped_columns(n_diverged, n_nonfinite, batch)
        label = system.layout.labels[row]
        if not nonfinite:
            return "diverged", messages.reached_bound(t_bad, label, self.bound, which, also)
        for t_eval, x_eval in points:
            finding = system.first_nonfinite(t_eval, x_eval, column=col)
            if finding is not None:
                where = finding.describe(system.layout.labels)
                t_col = float(t_eval) if np.ndim(t_eval) == 0 else float(t_eval[col])
                return "failed", messages.nonfinite(t_bad, where + which, t_col) + also
        return "failed", messages.nonfinite(t_bad, messages.nonfinite_step(t_bad, label, which)) + also
