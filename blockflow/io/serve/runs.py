"""Runs for the page: the request checked as data, the simulation in a worker process, the reply.

``simulate`` has no progress callback and no way to stop a run from outside,
so the server runs it in a separate process (:class:`Worker`, a fresh Python
started ahead of time so that the imports are paid once; jobs and replies
are JSON lines on its stdin and stdout): progress comes back on the same
pipe (the worker's ``progress=True`` bar is read from its stderr), and
*Cancel* terminates the process, after which a fresh one is started. The
server's own process never runs a model, and a diverging or slow run does
not block it.
"""

from __future__ import annotations

import math
import re
import sys
import time
from collections.abc import Mapping
from pathlib import Path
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

    def __init__(self, send) -> None:
        self.send = send

    def write(self, text: str) -> int:
        found = _BAR.findall(text)
        if found:
            self.send({"progress": [float(found[-1][0]), float(found[-1][1])]})
        return len(text)

    def flush(self) -> None:
        pass


#: The worker's last diagram: (its data as canonical JSON, the Diagram), so that runs of an unchanged diagram
#: reuse its compiled system (simulate keeps it on the Diagram).
_last: list = [None, None]


def _diagram(data: dict):
    import json

    from ...model.diagram import Diagram

    key = json.dumps(data, sort_keys=True)
    if _last[0] != key:
        _last[:] = [key, Diagram.from_dict(data)]
    return _last[1]


def _job(job: dict) -> dict:
    """One run in the worker: the request checked again (it is data), simulated, the reply."""
    from ...simulate import simulate
    from .view import plot_names

    start = time.perf_counter()
    try:
        diagram = _diagram(job["data"])
        options, names = run_request(job["request"], diagram.settings, plot_names(diagram))
        res = simulate(diagram, **{**options, "progress": True})
        reply = result_reply(res, names, options)
        reply["simulate_s"] = time.perf_counter() - start
        return {"done": reply}
    except BlockflowError as exc:
        return {"error": [type(exc).__name__, " ".join(str(exc).split())]}
    except Exception as exc:            # a block's own bug: reported, and the worker lives on
        return {"error": [type(exc).__name__, f"{type(exc).__name__}: {exc}"]}


def worker_main() -> None:
    """The worker process (``python -m blockflow.io.serve.runs MODULE ...``): JSON lines in, JSON lines out.

    The modules named on the command line are imported first: those that
    registered the server's own blocks and functions. Anything a block
    prints goes to stderr; stdout carries the replies only.
    """
    import importlib
    import json
    import os

    out = os.fdopen(os.dup(sys.stdout.fileno()), "w", encoding="utf-8")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())

    def send(message: dict) -> None:
        out.write(json.dumps(message, allow_nan=False) + "\n")
        out.flush()

    for name in sys.argv[1:]:
        try:
            importlib.import_module(name)
        except ImportError as exc:           # its blocks stay unknown; a file that needs them says so
            print(f"blockflow serve: worker: cannot import {name}: {exc}", file=sys.stderr)
    import blocks  # noqa: F401  (the library, imported before the first job)

    sys.stderr = _BarReader(send)
    for line in sys.stdin:
        send(_job(json.loads(line)))


def _user_modules() -> list[str]:
    """The modules that registered blocks or functions beyond blockflow's library (the worker imports them)."""
    from .. import registry

    found = {cls.__module__ for cls in registry.registered_blocks().values()}
    found |= {getattr(f, "__module__", None) or "" for f in registry._functions.values()}
    return sorted(m for m in found if m and m != "__main__" and m.split(".")[0] not in ("blockflow", "blocks"))


class Worker:
    """One process that runs simulations for the server, one at a time; :meth:`cancel` ends it.

    It is a fresh Python (``python -m blockflow.io.serve.runs``) on the
    server's ``sys.path``, which imports blockflow and the modules that
    registered the server's own blocks, then reads jobs as JSON lines. Start
    it early: the imports take seconds.
    """

    def __init__(self) -> None:
        import os
        import subprocess

        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in [str(Path(__file__).resolve().parents[3]), *sys.path] if p)
        self.process = subprocess.Popen([sys.executable, "-m", "blockflow.io.serve.runs", *_user_modules()],
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, text=True,
                                        encoding="utf-8")

    def run(self, data: dict, request: dict, on_progress) -> tuple[str, Any]:
        """Run one job; call ``on_progress(t, t1)`` as it goes.

        Parameters
        ----------
        data : dict
            The diagram as file data.
        request : dict
            The Run request (see :func:`run_request`).
        on_progress : callable

        Returns
        -------
        tuple
            ``("done", reply)``, ``("error", kind, message)``, or
            ``("cancelled", None)`` when :meth:`cancel` ended the process.
        """
        import json

        try:
            self.process.stdin.write(json.dumps({"data": data, "request": request}) + "\n")
            self.process.stdin.flush()
            for line in self.process.stdout:
                message = json.loads(line)
                if "progress" in message:
                    on_progress(*message["progress"])
                elif "done" in message:
                    return ("done", message["done"])
                else:
                    return ("error", *message["error"])
        except (OSError, ValueError):      # the pipe closed under us: the process was ended
            pass
        return ("cancelled", None)

    def cancel(self) -> None:
        """End the process (and with it a run in progress)."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=5)
            except Exception:
                self.process.kill()
                self.process.wait()
        for stream in (self.process.stdin, self.process.stdout):
            try:
                stream.close()
            except OSError:
                pass

    def close(self) -> None:
        """Stop the process: end of input when it is idle, else it is ended."""
        try:
            self.process.stdin.close()
            self.process.wait(timeout=2)
        except Exception:
            pass
        self.cancel()


if __name__ == "__main__":
    worker_main()
