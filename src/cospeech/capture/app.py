"""The capture server's ASGI application: routing, pages and the upload API handlers.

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

Routing: :class:`CaptureApp` routes on the raw request path with the
:data:`ROUTES` table itself (no percent-decoding before the id check, no
slash redirects, the token checked before 404/405).  The blocking store work
(validation, fsync, finish) runs in Starlette's thread pool, so the event
loop keeps answering other requests during uploads.  Bodies are read by
:func:`.request.read_body`.
"""

from __future__ import annotations

import html
import json
import re
import sys
from http import HTTPStatus
from http.server import DEFAULT_ERROR_CONTENT_TYPE, DEFAULT_ERROR_MESSAGE

from starlette.concurrency import run_in_threadpool
from starlette.responses import Response

from .pages import CSP, STATIC_FILES, STATIC_TYPES, sessions_page, static_file
from .request import MAX_JSON_BYTES, STALL_TIMEOUT_S, Call, Dropped, Stalled, authorised, read_body
from .store import StoreError

_TAKE = r"/api/sessions/([^/]+)"
ROUTES = [("POST", re.compile(r"^/api/sessions$"), "create"),
          ("GET", re.compile(r"^/api/sessions$"), "list"),
          ("GET", re.compile(f"^{_TAKE}$"), "status"),
          ("PUT", re.compile(f"^{_TAKE}/(motion|audio)/([0-9]{{1,7}})$"), "chunk"),
          ("POST", re.compile(f"^{_TAKE}/finish$"), "finish"),
          ("PUT", re.compile(f"^{_TAKE}/review$"), "review")]
#: Methods answered (HEAD as GET); any other is 501.
METHODS = ("GET", "HEAD", "PUT", "POST", "DELETE")


