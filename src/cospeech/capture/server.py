"""``cospeech capture serve``: the capture page and the upload API (Starlette on uvicorn).

The HTTP API, its statuses and the pages are described in :mod:`.app`
(:class:`~.app.CaptureApp`, the ASGI application); request bodies are
streamed by :mod:`.request`; the pages are :mod:`.pages`.

How it runs: :class:`CaptureServer` binds the listening socket itself (so
port 0 reports its port at once) and runs uvicorn (h11, asyncio) on it, in
the caller's thread or a background one; :class:`_Protocol` adds a timeout
on a request head that stalls.  :func:`make_server` builds one from the
``capture serve`` options (TLS for a non-loopback host).
"""

from __future__ import annotations

import logging
import secrets
import socket
import sys
import threading
import time
import weakref

import h11
import uvicorn
from uvicorn.protocols.http.h11_impl import H11Protocol

from .app import CaptureApp
from .request import STALL_TIMEOUT_S
from .store import MAX_CHUNK_BYTES, MAX_TAKE_BYTES, TakeStore

#: Seconds :meth:`CaptureServer.shutdown` lets requests in flight finish.
SHUTDOWN_GRACE_S = 5
SERVER_HEADER = f"cospeech-capture Python/{sys.version.split()[0]}"
#: Largest request head (request line + headers) accepted, bytes.
MAX_HEAD_BYTES = 64 * 1024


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
    :meth:`server_close` releases the socket.  ``app_factory(server)`` makes
    the ASGI application (default :class:`~.app.CaptureApp`; ``cospeech
    studio`` serves its own app on the same stack).
    """

    def __init__(self, store: TakeStore, *, host: str = "127.0.0.1", port: int = 8443,
                 token: str | None = None, ssl_context=None, quiet: bool = False, app_factory=CaptureApp):
        self.address_family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.store, self.quiet = store, quiet
        self.token = token or secrets.token_urlsafe(18)
        self.scheme = "https" if ssl_context else "http"
        self.app = app_factory(self)  # the ASGI app (CaptureApp; the studio passes its own)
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


__all__ = ["MAX_HEAD_BYTES", "SERVER_HEADER", "SHUTDOWN_GRACE_S", "CaptureServer", "is_loopback", "make_server"]
