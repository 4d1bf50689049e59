"""Runs for the page: the request checked as data, the simulation in a worker process, the reply.

``simulate`` has no progress callback and no way to stop a run from outside,
so the server runs it in a separate process (:class:`Worker`, started ahead
of time so that the imports are paid once): progress comes back through a
pipe (the worker's ``progress=True`` bar is read from its stderr), and
*Cancel* terminates the process, after which a fresh one is started. The
server's own process never runs a model, and a diverging or slow run does
not block it.
"""

from __future__ import annotations

import math
import multiprocessing
import re
import sys
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from ...errors import BlockflowError, ParameterError
from ..run_options import run_options

_REQUEST = ("t_end", "method", "signals", "sweep")
_BAR = re.compile(r"t = (\S+) / (\S+)")


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _numbers(value: Any) -> bool:
    return _number(value) or (isinstance(value, list) and bool(value) and all(_numbers(v) for v in value))


def run_request(request: Any, settings: Mapping[str, Any], signals: list[str]) -> tuple[dict, list[str]]:
    """The keywords of :func:`blockflow.simulate` and the names to plot, from the page's Run request.

    Parameters
    ----------
    request : dict
        ``t_end`` (a number, optional), ``method`` (a name, optional),
        ``signals`` (a list of names the diagram can plot; empty: its default),
        ``sweep`` (``{"block.param": [v1, v2, ...]}``: one variant per value).
    settings : mapping
        The file's run settings (``tspan``, ``rtol``, ...), which the request
        overrides as ``blockflow run``'s options do.
    signals : list of str
        What the diagram can plot (:func:`blockflow.io.serve.view.plot_names`).

    Returns
    -------
    options : dict
    names : list of str

    Raises
    ------
    ParameterError
        Anything that is not what the keys above hold.
    """
    if not isinstance(request, dict):
        raise ParameterError(f"run: got {request!r:.60}, expected a dict with {', '.join(_REQUEST)}", name="run",
                             value=request)
    unknown = [k for k in request if k not in _REQUEST]
    if unknown:
        raise ParameterError(f"run: unknown key {unknown[0]!r}; expected {', '.join(_REQUEST)}", name=unknown[0],
                             value=request[unknown[0]])
    t_end, method = request.get("t_end"), request.get("method") or None
    if t_end is not None and not _number(t_end):
        raise ParameterError(f"run: t_end got {t_end!r:.40}, expected a finite number of seconds", name="t_end",
                             value=t_end)
    if method is not None and not (isinstance(method, str) and method.isidentifier()):
        raise ParameterError(f"run: method got {method!r:.40}, expected a method name such as 'RK45'",
                             name="method", value=method)
    names = request.get("signals") or []
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ParameterError(f"run: signals got {names!r:.60}, expected a list of names", name="signals", value=names)
    for name in names:
        if name not in signals:
            raise ParameterError(f"run: {name!r} is no signal or state of the diagram; expected one of "
                                 f"{signals[:8]}...", name="signals", value=name)
    sweep = request.get("sweep") or {}
    if not isinstance(sweep, dict):
        raise ParameterError(f"run: sweep got {sweep!r:.60}, expected a dict 'block.param' -> [values]",
                             name="sweep", value=sweep)
    sets = {}
    for key, value in sweep.items():
        if "." not in key or not _numbers(value):
            raise ParameterError(f"run: sweep {key!r}: {value!r:.60}; expected 'block.param': a number or a list "
                                 "of numbers, e.g. 'feedback_loop.parameter_estimates.gamma': [1.5, 3.35]",
                                 name=key, value=value)
        sets[key] = np.asarray(value, dtype=float) if isinstance(value, list) else float(value)
    return run_options(settings, t_end=t_end, method=method, sets=sets), names


def _clean(values: np.ndarray) -> list:
    """Numbers for JSON: a value that is not finite (a column past its divergence) becomes null."""
    return [float(v) if math.isfinite(v) else None for v in values.tolist()]


def _variant_names(options: dict, n: int) -> list[str]:
    swept = [(k, np.asarray(v)) for k, v in (options.get("params") or {}).items() if np.ndim(v) == 1]
    return [", ".join(f"{k.rsplit('.', 1)[-1]}={v[i]:g}" for k, v in swept if len(v) == n) for i in range(n)]


