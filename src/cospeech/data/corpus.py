"""The on-disk corpus: one format that every data source writes.

A corpus is a directory::

    CORPUS/
      corpus.json          the index (the only file ever replaced)
      motion-0000.f32      raw little-endian float32, (frames, 126) row-major
      audio-0000.f32       raw little-endian float32, (samples,)
      words-0000.jsonl     one JSON line of words per clip that has words
      motion-0001.f32 ...  every writer session adds new shards
      .lock                held (flock) by the one active writer

``corpus.json``::

    {"format": "cospeech-corpus", "version": 1,
     "fps": 15, "sr": 16000, "dim": 126,
     "meta": {...free-form, whole corpus...},
     "shards": {"motion-0000.f32": {"bytes": 1234567}, ...},
     "clips": [{"id": "spk1-00000", "speaker": "spk1", "domain": "mocap",
                "split": "prior", "n_frames": 450, "n_samples": 480000,
                "fps": 15, "sr": 16000,
                "motion": {"shard": "motion-0000.f32", "offset": 0},
                "audio": {"shard": "audio-0000.f32", "offset": 0},
                "words": {"shard": "words-0000.jsonl", "offset": 0, "length": 812},
                "meta": {...free-form, this clip...}}, ...]}

- ``motion`` holds unit direction vectors in the TED frame (not
  mean-subtracted; see :mod:`cospeech.skeleton`) at 15 Hz; ``offset`` counts
  *frames* from the start of the shard.  ``audio`` is 16 kHz mono in
  [-1, 1]; ``offset`` counts *samples*.  ``words`` (optional) is a JSON list
  ``[[word, start_s, end_s], ...]`` at byte ``offset`` of its shard, seconds
  from the clip start.  ``domain`` is one of :data:`DOMAINS`; ``split`` is a
  free string (usually "encoder", "prior" or "test").
- ``shards[name].bytes`` is the shard's committed size; a file shorter than
  that is truncated.  Files not named in ``shards`` are leftovers of a killed
  writer and are removed by the next writer.
- Writes are atomic: a :class:`CorpusWriter` writes (and fsyncs) new shard
  files, then replaces ``corpus.json`` via a temp file and ``os.replace``.
  A writer that dies at any point leaves the previous corpus intact.
- Reading memory-maps the shards, so a clip read touches only its own bytes
  and a 100-hour corpus never has to fit in RAM.  The index is checked on
  open (cheap: JSON, shapes, rates, shard sizes); the values of a clip
  (finite, unit vectors) are checked when it is read, and for the whole
  corpus by :meth:`Corpus.validate` ``(deep=True)``.
"""

from __future__ import annotations

import json
import os
from collections import OrderedDict
from pathlib import Path

import numpy as np

from .. import FPS, SAMPLE_RATE
from ..errors import UserError
from ..io import validate_dirvec
from ..skeleton import DIM
from .corpus_format import DOMAINS, F32, FORMAT, INDEX, SHARD_RE, VERSION, CorpusError, check_entry

_MAX_OPEN_SHARDS = 64  # each memmap holds a file descriptor


def _as_filter(v):
    if v is None:
        return None
    return {v} if isinstance(v, str) else set(v)


