"""Connecting to NAOqi: the ``qi`` import, robot URLs, NAOqi 2.9 authentication and Ctrl-C deferral.

Holds :func:`normalize_url`, :func:`connect` (a ``qi.Session`` with
optional user/token authentication), the lazy ``qi`` import :func:`_qi`,
:class:`RobotError` and small helpers the player shares (``_first_line``,
``_sigint_deferred``, ``_POLL_MS``).  Re-exported by :mod:`cospeech.robot.nao`.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from urllib.parse import urlsplit

from ...errors import UserError

#: Default NAOqi ports: plain TCP (NAOqi ≤ 2.8, virtual NAO) and TLS with authentication (NAOqi ≥ 2.9).
TCP_PORT, TLS_PORT = 9559, 9503
_POLL_MS = 50


class RobotError(RuntimeError):
    """The robot (or virtual NAO) refused a command or a call failed; one-line message."""


_QI = None


def _qi():
    """Import ``qi`` (once) and silence its 'No Application was created' path warning."""
    global _QI
    if _QI is None:
        try:
            import qi
        except ImportError as e:  # pragma: no cover - qi is a dependency
            raise UserError(f"the 'qi' package (libqi-python) is needed for NAOqi: pip install qi==3.1.5 "
                            f"({e})") from None
        qi.logging.setFilters("-qi.path.sdklayout")
        _QI = qi
    return _QI


def normalize_url(url: str) -> str:
    """``HOST``, ``HOST:PORT``, ``tcp://HOST[:PORT]`` or ``tcps://HOST[:PORT]`` -> a full qi URL.

    Default ports: 9559 for ``tcp``, 9503 for ``tcps``.
    """
    if not isinstance(url, str) or not url.strip():
        raise UserError("robot URL is empty")
    url = url.strip()
    if "://" not in url:
        url = "tcp://" + url
    parts = urlsplit(url)
    if parts.scheme not in ("tcp", "tcps"):
        raise UserError(f"robot URL must start with tcp:// or tcps://, got {url!r}")
    try:
        port = parts.port
    except ValueError:
        raise UserError(f"bad port in robot URL {url!r}") from None
    if not parts.hostname:
        raise UserError(f"no host in robot URL {url!r}")
    port = port if port is not None else (TLS_PORT if parts.scheme == "tcps" else TCP_PORT)
    host = f"[{parts.hostname}]" if ":" in parts.hostname else parts.hostname
    return f"{parts.scheme}://{host}:{port}"


class _Authenticator:
    """qi client authenticator: NAOqi 2.9's user/token capability map."""

    def __init__(self, user: str, token: str):
        self._data = {"user": user, "token": token}

    def initialAuthData(self):  # noqa: N802 - qi API
        return dict(self._data)

    def _processAuth(self, data):  # noqa: N802 - qi API; NAOqi 2.9 needs no second round
        return {}


class _AuthenticatorFactory:
    def __init__(self, user: str, token: str):
        self.user, self.token = user, token

    def newAuthenticator(self):  # noqa: N802 - qi API
        return _Authenticator(self.user, self.token)

    def authVersionMajor(self):  # noqa: N802 - qi API
        return 1

    def authVersionMinor(self):  # noqa: N802 - qi API
        return 0


def connect(url: str, *, user: str | None = None, token: str | None = None, timeout: float = 10.0):
    """Open a ``qi.Session`` to ``url`` (see :func:`normalize_url`); close it when done.

    ``user``/``token``: NAOqi 2.9 credentials (both or neither), sent through
    ``Session.setClientAuthenticatorFactory``.  Raises :class:`UserError` when
    the robot cannot be reached within ``timeout`` seconds or refuses.
    """
    qi = _qi()
    url = normalize_url(url)
    if (user is None) != (token is None):
        raise UserError("give both a user and a password/token for NAOqi authentication, or neither")
    session = qi.Session()
    try:
        if user is not None:
            if not hasattr(session, "setClientAuthenticatorFactory"):
                raise UserError("NAOqi authentication is unsupported by this qi package "
                                "(no Session.setClientAuthenticatorFactory)")
            session.setClientAuthenticatorFactory(_AuthenticatorFactory(user, token))
        fut = session.connect(url, _async=True)
        deadline = time.monotonic() + timeout
        while not fut.isFinished():
            if time.monotonic() > deadline:
                with contextlib.suppress(Exception):
                    fut.cancel()
                raise UserError(f"cannot reach {url}: no answer within {timeout:g} s")
            fut.wait(_POLL_MS)
        if fut.hasError():
            raise UserError(f"cannot connect to {url}: {_first_line(fut.error())}")
    except BaseException:
        session.close()
        raise
    return session


def _first_line(msg) -> str:
    lines = [s for s in str(msg).strip().splitlines() if s.strip()]
    return lines[0] if lines else str(msg)


@contextlib.contextmanager
def _sigint_deferred():
    """Ignore Ctrl-C while the arms go to rest (main thread only); restore afterwards."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
