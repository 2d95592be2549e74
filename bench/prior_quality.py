"""Is the trained prior better than an untrained one?  (issue: diffusion prior)

Generates DDPM-500 samples for unseen test speech with (a) a trained prior
and (b) the same architecture untrained, and compares both with real motion:

* feature-FD: Fréchet distance between Gaussians of hand-made window
  statistics (:func:`cospeech.eval.world_calibration.window_features`) —
  a model-free stand-in for FGD;
* mean dirvec speed relative to real motion;
* audio effect: mean speed for speech vs. silence with the same noise.

Usage: python bench/prior_quality.py PRIOR_RUN CORPUS [--samplers ddpm,ddim:10] [--video out.mp4]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from cospeech import checkpoint
from cospeech.data.corpus import Corpus
from cospeech.eval.world_calibration import window_features
from cospeech.eval.metrics import frechet_distance_of, mean_speed
from cospeech.generate import generate
from cospeech.timebase import motion_windows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("prior")
    ap.add_argument("corpus")
    ap.add_argument("--clips", type=int, default=7)
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--samplers", default="ddpm,ddim:10",
                    help="comma-separated NAME[:STEPS] list, e.g. ddpm,ddim:10,dpm_solver_pp:10")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--video", default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    prior, info = checkpoint.load(args.prior)
    torch.manual_seed(123)
    untrained = checkpoint.BUILDERS["prior"](info.config, {}).eval()
    corpus = Corpus(args.corpus)
    clips = [next(corpus.clips(split="test", domain="mocap", speaker=s))
             for s in corpus.speakers(split="test", domain="mocap")[:args.clips]]
    n = int(args.seconds * 15)
    real = [np.asarray(c.dirvec[:n]) for c in clips]
    audios = [np.asarray(c.audio[:int(n / 15 * 16000)]) for c in clips]
    feats = lambda ms: window_features(np.concatenate([motion_windows(m) for m in ms]))  # noqa: E731
    fr = feats(real)
    mu, sd = fr.mean(0), fr.std(0) + 1e-8
    z = lambda f: (f - mu) / sd  # noqa: E731
    results, videos = [], {}
    for spec in args.samplers.split(","):
        name, _, k = spec.partition(":")
        steps = int(k) if k else None
        gen, rnd, times, speech_speed, silence_speed = [], [], [], [], []
        for i, audio in enumerate(audios):
            t0 = time.time()
            gen.append(generate(prior, audio, sampler=name, steps=steps, seed=i))
            times.append(time.time() - t0)
            rnd.append(generate(untrained, audio, sampler=name, steps=steps, seed=i))
            silent = generate(prior, np.zeros_like(audio), sampler=name, steps=steps, seed=i)
            speech_speed.append(mean_speed(gen[-1]))
            silence_speed.append(mean_speed(silent))
        fg, fu = feats(gen), feats(rnd)
        result = {
            "sampler": name, "steps": steps or 500,
            "feature_fd": {"trained": frechet_distance_of(z(fr), z(fg)),
                           "untrained": frechet_distance_of(z(fr), z(fu))},
            "speed": {"real": float(np.mean([mean_speed(m) for m in real])),
                      "trained": float(np.mean([mean_speed(m) for m in gen])),
                      "untrained": float(np.mean([mean_speed(m) for m in rnd]))},
            "audio_effect": {"speech_speed": float(np.mean(speech_speed)),
                             "silence_speed": float(np.mean(silence_speed))},
            "seconds_per_clip": float(np.mean(times)), "clip_seconds": args.seconds,
        }
        result["speed"]["trained_over_real"] = result["speed"]["trained"] / result["speed"]["real"]
        results.append(result)
        videos[spec] = (gen[0], rnd[0])
        print(json.dumps(result), flush=True)
    print(json.dumps({"prior": str(args.prior), "clips": len(clips), "results": results}, indent=2))
    if args.video:
        from cospeech.render import render_video
        motions, labels = [real[0]], ["real"]
        for spec, (g, u) in videos.items():
            motions += [g, u]
            labels += [f"prior {spec}", f"untrained {spec}"]
        render_video(motions, args.video, labels=labels, audio=audios[0], progress=False)


if __name__ == "__main__":
    main()
