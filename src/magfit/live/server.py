r"""The local browser view of ``magfit live``: a loopback HTTP server with Server-Sent Events.

:func:`serve` starts a :class:`http.server.ThreadingHTTPServer` on 127.0.0.1 in a
background thread and returns a :class:`LiveServer` handle (``.url``, ``.stop()``). The
standard library is enough here (docs/live-browser.md says why): the page needs one
stream from the server to the browser, which Server-Sent Events carry over plain HTTP,
and a handful of POST commands.

Data flow
    One *publisher* thread calls ``engine.snapshot()`` at :data:`PUSH_HZ`, skips a
    snapshot whose ``seq`` did not change, and encodes the new one once into an SSE frame
    (the point lists as little-endian ``float32`` in base64, non-finite numbers as
    ``null``). Each connected page has its own thread that waits for a newer frame and
    writes it: the per-client queue holds one frame, the latest, so a slow client skips
    frames and never holds up the publisher or the engine; at most
    :data:`MAX_STREAMS` streams are served at once.
Endpoints
    ``GET /`` (the page, carrying a per-server token), ``GET /static/<file>``,
    ``GET /api/config`` (grid edges, formats, writers), ``GET /events`` (the stream),
    ``POST /api/reset``, ``/api/freeze`` ``{"frozen": bool}``, ``/api/export``
    ``{"format": fmt, "force": bool}`` (the file as an attachment; ``force`` also
    accepts an approximate format, ``ros-madgwick``'s offset only), ``/api/send``
    ``{"writer": "motioncal" | "template", "template": str, "force": bool}``.
Protection
    A page on any other site can make the browser send requests to a loopback server.
    Every request must carry a ``Host`` of this server (127.0.0.1, localhost or [::1]
    with its port; this stops DNS rebinding), and every POST must also carry the
    page's token in ``X-Magfit-Token`` (a custom header, so a cross-site request needs
    a CORS preflight, which the server never grants), a JSON body of at most
    :data:`MAX_BODY` bytes, and an ``Origin``, when present, of this server. Responses
    carry a Content-Security-Policy that allows only this server's own scripts and
    connections.
"""

from __future__ import annotations

import base64
import hmac
import http.server
import ipaddress
import json
import math
import os
import secrets
import socket
import socketserver
import sys
import threading
import time
import webbrowser
from importlib import resources
from typing import Any
from urllib.parse import urlsplit

import numpy as np

from magfit.core.errors import InputError, MagfitError
from magfit.core.files import message_text
from magfit.core.grid import COVERAGE_GRID
from magfit.live.writers import WRITERS, write_for_device

__all__ = ["MAX_BODY", "MAX_STREAMS", "PUSH_HZ", "LiveServer", "serve"]

#: Snapshots pushed to the page per second (at most; none when nothing changed).
PUSH_HZ = 20.0
#: Largest POST body accepted, bytes.
MAX_BODY = 16 * 1024
#: Event streams served at once; a further page gets 503.
MAX_STREAMS = 8
#: Seconds a socket read or write may block before the connection is dropped.
SOCKET_TIMEOUT = 10.0
_KEEPALIVE = 5.0
_STATIC = {
    "live.js": "text/javascript; charset=utf-8",
    "live.css": "text/css; charset=utf-8",
}
_CSP = (
    "default-src 'none'; script-src 'self'; style-src 'self'; connect-src 'self'; "
    "img-src 'self' data: blob:; base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
)
_POINT_KEYS = ("raw", "calibrated")


def _static_bytes(name: str) -> bytes:
    return resources.files("magfit.live").joinpath("static", name).read_bytes()


def _finite(value: Any, depth: int = 0) -> Any:
    """``value`` with NaN/inf replaced by ``None`` (JSON has no NaN); depth-limited."""
    if depth > 20:
        return None
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return _finite(value.item(), depth)
    if isinstance(value, dict):
        return {str(k): _finite(v, depth + 1) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v, depth + 1) for v in value]
    if isinstance(value, np.ndarray):
        return _finite(value.tolist(), depth + 1)
    return value


def _points_b64(points: Any) -> dict:
    """Points ``(N, 3)`` as base64 of little-endian float32, with their count."""
    arr = np.asarray(points if points is not None and len(points) else np.zeros((0, 3)), float)
    arr = arr.reshape(-1, 3).astype("<f4")
    return {"n": int(arr.shape[0]), "b64": base64.b64encode(arr.tobytes()).decode("ascii")}


