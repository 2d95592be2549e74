"""Small helpers shared by the subcommand modules."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import UserError


def add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default=None, help="config preset: tiny (CPU) or paper")
    p.add_argument("--config", default=None, help="YAML/JSON config file")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="dotted override, e.g. --set denoiser.width=256 (repeatable)")


def config_from_args(args):
    from ..config import build_config
    return build_config(preset_name=args.preset, file=args.config, overrides=args.overrides)


def output_path(path: str, *suffixes: str) -> Path:
    p = Path(path)
    if suffixes and p.suffix.lower() not in suffixes:
        raise UserError(f"{p.name}: output must end in {' or '.join(suffixes)}")
    if not p.parent.exists():
        raise UserError(f"output directory does not exist: {p.parent}")
    return p
