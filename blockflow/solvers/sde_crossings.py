"""Where a guard first crosses zero inside an SDE step, on the path's own Brownian motion.

The ends of a step say little about the path between them: a Brownian path
can cross a guard's surface and come back inside a step, and looking only
at the steps' ends finds a first passage late (by about ``0.5826 σ √h`` in
level, Broadie, Glasserman & Kou 1997: 6 % of the mean first-passage time
of ``dX = dt + 0.5 dW`` to 1 with ``h = 0.05``). Between the ends ``(t_a,
x_a)`` and ``(t_b, x_b)`` the path is taken as the line plus the Brownian
bridge of the run's ``W`` (:class:`~.sde_columns.BrownianBridge`, which the
virtual tree gives at any grid point, the same values the recorder reports).

An interval ``[s, u]`` of the step *may hold a crossing* when an armed guard
changed sides over it (in its event's direction), or when it did not but
the bridge between its ends crosses zero with probability

    exp(-2 g_s g_u / (σ_g² (u - s)))  >  BRIDGE_MISS,

``σ_g²`` being the guard's noise intensity (the squared change of the guard
one standard deviation of each noise away from ``x_a``, per unit time). The
search splits such an interval at its midpoint, looks into the left half
first, then the right (depth first, per column, all columns at once), down
to intervals of :data:`EVENT_RESOLUTION` of the span; the first interval
that crossed at that resolution holds the first crossing, which is then
located on the line between its ends. The search draws no new randomness:
every midpoint is a point of the same Brownian path.
"""

from __future__ import annotations

import numpy as np

from .hybrid import crossed

#: An interval whose Brownian bridge crosses a guard with a probability above this is split.
BRIDGE_MISS = 1e-3
#: The first crossing is searched for down to intervals of this fraction of the span.
EVENT_RESOLUTION = 2.0**-30


