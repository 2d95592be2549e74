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

#: Version of the population's constants (shape library, style distributions, voices, take-to-take
#: variation); a world records it, and a model trained on one population version personalizes the
#: people of any world seed drawn from it.
POPULATION_VERSION = 2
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


#: The population's library of gesture shapes, (N_SHAPES, 12) offsets from a person's gesture-space centre:
#: 7 arm-angle offsets (ARM_DOF: flex, abduct, rotate, elbow, pronate, wrist flex, deviation; rad), then
#: 5 finger-curl offsets.  "Raise and open", "sweep outward", "point" (rows 3 and 8: index straight,
#: the others curled), "push forward", "cup", ...  A constant of the population (POPULATION_VERSION),
#: shared by every world seed, as human gesture forms are shared by people of every corpus.
SHAPE_LIBRARY = np.array([
    [-0.016, -0.130, 0.107, 0.007, -0.617, -0.216, -0.017, -0.615, 0.177, -0.407, 0.013, 0.726],
    [0.921, 0.536, -0.354, -0.089, 0.633, -0.550, 0.063, 0.357, -0.665, 0.441, -0.548, 0.308],
    [0.586, 0.483, -0.051, -0.087, -0.204, 0.239, -0.462, 0.219, -0.438, -0.022, 0.088, 0.135],
    [0.253, 0.278, -0.093, -0.097, 0.443, -0.176, -0.033, -0.900, 0.800, 0.800, 0.800, -0.091],
    [-0.373, 0.249, 0.757, -0.304, 0.089, 0.256, -0.054, -0.472, -0.025, 0.661, -0.174, 0.503],
    [0.430, 0.184, 0.152, 0.205, -0.282, -0.201, -0.331, -0.026, -0.842, 0.210, 0.400, -0.741],
    [0.312, 0.341, -0.153, 0.504, 0.933, 0.068, 0.247, 0.258, -0.499, -0.719, -0.298, -0.364],
    [0.049, 0.506, 0.248, 0.132, -0.324, 0.187, 0.139, 0.286, -0.432, -0.468, -0.158, 0.402],
    [0.838, -0.387, 0.014, 0.226, -0.251, -0.171, 0.268, -0.900, 0.800, 0.800, 0.800, 0.279],
    [-0.036, -0.048, 0.183, -0.357, -0.048, 0.436, -0.448, -0.736, -0.303, 0.650, 0.214, -0.665],
    [0.286, -0.165, 0.488, 0.080, 0.519, 0.208, -0.024, -0.101, 0.455, -0.245, 0.217, 0.370],
    [0.124, 0.218, -0.157, 0.033, 0.221, 0.277, -0.116, 0.451, -0.011, 0.349, 0.414, 0.189],
])
SHAPE_LIBRARY.setflags(write=False)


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
