"""TED-Expressive lmdb → corpus: ``cospeech data prepare tedx LMDB --out CORPUS``.

Input: the TED-Expressive clip lmdb (e.g. ``ted_expressive_dataset/train``):
one entry per video, ``{'vid', 'clips', 'framerate'}``; each clip a dict
with ``skeletons_3d`` (n, 43, 3) — or (n, 129) — joint positions already
in the TED frame, ``audio_raw`` (16 kHz), ``words`` ([word, start_s,
end_s], video time), ``start_time`` / ``end_time`` (s).  The n poses span
the clip's duration (rate n / (end − start), as the original
``resample_pose_seq`` assumes; ``framerate`` if the times are missing).

Serialisation: the migrated release pickles the values — read here with a
restricted unpickler (numpy arrays and plain Python types only; numpy 1.x
and 2.x pickles).  The original release used ``pyarrow.serialize``, which
pyarrow ≥ 12 removed: such an lmdb is detected and, unless this Python
still has ``pyarrow.deserialize``, refused with a pointer to the one-time
migration ``cospeech data migrate-tedx SRC DST --venv DIR`` (runs
:mod:`~cospeech.data.sources.tedx_migrate` under pyarrow 11 / numpy < 2).

Speaker rule: a TED talk has one main speaker, so the video is the
identity — speaker ``ted-<vid>``; all clips of a video share it (a person
giving two talks gets two ids).  Per clip: the handedness check (nose vs
left × up; mirrored clips follow ``--mirrored``) and the TED frame check
(within 60°: speakers turn in videos), positions resampled to 15 Hz,
dirvecs formed, audio and motion trimmed to the shorter.  A bad clip is
skipped with a warning; a video without a usable clip fails.  Clips get
``domain="video"``, split ``--split`` (default ``encoder``), id
``tedx:<lmdb key>:<clip index>``.
"""

from __future__ import annotations

import argparse
import importlib
import io
import os
import pickle
import subprocess
import sys
import warnings
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from ... import SAMPLE_RATE
from ...errors import UserError
from ...skeleton import N_JOINTS, check_ted_frame, frame_of_positions, positions_to_dirvec
from ...timebase import resample_motion
from ..bvh.to_ted import MIRROR_POLICIES, SWAP_LR
from .common import add_common_args, clip_words, finish, trim_to_shorter
from .pipeline import PrepareReport, Unit, run_prepare

#: TED frame check tolerance for video-estimated poses (degrees).
FRAME_TOL_DEG = 60.0
MIGRATE_HINT = ("this TED-Expressive lmdb stores values with pyarrow.serialize (the original "
                "release), which pyarrow >= 12 cannot read; migrate it once with "
                "`cospeech data migrate-tedx SRC DST --venv DIR` (a side venv with pyarrow==11.0.0 "
                "and numpy<2) and prepare DST")
_SAFE = {("numpy", "ndarray"), ("numpy", "dtype"), ("_codecs", "encode"),
         ("collections", "OrderedDict"), ("builtins", "set"), ("builtins", "frozenset"),
         ("builtins", "complex"), ("builtins", "slice"), ("builtins", "bytearray")}
for _m in ("numpy.core", "numpy._core"):
    _SAFE |= {(f"{_m}.multiarray", "_reconstruct"), (f"{_m}.multiarray", "scalar"),
              (f"{_m}.numeric", "_frombuffer")}


class _SafeUnpickler(pickle.Unpickler):
    """Unpickles plain Python values and numpy arrays/scalars; refuses any other global."""

    def find_class(self, module, name):
        if (module, name) not in _SAFE:
            raise pickle.UnpicklingError(f"refusing to unpickle {module}.{name} (not a numpy/plain value)")
        if module.startswith("numpy.core") and int(np.__version__.split(".")[0]) >= 2:
            module = "numpy._core" + module[len("numpy.core"):]
        elif module.startswith("numpy._core") and int(np.__version__.split(".")[0]) < 2:
            module = "numpy.core" + module[len("numpy._core"):]
        return getattr(importlib.import_module(module), name)


def payload_kind(raw: bytes) -> str:
    """``"pickle"``, ``"pyarrow"`` (``pyarrow.serialize`` buffer) or ``"unknown"``."""
    raw = bytes(raw[:24])
    if len(raw) >= 2 and raw[0] == 0x80 and 2 <= raw[1] <= 5:
        return "pickle"
    # pyarrow.serialize: 4 int32 counts, then the Arrow IPC stream's 0xFFFFFFFF continuation
    if len(raw) >= 20 and raw[16:20] == b"\xff\xff\xff\xff" and all(
            0 <= int.from_bytes(raw[i:i + 4], "little", signed=True) < 1 << 24 for i in range(0, 16, 4)):
        return "pyarrow"
    return "unknown"


