"""SimulationResult: named access to the states and signals of a run."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import BlockflowError, ParameterError
from ..model.checks import real_array


class SimulationResult:
    """The outcome of :func:`blockflow.simulate`.

    :func:`blockflow.simulate` makes it; every constructor argument is kept
    as the attribute of the same name.

    Parameters
    ----------
    t : ndarray, (n_t,)
        Sample times.
    x : ndarray, (n_states, n_t, *batch_shape)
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
    """

    def __init__(self, t, x, system, status: str, message: str, *, nfev: int = 0,
                 t_stop: float | None = None, method: str = "", batch_shape: tuple[int, ...] = (),
                 n_steps: int | None = None, n_rejected: int = 0, dt: float | None = None,
                 seed: int | None = None, diverged_at=None, n_paths: int = 1, held=None,
                 events=None) -> None:
        self.t = np.asarray(t, dtype=float)
        self.x = np.asarray(x, dtype=float)
        self.system = system
        self.status = status
        self.message = message
        self.nfev = nfev
        self.t_stop = float(self.t[-1]) if t_stop is None and self.t.size else t_stop
        self.method = method
        self.batch_shape = tuple(batch_shape)
        self.n_steps, self.n_rejected, self.dt, self.seed = n_steps, n_rejected, dt, seed
        self.diverged_at = diverged_at
        self.n_paths = n_paths
        self.held = None if held is None else np.asarray(held, dtype=float)
        self.events = list(events or [])
        self._signals: dict[str, np.ndarray] | None = None

    @property
    def success(self) -> bool:
        """True when the integration reached the end of the time span."""
        return self.status == "success"

    @property
    def state_labels(self) -> list[str]:
        """Labels of the rows of ``x``, ``"block.state[i]"`` (the system's)."""
        return self.system.state_labels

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
        """
        return self.x[self.system.layout.slice(name)]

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
        """
        leaf = self.system.resolve_signal(name)
        if self._signals is None:
            self._signals = self._recompute()
        return self._signals[leaf]

    def signals(self) -> dict[str, np.ndarray]:
        """Every output port by name, ``{"block.port": (width, n_t)}``."""
        if self._signals is None:
            self._signals = self._recompute()
        return dict(self._signals)

    def _recompute(self) -> dict[str, np.ndarray]:
        n_t = self.t.size
        if not n_t:
            return {name: np.zeros((self.system.signal_width(name), 0, *self.batch_shape))
                    for name in self.system.signal_index}
        size = int(np.prod(self.batch_shape)) if self.batch_shape else 1
        if self.batch_shape:
            # Every (time, column) pair is one column of a single batched evaluation.
            x = self.x.reshape(self.x.shape[0], n_t * size)
            held = None if self.held is None else self.held.reshape(self.held.shape[0], n_t * size)
            t = np.repeat(self.t, size)
            system = self.system.repeat_batch(n_t, tile=True)
        else:
            x, held, t, system = self.x, self.held, self.t, self.system
        values = system.signals(t, x) if held is None else system.signals(t, x, held=held)
        out = {}
        for name in self.system.signal_index:
            value = np.broadcast_to(values[name], (values[name].shape[0], n_t * size))
            out[name] = np.array(value).reshape(value.shape[0], n_t, *self.batch_shape)
        return out

    def _over_paths(self, name: str) -> np.ndarray:
        if self.n_paths == 1:
            raise BlockflowError(
                f"{name}: this result has no path axis (batch shape {self.batch_shape}); "
                "run simulate(..., n_paths=N) for an ensemble"
            )
        return self.get(name)

    def mean(self, name: str) -> np.ndarray:
        """Mean over the paths of a signal or state, ``(n, n_t[, n_variants])``.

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
        """Standard deviation over the paths (with ``ddof=1``), ``(n, n_t[, n_variants])``.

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

    def __repr__(self) -> str:
        batch = f", batch {self.batch_shape}" if self.batch_shape else ""
        return (f"SimulationResult(status={self.status!r}, method={self.method!r}, "
                f"t=[{self.t[0] if self.t.size else 0:g}, {self.t_stop:g}], {self.t.size} samples, "
                f"{self.x.shape[0]} states{batch}, nfev={self.nfev})")
