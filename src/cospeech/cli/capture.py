"""``cospeech capture ...``: record takes on a Quest 3, review and share them.

* ``serve --out DIR [--host 127.0.0.1] [--port 8443]`` — the WebXR capture
  page and upload API (:mod:`cospeech.capture.server`).  Plain HTTP on a
  loopback host (reach it from the headset with ``adb reverse tcp:8443
  tcp:8443``), HTTPS with a generated self-signed certificate otherwise.
* ``review SESSION [--exclude 0:00-0:07,3:10-3:30] [--add | --clear]`` —
  show a take and mark excluded intervals.
* ``export SESSION --out DIR [--anonymize]`` — a shareable copy.
* ``recover DIR [ID ...]`` — finalise takes whose page crashed mid-take.
"""

from __future__ import annotations

import argparse
import json


def register(subparsers) -> None:
    p = subparsers.add_parser("capture", help="record Quest 3 takes (WebXR page + server), review, export",
                              description="Record natural co-speech motion and audio on a Quest 3, "
                                          "review takes and export anonymised copies.")
    sub = p.add_subparsers(dest="capture_command", metavar="ACTION", parser_class=type(p))
    sub.required = True

    s = sub.add_parser("serve", help="serve the capture page and the upload API",
                       description="Serve the WebXR capture page and store uploaded takes in --out. "
                                   "A random token is printed; the page needs it (it is in the URL "
                                   "fragment printed).")
    s.add_argument("--out", required=True, metavar="DIR", help="folder for takes (created if missing)")
    s.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1: HTTP for adb reverse; "
                        "0.0.0.0 or a LAN address: HTTPS)")
    s.add_argument("--port", type=int, default=8443, help="TCP port (default 8443; 0 = any free port)")
    s.add_argument("--tls", action=argparse.BooleanOptionalAction, default=None,
                   help="force HTTPS on/off (default: HTTPS unless the host is loopback)")
    s.add_argument("--cert", default=None, help="PEM certificate (default: a generated self-signed one)")
    s.add_argument("--key", default=None, help="PEM private key for --cert")
    s.add_argument("--token", default=None, help="use this API token (>= 16 chars) instead of a random one")
    s.add_argument("--max-take-mib", type=float, default=1024.0, metavar="MIB",
                   help="per-take cap on stored bytes (default 1024 MiB, ~40 min with body tracking)")
    s.add_argument("--quiet", action="store_true", help="do not log requests")
    s.set_defaults(func=cmd_serve)

    r = sub.add_parser("review", help="show a take; mark excluded intervals",
                       description="Show a take's length and tracking, and set the intervals "
                                   "conversion must leave out (headset on/off, off-topic, faults).")
    r.add_argument("session", metavar="SESSION", help="session folder")
    r.add_argument("--exclude", default=None, metavar="INTERVALS",
                   help="e.g. 0:00-0:07,3:10-3:30 (S, M:SS or H:MM:SS); replaces the list")
    r.add_argument("--add", action="store_true", help="add to the excluded intervals instead of replacing")
    r.add_argument("--clear", action="store_true", help="remove every excluded interval")
    r.set_defaults(func=cmd_review)

    e = sub.add_parser("export", help="write a shareable (anonymised) copy of a take",
                       description="Copy a take to --out; with --anonymize, drop identifying "
                                   "metadata and transform the voice (timing preserved).")
    e.add_argument("session", metavar="SESSION", help="session folder")
    e.add_argument("--out", required=True, metavar="DIR", help="new session folder to write")
    e.add_argument("--anonymize", action="store_true", help="remove identifying metadata, transform the voice")
    e.add_argument("--pitch", type=float, default=3.0, help="voice pitch shift in semitones (default +3)")
    e.add_argument("--formant", type=float, default=1.12, help="formant scale factor (default 1.12)")
    e.set_defaults(func=cmd_export)

    c = sub.add_parser("recover", help="finalise takes left unfinished by a crash",
                       description="Finalise interrupted takes in a serve --out folder from the "
                                   "chunks the server stored.")
    c.add_argument("out", metavar="DIR", help="the folder given to serve --out")
    c.add_argument("ids", nargs="*", metavar="ID", help="takes to finalise (default: all unfinished)")
    c.set_defaults(func=cmd_recover)


def cmd_serve(args) -> int:
    from ..errors import UserError
    from ..capture.server import make_server
    from ..capture.tls import fingerprint

    if not 0 <= args.port < 65536:
        raise UserError(f"--port must be 0..65535, got {args.port}")
    if args.max_take_mib <= 0:
        raise UserError("--max-take-mib must be positive")
    srv = make_server(args.out, host=args.host, port=args.port, token=args.token, tls=args.tls,
                      cert=args.cert, key=args.key, quiet=args.quiet,
                      max_take_bytes=int(args.max_take_mib * 1024 * 1024))
    url, tok = srv.url, srv.token
    port = srv.server_address[1]
    print(f"cospeech capture: serving {url} (takes in {srv.store.root})")
    print(f"  token: {tok}")
    print(f"  open on the headset: {url}#token={tok}")
    if args.host in ("0.0.0.0", "::"):
        for ip in _lan_addresses():
            print(f"    or {srv.scheme}://{ip}:{port}/#token={tok}")
    if srv.scheme == "http":
        print(f"  (USB: adb reverse tcp:{port} tcp:{port}, then open http://localhost:{port}/ there)")
    else:
        cert = args.cert or srv.store.root / ".tls" / "cert.pem"
        print(f"  self-signed certificate SHA-256 {fingerprint(cert)}")
    print(f"  takes: {url}sessions?token={tok}    (Ctrl-C stops)", flush=True)
    try:
        srv.serve_forever()
    except KeyboardInterrupt:
        print("cospeech capture: stopped")
    finally:
        srv.server_close()
    return 0


def _lan_addresses() -> list[str]:
    """This machine's non-loopback IPv4 addresses known to the resolver (no traffic sent)."""
    import socket
    try:
        ips = socket.gethostbyname_ex(socket.gethostname())[2]
    except OSError:
        return []
    return sorted({ip for ip in ips if not ip.startswith("127.")})


def cmd_review(args) -> int:
    from ..errors import UserError
    from ..capture.review import describe, parse_intervals, set_excluded

    if args.clear and (args.exclude or args.add):
        raise UserError("--clear cannot be combined with --exclude/--add")
    if args.add and not args.exclude:
        raise UserError("--add needs --exclude")
    if args.clear:
        set_excluded(args.session, [])
    elif args.exclude is not None:
        set_excluded(args.session, parse_intervals(args.exclude), add=args.add)
    print(describe(args.session))
    return 0


def cmd_export(args) -> int:
    from ..capture.anonymize import export_session

    out = export_session(args.session, args.out, anonymize=args.anonymize,
                         pitch_semitones=args.pitch, formant_ratio=args.formant)
    kind = "anonymised copy" if args.anonymize else "verbatim copy (not anonymised)"
    print(f"wrote {kind}: {out}")
    return 0


def cmd_recover(args) -> int:
    from ..errors import UserError
    from ..capture.store import TakeStore

    store = TakeStore(args.out)
    ids = args.ids or [s["id"] for s in store.list() if s["state"] == "recording"]
    if not ids:
        print("no unfinished takes")
        return 0
    failed = 0
    for sid in ids:
        try:
            res = store.finish(sid, b'{"recover": true}')
            print(json.dumps({"id": sid, "frames": res["frames"], "duration_s": res["duration_s"]}))
        except UserError as e:
            failed += 1
            print(f"{sid}: {e}")
    return 1 if failed else 0