class Clip:
    """One clip of a :class:`Corpus`; arrays are memory-mapped and checked on read.

    From the index: ``id``, ``speaker``, ``domain``, ``split``, ``n_frames``,
    ``n_samples``, ``fps`` (15), ``sr`` (16000), ``meta`` (dict), ``seconds``.
    ``dirvec``: (T, 126) float32 unit dirvecs, a read-only ``np.memmap`` view
    (reading it checks the whole clip; :meth:`motion` reads a frame range).
    ``audio``: (N,) float32 samples in [-1, 1].  ``words``: list of
    ``(word, start_s, end_s)``, seconds from the clip start (read lazily).
    """

    __slots__ = ("_corpus", "_e")

    def __init__(self, corpus: "Corpus", entry: dict):
        self._corpus, self._e = corpus, entry

    def __getattr__(self, key):
        if key in ("id", "speaker", "domain", "split", "n_frames", "n_samples", "fps", "sr"):
            return self._e[key]
        raise AttributeError(key)

    meta = property(lambda self: self._e.get("meta", {}))
    seconds = property(lambda self: self._e["n_frames"] / self._e["fps"])
    dirvec = property(lambda self: self.motion())
    audio = property(lambda self: self.audio_slice())

    def _fail(self, ref, msg):
        raise CorpusError(f"{self._corpus.path}: clip {self.id!r} ({ref['shard']}): {msg}")

    def motion(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Frames [start, stop) as a (n, 126) memmap view, checked finite and unit."""
        stop = self.n_frames if stop is None else min(stop, self.n_frames)
        ref = self._e["motion"]
        if not 0 <= start <= stop:
            self._fail(ref, f"bad frame range [{start}, {stop})")
        view = self._corpus._shard(ref["shard"], 2)[ref["offset"] + start:ref["offset"] + stop]
        if stop > start:
            try:
                validate_dirvec(view, what=f"frames {start}-{stop}")
            except UserError as e:
                self._fail(ref, str(e))
        return view

    def audio_slice(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Samples [start, stop) (clipped to the clip) as an (n,) memmap view, checked finite."""
        stop = self.n_samples if stop is None else min(stop, self.n_samples)
        start = min(max(start, 0), stop)
        ref = self._e["audio"]
        view = self._corpus._shard(ref["shard"], 1)[ref["offset"] + start:ref["offset"] + stop]
        if not np.all(np.isfinite(view)):
            self._fail(ref, f"audio samples {start}-{stop} contain NaN or infinite values")
        return view

    @property
    def words(self) -> list[tuple[str, float, float]]:
        ref = self._e.get("words")
        if not ref:
            return []
        try:
            with open(self._corpus.path / ref["shard"], "rb") as f:
                f.seek(ref["offset"])
                return [(str(w), float(s), float(t)) for w, s, t in json.loads(f.read(ref["length"]))]
        except (OSError, ValueError, TypeError) as e:
            self._fail(ref, f"unreadable words ({e})")

    def __repr__(self):
        return (f"Clip({self.id!r}, speaker={self.speaker!r}, domain={self.domain!r}, "
                f"split={self.split!r}, {self.seconds:.1f} s)")


class Corpus:
    """Read a corpus directory (see the module docstring for the format).

    Opening reads and checks only the index; arrays are memory-mapped on
    demand, per process (a ``Corpus`` pickles without its memmaps, so it can
    go to DataLoader workers).
    """

    def __init__(self, path: str | os.PathLike):
        path = Path(path)
        if path.name == INDEX and path.is_file():
            path = path.parent
        self.path = path
        self._mm: OrderedDict = OrderedDict()
        index_file = path / INDEX
        if not path.is_dir():
            raise CorpusError(f"no such corpus directory: {path}")
        if not index_file.is_file():
            raise CorpusError(f"{path} is not a corpus (no {INDEX})")
        try:
            d = json.loads(index_file.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise CorpusError(f"{index_file}: corrupt index, not JSON ({e})") from None
        self._index = self._check_index(d, index_file)
        self._clips = self._index["clips"]
        self._by_id = {c["id"]: i for i, c in enumerate(self._clips)}

    def _check_index(self, d, where) -> dict:
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise CorpusError(f"{where}: not a {FORMAT} index")
        if d.get("version") != VERSION:
            raise CorpusError(f"{where}: unknown corpus format version {d.get('version')!r} "
                              f"(this cospeech reads version {VERSION}; upgrade cospeech?)")
        if not isinstance(d.get("clips"), list) or not isinstance(d.get("shards"), dict):
            raise CorpusError(f"{where}: index lacks 'clips' list or 'shards' table")
        if (d.get("fps", FPS), d.get("sr", SAMPLE_RATE), d.get("dim", DIM)) != (FPS, SAMPLE_RATE, DIM):
            raise CorpusError(f"{where}: corpus is {d.get('fps')} fps / {d.get('sr')} Hz / "
                              f"{d.get('dim')}-D; cospeech needs {FPS} fps / {SAMPLE_RATE} Hz / {DIM}-D")
        d.setdefault("meta", {})
        for name, info in d["shards"].items():
            f = self.path / name
            if not SHARD_RE.match(name) or not isinstance(info, dict) or not isinstance(info.get("bytes"), int):
                raise CorpusError(f"{where}: bad shard entry {name!r}")
            if not f.is_file():
                raise CorpusError(f"{self.path}: missing shard file {name}")
            if f.stat().st_size < info["bytes"]:
                raise CorpusError(f"{f}: truncated shard ({f.stat().st_size} bytes, the index "
                                  f"says {info['bytes']})")
        seen = set()
        for k, c in enumerate(d["clips"]):
            try:
                cid = c["id"]
                check_entry(c)
                for key, n, width in (("motion", c["n_frames"], DIM * 4), ("audio", c["n_samples"], 4)):
                    ref = c[key]
                    if ref["shard"] not in d["shards"]:
                        raise CorpusError(f"{key} shard {ref['shard']} is not in the shard table")
                    end, have = (ref["offset"] + n) * width, d["shards"][ref["shard"]]["bytes"]
                    if not isinstance(ref["offset"], int) or ref["offset"] < 0 or end > have:
                        raise CorpusError(f"{key} lies outside {ref['shard']} "
                                          f"(ends at byte {end} of {have})")
                w = c.get("words")
                if w and (w["shard"] not in d["shards"]
                          or w["offset"] + w["length"] > d["shards"][w["shard"]]["bytes"]):
                    raise CorpusError(f"words lie outside the shard table ({w['shard']})")
            except CorpusError as e:
                raise CorpusError(f"{where}: clip {c.get('id', k)!r}: {e}") from None
            except (KeyError, TypeError, AttributeError) as e:
                raise CorpusError(f"{where}: clip #{k} has a malformed entry ({type(e).__name__}: {e})") from None
            if cid in seen:
                raise CorpusError(f"{where}: duplicate clip id {cid!r}")
            seen.add(cid)
        return d

    # -- arrays -------------------------------------------------------------
    def _shard(self, name: str, ndim: int) -> np.memmap:
        mm = self._mm.get(name)
        if mm is None:
            n_items = self._index["shards"][name]["bytes"] // F32.itemsize
            shape = (n_items // DIM, DIM) if ndim == 2 else (n_items,)
            mm = np.memmap(self.path / name, dtype=F32, mode="r", shape=shape)
            self._mm[name] = mm
            if len(self._mm) > _MAX_OPEN_SHARDS:
                self._mm.popitem(last=False)
        else:
            self._mm.move_to_end(name)
        return mm

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_mm"] = OrderedDict()
        return state

    # -- queries ------------------------------------------------------------
    @property
    def meta(self) -> dict:
        return self._index["meta"]

    @property
    def entries(self) -> list[dict]:
        """The raw index entries (do not modify)."""
        return self._clips

    def __len__(self) -> int:
        return len(self._clips)

    def __iter__(self):
        return self.clips()

    def clip(self, clip_id: str) -> Clip:
        if clip_id not in self._by_id:
            raise CorpusError(f"{self.path}: no clip {clip_id!r}")
        return Clip(self, self._clips[self._by_id[clip_id]])

    def select(self, split=None, domain=None, speaker=None) -> list[dict]:
        """Index entries matching the filters (each a name or a collection)."""
        sp, dm, sk = _as_filter(split), _as_filter(domain), _as_filter(speaker)
        return [c for c in self._clips if (sp is None or c["split"] in sp)
                and (dm is None or c["domain"] in dm) and (sk is None or c["speaker"] in sk)]

    def clips(self, split=None, domain=None, speaker=None):
        """Yield :class:`Clip` objects, in index order, matching the filters."""
        for c in self.select(split, domain, speaker):
            yield Clip(self, c)

    def speakers(self, split=None, domain=None) -> list[str]:
        return sorted({c["speaker"] for c in self.select(split, domain)})

    def summary(self) -> dict:
        """Counts and hours: total, per split, per domain, per (split, domain)."""
        def agg(entries):
            return {"clips": len(entries), "speakers": len({c["speaker"] for c in entries}),
                    "hours": sum(c["n_frames"] / c["fps"] for c in entries) / 3600.0}
        splits = sorted({c["split"] for c in self._clips})
        domains = sorted({c["domain"] for c in self._clips})
        groups = []
        for s in splits:
            for dm in domains:
                sel = self.select(split=s, domain=dm)
                if sel:
                    groups.append({"split": s, "domain": dm, **agg(sel)})
        return {"path": str(self.path), "format": FORMAT, "version": VERSION, **agg(self._clips),
                "speaker_names": self.speakers(),
                "splits": {s: agg(self.select(split=s)) for s in splits},
                "domains": {dm: agg(self.select(domain=dm)) for dm in domains},
                "groups": groups, "meta": self.meta}

    def validate(self, deep: bool = True) -> int:
        """Re-check the index and shards; with ``deep`` read every clip's values.

        Returns the number of clips checked; raises :class:`CorpusError`.
        """
        self._check_index(self._index, self.path / INDEX)
        if deep:
            for clip in self.clips():
                clip.motion(), clip.audio_slice(), clip.words
        return len(self)

    def __repr__(self):
        return f"Corpus({str(self.path)!r}, {len(self)} clips)"


__all__ = ["DOMAINS", "FORMAT", "INDEX", "VERSION", "Clip", "Corpus", "CorpusError"]