def decode_value(raw: bytes):
    """One lmdb value → Python object (pickled or, with an old pyarrow, pyarrow-serialised)."""
    kind = payload_kind(raw)
    if kind == "pickle":
        try:
            return _SafeUnpickler(io.BytesIO(bytes(raw))).load()
        except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError,
                ImportError, IndexError) as e:
            raise UserError(f"unreadable pickled value ({type(e).__name__}: {e})") from None
    if kind == "pyarrow":
        try:
            import pyarrow
            deserialize = pyarrow.deserialize
        except (ImportError, AttributeError):
            raise UserError(MIGRATE_HINT) from None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return deserialize(raw)
    raise UserError("value is neither a pickle nor a pyarrow-serialised buffer")


_ENVS: dict = {}


def _env(path: str):
    """The read-only lmdb environment at ``path`` (one per process)."""
    import lmdb

    if path not in _ENVS:
        try:
            _ENVS[path] = lmdb.open(path, readonly=True, lock=False, readahead=False,
                                    subdir=os.path.isdir(path), max_readers=512)
        except lmdb.Error as e:
            raise UserError(f"{path}: not a readable lmdb ({e})") from None
    return _ENVS[path]


@dataclass(frozen=True)
class TedxOptions:
    """Per-run settings passed to every worker."""

    path: str
    split: str = "encoder"
    mirrored: str = "error"


def discover(path) -> list[Unit]:
    """One unit per lmdb key; refuses a pyarrow-serialised lmdb this Python cannot read."""
    path = str(Path(path))
    if not os.path.exists(path):
        raise UserError(f"no such lmdb: {path}")
    env = _env(path)
    with env.begin() as txn:
        keys = [bytes(k) for k in txn.cursor().iternext(keys=True, values=False)]
        first = txn.get(keys[0]) if keys else None
    if not keys:
        raise UserError(f"{path}: the lmdb is empty")
    if payload_kind(first) == "pyarrow":
        decode_value(first)  # raises the migration hint unless pyarrow.deserialize exists
    return [Unit(k.decode("utf-8", "backslashreplace"), (k,)) for k in keys]


def _clip_to_corpus(clip: dict, *, vid: str, framerate, opts: TedxOptions):
    """One TED-Ex clip → (dirvec, audio, words, meta); UserError if unusable."""
    skel = np.asarray(clip.get("skeletons_3d"), dtype=np.float64)
    if skel.ndim == 2 and skel.shape[1] == 3 * N_JOINTS:
        skel = skel.reshape(len(skel), N_JOINTS, 3)
    if skel.ndim != 3 or skel.shape[1:] != (N_JOINTS, 3) or len(skel) < 2:
        raise UserError(f"skeletons_3d must be (n >= 2, 43, 3), got shape {skel.shape}")
    if not np.all(np.isfinite(skel)):
        raise UserError("skeletons_3d has NaN or infinite values")
    start, end = float(clip.get("start_time", 0.0)), float(clip.get("end_time", 0.0))
    fps_in = len(skel) / (end - start) if end > start else float(framerate or 0)
    if not fps_in > 0:
        raise UserError("no clip duration (start_time/end_time) and no framerate")
    frame = frame_of_positions(skel)
    fix = None
    if not frame.right_handed:
        if opts.mirrored == "error":
            raise UserError("mirrored pose (left/right swapped); use --mirrored reflect or swap")
        fix = opts.mirrored
        skel = skel[:, SWAP_LR] if fix == "swap" else skel * np.array([-1.0, 1.0, 1.0])
    dirvec = positions_to_dirvec(resample_motion(skel, fps_in, unit_vectors=False))
    check_ted_frame(dirvec, tol_deg=FRAME_TOL_DEG)
    audio = np.asarray(clip.get("audio_raw"))
    if audio.ndim != 1 or len(audio) == 0:
        raise UserError(f"audio_raw must be a non-empty 1-D array, got shape {audio.shape}")
    if np.issubdtype(audio.dtype, np.integer):
        audio = audio / float(np.iinfo(audio.dtype).max)
    audio = audio.astype(np.float32)
    if not np.all(np.isfinite(audio)):
        raise UserError("audio_raw has NaN or infinite values")
    dirvec, audio, mismatch = trim_to_shorter(dirvec, audio)
    words = clip_words(clip.get("words") or [], start, start + len(audio) / SAMPLE_RATE)
    meta = {"vid": vid, "start_time": start, "end_time": end, "source_fps": round(fps_in, 4),
            "mirrored_input": fix is not None, "mirror_fix": fix, "length_mismatch_s": mismatch}
    return dirvec, audio, words, meta


