"""The capture server's pages: the static files of the capture page and the ``/sessions`` list.

``/`` is ``static/index.html`` (no token needed: it holds no data); the
other static files are served by name (:data:`STATIC_FILES`), all with the
Content-Security-Policy :data:`CSP`.  ``/sessions?token=TOKEN`` is
:func:`sessions_page`.
"""

from __future__ import annotations

import html
from importlib import resources

STATIC_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                ".css": "text/css; charset=utf-8"}
STATIC_FILES = ("index.html", "style.css", "capture.js", "uploader.js", "audio.js",
                "pcm-worklet.js", "hud.js", "review.js", "xrmath.js")
CSP = ("default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
       "connect-src 'self'; worker-src 'self'; object-src 'none'; base-uri 'none'")


def static_file(name: str) -> bytes:
    """The bytes of ``static/<name>`` (one of :data:`STATIC_FILES`)."""
    return resources.files("cospeech.capture").joinpath("static", name).read_bytes()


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


__all__ = ["CSP", "STATIC_FILES", "STATIC_TYPES", "sessions_page", "static_file"]
