"""``cospeech enroll``: a person's style file from 9.6 s of their motion (paper §IV-B).

    cospeech enroll alice.npz --model runs/refine --out alice.style.npz
    cospeech enroll world::spk07-00012 --model runs/refine --out spk07.style.npz --start 4.5
    cospeech enroll captures/3f2a9c --model runs/refine --out bob.style.npz

RECORDING is a motion .npz, ``CORPUS::CLIP_ID``, a .bvh (our export, BEAT or
Trinity) or a Quest session folder (:mod:`cospeech.data.recording`).  144 frames
(12 windows of 34, stride 10) from ``--start`` (default: the first valid
span) go through the style encoder once — no optimisation — and their mean
embedding s is written with the model's fingerprint and the provenance
(:mod:`cospeech.style`).
"""

from __future__ import annotations

import sys
import time

from .common import output_path

DESCRIPTION = ("Enroll a person: one forward pass of the personalized model's style encoder over "
               "9.6 s (144 frames at 15 Hz) of their motion gives a style file for cospeech generate.")


def register(subparsers) -> None:
    p = subparsers.add_parser("enroll", help="make a style file from 9.6 s of a person's motion",
                              description=DESCRIPTION)
    p.add_argument("recording", metavar="RECORDING",
                   help="motion .npz, CORPUS::CLIP_ID, .bvh (cospeech export, BEAT, Trinity) or Quest session folder")
    p.add_argument("--model", default=None, metavar="RUN",
                   help="personalized run directory, checkpoint or shipped model name (default: the shipped model)")
    p.add_argument("--out", required=True, metavar="NAME.style.npz", help="style file to write")
    p.add_argument("--start", type=float, default=None, metavar="SECONDS",
                   help="start of the 9.6 s span (default: the first valid span)")
    p.add_argument("--speaker", default=None, help="speaker id to record (default: from the recording)")
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..checkpoint import load
    from ..enrollment import enroll_style
    from ..pretrained import resolve
    from ..style import save_style

    args.model = resolve(args.model)
    out = output_path(args.out, ".npz")
    t0 = time.perf_counter()
    model, info = load(args.model, device=args.device, kinds=("personalized", "distilled"))
    style = enroll_style(model, args.recording, start_s=args.start, speaker=args.speaker, info=info,
                         device=args.device)
    save_style(out, style)
    p = style.provenance
    a, b = p["frames"]
    spk = f", speaker {p['speaker']}" if p.get("speaker") else ""
    print(f"{out}: |s| = {style.norm:.4f} ({style.embedding.size}-D) from frames [{a}, {b}) = "
          f"{p['seconds'][0]:g}-{p['seconds'][1]:g} s of {p['source']['path']} ({p['source']['kind']}{spk}), "
          f"jitter {100 * style.jitter:.2f} %; "
          f"encoder pass {p['enroll_seconds'] * 1000:.1f} ms, {time.perf_counter() - t0:.2f} s in all")
    print(f"model {info.path} ({info.fingerprint})", file=sys.stderr)
    return 0
