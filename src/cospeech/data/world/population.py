"""A population of virtual speakers with persistent gesture styles.

Every speaker's style is drawn from population distributions, so speakers
held out for testing come from the same population as the training ones.
The parameters follow what the paper says distinguishes people — how often
they gesture, how broadly they use space, how fast they move, which hand
they favour — plus repertoire, holds, rest pose, fingers and head.

Angles are radians, times seconds, rates per second of speech.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

# Population scale of between-person variation; calibrated so that identity
# is recognisable but not trivially so (see tests/test_world_calibration.py).
N_SHAPES = 12  # size of the population's library of gesture shapes


@dataclass(frozen=True)
class Voice:
    """TTS voice of a speaker: espeak-ng voice name, pitch (0-99), rate (words/min)."""
    name: str
    pitch: int
    rate: int


@dataclass(frozen=True)
class SpeakerStyle:
    """Persistent gesture style of one virtual person."""
    speaker: str
    stroke_rate: float  # probability scale that a stressed syllable starts a stroke
    amplitude: float  # scale of deviations from the gesture-space centre
    stroke_time: float  # preparation+stroke duration (s); shorter = faster
    right_bias: float  # P(right hand | one-handed stroke)
    both_prob: float  # P(two-handed stroke)
    centre: np.ndarray  # (7,) arm angles of the gesture-space centre (left-arm convention)
    width: float  # lateral spread (abduction/rotation scale)
    repertoire: np.ndarray  # (K,) indices into the population's shape library
    repertoire_p: np.ndarray  # (K,) preference weights
    hold_prob: float
    hold_time: float  # mean hold (s)
    rest: np.ndarray  # (7,) arm angles at rest (pauses)
    rest_curl: float
    curl: float  # habitual finger curl during gestures
    curl_gain: float  # how much the shape's finger pattern is expressed
    spread: float
    head_nod: float  # pitch pulse on strokes (rad)
    head_sway: float  # slow yaw/roll sway amplitude (rad)
    head_tilt: float  # baseline roll (rad)
    torso_sway: float
    lean: float  # baseline forward lean (rad)
    pause_time: float  # mean pause between sentences (s)
    voice: Voice
    domain: str = "mocap"
    extra: dict = field(default_factory=dict)


def shape_library(seed: int) -> np.ndarray:
    """The population's gesture shapes: (N_SHAPES, 12) offsets from the centre.

    Columns: 7 arm-angle offsets (ARM_DOF), then 5 finger-curl offsets.
    Shapes are things like "raise and open", "sweep outward", "point",
    "push forward", "cup", drawn once per world.
    """
    rng = np.random.default_rng([seed, 7001])
    lib = np.zeros((N_SHAPES, 12))
    lib[:, 0] = rng.normal(0.25, 0.30, N_SHAPES)  # flex
    lib[:, 1] = rng.normal(0.10, 0.25, N_SHAPES)  # abduct
    lib[:, 2] = rng.normal(0.0, 0.35, N_SHAPES)  # rotate
    lib[:, 3] = rng.normal(-0.15, 0.35, N_SHAPES)  # elbow
    lib[:, 4] = rng.normal(0.0, 0.5, N_SHAPES)  # pronate
    lib[:, 5] = rng.normal(0.0, 0.35, N_SHAPES)  # wrist flex
    lib[:, 6] = rng.normal(0.0, 0.2, N_SHAPES)  # deviation
    lib[:, 7:] = rng.normal(0.0, 0.45, (N_SHAPES, 5))  # finger curls
    pointing = rng.choice(N_SHAPES, 2, replace=False)
    lib[pointing, 7] = -0.9  # index straight
    lib[pointing, 8:11] = 0.8  # others curled
    return lib


ENGLISH_VOICES = ("en-us", "en", "en-gb-scotland", "en-gb-x-rp", "en-029", "en-us-nyc")
VARIANTS = ("m1", "m2", "m3", "m4", "m5", "m7", "f1", "f2", "f3", "f4", "f5")


def sample_style(rng: np.random.Generator, speaker: str, *, domain: str = "mocap",
                 n_shapes: int = N_SHAPES) -> SpeakerStyle:
    """Draw one person's style from the population distributions."""
    deg = np.pi / 180
    centre = np.array([
        rng.normal(28, 12) * deg,  # flex: hands in front of the torso
        rng.normal(14, 7) * deg,  # abduct
        rng.normal(25, 15) * deg,  # rotate toward the midline
        rng.normal(78, 15) * deg,  # elbow bent
        rng.normal(0, 20) * deg, rng.normal(0, 10) * deg, 0.0,
    ])
    rest_type = rng.choice(3, p=[0.5, 0.3, 0.2])  # hanging, half-bent, hands together
    rest = {
        0: np.array([5, 8, 5, 12, 0, 0, 0]),
        1: np.array([12, 10, 20, 50, 0, 0, 0]),
        2: np.array([22, 6, 55, 85, 20, 10, 0]),
    }[rest_type] * deg + rng.normal(0, 4, 7) * deg
    k = int(rng.integers(3, 6))
    repertoire = rng.choice(n_shapes, k, replace=False)
    repertoire_p = rng.dirichlet(np.full(k, 1.5))
    # handedness: most people right-biased, some left, some balanced
    right_bias = float(np.clip(rng.beta(3.0, 1.6), 0.05, 0.97))
    if rng.random() < 0.15:
        right_bias = 1 - right_bias
    variant = VARIANTS[int(rng.integers(len(VARIANTS)))]
    voice = Voice(name=f"{ENGLISH_VOICES[int(rng.integers(len(ENGLISH_VOICES)))]}+{variant}",
                  pitch=int(np.clip(rng.normal(50, 15), 10, 90)),
                  rate=int(np.clip(rng.normal(165, 20), 120, 220)))
    style = SpeakerStyle(
        speaker=speaker,
        stroke_rate=float(np.clip(rng.lognormal(np.log(0.55), 0.45), 0.12, 1.0)),
        amplitude=float(np.clip(rng.lognormal(0.0, 0.35), 0.35, 2.2)),
        stroke_time=float(np.clip(rng.lognormal(np.log(0.42), 0.28), 0.22, 0.9)),
        right_bias=right_bias,
        both_prob=float(np.clip(rng.beta(1.5, 4.0), 0.0, 0.8)),
        centre=centre,
        width=float(np.clip(rng.lognormal(0.0, 0.3), 0.4, 2.0)),
        repertoire=repertoire,
        repertoire_p=repertoire_p,
        hold_prob=float(rng.beta(2.0, 3.0)),
        hold_time=float(np.clip(rng.lognormal(np.log(0.35), 0.4), 0.1, 1.2)),
        rest=rest,
        rest_curl=float(np.clip(rng.normal(0.55, 0.2), 0.05, 1.2)),
        curl=float(np.clip(rng.normal(0.45, 0.25), 0.0, 1.3)),
        curl_gain=float(np.clip(rng.normal(1.0, 0.3), 0.2, 1.8)),
        spread=float(np.clip(rng.normal(1.0, 0.35), 0.2, 2.0)),
        head_nod=float(np.clip(rng.lognormal(np.log(0.06), 0.5), 0.0, 0.25)),
        head_sway=float(np.clip(rng.lognormal(np.log(0.07), 0.5), 0.0, 0.3)),
        head_tilt=float(rng.normal(0, 0.06)),
        torso_sway=float(np.clip(rng.lognormal(np.log(0.025), 0.5), 0.0, 0.1)),
        lean=float(rng.normal(0.04, 0.04)),
        pause_time=float(np.clip(rng.lognormal(np.log(0.45), 0.35), 0.15, 1.5)),
        voice=voice,
        domain=domain,
    )
    if domain == "quest":
        style = subdued(style, rng)
    return style


