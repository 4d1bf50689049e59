"""The pieces of the hybrid semantics shared by every hybrid loop (see ``docs/hybrid.md``).

The reference ODE loop (:mod:`.hybrid`), the reference SDE loop
(:mod:`.sde_hybrid`) and the compiled driver
(:mod:`blockflow.compiled.kernels.hybrid`, which mirrors these constants
and tests that they agree) all follow the same rules: where guards are
checked in a step (:data:`GUARD_FRACTIONS`), how events that accumulate
end a run (:class:`ZenoWatch`), the sample clock kept by integer counters
(:class:`SampleClock`), the record of one event (:class:`EventRecord`) and
whether a run needs a hybrid loop at all (:func:`needs_hybrid_loop`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from ..runtime.hybrid import HybridModel

__all__ = ["GUARD_FRACTIONS", "MAX_INSTANTS", "ZENO_BURST", "ZENO_FRACTION", "ZENO_SHRINKING", "ZENO_WINDOW",
           "EventRecord", "SampleClock", "ZenoWatch", "crossed", "needs_hybrid_loop", "tolerance"]

#: Where guards are checked in each accepted step, as fractions of it (all at once, as one batched
#: evaluation): ten even points, its end among them (SciML's ``interp_points`` takes 10 too), and
#: points close to its start, where a guard that has just fired may cross twice (a ball bouncing
#: back), so that two crossings inside one step are not missed.
GUARD_FRACTIONS = np.array([1e-3, 3e-3, 1e-2, 3e-2, *np.arange(1, 11) / 10])
#: Zeno (accumulation): this many events of one event in one column in a row, each interval
#: shorter than the one before, the last one below ZENO_FRACTION of the span, end the run.
ZENO_SHRINKING = 10
ZENO_FRACTION = 1e-6
#: Chattering: this many events in a row inside ZENO_WINDOW (a fraction of the span) end the run.
ZENO_BURST = 100
ZENO_WINDOW = 1e-9
#: The most instants (hits, breakpoints, events) one run may take.
MAX_INSTANTS = 10**7


@dataclass
class EventRecord:
    """One event of a run (an entry of ``res.events``).

    Parameters
    ----------
    t : float
        When it fired (just past the located crossing).
    name : str
        ``"block.event"``.
    index : int or None
        The column (variant, or path of an ensemble) in a batch; None for one run.
    """

    t: float
    name: str
    index: int | None = None


def tolerance(t: float) -> float:
    """Times closer than this are one instant."""
    return 8 * np.spacing(max(abs(t), 1.0))


def crossed(directions: np.ndarray, ga: np.ndarray, gb: np.ndarray) -> np.ndarray:
    """Where a guard went from ``ga`` (nonzero) to the other side of zero, or onto it, in its
    event's direction (+1 rising, -1 falling, 0 either; ``directions`` broadcasts against ``ga``)."""
    rising = (ga < 0) & (gb >= 0)
    falling = (ga > 0) & (gb <= 0)
    return np.where(directions > 0, rising, np.where(directions < 0, falling, rising | falling))


