"""Trinity / GENEA 2020 → corpus: ``cospeech data prepare trinity ROOT --out CORPUS``.

Input: a folder tree with the GENEA 2020 Trinity takes — ``Motion/*.bvh``
(60 fps, 57 joints, ``Hips`` with 6 channels and every other joint 3
rotation channels in ``Z X Y`` order; the reader takes the order from the
header) and ``Audio/*.wav`` (48 kHz, resampled to 16 kHz) of the same name,
found anywhere under ROOT; optionally a transcript ``<name>.json`` (GENEA's
speech-recognition JSON: ``[{"alternatives": [{"words": [{"word",
"start_time": "1.2s", "end_time"}]}]}]``) for the words.

The mapping, synthesised face, axis and handedness checks are those of
:func:`cospeech.data.bvh.to_ted.bvh_to_ted` with
:data:`~cospeech.data.bvh.to_ted.TRINITY_MAP` (Trinity has no ``HeadEnd``
joint: the head's up axis comes from the Head's End Site, else its
rotation).  Motion and audio are trimmed to the shorter (a warning above
0.5 s).  Trinity is one actor: every clip gets speaker ``--speaker``
(default ``trinity``), ``domain="mocap"``, split ``--split`` (default
``test``: the paper uses Trinity as an unseen speaker), id
``trinity:<relative path without suffix>``.
"""

from __future__ import annotations

import argparse
import json
import re
import warnings
from dataclasses import dataclass
from functools import partial
from pathlib import Path

from ... import SAMPLE_RATE
from ...errors import UserError
from ..bvh import read_bvh
from ..bvh.to_ted import MIRROR_POLICIES, TRINITY_MAP, bvh_to_ted
from .common import add_common_args, clip_words, companion, finish, index_files, trim_to_shorter
from .pipeline import PrepareReport, Unit, run_prepare


@dataclass(frozen=True)
class TrinityOptions:
    """Per-run settings passed to every worker."""

    speaker: str = "trinity"
    split: str = "test"
    mirrored: str = "error"


def _seconds(v) -> float:
    """GENEA transcript time: ``"1.200s"`` or a number, in seconds."""
    if isinstance(v, (int, float)):
        return float(v)
    m = re.fullmatch(r"\s*([0-9.eE+-]+)\s*s?\s*", str(v))
    if not m:
        raise ValueError(f"bad time {v!r}")
    return float(m.group(1))


def read_transcript_words(path: Path) -> list[tuple[str, float, float]]:
    """Words ``(word, start_s, end_s)`` of a GENEA 2020 transcript JSON."""
    data = json.loads(Path(path).read_text(encoding="utf-8"))
    out = []
    for seg in data if isinstance(data, list) else [data]:
        for alt in (seg.get("alternatives") or [])[:1]:
            for w in alt.get("words", []):
                out.append((str(w["word"]), _seconds(w["start_time"]), _seconds(w["end_time"])))
    return out


def discover(root) -> list[Unit]:
    """Every ``.bvh`` under ``root``, with its ``.wav`` (and transcript ``.json``) by name."""
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"no such Trinity folder: {root}")
    files = index_files(root, (".bvh", ".wav", ".json"))
    units = []
    for stem in sorted(files[".bvh"]):
        for p in files[".bvh"][stem]:
            key = p.relative_to(root).with_suffix("").as_posix()
            try:
                wav, words = companion(p, files[".wav"]), companion(p, files[".json"])
                problem = "" if wav else f"no {p.stem}.wav anywhere under the root"
            except UserError as e:
                wav, words, problem = None, None, str(e)
            units.append(Unit(key, (str(p), str(wav or ""), str(words or ""), problem)))
    if not units:
        raise UserError(f"no .bvh files under {root}")
    return units


def convert_trinity(unit: Unit, opts: TrinityOptions) -> list[dict]:
    """One Trinity take → one clip (CorpusWriter.add kwargs); raises UserError on a bad take."""
    from ...audio import load_audio  # scipy.signal: slow to import, keep the CLI quick

    bvh_path, wav, transcript, problem = unit.payload
    if problem:
        raise UserError(problem)
    dirvec, meta = bvh_to_ted(read_bvh(bvh_path), TRINITY_MAP, mirrored=opts.mirrored)
    audio = load_audio(wav)
    dirvec, audio, mismatch = trim_to_shorter(dirvec, audio)
    words = []
    if transcript:
        try:
            words = clip_words(read_transcript_words(Path(transcript)), 0.0, len(audio) / SAMPLE_RATE)
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
            warnings.warn(f"{Path(transcript).name}: words not read ({type(e).__name__}: {e})",
                          stacklevel=2)
    meta.update(length_mismatch_s=mismatch, wav=Path(wav).name, words=len(words))
    return [{"id": f"trinity:{unit.key}", "speaker": opts.speaker, "domain": "mocap",
             "split": opts.split, "dirvec": dirvec, "audio": audio, "words": words or None,
             "meta": meta}]


def prepare_trinity(root, out, *, speaker: str = "trinity", split: str = "test",
                    mirrored: str = "error", workers: int | None = None, progress: bool = True,
                    commit_seconds: float = 60.0) -> PrepareReport:
    """Convert the Trinity takes under ``root`` into the corpus ``out`` (see the module doc)."""
    if mirrored not in MIRROR_POLICIES:
        raise UserError(f"mirrored must be one of {', '.join(MIRROR_POLICIES)}")
    if not speaker:
        raise UserError("speaker must be a non-empty name")
    units = discover(root)
    opts = TrinityOptions(speaker=speaker, split=split, mirrored=mirrored)
    meta = {"root": str(Path(root).resolve()), "speaker": speaker, "split": split, "mirrored": mirrored}
    return run_prepare("trinity", units, partial(convert_trinity, opts=opts), out, workers=workers,
                       progress=progress, source_meta=meta, commit_seconds=commit_seconds)


def register(prepare_subparsers) -> None:
    p = prepare_subparsers.add_parser(
        "trinity", help="Trinity / GENEA 2020 BVH + wav takes",
        description=__doc__.split("\n\n", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("root", metavar="ROOT", help="GENEA 2020 folder (Motion/ and Audio/, searched recursively)")
    p.add_argument("--speaker", default="trinity", help="speaker id of every clip (default trinity)")
    add_common_args(p, split="test")
    p.set_defaults(func=_cmd)


def _cmd(args) -> int:
    report = prepare_trinity(args.root, args.out, speaker=args.speaker, split=args.split,
                             mirrored=args.mirrored, workers=args.workers,
                             progress=not args.no_progress)
    return finish(report, args)
