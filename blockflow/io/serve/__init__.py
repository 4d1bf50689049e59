"""``blockflow serve``: a diagram file in the browser -- laid out, edited, run and plotted, on this machine only.

* :mod:`~blockflow.io.serve.server` -- the HTTP server (127.0.0.1 only) and what it refuses;
* :mod:`~blockflow.io.serve.api` -- the JSON API: a :class:`~blockflow.io.serve.api.Session` and its handlers;
* :mod:`~blockflow.io.serve.view` -- what the page draws (blocks, ports, wires, subsystems);
* :mod:`~blockflow.io.serve.edits` -- the edits, as functions of file data;
* :mod:`~blockflow.io.serve.runs` -- run requests, the worker process, the reply the page plots;
* :mod:`~blockflow.io.serve.layout` -- the automatic layout.

The page (``static/``) uses two vendored JavaScript libraries, Drawflow and
uPlot (MIT licences in ``static/vendored/``), with plain ``<script>`` tags.
"""

from __future__ import annotations

from pathlib import Path


def serve(path: str | Path, port: int = 0, *, open_browser: bool = False, quiet: bool = True) -> None:
    """Serve the diagram file ``path`` to a browser on this machine until Ctrl-C.

    Prints the page's address (``http://127.0.0.1:PORT/``).

    Parameters
    ----------
    path : str or Path
        A diagram file (.json, .yaml); Save writes it back.
    port : int
        0 (the default): a free port.
    open_browser : bool
        Open the page in the default browser.
    quiet : bool
        False logs every request on stderr.

    Raises
    ------
    BlockflowError
        A bad file (``FileFormatError``), or a port that cannot be used.
    """
    from .server import Server

    server = Server(path, port, quiet=quiet)
    print(f"blockflow serve: {path} at {server.url} (Ctrl-C stops)", flush=True)
    if open_browser:
        import webbrowser

        webbrowser.open(server.url)
    try:
        server.serve_forever()
    finally:
        server.close()
