"""Reading and (atomically) writing session folders (format: :mod:`.session`).

:func:`write_session` builds a folder from streamed motion lines and PCM
bytes in a temporary directory beside the target and renames it into place
(:func:`cospeech.io.atomic_dir`),
so a session folder is either complete (``meta.json``, ``motion.jsonl``,
``audio.wav``) or absent.  :func:`load_session` reads one into numpy arrays
(NaN where a stream was not tracked) for conversion.
"""

from __future__ import annotations

import json
import math
import os
import secrets
import time
import wave
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io import atomic_dir, atomic_write
from .session import (AUDIO, FORMAT, HAND_JOINTS, META, MOTION, SCHEMA_VERSION, SessionError,
                      loads_strict, validate_meta)


def utc_now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def new_id() -> str:
    """A fresh take id: UTC ``YYYYmmdd-HHMMSS`` plus 8 random hex digits."""
    return time.strftime("%Y%m%d-%H%M%S", time.gmtime()) + "-" + secrets.token_hex(4)


def write_json_atomic(path: Path, obj) -> None:
    """Write JSON to ``path`` via a temp file + fsync + rename (:func:`cospeech.io.atomic_write`)."""
    with atomic_write(path, "w") as f:
        json.dump(obj, f, indent=1, allow_nan=False)


def write_session(out: Path, meta: dict, motion_chunks, pcm_chunks) -> dict:
    """Assemble a finished session folder at ``out`` atomically; returns its meta.

    ``meta`` holds everything but the ``format``/``motion``/``audio`` stats,
    which are computed here; ``motion_chunks`` yields canonical JSON-lines
    bytes (validated frames), ``pcm_chunks`` yields 16-bit little-endian mono
    PCM bytes at ``meta["audio"]["sample_rate"]``.  Raises
    :class:`SessionError` if times do not increase across chunks, or
    ``FileExistsError`` if ``out`` already exists.  Nothing is left behind on
    failure.
    """
    out = Path(out)
    if out.exists():
        raise FileExistsError(out)
    with atomic_dir(out, prefix=f".finish-{out.name}-") as tmp:  # a crash leaves a .finish-* the store removes
        counts = {"head": 0, "left": 0, "right": 0, "body": 0}
        n, t_first, t_last = 0, None, -math.inf
        with open(tmp / MOTION, "wb") as f:
            for chunk in motion_chunks:
                for line in chunk.splitlines():
                    fr = json.loads(line)
                    if fr["t"] <= t_last:
                        raise SessionError(f"motion frame {n}: time {fr['t']:.6f} s does not "
                                           f"increase (previous {t_last:.6f} s)")
                    t_first = fr["t"] if t_first is None else t_first
                    t_last, n = fr["t"], n + 1
                    counts["head"] += fr["head"] is not None
                    counts["left"] += fr["hands"]["left"] is not None
                    counts["right"] += fr["hands"]["right"] is not None
                    counts["body"] += fr.get("body") is not None
                f.write(chunk)
            f.flush()
            os.fsync(f.fileno())
        if n == 0:
            raise SessionError("the take has no motion frames")
        sr = int(meta["audio"]["sample_rate"])
        samples = 0
        with open(tmp / AUDIO, "wb") as raw:
            with wave.open(raw, "wb") as w:
                w.setnchannels(1)
                w.setsampwidth(2)
                w.setframerate(sr)
                for pcm in pcm_chunks:
                    if len(pcm) % 2:
                        raise SessionError("audio chunk has an odd number of bytes")
                    w.writeframes(pcm)
                    samples += len(pcm) // 2
            raw.flush()
            os.fsync(raw.fileno())
        full = {"format": FORMAT, "schema_version": SCHEMA_VERSION, **meta,
                "audio": {"file": AUDIO, "sample_rate": sr, "channels": 1, "sample_format": "PCM_16",
                          "samples": samples, "duration_s": round(samples / sr, 6)},
                "motion": {"file": MOTION, "frames": n, "t_first": t_first, "t_last": t_last,
                           "tracked": {k: round(v / n, 4) for k, v in counts.items()}}}
        full.setdefault("excluded", [])
        write_json_atomic(tmp / META, full)
    return full


def read_meta(path) -> dict:
    """The validated ``meta.json`` of a session folder."""
    path = Path(path)
    f = path / META
    if not f.is_file():
        raise SessionError(f"{path} is not a capture session (no {META})")
    try:
        d = loads_strict(f.read_text(), str(f))
    except UnicodeDecodeError:
        raise SessionError(f"{f}: not UTF-8 text") from None
    return validate_meta(d, str(f))


