"""``cospeech generate``: co-speech gestures for any speech in an enrolled person's style (§IV-C).

    cospeech generate --audio talk.wav --style alice.style.npz --model runs/refine --out talk.npz \\
        --video talk.mp4 --bvh talk.bvh
    cospeech generate --text "Nice to meet you." --voice en-us+f3 --style alice.style.npz \\
        --model runs/refine --out hello.npz --sampler ddim --steps 50
    cospeech generate --audio talk.wav --model runs/refine --prior-only --out prior.npz

Speech of any length is generated window after window (:mod:`cospeech.generation`):
``T = floor(N·15/16000)`` frames for N samples at 16 kHz.  Guidance ε̂ = ε0 +
g_a(ε1 − ε0) + g_s(ε2 − ε1); ``--gs 0`` (or ``--prior-only``: no style, the
null style s∅) gives ε0 + g_a(ε1 − ε0); ``--g-s-max-t T`` applies g_s only at
timesteps t <= T (weight 1 above).  A prior checkpoint as ``--model``
generates with the frozen prior alone, a ``lora`` checkpoint (``cospeech
train lora``) with that per-user baseline; neither takes a style.  The motion .npz carries the audio
(``audio``, ``sr``) so ``cospeech render`` plays it, and a JSON ``generation``
record (model and style fingerprints, guidance, sampler, seed).  All outputs
appear together or not at all.  Python API: :func:`cospeech.generation.load_generator`.
"""

from __future__ import annotations

import contextlib
import json
import sys
import time

import numpy as np

from .. import FPS, SAMPLE_RATE, __version__
from ..config import ddim_eta_options
from ..errors import UserError
from .common import (add_g_s_max_t_arg, add_lowpass_arg, lowpass_from_args, add_sampling_args, add_smooth_arg, g_s_max_t_from_args, model_sampling,
                     output_path, sampling_from_args, smooth_from_args)

#: ``--precision`` choices (a torch-free copy of :data:`cospeech.generation.PRECISIONS`: the CLI starts without torch).
PRECISIONS = ("auto", "fp32", "bf16", "int8")
#: Checkpoint kinds that generate: personalized (with a style), the prior and the per-user LoRA baseline.
MODEL_KINDS = ("personalized", "prior", "lora", "distilled")
#: Kinds that take a style (a distilled run: the personalized teacher's guidance in one forward per step).
STYLED_KINDS = ("personalized", "distilled")
DEFAULT_VOICE = "en-us"
DESCRIPTION = ("Generate co-speech gestures for a speech file or text (offline TTS) in the style of an "
               "enrolled person: writes a motion .npz and optionally a stick-figure video and a BVH.")


def register(subparsers) -> None:
    p = subparsers.add_parser("generate", help="gestures for speech in an enrolled person's style",
                              description=DESCRIPTION)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--audio", metavar="WAV", help="speech file (any rate; resampled to 16 kHz mono)")
    src.add_argument("--text", metavar="TEXT", help="text to speak with the offline TTS")
    p.add_argument("--voice", default=None, help=f"TTS voice for --text (default {DEFAULT_VOICE})")
    p.add_argument("--style", metavar="NAME.style.npz", help="style file from cospeech enroll")
    p.add_argument("--model", default=None, metavar="RUN",
                   help="personalized (or prior / lora) run, checkpoint or shipped model name (default: the shipped "
                        "model)")
    p.add_argument("--out", required=True, metavar="MOTION.npz", help="motion file to write")
    p.add_argument("--video", metavar="OUT.mp4", help="also render a stick-figure video (.mp4 with sound, or .gif)")
    p.add_argument("--bvh", metavar="OUT.bvh", help="also export a BVH")
    p.add_argument("--gs", type=float, default=None, help="style guidance g_s (default: the model's)")
    p.add_argument("--ga", type=float, default=None, help="audio guidance g_a (default: the model's)")
    add_g_s_max_t_arg(p, "--gs-max-t")
    add_lowpass_arg(p)
    add_sampling_args(p)
    add_smooth_arg(p)
    p.add_argument("--precision", choices=PRECISIONS, default="auto",
                   help="auto (bf16 where the CPU has AVX512-BF16/AMX units, else fp32; the default), fp32, or "
                        "bf16: the denoiser on a bfloat16 copy (about 2x faster with those units, 3x slower without), "
                        "or int8: its Linear layers dynamically quantized (CPU; pays most for a distilled student)")
    p.add_argument("--compile", action="store_true",
                   help="torch.compile the denoiser (the first window waits for the compiler; pays with bf16)")
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0; same inputs, same output)")
    p.add_argument("--prior-only", action="store_true",
                   help="ignore any style: the null style s∅ (equals --gs 0)")
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def _outputs(args) -> dict:
    """Validated output paths, before any work is done."""
    outs = {"motion": output_path(args.out, ".npz")}
    if args.video is not None:
        outs["video"] = output_path(args.video, ".mp4", ".gif")
    if args.bvh is not None:
        outs["bvh"] = output_path(args.bvh, ".bvh")
    resolved = [p.resolve() for p in outs.values()]
    if len(set(resolved)) != len(resolved):
        raise UserError("--out, --video and --bvh must be different files")
    return outs


