"""Columns of a reference hybrid parameter batch that stop on their own.

In a batch a column that diverges (at its own crossing of the bound), turns
non-finite, or is stopped by a terminal event or as Zeno stops alone and
reads NaN from then on, while the other columns go on, as on the smooth
path; when every column has stopped the run ends. :class:`ColumnEndings` is
a part of :class:`~.hybrid.HybridRun` (mixed into it): it reads and sets
the run's ``x``, ``alive``, ``stopped_at``, ``broken``, ``zeno`` and status.
"""

from __future__ import annotations

import numpy as np

from . import ode as _ode
from . import status as messages
from .status import stopped_variants

__all__ = ["ColumnEndings"]


class ColumnEndings:
    """The batch columns' own endings of a :class:`~.hybrid.HybridRun`."""

    def _break_columns(self, t_old: float, t_new: float, dense, y_old: np.ndarray) -> bool:
        """In a batch, stop alone every live column that the step took past the bound or made
        non-finite (as the smooth path's columns): at its own crossing of the bound, or at the
        step's start; its state stays there. True when some column stopped."""
        n, batch = self.cont.size, self.batch
        y = dense(t_new).reshape(n, batch)
        bad = self.alive & ~(np.max(np.abs(y), axis=0, initial=0.0) < self.bound)     # NaN is past the bound too
        for c in np.flatnonzero(bad):
            hi = _ode._crossing(lambda s, c=c: dense(s).reshape(n, batch)[:, c], t_old, t_new, self.bound)
            y_c = dense(hi).reshape(n, batch)[:, c]
            if np.all(np.isfinite(y_c)):
                self._stop_column(int(c), hi, "diverged", y_c)
            else:
                self._stop_column(int(c), t_old, "failed", y_old.reshape(n, batch)[:, c])
        return bool(bad.any())

    def _stop_column(self, c: int, t: float, why: str, y_c=None) -> None:
        """Column ``c`` of a batch stops at ``t`` (NaN from then on), with its continuous part at ``y_c``."""
        if y_c is not None:
            self.x[self.cont, c] = y_c
        self.alive[c] = False
        self.stopped_at[c] = t
        self.broken.append((c, float(t), why))

    def _check_columns(self, t: float, before: np.ndarray) -> bool:
        """After the instant ``t`` of a batch: a column whose state is non-finite or past the bound
        stops alone (its state as before the instant); False when every column has stopped."""
        x = self.x.reshape(self.x.shape[0], self.batch)
        finite = np.all(np.isfinite(x), axis=0)
        over = ~(np.max(np.abs(np.where(np.isfinite(x), x, 0.0)), axis=0, initial=0.0) < self.bound)
        for c in np.flatnonzero(self.alive & (~finite | over)):
            if not finite[c]:
                self.x[:, c] = before[:self.x.shape[0], c]
            self._stop_column(int(c), t, "diverged" if finite[c] else "failed")
        if self.alive.any():
            return True
        self._all_broken()
        return False

    def _all_broken(self) -> tuple[float, str]:
        """Every column of a batch has stopped: the run ends."""
        self._end(*self._broken_status(), float(np.nanmax(self.stopped_at)))
        return self.t_stop, "end"

    def _broken_status(self) -> tuple[str, str]:
        """The status and message of a batch with columns stopped alone (divergence, non-finite)."""
        failed = [(t, c) for c, t, why in self.broken if why == "failed"]
        diverged = [(t, c) for c, t, why in self.broken if why == "diverged"]
        also = stopped_variants(len(diverged), len(failed), self.batch, self.t1)
        if failed:
            t, c = min(failed)
            return "failed", f"variant {c}: " + messages.nonfinite(t, None) + also
        t, c = min(diverged)
        col = self.x[:, c]
        row = int(np.argmax(np.abs(col)))
        return "diverged", messages.diverged(t, self._label(row * self.batch + c), col[row], self.bound) + also

    def _diverge(self, t_old: float, t_new: float, dense) -> tuple[float, str]:
        hi = _ode._crossing(dense, t_old, t_new, self.bound)      # as on the smooth path
        self._record_step(t_old, hi, dense, dense(hi), end=False)
        self.x = self._full(dense(hi))
        flat = self.x.ravel()
        bad = int(np.argmax(np.where(np.isfinite(flat), np.abs(flat), np.inf)))
        self._end("diverged", messages.diverged(hi, self._label(bad), flat[bad], self.bound), hi)
        return hi, "end"

    def _end(self, status: str, message: str, t: float) -> None:
        self.status, self.message, self.t_stop = status, message, float(t)

    def _batch_ending(self) -> None:
        """The status of a batch whose columns stopped on their own (terminal events, Zeno,
        divergence, non-finite values)."""
        if self.broken and self.status in ("success", "terminated"):
            self.status, self.message = self._broken_status()
        elif self.zeno and self.status in ("success", "terminated"):
            first = self.zeno[0][1]
            self.status = "zeno"
            self.message = (f"{len(self.zeno)} column(s) stopped as Zeno {sorted(c for c, _ in self.zeno)}; "
                            f"the first: {first}")
        elif self.status == "success" and self.alive is not None and not self.alive.all():
            stopped = np.flatnonzero(~self.alive).tolist()
            self.message = f"integration finished; columns {stopped} were stopped by terminal events"
