"""``cospeech studio``: the browser app to enroll, generate, compare and play (:mod:`cospeech.studio`).

    cospeech studio --data studio_data
    cospeech studio --model model --port 8000 --data studio_data --world demo_out/world --captures recordings

Prints a URL carrying a one-time token (in the fragment: it never reaches a
log); every ``/api`` call without the token is refused (401).  A host other
than loopback is served over HTTPS with a generated self-signed certificate
(its fingerprint is printed), as ``capture serve`` does.  State (people,
speech, results) lives in ``--data``.  Ctrl-C stops.
"""

from __future__ import annotations


def register(subparsers) -> None:
    p = subparsers.add_parser("studio", help="browser app: enroll, generate, compare and play",
                              description="Serve the studio page: enroll people, generate their gestures for "
                                          "speech, compare them, export, and play them on a (virtual) NAO.")
    p.add_argument("--model", default=None, metavar="RUN",
                   help="personalized run, checkpoint or shipped model name (default: the shipped model)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="TCP port (default 8000; 0 = any free port)")
    p.add_argument("--data", default="studio_data", metavar="DIR",
                   help="folder for people, speech and results (default studio_data; created if missing)")
    p.add_argument("--captures", default=None, metavar="DIR", help="a folder of Quest takes to enroll from")
    p.add_argument("--world", default=None, metavar="CORPUS", help="a cospeech world make corpus to pick people from")
    p.add_argument("--report", default=None, metavar="DIR", help="an evaluation report folder for the Compare page")
    p.add_argument("--token", default=None, help="use this token (>= 16 chars) instead of a random one")
    p.add_argument("--quiet", action="store_true", help="do not log requests")
    p.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    from ..errors import UserError
    from ..studio import make_studio_server

    if not 0 <= args.port < 65536:
        raise UserError(f"--port must be 0..65535, got {args.port}")
    for opt in ("captures", "world", "report"):
        v = getattr(args, opt)
        if v is not None and not Path(v).exists():
            raise UserError(f"--{opt} {v}: no such folder")
    srv = make_studio_server(args.data, model=args.model, host=args.host, port=args.port, token=args.token,
                             captures=args.captures, world=args.world, report=args.report, quiet=args.quiet)
    print(f"cospeech studio: serving {srv.url} (state in {srv.store.store.root})")
    print(f"  open: {srv.url}#token={srv.token}    (Ctrl-C stops)", flush=True)
    if srv.scheme == "https":
        from ..capture.tls import fingerprint
        print(f"  self-signed certificate SHA-256 {fingerprint(srv.store.store.root / '.tls' / 'cert.pem')}", flush=True)
    try:
        srv.serve_forever()
    except KeyboardInterrupt:
        print("cospeech studio: stopped")
    finally:
        srv.server_close()
        srv.store.close()
    return 0