def result_reply(res, names: list[str], options: dict) -> dict:
    """A :class:`~blockflow.SimulationResult` as the page plots it: t and one line per row and variant.

    Parameters
    ----------
    res : SimulationResult
    names : list of str
        Signals or states; empty: the exposed outputs, else every state.
    options : dict
        The run's keywords (the swept values name the variants).

    Returns
    -------
    dict
        ``status``, ``message``, ``t_stop``, ``method``, ``t``, ``series``
        (``label``, ``name``, ``row``, ``variant``, ``values``), ``events``
        (``t``, ``name``, ``index``).
    """
    if not names:
        names = list(dict.fromkeys(label.rsplit("[", 1)[0] for label in res.state_labels))
    variants = int(np.prod(res.batch_shape)) if res.batch_shape else 1
    tags = _variant_names(options, variants) if variants > 1 else [""]
    series = []
    for name in names:
        values = np.asarray(res.get(name))
        labels = res.labels_of(name)
        flat = values.reshape(values.shape[0], values.shape[1], variants)
        for row, label in enumerate(labels):
            for k in range(variants):
                tag = f" ({tags[k]})" if tags[k] else (f" [{k}]" if variants > 1 else "")
                series.append({"label": label + tag, "name": name, "row": row,
                               "variant": k if variants > 1 else None, "values": _clean(flat[row, :, k])})
    events = [{"t": float(e.t), "name": str(e.name), "index": None if e.index is None else int(e.index)}
              for e in res.events]
    return {"status": res.status, "message": res.message, "t_stop": float(res.t_stop), "method": res.method,
            "t": _clean(res.t), "series": series, "events": events, "batch": variants}


class _BarReader:
    """The worker's stderr: each progress bar line is sent to the server as the time it reached."""

    def __init__(self, conn) -> None:
        self.conn = conn

    def write(self, text: str) -> int:
        found = _BAR.findall(text)
        if found:
            self.conn.send(("progress", float(found[-1][0]), float(found[-1][1])))
        return len(text)

    def flush(self) -> None:
        pass


def _serve_runs(conn) -> None:
    """The worker process's loop: a job in, progress and one reply out (or the error's text)."""
    from ...model.diagram import Diagram
    from ...simulate import simulate

    sys.stderr = _BarReader(conn)
    while True:
        job = conn.recv()
        if job is None:
            return
        data, options, names = job
        start = time.perf_counter()
        try:
            res = simulate(Diagram.from_dict(data), **{**options, "progress": True})
            reply = result_reply(res, names, options)
            reply["simulate_s"] = time.perf_counter() - start
            conn.send(("done", reply))
        except BlockflowError as exc:
            conn.send(("error", type(exc).__name__, " ".join(str(exc).split())))
        except Exception as exc:            # a block's own bug: reported, and the worker lives on
            conn.send(("error", type(exc).__name__, f"{type(exc).__name__}: {exc}"))


class Worker:
    """One process that runs simulations for the server, one at a time; :meth:`cancel` ends it.

    Start it early: the process imports blockflow (seconds) before its
    first job.
    """

    def __init__(self) -> None:
        context = multiprocessing.get_context("spawn")   # no fork of a threaded server
        self.conn, child = context.Pipe()
        self.process = context.Process(target=_serve_runs, args=(child,), daemon=True, name="blockflow-run")
        self.process.start()
        child.close()

    def run(self, data: dict, options: dict, names: list[str], on_progress) -> tuple[str, Any]:
        """Run one job; call ``on_progress(t, t1)`` as it goes; return ``("done", reply)`` or ``("error", kind,
        message)``, or ``("cancelled", None)`` when :meth:`cancel` ended it.

        Parameters
        ----------
        data : dict
        options : dict
        names : list of str
        on_progress : callable

        Returns
        -------
        tuple
        """
        try:
            self.conn.send((data, options, names))
            while True:
                message = self.conn.recv()
                if message[0] == "progress":
                    on_progress(message[1], message[2])
                else:
                    return message
        except (EOFError, OSError, BrokenPipeError):
            return ("cancelled", None)

    def cancel(self) -> None:
        """End the process (and with it a run in progress)."""
        if self.process.is_alive():
            self.process.terminate()
        self.process.join(timeout=5)
        self.conn.close()

    def close(self) -> None:
        """Stop the process when it is idle, or end it."""
        try:
            self.conn.send(None)
            self.process.join(timeout=2)
        except (OSError, BrokenPipeError):
            pass
        self.cancel()
