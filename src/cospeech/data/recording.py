"""Any recording of a person's motion -> unit dirvecs ``(T, 126) @ 15 Hz`` (enrollment's input).

:func:`load_recording` accepts, and tells apart by its form:

``CORPUS::CLIP_ID``
    A clip of an on-disk corpus (:mod:`cospeech.data.corpus`), e.g.
    ``world::spk07-00012``; the speaker comes from the corpus index.
a directory holding ``meta.json``
    A Quest capture session (``cospeech capture serve``), converted by
    :func:`cospeech.capture.convert.convert_session` (15 Hz, TED frame).
    Frames inside excluded intervals or long tracking gaps are marked
    invalid; enrollment windows must avoid them.
``*.npz``
    A motion file (:mod:`cospeech.io`): ``dirvec`` at ``fps`` Hz (resampled
    to 15 Hz if needed); a string array ``speaker``, if present, names the person.
``*.bvh``
    Our own export (:func:`cospeech.data.bvh.write_bvh`, the 43 TED joints by
    name), or a BEAT (75 joints, ``HeadEnd``) / Trinity (GENEA 2020, 57
    joints) mocap skeleton mapped by
    :func:`cospeech.data.bvh.to_ted.bvh_to_ted`; resampled to 15 Hz.

:func:`cospeech.enrollment.enrollment_start` picks the 144-frame span (9.6 s)
of a :class:`Recording` used for the style embedding.  Every failure is a
one-line :class:`~cospeech.errors.UserError`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import FPS
from ..errors import UserError
from ..io import load_motion
from ..skeleton import JOINT_NAMES, positions_to_dirvec
from ..timebase import resample_motion
from .bvh import TED_TO_BVH, forward_kinematics, read_bvh
from .corpus import INDEX, Corpus
from .bvh.to_ted import BEAT_MAP, TRINITY_MAP, bvh_to_ted, nominal_fps

#: Kinds of recording :func:`load_recording` understands.
KINDS = ("motion", "corpus", "bvh", "quest")
FORMS = "a motion .npz, CORPUS::CLIP_ID, a .bvh, or a Quest session folder"


@dataclass
class Recording:
    """A person's motion ready for enrollment.

    ``dirvec``: (T, 126) float32 unit direction vectors, TED frame, 15 Hz.
    ``valid``: (T,) bool, False for frames that must not be used (Quest:
    excluded intervals, tracking gaps); all True otherwise.  ``kind``: one
    of :data:`KINDS`; ``source``: what was given (path or ``CORPUS::CLIP``);
    ``speaker``: the person's id when the source names one, else None;
    ``fps_in``: the source's frame rate before resampling; ``meta``: JSON-
    serialisable details of the source (skeleton, session id, ...).
    """

    dirvec: np.ndarray
    kind: str
    source: str
    speaker: str | None = None
    fps_in: float = FPS
    valid: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.dirvec = np.asarray(self.dirvec, dtype=np.float32)
        if self.valid is None:
            self.valid = np.ones(len(self.dirvec), dtype=bool)

    @property
    def n_frames(self) -> int:
        return len(self.dirvec)

    @property
    def seconds(self) -> float:
        return self.n_frames / FPS


def _at_15hz(dirvec: np.ndarray, fps: float) -> np.ndarray:
    return dirvec if abs(fps - FPS) < 1e-6 else resample_motion(dirvec, fps, FPS)


def _split_corpus_ref(spec: str) -> tuple[Path, str] | None:
    """``CORPUS::CLIP_ID`` -> (corpus dir, clip id), trying each ``::`` from the left."""
    i = spec.find("::")
    first = None
    while i >= 0:
        root, clip = Path(spec[:i]), spec[i + 2:]
        first = first or (root, clip)
        if (root / INDEX).is_file():
            return root, clip
        i = spec.find("::", i + 1)
    return first


def _load_corpus_clip(spec: str, root: Path, clip_id: str) -> Recording:
    if not clip_id:
        raise UserError(f"{spec}: no clip id after '::' (CORPUS::CLIP_ID)")
    if not (root / INDEX).is_file():
        raise UserError(f"{spec}: {root} is not a corpus (no {INDEX}); expected CORPUS::CLIP_ID")
    clip = Corpus(root).clip(clip_id)
    return Recording(np.array(clip.dirvec, dtype=np.float32), "corpus", spec, speaker=clip.speaker,
                     fps_in=float(clip.fps),
                     meta={"corpus": str(root), "clip": clip_id, "domain": clip.domain, "split": clip.split})


def _load_npz(path: Path) -> Recording:
    m = load_motion(path)
    spk = m.extra.get("speaker")
    speaker = str(spk.reshape(())) if spk is not None and spk.dtype.kind == "U" and spk.size == 1 else None
    return Recording(_at_15hz(m.dirvec, m.fps), "motion", str(path), speaker=speaker, fps_in=float(m.fps))


def _load_bvh(path: Path) -> Recording:

    bvh = read_bvh(path)
    if bvh.n_frames == 0:
        raise UserError(f"{path}: BVH has no frames")
    fps = nominal_fps(bvh.frame_time)
    names = set(bvh.names)
    if names >= set(JOINT_NAMES):  # our own export (write_bvh): TED joints by name
        pos = forward_kinematics(bvh, joints=list(JOINT_NAMES))
        dirvec = positions_to_dirvec(pos @ TED_TO_BVH.T).astype(np.float32)
        return Recording(_at_15hz(dirvec, fps), "bvh", str(path), fps_in=fps, meta={"skeleton": "cospeech"})
    for smap in (BEAT_MAP, TRINITY_MAP):
        if names >= set(smap.required):
            try:
                dirvec, meta = bvh_to_ted(bvh, smap)
            except UserError as e:
                raise UserError(f"{path}: {e}") from None
            return Recording(dirvec, "bvh", str(path), fps_in=fps, meta={"skeleton": smap.name,
                                                                         "axes": meta.get("axes")})
    missing = sorted(set(JOINT_NAMES) - names)
    raise UserError(f"{path}: unknown BVH skeleton ({len(bvh.names)} joints; not a cospeech export — "
                    f"missing {', '.join(missing[:3])}{' ...' if len(missing) > 3 else ''} — nor BEAT/Trinity)")


def _load_quest(path: Path) -> Recording:
    from ..capture.convert import convert_session

    take = convert_session(path)
    return Recording(take.dirvec, "quest", str(path), speaker=take.meta.get("speaker") or None,
                     valid=np.asarray(take.valid, dtype=bool),
                     meta={"session": take.session_id, "body_tracking": take.body_tracking,
                           "t0_s": round(float(take.t0), 4)})


def load_recording(spec: str | os.PathLike) -> Recording:
    """Load ``spec`` (see the module doc for the forms) as 15 Hz unit dirvecs."""
    from ..capture.session import META

    text = os.fspath(spec)
    path = Path(text)
    if "::" in text and not path.exists():
        root, clip_id = _split_corpus_ref(text)
        return _load_corpus_clip(text, root, clip_id)
    if path.is_dir():
        if (path / META).is_file():
            return _load_quest(path)
        hint = (f"; for one of its clips use {text}::CLIP_ID" if (path / INDEX).is_file() else "")
        raise UserError(f"{path} is a directory but not a Quest session (no {META}){hint}")
    if not path.exists():
        raise UserError(f"no such recording: {text} (expected {FORMS})")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return _load_npz(path)
    if suffix == ".bvh":
        return _load_bvh(path)
    raise UserError(f"{path.name}: unknown recording type {suffix or '(no suffix)'!r} (expected {FORMS})")
