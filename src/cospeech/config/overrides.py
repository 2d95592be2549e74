"""Building a :class:`Config`: preset, then a config file (YAML or JSON), then dotted ``--set`` overrides.

Each value is coerced to its field's type; an unknown key, a wrong type or a malformed override is a
one-line :class:`~cospeech.errors.UserError`.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

from ..errors import UserError
from .sections import Config, preset


def _coerce(value: Any, tp: Any, key: str) -> Any:
    """Convert ``value`` (from YAML/JSON or an override string) to type ``tp``."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType) and type(None) in args:
        if value is None or (isinstance(value, str) and value.strip().lower() in ("none", "null", "")):
            return None
        rest = [a for a in args if a is not type(None)]
        if len(rest) != 1:
            raise TypeError(f"unsupported config type {tp} for {key}")
        return _coerce(value, rest[0], key)
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0", "yes", "no"):
            return value.lower() in ("true", "1", "yes")
        raise UserError(f"{key}: expected true/false, got {value!r}")
    if tp is int:
        if isinstance(value, bool):
            raise UserError(f"{key}: expected an integer, got {value!r}")
        try:
            f = float(value)
        except (TypeError, ValueError):
            raise UserError(f"{key}: expected an integer, got {value!r}") from None
        if f != int(f):
            raise UserError(f"{key}: expected an integer, got {value!r}")
        return int(f)
    if tp is float:
        if isinstance(value, bool):
            raise UserError(f"{key}: expected a number, got {value!r}")
        try:
            return float(value)
        except (TypeError, ValueError):
            raise UserError(f"{key}: expected a number, got {value!r}") from None
    if tp is str:
        if not isinstance(value, (str, int, float)) or isinstance(value, bool):
            raise UserError(f"{key}: expected a string, got {value!r}")
        return str(value)
    if origin is tuple:
        if isinstance(value, str):
            value = [v for v in value.strip("()[] ").split(",") if v.strip()]
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            raise UserError(f"{key}: expected {len(args)} values, got {value!r}")
        return tuple(_coerce(v, a, key) for v, a in zip(value, args))
    raise TypeError(f"unsupported config type {tp} for {key}")


def _merge(obj: Any, updates: dict, prefix: str = "") -> Any:
    if not isinstance(updates, dict):
        raise UserError(f"{prefix.rstrip('.') or 'config'}: expected a mapping, got {updates!r}")
    hints = typing.get_type_hints(type(obj))
    known = {f.name for f in fields(obj)}
    changes = {}
    for k, v in updates.items():
        if k not in known:
            raise UserError(f"unknown config key {prefix}{k!r} (known: {', '.join(sorted(known))})")
        cur = getattr(obj, k)
        if dataclasses.is_dataclass(cur):
            changes[k] = _merge(cur, v, f"{prefix}{k}.")
        else:
            changes[k] = _coerce(v, hints[k], f"{prefix}{k}")
    return replace(obj, **changes)


def parse_number_list(text: str, flag: str, kind: type = float) -> tuple:
    """``"5,10,20"`` -> ``(5, 10, 20)`` of ``kind`` (int or float); UserError when empty or not numbers."""
    what = "integers" if kind is int else "numbers"
    try:
        vals = tuple(kind(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise UserError(f"{flag}: expected comma-separated {what}, got {text!r}") from None
    if not vals:
        raise UserError(f"{flag}: no values")
    return vals


def parse_override(text: str) -> dict:
    """``"denoiser.width=256"`` -> ``{"denoiser": {"width": "256"}}``."""
    if "=" not in text:
        raise UserError(f"override {text!r} must look like section.key=value")
    key, value = text.split("=", 1)
    parts = key.strip().split(".")
    if not all(parts):
        raise UserError(f"override {text!r} has an empty key")
    d: dict = {parts[-1]: value.strip()}
    for p in reversed(parts[:-1]):
        d = {p: d}
    return d


def _deep_update(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _deep_update(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def build_config(*, preset_name: str | None = None, file: str | Path | None = None,
                 overrides: typing.Sequence[str] = ()) -> Config:
    """Preset, then file, then ``--set`` overrides, in that order."""
    data: dict = {}
    if file is not None:
        data = load_config_file(file)
    name = preset_name or data.pop("preset", None) or "tiny"
    data.pop("preset", None)
    for o in overrides:
        data = _deep_update(data, parse_override(o))
    cfg = _merge(preset(name), data)
    return cfg


def config_from_dict(d: dict) -> Config:
    """Rebuild a :class:`Config` from :meth:`Config.to_dict` (checkpoints)."""
    d = dict(d)
    name = d.pop("preset", "tiny")
    return replace(_merge(preset(name), d), preset=name)


def load_config_file(path: str | Path) -> dict:
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise UserError(f"no such config file: {path}") from None
    try:
        if path.suffix in (".yaml", ".yml"):
            import yaml
            data = yaml.safe_load(text) or {}
        else:
            data = json.loads(text)
    except Exception as e:
        raise UserError(f"{path}: cannot parse config ({type(e).__name__}: {e})") from None
    if not isinstance(data, dict):
        raise UserError(f"{path}: config must be a mapping")
    return data
