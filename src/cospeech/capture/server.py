"""``cospeech capture serve``: the capture page and the upload API (stdlib only).

HTTP API (JSON answers; every ``/api`` call needs ``Authorization: Bearer
TOKEN``, else 401; errors are ``{"error": "message"}``):

``POST /api/sessions``
    Body: the page's meta (:func:`.session.validate_client_meta`).  201
    ``{"id", "max_chunk_bytes", "max_take_bytes"}``.
``GET /api/sessions``
    ``{"sessions": [summary, ...]}``, finished and recording takes.
``GET /api/sessions/{id}``
    A recording take's resume state ``{"state": "recording",
    "motion_chunks": [0, 1, ...], "audio_chunks": [...], "bytes"}`` or a
    finished take's summary.
``PUT /api/sessions/{id}/motion/{n}``
    Chunk ``n`` (0, 1, ...) of motion: JSON lines, one frame each
    (format: :mod:`.session`).  Validated whole (schema, finite numbers,
    strictly increasing times, also against the neighbouring chunks).
``PUT /api/sessions/{id}/audio/{n}``
    Chunk ``n`` of audio: raw 16-bit little-endian mono PCM at the take's
    sample rate; chunks are concatenated in index order.
``POST /api/sessions/{id}/finish``
    ``{"motion_chunks": K, "audio_chunks": M, "excluded": [[s, e], ...]}``
    or ``{"recover": true}``: writes ``DIR/{id}/`` atomically (409 lists
    missing chunks).  Idempotent.
``PUT /api/sessions/{id}/review``
    ``{"excluded": [[s, e], ...]}`` for a finished take.

Statuses: 400 invalid content (the message says where), 401 bad token, 404
unknown take or path, 409 conflicting chunk / finished take / missing
chunks, 411 no Content-Length, 413 chunk over 16 MiB or per-take cap
reached.  A chunk is stored only when its whole body arrived and validated.
Re-sending a stored chunk unchanged answers 200 (``"stored": false``).

Pages: ``/`` (the capture page, no token needed: it holds no data) and
``/sessions?token=TOKEN`` (an HTML list of takes).
"""

from __future__ import annotations

import hmac
import html
import json
import re
import secrets
import socket
import sys
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from urllib.parse import parse_qs, urlsplit

from .store import MAX_CHUNK_BYTES, MAX_TAKE_BYTES, StoreError, TakeStore

STATIC_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                ".css": "text/css; charset=utf-8"}
STATIC_FILES = ("index.html", "style.css", "capture.js", "uploader.js", "audio.js",
                "pcm-worklet.js", "hud.js", "review.js", "xrmath.js")
CSP = ("default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
       "connect-src 'self'; worker-src 'self'; object-src 'none'; base-uri 'none'")
#: Largest JSON body accepted by the non-chunk endpoints.
MAX_JSON_BYTES = 1 << 20
_TAKE = r"/api/sessions/([^/]+)"
ROUTES = [("POST", re.compile(r"^/api/sessions$"), "create"),
          ("GET", re.compile(r"^/api/sessions$"), "list"),
          ("GET", re.compile(f"^{_TAKE}$"), "status"),
          ("PUT", re.compile(f"^{_TAKE}/(motion|audio)/([0-9]{{1,7}})$"), "chunk"),
          ("POST", re.compile(f"^{_TAKE}/finish$"), "finish"),
          ("PUT", re.compile(f"^{_TAKE}/review$"), "review")]


class _Dropped(Exception):
    """The client went away before its whole body arrived."""


def _static(name: str) -> bytes:
    return resources.files("cospeech.capture").joinpath("static", name).read_bytes()


class Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    server_version = "cospeech-capture"
    timeout = 60  # seconds a stalled upload may hang before it is dropped

    # -- plumbing -------------------------------------------------------------
    def log_message(self, fmt, *args):
        if not self.server.quiet:
            sys.stderr.write(f"[capture] {self.address_string()} {fmt % args}\n".replace(
                self.server.token, "<token>"))

    def _send(self, status: int, body: bytes, ctype: str, extra: dict | None = None):
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")
        for k, v in (extra or {}).items():
            self.send_header(k, v)
        if self.close_connection:
            self.send_header("Connection", "close")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, obj):
        self._send(status, json.dumps(obj).encode(), "application/json")

    def _error(self, status: int, message: str, *, body_unread: bool = False):
        if body_unread:
            self.close_connection = True  # the unread body would corrupt the next request
        extra = {"WWW-Authenticate": 'Bearer realm="cospeech-capture"'} if status == 401 else None
        self._send(status, json.dumps({"error": message}).encode(), "application/json", extra)

    def _authorised(self, query: dict | None = None) -> bool:
        got = self.headers.get("Authorization", "")
        token = got[7:].strip() if got.startswith("Bearer ") else ""
        if not token and query is not None:
            token = (query.get("token") or [""])[0]
        return hmac.compare_digest(token.encode(), self.server.token.encode())

    def _body(self, limit: int) -> bytes:
        if self.headers.get("Transfer-Encoding"):
            raise StoreError(411, "send a Content-Length (chunked transfer encoding is not accepted)")
        try:
            n = int(self.headers.get("Content-Length", ""))
        except ValueError:
            raise StoreError(411, "Content-Length required") from None
        if n < 0:
            raise StoreError(400, "negative Content-Length")
        if n > limit:
            raise StoreError(413, f"body of {n} bytes exceeds the limit of {limit} bytes")
        buf = bytearray()
        try:
            while len(buf) < n:
                part = self.rfile.read(min(1 << 20, n - len(buf)))
                if not part:
                    raise _Dropped()
                buf += part
        except (OSError, TimeoutError):
            raise _Dropped() from None
        self._body_read = True
        return bytes(buf)

    # -- dispatch -------------------------------------------------------------
    def do_GET(self):
        self._dispatch("GET")

    def do_HEAD(self):
        self._dispatch("GET")

    def do_PUT(self):
        self._dispatch("PUT")

    def do_POST(self):
        self._dispatch("POST")

    def do_DELETE(self):
        self._dispatch("DELETE")

    def _dispatch(self, method: str):
        url = urlsplit(self.path)
        path, query = url.path, parse_qs(url.query)
        has_body = method in ("PUT", "POST", "DELETE") and (
            self.headers.get("Content-Length", "0") != "0" or "Transfer-Encoding" in self.headers)
        self._body_read = False
        try:
            if not path.startswith("/api/"):
                return self._page(method, path, query)
            if not self._authorised():
                return self._error(401, "missing or wrong bearer token (Authorization: Bearer TOKEN)",
                                   body_unread=has_body)
            for m, rx, name in ROUTES:
                match = rx.match(path)
                if match and m == method:
                    return getattr(self, f"_api_{name}")(*match.groups())
            known = any(rx.match(path) for _, rx, _ in ROUTES)
            self._error(405 if known else 404, f"{method} {path[:100]} is not an API call",
                        body_unread=has_body)
        except _Dropped:
            self.close_connection = True
            self.log_message("connection dropped mid-upload: %s %s discarded", method, path[:100])
        except StoreError as e:
            self._error(e.status, str(e), body_unread=has_body and not self._body_read)
        except Exception as e:  # a bug: answer 500, keep serving
            self.log_message("internal error: %s: %s", type(e).__name__, e)
            self._error(500, f"internal error ({type(e).__name__}); the take's stored chunks are intact",
                        body_unread=has_body and not self._body_read)

    def _page(self, method: str, path: str, query: dict):
        if method != "GET":
            return self._error(405, "pages are GET only", body_unread=True)
        if path == "/sessions":
            if not self._authorised(query):
                return self._send(401, b"<p>Open /sessions?token=TOKEN (printed by the server).</p>",
                                  "text/html; charset=utf-8")
            return self._send(200, sessions_page(self.server.store.list()), "text/html; charset=utf-8",
                              {"Content-Security-Policy": CSP})
        name = "index.html" if path == "/" else path[1:]
        if name not in STATIC_FILES:
            return self._error(404, "not found")
        ctype = STATIC_TYPES[name[name.rindex("."):]]
        self._send(200, _static(name), ctype, {"Content-Security-Policy": CSP})

    # -- API ------------------------------------------------------------------
    def _api_create(self):
        self._json(201, self.server.store.create(self._body(MAX_JSON_BYTES)))

    def _api_list(self):
        self._json(200, {"sessions": self.server.store.list()})

    def _api_status(self, sid):
        self._json(200, self.server.store.status(sid))

    def _api_chunk(self, sid, kind, n):
        store = self.server.store
        store.status(sid)  # 404/409 before reading a large body
        self._json(200, store.put_chunk(sid, kind, int(n), self._body(store.max_chunk_bytes)))

    def _api_finish(self, sid):
        self._json(200, self.server.store.finish(sid, self._body(MAX_JSON_BYTES)))

    def _api_review(self, sid):
        self._json(200, self.server.store.set_review(sid, self._body(MAX_JSON_BYTES)))


