"""Quest take -> 15 Hz unit dirvecs on the 43-joint TED skeleton, with 16 kHz audio.

Steps (:func:`convert_session`):

1. **Resample by timestamp.**  Every stream (head pose, each hand, the body
   joints) is interpolated linearly at ``t0 + k / 15`` s over its tracked
   samples; orientations as axis vectors, re-orthonormalised.  The grid
   covers the time both motion and audio exist.  A grid frame inside a
   tracking gap up to ``max_gap_s`` long is filled (interpolated across);
   one inside a longer gap is flagged (``long_gaps``) and marked invalid.
2. **Body frame.**  The subject's forward is taken from the body-tracked
   shoulders (``left-arm-upper``/``right-arm-upper``) where present, else
   from the head's horizontal forward, and smoothed over ``heading_smooth_s``
   (so turning the head does not turn the body).  WebXR (x right, y up,
   −z forward) maps to the TED frame (x = subject's left, y = down, z =
   backward) with rows ``[left, −up, −forward]``.
3. **Joints.**  Wrist and finger joints come from the hands (TED finger
   joints 1/2/3 = XRHand ``phalanx-proximal/intermediate/distal``; the
   thumb's = ``metacarpal/phalanx-proximal/phalanx-distal``).  Nose, eyes and
   ears come from the head pose (:mod:`.body`).  With body tracking,
   shoulders = ``*-arm-upper``, elbows = ``*-arm-lower``, neck = ``neck``,
   spine = ``spine-middle``; without it (or in a long body-tracking gap) the
   neck, spine and shoulders are estimated from the head pose and a body
   model, the elbows by two-bone IK, and those frames are marked
   ``estimated``.
4. **Checks.**  Mirrored input (left/right swapped or a reflected space) is
   refused: the left hand must be on the subject's left for most of the take
   and body-tracked shoulders must face where the head faces; the result
   must pass :func:`cospeech.skeleton.check_ted_frame`.

Frames inside excluded intervals are invalid; :meth:`Take.segments` gives
the valid runs that become corpus clips (``data prepare quest``) or an
enrollment recording.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import gaussian_filter1d

from .. import FPS, SAMPLE_RATE
from ..audio import resample
from ..errors import UserError
from ..skeleton import JOINT, MEAN_DIR_VEC, N_JOINTS, check_ted_frame, normalize_vectors, positions_to_dirvec
from . import body as bm
from .folder import Session, load_session
from .session import HAND_JOINTS

#: Longest tracking gap filled by interpolation (s); longer ones are flagged.
MAX_GAP_S = 0.4
#: Smoothing (Gaussian sigma, s) of the subject's heading.
HEADING_SMOOTH_S = 2.0
UP = np.array([0.0, 1.0, 0.0])
_HJ = {n: i for i, n in enumerate(HAND_JOINTS)}
#: TED hand joint suffix -> XRHand joint name.
HAND_MAP = {"wrist": "wrist", "thumb1": "thumb-metacarpal", "thumb2": "thumb-phalanx-proximal",
            "thumb3": "thumb-phalanx-distal",
            **{f"{f}{k}": f"{f}-finger-{j}" for f in ("index", "middle", "ring", "pinky")
               for k, j in ((1, "phalanx-proximal"), (2, "phalanx-intermediate"), (3, "phalanx-distal"))}}
BODY_SHOULDERS = ("left-arm-upper", "right-arm-upper")
BODY_ELBOWS = ("left-arm-lower", "right-arm-lower")
SPINE_CANDIDATES = ("spine-middle", "spine-upper", "chest", "spine-lower")


def quat_axes(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) as (x, y, z, w) -> local x, y, z axes (..., 3, 3) stacked on axis -2."""
    x, y, z, w = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    ax = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + z * w), 2 * (x * z - y * w)], -1)
    ay = np.stack([2 * (x * y - z * w), 1 - 2 * (x * x + z * z), 2 * (y * z + x * w)], -1)
    az = np.stack([2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y)], -1)
    return np.stack([ax, ay, az], -2)


