"""The studio's Compare page: an evaluation report (``metrics.json`` and its folder) as tables.

:func:`summary` reads ``metrics.json`` (written by ``cospeech evaluate`` /
``cospeech demo``) and returns what the page draws:

* ``tables``: SRA (speaker recognition accuracy, %) and FGD of the conditions
  ceiling / real, ours, wrong style, prior, for each test set (mocap, quest,
  tts) and the robot section, each a mean ± s.d. over the evaluation seeds;
* ``figures``: the report's ``figures/*.png`` (served by name);
* ``speakers``: the test speakers, with which of real / ours / wrong / prior
  motions the folder holds (``videos/<speaker>_<condition>.npz``), and the
  wrong-style owner used for each (the report's derangement).

:func:`condition_motion` loads one of those motions; :func:`on_demand` tells
what generating the missing ones needs (the speaker's style in ``styles/``,
their evaluation clip in the report's ``world/`` corpus).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import UserError

CONDITIONS = ("real", "ours", "wrong", "prior")
_ROWS = ("ceiling", "ours", "wrong", "prior")


def report_paths(path) -> tuple[Path, Path]:
    """(folder, metrics.json) of a report folder or a ``metrics.json`` path."""
    p = Path(path).expanduser()
    metrics = p / "metrics.json" if p.is_dir() else p
    if not metrics.is_file():
        raise UserError(f"{path}: no metrics.json there (give a report folder from cospeech evaluate or demo)")
    return metrics.parent, metrics


def _stat(values) -> dict | None:
    v = np.asarray(values if isinstance(values, list) else [values], dtype=np.float64)
    if v.size == 0 or not np.all(np.isfinite(v)):
        return None
    return {"mean": round(float(v.mean()), 4), "sd": round(float(v.std()), 4), "n": int(v.size)}


def _table(name: str, section: dict) -> dict:
    rows = []
    for row in _ROWS:
        d = section.get(row)
        if not isinstance(d, dict):
            continue
        sra = _stat([100 * x for x in d["sra"]]) if "sra" in d else None
        fgd = _stat(d["fgd"]) if "fgd" in d else None
        rows.append({"condition": "real (ceiling)" if row == "ceiling" else row, "sra": sra, "fgd": fgd})
    chance = section.get("chance")
    return {"name": name, "chance": round(100 * chance, 2) if isinstance(chance, (int, float)) else None,
            "rows": rows}


def load_metrics(metrics: Path) -> dict:
    try:
        return json.loads(metrics.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise UserError(f"{metrics}: not a readable metrics.json ({e})") from None


def summary(path) -> dict:
    """What the Compare page shows for the report at ``path`` (see the module doc)."""
    folder, metrics = report_paths(path)
    m = load_metrics(metrics)
    if not isinstance(m, dict) or "main" not in m:
        raise UserError(f"{metrics}: not an evaluation metrics.json (no 'main' section)")
    tables = [_table(f"{name} test set", sec) for name, sec in m["main"].items() if isinstance(sec, dict)]
    if isinstance(m.get("robot"), dict):
        tables.append(_table("robot (NAO)", m["robot"]))
    figures = sorted(p.name for p in (folder / "figures").glob("*.png")) if (folder / "figures").is_dir() else []
    derange = (m.get("config") or {}).get("derangement") or {}
    speakers = []
    for domain, people in (m.get("test_sets") or {}).items():
        wrong = derange.get(domain) or {}
        for spk in people:
            have = [c for c in CONDITIONS if (folder / "videos" / f"{spk}_{c}.npz").is_file()]
            owner = (wrong.get("owner_of") or {}) if isinstance(wrong, dict) else {}
            speakers.append({"speaker": spk, "domain": domain, "have": have, "wrong_style": owner.get(spk),
                             "style": (folder / "styles" / f"{spk}.style.npz").is_file()})
    return {"folder": str(folder), "tables": tables, "figures": figures, "speakers": speakers,
            "seeds": (m.get("config") or {}).get("seeds"), "version": m.get("version")}


def figure(folder, name: str) -> bytes:
    """The bytes of ``figures/<name>.png`` of a report folder."""
    folder, _ = report_paths(folder)
    if "/" in name or not name.endswith(".png"):
        raise UserError(f"no such figure: {name[:60]}")
    p = folder / "figures" / name
    if not p.is_file():
        raise UserError(f"no such figure: {name[:60]}")
    return p.read_bytes()


def condition_motion(folder, speaker: str, condition: str) -> tuple[np.ndarray, np.ndarray | None]:
    """``(dirvec (T, 126) @ 15 Hz, audio (N,) @ 16 kHz or None)`` of ``videos/<speaker>_<condition>.npz``."""
    from ..io import load_motion

    folder, _ = report_paths(folder)
    if condition not in CONDITIONS or not speaker.replace("-", "").replace("_", "").isalnum():
        raise UserError(f"no such motion: {speaker[:40]} {condition[:20]}")
    m = load_motion(folder / "videos" / f"{speaker}_{condition}.npz")
    audio = m.extra.get("audio")
    return m.dirvec, (np.asarray(audio, np.float32) if audio is not None else None)


def evaluation_clip(folder, speaker: str) -> tuple[str, np.ndarray, np.ndarray]:
    """``(clip id, dirvec (T, 126) @ 15 Hz, audio (N,) @ 16 kHz)``: the speaker's first evaluation clip in
    the report's ``world/`` corpus (for generating the conditions the folder lacks)."""
    from ..data.corpus import Corpus

    folder, metrics = report_paths(folder)
    m = load_metrics(metrics)
    for people in (m.get("test_sets") or {}).values():
        if speaker in people:
            clip_id, a, b = people[speaker]["evaluation"][0]
            break
    else:
        raise UserError(f"{speaker[:40]} is not a test speaker of this report")
    if not (folder / "world").is_dir():
        raise UserError(f"{folder} holds no world/ corpus to take {speaker}'s speech from")
    clip = Corpus(folder / "world").clip(clip_id)
    dv = np.asarray(clip.motion(), np.float32)[a:b]
    from .. import FPS, SAMPLE_RATE
    audio = np.asarray(clip.audio, np.float32)[int(a * SAMPLE_RATE / FPS):int(b * SAMPLE_RATE / FPS)]
    return clip_id, dv, audio


__all__ = ["CONDITIONS", "condition_motion", "evaluation_clip", "figure", "report_paths", "summary"]
