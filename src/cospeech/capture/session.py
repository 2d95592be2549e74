"""The Quest 3 capture session format (schema version 1) and its validation.

A finished take is a folder ``DIR/<id>/`` (``id`` like ``20260312-141503-1a2b3c4d``,
UTC time of creation plus 8 random hex digits) holding exactly three files:

``meta.json``
    One JSON object::

        {"format": "cospeech-quest-session", "schema_version": 1,
         "id": "...", "created_utc": "2026-03-12T14:15:03Z", "finished_utc": "...",
         "speaker": "P07" | null,            # optional pseudonymous participant code
         "device": {"user_agent": "..."},     # identifying: removed by export --anonymize
         "session_mode": "immersive-ar" | "immersive-vr",
         "reference_space": "local-floor" | "local" | "bounded-floor" | "unbounded",
         "features_granted": ["hand-tracking", "local-floor", "body-tracking", ...],
         "joints": {"hand": [25 XRHand joint names, in XRHand order],
                    "body": [names of the body joints recorded, [] without body tracking]},
         "clock": {"time_unit": "s", "epoch_performance_ms": 81234.5,
                   "audio_t0_s": 0.0, "method": "getOutputTimestamp/AudioWorklet",
                   "output_latency_s": 0.02, "base_latency_s": 0.01},
         "audio": {"file": "audio.wav", "sample_rate": 48000, "channels": 1,
                   "sample_format": "PCM_16", "samples": 480000, "duration_s": 10.0},
         "motion": {"file": "motion.jsonl", "frames": 720, "t_first": 0.004,
                    "t_last": 9.99, "tracked": {"head": 1.0, "left": 0.97,
                                                "right": 0.99, "body": 0.0}},
         "excluded": [[0.0, 7.0], [190.0, 210.0]],   # seconds, take time
         "client": {...small free-form dict from the page...}}

``motion.jsonl``
    One JSON object per XR frame, times strictly increasing::

        {"t": 1.2345,                                   # s since the take epoch
         "head": {"p": [x, y, z], "q": [qx, qy, qz, qw]} | null,   # viewer pose
         "hands": {"left":  {"p": [[x, y, z] * 25], "q": [[qx, qy, qz, qw] * 25],
                             "r": [radius * 25]} | null,
                   "right": ... | null},
         "body": {"p": [[x, y, z] | null, ...], "q": [[...] | null, ...]} | null}

    Coordinates are those of the WebXR reference space named in the meta:
    right-handed, metres, +y up, −z the initial forward, +x right.  ``q`` is
    a unit quaternion (x, y, z, w) rotating joint-local axes into the
    reference space; for every hand joint the local −z points along the bone
    towards the fingertip and +y out of the back of the hand (WebXR Hand
    Input).  ``r`` are the joint radii (m).  A hand is null when its pose was
    not tracked in that frame; ``body`` lists poses in the order of
    ``joints.body`` (an entry is null when that joint was not tracked) and is
    absent or null without body tracking.

``audio.wav``
    Mono, 16-bit PCM, at ``audio.sample_rate`` (the headset's AudioContext
    rate, usually 48 kHz; conversion resamples to 16 kHz).

Clock alignment: motion time ``t`` is ``(XRFrame.time − epoch) / 1000`` where
``epoch`` (``clock.epoch_performance_ms``) is ``performance.now()`` when the
take started.  Audio sample ``k`` was captured at take time
``clock.audio_t0_s + k / sample_rate``; the page derives ``audio_t0_s`` from
``AudioContext.getOutputTimestamp()`` (``method``; ``currentTime`` when the
browser gives no timestamp yet, then the capture node), so alignment is good
to about one audio render quantum plus the device's input latency (tens of
ms; ``output_latency_s``/``base_latency_s`` are recorded for reference).

Excluded intervals (headset put on/taken off, non-conversational stretches,
technical faults) are ``[start_s, end_s]`` pairs in take time, sorted and
non-overlapping; conversion drops those frames.
"""

from __future__ import annotations

import json
import math
import re

from ..errors import UserError

FORMAT = "cospeech-quest-session"
SCHEMA_VERSION = 1
META, MOTION, AUDIO = "meta.json", "motion.jsonl", "audio.wav"