def subdued(style: SpeakerStyle, rng: np.random.Generator) -> SpeakerStyle:
    """Everyday, unscripted behaviour: fewer, smaller, slower gestures.

    Relaxed everyday posture also pulls the gesture-space centre part of the
    way toward the population's typical one, so people differ less.
    """
    typical = np.array([28, 14, 25, 78, 0, 0, 0]) * np.pi / 180
    return replace(style,
                   centre=typical + 0.6 * (style.centre - typical),
                   stroke_rate=style.stroke_rate * float(rng.uniform(0.6, 0.85)),
                   amplitude=style.amplitude * float(rng.uniform(0.6, 0.85)),
                   stroke_time=style.stroke_time * float(rng.uniform(1.0, 1.2)),
                   head_nod=style.head_nod * 0.8)


def clip_variation(style: SpeakerStyle, rng: np.random.Generator, strength: float = 1.0) -> SpeakerStyle:
    """Within-person variation from one recording to the next (mood, energy, posture)."""
    s = strength
    return replace(style,
                   stroke_rate=float(np.clip(style.stroke_rate * rng.lognormal(0, 0.15 * s), 0.05, 1.0)),
                   amplitude=float(style.amplitude * rng.lognormal(0, 0.12 * s)),
                   stroke_time=float(style.stroke_time * rng.lognormal(0, 0.08 * s)),
                   centre=style.centre + rng.normal(0, 0.05 * s, 7),
                   rest=style.rest + rng.normal(0, 0.04 * s, 7),
                   lean=float(style.lean + rng.normal(0, 0.02 * s)))
