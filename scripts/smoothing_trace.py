"""An arm trace of one unseen person: real, ours from the raw sampler, ours smoothed (the default).

    .venv/bin/python scripts/smoothing_trace.py WORLD OUT.png [--seconds 10]

WORLD: a corpus from `cospeech world make` (e.g. a demo's OUT/world).  The first `test` mocap person
is enrolled with the shipped model (first clip); for its last clip's speech the shipped model
generates with ``smooth=0`` and with the default smoothing.  The plotted coordinate is the arm
coordinate that moves most in the real clip; grey lines mark the window seams (every 30 frames).
"""
import argparse
import sys
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from cospeech import FPS, SAMPLE_RATE  # noqa: E402
from cospeech.config import DEFAULT_SMOOTH  # noqa: E402
from cospeech.data.corpus import Corpus  # noqa: E402
from cospeech.enrollment import enroll_style  # noqa: E402
from cospeech.eval.metrics import jitter_share  # noqa: E402
from cospeech.generation import HOP, load_generator  # noqa: E402
from cospeech.skeleton import ARM_COLUMNS  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("world", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--seconds", type=float, default=10.0)
    a = p.parse_args()
    corpus = Corpus(a.world)
    who = corpus.speakers(split="test", domain="mocap")[0]
    clips = list(corpus.clips(split="test", speaker=who))
    style = enroll_style("model", clips[0].dirvec)
    clip = clips[-1]
    n = min(int(a.seconds * FPS), clip.n_frames)
    audio = np.asarray(clip.audio[:int(round(n / FPS * SAMPLE_RATE))])
    real = np.asarray(clip.dirvec[:n])
    raw = load_generator("model", style, smooth=0).generate(audio)
    smooth = load_generator("model", style).generate(audio)
    col = ARM_COLUMNS[int(np.argmax(real[:, ARM_COLUMNS].std(0)))]
    t = np.arange(n) / FPS
    fig, ax = plt.subplots(figsize=(9, 3.2))
    for x, label, style_ in ((real, "real", "k-"), (raw, "ours, raw sampler", "C1-"),
                             (smooth, f"ours, smoothed σ = {DEFAULT_SMOOTH:g} (default)", "C0-")):
        ax.plot(t, x[:, col], style_, lw=1.2, label=f"{label} (jitter {100 * jitter_share(x):.1f} %)")
    for k in range(1, n // HOP + 1):
        ax.axvline(HOP * k / FPS, color="0.85", lw=0.8, zorder=0)
    ax.set_xlabel("s")
    ax.set_ylabel(f"dirvec coordinate {col}")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(f"{who} (unseen): the arm coordinate that moves most; grey: window seams", fontsize=9)
    fig.tight_layout()
    fig.savefig(a.out, dpi=110)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
