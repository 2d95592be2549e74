"""Windowed PyTorch views of a :class:`~cospeech.data.corpus.Corpus` (paper §IV-A).

Every selected clip is cut into 34-frame windows (2.27 s at 15 Hz) with a
stride of 10 frames; each window comes with the 36,267 audio samples
(16 kHz) that start at sample ``round(start / 15 * 16000)``, and its first
4 frames as the seed.  The window index is built from the corpus index
alone; arrays are read per item through the corpus memmaps, so datasets
over 100-hour corpora are cheap to build and work with DataLoader workers
(each worker maps the shards itself).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import Dataset

from .. import FPS, SAMPLE_RATE
from ..errors import UserError
from ..skeleton import MEAN_DIR_VEC
from ..timebase import ENROLL_FRAMES, SEED_FRAMES, STRIDE, WINDOW, audio_start, audio_window, window_starts
from .corpus import Clip, Corpus


class WindowDataset(Dataset):
    """All ``window``-frame windows (stride ``stride``) of the selected clips.

    ``corpus``: a :class:`Corpus` or its path.  ``split`` / ``domain`` /
    ``speakers``: filters (a name or a collection; ``None`` = all).  The
    speaker labels index :attr:`speakers`: the given ``speakers`` in the
    given order, else the sorted speakers of the selection, so pass the same
    list to datasets that must share labels.  A clip shorter than ``window``
    contributes no window.

    Item ``i`` is a dict:

    - ``motion``: (window, 126) float32 tensor, model space (dirvec − mean)
    - ``audio``: (36,267,) float32 tensor of 16 kHz samples from
      ``round(start/15·16000)``, zero-padded past the clip end
      (only when ``with_audio``)
    - ``seed``: (seed_frames, 126) float32, the window's first frames (model space)
    - ``speaker``: int label, ``speaker_name``: str, ``clip``: clip id,
      ``start``: first frame of the window in the clip
    """

    def __init__(self, corpus, *, split=None, domain=None, speakers=None, window: int = WINDOW,
                 stride: int = STRIDE, with_audio: bool = True, seed_frames: int = SEED_FRAMES):
        self.corpus = corpus if isinstance(corpus, Corpus) else Corpus(corpus)
        if not (window > 0 and stride > 0 and 0 <= seed_frames <= window):
            raise UserError(f"bad window settings: window={window}, stride={stride}, "
                            f"seed_frames={seed_frames}")
        self.window, self.stride, self.seed_frames = int(window), int(stride), int(seed_frames)
        self.with_audio = bool(with_audio)
        self.audio_samples = round(self.window / FPS * SAMPLE_RATE)  # 36,267 for 34 frames
        if isinstance(speakers, str):
            speakers = [speakers]
        entries = self.corpus.select(split=split, domain=domain, speaker=speakers)
        if speakers is None:
            self.speakers = sorted({e["speaker"] for e in entries})
        else:
            self.speakers = list(dict.fromkeys(speakers))
        self._label = {s: i for i, s in enumerate(self.speakers)}
        self._entries = entries
        counts = [len(window_starts(e["n_frames"], self.window, self.stride)) for e in entries]
        self._clip_of = np.repeat(np.arange(len(entries), dtype=np.int64), counts)
        self._start = np.concatenate([window_starts(e["n_frames"], self.window, self.stride)
                                      for e in entries] or [np.zeros(0, np.int64)])

    def __len__(self) -> int:
        return len(self._start)

    @property
    def n_clips(self) -> int:
        return len(self._entries)

    def window_index(self) -> list[tuple[str, int]]:
        """``(clip id, start frame)`` of every item, in item order."""
        return [(self._entries[c]["id"], int(s)) for c, s in zip(self._clip_of, self._start)]

    def labels(self) -> np.ndarray:
        """(len,) int64 speaker label of every item (no array reads)."""
        lab = np.array([self._label[e["speaker"]] for e in self._entries], dtype=np.int64)
        return lab[self._clip_of]

    def __getitem__(self, i: int) -> dict:
        if not -len(self) <= i < len(self):
            raise IndexError(i)
        i = int(i) % len(self)
        e, start = self._entries[self._clip_of[i]], int(self._start[i])
        clip = Clip(self.corpus, e)
        x = np.array(clip.motion(start, start + self.window), dtype=np.float32) - MEAN_DIR_VEC
        motion = torch.from_numpy(x)
        item = {"motion": motion, "seed": motion[:self.seed_frames].clone(),
                "speaker": self._label[e["speaker"]], "speaker_name": e["speaker"],
                "clip": e["id"], "start": start}
        if self.with_audio:
            a0 = audio_start(start)
            seg = clip.audio_slice(a0, a0 + self.audio_samples)
            item["audio"] = torch.from_numpy(audio_window(seg, 0, self.audio_samples))
        return item

    def __repr__(self):
        return (f"WindowDataset({len(self)} windows of {self.window} frames from {self.n_clips} clips, "
                f"{len(self.speakers)} speakers)")


@dataclass(frozen=True)
class EnrollmentSegment:
    """144 consecutive frames (12 windows, 9.6 s) of one clip, for enrollment.

    ``dirvec``: (144, 126) float32 unit dirvecs (not mean-subtracted), as a
    recording would be given to enrollment; ``start``: first frame in the clip.
    """

    clip: str
    speaker: str
    start: int
    dirvec: np.ndarray


def enrollment_segments(clip: Clip, n: int | None = None, *, start: int = 0,
                        hop: int = ENROLL_FRAMES):
    """Yield up to ``n`` (all when ``None``) :class:`EnrollmentSegment` of a clip.

    Segments start at ``start``, ``start + hop``, ... (the default hop of 144
    frames makes them disjoint) and are whole: a clip shorter than
    ``start + 144`` frames yields nothing.
    """
    if hop <= 0 or start < 0:
        raise UserError(f"enrollment segments need hop > 0 and start >= 0, got {hop}, {start}")
    starts = range(start, clip.n_frames - ENROLL_FRAMES + 1, hop)
    for k, s in enumerate(starts):
        if n is not None and k >= n:
            return
        yield EnrollmentSegment(clip.id, clip.speaker, s,
                                np.array(clip.motion(s, s + ENROLL_FRAMES), dtype=np.float32))

