"""Takes on disk: chunked, resumable uploads and atomic finalisation.

Layout under the server's output folder ``DIR``::

    DIR/<id>/                      finished takes (format: :mod:`.session`)
    DIR/.partial/<id>/take.json    a take being recorded: the page's meta
    DIR/.partial/<id>/motion/000000.jsonl   accepted motion chunks (canonical)
    DIR/.partial/<id>/audio/000000.pcm      accepted audio chunks (s16le mono)

Every accepted chunk is written to a temporary file, fsynced and renamed into
place before the server answers, so a chunk is either stored whole or not at
all: a connection dropped mid-upload leaves the previous chunks untouched and
nothing of the broken one.  Re-sending a stored chunk with the same bytes is
accepted (idempotent retries); different bytes are refused (409).  The chunks
present are the resume state (:meth:`TakeStore.status`).  ``finish`` builds
the session folder beside ``DIR/<id>`` and renames it into place
(:func:`.folder.write_session`), then removes the partial folder; finishing
again returns the finished take.

Limits: a chunk over ``max_chunk_bytes`` (16 MiB) is refused with 413, and so
is any chunk that would make a take's stored total exceed ``max_take_bytes``
(default 1 GiB, about 40 minutes at 72 Hz with body tracking plus 48 kHz
audio; ``cospeech capture serve --max-take-mib``).
"""

from __future__ import annotations

import contextlib
import json
import shutil
import threading
from pathlib import Path

from ..io import atomic_write, fsync_dir
from .folder import new_id, read_meta, utc_now, write_json_atomic, write_session
from .session import (META, SessionError, loads_strict, parse_motion_lines, valid_id,
                      validate_client_meta, validate_intervals)

MAX_CHUNK_BYTES = 16 * 1024 * 1024
MAX_TAKE_BYTES = 1024 * 1024 * 1024
MAX_CHUNKS = 1_000_000
KINDS = {"motion": ".jsonl", "audio": ".pcm"}


