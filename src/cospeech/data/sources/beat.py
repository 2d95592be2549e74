"""BEAT → corpus: ``cospeech data prepare beat ROOT --out CORPUS``.

Input: any folder tree holding BEAT takes ``<id>_<name>_<type>_<a>_<b>.bvh``
(120 fps, 75 joints, cm) with a ``.wav`` of the same name (16 kHz; another
rate is resampled) and optionally a ``.TextGrid`` (words).  ``<type>`` is
the recording type: 0/1 English speech/conversation, 2/3 Chinese, 4/5
Spanish, 6/7 Japanese — ``--lang`` filters on it; ``--speakers 1,2,...``
on ``<id>``.

Per take: the BVH is read (a ``Frames:`` count larger than the data and a
stray ``.0`` line are tolerated with a warning), mapped to the 43-joint
skeleton by :func:`cospeech.data.bvh.to_ted.bvh_to_ted` (mapping,
synthesised face, measured axes and handedness check there), resampled to
15 Hz; audio to 16 kHz; both are trimmed to the shorter (a warning above
0.5 s).  One clip per take, ``domain="mocap"``, speaker
``beat<id:02d>-<name>`` (the name from BEAT's speaker list), id
``beat:<relative path without suffix>``; clip meta: the parsed name
fields, language, scenario, axes, synthesised joints, warnings.
"""

from __future__ import annotations

import argparse
import re
import warnings
from dataclasses import dataclass
from functools import partial
from pathlib import Path

from ... import SAMPLE_RATE
from ...errors import UserError
from ..bvh import read_bvh
from ..bvh.to_ted import BEAT_MAP, MIRROR_POLICIES, bvh_to_ted, skeleton_facts
from .common import add_common_args, clip_words, companion, finish, index_files, trim_to_shorter
from .pipeline import PrepareReport, Unit, run_prepare

NAME_RE = re.compile(r"^(\d+)_([A-Za-z]+)_(\d+)_(\d+)_(\d+)$")
LANGUAGES = ("english", "chinese", "spanish", "japanese")


@dataclass(frozen=True)
class BeatOptions:
    """Per-run settings passed to every worker."""

    split: str = "prior"
    mirrored: str = "error"


def parse_name(stem: str) -> dict:
    """Fields of a BEAT take name ``<id>_<name>_<type>_<a>_<b>``; UserError if it is not one."""
    m = NAME_RE.match(stem)
    if not m:
        raise UserError(f"{stem!r} is not a BEAT take name (<id>_<name>_<type>_<a>_<b>)")
    sid, name, rtype, a, b = m.groups()
    types = skeleton_facts()["beat_recording_types"]
    if rtype not in types:
        raise UserError(f"{stem!r}: unknown BEAT recording type {rtype} (0-7)")
    lang, scenario = types[rtype]
    return {"speaker_id": int(sid), "speaker_name": name.lower(), "type": int(rtype),
            "language": lang, "scenario": scenario, "start": int(a), "end": int(b)}


def speaker_label(speaker_id: int, file_name: str) -> str:
    """Corpus speaker id ``beat<id:02d>-<name>``, the name from BEAT's speaker list."""
    name = skeleton_facts()["beat_speakers"].get(str(speaker_id), file_name)
    return f"beat{speaker_id:02d}-{name}"


def parse_speakers(spec) -> set[int] | None:
    """``"1,2,5"`` / iterable of ints → set of ids (None: all)."""
    if spec is None or spec == "":
        return None
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    try:
        ids = {int(str(s).strip()) for s in items if str(s).strip()}
    except ValueError:
        raise UserError(f"--speakers takes comma-separated BEAT speaker ids, got {spec!r}") from None
    if not ids or min(ids) < 1:
        raise UserError(f"BEAT speaker ids are positive integers, got {spec!r}")
    return ids


def read_textgrid_words(path: Path) -> list[tuple[str, float, float]]:
    """Non-empty intervals of the ``words`` tier (else the first interval tier) of a Praat TextGrid.

    Reads the long text format BEAT ships (UTF-8 or UTF-16); seconds.
    """
    raw = Path(path).read_bytes()
    text = raw.decode("utf-16") if raw[:2] in (b"\xff\xfe", b"\xfe\xff") else raw.decode("utf-8-sig", "replace")
    tiers = re.split(r'class\s*=\s*"', text)[1:]
    best = None
    for tier in tiers:
        if not tier.startswith("IntervalTier"):
            continue
        name = re.search(r'name\s*=\s*"([^"]*)"', tier)
        iv = re.findall(r'xmin\s*=\s*([-0-9.eE+]+)\s*xmax\s*=\s*([-0-9.eE+]+)\s*text\s*=\s*"((?:[^"]|"")*)"', tier)
        words = [(t.replace('""', '"').strip(), float(a), float(b)) for a, b, t in iv if t.strip()]
        if name and name.group(1).strip().lower() == "words":
            return words
        best = words if best is None else best
    return best or []