class CaptureApp:
    """The ASGI application: the page, the static files and the upload API.

    ``server`` (a :class:`~cospeech.capture.server.CaptureServer`) supplies
    ``store``, ``token`` and ``quiet``; they are looked up per request
    (tests replace ``server.store``'s methods).
    """

    def __init__(self, server):
        self.server = server

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":  # lifespan and websockets are off
            return
        call = Call(scope, receive)
        response = await self._dispatch(call)
        if response is not None:
            await response(scope, receive, send)

    # -- plumbing -------------------------------------------------------------
    def _log(self, call: Call, fmt: str, *args) -> None:
        if not self.server.quiet:
            sys.stderr.write(f"[capture] {call.client} {fmt % args}\n".replace(self.server.token, "<token>"))

    def _send(self, call: Call, status: int, body: bytes, ctype: str, extra: dict | None = None) -> Response:
        headers = {"Content-Type": ctype, "Cache-Control": "no-store", "X-Content-Type-Options": "nosniff",
                   "Referrer-Policy": "no-referrer", **(extra or {})}
        if call.close:
            headers["Connection"] = "close"
        self._log(call, '"%s" %s %s', call.requestline, status, "-")
        return Response(body, status_code=status, headers=headers)

    def _json(self, call: Call, status: int, obj) -> Response:
        return self._send(call, status, json.dumps(obj).encode(), "application/json")

    def _error(self, call: Call, status: int, message: str, *, body_unread: bool = False) -> Response:
        if body_unread:
            call.close = True  # the unread body would corrupt the next request
        extra = {"WWW-Authenticate": 'Bearer realm="cospeech-capture"'} if status == 401 else None
        return self._send(call, status, json.dumps({"error": message}).encode(), "application/json", extra)

    def _unsupported(self, call: Call) -> Response:
        """http.server's answer to a method it has no handler for."""
        message = f"Unsupported method ({call.method!r})"
        self._log(call, "code %d, message %s", 501, message)
        self._log(call, '"%s" %s %s', call.requestline, 501, "-")
        body = DEFAULT_ERROR_MESSAGE % {"code": 501, "message": html.escape(message, quote=False),
                                        "explain": HTTPStatus.NOT_IMPLEMENTED.description}
        return Response(body.encode("UTF-8", "replace"), status_code=501,
                        headers={"Connection": "close", "Content-Type": DEFAULT_ERROR_CONTENT_TYPE})

    # -- dispatch -------------------------------------------------------------
    async def _dispatch(self, call: Call) -> Response | None:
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
            if not authorised(call, self.server.token):
                return self._error(call, 401, "missing or wrong bearer token (Authorization: Bearer TOKEN)",
                                   body_unread=has_body)
            for m, rx, name in ROUTES:
                match = rx.match(path)
                if match and m == method:
                    return await getattr(self, f"_api_{name}")(call, *match.groups())
            known = any(rx.match(path) for _, rx, _ in ROUTES)
            return self._error(call, 405 if known else 404, f"{method} {path[:100]} is not an API call",
                               body_unread=has_body)
        except Dropped:
            self._log(call, "connection dropped mid-upload: %s %s discarded", method, path[:100])
            return None  # nobody to answer
        except Stalled:
            self._log(call, "connection dropped mid-upload: %s %s discarded", method, path[:100])
            return self._error(call, 408, f"no byte of the body arrived for {STALL_TIMEOUT_S} s; "
                                          "nothing was stored, send it again", body_unread=True)
        except StoreError as e:
            return self._error(call, e.status, str(e), body_unread=has_body and not call.body_read)
        except Exception as e:  # a bug: answer 500, keep serving
            self._log(call, "internal error: %s: %s", type(e).__name__, e)
            return self._error(call, 500, f"internal error ({type(e).__name__}); the take's stored chunks "
                                          "are intact", body_unread=has_body and not call.body_read)

    async def _page(self, call: Call, method: str, path: str, query: dict) -> Response:
        if method != "GET":
            return self._error(call, 405, "pages are GET only", body_unread=True)
        if path == "/sessions":
            if not authorised(call, self.server.token, query):
                return self._send(call, 401, b"<p>Open /sessions?token=TOKEN (printed by the server).</p>",
                                  "text/html; charset=utf-8")
            takes = await run_in_threadpool(self.server.store.list)
            return self._send(call, 200, sessions_page(takes), "text/html; charset=utf-8",
                              {"Content-Security-Policy": CSP})
        name = "index.html" if path == "/" else path[1:]
        if name not in STATIC_FILES:
            return self._error(call, 404, "not found")
        ctype = STATIC_TYPES[name[name.rindex("."):]]
        return self._send(call, 200, await run_in_threadpool(static_file, name), ctype,
                          {"Content-Security-Policy": CSP})

    # -- API ------------------------------------------------------------------
    async def _api_create(self, call: Call) -> Response:
        body = await read_body(call, MAX_JSON_BYTES)
        return self._json(call, 201, await run_in_threadpool(self.server.store.create, body))

    async def _api_list(self, call: Call) -> Response:
        return self._json(call, 200, {"sessions": await run_in_threadpool(self.server.store.list)})

    async def _api_status(self, call: Call, sid) -> Response:
        return self._json(call, 200, await run_in_threadpool(self.server.store.status, sid))

    async def _api_chunk(self, call: Call, sid, kind, n) -> Response:
        store = self.server.store
        await run_in_threadpool(store.status, sid)  # 404/409 before reading a large body
        data = await read_body(call, store.max_chunk_bytes)
        return self._json(call, 200, await run_in_threadpool(store.put_chunk, sid, kind, int(n), data))

    async def _api_finish(self, call: Call, sid) -> Response:
        body = await read_body(call, MAX_JSON_BYTES)
        return self._json(call, 200, await run_in_threadpool(self.server.store.finish, sid, body))

    async def _api_review(self, call: Call, sid) -> Response:
        body = await read_body(call, MAX_JSON_BYTES)
        return self._json(call, 200, await run_in_threadpool(self.server.store.set_review, sid, body))


__all__ = ["METHODS", "ROUTES", "CaptureApp"]
