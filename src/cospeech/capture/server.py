"""``cospeech capture serve``: the capture page and the upload API (Starlette on uvicorn).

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
unknown take or path, 408 a request body that stalled (no byte for 60 s),
409 conflicting chunk / finished take / missing chunks, 411 no
Content-Length, 413 chunk over 16 MiB or per-take cap reached.  A chunk is
stored only when its whole body arrived and validated.  Re-sending a stored
chunk unchanged answers 200 (``"stored": false``).

Pages: ``/`` (the capture page, no token needed: it holds no data) and
``/sessions?token=TOKEN`` (an HTML list of takes).

How it runs: :class:`CaptureApp` is an ASGI application built on
Starlette's :class:`~starlette.requests.Request` and
:class:`~starlette.responses.Response`; it routes on the raw request path
with the :data:`ROUTES` table itself (no percent-decoding before the id
check, no slash redirects, the token checked before 404/405).  Request
bodies are streamed: a body whose ``Content-Length`` is over the cap is
refused before any of it is read, and the server never holds more of a body
than the cap.  The blocking store work (validation, fsync, finish) runs in
Starlette's thread pool, so the event loop keeps answering other requests
during uploads.  :class:`CaptureServer` binds the listening socket itself
(so port 0 reports its port at once) and runs uvicorn (h11, asyncio) on it,
in the caller's thread or a background one.
"""

from __future__ import annotations

import asyncio
import hmac
import html
import json
import logging
import re
import secrets
import socket
import sys
import threading
import time
import weakref
from http import HTTPStatus
from http.server import DEFAULT_ERROR_CONTENT_TYPE, DEFAULT_ERROR_MESSAGE
from importlib import resources
from urllib.parse import parse_qs, urlsplit

import h11
import uvicorn
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import Response
from uvicorn.protocols.http.h11_impl import H11Protocol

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
#: Methods answered (HEAD as GET); any other is 501.
METHODS = ("GET", "HEAD", "PUT", "POST", "DELETE")
#: Seconds a connection may send nothing while the server waits for its request
#: head or body (then it is dropped), and the idle keep-alive time.
STALL_TIMEOUT_S = 60
#: Seconds :meth:`CaptureServer.shutdown` lets requests in flight finish.
SHUTDOWN_GRACE_S = 5
SERVER_HEADER = f"cospeech-capture Python/{sys.version.split()[0]}"
#: Largest request head (request line + headers) accepted, bytes.
MAX_HEAD_BYTES = 64 * 1024


class _Dropped(Exception):
    """The client went away before its whole body arrived."""


class _Stalled(Exception):
    """The client sent no byte of its body for ``STALL_TIMEOUT_S``."""


def _static(name: str) -> bytes:
    return resources.files("cospeech.capture").joinpath("static", name).read_bytes()


class _Call:
    """One request being answered: the Starlette request and its routing state."""

    def __init__(self, scope, receive):
        self.request = Request(scope, receive)
        self.method = scope["method"]
        query = scope.get("query_string") or b""
        target = scope.get("raw_path", scope["path"].encode()).decode("latin-1")
        if query:
            target += "?" + query.decode("latin-1")
        self.requestline = f"{self.method} {target} HTTP/{scope.get('http_version', '1.1')}"
        if target.startswith("//"):  # as http.server: no scheme-relative paths
            target = "/" + target.lstrip("/")
        url = urlsplit(target)  # the raw path: ids are checked before any percent-decoding
        self.path, self.query = url.path, parse_qs(url.query)
        client = scope.get("client")
        self.client = client[0] if client else "-"
        self.body_read = False
        self.close = False  # answer with Connection: close (an unread body)