class BridgeSearch:
    """The first interval of one step, per column, that holds a guard's crossing.

    Parameters
    ----------
    guards : callable
        ``guards(t, x)``: every event's guard ``(E, B)`` at times ``t`` (a float or ``(B,)``).
    w_columns : callable
        ``w_columns(k)``: ``W`` ``(m, B)`` at grid indices ``k`` ``(B,)`` (one per column).
    noise_rows : ndarray
        The rows of ``x`` the ``m`` noises act on.
    directions : ndarray
        ``(E, 1)`` every event's direction.
    resolution : int
        The shortest interval searched, in grid units.
    """

    def __init__(self, guards, w_columns, noise_rows: np.ndarray, directions: np.ndarray, resolution: int) -> None:
        self.guards, self.w_columns, self.rows = guards, w_columns, noise_rows
        self.directions, self.resolution = directions, resolution

    def guard_intensity(self, t: float, x: np.ndarray, g: np.ndarray, h: float) -> np.ndarray:
        """``σ_g²`` ``(E, B)``: the squared change of every guard one standard deviation ``g √h`` of
        each noise away from ``x``, summed over the noises, per unit time."""
        base = self.guards(t, x)
        total = np.zeros_like(base)
        for j, row in enumerate(self.rows):
            moved = x.copy()
            moved[row] += g[j] * np.sqrt(h)
            total += (self.guards(t, moved) - base) ** 2
        return total / h

    def may_cross(self, g_s, g_u, length, armed, intensity) -> np.ndarray:
        """``(B,)``: an armed guard crossed over intervals of ``length`` (time, ``(B,)``), or its
        bridge may have (see the module docstring)."""
        changed = crossed(self.directions, g_s, g_u)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            chance = np.exp(-2.0 * g_s * g_u / (intensity * length))
        hidden = (g_s * g_u > 0) & (intensity > 0) & (chance > BRIDGE_MISS)
        return np.any(armed & (changed | hidden), axis=0)

    def first(self, step, g_a: np.ndarray, g_b: np.ndarray, armed: np.ndarray, columns: np.ndarray):
        """Search the step for the first interval of each of ``columns`` that crossed.

        Parameters
        ----------
        step : tuple
            ``(t_a, x_a, t_b, x_b, noise)`` with ``noise = (k_a, k_b, w_a, w_b, g)`` (see
            :meth:`~.sde_columns.BrownianBridge.parts`; ``g`` is the diffusion at ``t_a``).
        g_a, g_b : ndarray
            ``(E, B)`` the guards at the step's ends.
        armed : ndarray
            ``(E, B)`` bool, the guards that may fire.
        columns : ndarray
            ``(B,)`` bool, the columns to search.

        Returns
        -------
        found : ndarray
            ``(B,)`` bool, the columns where a guard crossed.
        ends : tuple
            ``(t_s, x_s, g_s, t_u, x_u, g_u)``: the first interval that crossed, per column
            (meaningful where ``found``).
        """
        t_a, x_a, t_b, x_b, noise = step
        k_a, k_b = noise[0], noise[1]
        intensity = self.guard_intensity(t_a, x_a, noise[4], t_b - t_a)
        batch = x_a.shape[1]
        span_units = k_b - k_a
        lo = np.full(batch, k_a, dtype=np.int64)
        hi = np.full(batch, k_b, dtype=np.int64)
        x_lo, x_hi = x_a.copy(), x_b.copy()
        g_lo, g_hi = g_a.copy(), g_b.copy()
        # The ends of the right halves still to visit, by how many are pending (``depth``) per column.
        stack: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        depth = np.zeros(batch, dtype=np.int64)
        searching = columns.copy()
        found = np.zeros(batch, dtype=bool)
        asked = np.full(batch, k_b, dtype=np.int64)        # the tree's last query of each column: the step's end

        def time(k):
            return t_a + (k - k_a) / span_units * (t_b - t_a)

        while searching.any():
            need = searching & self.may_cross(g_lo, g_hi, time(hi) - time(lo), armed, intensity)
            split = need & (hi - lo > self.resolution)
            hit = need & ~split & np.any(armed & crossed(self.directions, g_lo, g_hi), axis=0)
            found |= hit
            searching &= ~hit
            back = searching & ~split                     # nothing here: the next right half, if any
            if back.any():
                done = back & (depth == 0)
                searching &= ~done
                back &= ~done
                for level in np.unique(depth[back]):
                    at = back & (depth == level)
                    k_up, x_up, g_up = stack[level - 1]
                    lo[at], x_lo[:, at], g_lo[:, at] = hi[at], x_hi[:, at], g_hi[:, at]
                    hi[at], x_hi[:, at], g_hi[:, at] = k_up[at], x_up[:, at], g_up[:, at]
                    depth[at] -= 1
            if split.any():
                mid = (lo + hi) // 2
                # The other columns ask the tree for the point they asked last: no split, nothing drawn.
                asked = np.where(split, mid, asked)
                mid = np.where(split, mid, hi)
                x_mid = self._bridge(mid, asked, step)
                x_mid[:, ~split] = x_hi[:, ~split]           # the others at a point of their path
                g_mid = self.guards(time(mid), x_mid)
                for level in np.unique(depth[split]):
                    at = split & (depth == level)
                    if level == len(stack):
                        stack.append((hi.copy(), x_hi.copy(), g_hi.copy()))
                    k_up, x_up, g_up = stack[level]
                    k_up[at], x_up[:, at], g_up[:, at] = hi[at], x_hi[:, at], g_hi[:, at]
                hi[split], x_hi[:, split], g_hi[:, split] = mid[split], x_mid[:, split], g_mid[:, split]
                depth[split] += 1
        return found, (time(lo), x_lo, g_lo, time(hi), x_hi, g_hi)

    def _bridge(self, k: np.ndarray, asked: np.ndarray, step) -> np.ndarray:
        """The path at grid indices ``k`` ``(B,)``: the line plus ``g_a`` times the bridge, with ``W``
        queried at ``asked`` (``k`` where the value matters)."""
        t_a, x_a, t_b, x_b, (k_a, k_b, w_a, w_b, g) = step
        theta = (k - k_a) / (k_b - k_a)
        x = x_a + theta * (x_b - x_a)
        if self.rows.size:
            x[self.rows] += g * ((self.w_columns(asked) - w_a) - theta * (w_b - w_a))
        return x
