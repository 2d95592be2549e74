"""Build a synthetic co-speech corpus: presets, splits, speakers, clips.

Splits mirror the paper (§IV-A):

``encoder``
    many identities with short clips for the style encoder's
    speaker-classification warm-up: ``video``-domain identities (like
    TED-Expressive) *plus* short clips of the prior speakers (like the 24
    BEAT speakers the paper adds to the 1,190 TED identities).
``prior``
    fewer clean ``mocap`` speakers with longer clips: the diffusion prior
    and the joint refinement train on these only.
``val``
    validation people, held out of every training split and laid out like
    ``test`` (``mocap`` and ``quest`` speakers): every setting (g_s, the
    sampler, training length, the world's calibration) is chosen on them.
``test``
    unseen people: 7 ``mocap`` speakers (like 6 BEAT + 1 Trinity) and 10
    ``quest`` speakers (like the paper's Quest 3 participants), read only by
    the final evaluation.

The population (:mod:`.population`: the shape library, the distributions of
styles and voices, the take-to-take variation; :mod:`.domains`: the capture
artefacts) is a constant of ``POPULATION_VERSION``; ``seed`` draws the
people, texts, voices and takes from it, so a model trained on one seed's
world personalizes the people of any other.  Everything is deterministic
from ``seed``: each speaker's style and each clip's text, voice and motion
come from their own seeded generators, so a speaker does not change when
the preset adds others.
"""

from __future__ import annotations

import dataclasses
import os
import time
import zlib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ... import FPS, SAMPLE_RATE
from ...errors import UserError
from .domains import degrade
from .performance import perform
from .population import POPULATION_VERSION, SHAPE_LIBRARY, SpeakerStyle, clip_variation, sample_style

#: 2: the population is a constant shared by every seed; a ``val`` split of held-out people
WORLD_VERSION = 2


@dataclass(frozen=True, kw_only=True)
class WorldPreset:
    """Sizes of a synthetic world (speakers, clips per speaker, seconds per clip)."""
    name: str
    encoder_video: int
    encoder_clips: int
    encoder_seconds: float
    prior_speakers: int
    prior_clips: int
    prior_seconds: float
    test_mocap: int = 7
    test_quest: int = 10
    test_clips: int = 3
    test_seconds: float = 30.0
    #: validation people (split ``val``), clips like the test people's
    val_mocap: int = 7
    val_quest: int = 5


WORLD_PRESETS = {
    "tiny": WorldPreset(name="tiny", encoder_video=40, encoder_clips=2, encoder_seconds=10.0,
                        prior_speakers=8, prior_clips=4, prior_seconds=30.0,
                        test_clips=3, test_seconds=30.0),
    # the shipped models' world (and the demo's): 4x tiny's prior speakers, 10x its video identities, so
    # that the prior and the adapter see enough people to generalise to new ones
    "demo": WorldPreset(name="demo", encoder_video=400, encoder_clips=2, encoder_seconds=10.0,
                        prior_speakers=32, prior_clips=4, prior_seconds=30.0,
                        test_clips=3, test_seconds=30.0),
    "small": WorldPreset(name="small", encoder_video=200, encoder_clips=2, encoder_seconds=12.0,
                         prior_speakers=16, prior_clips=6, prior_seconds=40.0,
                         test_clips=4, test_seconds=40.0),
    "paper": WorldPreset(name="paper", encoder_video=1190, encoder_clips=3, encoder_seconds=15.0,
                         prior_speakers=24, prior_clips=20, prior_seconds=60.0,
                         test_clips=6, test_seconds=60.0),
}


@dataclass(frozen=True)
class ClipSpec:
    """Everything needed to synthesise one clip (picklable for worker processes)."""
    seed: int
    clip_index: int
    style: SpeakerStyle
    split: str
    domain: str
    seconds: float


def _seed(*parts) -> int:
    return zlib.crc32(repr(parts).encode()) & 0x7FFFFFFF


def population(preset: WorldPreset, seed: int) -> list[tuple[SpeakerStyle, str, list[tuple[str, int, float]]]]:
    """All speakers: (style, role, [(split, n_clips, seconds), ...])."""
    out = []

    def styled(role, i, name, domain):
        rng = np.random.default_rng([seed, _seed(role), i])
        return sample_style(rng, name, domain=domain)

    for i in range(preset.prior_speakers):
        st = styled("prior", i, f"syn-m{i + 1:02d}", "mocap")
        out.append((st, "prior", [("prior", preset.prior_clips, preset.prior_seconds),
                                  ("encoder", preset.encoder_clips, preset.encoder_seconds)]))
    for i in range(preset.encoder_video):
        st = styled("video", i, f"syn-v{i + 1:04d}", "video")
        out.append((st, "video", [("encoder", preset.encoder_clips, preset.encoder_seconds)]))
    # held-out people (role, name prefix, count, domain, split), all with the test people's clips
    held_out = (("val-mocap", "syn-h", preset.val_mocap, "mocap", "val"),
                ("val-quest", "syn-r", preset.val_quest, "quest", "val"),
                ("test-mocap", "syn-t", preset.test_mocap, "mocap", "test"),
                ("test-quest", "syn-q", preset.test_quest, "quest", "test"))
    for role, prefix, count, domain, split in held_out:
        for i in range(count):
            st = styled(role, i, f"{prefix}{i + 1:02d}", domain)
            out.append((st, role, [(split, preset.test_clips, preset.test_seconds)]))
    return out