class CaptureApp:
    """The ASGI application: the page, the static files and the upload API.

    ``server`` supplies ``store``, ``token`` and ``quiet``; they are looked
    up per request (tests replace ``server.store``'s methods).
    """

    def __init__(self, server: "CaptureServer"):
        self.server = server

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":  # lifespan and websockets are off
            return
        call = _Call(scope, receive)
        response = await self._dispatch(call)
        if response is not None:
            await response(scope, receive, send)

    # -- plumbing -------------------------------------------------------------
    def _log(self, call: _Call, fmt: str, *args) -> None:
        if not self.server.quiet:
            sys.stderr.write(f"[capture] {call.client} {fmt % args}\n".replace(self.server.token, "<token>"))

    def _send(self, call: _Call, status: int, body: bytes, ctype: str, extra: dict | None = None) -> Response:
        headers = {"Content-Type": ctype, "Cache-Control": "no-store", "X-Content-Type-Options": "nosniff",
                   "Referrer-Policy": "no-referrer", **(extra or {})}
        if call.close:
            headers["Connection"] = "close"
        self._log(call, '"%s" %s %s', call.requestline, status, "-")
        return Response(body, status_code=status, headers=headers)

    def _json(self, call: _Call, status: int, obj) -> Response:
        return self._send(call, status, json.dumps(obj).encode(), "application/json")

    def _error(self, call: _Call, status: int, message: str, *, body_unread: bool = False) -> Response:
        if body_unread:
            call.close = True  # the unread body would corrupt the next request
        extra = {"WWW-Authenticate": 'Bearer realm="cospeech-capture"'} if status == 401 else None
        return self._send(call, status, json.dumps({"error": message}).encode(), "application/json", extra)

    def _unsupported(self, call: _Call) -> Response:
        """http.server's answer to a method it has no handler for."""
        message = f"Unsupported method ({call.method!r})"
        self._log(call, "code %d, message %s", 501, message)
        self._log(call, '"%s" %s %s', call.requestline, 501, "-")
        body = DEFAULT_ERROR_MESSAGE % {"code": 501, "message": html.escape(message, quote=False),
                                        "explain": HTTPStatus.NOT_IMPLEMENTED.description}
        return Response(body.encode("UTF-8", "replace"), status_code=501,
                        headers={"Connection": "close", "Content-Type": DEFAULT_ERROR_CONTENT_TYPE})

    def _authorised(self, call: _Call, query: dict | None = None) -> bool:
        got = call.request.headers.get("authorization", "")
        token = got[7:].strip() if got.startswith("Bearer ") else ""
        if not token and query is not None:
            token = (query.get("token") or [""])[0]
        return hmac.compare_digest(token.encode(), self.server.token.encode())

    async def _body(self, call: _Call, limit: int) -> bytes:
        """The request body, streamed; refused (413) before reading when it is over ``limit``."""
        headers = call.request.headers
        if headers.get("transfer-encoding"):
            raise StoreError(411, "send a Content-Length (chunked transfer encoding is not accepted)")
        try:
            n = int(headers.get("content-length", ""))
        except ValueError:
            raise StoreError(411, "Content-Length required") from None
        if n < 0:
            raise StoreError(400, "negative Content-Length")
        if n > limit:
            raise StoreError(413, f"body of {n} bytes exceeds the limit of {limit} bytes")
        parts, got, more = [], 0, True
        while more:
            try:
                message = await asyncio.wait_for(call.request.receive(), STALL_TIMEOUT_S)
            except asyncio.TimeoutError:
                raise _Stalled() from None
            if message["type"] == "http.disconnect":
                raise _Dropped()
            part = message.get("body", b"")
            got += len(part)
            if got > n:  # never: the server frames the body by its Content-Length
                raise StoreError(413, f"body of more than {n} bytes exceeds its Content-Length")
            if part:
                parts.append(part)
            more = message.get("more_body", False)
        if got < n:
            raise _Dropped()
        call.body_read = True
        return b"".join(parts)

    # -- dispatch -------------------------------------------------------------
    async def _dispatch(self, call: _Call) -> Response | None:
        if call.method not in METHODS:
            return self._unsupported(call)
        method = "GET" if call.method == "HEAD" else call.method
        path, query = call.path, call.query
        headers = call.request.headers
        has_body = method in ("PUT", "POST", "DELETE") and (
            headers.get("content-length", "0") != "0" or "transfer-encoding" in headers)
        try:
            if not path.startswith("/api/"):
                return await self._page(call, method, path, query)
            if not self._authorised(call):
                return self._error(call, 401, "missing or wrong bearer token (Authorization: Bearer TOKEN)",
                                   body_unread=has_body)
            for m, rx, name in ROUTES:
                match = rx.match(path)
                if match and m == method:
                    return await getattr(self, f"_api_{name}")(call, *match.groups())
            known = any(rx.match(path) for _, rx, _ in ROUTES)
            return self._error(call, 405 if known else 404, f"{method} {path[:100]} is not an API call",
                               body_unread=has_body)
        except _Dropped:
            self._log(call, "connection dropped mid-upload: %s %s discarded", method, path[:100])
            return None  # nobody to answer
        except _Stalled:
            self._log(call, "connection dropped mid-upload: %s %s discarded", method, path[:100])
            return self._error(call, 408, f"no byte of the body arrived for {STALL_TIMEOUT_S} s; "
                                          "nothing was stored, send it again", body_unread=True)
        except StoreError as e:
            return self._error(call, e.status, str(e), body_unread=has_body and not call.body_read)
        except Exception as e:  # a bug: answer 500, keep serving
            self._log(call, "internal error: %s: %s", type(e).__name__, e)
            return self._error(call, 500, f"internal error ({type(e).__name__}); the take's stored chunks "
                                          "are intact", body_unread=has_body and not call.body_read)

    async def _page(self, call: _Call, method: str, path: str, query: dict) -> Response:
        if method != "GET":
            return self._error(call, 405, "pages are GET only", body_unread=True)
        if path == "/sessions":
            if not self._authorised(call, query):
                return self._send(call, 401, b"<p>Open /sessions?token=TOKEN (printed by the server).</p>",
                                  "text/html; charset=utf-8")
            takes = await run_in_threadpool(self.server.store.list)
            return self._send(call, 200, sessions_page(takes), "text/html; charset=utf-8",
                              {"Content-Security-Policy": CSP})
        name = "index.html" if path == "/" else path[1:]
        if name not in STATIC_FILES:
            return self._error(call, 404, "not found")
        ctype = STATIC_TYPES[name[name.rindex("."):]]
        return self._send(call, 200, await run_in_threadpool(_static, name), ctype,
                          {"Content-Security-Policy": CSP})

    # -- API ------------------------------------------------------------------
    async def _api_create(self, call: _Call) -> Response:
        body = await self._body(call, MAX_JSON_BYTES)
        return self._json(call, 201, await run_in_threadpool(self.server.store.create, body))

    async def _api_list(self, call: _Call) -> Response:
        return self._json(call, 200, {"sessions": await run_in_threadpool(self.server.store.list)})

    async def _api_status(self, call: _Call, sid) -> Response:
        return self._json(call, 200, await run_in_threadpool(self.server.store.status, sid))

    async def _api_chunk(self, call: _Call, sid, kind, n) -> Response:
        store = self.server.store
        await run_in_threadpool(store.status, sid)  # 404/409 before reading a large body
        data = await self._body(call, store.max_chunk_bytes)
        return self._json(call, 200, await run_in_threadpool(store.put_chunk, sid, kind, int(n), data))

    async def _api_finish(self, call: _Call, sid) -> Response:
        body = await self._body(call, MAX_JSON_BYTES)
        return self._json(call, 200, await run_in_threadpool(self.server.store.finish, sid, body))

    async def _api_review(self, call: _Call, sid) -> Response:
        body = await self._body(call, MAX_JSON_BYTES)
        return self._json(call, 200, await run_in_threadpool(self.server.store.set_review, sid, body))


