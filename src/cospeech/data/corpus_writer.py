"""Writing a corpus: :class:`CorpusWriter` (format in :mod:`cospeech.data.corpus`)."""

from __future__ import annotations

import json
import math
import os
from collections import Counter
from pathlib import Path

import numpy as np

from .. import FPS, SAMPLE_RATE
from ..errors import UserError
from ..io import atomic_write, fsync_dir, validate_dirvec
from ..skeleton import DIM
from .corpus import Corpus
from .corpus_format import F32, FORMAT, INDEX, SHARD_RE, VERSION, CorpusError, check_entry


def _json_ok(obj, what: str):
    try:
        json.dumps(obj, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise CorpusError(f"{what} must be JSON-serialisable ({e})") from None
    return obj


class CorpusWriter:
    """Create a corpus or append to one, atomically.

    ``with CorpusWriter(path, meta={...}) as w: w.add(...)``.  Readers see
    nothing until the block ends without an exception; then the new shards
    are fsynced and ``corpus.json`` replaced in one rename.  An exception
    (or a killed process) leaves the previous corpus unchanged.
    ``append=False`` refuses an existing corpus; ``append=True`` adds to it
    (or creates it).  ``meta`` is merged into the corpus meta.  One writer at
    a time (exclusive ``flock`` on ``.lock``).  New shards are started every
    ``shard_bytes`` of motion.  Without ``with``, call :meth:`close`.
    """

    def __init__(self, path, *, meta: dict | None = None, append: bool = False,
                 shard_bytes: int = 1 << 30):
        self.path, self._limit = Path(path), int(shard_bytes)
        meta = _json_ok(dict(meta or {}), "corpus meta")
        exists = (self.path / INDEX).exists()
        if exists and not append:
            raise CorpusError(f"{self.path} already holds a corpus (pass append=True to add to it)")
        if self.path.exists() and not self.path.is_dir():
            raise CorpusError(f"{self.path} exists and is not a directory")
        if not exists and self.path.is_dir() and not all(_leftover(p.name) for p in self.path.iterdir()):
            raise CorpusError(f"{self.path} is a non-empty directory without a {INDEX}; refusing to write")
        self.path.mkdir(parents=True, exist_ok=True)
        self._lock = open(self.path / ".lock", "a")
        self._done, self._new, self._created, self._set = False, [], [], None
        try:
            try:
                import fcntl
                fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except ImportError:
                pass
            except OSError:
                raise CorpusError(f"{self.path}: another writer is active") from None
            self._index = Corpus(self.path)._index if (self.path / INDEX).exists() else {
                "format": FORMAT, "version": VERSION, "fps": FPS, "sr": SAMPLE_RATE, "dim": DIM,
                "meta": {}, "shards": {}, "clips": []}
            for p in self.path.iterdir():  # leftovers of a killed writer
                if _leftover(p.name) and p.name != ".lock" and p.name not in self._index["shards"]:
                    p.unlink()
        except BaseException:
            self._lock.close()
            raise
        self._index["meta"].update(meta)
        self._ids = {c["id"] for c in self._index["clips"]}
        self._per_speaker = dict(Counter(c["speaker"] for c in self._index["clips"]))

    def _roll(self, sync: bool = False) -> None:
        """Close the current shard set (recording it in the index table)."""
        for name, f, n in (self._set or {}).values():
            f.flush()
            if sync:
                os.fsync(f.fileno())
            f.close()
            self._index["shards"][name] = {"bytes": n}
        self._set = {}
        nums = [int(m.group(2)) for p in self.path.iterdir() if (m := SHARD_RE.match(p.name))]
        self._num = max(nums, default=-1) + 1

    def _write(self, kind: str, data: bytes, unit: int) -> dict:
        if kind not in self._set:
            name = f"{kind}-{self._num:04d}.{'jsonl' if kind == 'words' else 'f32'}"
            self._created.append(self.path / name)
            self._set[kind] = [name, open(self.path / name, "xb"), 0]
        cur = self._set[kind]
        cur[1].write(data)
        cur[2] += len(data)
        return {"shard": cur[0], "offset": (cur[2] - len(data)) // unit}

    def add(self, *, speaker: str, domain: str, split: str, dirvec, audio, sr: int = SAMPLE_RATE,
            fps: int = FPS, words=None, meta: dict | None = None, id: str | None = None) -> str:
        """Add one clip; returns its id (default ``"<speaker>-<k:05d>"``).

        ``dirvec``: (T, 126) unit dirvecs in the TED frame at ``fps`` (must be
        15); ``audio``: (N,) mono float at ``sr`` (must be 16000), same
        duration within 0.1 s; ``words``: iterable of ``(word, start_s, end_s)``.
        """
        if self._done:
            raise CorpusError("this CorpusWriter is closed")
        if id is None:
            k = self._per_speaker.get(speaker, 0)
            while f"{speaker}-{k:05d}" in self._ids:
                k += 1
            id = f"{speaker}-{k:05d}"
        where = f"clip {id!r}"
        try:
            dv = validate_dirvec(dirvec, what=f"{where}: dirvec")
        except UserError as e:
            raise CorpusError(str(e)) from None
        au = np.asarray(audio)
        if au.ndim != 1 or not np.issubdtype(au.dtype, np.floating) or not np.all(np.isfinite(au)):
            raise CorpusError(f"{where}: audio must be a finite 1-D float array (mono), got "
                              f"shape {au.shape}, dtype {au.dtype}")
        entry = {"id": id, "speaker": speaker, "domain": domain, "split": split,
                 "n_frames": len(dv), "n_samples": len(au), "fps": fps, "sr": sr}
        try:
            check_entry(entry)
        except (CorpusError, TypeError) as e:
            raise CorpusError(f"{where}: {e}") from None
        if id in self._ids:
            raise CorpusError(f"duplicate clip id {id!r}")
        entry.update(fps=FPS, sr=SAMPLE_RATE, meta=_json_ok(dict(meta or {}), f"{where}: meta"))
        try:
            words = [[str(a), float(s), float(t)] for a, s, t in ([] if words is None else words)]
        except (TypeError, ValueError) as e:
            raise CorpusError(f"{where}: words must be (word, start_s, end_s) triples ({e})") from None
        if any(not (math.isfinite(s) and math.isfinite(t) and s <= t) for _, s, t in words):
            raise CorpusError(f"{where}: word times must be finite with start <= end")
        motion = np.ascontiguousarray(dv, F32).tobytes()
        cur = (self._set or {}).get("motion")
        if self._set is None or (cur and cur[2] + len(motion) > self._limit):
            self._roll()
        entry["motion"] = self._write("motion", motion, DIM * 4)
        entry["audio"] = self._write("audio", np.ascontiguousarray(au, F32).tobytes(), 4)
        if words:
            line = (json.dumps(words, ensure_ascii=False) + "\n").encode()
            entry["words"] = {**self._write("words", line, 1), "length": len(line)}
        self._new.append(entry)
        self._ids.add(id)
        self._per_speaker[speaker] = self._per_speaker.get(speaker, 0) + 1
        return id

    def close(self) -> None:
        """Commit: fsync the new shards, then atomically replace the index."""
        if self._done:
            return
        try:
            self._roll(sync=True)
            self._index["clips"] = self._index["clips"] + self._new
            with atomic_write(self.path / INDEX, "w") as f:
                json.dump(self._index, f, separators=(",", ":"), allow_nan=False)
            fsync_dir(self.path)
        except BaseException:
            self.abort()
            raise
        self._done = True
        self._lock.close()

    def abort(self) -> None:
        """Discard everything added by this writer; the index is untouched."""
        if self._done:
            return
        for _, f, _ in (self._set or {}).values():
            f.close()
        for p in self._created:
            p.unlink(missing_ok=True)
        self._done = True
        self._lock.close()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close() if exc_type is None else self.abort()
        return False


def _leftover(name: str) -> bool:
    """Names a writer may find in a corpus directory besides the index."""
    return bool(name == ".lock" or SHARD_RE.match(name)
                or (name.startswith(f".{INDEX}.") and name.endswith(".tmp")))
