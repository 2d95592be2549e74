"""``cospeech models``: the trained models shipped with the package (:mod:`cospeech.pretrained`).

    cospeech models list            name, kind, parameters, size, what it is
    cospeech models info [NAME]     one model's manifest entry and checkpoint header (default: model)
    cospeech models verify          check every shipped file against its SHA-256

Every command that takes a run (``--model``, ``--fgd``, ``--judge`` ...)
also takes these names; ``--model`` defaults to ``model``.
"""

from __future__ import annotations

import json

from ..errors import UserError

DESCRIPTION = "List, describe and verify the trained models shipped with cospeech (usable by name as --model)."


def register(subparsers) -> None:
    p = subparsers.add_parser("models", help="the shipped trained models", description=DESCRIPTION)
    sub = p.add_subparsers(dest="models_command", metavar="ACTION", parser_class=type(p))
    sub.required = True
    ls = sub.add_parser("list", help="name, kind, parameters and size of each shipped model")
    ls.add_argument("--json", action="store_true", help="a JSON list instead of a table")
    ls.set_defaults(func=cmd_list)
    info = sub.add_parser("info", help="one shipped model's manifest entry and checkpoint header")
    info.add_argument("name", nargs="?", default="model", help="shipped model name (default: model)")
    info.set_defaults(func=cmd_info)
    ver = sub.add_parser("verify", help="check every shipped file against its SHA-256")
    ver.set_defaults(func=cmd_verify)


def cmd_list(args) -> int:
    from ..pretrained import describe

    rows = describe()
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    if not rows:
        print("this cospeech ships no trained models")
        return 0
    print(f"{'name':<12} {'kind':<13} {'parameters':>11} {'MB':>6}  description")
    for r in rows:
        print(f"{r['name']:<12} {r['kind']:<13} {r['parameters']:>11,} {r['bytes'] / 1e6:>6.1f}  {r['description']}")
    by = {r["name"]: r["parameters"] for r in rows}
    distinct = sum(by.values()) - (by["prior"] if "model" in by and "prior" in by else 0)  # model holds the prior
    print(f"{len(rows)} models; {sum(r['bytes'] for r in rows) / 1e6:.1f} MB on disk; {distinct:,} distinct "
          "parameters ('model' holds the prior)")
    return 0


def cmd_info(args) -> int:
    from .. import checkpoint as ckpt
    from ..pretrained import manifest, path

    f = path(args.name)
    info = ckpt.read_info(f)
    entry = manifest()["models"][args.name]
    print(json.dumps({"name": args.name, "file": str(f), **entry, "config": info.config.to_dict(),
                      "state": info.state, "created": info.created}, indent=1))
    return 0


def cmd_verify(args) -> int:
    from ..pretrained import available, path

    names = available()
    if not names:
        raise UserError("this cospeech ships no trained models")
    for n in names:
        path(n)
        print(f"{n}: ok")
    return 0