class _Protocol(H11Protocol):
    """uvicorn's h11 protocol, plus a timeout on a request head that stalls.

    uvicorn times out idle keep-alive connections only; a client that opens a
    connection and sends nothing, or part of a request head, would hold it
    for ever.  Such a connection is closed after ``STALL_TIMEOUT_S`` without
    a byte, as the socket timeout of the old ``http.server`` did.
    """

    _head_timer = None

    def connection_made(self, transport) -> None:
        super().connection_made(transport)
        self._watch_head()

    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        self._watch_head()

    def connection_lost(self, exc) -> None:
        self._unwatch_head()
        super().connection_lost(exc)

    def _unwatch_head(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None

    def _waiting_for_head(self) -> bool:
        return self.conn.their_state is h11.IDLE and not self.transport.is_closing()

    def _watch_head(self) -> None:
        self._unwatch_head()
        if self._waiting_for_head() and getattr(self, "timeout_keep_alive_task", None) is None:
            self._head_timer = self.loop.call_later(STALL_TIMEOUT_S, self._head_stalled)

    def _head_stalled(self) -> None:
        self._head_timer = None
        if self._waiting_for_head():
            self.transport.close()

    def shutdown(self) -> None:
        super().shutdown()
        if self.transport.is_closing():  # an idle connection: do not wait for a TLS close_notify
            self.transport.abort()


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


#: Servers serving now; uvicorn's own messages are printed while one of them is not quiet.
_SERVING: "weakref.WeakSet[CaptureServer]" = weakref.WeakSet()


class _UvicornLog(logging.Handler):
    """uvicorn's warnings and errors (malformed requests, ...) as ``[capture]`` lines on stderr."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.setFormatter(logging.Formatter("[capture] %(message)s"))

    def filter(self, record) -> bool:
        return any(not s.quiet for s in list(_SERVING)) and super().filter(record)

    def emit(self, record) -> None:
        try:
            text = self.format(record)
            for s in list(_SERVING):
                text = text.replace(s.token, "<token>")
            sys.stderr.write(text + "\n")
        except Exception:
            self.handleError(record)


def _route_uvicorn_log() -> None:
    log = logging.getLogger("uvicorn.error")
    if not any(isinstance(h, _UvicornLog) for h in log.handlers):
        log.addHandler(_UvicornLog())
        log.propagate = False
        if log.level == logging.NOTSET:
            log.setLevel(logging.WARNING)


class CaptureServer:
    """The capture server: ``store`` on disk, ``token`` for the API.

    The listening socket is bound when the server is made (``server_address``
    holds the real port when port 0 was asked).  :meth:`serve_forever` serves
    until Ctrl-C (KeyboardInterrupt propagates, as from ``http.server``);
    :meth:`start_background` serves from a daemon thread; :meth:`shutdown`
    stops serving (requests in flight get ``SHUTDOWN_GRACE_S`` to finish) and
    :meth:`server_close` releases the socket.
    """

    def __init__(self, store: TakeStore, *, host: str = "127.0.0.1", port: int = 8443,
                 token: str | None = None, ssl_context=None, quiet: bool = False):
        self.address_family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.store, self.quiet = store, quiet
        self.token = token or secrets.token_urlsafe(18)
        self.scheme = "https" if ssl_context else "http"
        self.app = CaptureApp(self)
        self.socket = socket.socket(self.address_family, socket.SOCK_STREAM)
        try:
            self.socket.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.socket.bind((host, port))
            self.server_address = self.socket.getsockname()
            self.socket.listen(128)  # connections queue here until uvicorn accepts them
        except BaseException:
            self.socket.close()
            raise
        self.config = uvicorn.Config(
            self.app, host=host, port=self.server_address[1], http=_Protocol, loop="asyncio", ws="none",
            lifespan="off", interface="asgi3", log_config=None, access_log=False, proxy_headers=False,
            server_header=False, headers=[("Server", SERVER_HEADER)], timeout_keep_alive=STALL_TIMEOUT_S,
            timeout_graceful_shutdown=SHUTDOWN_GRACE_S, h11_max_incomplete_event_size=MAX_HEAD_BYTES)
        self.config.load()
        # TLS: the context of .tls.server_context (TLS >= 1.2, OpenSSL's default ciphers), handed to
        # uvicorn as it is, rather than the one uvicorn would build from ssl_certfile/ssl_keyfile.
        self.config.ssl = ssl_context
        _route_uvicorn_log()
        self._lock = threading.Lock()
        self._uvicorn: uvicorn.Server | None = None
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host, port = self.server_address[:2]
        host = "localhost" if host in ("127.0.0.1", "0.0.0.0", "::1", "::") else host
        return f"{self.scheme}://{host}:{port}/"

    def _run(self, server: uvicorn.Server, sock: socket.socket) -> None:
        _SERVING.add(self)
        try:
            server.run(sockets=[sock])
        finally:
            _SERVING.discard(self)
            sock.close()

    def start_background(self) -> threading.Thread:
        """Serve from a daemon thread; returns once the server accepts connections."""
        with self._lock:
            if self._thread is not None and self._thread.is_alive():
                raise RuntimeError("the capture server is already serving")
            server = uvicorn.Server(self.config)
            # uvicorn closes the socket it served on; ours stays bound until server_close()
            th = threading.Thread(target=self._run, args=(server, self.socket.dup()), name="capture-server",
                                  daemon=True)
            self._uvicorn, self._thread = server, th
            th.start()
        while not server.started and th.is_alive():
            time.sleep(0.005)
        return th

    def serve_forever(self, poll_interval: float = 0.5) -> None:
        """Serve until :meth:`shutdown` or Ctrl-C (the KeyboardInterrupt propagates)."""
        th = self.start_background()
        try:
            while th.is_alive():
                th.join(poll_interval)
        except BaseException:
            self.shutdown()
            raise

    def shutdown(self) -> None:
        """Stop serving; blocks until the server has stopped."""
        with self._lock:
            server, th = self._uvicorn, self._thread
        if server is None or th is None:
            return
        server.should_exit = True
        if th is not threading.current_thread():
            th.join()

    def server_close(self) -> None:
        """Release the listening socket."""
        self.socket.close()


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
