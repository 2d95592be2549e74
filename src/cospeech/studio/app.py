"""The studio's ASGI application: the page, and the JSON API behind it (the capture server's stack).

Every ``/api`` call needs ``Authorization: Bearer TOKEN`` (the token printed
by ``cospeech studio``), else 401.  JSON answers; errors are ``{"error":
"one-line message"}``: 400 bad input, 401 bad token, 404 unknown id or path,
409 robot busy, 411 no Content-Length, 413 upload over 16 MiB.

``GET  /api/info``                       model, tuned g_s / g_a, samplers, voices, skeleton parents
``GET  /api/people``                     enrolled people
``POST /api/recordings``                 body: a motion .npz / .bvh (``X-Filename``) -> its timeline
``POST /api/recordings/take``            ``{"take"}``: a Quest take of ``--captures``
``POST /api/recordings/world``           ``{"clip"}``: a clip of the ``--world`` corpus
``GET  /api/captures`` / ``/api/world``  what those folders offer
``POST /api/people``                     ``{"recording", "name", "start_s"}``: enroll (9.6 s from start_s)
``GET  /api/people/{id}/preview``        the enrollment span, (72, 43, 3) at 7.5 Hz
``DELETE /api/people/{id}``
``POST /api/speech``                     body: a sound file (``X-Filename``, ``X-Source: microphone``)
``POST /api/speech/tts``                 ``{"text", "voice"}``
``GET  /api/speech/{id}/audio``          the 16 kHz WAV
``POST /api/generate``                   ``{"speech", "people": [id | "prior"], "g_s", "g_a", "sampler",
                                         "steps", "seed"}`` -> ``{"job"}``
``GET  /api/jobs/{id}/events``           server-sent events, one per window (:mod:`.jobs`)
``GET  /api/results/{id}``               tracks: positions (T, 43, 3), NAO angles (T, 8), NAO arm points
``GET  /api/results/{id}/audio``
``GET  /api/results/{id}/export/{track}/{npz|bvh|json|mp4}``  a download
``POST /api/robot/play``                 ``{"result", "track", "url"}`` (url "" = the virtual NAO)
``GET  /api/robot/status``               state, plan, reported angles ``[[t, 8 angles], ...]``
``POST /api/compare``                    ``{"path"}``: a report folder -> tables, figures, speakers
``GET  /api/compare/figure/{name}``      a report figure (PNG)
``POST /api/compare/speaker``            ``{"speaker"}`` -> ``{"result"}`` or ``{"job", "real"}``

Pages: ``/`` and the static files of ``static/`` (no token: they hold no data).
Blocking work runs in Starlette's thread pool; the event stream polls its job.
"""

from __future__ import annotations

import asyncio
import json
import re
import sys
from importlib import resources

from starlette.concurrency import run_in_threadpool
from starlette.responses import Response, StreamingResponse

from ..capture.request import MAX_JSON_BYTES, Call, Dropped, Stalled, authorised, read_body
from ..capture.store import StoreError
from ..errors import UserError
from .inputs import MAX_UPLOAD_BYTES
from .robot import Busy
from .store import NotFound

STATIC_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                ".css": "text/css; charset=utf-8"}
STATIC_FILES = ("index.html", "style.css", "studio.js", "api.js", "view3d.js", "people.js", "charts.js",
                "compare.js", "mic.js")
CSP = ("default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; "
       "media-src 'self' blob:; connect-src 'self'; object-src 'none'; base-uri 'none'")