def sessions_page(takes: list[dict]) -> bytes:
    """The ``/sessions`` HTML list."""
    rows = []
    for s in takes:
        tr = s.get("tracked") or {}
        cells = [s["id"], s["state"], s.get("speaker") or "", s.get("created_utc") or "",
                 f"{s['duration_s']:.1f} s" if "duration_s" in s else
                 f"{len(s['motion_chunks'])} motion / {len(s['audio_chunks'])} audio chunks",
                 " ".join(f"{k} {100 * v:.0f}%" for k, v in tr.items()),
                 str(len(s.get("excluded") or []))]
        rows.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in cells) + "</tr>")
    head = "".join(f"<th>{h}</th>" for h in ("take", "state", "speaker", "created (UTC)", "length",
                                              "tracked", "excluded"))
    body = (f"<!doctype html><meta charset=utf-8><title>cospeech capture: takes</title>"
            f"<link rel=stylesheet href=/style.css><main><h1>Takes ({len(takes)})</h1>"
            f"<table class=takes><tr>{head}</tr>{''.join(rows)}</table></main>")
    return body.encode()


class CaptureServer(ThreadingHTTPServer):
    """The capture server: ``store`` on disk, ``token`` for the API."""

    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, store: TakeStore, *, host: str = "127.0.0.1", port: int = 8443,
                 token: str | None = None, ssl_context=None, quiet: bool = False):
        self.address_family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.store, self.quiet = store, quiet
        self.token = token or secrets.token_urlsafe(18)
        self.scheme = "https" if ssl_context else "http"
        super().__init__((host, port), Handler)
        if ssl_context is not None:  # handshake lazily, in the handler's thread
            self.socket = ssl_context.wrap_socket(self.socket, server_side=True,
                                                  do_handshake_on_connect=False)

    @property
    def url(self) -> str:
        host, port = self.server_address[:2]
        host = "localhost" if host in ("127.0.0.1", "0.0.0.0", "::1", "::") else host
        return f"{self.scheme}://{host}:{port}/"

    def start_background(self) -> threading.Thread:
        th = threading.Thread(target=self.serve_forever, name="capture-server", daemon=True)
        th.start()
        return th


def is_loopback(host: str) -> bool:
    return host in ("localhost", "::1") or host.startswith("127.")


def make_server(out, *, host: str = "127.0.0.1", port: int = 8443, token: str | None = None,
                tls: bool | None = None, cert=None, key=None,
                max_take_bytes: int = MAX_TAKE_BYTES, max_chunk_bytes: int = MAX_CHUNK_BYTES,
                quiet: bool = False) -> CaptureServer:
    """A ready :class:`CaptureServer` storing takes under ``out``.

    ``tls=None`` picks plain HTTP on a loopback ``host`` (for ``adb reverse``)
    and HTTPS with a generated self-signed certificate otherwise.
    """
    from ..errors import UserError
    from .tls import ensure_certificate, server_context

    if token is not None and len(token) < 16:
        raise UserError("--token must be at least 16 characters")
    use_tls = (not is_loopback(host)) if tls is None else tls
    ctx = None
    if use_tls:
        if bool(cert) != bool(key):
            raise UserError("give both --cert and --key, or neither")
        if not cert:
            cert, key = ensure_certificate(out, host)
        ctx = server_context(cert, key)
    store = TakeStore(out, max_take_bytes=max_take_bytes, max_chunk_bytes=max_chunk_bytes)
    try:
        return CaptureServer(store, host=host, port=port, token=token, ssl_context=ctx, quiet=quiet)
    except OSError as e:
        raise UserError(f"cannot listen on {host}:{port}: {e.strerror or e}") from None