class ZenoWatch:
    """Tells accumulating events apart (see :data:`ZENO_SHRINKING` and :data:`ZENO_BURST`).

    Parameters
    ----------
    span : float
        The length of the run's time span.
    """

    def __init__(self, span: float) -> None:
        self.span = span
        self.history: dict[tuple[int, int], list[float]] = {}
        # The last events of each column: a burst is one path chattering, not many paths firing at once.
        self.recent: dict[int, list[float]] = {}
        self.text = ""

    def add(self, e: int, c: int, t: float, name: str) -> bool:
        """Note event ``e`` of column ``c`` (-1 for one run) at ``t``; True (with
        :attr:`text` saying why) when the events accumulate."""
        times = self.history.setdefault((e, c), [])
        times.append(t)
        del times[:-(ZENO_SHRINKING + 1)]
        where = "" if c < 0 else f" (column {c})"
        if len(times) == ZENO_SHRINKING + 1:
            gaps = np.diff(times)
            if np.all(np.diff(gaps) < 0) and gaps[-1] < ZENO_FRACTION * self.span:
                self.text = (f"Zeno behaviour at t = {t:.9g}: event '{name}'{where} fired {ZENO_SHRINKING} "
                             f"times in a row at ever shorter intervals, the last {gaps[-1]:.3g} s; the events "
                             "accumulate, so the run stops here (everything up to now is kept)")
                return True
        recent = self.recent.setdefault(c, [])
        recent.append(t)
        del recent[:-ZENO_BURST]
        if len(recent) == ZENO_BURST and recent[-1] - recent[0] < ZENO_WINDOW * self.span:
            self.text = (f"Zeno behaviour (chattering) at t = {t:.9g}: {ZENO_BURST} events within "
                         f"{recent[-1] - recent[0]:.3g} s, the last '{name}'{where}; the run stops "
                         "here (everything up to now is kept)")
            return True
        return False


class SampleClock:
    """The sample hits of every rate, from integer counters.

    Parameters
    ----------
    sampled : sequence of (int, SampleTime)
        The sampled leaves in the graph's order.
    t0, t1 : float
        The span; hits in ``[t0, t1]`` are made.
    paths : sequence of str, optional
        The leaves' names, for messages.
    """

    def __init__(self, sampled, t0: float, t1: float, paths=None) -> None:
        groups: dict[tuple[float, float], list[int]] = {}
        for leaf, st in sampled:
            groups.setdefault((st.period, st.offset), []).append(leaf)
        self.order = {leaf: i for i, (leaf, _) in enumerate(sampled)}
        self.t1 = t1
        for (period, _), leaves in groups.items():
            if (t1 - t0) / period > MAX_INSTANTS:
                raise ParameterError(
                    f"simulate: a sample period of {period:g} gives {(t1 - t0) / period:.3g} hits over the span "
                    f"({t0:g}, {t1:g}), more than the {MAX_INSTANTS:,} a run may take (blocks with that period: "
                    f"{[paths[i] for i in leaves] if paths else leaves}); use a longer period or a shorter span", name="period", value=period)
        self.groups = []
        for (period, offset), leaves in groups.items():
            k = math.ceil((t0 - offset) / period)
            while offset + (k - 1) * period >= t0 - tolerance(t0):
                k -= 1
            while offset + k * period < t0 - tolerance(t0):
                k += 1
            self.groups.append([period, offset, k, leaves])

    def next_time(self) -> float:
        """The next hit time (inf when none is left in the span)."""
        best = math.inf
        for period, offset, k, _ in self.groups:
            t = offset + k * period
            if t <= self.t1 + tolerance(self.t1):
                best = min(best, t)
        return best

    def due(self, t: float) -> list[int]:
        """The leaves with a hit at ``t`` (in the graph's order); their counters advance."""
        leaves = []
        tol = tolerance(t)
        for group in self.groups:
            period, offset, k, members = group
            if offset + k * period <= t + tol:
                leaves.extend(members)
                group[2] = k + 1
        return sorted(leaves, key=self.order.__getitem__)


def needs_hybrid_loop(system, t0: float, t1: float, tstops) -> bool:
    """Whether a run over ``(t0, t1)`` needs the hybrid loop (ODE or SDE).

    Sample hits, events, modes and ``tstops`` do; breakpoints only when
    one lies inside the span (a ``Step`` at ``t0`` changes nothing, so the
    smooth path runs, as fast as ever).

    Parameters
    ----------
    system : System
        The compiled system.
    t0, t1 : float
        The span.
    tstops : sequence of float
        Extra stops asked for.

    Returns
    -------
    bool
    """
    info = system.hybrid
    if len(tstops) or (info is not None and info.needs_plan):
        return True
    return info is not None and HybridModel(system).breakpoints(t0, t1).size > 0


#: The old private name.
_tolerance = tolerance
