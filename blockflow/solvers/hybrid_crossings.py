"""State events of the reference hybrid ODE loop: guards scanned on a step's dense output, crossings located.

The rules (``docs/hybrid.md``): after every accepted step the guards are
evaluated at :data:`~.instants.GUARD_FRACTIONS` of it, its end the last, in
one batched evaluation; in the first sub-interval where an armed guard
crossed zero in its direction, every crossing is bracketed on the dense
output (Illinois secant steps, a bisection every third step) to 4 rounding
units, and the earliest fires together with every other within
:func:`~.instants.tolerance` of it. A guard exactly zero is armed once it
has left zero. The compiled driver's :mod:`blockflow.compiled.kernels.hybrid_events`
follows the same rules for one column.

:class:`CrossingSearch` is a part of :class:`~.hybrid.HybridRun` (which
it is mixed into): it reads the run's ``system``, ``model``, ``info``,
``x``, ``h``, ``alive``, ``batch``, ``cont`` and ``_left`` (the segment's
last point at which blocks are seen).
"""

from __future__ import annotations

import numpy as np

from ..runtime.hybrid import HybridModel
from .instants import GUARD_FRACTIONS, crossed, tolerance

__all__ = ["CrossingSearch"]


class CrossingSearch:
    """Finding and locating the guards' crossings in a step of a :class:`~.hybrid.HybridRun`."""

    def _arm(self, t: float):
        """Guards at the segment start; one exactly zero there is not armed yet."""
        if not self.info.events:
            return None, None
        g = self._guards(t, self.x)
        self.model.check_guards(g, t, self.alive)
        armed = g != 0
        if self.alive is not None:
            armed &= self.alive
        return armed, g

    def _crossing(self, t_old: float, t_new: float, dense, armed, g_last):
        """``(found, armed, g)``: the earliest crossing in ``(t_old, t_new]`` as ``(t*, fired)``
        (or None), and the guards' arming and last nonzero values at ``t_new``."""
        points = t_old + (t_new - t_old) * GUARD_FRACTIONS
        points[-1] = t_new
        values = self._guards_at(points, dense)
        if armed.all():
            # The usual case, at once: the first pair of neighbouring points where a guard crossed.
            g = np.concatenate([g_last[None], values])
            crossed = self._crossed(g[:-1], g[1:])
            where = np.flatnonzero(crossed.reshape(points.size, -1).any(axis=1))
            self._check_points(points, values, int(where[0]) if where.size else points.size - 1)
            if where.size:
                i = int(where[0])
                lo_t = t_old if i == 0 else float(points[i - 1])
                return self._locate(lo_t, float(points[i]), dense, g[i], g[i + 1], crossed[i]), armed, g[i]
            if np.all(values[-1] != 0):
                return None, armed, values[-1]
        lo_t, g_lo, armed = t_old, g_last, armed.copy()
        for tp, g in zip(points, values, strict=True):
            tp = float(tp)
            self.model.check_guards(g, tp, self.alive)
            crossed = armed & self._crossed(g_lo, g)
            if crossed.any():
                return self._locate(lo_t, tp, dense, g_lo, g, crossed), armed, g_lo
            # A guard that was exactly zero is armed once it has left zero.
            newly = ~armed & (g != 0)
            if self.alive is not None:
                newly &= self.alive
            armed = armed | newly
            g_lo = np.where(armed & (g != 0), g, g_lo)
            lo_t = tp
        return None, armed, g_lo

    def _check_points(self, points: np.ndarray, values: np.ndarray, last: int) -> None:
        """NaN guards at the points of a step up to ``last`` (those after the first crossing are past its cut)."""
        for j in range(last + 1):
            self.model.check_guards(values[j], float(points[j]), self.alive)

    def _guards_at(self, points: np.ndarray, dense) -> np.ndarray:
        """The guards at every time of ``points`` in one batched evaluation: ``(k, n_events, *batch)``."""
        k = points.size
        y = dense(points).reshape(self.cont.size, max(self.batch, 1), k)          # (n_c, B or 1, k)
        points = np.minimum(points, self._left)
        if not self.batch:
            x = np.repeat(self.x[:, None], k, axis=1)
            x[self.cont] = y[:, 0, :]
            h = np.repeat(self.h[:, None], k, axis=1)
            g = self.model.guards(points, x, h)                      # (n_ev, k)
            return np.moveaxis(g, 1, 0)
        model = self._tiled.get(k)
        if model is None:
            model = self._tiled[k] = HybridModel(self.system.repeat_batch(k, tile=True))
        # Column j * B + b is variant b at the point j (the layout of a tiled repeat).
        x = np.tile(self.x, (1, k))
        x[self.cont] = np.transpose(y, (0, 2, 1)).reshape(self.cont.size, k * self.batch)
        g = model.guards(np.repeat(points, self.batch), x, np.tile(self.h, (1, k)))
        return np.moveaxis(g.reshape(g.shape[0], k, self.batch), 1, 0)

    def _directions(self) -> np.ndarray:
        d = np.array([e.direction for _, _, e in self.info.events], dtype=float)
        return d.reshape(-1, *([1] * (self.x.ndim - 1)))

    def _crossed(self, ga: np.ndarray, gb: np.ndarray) -> np.ndarray:
        return crossed(self._directions(), ga, gb)

    def _locate(self, a: float, b: float, dense, ga, gb, crossed):
        """Locate every crossing in ``(a, b]`` (vectorised over columns); the earliest fires."""
        n_ev = crossed.shape[0]
        shape = crossed.shape[1:]
        t_hit = np.full(crossed.shape, np.inf)
        for e in range(n_ev):
            cols = crossed[e]
            if not np.any(cols):
                continue
            t_hit[e] = np.where(cols, self._bracket(e, a, b, dense, ga[e], gb[e], cols), np.inf)
        t_star = float(np.min(t_hit))
        tol = tolerance(t_star)
        fired = []
        for e in range(n_ev):
            at = t_hit[e] <= t_star + tol
            if np.any(at):
                fired.append((e, at if shape else None))
        return t_star, fired

    def _bracket(self, e: int, a: float, b: float, dense, ga, gb, cols):
        """The crossing of guard ``e``: the right end of a bracket a few rounding units wide."""
        batched = bool(np.ndim(cols))
        lo = np.full(np.shape(cols), a, dtype=float)
        hi = np.full(np.shape(cols), b, dtype=float)
        glo, ghi = np.array(ga, dtype=float), np.array(gb, dtype=float)
        direction = self.info.events[e][2].direction
        side_lo = np.sign(glo)
        for it in range(200):
            width = hi - lo
            done = width <= 4 * np.spacing(np.maximum(np.abs(hi), 1.0))
            if np.all(done | ~cols):
                break
            # Illinois-style secant steps, and a bisection every third step so the bracket always shrinks.
            if it % 3 == 2:
                mid = 0.5 * (lo + hi)
            else:
                with np.errstate(all="ignore"):
                    mid = hi - ghi * (hi - lo) / (ghi - glo)
                bad = ~np.isfinite(mid) | (mid <= lo) | (mid >= hi)
                mid = np.where(bad, 0.5 * (lo + hi), mid)
            mid = np.where(done, hi, mid)
            g = self._guard_at(e, mid, dense, batched)
            past = (g == 0) | (np.sign(g) != side_lo) if direction == 0 else (
                (g >= 0) if direction > 0 else (g <= 0))
            past = past & ~done
            keep = ~done & ~past
            # Illinois: the end that stays has its weight halved, so the secant does not stall.
            hi = np.where(past, mid, hi)
            ghi = np.where(past, g, np.where(keep, 0.5 * ghi, ghi))
            lo = np.where(keep, mid, lo)
            glo = np.where(keep, g, np.where(past, 0.5 * glo, glo))
        return hi

    def _guard_at(self, e: int, t, dense, batched: bool) -> np.ndarray:
        """Guard ``e`` with each column at its own time ``t`` (``(B,)`` in a batch)."""
        if not batched:
            tt = float(t)
            return self._guards(min(tt, self._left), self._full(dense(tt)))[e]
        times = np.asarray(t, dtype=float)
        values = dense(times).reshape(self.cont.size, self.batch, self.batch)      # (n_c, B, at B times)
        y = values[:, np.arange(self.batch), np.arange(self.batch)]
        return self._guards(np.minimum(times, self._left), self._full(y))[e]