#: The 25 joints of a WebXR ``XRHand``, in the spec's order.
HAND_JOINTS: tuple[str, ...] = ("wrist",) + tuple(
    f"thumb-{j}" for j in ("metacarpal", "phalanx-proximal", "phalanx-distal", "tip")) + tuple(
    f"{f}-finger-{j}" for f in ("index", "middle", "ring", "pinky")
    for j in ("metacarpal", "phalanx-proximal", "phalanx-intermediate", "phalanx-distal", "tip"))
#: Upper-body joints of Meta's ``body-tracking`` draft that the page records.
BODY_JOINTS: tuple[str, ...] = (
    "hips", "spine-lower", "spine-middle", "spine-upper", "chest", "neck", "head",
    "left-shoulder", "left-scapula", "left-arm-upper", "left-arm-lower",
    "left-hand-wrist-twist", "left-hand-wrist",
    "right-shoulder", "right-scapula", "right-arm-upper", "right-arm-lower",
    "right-hand-wrist-twist", "right-hand-wrist")
SESSION_MODES = ("immersive-ar", "immersive-vr")
REFERENCE_SPACES = ("local-floor", "local", "bounded-floor", "unbounded")
#: Largest coordinate accepted (m) — anything farther is a tracking fault.
MAX_COORD = 100.0
#: Largest motion time accepted (s): 24 h.
MAX_TIME = 86400.0

_ID_RE = re.compile(r"^[0-9]{8}-[0-9]{6}-[0-9a-f]{8}$")
_NAME_RE = re.compile(r"^[a-z][a-z0-9-]{0,63}$")
_SPEAKER_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


class SessionError(UserError):
    """A session (or an uploaded piece of one) breaks the format."""


def valid_id(sid) -> bool:
    """True for a well-formed take id (the only names ever joined to DIR)."""
    return isinstance(sid, str) and bool(_ID_RE.match(sid))


def loads_strict(text, what: str):
    """``json.loads`` that rejects NaN/Infinity and reports where JSON breaks."""
    def reject(name):
        raise SessionError(f"{what}: non-finite number {name} is not allowed")
    try:
        return json.loads(text, parse_constant=reject)
    except json.JSONDecodeError as e:
        raise SessionError(f"{what}: malformed JSON ({e.msg} at line {e.lineno} "
                           f"column {e.colno})") from None
    except RecursionError:
        raise SessionError(f"{what}: JSON nested too deeply") from None


# ----------------------------------------------------------------------------
# Values
# ----------------------------------------------------------------------------

