"""The HTTP server of ``blockflow serve``: the page's files and the JSON API, for this machine only.

What it refuses, and why:

* it binds 127.0.0.1 only, and answers no client from another address;
* a request whose ``Host`` is not ``127.0.0.1:PORT`` or ``localhost:PORT``
  (a DNS-rebinding page that renamed itself to 127.0.0.1);
* a POST that is cross-origin (an ``Origin`` or ``Sec-Fetch-Site`` that is
  not this server's), or not ``application/json`` (which a form on another
  site could send without a preflight), or over :data:`MAX_BODY` bytes;
* JSON with ``NaN`` or ``Infinity``, and any body that is not the data a
  handler expects (the file format's rules; see :mod:`blockflow.io.serve.api`).

The page may load nothing from elsewhere: every response carries a
``Content-Security-Policy`` of ``'self'`` only, and the scripts are the
files in ``static/`` (vendored, with their licences). No request runs code:
expressions are parsed by :mod:`blockflow.io.expressions`, which never
evaluates Python.
"""

from __future__ import annotations

import json
import mimetypes
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from ...errors import BlockflowError
from .api import Session, palette

STATIC = Path(__file__).with_name("static")
#: The largest request body accepted, in bytes.
MAX_BODY = 4_000_000
_LOCAL = ("127.0.0.1", "::1", "::ffff:127.0.0.1")
_POLICY = ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; "
           "connect-src 'self'; frame-ancestors 'none'; base-uri 'none'; form-action 'none'")


class Refused(Exception):
    """A request the server does not answer: the HTTP status and why."""

    def __init__(self, status: int, reason: str) -> None:
        super().__init__(reason)
        self.status, self.reason = status, reason


def _no_constants(name: str) -> Any:
    raise ValueError(f"{name} is not a number a request may hold")


def decode_body(raw: bytes) -> Any:
    """A request body as data: strict JSON (no NaN, no Infinity), or :class:`Refused`.

    Parameters
    ----------
    raw : bytes

    Returns
    -------
    object
    """
    try:
        return json.loads(raw.decode("utf-8") or "null", parse_constant=_no_constants)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise Refused(400, f"the body is not strict JSON: {exc}") from None


def check_origin(host: str | None, origin: str | None, fetch_site: str | None, port: int, method: str) -> None:
    """Refuse a request not addressed to this server by name, or a POST from another origin.

    Parameters
    ----------
    host, origin, fetch_site : str or None
        The ``Host``, ``Origin`` and ``Sec-Fetch-Site`` headers.
    port : int
        The server's port.
    method : str
        ``"GET"`` or ``"POST"``.

    Raises
    ------
    Refused
    """
    allowed = {f"127.0.0.1:{port}", f"localhost:{port}"}
    if host not in allowed:
        raise Refused(403, f"Host {host!r} refused: this server answers only to {sorted(allowed)}")
    if method == "POST":
        if origin is not None and origin not in {f"http://{a}" for a in allowed}:
            raise Refused(403, f"cross-origin POST from {origin!r} refused")
        if fetch_site not in (None, "same-origin", "none"):
            raise Refused(403, f"POST with Sec-Fetch-Site {fetch_site!r} refused")


