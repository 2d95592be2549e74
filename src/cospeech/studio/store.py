"""The studio's state folder (``cospeech studio --data DIR``): people, speech and results.

Layout (each entry is a folder installed whole by :func:`cospeech.io.atomic_dir`,
so a crash never leaves a half-written one)::

    DIR/people/<id>/style.npz     the person's Style (cospeech.style, 256-d s + provenance)
                    person.json   {"id", "name", "source", "kind", "start_s", "seconds", "created"}
                    preview.json  {"fps": 7.5, "positions": (72, 43, 3)}  the 9.6-s span, every 2nd frame
    DIR/speech/<id>/speech.wav    16 kHz mono float speech
                    speech.json   {"id", "seconds", "source": "upload"|"tts"|"microphone", "text"?, "voice"?}
    DIR/results/<id>/track<i>.npz one motion per track: (T, 126) unit dirvecs at 15 Hz (+ audio)
                    result.json   {"id", "speech", "tracks": [{"person", "label"}], "settings", ...}

Ids are ``[a-z0-9][a-z0-9-]{0,47}`` (checked before any path is built).
"""

from __future__ import annotations

import json
import re
import secrets
import shutil
import threading
from pathlib import Path

from ..errors import UserError
from ..io import atomic_dir

ID_RE = re.compile(r"^[a-z0-9][a-z0-9-]{0,47}$")
KINDS = ("people", "speech", "results")


class NotFound(UserError):
    """An id that names nothing in the store (answered 404)."""


def slug(name: str, fallback: str = "item") -> str:
    """A short lower-case id stem from a display name (``"Alice B."`` -> ``"alice-b"``)."""
    s = re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")[:24].strip("-")
    return s or fallback


class StudioStore:
    """The folder ``root`` holding the studio's people, speech and results (see the module doc)."""

    def __init__(self, root) -> None:
        self.root = Path(root).expanduser().resolve()
        try:
            for kind in KINDS:
                (self.root / kind).mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise UserError(f"cannot use {root} as the studio folder: {e.strerror or e}") from None
        self._lock = threading.Lock()

    # -- ids and paths ---------------------------------------------------------
    def new_id(self, kind: str, stem: str) -> str:
        """A fresh id ``<stem>-<6 hex>`` for an entry of ``kind``."""
        with self._lock:
            while True:
                i = f"{slug(stem)}-{secrets.token_hex(3)}"
                if not (self.root / kind / i).exists():
                    return i

    def path(self, kind: str, id_: str) -> Path:
        """The folder of entry ``id_`` of ``kind`` (a :class:`NotFound` when absent or not an id)."""
        if kind not in KINDS or not isinstance(id_, str) or not ID_RE.match(id_):
            raise NotFound(f"no such {kind[:-1] if kind != 'speech' else 'speech'}: {str(id_)[:60]!r}")
        p = self.root / kind / id_
        if not p.is_dir():
            raise NotFound(f"no such {'person' if kind == 'people' else kind.rstrip('s')}: {id_}")
        return p

    def write(self, kind: str, id_: str, files: dict[str, bytes | str | dict], writers: dict | None = None) -> Path:
        """Install entry ``id_`` of ``kind`` whole: ``files`` name -> bytes / text / JSON-able dict;
        ``writers`` name -> ``fn(path)`` that writes that file (e.g. ``save_motion``)."""
        if not ID_RE.match(id_):
            raise UserError(f"bad id {id_!r}")
        dest = self.root / kind / id_
        with atomic_dir(dest, existing="replace") as tmp:
            for name, fn in (writers or {}).items():
                fn(tmp / name)
            for name, data in files.items():
                if isinstance(data, dict):
                    data = json.dumps(data)
                (tmp / name).write_bytes(data.encode() if isinstance(data, str) else data)
        return dest

    def read_json(self, kind: str, id_: str, name: str) -> dict:
        return json.loads((self.path(kind, id_) / name).read_text())

    def list(self, kind: str, meta: str) -> list[dict]:
        """``meta`` JSON of every complete entry of ``kind``, oldest first."""
        out = []
        for p in sorted((self.root / kind).iterdir(), key=lambda q: q.stat().st_mtime):
            if ID_RE.match(p.name) and (p / meta).is_file():
                try:
                    out.append(json.loads((p / meta).read_text()))
                except (OSError, json.JSONDecodeError):
                    continue
        return out

    def delete(self, kind: str, id_: str) -> None:
        shutil.rmtree(self.path(kind, id_))

    def count(self) -> dict:
        """Entries of each kind (what the tests check: nothing stored after a bad upload)."""
        return {k: sum(1 for p in (self.root / k).iterdir()) for k in KINDS}


__all__ = ["ID_RE", "KINDS", "NotFound", "StudioStore", "slug"]