def _num(x, what: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise SessionError(f"{what} must be a number, got {type(x).__name__}")
    x = float(x)
    if not math.isfinite(x):
        raise SessionError(f"{what} is not finite")
    if not lo <= x <= hi:
        raise SessionError(f"{what} = {x:g} is outside [{lo:g}, {hi:g}]")
    return x


_NUMBER = (int, float)


def _vec(v, n: int, what: str, lo=-MAX_COORD, hi=MAX_COORD) -> list:
    if type(v) is not list or len(v) != n:
        raise SessionError(f"{what} must be a list of {n} numbers")
    for x in v:  # fast path; NaN fails the range test, bools fail the type test
        if type(x) not in _NUMBER or not lo <= x <= hi:
            _num(x, what, lo, hi)
            raise SessionError(f"{what} = {x!r} is outside [{lo:g}, {hi:g}]")
    return v


def _quat(v, what: str) -> list:
    q = _vec(v, 4, what, -1.5, 1.5)
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if abs(norm - 1.0) > 0.05:
        raise SessionError(f"{what} is not a unit quaternion (norm {norm:.3f})")
    return q


def _obj(d, what: str, required: set, optional: set = frozenset()) -> dict:
    if not isinstance(d, dict):
        raise SessionError(f"{what} must be a JSON object")
    missing, extra = required - set(d), set(d) - required - set(optional)
    if missing:
        raise SessionError(f"{what} lacks {', '.join(sorted(missing))}")
    if extra:
        raise SessionError(f"{what} has unknown field(s) {', '.join(sorted(extra))}")
    return d


def _pose(d, what: str) -> dict:
    _obj(d, what, {"p", "q"})
    return {"p": _vec(d["p"], 3, f"{what}.p"), "q": _quat(d["q"], f"{what}.q")}


def _hand(d, what: str) -> dict:
    _obj(d, what, {"p", "q", "r"})
    n = len(HAND_JOINTS)
    for k in ("p", "q", "r"):
        if not isinstance(d[k], list) or len(d[k]) != n:
            raise SessionError(f"{what}.{k} must list the {n} hand joints")
    return {"p": [_vec(p, 3, f"{what}.p[{i}]") for i, p in enumerate(d["p"])],
            "q": [_quat(q, f"{what}.q[{i}]") for i, q in enumerate(d["q"])],
            "r": _vec(d["r"], n, f"{what}.r", 0.0, 0.2)}


def _body(d, n_body: int, what: str) -> dict:
    _obj(d, what, {"p", "q"})
    for k in ("p", "q"):
        if not isinstance(d[k], list) or len(d[k]) != n_body:
            raise SessionError(f"{what}.{k} must list the {n_body} body joints of the meta")
    p, q = [], []
    for i, (pi, qi) in enumerate(zip(d["p"], d["q"])):
        if (pi is None) != (qi is None):
            raise SessionError(f"{what}: joint {i} has a position or a rotation but not both")
        p.append(None if pi is None else _vec(pi, 3, f"{what}.p[{i}]"))
        q.append(None if qi is None else _quat(qi, f"{what}.q[{i}]"))
    return {"p": p, "q": q}


def validate_frame(d, n_body: int, what: str = "frame") -> dict:
    """Check one ``motion.jsonl`` object; returns it normalised (floats)."""
    _obj(d, what, {"t", "head", "hands"}, {"body"})
    out = {"t": _num(d["t"], f"{what}.t", 0.0, MAX_TIME),
           "head": None if d["head"] is None else _pose(d["head"], f"{what}.head")}
    hands = _obj(d["hands"], f"{what}.hands", {"left", "right"})
    out["hands"] = {s: None if hands[s] is None else _hand(hands[s], f"{what}.hands.{s}")
                    for s in ("left", "right")}
    body = d.get("body")
    if body is not None:
        if n_body == 0:
            raise SessionError(f"{what}.body given but the session recorded no body joints")
        out["body"] = _body(body, n_body, f"{what}.body")
    return out


def parse_motion_lines(data: bytes, n_body: int, what: str = "motion") -> tuple[list[dict], bytes]:
    """Validate JSON-lines motion (bytes); returns (frames, canonical bytes).

    Every line must be a valid frame and times must increase strictly.  The
    canonical form is compact JSON, one frame per line, newline-terminated.
    """
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise SessionError(f"{what}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    lines = text.split("\n")
    if lines and lines[-1].strip() == "":
        lines.pop()
    if not lines:
        raise SessionError(f"{what}: no frames")
    frames, prev = [], -math.inf
    for i, line in enumerate(lines, 1):
        where = f"{what}, line {i}"
        f = validate_frame(loads_strict(line, where), n_body, f"{where}: frame")
        if f["t"] <= prev:
            raise SessionError(f"{where}: time {f['t']:.6f} s does not increase "
                               f"(previous {prev:.6f} s)")
        prev = f["t"]
        frames.append(f)
    canon = "".join(json.dumps(f, separators=(",", ":"), allow_nan=False) + "\n" for f in frames)
    return frames, canon.encode()


# ----------------------------------------------------------------------------
# Meta
# ----------------------------------------------------------------------------

def validate_intervals(v, what: str = "excluded") -> list[list[float]]:
    """``[[start_s, end_s], ...]`` with 0 <= start < end -> sorted, merged list."""
    if not isinstance(v, list) or len(v) > 10000:
        raise SessionError(f"{what} must be a list of [start_s, end_s] pairs")
    out = []
    for i, iv in enumerate(v):
        if not isinstance(iv, list) or len(iv) != 2:
            raise SessionError(f"{what}[{i}] must be [start_s, end_s]")
        s, e = _num(iv[0], f"{what}[{i}] start", 0, MAX_TIME), _num(iv[1], f"{what}[{i}] end", 0, MAX_TIME)
        if not s < e:
            raise SessionError(f"{what}[{i}]: start {s:g} s is not before end {e:g} s")
        out.append([s, e])
    merged: list[list[float]] = []
    for s, e in sorted(out):
        if merged and s <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], e)
        else:
            merged.append([s, e])
    return merged


def _names(v, what: str, limit: int) -> list[str]:
    if not isinstance(v, list) or len(v) > limit or not all(isinstance(x, str) and _NAME_RE.match(x) for x in v):
        raise SessionError(f"{what} must be a list of at most {limit} lower-case names")
    if len(set(v)) != len(v):
        raise SessionError(f"{what} has duplicate names")
    return list(v)


