"""``cospeech demo``: the project's main job on the synthetic world.

From nothing to results a person can look at: synthesise the world, check
that it behaves like co-speech data, render unseen speakers side by side,
and export a clip for Blender.  Later stages (training, enrollment,
personalised generation, evaluation, robot) extend this pipeline.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the end-to-end demo on the synthetic world")
    p.add_argument("--out", default="demo_out", help="output directory (default demo_out)")
    p.add_argument("--world", default="tiny", help="world preset: tiny | small | paper")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seconds", type=float, default=12.0, help="length of the rendered clips")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=run)


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def run(args) -> int:
    from .. import FPS, SAMPLE_RATE
    from ..data.bvh import write_bvh
    from ..data.corpus import Corpus
    from ..data.world import make_world
    from ..data.world.calibration import calibration_report
    from ..io import atomic_write, save_motion
    from ..render import render_video

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    world = out / "world"
    if not (world / "corpus.json").exists():
        _say(f"[1/4] synthesising the '{args.world}' world -> {world}")
        make_world(world, preset=args.world, seed=args.seed, progress=not args.quiet)
    else:
        _say(f"[1/4] reusing the world at {world}")
    corpus = Corpus(world)
    summary = corpus.summary()

    _say("[2/4] checking the world (jerk per domain, identity probe, audio-motion coupling)")
    report = {"corpus": {k: summary[k] for k in ("clips", "speakers", "hours")},
              "calibration": calibration_report(corpus)}
    with atomic_write(out / "world_report.json", "w") as f:
        json.dump(report, f, indent=2)

    _say("[3/4] rendering unseen mocap speakers side by side")
    speakers = corpus.speakers(split="test", domain="mocap")[:4]
    n = int(args.seconds * FPS)
    motions, labels, audio = [], [], None
    (out / "motion").mkdir(exist_ok=True)
    for spk in speakers:
        clip = next(corpus.clips(split="test", speaker=spk))
        dv = clip.dirvec[:n]
        a = clip.audio[:int(round(len(dv) / FPS * SAMPLE_RATE))]
        save_motion(out / "motion" / f"{spk}.npz", dv, fps=FPS, audio=a, sr=SAMPLE_RATE)
        motions.append(dv)
        labels.append(spk)
        audio = a if audio is None else audio
    render_video(motions, out / "speakers.mp4", labels=labels, fps=FPS, audio=audio,
                 sr=SAMPLE_RATE, title="unseen speakers (real motion)", progress=not args.quiet)

    _say("[4/4] exporting BVH")
    write_bvh(out / f"{speakers[0]}.bvh", motions[0], fps=FPS)

    cal = report["calibration"]
    result = {
        "out": str(out),
        "world": report["corpus"],
        "jerk": {k: round(v, 3) for k, v in cal["jerk"].items()},
        "identity_probe_mocap": round(cal["identity_probe_mocap"]["accuracy"], 3),
        "energy_speed_r": round(cal["energy_speed_r"], 3),
        "video": str(out / "speakers.mp4"),
        "bvh": str(out / f"{speakers[0]}.bvh"),
        "seconds": round(time.time() - t0, 1),
    }
    print(json.dumps(result, indent=2))
    return 0