_ID = r"([a-z0-9][a-z0-9-]{0,47})"
ROUTES = [
    ("GET", r"/api/info", "info", "json"), ("GET", r"/api/people", "people", "json"),
    ("POST", r"/api/recordings", "upload_recording", "upload"),
    ("POST", r"/api/recordings/take", "take_recording", "body"),
    ("POST", r"/api/recordings/world", "world_recording", "body"),
    ("GET", r"/api/captures", "captures_list", "json"), ("GET", r"/api/world", "world_list", "json"),
    ("POST", r"/api/people", "enroll", "body"),
    ("GET", rf"/api/people/{_ID}/preview", "preview", "json"),
    ("DELETE", rf"/api/people/{_ID}", "delete_person", "json"),
    ("POST", r"/api/speech", "upload_speech", "upload"), ("POST", r"/api/speech/tts", "tts", "body"),
    ("GET", rf"/api/speech/{_ID}/audio", "speech_wav", "wav"),
    ("POST", r"/api/generate", "generate", "body"),
    ("GET", rf"/api/jobs/{_ID}/events", "events", "sse"),
    ("GET", rf"/api/results/{_ID}", "result", "json"),
    ("GET", rf"/api/results/{_ID}/audio", "result_audio", "wav"),
    ("GET", rf"/api/results/{_ID}/export/([0-9]{{1,2}})/([a-z0-9]{{1,5}})", "export", "file"),
    ("POST", r"/api/robot/play", "robot_play", "body"), ("GET", r"/api/robot/status", "robot_status", "json"),
    ("POST", r"/api/compare", "compare", "body"),
    ("GET", r"/api/compare/figure/([A-Za-z0-9_.-]{1,80})", "compare_figure", "png"),
    ("POST", r"/api/compare/speaker", "compare_speaker", "body"),
]
ROUTES = [(m, re.compile(f"^{rx}$"), name, kind) for m, rx, name, kind in ROUTES]


def static_file(name: str) -> bytes:
    return resources.files("cospeech.studio").joinpath("static", name).read_bytes()


#: An upload over the limit but at most this large is read and dropped before the 413 is sent (a browser
#: that is still sending when the server answers sees a network error, not the message).
DRAIN_BYTES = 4 * MAX_UPLOAD_BYTES


async def _drain(call: Call) -> bool:
    """Read the request body to its end, keeping nothing; False when the client went away."""
    while True:
        try:
            message = await asyncio.wait_for(call.request.receive(), 60)
        except asyncio.TimeoutError:
            return False
        if message["type"] == "http.disconnect":
            return False
        if not message.get("more_body", False):
            return True


def _status(e: UserError) -> int:
    if isinstance(e, StoreError):
        return e.status
    return 404 if isinstance(e, NotFound) else 409 if isinstance(e, Busy) else 400


