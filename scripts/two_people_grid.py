"""A video grid of real / ours / prior for two unseen people of a world (issue #18's look at gesture size).

    .venv/bin/python scripts/two_people_grid.py WORLD OUT.mp4 [--seconds 10] [--png OUT.png]

WORLD: a corpus from `cospeech world make` (e.g. a demo's OUT/world). The first two `test` mocap people
are enrolled with the shipped model (their first clip, like the demo); each one's last clip is
generated for with the model's own guidance (ours) and with the shipped prior alone. Silent (each row
has its own speech). ``--png``: also a contact sheet of frames at 2, 4, 6 and 8 s.
``--distilled RUN`` (issue #20): the rows are real / the shipped model (the teacher) under DDPM-500 /
the distilled run RUN with its own sampler, each person enrolled with each model.
"""
import argparse
import sys
from pathlib import Path

import numpy as np

from cospeech import FPS, SAMPLE_RATE
from cospeech.data.corpus import Corpus
from cospeech.enrollment import enroll_style
from cospeech.generation import load_generator
from cospeech.render import render_video


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("world", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--png", type=Path, default=None)
    p.add_argument("--distilled", default=None, metavar="RUN")
    a = p.parse_args()
    corpus = Corpus(a.world)
    people = corpus.speakers(split="test", domain="mocap")[:2]
    motions, labels = [], []
    for who in people:
        clips = list(corpus.clips(split="test", speaker=who))
        style = enroll_style("model", clips[0].dirvec)
        clip = clips[-1]
        n = min(int(a.seconds * FPS), clip.n_frames)
        audio = np.asarray(clip.audio[:int(round(n / FPS * SAMPLE_RATE))])
        if a.distilled:
            student_style = enroll_style(a.distilled, clips[0].dirvec)
            motions += [np.asarray(clip.dirvec[:n]), load_generator("model", style, sampler="ddpm").generate(audio),
                        load_generator(a.distilled, student_style).generate(audio)]
            labels += [f"{who}: real", f"{who}: teacher DDPM-500", f"{who}: distilled"]
            continue
        motions += [np.asarray(clip.dirvec[:n]), load_generator("model", style).generate(audio),
                    load_generator("prior").generate(audio)]
        labels += [f"{who}: real", f"{who}: ours", f"{who}: prior"]
    render_video(motions, a.out, labels=labels, title="two unseen people, each on their own speech (silent)"
                 + (" -- teacher DDPM-500 / distilled" if a.distilled else ""))
    if a.png:
        import subprocess
        import imageio_ffmpeg
        sel = "+".join(f"eq(n\\,{int(t * FPS)})" for t in (2, 4, 6, 8))
        subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-loglevel", "error", "-y", "-i", str(a.out), "-vf",
                        f"select='{sel}',scale=960:-1,tile=2x2", "-frames:v", "1", str(a.png)], check=True)
    print(f"wrote {a.out}" + (f" and {a.png}" if a.png else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
