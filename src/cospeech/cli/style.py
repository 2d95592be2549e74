"""``cospeech style``: inspect and combine style files (:mod:`cospeech.style`).

    cospeech style info alice.style.npz [--model runs/refine] [--json]
    cospeech style mix alice.style.npz bob.style.npz --weight 0.3 --out ab.style.npz
    cospeech style mix a.style.npz b.style.npz c.style.npz --weights 1,1,-1 --out abc.style.npz

``mix A B --weight w`` interpolates linearly in embedding space, (1 − w)·s_A
+ w·s_B (w = 0 is A, w = 1 is B; default 0.5); ``--weights`` takes one
weight per file and gives Σ w_i s_i / Σ w_i.  Every input must come from the
same model (same fingerprint).
"""

from __future__ import annotations

import json

from ..errors import UserError
from .common import output_path

DESCRIPTION = "Inspect style files and combine them (interpolation, weighted mixes)."


def register(subparsers) -> None:
    p = subparsers.add_parser("style", help="inspect and combine style files", description=DESCRIPTION)
    sub = p.add_subparsers(dest="style_command", metavar="ACTION", parser_class=type(p))
    sub.required = True

    info = sub.add_parser("info", help="print a style file's embedding norm, model and provenance",
                          description="Print a style file's embedding norm, model fingerprint and provenance.")
    info.add_argument("styles", nargs="+", metavar="NAME.style.npz")
    info.add_argument("--model", metavar="RUN", help="also check that the style belongs to this model")
    info.add_argument("--json", action="store_true", help="one JSON object per file")
    info.set_defaults(func=cmd_info)

    mix = sub.add_parser("mix", help="interpolate two styles or mix several",
                         description="Interpolate two style files, (1 - w)*A + w*B, or mix several with "
                                     "weights, sum(w_i*s_i)/sum(w_i).")
    mix.add_argument("styles", nargs="+", metavar="NAME.style.npz")
    how = mix.add_mutually_exclusive_group()
    how.add_argument("--weight", type=float, default=None, help="w for two files: (1 - w)*A + w*B (default 0.5)")
    how.add_argument("--weights", default=None, metavar="W1,W2,...", help="one weight per file")
    mix.add_argument("--out", required=True, metavar="NAME.style.npz")
    mix.set_defaults(func=cmd_mix)


def _weights(text: str, n: int) -> list[float]:
    try:
        w = [float(x) for x in text.split(",")]
    except ValueError:
        raise UserError(f"--weights must be comma-separated numbers, got {text!r}") from None
    if len(w) != n:
        raise UserError(f"--weights has {len(w)} weight(s) for {n} style file(s)")
    return w


def cmd_mix(args) -> int:
    from ..style import interpolate, load_style, mix, save_style

    out = output_path(args.out, ".npz")
    styles = [load_style(p) for p in args.styles]
    if args.weights is not None:
        result = mix(styles, _weights(args.weights, len(styles)))
    elif len(styles) == 2:
        result = interpolate(styles[0], styles[1], 0.5 if args.weight is None else args.weight)
    elif args.weight is not None:
        raise UserError(f"--weight interpolates exactly two style files, got {len(styles)} (use --weights)")
    else:
        result = mix(styles)
    save_style(out, result)
    print(f"{out}: |s| = {result.norm:.4f} ({result.provenance['kind']} of {len(styles)} styles)")
    return 0


def _summary(style) -> dict:
    p = style.provenance
    return {"path": str(style.path), "dim": int(style.embedding.size), "norm": round(style.norm, 6),
            "model_fingerprint": style.model_fingerprint, "kind": p.get("kind"), "speaker": p.get("speaker"),
            "jitter": style.jitter, "provenance": p}


def cmd_info(args) -> int:
    from ..checkpoint import read_info
    from ..style import check_compatible, load_style

    model = read_info(args.model) if args.model is not None else None
    for path in args.styles:
        style = load_style(path)
        if model is not None:
            check_compatible(style, model)
        d = _summary(style)
        if args.json:
            print(json.dumps(d))
            continue
        p = style.provenance
        print(f"{d['path']}: {d['kind']} style, {d['dim']}-D, |s| = {d['norm']:.4f}")
        print(f"  model        {d['model_fingerprint']}" + (" (matches --model)" if model else ""))
        print("  jitter       " + (f"{100 * style.jitter:.2f} % of the enrolled motion's power above 2 Hz "
                                   "(generation matches it)" if style.jitter is not None else
                                   "not recorded (generation smooths with the fixed σ; enroll again to match)"))
        if p.get("kind") == "enrollment":
            src = p.get("source", {})
            print(f"  source       {src.get('path')} ({src.get('kind')}), frames [{p['frames'][0]}, "
                  f"{p['frames'][1]}) = {p['seconds'][0]:g}-{p['seconds'][1]:g} s")
            print(f"  speaker      {p.get('speaker') or '(unknown)'}")
        elif p.get("kind") == "interpolation":
            print(f"  formula      {p.get('formula')}, w = {p.get('w'):g}; a = {p['a']['path']}, b = {p['b']['path']}")
        elif p.get("kind") == "mix":
            parts = ", ".join(f"{w:g}×{s['path']}" for w, s in zip(p.get("weights", []), p.get("sources", [])))
            print(f"  formula      {p.get('formula')}: {parts}")
        enc = p.get("encoder") or {}
        print(f"  encoder      {enc.get('kind')}{' (VAE head)' if enc.get('variational') else ''}")
        print(f"  created      {p.get('created')} by cospeech {p.get('cospeech_version')}")
    return 0
