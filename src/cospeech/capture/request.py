"""One HTTP request of the capture server: routing state, bearer token, and the streamed body.

:class:`Call` wraps the Starlette request with the raw path (ids are checked
before any percent-decoding).  :func:`read_body` streams an upload body with
its limits — the body of a chunk ``PUT`` is refused (413) from its
``Content-Length`` before any of it is read, a body that stalls for
:data:`STALL_TIMEOUT_S` raises :class:`Stalled` (answered 408) and a client
that goes away raises :class:`Dropped` (nothing is stored, nobody is
answered).
"""

from __future__ import annotations

import asyncio
import hmac
from urllib.parse import parse_qs, urlsplit

from starlette.requests import Request

from .store import StoreError

#: Seconds a connection may send nothing while the server waits for its request
#: head or body (then it is dropped), and the idle keep-alive time.
STALL_TIMEOUT_S = 60
#: Largest JSON body accepted by the non-chunk endpoints.
MAX_JSON_BYTES = 1 << 20


class Dropped(Exception):
    """The client went away before its whole body arrived."""


class Stalled(Exception):
    """The client sent no byte of its body for ``STALL_TIMEOUT_S``."""


class Call:
    """One request being answered: the Starlette request and its routing state.

    ``path`` / ``query``: the raw (not percent-decoded) path and the parsed
    query; ``requestline``: as http.server logs it; ``body_read``: the body
    was consumed; ``close``: answer with ``Connection: close``.
    """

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


def authorised(call: Call, token: str, query: dict | None = None) -> bool:
    """Whether ``call`` carries ``token`` (``Authorization: Bearer``, or ``?token=`` when ``query`` is given)."""
    got = call.request.headers.get("authorization", "")
    given = got[7:].strip() if got.startswith("Bearer ") else ""
    if not given and query is not None:
        given = (query.get("token") or [""])[0]
    return hmac.compare_digest(given.encode(), token.encode())


async def read_body(call: Call, limit: int) -> bytes:
    """The request body of ``call``, streamed; refused before reading when it is over ``limit`` bytes.

    A :class:`StoreError` 411 without a Content-Length (or with chunked
    transfer encoding), 400 for a negative one, 413 over ``limit``;
    :class:`Stalled` when no byte arrives for :data:`STALL_TIMEOUT_S`,
    :class:`Dropped` when the client goes away first.  Never holds more than
    ``limit`` bytes.
    """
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
            raise Stalled() from None
        if message["type"] == "http.disconnect":
            raise Dropped()
        part = message.get("body", b"")
        got += len(part)
        if got > n:  # never: the server frames the body by its Content-Length
            raise StoreError(413, f"body of more than {n} bytes exceeds its Content-Length")
        if part:
            parts.append(part)
        more = message.get("more_body", False)
    if got < n:
        raise Dropped()
    call.body_read = True
    return b"".join(parts)


__all__ = ["MAX_JSON_BYTES", "STALL_TIMEOUT_S", "Call", "Dropped", "Stalled", "authorised", "read_body"]