def _orthonormal(y: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Right-handed (x, y, z) axes from interpolated y and z axes (K, 3)."""
    z = bm._unit(z)
    y = bm._unit(y - np.sum(y * z, -1, keepdims=True) * z)
    return np.cross(y, z), y, z


def _resample(t, x, ok, tg):
    """Interpolate (T, C) samples valid where ``ok`` at times ``tg``.

    Returns ``(values (K, C), gap (K,))`` where ``gap`` is the length (s) of
    the untracked stretch around each grid time (the distance between the
    tracked samples on either side; inf before the first or after the last).
    """
    tv = t[ok]
    if len(tv) == 0:
        return np.full((len(tg), x.shape[1]), np.nan), np.full(len(tg), np.inf)
    xv = x[ok]
    out = np.stack([np.interp(tg, tv, xv[:, c]) for c in range(x.shape[1])], 1)
    j = np.searchsorted(tv, tg)
    prev = np.where(j > 0, tv[np.maximum(j - 1, 0)], -np.inf)
    nxt = np.where(j < len(tv), tv[np.minimum(j, len(tv) - 1)], np.inf)
    exact = (np.abs(nxt - tg) < 1e-4) | (np.abs(tg - prev) < 1e-4)  # on a sample (0.1 ms slack)
    return out, np.where(exact, 0.0, nxt - prev)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index runs where ``mask`` is True."""
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def _horizontal(v):
    h = v * np.array([1.0, 0.0, 1.0])
    n = np.linalg.norm(h, axis=-1)
    return h / np.maximum(n, 1e-9)[..., None], n


@dataclass
class Take:
    """A converted take.  ``dirvec`` (K, 126) float32 unit vectors (TED frame)
    at 15 Hz; frame k is at take time ``t0 + k / 15`` s.  ``audio16`` is the
    whole take's audio at 16 kHz, sample 0 at take time ``audio_t0``."""

    session_id: str
    meta: dict
    dirvec: np.ndarray
    t0: float
    valid: np.ndarray
    estimated: np.ndarray
    audio16: np.ndarray
    audio_t0: float
    body_tracking: bool
    filled_gaps: list = field(default_factory=list)
    long_gaps: list = field(default_factory=list)

    @property
    def times(self) -> np.ndarray:
        return self.t0 + np.arange(len(self.dirvec)) / FPS

    def segments(self, min_frames: int = 1) -> list[tuple[int, int]]:
        """[start, stop) frame runs that are valid, at least ``min_frames`` long."""
        return [(a, b) for a, b in _runs(self.valid) if b - a >= min_frames]

    def audio_for(self, a: int, b: int) -> np.ndarray:
        """16 kHz audio (float32) aligned with frames [a, b): round((b-a)/15·16000) samples."""
        n = int(round((b - a) / FPS * SAMPLE_RATE))
        s0 = int(round((self.t0 + a / FPS - self.audio_t0) * SAMPLE_RATE))
        out = np.zeros(n, dtype=np.float32)
        lo, hi = max(s0, 0), min(s0 + n, len(self.audio16))
        if hi > lo:
            out[lo - s0:hi - s0] = self.audio16[lo:hi]
        return out

    def clip_meta(self, a: int, b: int) -> dict:
        """JSON-serialisable provenance of frames [a, b) for a corpus clip."""
        t = self.times
        est = self.estimated[a:b]
        inside = lambda g: g["end_s"] > t[a] and g["start_s"] < t[b - 1] + 1 / FPS  # noqa: E731
        m = self.meta
        return {"source": "quest", "session": self.session_id, "speaker": m.get("speaker"),
                "start_s": round(float(t[a]), 4), "end_s": round(float(t[b - 1] + 1 / FPS), 4),
                "body_tracking": self.body_tracking,
                "estimated_joints": list(bm.ESTIMATED) if est.any() else [],
                "estimated_fraction": round(float(est.mean()), 4),
                "synthesised_joints": list(bm.SYNTHESISED),
                "filled_gaps": [g for g in self.filled_gaps if inside(g)],
                "long_gaps_in_take": len(self.long_gaps), "excluded": m.get("excluded", []),
                "session_mode": m.get("session_mode"), "reference_space": m.get("reference_space")}


def convert_session(session, *, max_gap_s: float = MAX_GAP_S,
                    heading_smooth_s: float = HEADING_SMOOTH_S) -> Take:
    """Convert a session folder (or a loaded :class:`Session`) to a :class:`Take`."""
    s = session if isinstance(session, Session) else load_session(session)
    where = f"session {s.path}"
    audio, sr = s.audio()
    if len(audio) == 0:
        raise UserError(f"{where}: the take has no audio")
    a_t0 = float(s.meta["clock"]["audio_t0_s"])
    a_end = a_t0 + len(audio) / sr
    t_lo, t_hi = max(s.t[0], a_t0), min(s.t[-1], a_end)
    if t_hi - t_lo < 1.0 / FPS:
        raise UserError(f"{where}: motion ({s.t[0]:.2f}-{s.t[-1]:.2f} s) and audio "
                        f"({a_t0:.2f}-{a_end:.2f} s) do not overlap by one 15 Hz frame")
    tg = t_lo + np.arange(int(np.floor((t_hi - t_lo) * FPS + 1e-3)) + 1) / FPS  # 67 µs slack
    st = _streams(s, tg, max_gap_s)
    if not st["head_ok"].any():
        raise UserError(f"{where}: the head pose was never tracked")
    left, up, fwd = _heading(st, heading_smooth_s)
    P, est = _joints(st, left, up, fwd)
    K = len(tg)
    rot = np.stack([left, -up, -fwd], 1)  # rows: TED axes in reference-space coordinates
    P_ted = np.einsum("kij,knj->kni", rot, P - P[:, JOINT["neck"], None])
    with np.errstate(invalid="ignore"):
        dirvec = positions_to_dirvec(P_ted).reshape(K, -1, 3)
    never = ~np.all(np.isfinite(dirvec), axis=-1)  # a stream never tracked: TED mean bones
    dirvec[never] = MEAN_DIR_VEC.reshape(-1, 3)[np.nonzero(never)[1]]
    dirvec = normalize_vectors(dirvec.reshape(K, -1))

    valid = st["head_ok"] & st["hand_ok"][0] & st["hand_ok"][1] & ~never.any(axis=1)
    for s_, e_ in s.excluded:
        valid &= ~((tg >= s_) & (tg < e_))
    filled, long_gaps = [], []
    for stream, gap in (("head", st["head_gap"]), ("left", st["hand_gap"][0]),
                        ("right", st["hand_gap"][1]), ("body", st["body_gap"] if st["has_body"] else None)):
        if gap is None:
            continue
        for a, b in _runs(gap > 3.0 / FPS):
            g = {"stream": stream, "start_s": round(float(tg[a]), 4),
                 "end_s": round(float(tg[b - 1] + 1 / FPS), 4)}
            (long_gaps if np.any(gap[a:b] > max_gap_s) else filled).append(g)
    _check_mirroring(where, left, st["hands"][0][0][:, 0], st["hands"][1][0][:, 0], valid,
                     st["f_body"], st["f_head"], st["body_ok"])
    if valid.sum() >= 2:
        try:
            check_ted_frame(dirvec[valid])
        except UserError as e:
            raise UserError(f"{where}: {e}") from None
    audio16 = resample(audio, sr, SAMPLE_RATE)
    return Take(s.meta["id"], s.meta, dirvec, float(tg[0]), valid, est & valid, audio16, a_t0,
                st["has_body"] and bool(st["body_ok"].any()), filled, long_gaps)


def _streams(s: Session, tg: np.ndarray, max_gap_s: float) -> dict:
    """Every stream resampled at ``tg``, with its gap lengths and tracked masks."""
    K = len(tg)
    out = {}
    ok = np.isfinite(s.head_p[:, 0])
    hax = quat_axes(np.where(ok[:, None], s.head_q, [0, 0, 0, 1.0]))
    hx, out["head_gap"] = _resample(s.t, np.concatenate([s.head_p, hax[:, 1], hax[:, 2]], 1), ok, tg)
    out["head_p"] = hx[:, :3]
    out["head_axes"] = _orthonormal(hx[:, 3:6], hx[:, 6:9])  # right, up, back
    out["head_ok"] = out["head_gap"] <= max_gap_s
    out["hands"], out["hand_gap"] = [], []
    for side in range(2):
        ok = np.isfinite(s.hand_p[side, :, 0, 0])
        wax = quat_axes(np.where(ok[:, None], s.hand_q[side, :, _HJ["wrist"]], [0, 0, 0, 1.0]))
        x, gap = _resample(s.t, np.concatenate([s.hand_p[side].reshape(len(s.t), -1), wax[:, 2]], 1), ok, tg)
        out["hands"].append((x[:, :-3].reshape(K, len(HAND_JOINTS), 3), bm._unit(x[:, -3:])))
        out["hand_gap"].append(gap)
    out["hand_ok"] = [g <= max_gap_s for g in out["hand_gap"]]
    names, need = s.body_names, list(BODY_SHOULDERS + BODY_ELBOWS)
    out["spine_name"] = next((n for n in SPINE_CANDIDATES if n in names), None)
    extra = [n for n in ("neck", out["spine_name"]) if n in names]
    out["has_body"] = all(n in names for n in need)
    out["body"], out["body_ok"], out["body_gap"] = {}, np.zeros(K, bool), np.full(K, np.inf)
    if out["has_body"]:
        idx = [names.index(n) for n in need + extra]
        bp = s.body_p[:, idx]
        x, out["body_gap"] = _resample(s.t, bp.reshape(len(s.t), -1), np.all(np.isfinite(bp[..., 0]), 1), tg)
        out["body"] = dict(zip(need + extra, np.moveaxis(x.reshape(K, len(idx), 3), 1, 0)))
        out["body_ok"] = out["body_gap"] <= max_gap_s
    return out


def _heading(st: dict, smooth_s: float):
    """Per-frame torso axes (left, up, forward), each (K, 3), in reference-space coordinates."""
    f_head, n_head = _horizontal(-st["head_axes"][2])
    w = (st["head_ok"] & (n_head > 0.2)).astype(float)
    f = f_head * w[:, None]
    st["f_head"], st["f_body"] = f_head, None
    if st["has_body"]:
        lb, _ = _horizontal(st["body"]["left-arm-upper"] - st["body"]["right-arm-upper"])
        st["f_body"] = np.cross(lb, UP)
        f = np.where(st["body_ok"][:, None], st["f_body"], f)
        w = np.where(st["body_ok"], 1.0, w)
    sigma = max(smooth_s * FPS, 1e-3)
    num = gaussian_filter1d(f, sigma, axis=0, mode="nearest")
    den = gaussian_filter1d(w, sigma, mode="nearest")
    fwd, _ = _horizontal(num / np.maximum(den, 1e-9)[:, None])
    return np.cross(UP, fwd), np.broadcast_to(UP, fwd.shape), fwd


def _joints(st: dict, left, up, fwd):
    """43 joint positions (K, 43, 3) in reference-space metres, and the estimated-frame mask."""
    K = len(left)
    P = np.zeros((K, N_JOINTS, 3))
    head_p, (right, h_up, back) = st["head_p"], st["head_axes"]
    for name, p in bm.face_joints(head_p, right, h_up, back).items():
        P[:, JOINT[name]] = p
    for side, (hp, _) in zip(("left", "right"), st["hands"]):
        for ted, xr in HAND_MAP.items():
            P[:, JOINT[f"{side}_{ted}"]] = hp[:, _HJ[xr]]
    body, ok = st["body"], st["body_ok"][:, None]
    neck = bm.neck_from_head(head_p, right, h_up, back, left, up, fwd)
    if "neck" in body:
        neck = np.where(ok, body["neck"], neck)
    torso = bm.torso_from_neck(neck, left, up, fwd)
    if st["spine_name"] in body:
        torso["spine"] = np.where(ok, body[st["spine_name"]], torso["spine"])
    P[:, JOINT["neck"]], P[:, JOINT["spine"]] = neck, torso["spine"]
    est = ~st["body_ok"]
    for k, side in enumerate(("left", "right")):
        sh = torso[f"{side}_shoulder"]
        if body:
            sh = np.where(ok, body[BODY_SHOULDERS[k]], sh)
        wrist, hint = st["hands"][k][0][:, 0], st["hands"][k][1]
        upper, fore = bm.arm_lengths(sh, wrist, st["hand_ok"][k] & est)
        elbow = bm.two_bone_ik(sh, wrist, upper, fore, forearm_hint=hint,
                               pole=bm.elbow_pole(side, left, up, fwd))
        if body:
            elbow = np.where(ok, body[BODY_ELBOWS[k]], elbow)
        P[:, JOINT[f"{side}_shoulder"]], P[:, JOINT[f"{side}_elbow"]] = sh, elbow
    return P, est


def _check_mirroring(where, left, lw, rw, valid, f_body, f_head, body_ok) -> None:
    """Refuse left/right-swapped or reflected takes (see the module docstring)."""
    if valid.sum() >= FPS:
        lateral = np.sum((lw - rw) * left, -1)[valid]
        if np.median(lateral) < -0.02:
            raise UserError(f"{where}: the left hand is on the subject's right for most of the "
                            "take — mirrored input (left/right swapped or a reflected space)")
    if f_body is not None and body_ok.sum() >= FPS:
        if np.mean(np.sum(f_body * f_head, -1)[body_ok]) < 0:
            raise UserError(f"{where}: the body-tracked shoulders face away from the head — "
                            "mirrored input (left/right body joints swapped)")


def take_clips(take: Take, min_frames: int = 34):
    """Yield ``(dirvec, audio16, meta)`` for every valid segment of ``take``."""
    for a, b in take.segments(min_frames):
        yield take.dirvec[a:b], take.audio_for(a, b), take.clip_meta(a, b)
