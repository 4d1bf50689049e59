"""The JSON API of ``blockflow serve``: a :class:`Session` (one diagram file) and its request handlers.

Every handler takes the decoded JSON body (plain data) and returns plain
data; nothing here knows about HTTP, so the tests call the handlers
directly. A refused request raises :class:`~blockflow.errors.BlockflowError`
(its class and message are what the page shows). The requests:

==========================  ==========================================================
``GET  /api/diagram``       the view (:func:`~blockflow.io.serve.view.graph_view`)
``GET  /api/palette``       the registered block types: signature, summary, ports
``POST /api/edit``          ``{"op": ..., ...}``: one edit (:data:`EDITS`), the new view
``POST /api/save``          ``{"name": optional new file name}``: write the file
``POST /api/run``           ``{"t_end", "method", "signals", "sweep"}``: start a run
``GET  /api/run/ID``        its state: progress, then the reply (status, series, events)
``POST /api/run/ID/cancel`` end it
==========================  ==========================================================
"""

from __future__ import annotations

import copy
import itertools
import threading
import time
from pathlib import Path
from typing import Any

from ...errors import BlockflowError
from ...model.diagram import Diagram
from ..files import dumps, load
from .edits import (
    add_block,
    clear_positions,
    connect,
    disconnect,
    remove_block,
    set_args,
    set_layout,
    set_value,
)
from .runs import Worker, run_request
from .view import graph_view, plot_names

#: Edit operations: the request keys each takes (``op`` aside), and the function.
EDITS = {
    "set_value": (("path", "section", "name", "value"), set_value),
    "set_args": (("path", "args"), set_args),
    "add": (("parent", "name", "type", "args"), add_block),
    "remove": (("path",), remove_block),
    "connect": (("src", "dst"), connect),
    "disconnect": (("src", "dst"), disconnect),
    "layout": (("positions", "collapsed"), set_layout),
    "relayout": ((), clear_positions),
}
_SUFFIXES = (".json", ".yaml", ".yml")


def palette() -> list[dict]:
    """The registered block types for the page's "add block" list.

    Returns
    -------
    list of dict
        ``type``, ``signature`` (``"Gain(k, width=None)"``), ``summary``, ``module``.
    """
    from ..catalog import describe
    from ..registry import registered_blocks

    out = []
    for name, cls in sorted(registered_blocks().items()):
        info = describe(name, cls)
        out.append({"type": name, "signature": info.signature, "summary": info.summary,
                    "module": cls.__module__})
    return out


def edit(data: dict, request: Any) -> dict:
    """Apply one edit request to file data; return the new data.

    Parameters
    ----------
    data : dict
    request : dict
        ``{"op": "set_value", "path": ..., ...}``, keys as :data:`EDITS` lists
        (an ``add`` without ``parent`` or ``args`` adds at the top with none).

    Returns
    -------
    dict

    Raises
    ------
    BlockflowError
        An unknown op or key, or the edit's own refusal.
    """
    if not isinstance(request, dict) or request.get("op") not in EDITS:
        op = request.get("op") if isinstance(request, dict) else request
        raise BlockflowError(f"edit: op {op!r:.40}, expected one of {', '.join(EDITS)}")
    keys, change = EDITS[request["op"]]
    unknown = [k for k in request if k != "op" and k not in keys]
    if unknown:
        raise BlockflowError(f"edit {request['op']}: unknown key {unknown[0]!r}; expected {', '.join(keys)}")
    optional = {"add": {"parent": "", "args": {}}, "layout": {"positions": None, "collapsed": None}}
    values = {**optional.get(request["op"], {}), **{k: v for k, v in request.items() if k != "op"}}
    missing = [k for k in keys if k not in values]
    if missing:
        raise BlockflowError(f"edit {request['op']}: missing {missing[0]!r}; it takes {', '.join(keys)}")
    return change(data, *(values[k] for k in keys))


def save_path(current: Path, name: Any) -> Path:
    """Where Save writes: the served file, or a new file name in its folder.

    Parameters
    ----------
    current : Path
        The served file.
    name : str or None
        A file name (no folder) ending in .json, .yaml or .yml.

    Returns
    -------
    Path

    Raises
    ------
    BlockflowError
        A name with a folder in it, or another suffix.
    """
    if name in (None, ""):
        return current
    if not isinstance(name, str) or Path(name).name != name or name.startswith("."):
        raise BlockflowError(f"save: name {name!r:.60}, expected a plain file name (no folder) such as "
                             "'rohrs_edited.json'; files are written beside the served file")
    if Path(name).suffix.lower() not in _SUFFIXES:
        raise BlockflowError(f"save: name {name!r}: expected a suffix among {', '.join(_SUFFIXES)}")
    return current.parent / name