def _str(v, what: str, limit: int) -> str:
    if not isinstance(v, str) or len(v) > limit:
        raise SessionError(f"{what} must be a string of at most {limit} characters")
    return v


def validate_client_meta(d) -> dict:
    """Check the JSON the page sends when it creates a take; returns it normalised."""
    _obj(d, "session", {"user_agent", "session_mode", "reference_space", "features_granted",
                        "joints", "audio", "clock"}, {"speaker", "client"})
    if d["session_mode"] not in SESSION_MODES:
        raise SessionError(f"session_mode must be one of {', '.join(SESSION_MODES)}")
    if d["reference_space"] not in REFERENCE_SPACES:
        raise SessionError(f"reference_space must be one of {', '.join(REFERENCE_SPACES)} "
                           "(a viewer-locked space cannot record body motion)")
    joints = _obj(d["joints"], "joints", {"hand", "body"})
    if joints["hand"] != list(HAND_JOINTS):
        raise SessionError("joints.hand must be the 25 XRHand joint names in XRHand order")
    audio = _obj(d["audio"], "audio", {"sample_rate"})
    sr = audio["sample_rate"]
    if isinstance(sr, bool) or not isinstance(sr, int) or not 8000 <= sr <= 192000:
        raise SessionError("audio.sample_rate must be an integer between 8000 and 192000 Hz")
    clock = _obj(d["clock"], "clock", {"epoch_performance_ms", "audio_t0_s", "method"},
                 {"output_latency_s", "base_latency_s"})
    out_clock = {"time_unit": "s",
                 "epoch_performance_ms": _num(clock["epoch_performance_ms"], "clock.epoch_performance_ms", 0),
                 "audio_t0_s": _num(clock["audio_t0_s"], "clock.audio_t0_s", -10, 10),
                 "method": _str(clock["method"], "clock.method", 64)}
    for k in ("output_latency_s", "base_latency_s"):
        if k in clock:
            out_clock[k] = _num(clock[k], f"clock.{k}", 0, 10)
    speaker = d.get("speaker")
    if speaker not in (None, "") and not (isinstance(speaker, str) and _SPEAKER_RE.match(speaker)):
        raise SessionError("speaker must be a short code of letters, digits, '_', '.' or '-'")
    client = d.get("client") or {}
    if not isinstance(client, dict) or len(json.dumps(client)) > 4096:
        raise SessionError("client must be a JSON object of at most 4 KiB")
    return {"speaker": speaker or None,
            "device": {"user_agent": _str(d["user_agent"], "user_agent", 512)},
            "session_mode": d["session_mode"], "reference_space": d["reference_space"],
            "features_granted": _names(d["features_granted"], "features_granted", 32),
            "joints": {"hand": list(HAND_JOINTS), "body": _names(joints["body"], "joints.body", 128)},
            "clock": out_clock, "audio": {"sample_rate": sr}, "client": client}


def validate_meta(d, where: str = META) -> dict:
    """Check a finished session's ``meta.json`` object (raises SessionError)."""
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise SessionError(f"{where}: not a {FORMAT} meta file")
    if d.get("schema_version") != SCHEMA_VERSION:
        raise SessionError(f"{where}: unknown schema_version {d.get('schema_version')!r} "
                           f"(this cospeech reads {SCHEMA_VERSION})")
    try:
        for key in ("id", "session_mode", "reference_space", "features_granted", "joints",
                    "clock", "audio", "motion", "excluded"):
            if key not in d:
                raise SessionError(f"lacks {key!r}")
        if d["joints"].get("hand") != list(HAND_JOINTS):
            raise SessionError("joints.hand is not the XRHand joint list")
        _names(d["joints"].get("body"), "joints.body", 128)
        sr = d["audio"]["sample_rate"]
        if isinstance(sr, bool) or not isinstance(sr, int) or not 8000 <= sr <= 192000:
            raise SessionError("audio.sample_rate must be an integer rate in Hz")
        _num(d["clock"]["audio_t0_s"], "clock.audio_t0_s", -10, 10)
        d["excluded"] = validate_intervals(d["excluded"])
    except SessionError as e:
        raise SessionError(f"{where}: {e}") from None
    except (KeyError, TypeError, AttributeError) as e:
        raise SessionError(f"{where}: malformed meta ({type(e).__name__}: {e})") from None
    return d
