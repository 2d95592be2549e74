"""Small helpers shared by the subcommand modules."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import UserError


def add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default=None, help="config preset: tiny (CPU) or paper")
    p.add_argument("--config", default=None,
                   help="a preset name (tiny | paper) or a YAML/JSON config file")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="dotted override, e.g. --set denoiser.width=256 (repeatable)")


def config_from_args(args):
    """Preset, then ``--config`` (a preset name or a file), then ``--set`` overrides."""
    from ..config import PRESETS, build_config
    name, file = args.preset, args.config
    if file in PRESETS and not Path(file).exists():
        if name and name != file:
            raise UserError(f"--preset {name} and --config {file} disagree")
        name, file = file, None
    return build_config(preset_name=name, file=file, overrides=args.overrides)


def output_path(path: str, *suffixes: str) -> Path:
    p = Path(path)
    if suffixes and p.suffix.lower() not in suffixes:
        raise UserError(f"{p.name}: output must end in {' or '.join(suffixes)}")
    if not p.parent.exists():
        raise UserError(f"output directory does not exist: {p.parent}")
    return p


def output_dir(path: str, flag: str = "--out") -> Path:
    """A directory to create or update: not an existing file, and its parent must exist."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UserError(f"{flag} {p} exists and is not a directory")
    if not p.parent.is_dir():
        raise UserError(f"output directory does not exist: {p.parent}")
    return p
