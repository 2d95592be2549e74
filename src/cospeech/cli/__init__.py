"""The ``cospeech`` command.

Each subcommand lives in its own module (``-`` in a name becomes ``_``) exposing ``register(subparsers)``;
:data:`COMMANDS` lists them.  A command that is not built is simply absent.

Errors: a :class:`~cospeech.errors.UserError` (bad input) prints one line on
stderr and exits 2; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from .. import __version__
from ..errors import UserError

COMMANDS = ("demo", "render", "export", "world", "data", "train", "retarget", "enroll", "generate", "style", "capture", "robot", "evaluate", "tune-guidance", "bench", "models", "studio")


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors in one line, exit 2."""

    def error(self, message):  # noqa: D401 - argparse API
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="cospeech", description="Training-free personalization of robot co-speech gestures.")
    p.add_argument("--version", action="version", version=f"cospeech {__version__}")
    p.add_argument("--debug", action="store_true", help="show tracebacks for errors")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in COMMANDS:
        importlib.import_module(f".{name.replace('-', '_')}", __name__).register(sub)
    return p


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = argv  # the exact command line (run manifests)
    try:
        rc = args.func(args)
        return 0 if rc is None else int(rc)
    except UserError as e:
        if args.debug:
            raise
        print(f"cospeech {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cospeech: interrupted", file=sys.stderr)
        return 130


def entrypoint():
    try:
        sys.exit(main())
    except BrokenPipeError:
        # the reader went away (``cospeech models info model | head``): stop quietly, as cat does; point
        # stdout at devnull so the interpreter's final flush cannot raise again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        sys.exit(141)  # 128 + SIGPIPE, the shell's status for a killed writer