def clip_specs(preset: WorldPreset, seed: int) -> list[ClipSpec]:
    specs = []
    for style, _role, plan in population(preset, seed):
        ci = 0
        for split, n, seconds in plan:
            for _ in range(n):
                specs.append(ClipSpec(seed=seed, clip_index=ci, style=style,
                                      split=split, domain=style.domain, seconds=seconds))
                ci += 1
    return specs


def speech(spec: ClipSpec, rng: np.random.Generator):
    """Text -> TTS audio with the speaker's voice and pauses -> (audio 16 kHz, words, text)."""
    from ... import tts
    from ..sentences import SentenceGenerator

    gen = SentenceGenerator(_seed(spec.seed, spec.style.speaker, spec.clip_index))
    v = spec.style.voice
    pieces, words, texts = [], [], []
    n = 0
    lead = int(rng.uniform(0.2, 0.6) * SAMPLE_RATE)
    pieces.append(np.zeros(lead, np.float32))
    n += lead
    while n < spec.seconds * SAMPLE_RATE:
        text = gen.sentence()
        audio, sr, wds = tts.speak_with_words(text, v.name, rate=v.rate, pitch=v.pitch)
        assert sr == SAMPLE_RATE
        for w, a, b in wds:
            words.append((w, (n / SAMPLE_RATE) + a, (n / SAMPLE_RATE) + b))
        # sentences differ in loudness (emphasis), and some pauses are long (thinking)
        gain = float(np.clip(rng.lognormal(0.0, 0.3), 0.4, 1.8))
        pieces.append(np.clip(audio * gain, -1, 1).astype(np.float32))
        texts.append(text)
        n += len(audio)
        pause = rng.uniform(1.0, 2.5) if rng.random() < 0.25 else rng.exponential(spec.style.pause_time)
        gap = int((pause + 0.08) * SAMPLE_RATE)
        pieces.append(np.zeros(gap, np.float32))
        n += gap
    audio = np.concatenate(pieces)
    return audio, words, " ".join(texts)


def synthesize_clip(spec: ClipSpec) -> dict:
    """One clip: speech audio, the person's performance, the domain's artefacts."""
    from ...audio import frame_energy

    rng = np.random.default_rng([spec.seed, _seed(spec.style.speaker), spec.clip_index, 99])
    audio, words, text = speech(spec, rng)
    T = int(len(audio) / SAMPLE_RATE * FPS)
    audio = audio[:int(round(T / FPS * SAMPLE_RATE))]
    energy = frame_energy(audio, SAMPLE_RATE, FPS, n_frames=T)
    # everyday recordings (offices, streets) vary more from take to take
    style = clip_variation(spec.style, rng, strength=1.6 if spec.domain == "quest" else 1.0)
    perf = perform(style, energy, SHAPE_LIBRARY, rng)
    dirvec = degrade(perf.dirvec(), spec.domain, rng)
    return {"speaker": spec.style.speaker, "domain": spec.domain, "split": spec.split,
            "dirvec": dirvec, "audio": audio, "words": words,
            "meta": {"text": text, "voice": spec.style.voice.name, "strokes": int(len(perf.strokes)),
                     "world_clip": spec.clip_index}}


def style_summary(style: SpeakerStyle) -> dict:
    """JSON-able record of a speaker's ground-truth style (kept in the corpus meta)."""
    d = {}
    for f in dataclasses.fields(style):
        v = getattr(style, f.name)
        if isinstance(v, np.ndarray):
            v = [round(float(x), 5) for x in v]
        elif dataclasses.is_dataclass(v):
            v = dataclasses.asdict(v)
        elif isinstance(v, float):
            v = round(v, 5)
        d[f.name] = v
    return d


def make_world(out: str | Path, *, preset: str | WorldPreset = "tiny", seed: int = 0,
               workers: int | None = None, progress: bool = True) -> dict:
    """Synthesise a world and write it as a corpus at ``out``; returns a summary.

    ``preset`` is a name from :data:`WORLD_PRESETS` or a :class:`WorldPreset`.
    The result is identical for any number of ``workers``.
    """
    from ..corpus_writer import CorpusWriter

    if isinstance(preset, WorldPreset):
        p = preset
    elif preset in WORLD_PRESETS:
        p = WORLD_PRESETS[preset]
    else:
        raise UserError(f"unknown world preset {preset!r} (choose from {', '.join(WORLD_PRESETS)})")
    preset = p.name
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise UserError(f"{out} exists and is not empty; choose a new directory")
    specs = clip_specs(p, seed)
    speakers = {st.speaker: style_summary(st) for st, _, _ in population(p, seed)}
    meta = {"source": "synthetic", "world": {"version": WORLD_VERSION, "population": POPULATION_VERSION, "preset": dataclasses.asdict(p),
                                             "seed": seed, "speakers": speakers}}
    workers = workers or min(len(os.sched_getaffinity(0)), 8)
    t0 = time.time()
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(specs), desc=f"world {preset}", unit="clip", leave=False)
    with CorpusWriter(out, meta=meta) as w:
        if workers > 1:
            with ProcessPoolExecutor(workers) as ex:
                for clip in ex.map(synthesize_clip, specs, chunksize=4):
                    w.add(**clip)
                    if bar:
                        bar.update()
        else:
            for spec in specs:
                w.add(**synthesize_clip(spec))
                if bar:
                    bar.update()
    if bar:
        bar.close()
    return {"clips": len(specs), "speakers": len(speakers), "seconds": time.time() - t0}