@dataclass
class Session:
    """A loaded take.  Arrays are float64 in reference-space metres / seconds.

    ``t`` (T,) motion times (s, take time); ``head_p`` (T, 3), ``head_q``
    (T, 4) viewer pose; ``hand_p`` (2, T, 25, 3), ``hand_q`` (2, T, 25, 4),
    ``hand_r`` (2, T, 25) for (left, right) in :data:`HAND_JOINTS` order;
    ``body_p`` (T, B, 3), ``body_q`` (T, B, 4) in ``body_names`` order.
    Untracked values are NaN.
    """

    path: Path
    meta: dict
    t: np.ndarray
    head_p: np.ndarray
    head_q: np.ndarray
    hand_p: np.ndarray
    hand_q: np.ndarray
    hand_r: np.ndarray
    body_p: np.ndarray
    body_q: np.ndarray
    body_names: tuple

    @property
    def excluded(self) -> list:
        return self.meta.get("excluded", [])

    def audio(self) -> tuple[np.ndarray, int]:
        """(samples (N,) float32 in [-1, 1], sample rate) from ``audio.wav``."""
        import soundfile as sf
        try:
            data, sr = sf.read(str(self.path / AUDIO), dtype="float32", always_2d=True)
        except Exception as e:  # libsndfile errors
            raise SessionError(f"{self.path / AUDIO}: unreadable audio ({e})") from None
        return data.mean(axis=1).astype(np.float32), int(sr)


def load_session(path) -> Session:
    """Read a finished session folder (validated) into a :class:`Session`."""
    path = Path(path)
    meta = read_meta(path)
    names = tuple(meta["joints"]["body"])
    B, J = len(names), len(HAND_JOINTS)
    try:
        lines = (path / MOTION).read_bytes().splitlines()
    except OSError as e:
        raise SessionError(f"{path / MOTION}: cannot read ({e})") from None
    T = len(lines)
    if T == 0:
        raise SessionError(f"{path / MOTION}: no frames")
    nan = np.nan
    t = np.empty(T)
    head_p, head_q = np.full((T, 3), nan), np.full((T, 4), nan)
    hand_p, hand_q, hand_r = np.full((2, T, J, 3), nan), np.full((2, T, J, 4), nan), np.full((2, T, J), nan)
    body_p, body_q = np.full((T, B, 3), nan), np.full((T, B, 4), nan)
    for i, line in enumerate(lines):
        fr = loads_strict(line, f"{path / MOTION}, line {i + 1}")
        try:
            t[i] = fr["t"]
            if fr["head"] is not None:
                head_p[i], head_q[i] = fr["head"]["p"], fr["head"]["q"]
            for s, side in enumerate(("left", "right")):
                h = fr["hands"][side]
                if h is not None:
                    hand_p[s, i], hand_q[s, i], hand_r[s, i] = h["p"], h["q"], h["r"]
            b = fr.get("body")
            if b is not None:
                for j in range(B):
                    if b["p"][j] is not None:
                        body_p[i, j], body_q[i, j] = b["p"][j], b["q"][j]
        except (KeyError, TypeError, ValueError, IndexError) as e:
            raise SessionError(f"{path / MOTION}, line {i + 1}: malformed frame "
                               f"({type(e).__name__}: {e})") from None
    arrays = (t, head_p, head_q, hand_p, hand_q, hand_r, body_p, body_q)
    if not all(np.all(np.isfinite(a) | np.isnan(a)) for a in arrays) or not np.all(np.isfinite(t)):
        raise SessionError(f"{path / MOTION}: non-finite values")
    if T > 1 and np.any(np.diff(t) <= 0):
        k = int(np.argmax(np.diff(t) <= 0)) + 1
        raise SessionError(f"{path / MOTION}, line {k + 1}: time does not increase")
    return Session(path, meta, t, head_p, head_q, hand_p, hand_q, hand_r, body_p, body_q, names)


def find_sessions(paths) -> list[Path]:
    """Session folders named by ``paths``: each a session or a folder of sessions."""
    out = []
    for p in map(Path, paths):
        if (p / META).is_file():
            out.append(p)
        elif p.is_dir():
            kids = sorted(c for c in p.iterdir() if not c.name.startswith(".") and (c / META).is_file())
            if not kids:
                raise SessionError(f"{p}: neither a capture session nor a folder of sessions")
            out.extend(kids)
        else:
            raise SessionError(f"no such session folder: {p}")
    return out