def encode_snapshot(snapshot: dict) -> bytes:
    r"""One SSE frame (``data: <json>\n\n``) for ``snapshot``.

    The ``raw`` and ``calibrated`` lists become ``{"n": N, "b64": ...}`` (float32,
    little-endian); every other value is sent as JSON with non-finite numbers as ``null``.
    """
    doc = {k: v for k, v in snapshot.items() if k not in _POINT_KEYS}
    doc = _finite(doc)
    for key in _POINT_KEYS:
        doc[key] = _points_b64(snapshot.get(key))
    text = json.dumps(doc, separators=(",", ":"), allow_nan=False)
    return b"data: " + text.encode("utf-8") + b"\n\n"


class _Publisher:
    """Latest-frame mailbox: one writer (the publisher thread), many readers."""

    def __init__(self, engine: Any, lock: threading.Lock, hz: float) -> None:
        self._engine, self._lock, self._period = engine, lock, 1.0 / hz
        self._cond = threading.Condition()
        self.frame: bytes | None = None
        self.frame_id = 0
        self.stopping = False
        self.error = ""
        self._thread = threading.Thread(target=self._run, name="magfit-live-publisher", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        last_key: object = object()
        while not self.stopping:
            started = time.monotonic()
            try:
                with self._lock:
                    snap = self._engine.snapshot()
                key = (snap.get("seq"), snap.get("frozen"))
                if key != last_key:
                    last_key = key
                    frame = encode_snapshot(snap)
                    with self._cond:
                        self.frame, self.frame_id = frame, self.frame_id + 1
                        self._cond.notify_all()
            except Exception as exc:  # the view must not die with one bad snapshot
                self.error = message_text(f"{type(exc).__name__}: {exc}", 200)
            with self._cond:
                self._cond.wait(max(0.0, self._period - (time.monotonic() - started)))

    def wait_newer(self, seen: int, timeout: float) -> tuple[int, bytes | None]:
        """The latest frame if newer than ``seen`` (else ``None``) within ``timeout`` s."""
        with self._cond:
            self._cond.wait_for(lambda: self.frame_id != seen or self.stopping, timeout)
            if self.frame_id != seen and self.frame is not None:
                return self.frame_id, self.frame
            return seen, None

    def stop(self) -> None:
        with self._cond:
            self.stopping = True
            self._cond.notify_all()
        self._thread.join(timeout=5.0)


class _Handler(http.server.BaseHTTPRequestHandler):
    server: _HTTPServer
    protocol_version = "HTTP/1.1"
    timeout = SOCKET_TIMEOUT
    server_version = "magfit-live"
    sys_version = ""

    def log_message(self, format: str, *args: Any) -> None:
        """Silent: the terminal belongs to the live status line."""

    # ------------------------------------------------------------------ replies
    def _headers(self, status: int, ctype: str, length: int | None, extra: dict | None = None):
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        if length is not None:
            self.send_header("Content-Length", str(length))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")
        self.send_header("Content-Security-Policy", _CSP)
        for key, value in (extra or {}).items():
            self.send_header(key, value)
        self.end_headers()

    def _send(self, status: int, body: bytes, ctype: str, extra: dict | None = None) -> None:
        self._headers(status, ctype, len(body), extra)
        self.wfile.write(body)

    def _json(self, status: int, doc: dict) -> None:
        body = json.dumps(_finite(doc), allow_nan=False).encode("utf-8")
        self._send(status, body, "application/json")

    def _error(self, status: int, message: str) -> None:
        self.close_connection = True
        self._json(status, {"error": message_text(message, 300)})

    # ------------------------------------------------------------------ checks
    def _host_ok(self) -> bool:
        return self.headers.get("Host", "") in self.server.hosts

    def _post_ok(self) -> str:
        """Empty when the POST may run, else why not."""
        origin = self.headers.get("Origin")
        if origin is not None and urlsplit(origin).netloc not in self.server.hosts:
            return "cross-origin request refused"
        if self.headers.get("Sec-Fetch-Site", "same-origin") not in ("same-origin", "none"):
            return "cross-site request refused"
        token = self.headers.get("X-Magfit-Token", "")
        if not hmac.compare_digest(token.encode("utf-8", "replace"), self.server.token.encode()):
            return "missing or wrong page token (reload the page)"
        return ""

    def _body(self) -> dict | None:
        """The JSON object of the request, or ``None`` after replying with an error."""
        try:
            length = int(self.headers.get("Content-Length", ""))
        except ValueError:
            self._error(411, "Content-Length required")
            return None
        if not 0 <= length <= MAX_BODY:
            self._error(413, f"request body larger than {MAX_BODY} bytes")
            return None
        raw = self.rfile.read(length) if length else b"{}"
        try:
            doc = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            self._error(400, "request body is not JSON")
            return None
        if not isinstance(doc, dict):
            self._error(400, "request body must be a JSON object")
            return None
        return doc

    # ------------------------------------------------------------------ GET
    def do_GET(self) -> None:
        if not self._host_ok():
            return self._error(421, "wrong Host header (this server answers only on loopback)")
        path = urlsplit(self.path).path
        if path == "/":
            page = _static_bytes("index.html").replace(b"@TOKEN@", self.server.token.encode())
            return self._send(200, page, "text/html; charset=utf-8")
        if path.startswith("/static/") and path[len("/static/") :] in _STATIC:
            name = path[len("/static/") :]
            return self._send(200, _static_bytes(name), _STATIC[name])
        if path == "/api/config":
            return self._json(200, self.server.config)
        if path == "/events":
            return self._events()
        return self._error(404, "not found")

    def _events(self) -> None:
        srv = self.server
        with srv.streams_lock:
            if srv.n_streams >= MAX_STREAMS:
                return self._error(503, "too many open pages")
            srv.n_streams += 1
        try:
            self._headers(200, "text/event-stream", None, {"Connection": "close"})
            self.close_connection = True
            self.wfile.write(b"retry: 1000\n\n")
            seen, last_write = 0, time.monotonic()
            while not srv.publisher.stopping:
                seen, frame = srv.publisher.wait_newer(seen, _KEEPALIVE)
                if frame is not None:
                    self.wfile.write(frame)
                elif time.monotonic() - last_write >= _KEEPALIVE:
                    self.wfile.write(b": keepalive\n\n")
                else:
                    continue
                self.wfile.flush()
                last_write = time.monotonic()
        except (OSError, ValueError):
            pass  # the page went away (or timed out): its thread ends, nothing else
        finally:
            with srv.streams_lock:
                srv.n_streams -= 1

    # ------------------------------------------------------------------ POST
    def do_POST(self) -> None:
        if not self._host_ok():
            return self._error(421, "wrong Host header (this server answers only on loopback)")
        why = self._post_ok()
        if why:
            return self._error(403, why)
        path = urlsplit(self.path).path
        action = {
            "/api/reset": self._reset,
            "/api/freeze": self._freeze,
            "/api/export": self._export,
            "/api/send": self._send_to_device,
        }.get(path)
        if action is None:
            return self._error(404, "not found")
        doc = self._body()
        if doc is None:
            return None
        try:
            with self.server.engine_lock:
                action(doc)
        except MagfitError as exc:
            self._error(400, str(exc))
        except OSError as exc:  # the device went away while writing to it
            self._error(502, f"the device write failed: {exc.strerror or exc}")
        return None

    def _reset(self, doc: dict) -> None:
        self.server.engine.reset()
        self._json(200, {"ok": True})

    def _freeze(self, doc: dict) -> None:
        frozen = doc.get("frozen")
        if not isinstance(frozen, bool):
            raise InputError("`frozen` must be true or false")
        self.server.engine.set_frozen(frozen)
        self._json(200, {"ok": True, "frozen": frozen})

    def _export(self, doc: dict) -> None:
        fmt = doc.get("format")
        if not isinstance(fmt, str) or fmt not in self.server.config["formats"]:
            raise InputError(f"unknown export format {message_text(fmt, 40)!r}")
        engine = self.server.engine
        force = doc.get("force") is True
        if force:  # "export anyway" also accepts the one offset-only format's approximation
            name, content = engine.export(fmt, force=True, approximate=fmt == "ros-madgwick")
        else:
            name, content = engine.export(fmt)
        safe = "".join(c if c.isalnum() or c in "._-" else "_" for c in str(name))[:100]
        disposition = f'attachment; filename="{safe or "calibration"}"'
        self._send(
            200, bytes(content), "application/octet-stream", {"Content-Disposition": disposition}
        )

    def _send_to_device(self, doc: dict) -> None:
        writer = doc.get("writer")
        if not isinstance(writer, str):
            raise InputError("`writer` must be a string")
        engine = self.server.engine
        payload = write_for_device(engine.calibration(), writer, doc)
        engine.send(payload)
        self._json(200, {"ok": True, "bytes": len(payload), "writer": writer})


class _HTTPServer(http.server.ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = False
    request_queue_size = 16

    def handle_error(self, request: Any, client_address: Any) -> None:
        """A page that went away is not an error; anything else is reported as usual."""
        if not isinstance(sys.exc_info()[1], OSError):
            super().handle_error(request, client_address)

    def server_bind(self) -> None:
        """Bind without :func:`socket.getfqdn` (a reverse DNS look-up of the address)."""
        socketserver.TCPServer.server_bind(self)
        self.server_name, self.server_port = str(self.server_address[0]), self.server_address[1]

    engine: Any
    engine_lock: threading.Lock
    publisher: _Publisher
    token: str
    hosts: frozenset[str]
    config: dict
    streams_lock: threading.Lock
    n_streams: int


class _HTTPServer6(_HTTPServer):
    address_family = socket.AF_INET6


class LiveServer:
    r"""A running browser view (returned by :func:`serve`).

    Attributes
    ----------
    url : str
        ``http://127.0.0.1:<port>/``; open it in a browser on this machine.
    port : int
    """

    def __init__(self, httpd: _HTTPServer, url: str) -> None:
        self._httpd, self.url = httpd, url
        self.port = int(httpd.server_address[1])
        self._thread = threading.Thread(
            target=httpd.serve_forever, kwargs={"poll_interval": 0.2}, daemon=True
        )
        self._stopped = False

    def _start(self) -> None:
        self._httpd.publisher.start()
        self._thread.start()

    @property
    def publisher_error(self) -> str:
        """The last error of ``engine.snapshot()`` in the publisher ("" when none)."""
        return self._httpd.publisher.error

    def stop(self, timeout: float = 5.0) -> None:
        """Stop serving, end the event streams and close the socket; idempotent."""
        if self._stopped:
            return
        self._stopped = True
        self._httpd.publisher.stop()
        self._httpd.shutdown()
        self._thread.join(timeout)
        self._httpd.server_close()

    def __enter__(self) -> LiveServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _has_gui_browser() -> bool:
    """Whether :mod:`webbrowser` would open a graphical browser, not take over the terminal.

    On Linux and the BSDs without ``DISPLAY`` or ``WAYLAND_DISPLAY`` (an SSH session, a
    container), :mod:`webbrowser` falls back to text browsers such as lynx or w3m, which
    would fight the status line for the terminal; then the URL is only printed. An
    explicit ``BROWSER`` is always honoured.
    """
    if os.environ.get("BROWSER"):
        return True
    if sys.platform.startswith(("linux", "freebsd", "openbsd", "netbsd")):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def _loopback(host: str) -> str:
    if host == "localhost":
        return "127.0.0.1"
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        raise InputError(f"the live view binds a loopback address only, not {host!r}") from None
    if not ip.is_loopback:
        raise InputError(
            f"the live view binds a loopback address only (127.0.0.1, ::1), not {host!r}: "
            "any page in the user's browser could otherwise reach it"
        )
    return str(ip)


def serve(
    engine: Any, *, host: str = "127.0.0.1", port: int = 0, open_browser: bool = True
) -> LiveServer:
    r"""Serve the browser view of ``engine`` in a background thread.

    Parameters
    ----------
    engine : LiveEngine
        Provides ``snapshot``, ``reset``, ``set_frozen``, ``calibration``, ``export``
        and ``send`` (the live engine's interface); it must be safe to call from another
        thread.
    host : str
        A loopback address (``127.0.0.1``, ``::1``, ``localhost``); anything else is
        refused.
    port : int
        0 picks a free port.
    open_browser : bool
        Open the page with :mod:`webbrowser` (in a background thread) when a graphical
        browser can be expected; on a Linux/BSD terminal without a display (and without
        ``BROWSER`` set) the caller's printed URL is all there is.

    Returns
    -------
    LiveServer
        ``.url`` and ``.stop()``.

    Raises
    ------
    InputError
        A non-loopback host, a port out of range, or a port that cannot be bound.
    """
    addr = _loopback(host)
    if not isinstance(port, int) or isinstance(port, bool) or not 0 <= port <= 65535:
        raise InputError(f"port must be an integer 0..65535, got {port!r}")
    cls = _HTTPServer6 if ":" in addr else _HTTPServer
    try:
        httpd = cls((addr, port), _Handler)
    except OSError as exc:
        raise InputError(f"cannot listen on {addr} port {port}: {exc.strerror or exc}") from None
    bound = int(httpd.server_address[1])
    httpd.engine = engine
    httpd.engine_lock = threading.Lock()
    httpd.token = secrets.token_urlsafe(24)
    httpd.hosts = frozenset(f"{h}:{bound}" for h in ("127.0.0.1", "localhost", "[::1]"))
    snap = engine.snapshot()
    httpd.config = {
        "formats": list(snap.get("formats") or []),
        "writers": list(WRITERS),
        "grid": {
            "n_bands": COVERAGE_GRID.n_bands,
            "n_sectors": COVERAGE_GRID.n_sectors,
            "z_edges": COVERAGE_GRID.z_edges.tolist(),
            "longitude_edges": COVERAGE_GRID.longitude_edges.tolist(),
        },
        "push_hz": PUSH_HZ,
    }
    httpd.streams_lock, httpd.n_streams = threading.Lock(), 0
    httpd.publisher = _Publisher(engine, httpd.engine_lock, PUSH_HZ)
    url = f"http://{'[' + addr + ']' if ':' in addr else addr}:{bound}/"
    handle = LiveServer(httpd, url)
    handle._start()
    if open_browser and _has_gui_browser():
        threading.Thread(target=webbrowser.open, args=(url,), daemon=True).start()
    return handle