class Session:
    """The diagram a server edits and runs: its file data, its file and its runs.

    Parameters
    ----------
    path : str or Path
        The diagram file (loaded now; a bad file raises ``FileFormatError``).
    worker : bool
        Start the run worker process now (False: at the first run).
    """

    def __init__(self, path: str | Path, *, worker: bool = True) -> None:
        self.path = Path(path)
        self.data = load(self.path).to_dict()
        self.saved = copy.deepcopy(self.data)
        self.lock = threading.Lock()
        self.runs: dict[int, dict] = {}
        self.ids = itertools.count(1)
        self.worker: Worker | None = Worker() if worker else None

    # -- the diagram ---------------------------------------------------------------------------
    def view(self) -> dict:
        """The view of the current diagram, with the file's name and whether it has unsaved edits.

        Returns
        -------
        dict
            :func:`~blockflow.io.serve.view.graph_view` plus ``file``, ``folder`` and ``dirty``.
        """
        with self.lock:
            data = self.data
        out = graph_view(data)
        out.update(file=self.path.name, folder=str(self.path.parent), dirty=data != self.saved)
        return out

    def edit(self, request: Any) -> dict:
        """Apply an edit (see :func:`edit`) and return the new view.

        Parameters
        ----------
        request : dict

        Returns
        -------
        dict
            The view (:meth:`view`); a refused edit raises and changes nothing.
        """
        with self.lock:
            self.data = edit(self.data, request)
        return self.view()

    def save(self, request: Any) -> dict:
        """Write the diagram: ``{"name": None}`` to its file, ``{"name": "new.json"}`` beside it.

        Parameters
        ----------
        request : dict

        Returns
        -------
        dict
            ``saved`` (the path written) and ``file`` (its name, now the served file).
        """
        if not isinstance(request, dict) or set(request) - {"name"}:
            raise BlockflowError("save: expected {\"name\": a new file name, or null for the served file}")
        target = save_path(self.path, request.get("name"))
        with self.lock:
            data = self.data
            text = dumps(data, "yaml" if target.suffix.lower() != ".json" else "json", f"save {target.name!r}")
            target.write_text(text, encoding="utf-8")
            self.path, self.saved = target, copy.deepcopy(data)
        return {"saved": str(target), "file": target.name}

    # -- runs ----------------------------------------------------------------------------------
    def start_run(self, request: Any) -> dict:
        """Check a Run request and start it in the worker.

        Parameters
        ----------
        request : dict
            See :func:`~blockflow.io.serve.runs.run_request`.

        Returns
        -------
        dict
            ``{"run": id}``.

        Raises
        ------
        BlockflowError
            A bad request (nothing runs), or a run already in progress.
        """
        with self.lock:
            data = copy.deepcopy(self.data)
            if any(r["state"] == "running" for r in self.runs.values()):
                raise BlockflowError("run: a run is in progress; wait for it or cancel it first")
            diagram = Diagram.from_dict(data)
            options, names = run_request(request, diagram.settings, plot_names(diagram))
            run_id = next(self.ids)
            if self.worker is None:
                self.worker = Worker()
            record = {"id": run_id, "state": "running", "t": None, "t1": float(options["tspan"][1]),
                      "started": time.perf_counter(), "worker": self.worker}
            self.runs = {run_id: record}          # the page shows one run; older ones are dropped
        threading.Thread(target=self._run, args=(record, data, request), daemon=True).start()
        return {"run": run_id}

    def _run(self, record: dict, data: dict, request: dict) -> None:
        def progress(t: float, t1: float) -> None:
            record["t"], record["t1"] = t, t1

        outcome = record["worker"].run(data, request, progress)
        record["server_s"] = time.perf_counter() - record["started"]
        if outcome[0] == "done":
            record.update(state="done", reply=outcome[1])
        elif outcome[0] == "error":
            record.update(state="error", error={"kind": outcome[1], "message": outcome[2]})
        else:
            record.update(state="cancelled")

    def run_state(self, run_id: int) -> dict:
        """The state of run ``run_id``.

        Parameters
        ----------
        run_id : int

        Returns
        -------
        dict
            ``state``: ``running`` (with ``t``, ``t1``, ``elapsed_s``), ``done``
            (with ``reply`` and ``server_s``), ``error`` (with ``error``) or ``cancelled``.
        """
        record = self.runs.get(run_id)
        if record is None:
            raise BlockflowError(f"run {run_id}: no such run (the page shows the latest run only)")
        out = {k: v for k, v in record.items() if k not in ("worker", "started")}
        if record["state"] == "running":
            out["elapsed_s"] = time.perf_counter() - record["started"]
        return out

    def cancel(self, run_id: int) -> dict:
        """End run ``run_id``: its worker process is ended, and a fresh one started for the next run.

        Parameters
        ----------
        run_id : int

        Returns
        -------
        dict
            ``{"state": ...}``: ``cancelled``, or the state of a run that had already ended.
        """
        record = self.runs.get(run_id)
        if record is None:
            raise BlockflowError(f"cancel {run_id}: no such run")
        if record["state"] == "running" and record.get("worker") is not None:
            old = record["worker"]
            self.worker = None
            old.cancel()
            self.worker = Worker()
        return {"state": "cancelled" if record["state"] in ("running", "cancelled") else record["state"]}

    def close(self) -> None:
        """End the worker process."""
        if self.worker is not None:
            self.worker.close()
