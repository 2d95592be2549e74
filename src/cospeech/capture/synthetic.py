"""Synthetic Quest takes from known 43-joint motion (for tests and demos).

:func:`xr_frames` turns TED-frame joint positions into what the capture page
would record — head (viewer) pose, 25 joints per hand with orientations and
radii, and Meta body-tracking joints — in a WebXR reference space where the
subject stands at ``origin`` facing ``heading_deg`` (0 = −z, positive turns
left, counter-clockwise seen from above).  :func:`write_synthetic_session`
stores such frames as a finished session folder.  Converting it back
(:mod:`.convert`) must recover the arm and finger directions.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..skeleton import JOINT
from .folder import new_id, utc_now, write_session
from .session import BODY_JOINTS, HAND_JOINTS, parse_motion_lines

_FINGERS = ("index", "middle", "ring", "pinky")


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) (columns = local axes) -> quaternions (..., 4) (x, y, z, w)."""
    R = np.asarray(R, dtype=np.float64)
    m = R.reshape(-1, 3, 3)
    tr = np.trace(m, axis1=1, axis2=2)
    # Shepperd's method: pick the largest of 4w², 4x², 4y², 4z² for stability.
    cand = np.stack([1 + tr, 1 + 2 * m[:, 0, 0] - tr, 1 + 2 * m[:, 1, 1] - tr, 1 + 2 * m[:, 2, 2] - tr], 1)
    k = np.argmax(cand, 1)
    s = 2 * np.sqrt(np.maximum(cand[np.arange(len(m)), k], 1e-12))
    q = np.empty((len(m), 4))
    d = {"zy": m[:, 2, 1] - m[:, 1, 2], "xz": m[:, 0, 2] - m[:, 2, 0], "yx": m[:, 1, 0] - m[:, 0, 1],
         "xy": m[:, 0, 1] + m[:, 1, 0], "xz+": m[:, 0, 2] + m[:, 2, 0], "yz": m[:, 1, 2] + m[:, 2, 1]}
    rows = {0: (d["zy"], d["xz"], d["yx"], s * s / 4),
            1: (s * s / 4, d["xy"], d["xz+"], d["zy"]),
            2: (d["xy"], s * s / 4, d["yz"], d["xz"]),
            3: (d["xz+"], d["yz"], s * s / 4, d["yx"])}
    for case, (x, y, z, w) in rows.items():
        sel = k == case
        q[sel] = np.stack([x[sel], y[sel], z[sel], w[sel]], 1) / s[sel, None]
    q *= np.where(q[:, 3:] < 0, -1.0, 1.0)
    return (q / np.linalg.norm(q, axis=1, keepdims=True)).reshape(R.shape[:-2] + (4,))


def _frame(y, z):
    """Axes matrices (K, 3, 3), columns x, y, z, from approximate y and exact z."""
    z = _unit(z)
    y = _unit(y - np.sum(y * z, -1, keepdims=True) * z)
    return np.stack([np.cross(y, z), y, z], -1)


def _to_xr(P, heading_deg, origin, scale):
    """TED-frame positions (..., 3) -> reference-space metres."""
    xr = np.stack([-P[..., 0], -P[..., 1], P[..., 2]], -1) * scale
    a = np.radians(heading_deg)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    return xr @ rot.T + np.asarray(origin, dtype=np.float64)