class StudioApp:
    """The ASGI application; ``server`` supplies ``store`` (the :class:`~.handlers.Studio`), ``token``, ``quiet``."""

    def __init__(self, server):
        self.server = server

    @property
    def studio(self):
        return self.server.store

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            return
        call = Call(scope, receive)
        response = await self._dispatch(call)
        if response is not None:
            await response(scope, receive, send)

    def _log(self, call: Call, status: int) -> None:
        if not self.server.quiet:
            sys.stderr.write(f"[studio] {call.client} \"{call.requestline}\" {status}\n"
                             .replace(self.server.token, "<token>"))

    def _send(self, call: Call, status: int, body: bytes, ctype: str, extra: dict | None = None) -> Response:
        headers = {"Content-Type": ctype, "Cache-Control": "no-store", "X-Content-Type-Options": "nosniff",
                   "Referrer-Policy": "no-referrer", **(extra or {})}
        if call.close:
            headers["Connection"] = "close"
        self._log(call, status)
        return Response(body, status_code=status, headers=headers)

    def _json(self, call: Call, status: int, obj) -> Response:
        return self._send(call, status, json.dumps(obj).encode(), "application/json")

    def _error(self, call: Call, status: int, message: str, *, body_unread: bool = False) -> Response:
        if body_unread:
            call.close = True
        extra = {"WWW-Authenticate": 'Bearer realm="cospeech-studio"'} if status == 401 else None
        return self._send(call, status, json.dumps({"error": message}).encode(), "application/json", extra)

    async def _dispatch(self, call: Call) -> Response | None:
        method = "GET" if call.method == "HEAD" else call.method
        path = call.path
        headers = call.request.headers
        has_body = method in ("PUT", "POST", "DELETE") and (
            headers.get("content-length", "0") != "0" or "transfer-encoding" in headers)
        try:
            if not path.startswith("/api/"):
                return self._page(call, method, path)
            if not authorised(call, self.server.token):
                return self._error(call, 401, "missing or wrong token: open the URL cospeech studio printed",
                                   body_unread=has_body)
            for m, rx, name, kind in ROUTES:
                match = rx.match(path)
                if match and m == method:
                    return await self._api(call, name, kind, match.groups())
            known = any(rx.match(path) for _, rx, _, _ in ROUTES)
            return self._error(call, 405 if known else 404, f"{method} {path[:100]} is not an API call",
                               body_unread=has_body)
        except (Dropped, Stalled):
            return None
        except UserError as e:
            msg = str(e).strip().splitlines()[0] if str(e).strip() else "bad request"
            return self._error(call, _status(e), msg, body_unread=has_body and not call.body_read)
        except Exception as e:  # a bug: answer 500, keep serving
            if not self.server.quiet:
                sys.stderr.write(f"[studio] internal error: {type(e).__name__}: {e}\n")
            return self._error(call, 500, f"internal error ({type(e).__name__}: {str(e)[:200]})",
                               body_unread=has_body and not call.body_read)

    def _page(self, call: Call, method: str, path: str) -> Response:
        if method != "GET":
            return self._error(call, 405, "pages are GET only", body_unread=True)
        name = "index.html" if path == "/" else path[1:]
        if name not in STATIC_FILES:
            return self._error(call, 404, "not found")
        return self._send(call, 200, static_file(name), STATIC_TYPES[name[name.rindex("."):]],
                          {"Content-Security-Policy": CSP})

    async def _api(self, call: Call, name: str, kind: str, args: tuple) -> Response:
        studio = self.studio
        if kind == "sse":
            return self._events(call, studio.jobs.get(args[0]))
        fn = getattr(studio, name)
        if kind == "upload":
            h = call.request.headers
            try:
                data = await read_body(call, MAX_UPLOAD_BYTES)
            except StoreError as e:
                if e.status != 413:
                    raise
                size = int(h.get("content-length", "0") or 0)
                if size <= DRAIN_BYTES and await _drain(call):  # read it away so the client sees the answer
                    call.body_read = True
                raise StoreError(413, f"{h.get('x-filename') or 'the file'} is {size / 1e6:.1f} MB; the studio "
                                      f"takes uploads up to {MAX_UPLOAD_BYTES >> 20} MiB") from None
            extra = (h.get("x-source", ""),) if name == "upload_speech" else ()
            return self._json(call, 201, await run_in_threadpool(fn, data, h.get("x-filename", ""), *extra))
        if kind == "body":
            raw = await read_body(call, MAX_JSON_BYTES)
            try:
                body = json.loads(raw or b"{}")
            except (json.JSONDecodeError, UnicodeDecodeError):
                raise UserError("the request body is not JSON") from None
            if not isinstance(body, dict):
                raise UserError("the request body must be a JSON object")
            return self._json(call, 200, await run_in_threadpool(fn, body))
        out = await run_in_threadpool(fn, *args)
        if kind == "json":
            return self._json(call, 200, out)
        if kind == "wav":
            return self._send(call, 200, out, "audio/wav")
        if kind == "png":
            return self._send(call, 200, out, "image/png")
        data, ctype, filename = out
        return self._send(call, 200, data, ctype, {"Content-Disposition": f'attachment; filename="{filename}"'})

    def _events(self, call: Call, job) -> Response:
        """The job's events as ``text/event-stream`` (``data: JSON`` lines), from the first, until it ends."""

        async def stream():
            i = 0
            while True:
                events = job.events
                while i < len(events):
                    kind, text = events[i]
                    yield f"event: {kind}\ndata: {text}\n\n".encode()
                    i += 1
                if job.finished and i >= len(job.events):
                    return
                await asyncio.sleep(0.02)

        self._log(call, 200)
        return StreamingResponse(stream(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})


__all__ = ["CSP", "ROUTES", "STATIC_FILES", "StudioApp"]