def _speech(args) -> tuple[np.ndarray, dict]:
    """(audio (N,) float32 @ 16 kHz, its description)."""
    if args.text is not None:
        from ..tts import speak

        voice = args.voice or DEFAULT_VOICE
        audio, sr = speak(args.text, voice)
        assert sr == SAMPLE_RATE
        return audio, {"text": args.text, "voice": voice}
    if args.voice is not None:
        raise UserError("--voice applies only to --text")
    from ..audio import load_audio
    return load_audio(args.audio), {"audio": args.audio}


def _write_all(outs: dict, motion: np.ndarray, audio: np.ndarray, record: dict, *, label: str,
               progress: bool) -> None:
    """Write every requested output to temporary files; rename them into place only if all succeed."""
    from ..data.bvh import write_bvh
    from ..io import atomic_path, save_motion
    from ..render import render_video

    with contextlib.ExitStack() as stack:
        tmp = {k: stack.enter_context(atomic_path(p)) for k, p in outs.items()}
        save_motion(tmp["motion"], motion, fps=FPS, audio=audio.astype(np.float32),
                    sr=np.int64(SAMPLE_RATE), generation=np.array(json.dumps(record)))
        if "bvh" in tmp:
            write_bvh(tmp["bvh"], motion, fps=FPS)
        if "video" in tmp:
            render_video(motion, tmp["video"], labels=[label], fps=FPS, audio=audio, sr=SAMPLE_RATE,
                         progress=progress)


def run(args) -> int:
    from ..checkpoint import read_info
    from ..pretrained import resolve
    from ..config import MODEL_SAMPLER
    from ..generation import generation_checkpoint, load_generator
    from ..style import check_compatible, load_style

    from ..generation import resolve_precision
    args.model = resolve(args.model)
    precision = resolve_precision(args.precision)
    outs = _outputs(args)
    # a run that ships a distilled student generates with it unless --sampler picks another
    args.model = generation_checkpoint(args.model, args.sampler or MODEL_SAMPLER)
    info = read_info(args.model)
    if info.kind not in MODEL_KINDS:
        raise UserError(f"{args.model} is a {info.kind!r} checkpoint; generate needs a "
                        f"{', '.join(MODEL_KINDS)} model")
    style = None
    if args.prior_only:
        if args.style is not None:
            print("cospeech generate: note: --prior-only ignores --style", file=sys.stderr)
    elif args.style is not None:
        if info.kind not in STYLED_KINDS:
            raise UserError(f"{args.model} is a {info.kind!r} model without a style encoder/adapter (the prior "
                            "alone); drop --style or use a personalized model")
        style = load_style(args.style)
        check_compatible(style, info)
    elif info.kind in STYLED_KINDS:
        raise UserError(f"--style is required with a {info.kind} model (or --prior-only for no style)")
    sampler, steps, eta = sampling_from_args(args)
    sampler, steps = model_sampling(info, sampler, steps)
    options = ddim_eta_options(eta, sampler)
    max_t = g_s_max_t_from_args(args)
    smooth = smooth_from_args(args)
    audio, speech = _speech(args)
    t0 = time.perf_counter()
    gen = load_generator(args.model, style, device=args.device, g_a=args.ga, g_s=args.gs, sampler=sampler,
                         steps=steps, seed=args.seed, precision=precision, compile=args.compile,
                         sampler_options=options, **max_t, **smooth, **lowpass_from_args(args))
    motion, ginfo = gen.generate(audio, progress=not args.quiet, return_info=True)
    secs = time.perf_counter() - t0
    record = {"cospeech_version": __version__, "model": str(info.path), "model_kind": info.kind,
              "model_fingerprint": info.fingerprint, "style": str(style.path) if style else None,
              "style_speaker": style.speaker if style else None, "prior_only": bool(args.prior_only),
              "guidance": ginfo["guidance"], "g_a": ginfo["g_a"], "g_s": ginfo["g_s"],
              "g_s_max_t": ginfo["g_s_max_t"], "guidance_lowpass": ginfo["guidance_lowpass"], "smooth": ginfo["smooth"],
              "jitter_cap": ginfo["jitter_cap"], "style_jitter": style.jitter if style else None, "sampler": sampler, "steps": ginfo["steps"], "eta": eta, "precision": precision,
              "seed": args.seed,
              **speech}
    label = ("lora" if info.kind == "lora" else "prior") if style is None else (
        style.speaker or style.path.name.split(".")[0])
    _write_all(outs, motion, audio, record, label=label, progress=not args.quiet)
    for p in outs.values():
        print(p)
    print(f"{len(motion)} frames ({len(motion) / FPS:.2f} s) in {ginfo['n_windows']} windows, "
          f"{ginfo['guidance']} guidance g_a={ginfo['g_a']:g} g_s={ginfo['g_s']:g}, {sampler} "
          f"{ginfo['steps']} steps{f' η={eta:g}' if eta else ''}; {secs:.1f} s "
          f"(real-time factor {ginfo['real_time_factor']:.2f})",
          file=sys.stderr)
    return 0