class StoreError(SessionError):
    """A refused request: ``status`` is the HTTP status to answer with."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status


def _bad(e: SessionError) -> StoreError:
    return e if isinstance(e, StoreError) else StoreError(400, str(e))


class TakeStore:
    """All takes under ``root``; thread-safe (one lock per take)."""

    def __init__(self, root, *, max_chunk_bytes: int = MAX_CHUNK_BYTES,
                 max_take_bytes: int = MAX_TAKE_BYTES):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.partial = self.root / ".partial"
        self.partial.mkdir(exist_ok=True)
        self.max_chunk_bytes, self.max_take_bytes = int(max_chunk_bytes), int(max_take_bytes)
        self._locks: dict[str, threading.Lock] = {}
        self._guard = threading.Lock()
        for p in self.root.glob(".finish-*"):  # leftovers of a finish that died
            shutil.rmtree(p, ignore_errors=True)

    # -- helpers -------------------------------------------------------------
    def _lock(self, sid: str) -> threading.Lock:
        with self._guard:
            return self._locks.setdefault(sid, threading.Lock())

    def _check_id(self, sid) -> str:
        if not valid_id(sid):
            raise StoreError(404, f"no take {str(sid)[:80]!r} (ids look like 20260312-141503-1a2b3c4d)")
        return sid

    def _take(self, sid: str) -> dict:
        f = self.partial / sid / "take.json"
        try:
            return json.loads(f.read_text())
        except FileNotFoundError:
            if (self.root / sid / META).is_file():
                raise StoreError(409, f"take {sid} is already finished") from None
            raise StoreError(404, f"no take {sid}") from None

    def _chunks(self, sid: str, kind: str) -> dict[int, Path]:
        d = self.partial / sid / kind
        out = {}
        for p in d.glob(f"*{KINDS[kind]}"):
            if p.stem.isdigit() and len(p.stem) == 6:
                out[int(p.stem)] = p
        return dict(sorted(out.items()))

    def _stored_bytes(self, sid: str) -> int:
        return sum(p.stat().st_size for k in KINDS for p in self._chunks(sid, k).values())

    # -- API -----------------------------------------------------------------
    def create(self, body: bytes) -> dict:
        """Start a take from the page's JSON meta; returns ``{"id", limits}``."""
        try:
            meta = validate_client_meta(loads_strict(body, "session meta"))
        except SessionError as e:
            raise _bad(e) from None
        sid = new_id()
        d = self.partial / sid
        d.mkdir()
        for k in KINDS:
            (d / k).mkdir()
        write_json_atomic(d / "take.json", {"id": sid, "created_utc": utc_now(), **meta})
        fsync_dir(self.partial)
        return {"id": sid, "max_chunk_bytes": self.max_chunk_bytes, "max_take_bytes": self.max_take_bytes}

    def status(self, sid) -> dict:
        """Which chunks are stored (the resume state), or the finished take's summary."""
        sid = self._check_id(sid)
        if (self.root / sid / META).is_file():
            return summary(self.root / sid)
        take = self._take(sid)
        return {"id": sid, "state": "recording", "created_utc": take["created_utc"],
                "speaker": take.get("speaker"),
                "motion_chunks": list(self._chunks(sid, "motion")),
                "audio_chunks": list(self._chunks(sid, "audio")),
                "bytes": self._stored_bytes(sid), "max_take_bytes": self.max_take_bytes}

    def put_chunk(self, sid, kind: str, n: int, data: bytes) -> dict:
        """Store chunk ``n`` of ``kind`` ("motion" or "audio") atomically."""
        sid = self._check_id(sid)
        if kind not in KINDS:
            raise StoreError(404, f"unknown stream {kind!r} (motion or audio)")
        if not 0 <= n < MAX_CHUNKS:
            raise StoreError(400, f"chunk index must be 0..{MAX_CHUNKS - 1}")
        if len(data) > self.max_chunk_bytes:
            raise StoreError(413, f"chunk of {len(data)} bytes exceeds {self.max_chunk_bytes} bytes")
        with self._lock(sid):
            take = self._take(sid)
            what = f"{kind} chunk {n}"
            try:
                if kind == "motion":
                    frames, data = parse_motion_lines(data, len(take["joints"]["body"]), what)
                    self._check_order(sid, n, frames[0]["t"], frames[-1]["t"])
                elif len(data) == 0 or len(data) % 2:
                    raise SessionError(f"{what}: audio must be a non-empty run of 16-bit samples "
                                       f"(got {len(data)} bytes)")
            except SessionError as e:
                raise _bad(e) from None
            path = self.partial / sid / kind / f"{n:06d}{KINDS[kind]}"
            if path.exists():
                if path.read_bytes() == data:
                    return {"id": sid, "kind": kind, "chunk": n, "bytes": len(data), "stored": False}
                raise StoreError(409, f"{what} is already stored with different content")
            total = self._stored_bytes(sid) + len(data)
            if total > self.max_take_bytes:
                raise StoreError(413, f"{what} would bring the take to {total} bytes, over the "
                                      f"per-take cap of {self.max_take_bytes} bytes (--max-take-mib)")
            with atomic_write(path, "wb") as f:  # temp file, fsync, rename: stored whole or not at all
                f.write(data)
            fsync_dir(path.parent)
            return {"id": sid, "kind": kind, "chunk": n, "bytes": len(data), "stored": True}

    def _time_range(self, path: Path) -> tuple[float, float]:
        lines = path.read_bytes().splitlines()
        return json.loads(lines[0])["t"], json.loads(lines[-1])["t"]

    def _check_order(self, sid: str, n: int, t0: float, t1: float) -> None:
        chunks = self._chunks(sid, "motion")
        before = [k for k in chunks if k < n]
        after = [k for k in chunks if k > n]
        if before and self._time_range(chunks[before[-1]])[1] >= t0:
            raise SessionError(f"motion chunk {n}: its first time {t0:.6f} s is not after the "
                               f"end of chunk {before[-1]}")
        if after and self._time_range(chunks[after[0]])[0] <= t1:
            raise SessionError(f"motion chunk {n}: its last time {t1:.6f} s is not before the "
                               f"start of chunk {after[0]}")

    def finish(self, sid, body: bytes = b"{}") -> dict:
        """Finalise a take atomically.

        ``body``: ``{"motion_chunks": K, "audio_chunks": M, "excluded": [...]}``
        (chunks 0..K-1 and 0..M-1 must all be stored and no others), or
        ``{"recover": true}`` to finalise whatever contiguous chunks are
        stored (after a page crash).  Finishing a finished take returns it.
        """
        sid = self._check_id(sid)
        try:
            req = loads_strict(body or b"{}", "finish request")
            if not isinstance(req, dict) or set(req) - {"motion_chunks", "audio_chunks", "excluded", "recover"}:
                raise SessionError("finish request must be an object with motion_chunks, "
                                   "audio_chunks, excluded or recover")
            excluded = validate_intervals(req.get("excluded", []))
        except SessionError as e:
            raise _bad(e) from None
        with self._lock(sid):
            done = self.root / sid
            if (done / META).is_file():
                shutil.rmtree(self.partial / sid, ignore_errors=True)
                return {**summary(done), "already_finished": True}
            take = self._take(sid)
            chunks = {k: self._chunks(sid, k) for k in KINDS}
            for kind in KINDS:
                have = list(chunks[kind])
                if req.get("recover"):
                    want = len(have)
                else:
                    want = req.get(f"{kind}_chunks")
                    if isinstance(want, bool) or not isinstance(want, int) or want < 0:
                        raise StoreError(400, f"finish request needs {kind}_chunks (a count)")
                missing = sorted(set(range(want)) - set(have))
                if missing:
                    raise StoreError(409, f"{kind} chunks missing: {missing[:50]} "
                                          "(upload them, then finish again)")
                if len(have) != want:
                    raise StoreError(409, f"{len(have) - want} {kind} chunk(s) beyond the "
                                          f"{want} announced: {[k for k in have if k >= want][:50]}")
            meta = {k: v for k, v in take.items()}
            meta.update(finished_utc=utc_now(), excluded=excluded,
                        recovered=bool(req.get("recover")))
            try:
                out = write_session(done, meta, (p.read_bytes() for p in chunks["motion"].values()),
                                    (p.read_bytes() for p in chunks["audio"].values()))
            except SessionError as e:
                raise StoreError(409, f"cannot finish take {sid}: {e}") from None
            shutil.rmtree(self.partial / sid, ignore_errors=True)
            return {**summary(done, out), "already_finished": False}

    def set_review(self, sid, body: bytes) -> dict:
        """Replace a finished take's excluded intervals (``{"excluded": [...]}``)."""
        sid = self._check_id(sid)
        try:
            req = loads_strict(body, "review")
            if not isinstance(req, dict) or set(req) != {"excluded"}:
                raise SessionError("review must be {\"excluded\": [[start_s, end_s], ...]}")
            excluded = validate_intervals(req["excluded"])
        except SessionError as e:
            raise _bad(e) from None
        from .review import set_excluded
        with self._lock(sid):
            if not (self.root / sid / META).is_file():
                raise StoreError(409 if (self.partial / sid).is_dir() else 404,
                                 f"take {sid} is not finished")
            set_excluded(self.root / sid, excluded)
            return summary(self.root / sid)

    def list(self) -> list[dict]:
        """Summaries of every take, finished and recording, oldest first."""
        out = []
        for p in sorted(self.root.iterdir()):
            if valid_id(p.name) and (p / META).is_file():
                with contextlib.suppress(SessionError):
                    out.append(summary(p))
        for p in sorted(self.partial.iterdir()):
            if valid_id(p.name) and (p / "take.json").is_file() and not (self.root / p.name).exists():
                with contextlib.suppress(StoreError, ValueError, KeyError):
                    out.append(self.status(p.name))
        return sorted(out, key=lambda s: s["id"])


def summary(path: Path, meta: dict | None = None) -> dict:
    """A finished take's one-line summary (for lists and API answers)."""
    m = meta or read_meta(path)
    mo, au = m["motion"], m["audio"]
    return {"id": m["id"], "state": "finished", "created_utc": m.get("created_utc"),
            "speaker": m.get("speaker"), "frames": mo["frames"],
            "duration_s": round(mo["t_last"] - mo["t_first"], 3), "audio_s": au["duration_s"],
            "tracked": mo["tracked"], "body_tracking": bool(m["joints"]["body"]),
            "excluded": m["excluded"], "session_mode": m.get("session_mode")}