def _hand(P, side):
    """(K, 25, 3) XRHand joint positions and (K, 25, 4) orientations of one side."""
    j = lambda n: P[:, JOINT[f"{side}_{n}"]]  # noqa: E731
    w = j("wrist")
    pos = {"wrist": w, "thumb-metacarpal": j("thumb1"), "thumb-phalanx-proximal": j("thumb2"),
           "thumb-phalanx-distal": j("thumb3"), "thumb-tip": j("thumb3") + 0.7 * (j("thumb3") - j("thumb2"))}
    for f in _FINGERS:
        pos[f"{f}-finger-metacarpal"] = w + 0.25 * (j(f"{f}1") - w)
        pos[f"{f}-finger-phalanx-proximal"] = j(f"{f}1")
        pos[f"{f}-finger-phalanx-intermediate"] = j(f"{f}2")
        pos[f"{f}-finger-phalanx-distal"] = j(f"{f}3")
        pos[f"{f}-finger-tip"] = j(f"{f}3") + 0.8 * (j(f"{f}3") - j(f"{f}2"))
    sign = 1.0 if side == "left" else -1.0
    dorsal = sign * np.cross(j("index1") - w, j("pinky1") - w)
    axes = {"wrist": _frame(dorsal, w - j("middle1"))}
    nxt = {}
    for chain in [["thumb-metacarpal", "thumb-phalanx-proximal", "thumb-phalanx-distal", "thumb-tip"]] + [
            [f"{f}-finger-{k}" for k in ("metacarpal", "phalanx-proximal", "phalanx-intermediate",
                                         "phalanx-distal", "tip")] for f in _FINGERS]:
        for a, b in zip(chain, chain[1:] + [None]):
            nxt[a] = b or chain[-2]
    for name in HAND_JOINTS[1:]:
        d = pos[nxt[name]] - pos[name]
        axes[name] = _frame(dorsal, -d if nxt[name] != name and not name.endswith("tip") else d)
    p = np.stack([pos[n] for n in HAND_JOINTS], 1)
    q = matrix_to_quat(np.stack([axes[n] for n in HAND_JOINTS], 1))
    return p, q


def _body(P, fwd):
    """(K, 19, 3) body joint positions in :data:`BODY_JOINTS` order."""
    j = lambda n: P[:, JOINT[n]]  # noqa: E731
    spine, neck = j("spine"), j("neck")
    down = _unit(spine - neck)
    pos = {"hips": spine + 0.25 * down, "spine-lower": spine + 0.12 * down, "spine-middle": spine,
           "spine-upper": (spine + neck) / 2, "chest": 0.25 * spine + 0.75 * neck, "neck": neck,
           "head": 0.3 * neck + 0.7 * (j("left_eye") + j("right_eye")) / 2}
    for s in ("left", "right"):
        sh, el, wr = j(f"{s}_shoulder"), j(f"{s}_elbow"), j(f"{s}_wrist")
        pos.update({f"{s}-shoulder": 0.75 * neck + 0.25 * sh, f"{s}-scapula": 0.5 * (neck + sh) - 0.05 * fwd,
                    f"{s}-arm-upper": sh, f"{s}-arm-lower": el,
                    f"{s}-hand-wrist-twist": 0.1 * el + 0.9 * wr, f"{s}-hand-wrist": wr})
    return np.stack([pos[n] for n in BODY_JOINTS], 1)