def discover(root, speakers=None, lang: str | None = None) -> tuple[list[Unit], int]:
    """BEAT takes under ``root`` passing the filters: (units, number filtered out).

    A ``.bvh`` whose name does not parse still becomes a unit (it fails with
    the reason, so it shows in the report).
    """
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"no such BEAT folder: {root}")
    if lang is not None and lang not in LANGUAGES:
        raise UserError(f"--lang must be one of {', '.join(LANGUAGES)}, got {lang!r}")
    ids = parse_speakers(speakers)
    files = index_files(root, (".bvh", ".wav", ".textgrid"))
    wavs, grids = files[".wav"], files[".textgrid"]
    units, filtered = [], 0
    for stem in sorted(files[".bvh"]):
        for p in files[".bvh"][stem]:
            try:
                info = parse_name(p.stem)
            except UserError:
                info = None
            if info and ((ids is not None and info["speaker_id"] not in ids)
                         or (lang is not None and info["language"] != lang)):
                filtered += 1
                continue
            key = p.relative_to(root).with_suffix("").as_posix()
            units.append(Unit(key, companions(p, wavs, grids)))
    if not units and not filtered:
        raise UserError(f"no .bvh files under {root}")
    return units, filtered


def companions(bvh: Path, wavs: dict, grids: dict) -> tuple[str, str, str, str]:
    """Payload of a take: (bvh, wav or "", TextGrid or "", problem or "")."""
    try:
        wav, grid = companion(bvh, wavs), companion(bvh, grids)
    except UserError as e:
        return str(bvh), "", "", str(e)
    return (str(bvh), str(wav) if wav else "", str(grid) if grid else "",
            "" if wav else f"no {bvh.stem}.wav next to the take or elsewhere under the root")


def convert_beat(unit: Unit, opts: BeatOptions) -> list[dict]:
    """One BEAT take → one clip (CorpusWriter.add kwargs); raises UserError on a bad take."""
    from ...audio import load_audio  # scipy.signal: slow to import, keep the CLI quick

    bvh_path, wav, grid, problem = unit.payload
    bvh_path = Path(bvh_path)
    info = parse_name(bvh_path.stem)
    if problem:
        raise UserError(problem)
    wav = Path(wav)
    motion = read_bvh(bvh_path)
    dirvec, meta = bvh_to_ted(motion, BEAT_MAP, mirrored=opts.mirrored)
    audio = load_audio(wav)
    dirvec, audio, mismatch = trim_to_shorter(dirvec, audio)
    words = []
    if grid:
        try:
            words = clip_words(read_textgrid_words(Path(grid)), 0.0, len(audio) / SAMPLE_RATE)
        except (OSError, ValueError) as e:
            warnings.warn(f"{Path(grid).name}: words not read ({e})", stacklevel=2)
    name = skeleton_facts()["beat_speakers"].get(str(info["speaker_id"]))
    if name and name != info["speaker_name"]:
        warnings.warn(f"file name says speaker {info['speaker_name']!r} but BEAT id "
                      f"{info['speaker_id']} is {name!r}; using the id", stacklevel=2)
    meta.update(info, length_mismatch_s=mismatch, wav=wav.name, words=len(words))
    return [{"id": f"beat:{unit.key}", "speaker": speaker_label(info["speaker_id"], info["speaker_name"]),
             "domain": "mocap", "split": opts.split, "dirvec": dirvec, "audio": audio,
             "words": words or None, "meta": meta}]


def prepare_beat(root, out, *, speakers=None, lang: str | None = None, split: str = "prior",
                 mirrored: str = "error", workers: int | None = None, progress: bool = True,
                 commit_seconds: float = 60.0) -> PrepareReport:
    """Convert the BEAT takes under ``root`` into the corpus ``out`` (see the module doc).

    ``speakers``: ids (``"1,2"`` or ints; None = all); ``lang``: one of
    :data:`LANGUAGES` (None = all); ``mirrored``: see
    :func:`cospeech.data.bvh.to_ted.bvh_to_positions`.
    """
    if mirrored not in MIRROR_POLICIES:
        raise UserError(f"mirrored must be one of {', '.join(MIRROR_POLICIES)}")
    units, filtered = discover(root, speakers, lang)
    opts = BeatOptions(split=split, mirrored=mirrored)
    meta = {"root": str(Path(root).resolve()), "speakers": sorted(parse_speakers(speakers) or []),
            "lang": lang, "split": split, "mirrored": mirrored}
    return run_prepare("beat", units, partial(convert_beat, opts=opts), out, workers=workers,
                       progress=progress, source_meta=meta, filtered=filtered,
                       commit_seconds=commit_seconds)


def register(prepare_subparsers) -> None:
    p = prepare_subparsers.add_parser(
        "beat", help="BEAT BVH + wav takes", description=__doc__.split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("root", metavar="ROOT", help="folder with BEAT takes (searched recursively)")
    p.add_argument("--speakers", default=None, metavar="IDS", help="comma-separated speaker ids, e.g. 2,4,6,8")
    p.add_argument("--lang", choices=LANGUAGES, default=None, help="only takes in this language")
    add_common_args(p, split="prior")
    p.set_defaults(func=_cmd)


def _cmd(args) -> int:
    report = prepare_beat(args.root, args.out, speakers=args.speakers, lang=args.lang, split=args.split,
                          mirrored=args.mirrored, workers=args.workers, progress=not args.no_progress)
    return finish(report, args)