class Handler(BaseHTTPRequestHandler):
    """One request: a static file or an API call (see :mod:`blockflow.io.serve.api`)."""

    server_version = "blockflow-serve"
    session: Session          # set on the class the server makes
    quiet = True

    def log_message(self, format: str, *args) -> None:         # noqa: A002 (the base class's name)
        if not self.quiet:
            super().log_message(format, *args)

    # -- the checks every request passes ---------------------------------------------------------
    def _check(self, method: str) -> None:
        if self.client_address[0] not in _LOCAL:
            raise Refused(403, f"client {self.client_address[0]} refused: only this machine may connect")
        check_origin(self.headers.get("Host"), self.headers.get("Origin"), self.headers.get("Sec-Fetch-Site"),
                     self.server.server_address[1], method)

    def _send(self, status: int, body: bytes, kind: str) -> None:
        self.send_response(status)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("Content-Security-Policy", _POLICY)
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")
        self.end_headers()
        self.wfile.write(body)

    def _json(self, status: int, data: Any) -> None:
        self._send(status, json.dumps(data, allow_nan=False).encode(), "application/json")

    def _answer(self, method: str) -> None:
        try:
            self._check(method)
            path = urlsplit(self.path).path
            if method == "GET" and not path.startswith("/api/"):
                return self._static(path)
            body = self._body() if method == "POST" else None
            self._json(200, self._api(method, path, body))
        except Refused as no:
            self._json(no.status, {"error": {"kind": "Refused", "message": no.reason}})
        except BlockflowError as err:
            self._json(400, {"error": {"kind": type(err).__name__, "message": " ".join(str(err).split())}})

    def do_GET(self) -> None:        # noqa: N802 (http.server's names)
        self._answer("GET")

    def do_POST(self) -> None:       # noqa: N802
        self._answer("POST")

    def _body(self) -> Any:
        kind = (self.headers.get("Content-Type") or "").split(";")[0].strip().lower()
        if kind != "application/json":
            raise Refused(415, f"Content-Type {kind!r} refused: expected application/json")
        try:
            size = int(self.headers.get("Content-Length") or 0)
        except ValueError:
            raise Refused(400, "Content-Length is not a number") from None
        if size < 0 or size > MAX_BODY:
            raise Refused(413, f"a body of {size} bytes refused: at most {MAX_BODY}")
        return decode_body(self.rfile.read(size))

    # -- what is served ------------------------------------------------------------------------------
    def _static(self, path: str) -> None:
        name = "index.html" if path in ("/", "/index.html") else path.removeprefix("/static/")
        target = (STATIC / name).resolve()
        if not path.startswith(("/static/", "/index.html")) and path != "/":
            raise Refused(404, f"no page {path!r}")
        if STATIC.resolve() not in target.parents or not target.is_file():
            raise Refused(404, f"no file {path!r}")
        kind = mimetypes.guess_type(target.name)[0] or "application/octet-stream"
        if kind.startswith("text/") or kind.endswith("javascript"):
            kind += "; charset=utf-8"
        self._send(200, target.read_bytes(), kind)

    def _api(self, method: str, path: str, body: Any) -> Any:
        session = self.session
        parts = path.strip("/").split("/")[1:]
        if method == "GET" and parts == ["diagram"]:
            return session.view()
        if method == "GET" and parts == ["palette"]:
            return palette()
        if method == "POST" and parts == ["edit"]:
            return session.edit(body)
        if method == "POST" and parts == ["save"]:
            return session.save(body)
        if method == "POST" and parts == ["run"]:
            return session.start_run(body)
        if len(parts) >= 2 and parts[0] == "run" and parts[1].isdigit():
            if method == "GET" and len(parts) == 2:
                return session.run_state(int(parts[1]))
            if method == "POST" and parts[2:] == ["cancel"]:
                return session.cancel(int(parts[1]))
        raise Refused(404, f"no API {method} {path!r}")


class Server:
    """``blockflow serve``: a :class:`Session` behind a threading HTTP server on 127.0.0.1.

    Parameters
    ----------
    path : str or Path
        The diagram file.
    port : int
        0 (the default): a free port chosen by the system.
    quiet : bool
        False logs each request on stderr.

    Attributes
    ----------
    url : str
        ``http://127.0.0.1:PORT/``.
    """

    def __init__(self, path: str | Path, port: int = 0, *, quiet: bool = True) -> None:
        if not isinstance(port, int) or isinstance(port, bool) or not 0 <= port <= 65535:
            raise BlockflowError(f"serve: port {port!r}, expected 0 (any free port) or a port number up to 65535")
        self.session = Session(path)
        handler = type("SessionHandler", (Handler,), {"session": self.session, "quiet": quiet})
        try:
            self.httpd = ThreadingHTTPServer(("127.0.0.1", port), handler)
        except OSError as exc:
            self.session.close()
            raise BlockflowError(f"serve: cannot listen on 127.0.0.1:{port} ({exc.strerror}); choose another "
                                 "--port, or leave it out for a free one") from None
        self.httpd.daemon_threads = True
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/"
        self.thread: threading.Thread | None = None

    def serve_forever(self) -> None:
        """Answer requests until :meth:`close` (or Ctrl-C)."""
        self.httpd.serve_forever(poll_interval=0.2)

    def start(self) -> Server:
        """Answer requests in a background thread (for tests and notebooks); return self."""
        self.thread = threading.Thread(target=self.serve_forever, daemon=True, name="blockflow-serve")
        self.thread.start()
        return self

    def close(self) -> None:
        """Stop answering, end the worker process."""
        if self.thread is not None:
            self.httpd.shutdown()
            self.thread.join(timeout=5)
        self.httpd.server_close()
        self.session.close()
