"""SimulationResult: named access to the states and signals of a run."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import BlockflowError, ParameterError
from ..model.checks import real_array
from ..model.grid import Grid


@dataclass
class Kept:
    """What a result made by :meth:`SimulationResult.select` (or ``simulate(..., keep=)``) holds.

    Parameters
    ----------
    states : list of str
        The labels of the rows of the result's ``x`` (``"plant.x[0]"``), in
        the order of the system's state layout.
    signals : dict of str to ndarray
        Leaf output ``"block.port"`` -> its values, ``(width, n_t,
        *batch_shape)``, computed from the full result before selecting (so
        the held outputs of discrete blocks are honoured).
    """

    states: list[str]
    signals: dict[str, np.ndarray]

    def names(self) -> list[str]:
        """The kept state labels, then the kept signals.

        Returns
        -------
        list of str
        """
        return [*self.states, *self.signals]


class SimulationResult:
    """The outcome of :func:`blockflow.simulate`.

    :func:`blockflow.simulate` makes it; every constructor argument is kept
    as the attribute of the same name.

    Parameters
    ----------
    t : ndarray, (n_t,)
        Sample times.
    x : ndarray, shape (n_states, n_t) + batch_shape
        The flat state at each sample time; rows follow ``state_labels``.
    system : System
        The compiled system that was integrated (with its parameters).
    status : str
        ``"success"``, ``"diverged"`` (stopped when a state left the
        divergence bound; everything up to then is kept) or ``"failed"``.
    message : str
        Why it ended, e.g. ``"diverged at t = 72.4: |plant.x[0]| reached ..."``.
    nfev : int
        Evaluations of the diagram (right-hand side, or drift and diffusion).
    t_stop : float, optional
        The time the integration reached (the divergence time if diverged);
        by default the last sample time.
    method : str
        The solver method that ran (``"RK45"``, ``"SRA1"``, ...).
    batch_shape : tuple
        ``()`` for one run, ``(n_paths,)`` for an SDE ensemble,
        ``(n_variants,)`` for a parameter batch, ``(n_variants, n_paths)`` for
        both. Every array from :meth:`state` and :meth:`signal` ends with it.
    n_steps, n_rejected, dt, seed
        SDE runs: accepted and rejected steps, the fixed step (None if
        adaptive) and the seed.
    diverged_at : ndarray or None
        For a batch: the time each column left the divergence bound (NaN if
        it did not); such a column reads NaN from then on.
    n_paths : int
        The number of SDE paths, 1 for an ODE run (no path axis).
    held : ndarray or None
        A hybrid run: the held outputs of its discrete blocks at each
        sample time, ``(n_held, n_t, *batch_shape)`` (what :meth:`signal`
        reads for them); None otherwise.
    events : list
        Every event of a hybrid run in time order, as records with ``t``,
        ``name`` (``"ball.impact"``) and ``index`` (the column in a batch,
        None for one run); empty otherwise.
    grid : Grid or None
        For a run over ``params=grid(...)``: the axes of the variant part of
        ``batch_shape``, which is then ``grid.shape`` (then ``(n_paths,)``
        for an ensemble).
    kept : Kept or None
        A result that keeps only some states and signals (see
        :meth:`select`): ``x`` holds the rows ``kept.states`` and the signals
        are ``kept.signals``; None for a full result.
    first_path : int
        The global index of the first SDE path (``simulate(...,
        first_path=)``): path axis entry ``k`` is path ``first_path + k`` of
        the seed.
    steps_per_column : ndarray or None
        Adaptive SDE runs of a batch: the accepted steps of each column (each
        path and variant on its own steps), shaped ``batch_shape``; None
        otherwise (``n_steps`` is their maximum).
    backend : str
        Which path ran: ``"numba"`` (the compiled loops, :mod:`blockflow.compiled`)
        or ``"python"`` (the reference: scipy's integrators and blockflow's SDE
        loop over the numpy plan).
    backend_reason : str
        Why: ``"compiled"``, or the sentence saying why the reference ran
        (``backend='python'`` asked for, the method without a compiled loop,
        the block and line that does not trace, ...).
    """

    def __init__(self, t, x, system, status: str, message: str, *, nfev: int = 0,
                 t_stop: float | None = None, method: str = "", batch_shape: tuple[int, ...] = (),
                 n_steps: int | None = None, n_rejected: int = 0, dt: float | None = None,
                 seed: int | None = None, diverged_at=None, n_paths: int = 1, held=None,
                 events=None, grid: Grid | None = None, kept: Kept | None = None,
                 first_path: int = 0, steps_per_column=None, backend: str = "python",
                 backend_reason: str = "") -> None:
        self.t = np.asarray(t, dtype=float)
        self.x = np.asarray(x, dtype=float)
        self.system = system
        self.status = status
        self.message = message
        self.nfev = nfev
        self.t_stop = float(self.t[-1]) if t_stop is None and self.t.size else t_stop
        self.method = method
        self.backend, self.backend_reason = backend, backend_reason
        self.batch_shape = tuple(batch_shape)
        self.n_steps, self.n_rejected, self.dt, self.seed = n_steps, n_rejected, dt, seed
        self.diverged_at = diverged_at
        self.n_paths = n_paths
        self.held = None if held is None else np.asarray(held, dtype=float)
        self.events = list(events or [])
        self.grid = grid
        self.kept = kept
        self.first_path = int(first_path)
        self.steps_per_column = steps_per_column
        self._signals: dict[str, np.ndarray] | None = None
        self._check_batch_axes()
        if kept is not None:
            self._check_kept()

    def _check_batch_axes(self) -> None:
        """The grid (if any) and the path axis account for ``batch_shape``."""
        if self.grid is None:
            return
        if not isinstance(self.grid, Grid):
            raise ParameterError(f"SimulationResult: grid got {self.grid!r}, expected a Grid or None",
                                 name="grid", value=self.grid)
        expected = self.grid.shape + ((self.n_paths,) if self.n_paths > 1 else ())
        if self.batch_shape != expected:
            paths = f" and {self.n_paths} paths" if self.n_paths > 1 else ""
            raise ParameterError(f"SimulationResult: batch_shape {self.batch_shape} does not match the grid "
                                 f"{self.grid.shape}{paths}, expected {expected}", name="batch_shape",
                                 value=self.batch_shape)

    def _check_kept(self) -> None:
        kept = self.kept
        if not isinstance(kept, Kept):
            raise ParameterError(f"SimulationResult: kept got {kept!r}, expected a Kept or None", name="kept",
                                 value=kept)
        if self.x.shape[0] != len(kept.states):
            raise ParameterError(f"SimulationResult: x has {self.x.shape[0]} rows for {len(kept.states)} "
                                 "kept states", name="kept", value=kept)
        self.held = None            # the kept signals were computed with the held outputs already
        self._kept_rows = {label: i for i, label in enumerate(kept.states)}

    @property
    def success(self) -> bool:
        """True when the integration reached the end of the time span."""
        return self.status == "success"

    @property
    def state_labels(self) -> list[str]:
        """Labels of the rows of ``x``, ``"block.state[i]"`` (the system's, or the kept ones)."""
        return self.system.state_labels if self.kept is None else list(self.kept.states)

    def state(self, name: str) -> np.ndarray:
        """States of a block, a subsystem, one state or one element, ``(n, n_t, *batch_shape)``.

        ``res.state("adapter")``, ``res.state("feedback_loop")`` (every state
        inside it), ``res.state("plant.x")``, ``res.state("plant.x[0]")``.

        Parameters
        ----------
        name : str
            A block, a subsystem, a state ``"block.state"`` or an element
            ``"block.state[i]"``.

        Returns
        -------
        ndarray
            ``(n, n_t, *batch_shape)``.

        Raises
        ------
        BlockflowError
            If there is no such name, or (a kept result) some of its
            elements were not kept.
        """
        where = self.system.layout.slice(name)
        if self.kept is None:
            return self.x[where]
        labels = self.system.layout.labels[where]
        missing = [label for label in labels if label not in self._kept_rows]
        if missing:
            raise BlockflowError(f"state {name!r}: {missing} were not kept; {self._kept_hint()}")
        if not labels:
            return self.x[:0]
        # A layout slice whose elements are all kept is a run of consecutive kept rows.
        first = self._kept_rows[labels[0]]
        return self.x[first:first + len(labels)]

    def _kept_hint(self) -> str:
        return (f"this result kept the states {self.kept.states} and the signals {list(self.kept.signals)} "
                "(simulate(..., keep=[...]) or select() decides what is kept)")

    def signal(self, name: str) -> np.ndarray:
        """Any output port, recomputed at every sample time.

        Parameters
        ----------
        name : str
            An output port ``"block.port"`` (or an exposed output of a subsystem).

        Returns
        -------
        ndarray
            ``(width, n_t, *batch_shape)``.

        Raises
        ------
        BlockflowError
            If there is no such output, or (a kept result) it was not kept.
        """
        leaf = self.system.resolve_signal(name)
        if self.kept is not None:
            if leaf not in self.kept.signals:
                raise BlockflowError(f"signal {name!r} was not kept; {self._kept_hint()}")
            return self.kept.signals[leaf]
        if self._signals is None:
            self._signals = self._recompute()
        return self._signals[leaf]

    def signals(self) -> dict[str, np.ndarray]:
        """Every output port by name, ``{"block.port": (width, n_t, *batch_shape)}`` (kept ones if kept)."""
        if self.kept is not None:
            return dict(self.kept.signals)
        if self._signals is None:
            self._signals = self._recompute()
        return dict(self._signals)

    def _recompute(self) -> dict[str, np.ndarray]:
        n_t = self.t.size
        if not n_t:
            return {name: np.zeros((self.system.signal_width(name), 0, *self.batch_shape))
                    for name in self.system.signal_index}
        size = int(np.prod(self.batch_shape)) if self.batch_shape else 1
        if self.system.param_batch not in (0, size):
            raise BlockflowError(f"this result's system runs {self.system.param_batch} variants, but its "
                                 f"batch shape {self.batch_shape} has {size} columns: its signals cannot be "
                                 "computed")
        times = self._evaluation_times()
        if self.batch_shape:
            # Every (time, column) pair is one column of a single batched evaluation.
            x = self.x.reshape(self.x.shape[0], n_t * size)
            held = None if self.held is None else self.held.reshape(self.held.shape[0], n_t * size)
            t = np.repeat(times, size)
            system = self.system.repeat_batch(n_t, tile=True)
        else:
            x, held, t, system = self.x, self.held, times, self.system
        values = system.signals(t, x) if held is None else system.signals(t, x, held=held)
        out = {}
        for name in self.system.signal_index:
            value = np.broadcast_to(values[name], (values[name].shape[0], n_t * size))
            out[name] = np.array(value).reshape(value.shape[0], n_t, *self.batch_shape)
        return out

    def _evaluation_times(self) -> np.ndarray:
        """The times the signals are computed at: ``t``, but ``nextafter(t, -inf)`` for the first of
        two samples at one time (a hybrid run without ``t_eval`` records both sides of a jump, the
        values before it first): that record is computed from the side before the jump throughout --
        its states, modes and held outputs, and sources that jump there (a ``Step``) too."""
        t = self.t.copy()
        if t.size > 1:
            left = np.flatnonzero(t[:-1] == t[1:])
            t[left] = np.nextafter(t[left], -np.inf)
        return t

    def _over_paths(self, name: str) -> np.ndarray:
        if self.n_paths == 1:
            raise BlockflowError(
                f"{name}: this result has no path axis (batch shape {self.batch_shape}); "
                "run simulate(..., n_paths=N) for an ensemble"
            )
        return self.get(name)

    def mean(self, name: str) -> np.ndarray:
        """Mean over the paths of a signal or state, ``(n, n_t, *batch_shape[:-1])``.

        Parameters
        ----------
        name : str
            A signal ``"block.port"`` or a state name, as for :meth:`get`.

        Raises
        ------
        BlockflowError
            If the result has no path axis (``n_paths == 1``).
        """
        return np.mean(self._over_paths(name), axis=-1)

    def std(self, name: str) -> np.ndarray:
        """Standard deviation over the paths (``ddof=1``), ``(n, n_t, *batch_shape[:-1])``.

        Parameters
        ----------
        name : str
            A signal ``"block.port"`` or a state name, as for :meth:`get`.

        Raises
        ------
        BlockflowError
            If the result has no path axis (``n_paths == 1``).
        """
        return np.std(self._over_paths(name), axis=-1, ddof=1)

    def quantile(self, name: str, q) -> np.ndarray:
        """Quantile(s) ``q`` over the paths; ``q`` first if it is an array.

        Parameters
        ----------
        name : str
            A signal ``"block.port"`` or a state name, as for :meth:`get`.
        q : float or array_like
            A number in [0, 1] or a 1-D array of them.

        Raises
        ------
        BlockflowError
            If the result has no path axis (``n_paths == 1``).
        ParameterError
            If ``q`` is not in [0, 1].
        """
        values = self._over_paths(name)
        qs = real_array(q, owner="quantile", name="q", expected="a number in [0, 1] or a 1-D array of them",
                        option=True)
        if qs.ndim > 1 or not np.all((qs >= 0) & (qs <= 1)):
            raise ParameterError(f"quantile: q got {q!r}, expected a number in [0, 1] or a 1-D array of them",
                                 name="q", value=q)
        return np.quantile(values, qs, axis=-1)

    def get(self, name: str) -> np.ndarray:
        """A signal (``"block.port"``) or a state name, whichever ``name`` is; ``(n, n_t, *batch_shape)``.

        Parameters
        ----------
        name : str
            An output port (see :meth:`signal`) or a state name (see :meth:`state`).

        Raises
        ------
        BlockflowError
            If ``name`` is neither.
        """
        try:
            return self.signal(name)
        except BlockflowError:
            pass
        try:
            return self.state(name)
        except BlockflowError:
            if self.kept is not None:
                raise BlockflowError(f"{name!r} is neither a kept output port nor a kept state; "
                                     f"{self._kept_hint()}") from None
            raise BlockflowError(
                f"{name!r} is neither an output port nor a state; output ports are "
                f"{self.system.signal_names}, stateful blocks are "
                f"{[p for p, s in self.system.layout.blocks.items() if s.stop > s.start]}"
            ) from None

    def labels_of(self, name: str) -> list[str]:
        """Legend labels for the rows :meth:`get` returns for ``name``.

        Parameters
        ----------
        name : str
            As for :meth:`get`.

        Returns
        -------
        list of str
        """
        try:
            width = self.system.signal_width(name)
            return [name] if width == 1 else [f"{name}[{i}]" for i in range(width)]
        except BlockflowError:
            return self.system.layout.labels_of(name)

    def to_dict(self) -> dict[str, np.ndarray]:
        """Plain numpy arrays by name, each ``(n_t, *batch_shape)``.

        The keys are ``"t"``, every state label and every signal (one row
        per element, ``"block.port[i]"`` for wider ports).
        """
        out = {"t": self.t.copy()}
        out.update({label: self.x[i].copy() for i, label in enumerate(self.state_labels)})
        for name, value in self.signals().items():
            if value.shape[0] == 1:
                out[name] = value[0].copy()
            else:
                out.update({f"{name}[{i}]": row.copy() for i, row in enumerate(value)})
        return out

    def select(self, keep: str | Sequence[str]) -> SimulationResult:
        """A result that keeps only some states and signals (what ``simulate(..., keep=)`` returns).

        Each name is resolved as elsewhere in this class: a block or a
        subsystem keeps all its states and all its output ports (those of
        every block inside a subsystem); a state (``"plant.x"``) or an element
        (``"plant.x[0]"``) keeps those rows; an output port (``"plant.y"``)
        or the alias of an exposed subsystem output keeps that signal. The
        signals are computed from this (full) result first, so the held
        outputs of discrete blocks are honoured; the kept result then
        answers :meth:`state`, :meth:`signal`, :meth:`get`,
        :meth:`to_dict`, :meth:`to_xarray`, :meth:`plot`, ... from what it
        kept. Selecting from a kept result selects among what it kept.

        Parameters
        ----------
        keep : str or sequence of str
            The names to keep.

        Returns
        -------
        SimulationResult
            A new result; its ``kept`` says what it holds and its ``x`` has
            only the kept rows (a copy).

        Raises
        ------
        ParameterError
            If a name is not a block, subsystem, state, element, output port
            or alias (the message lists those that exist), or (a kept
            result) nothing of it was kept.

        Examples
        --------
        >>> small = res.select(["feedback_loop.parameter_estimates", "feedback_loop.yp"])  # doctest: +SKIP
        >>> small.state("feedback_loop.parameter_estimates.theta[1]")                     # doctest: +SKIP
        """
        names = _keep_names(keep)
        states: set[str] = set()
        wanted: set[str] = set()
        for name in names:
            name_states, name_signals = self._resolve_keep(name)
            states.update(name_states)
            wanted.update(name_signals)
        if not states and not wanted:
            raise ParameterError(f"select: keep={keep!r} selects no state and no signal (the blocks named "
                                 "have neither)", name="keep", value=keep)
        layout = self.system.layout
        labels = sorted(states, key=layout.index)
        row_of = layout.index if self.kept is None else self._kept_rows.__getitem__
        rows = [row_of(label) for label in labels]
        available = self.signals() if wanted else {}
        signals = {name: np.array(value) for name, value in available.items() if name in wanted}
        return SimulationResult(
            self.t, self.x[rows], self.system, self.status, self.message, nfev=self.nfev, t_stop=self.t_stop,
            method=self.method, batch_shape=self.batch_shape, n_steps=self.n_steps,
            n_rejected=self.n_rejected, dt=self.dt, seed=self.seed, diverged_at=self.diverged_at,
            n_paths=self.n_paths, held=None, events=self.events, grid=self.grid, kept=Kept(labels, signals),
            first_path=self.first_path, steps_per_column=self.steps_per_column, backend=self.backend,
            backend_reason=self.backend_reason)

    def _resolve_keep(self, name: str) -> tuple[list[str], list[str]]:
        """The state labels and leaf signals that ``name`` stands for, among those this result holds."""
        system, layout = self.system, self.system.layout
        states: list[str] = []
        signals: list[str] = []
        found = False
        try:
            states = layout.labels_of(name)           # a block, subsystem, state or element
            found = True
        except BlockflowError:
            pass
        prefix = name + "."
        is_block = name in layout.blocks or any(path.startswith(prefix) for path in layout.blocks)
        if is_block:
            signals = [s for s in system.signal_index if s.rsplit(".", 1)[0] == name or s.startswith(prefix)]
        try:
            signals.append(system.resolve_signal(name))
            found = True
        except BlockflowError:
            pass
        if not found:
            stateful = [p for p, sl in layout.blocks.items() if sl.stop > sl.start]
            raise ParameterError(
                f"select: keep names {name!r}, which is no block, subsystem, state or output port; blocks "
                f"are {list(layout.blocks)} (with states: {stateful}), states are {list(layout.states)}, "
                f"output ports are {system.signal_names}", name="keep", value=name)
        if self.kept is None:
            return states, signals
        states = [label for label in states if label in self._kept_rows]
        signals = [leaf for leaf in signals if leaf in self.kept.signals]
        if not states and not signals:
            raise ParameterError(f"select: {name!r} was not kept; {self._kept_hint()}", name="keep",
                                 value=name)
        return states, signals

    def to_xarray(self):
        """The result as an ``xarray.Dataset``, labelled by names, times, grid values and paths.

        See :func:`blockflow.results.labelled.to_xarray` for its layout. Needs
        xarray (``pip install -e ".[labelled]"``).

        Returns
        -------
        xarray.Dataset
        """
        from .labelled import to_xarray

        return to_xarray(self)

    def to_pandas(self):
        """The result as a long ``pandas.DataFrame``: one row per (name, time, batch point).

        See :func:`blockflow.results.labelled.to_pandas` for its columns and
        how to pivot it. Needs pandas (``pip install -e ".[labelled]"``).

        Returns
        -------
        pandas.DataFrame
        """
        from .labelled import to_pandas

        return to_pandas(self)

    def plot(self, names: str | Sequence[str], ax=None, *, title: str | None = None,
             labels: Sequence[str] | None = None, ylabel: str | None = None, **line_options):
        """Plot signals or states against t; returns the matplotlib figure.

        See :func:`blockflow.plotting.plot_result`.

        Parameters
        ----------
        names : str or sequence of str
            What to plot: signals (``"block.port"``) or states (``"adapter"``).
        ax : matplotlib Axes, optional
            Where to draw; a new figure is made when omitted.
        title : str, optional
            Axes title (default: the names).
        labels : sequence of str, optional
            Legend labels, one per line, in place of the names.
        ylabel : str, optional
            The y label (default: the name when there is one, else "value").
        **line_options
            Passed to ``Axes.plot`` (``color``, ``linestyle``, ...).

        Returns
        -------
        matplotlib.figure.Figure
        """
        from .plotting import plot_result

        return plot_result(self, names, ax=ax, title=title, labels=labels, ylabel=ylabel, **line_options)

    def plot_band(self, names: str | Sequence[str], ax=None, *, k: float = 2.0, title: str | None = None,
                  labels: Sequence[str] | None = None, ylabel: str | None = None, **line_options):
        """Plot the mean over paths with a ±k·std band; see :func:`blockflow.plotting.plot_band`.

        Parameters
        ----------
        names : str or sequence of str
            What to plot: signals (``"block.port"``) or states (``"adapter"``).
        ax : matplotlib Axes, optional
            Where to draw; a new figure is made when omitted.
        k : float
            The band's half-width in standard deviations.
        title : str, optional
            Axes title (default: the names).
        labels : sequence of str, optional
            Legend labels, one per line, in place of the names.
        ylabel : str, optional
            The y label (default: the name when there is one, else "value").
        **line_options
            Passed to ``Axes.plot`` (``color``, ``linestyle``, ...).

        Returns
        -------
        matplotlib.figure.Figure
        """
        from .plotting import plot_band

        return plot_band(self, names, ax=ax, k=k, title=title, labels=labels, ylabel=ylabel, **line_options)

    def _repr_html_(self) -> str:
        """The result as HTML, what Jupyter shows (:func:`blockflow.results.notebook.result_html`)."""
        from .notebook import result_html

        return result_html(self)

    def __repr__(self) -> str:
        batch = f", batch {self.batch_shape}" if self.batch_shape else ""
        if self.grid is not None:
            batch += f" (grid {' x '.join(self.grid.names)}" + (" x path)" if self.n_paths > 1 else ")")
        kept = ""
        if self.kept is not None:
            names = self.kept.names()
            kept = (", kept: " + ", ".join(names) if len(names) <= 4 else
                    f", kept: {len(self.kept.states)} states, {len(self.kept.signals)} signals")
        return (f"SimulationResult(status={self.status!r}, method={self.method!r}, "
                f"t=[{self.t[0] if self.t.size else 0:g}, {self.t_stop:g}], {self.t.size} samples, "
                f"{self.x.shape[0]} states{batch}{kept}, nfev={self.nfev}, backend={self.backend!r})")


def _keep_names(keep) -> list[str]:
    """``keep`` as a non-empty list of names."""
    names = [keep] if isinstance(keep, str) else keep
    if not isinstance(names, (list, tuple)) or not names or not all(isinstance(n, str) for n in names):
        raise ParameterError(f"select: keep got {keep!r}, expected a name (a block, state or output port "
                             "such as 'plant' or 'plant.y') or a non-empty list of them", name="keep",
                             value=keep)
    return list(names)
