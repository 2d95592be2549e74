"""What the studio accepts from the page: motion uploads (for enrollment) and speech (for generation).

Every check happens before anything is stored; a failure is a one-line
:class:`~cospeech.errors.UserError` in plain words (the page shows it as is).

* :func:`read_motion_upload` — the bytes of a ``.npz`` / ``.bvh`` -> a
  :class:`~cospeech.data.recording.Recording` (15 Hz unit dirvecs, TED frame),
  refused when unreadable, NaN, a wrong skeleton, mirrored, or shorter than
  the 144 frames (9.6 s) enrollment needs.
* :func:`check_recording` — the same content checks for a capture take or a
  corpus clip.
* :func:`timeline` — what the page's enrollment timeline draws: per-frame arm
  speed (rad/frame, 15 Hz), the valid-frame mask, the default 9.6-s start.
* :func:`read_speech_upload` — the bytes of a sound file (WAV, FLAC, OGG, ...)
  -> 16 kHz mono float32, refused when not audio, silent or too long.
"""

from __future__ import annotations

import tempfile
import warnings
from pathlib import Path

import numpy as np

from .. import FPS, SAMPLE_RATE
from ..errors import UserError
from ..timebase import ENROLL_FRAMES

#: Largest upload accepted (motion or speech), bytes.
MAX_UPLOAD_BYTES = 16 * 1024 * 1024
#: Longest speech the studio generates for, seconds.
MAX_SPEECH_S = 60.0
MOTION_SUFFIXES = (".npz", ".bvh")


def _clean(message: str, tmpdir: str, name: str) -> str:
    """``message`` with the temporary folder's path replaced by the uploaded file's name."""
    return message.replace(f"{tmpdir}/{name}", name).replace(tmpdir + "/", "").replace(tmpdir, "")


def safe_name(filename: str, default: str) -> str:
    """The last path component of ``filename`` with only safe characters (for messages and suffixes)."""
    base = (filename or "").replace("\\", "/").rsplit("/", 1)[-1]
    keep = "".join(c if c.isalnum() or c in "._-" else "_" for c in base).lstrip(".")[:80]
    return keep or default


def check_recording(rec, what: str):
    """Refuse a recording that cannot be enrolled: too short, mirrored, not in the TED frame."""
    from ..skeleton import check_ted_frame

    if rec.n_frames < ENROLL_FRAMES:
        raise UserError(f"{what} is too short: {rec.n_frames / FPS:.1f} s of motion, enrollment needs "
                        f"{ENROLL_FRAMES / FPS:.1f} s ({ENROLL_FRAMES} frames at {FPS} Hz)")
    try:
        check_ted_frame(rec.dirvec[rec.valid] if rec.valid.any() else rec.dirvec)
    except UserError as e:
        raise UserError(f"{what}: {e}") from None
    return rec


def read_motion_upload(data: bytes, filename: str):
    """An uploaded motion file's bytes -> a checked :class:`~cospeech.data.recording.Recording`."""
    from ..data.recording import load_recording

    name = safe_name(filename, "upload")
    suffix = Path(name).suffix.lower()
    if suffix not in MOTION_SUFFIXES:
        raise UserError(f"{name}: upload a motion .npz or a .bvh file (got {suffix or 'no suffix'})")
    if not data:
        raise UserError(f"{name} is empty")
    with tempfile.TemporaryDirectory(prefix="cospeech-studio-") as tmp, warnings.catch_warnings(record=True) as notes:
        warnings.simplefilter("always")
        path = Path(tmp) / name
        path.write_bytes(data)
        try:
            rec = load_recording(path)
        except UserError as e:
            raise UserError(_clean(str(e), tmp, name)) from None
        except Exception as e:  # a reader bug on strange input: still a plain message
            raise UserError(f"{name}: not a readable motion file ({type(e).__name__})") from None
    rec.source = name
    # what the reader tolerated (e.g. a BVH cut short in its MOTION section: the frames present are used)
    rec.meta["warnings"] = [_clean(str(w.message), tmp, name) for w in notes][:3]
    return check_recording(rec, name)


def timeline(rec) -> dict:
    """The enrollment timeline of a recording: ``speed`` (T,) mean arm-bone change per frame (unit
    vectors, 15 Hz), ``valid`` (T,) 0/1, ``frames`` T, ``seconds``, ``window_s`` 9.6 and ``start_s`` (the
    first valid 9.6-s span)."""
    from ..enrollment import enrollment_start

    dv = rec.dirvec.reshape(len(rec.dirvec), -1, 3)
    speed = np.r_[0.0, np.linalg.norm(np.diff(dv, axis=0), axis=-1).mean(axis=1)]
    start = enrollment_start(rec)
    return {"frames": int(rec.n_frames), "seconds": round(rec.n_frames / FPS, 3), "fps": FPS,
            "window_s": ENROLL_FRAMES / FPS, "start_s": round(start / FPS, 4),
            "speed": np.round(speed, 4).tolist(), "valid": rec.valid.astype(int).tolist(),
            "kind": rec.kind, "source": rec.source, "speaker": rec.speaker,
            "warnings": list(rec.meta.get("warnings") or [])}


def read_speech_upload(data: bytes, filename: str) -> np.ndarray:
    """An uploaded sound file's bytes -> (N,) float32 at 16 kHz (any format libsndfile reads)."""
    from ..audio import load_audio

    name = safe_name(filename, "speech")
    if not data:
        raise UserError(f"{name} is empty")
    with tempfile.TemporaryDirectory(prefix="cospeech-studio-") as tmp:
        path = Path(tmp) / name
        path.write_bytes(data)
        try:
            audio = load_audio(path)
        except UserError:
            raise UserError(f"{name} is not a sound file this studio can read (use WAV, FLAC or OGG)") \
                from None
    return check_speech(audio, name)


def check_speech(audio: np.ndarray, what: str) -> np.ndarray:
    """Refuse speech that is too short, too long, silent or not finite."""
    audio = np.asarray(audio, dtype=np.float32)
    seconds = len(audio) / SAMPLE_RATE
    if not np.all(np.isfinite(audio)):
        raise UserError(f"{what} contains invalid (NaN) samples")
    if seconds < 0.5:
        raise UserError(f"{what} is too short ({seconds:.2f} s); speak for at least half a second")
    if seconds > MAX_SPEECH_S:
        raise UserError(f"{what} is {seconds:.0f} s long; the studio takes up to {MAX_SPEECH_S:.0f} s of speech")
    if float(np.abs(audio).max()) < 1e-4:
        raise UserError(f"{what} is silent")
    return audio


__all__ = ["MAX_SPEECH_S", "MAX_UPLOAD_BYTES", "MOTION_SUFFIXES", "check_recording", "check_speech",
           "read_motion_upload", "read_speech_upload", "safe_name", "timeline"]
