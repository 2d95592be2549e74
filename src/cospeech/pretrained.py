"""The models shipped inside the package, loaded offline by name.

``cospeech/assets/models/`` holds one checkpoint per shipped model
(:mod:`cospeech.checkpoint` files, self-describing) and ``models.json``, the
manifest::

    {"format": "cospeech-models", "version": 1, "world": {...}, "population": 2,
     "models": {"model": {"file": "model.safetensors", "sha256": "<hex of the file's bytes>",
                          "kind": "personalized", "parameters": 1234567,
                          "description": "...", "training": {...}}, ...}}

Names (:data:`NAMES`): ``model`` (the personalized run with its tuned g_s:
what ``--model`` defaults to), ``prior``, ``fgd``, ``judge``,
``judge_robot`` and ``student`` (``model``'s distilled 4-step student, which
makes the ``distilled`` sampler ``model``'s default:
:func:`cospeech.checkpoint.student_of`).  :func:`path` checks a file's SHA-256 against the manifest
before it is used (a corrupted or replaced file is a one-line
:class:`~cospeech.errors.UserError`); :func:`cospeech.checkpoint.load` and
every ``--model``-style option accept these names where a path is expected
(``--model model`` or ``--fgd fgd``), and an existing path always wins.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from .errors import UserError

FORMAT = "cospeech-models"
VERSION = 1
MANIFEST = "models.json"
#: The shipped models, in the order ``cospeech models list`` shows them.
NAMES = ("model", "prior", "fgd", "judge", "judge_robot", "student")
#: The name ``--model`` means when it is not given.
DEFAULT = "model"

#: Where the shipped models live (tests point it elsewhere).
ROOT = Path(__file__).resolve().parent / "assets" / "models"

_verified: dict[Path, tuple[float, int]] = {}


def root() -> Path:
    return Path(os.environ.get("COSPEECH_MODELS", ROOT))


def manifest() -> dict:
    """The manifest of the shipped models ({} models when the package ships none)."""
    f = root() / MANIFEST
    if not f.is_file():
        return {"format": FORMAT, "version": VERSION, "models": {}}
    try:
        d = json.loads(f.read_text())
    except json.JSONDecodeError as e:
        raise UserError(f"{f}: corrupt manifest of the shipped models ({e})") from None
    if d.get("format") != FORMAT or d.get("version") != VERSION:
        raise UserError(f"{f}: not a {FORMAT} v{VERSION} manifest")
    return d


def available() -> list[str]:
    """The shipped names, in :data:`NAMES` order."""
    have = manifest()["models"]
    return [n for n in NAMES if n in have]


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def file_of(name: str) -> str | None:
    """The file name of shipped model ``name`` in :func:`root` (None when it is not shipped)."""
    e = manifest()["models"].get(name)
    return None if e is None else e["file"]


def is_name(text) -> bool:
    """Whether ``text`` names a shipped model and is not an existing path (a path always wins)."""
    return isinstance(text, str) and text in NAMES and not Path(text).exists()


def path(name: str = DEFAULT) -> Path:
    """The checkpoint file of shipped model ``name``, its SHA-256 checked against the manifest."""
    entries = manifest()["models"]
    if name not in NAMES:
        raise UserError(f"unknown shipped model {name!r} (names: {', '.join(NAMES)})")
    if name not in entries:
        raise UserError(f"this cospeech ships no {name!r} model (shipped: {', '.join(available()) or 'none'}); "
                        "pass a run directory or checkpoint instead")
    e = entries[name]
    f = root() / e["file"]
    if not f.is_file():
        raise UserError(f"shipped model {name!r}: {f} is missing (reinstall cospeech)")
    st = f.stat()
    if _verified.get(f) != (st.st_mtime, st.st_size):
        if sha256_of(f) != e["sha256"]:
            raise UserError(f"shipped model {name!r}: {f} does not match its SHA-256 in {MANIFEST} "
                            "(file corrupted or replaced; reinstall cospeech)")
        _verified[f] = (st.st_mtime, st.st_size)
    return f


def resolve(value, what: str = "--model"):
    """``value`` itself, or the file of the shipped model it names (None = :data:`DEFAULT`)."""
    if value is None:
        if DEFAULT not in available():
            raise UserError(f"{what}: this cospeech ships no trained model; pass a run directory or checkpoint")
        return str(path(DEFAULT))
    return str(path(value)) if is_name(value) else value


def describe() -> list[dict]:
    """One record per shipped model: name, file, size, kind, parameters, description, training."""
    out, entries = [], manifest()["models"]
    for name in (n for n in NAMES if n in entries):
        e = entries[name]
        f = root() / e["file"]
        out.append({"name": name, "file": str(f), "bytes": f.stat().st_size if f.is_file() else None,
                    **{k: e.get(k) for k in ("kind", "parameters", "sha256", "description", "training")}})
    return out


def write_manifest(directory: str | Path, models: dict[str, dict], **header) -> Path:
    """Write ``directory/models.json`` for checkpoint files already in ``directory``.

    ``models``: name -> {"file", "description", "training", ...}; the kind, the
    parameter count and the SHA-256 are read from each file.
    """
    from . import checkpoint as ckpt

    directory = Path(directory)
    out = {}
    for name, e in models.items():
        if name not in NAMES:
            raise UserError(f"unknown shipped model {name!r} (names: {', '.join(NAMES)})")
        f = directory / e["file"]
        sd, info = ckpt.load_state(f)
        out[name] = {**e, "kind": info.kind, "parameters": int(sum(t.numel() for t in sd.values())),
                     "fingerprint": info.fingerprint, "sha256": sha256_of(f)}
    text = json.dumps({"format": FORMAT, "version": VERSION, **header, "models": out}, indent=1)
    (directory / MANIFEST).write_text(text + "\n")
    return directory / MANIFEST
