"""``cospeech studio``'s server: the capture server's stack (Starlette on uvicorn) with the studio app.

:func:`make_studio_server` loads the model once (:class:`~.handlers.Studio`)
and returns a :class:`~cospeech.capture.server.CaptureServer` serving
:class:`~.app.StudioApp`, bound at once (port 0 picks a free port).  Plain
HTTP: the studio is for this machine (``--host 127.0.0.1``); on another host
a self-signed certificate is made as for ``capture serve``.
"""

from __future__ import annotations

from ..capture.server import CaptureServer, is_loopback
from ..errors import UserError
from .app import StudioApp
from .handlers import Studio


def make_studio_server(data, *, model: str | None = None, host: str = "127.0.0.1", port: int = 8000,
                       token: str | None = None, captures=None, world=None, report=None,
                       quiet: bool = False) -> CaptureServer:
    """A ready studio server storing its state in ``data``; ``server.store`` is the :class:`Studio`."""
    if token is not None and len(token) < 16:
        raise UserError("--token must be at least 16 characters")
    if not 0 <= int(port) < 65536:
        raise UserError(f"--port must be 0..65535, got {port}")
    ctx = None
    if not is_loopback(host):
        from ..capture.tls import ensure_certificate, server_context
        from pathlib import Path
        Path(data).mkdir(parents=True, exist_ok=True)
        ctx = server_context(*ensure_certificate(data, host))
    studio = Studio(data, model=model, captures=captures, world=world, report=report)
    try:
        return CaptureServer(studio, host=host, port=port, token=token, ssl_context=ctx, quiet=quiet,
                             app_factory=StudioApp)
    except OSError as e:
        studio.close()
        raise UserError(f"cannot listen on {host}:{port}: {e.strerror or e}") from None


__all__ = ["make_studio_server"]