def xr_frames(positions, fps: float = 15.0, *, rate: float = 72.0, heading_deg: float = 30.0,
              origin=(0.3, 1.15, -0.4), scale: float = 0.85, body: bool = True, drop=(),
              mirror: bool = False, swap_sides: bool = False, t_offset: float = 0.0) -> list[dict]:
    """Session frames (``motion.jsonl`` objects) from TED positions (K, 43, 3) at ``fps``.

    ``rate``: XR frame rate (Hz); ``scale``: TED skeleton units -> metres;
    ``drop``: ``[(start_s, end_s, stream)]`` with stream "head", "left",
    "right" or "body" to simulate tracking loss; ``mirror`` reflects the
    space (x -> −x); ``swap_sides`` swaps the left/right labels of hands and
    body joints; ``t_offset`` shifts every time (s).
    """
    P = np.asarray(positions, dtype=np.float64)
    end = (len(P) - 1) / fps
    t = np.arange(int(np.floor(end * rate + 1e-9)) + 1) / rate
    if t[-1] < end - 1e-9:  # end exactly on the last known frame
        t = np.append(t, end)
    n = len(t)
    pos = np.clip(t * fps, 0, len(P) - 1)
    i0 = np.floor(pos).astype(int)
    i1 = np.minimum(i0 + 1, len(P) - 1)
    w = (pos - i0)[:, None, None]
    X = _to_xr((1 - w) * P[i0] + w * P[i1], heading_deg, origin, scale)
    a = np.radians(heading_deg)
    fwd = np.broadcast_to([-np.sin(a), 0.0, -np.cos(a)], (n, 3))
    le, re_, nose = X[:, JOINT["left_eye"]], X[:, JOINT["right_eye"]], X[:, JOINT["nose"]]
    hp = (le + re_) / 2
    right = _unit(re_ - le)
    v = nose - hp
    v = _unit(v - np.sum(v * right, -1, keepdims=True) * right)
    ca, cb = np.array([0.04, 0.035]) / np.hypot(0.04, 0.035)
    c = np.cross(right, v)
    head_q = matrix_to_quat(_frame(-ca * v + cb * c, -cb * v - ca * c))
    hands = {s: _hand(X, s) for s in ("left", "right")}
    bp = _body(X, fwd) if body else None
    if mirror:
        M = np.diag([-1.0, 1.0, 1.0])
        hp = hp @ M
        flip = np.array([1.0, -1.0, -1.0, 1.0])
        head_q = head_q * flip
        hands = {s: (p @ M, q * flip) for s, (p, q) in hands.items()}
        bp = None if bp is None else bp @ M
    if swap_sides:
        hands = {"left": hands["right"], "right": hands["left"]}
        if bp is not None:
            perm = [BODY_JOINTS.index(nm.replace("left", "@").replace("right", "left").replace("@", "right"))
                    for nm in BODY_JOINTS]
            bp = bp[:, perm]
    body_q = matrix_to_quat(_frame(np.broadcast_to([0.0, 1.0, 0.0], (n, 3)), -fwd))
    r = np.array([0.02] + [0.012] * 24)
    frames = []
    for k in range(n):
        tk = float(t[k] + t_offset)
        gone = {s for a0, a1, s in drop if a0 <= tk - t_offset < a1}
        fr = {"t": round(tk, 6),
              "head": None if "head" in gone else {"p": hp[k].round(5).tolist(), "q": head_q[k].round(6).tolist()},
              "hands": {s: None if s in gone else {"p": hands[s][0][k].round(5).tolist(),
                                                   "q": hands[s][1][k].round(6).tolist(),
                                                   "r": r.tolist()} for s in ("left", "right")}}
        if bp is not None:
            fr["body"] = None if "body" in gone else {"p": bp[k].round(5).tolist(),
                                                      "q": [body_q[k].round(6).tolist()] * len(BODY_JOINTS)}
        frames.append(fr)
    return frames


def client_meta(*, body: bool = True, sample_rate: int = 48000, audio_t0_s: float = 0.0,
                speaker: str | None = "synthetic") -> dict:
    """The meta a page would send for a synthetic take (see :func:`.session.validate_client_meta`)."""
    feats = ["hand-tracking", "local-floor"] + (["body-tracking"] if body else [])
    return {"user_agent": "cospeech-synthetic/1", "session_mode": "immersive-ar",
            "reference_space": "local-floor", "features_granted": feats,
            "joints": {"hand": list(HAND_JOINTS), "body": list(BODY_JOINTS) if body else []},
            "audio": {"sample_rate": sample_rate},
            "clock": {"epoch_performance_ms": 1000.0, "audio_t0_s": audio_t0_s, "method": "synthetic"},
            "speaker": speaker, "client": {"page": "synthetic"}}


def write_synthetic_session(root, frames: list[dict], audio: np.ndarray, *, sample_rate: int = 48000,
                            body: bool = True, audio_t0_s: float = 0.0, excluded=(),
                            speaker: str | None = "synthetic") -> Path:
    """Write frames + float audio (N,) as a finished session ``root/<id>``; returns the folder."""
    from .session import validate_client_meta
    n_body = len(BODY_JOINTS) if body else 0
    _, motion = parse_motion_lines("\n".join(json.dumps(f) for f in frames).encode(), n_body)
    pcm = (np.clip(np.asarray(audio, dtype=np.float64), -1, 1) * 32767).round().astype("<i2").tobytes()
    sid = new_id()
    meta = {"id": sid, "created_utc": utc_now(), "finished_utc": utc_now(),
            **validate_client_meta(client_meta(body=body, sample_rate=sample_rate,
                                               audio_t0_s=audio_t0_s, speaker=speaker)),
            "excluded": [list(map(float, e)) for e in excluded], "recovered": False}
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    write_session(root / sid, meta, [motion], [pcm])
    return root / sid