def convert_tedx(unit: Unit, opts: TedxOptions) -> list[dict]:
    """One lmdb video entry → its clips; bad clips are skipped with a warning."""
    with _env(opts.path).begin() as txn:
        raw = txn.get(unit.payload[0])
    if raw is None:
        raise UserError("key vanished from the lmdb")
    video = decode_value(raw)
    if not isinstance(video, dict) or not isinstance(video.get("clips"), (list, tuple)):
        raise UserError("entry is not a {'vid', 'clips', ...} video record")
    vid = str(video.get("vid", unit.key))
    out, problems = [], []
    for k, clip in enumerate(video["clips"]):
        try:
            if not isinstance(clip, dict):
                raise UserError("clip is not a dict")
            dirvec, audio, words, meta = _clip_to_corpus(clip, vid=vid, framerate=video.get("framerate"),
                                                         opts=opts)
        except (UserError, KeyError, TypeError, ValueError) as e:
            problems.append(f"clip {k}: {e}")
            continue
        out.append({"id": f"tedx:{unit.key}:{k:03d}", "speaker": f"ted-{vid}", "domain": "video",
                    "split": opts.split, "dirvec": dirvec, "audio": audio, "words": words or None,
                    "meta": {**meta, "clip_index": k, "lmdb_key": unit.key}})
    if not out:
        raise UserError("no usable clip: " + ("; ".join(problems) or "the video has no clips"))
    for p in problems:
        warnings.warn(f"skipped {p}", stacklevel=2)
    return out


def prepare_tedx(path, out, *, split: str = "encoder", mirrored: str = "error",
                 workers: int | None = None, progress: bool = True,
                 commit_seconds: float = 60.0) -> PrepareReport:
    """Convert a TED-Expressive lmdb at ``path`` into the corpus ``out`` (see the module doc)."""
    if mirrored not in MIRROR_POLICIES:
        raise UserError(f"mirrored must be one of {', '.join(MIRROR_POLICIES)}")
    units = discover(path)
    opts = TedxOptions(path=str(Path(path).resolve()), split=split, mirrored=mirrored)
    meta = {"lmdb": opts.path, "split": split, "mirrored": mirrored,
            "speaker_rule": "one main speaker per TED talk: speaker = ted-<vid>"}
    return run_prepare("tedx", units, partial(convert_tedx, opts=opts), out, workers=workers,
                       progress=progress, source_meta=meta, commit_seconds=commit_seconds)


# ----------------------------------------------------------------------------
# One-time migration of the pyarrow-serialised release
# ----------------------------------------------------------------------------

SIDE_PACKAGES = ("pyarrow==11.0.0", "numpy<2", "lmdb")


def ensure_side_venv(venv) -> Path:
    """A venv at ``venv`` with :data:`SIDE_PACKAGES` (created once); returns its python."""
    venv = Path(venv)
    py = venv / "bin" / "python"
    stamp = venv / ".cospeech-pyarrow11"
    if stamp.exists() and py.exists():
        return py
    try:
        if not py.exists():
            subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, capture_output=True)
        subprocess.run([str(py), "-m", "pip", "install", "-q", *SIDE_PACKAGES], check=True,
                       capture_output=True, text=True)
    except subprocess.CalledProcessError as e:
        tail = (e.stderr or e.stdout or "")
        tail = tail.decode() if isinstance(tail, bytes) else tail
        raise UserError(f"could not build the side venv {venv} with {' '.join(SIDE_PACKAGES)} "
                        f"(pyarrow 11 needs Python <= 3.11 and PyPI access): "
                        f"{tail.strip().splitlines()[-1:] or ''}") from None
    stamp.write_text("ok\n")
    return py


def migrate_tedx(src, dst, *, python=None, venv=None) -> int:
    """Rewrite the lmdb ``src`` (pyarrow-serialised) as ``dst`` (pickled); returns entries.

    Runs :mod:`cospeech.data.sources.tedx_migrate` (a standalone script)
    under ``python`` or the side venv ``venv`` (created if needed).
    """
    if not Path(src).exists():
        raise UserError(f"no such lmdb: {src}")
    if Path(dst).exists():
        raise UserError(f"{dst} exists; the migration writes a new lmdb")
    if (python is None) == (venv is None):
        raise UserError("give exactly one of python= (an interpreter with pyarrow 11) or venv=")
    py = str(python) if python else str(ensure_side_venv(venv))
    script = Path(__file__).with_name("tedx_migrate.py")
    r = subprocess.run([py, str(script), str(src), str(dst)], capture_output=True, text=True)
    if r.returncode != 0:
        raise UserError(f"migration failed: {(r.stderr or r.stdout).strip().splitlines()[-1:]}")
    return int(r.stdout.strip().split()[-1])


def register(prepare_subparsers) -> None:
    p = prepare_subparsers.add_parser(
        "tedx", help="TED-Expressive lmdb (pickled; see data migrate-tedx for the original)",
        description=__doc__.split("\n\n", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("lmdb", metavar="LMDB", help="TED-Expressive lmdb directory")
    add_common_args(p, split="encoder")
    p.set_defaults(func=_cmd)


def _cmd(args) -> int:
    report = prepare_tedx(args.lmdb, args.out, split=args.split, mirrored=args.mirrored,
                          workers=args.workers, progress=not args.no_progress)
    return finish(report, args)
