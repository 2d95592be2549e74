"""Analytic retargeting of human arm directions to NAO's 8 arm joints (paper §IV-D).

Input: unit TED-frame dirvecs (T, 126) at 15 Hz (x = subject's left, y =
down, z = backward).  Output: L/R ShoulderPitch, ShoulderRoll, ElbowYaw,
ElbowRoll in radians (order :data:`cospeech.io.NAO_ARM_JOINTS`), one row per
frame.

Frames
------
NAO's torso frame is x forward, y left, z up, so a TED vector maps as
``(x, y, z)_NAO = (−z, x, −y)_TED`` (:data:`TED_TO_NAO`).  The input frame
is not assumed: :func:`torso_rotation` runs the skeleton's handedness check
(:func:`cospeech.skeleton.body_frame`, with the criteria of
:func:`cospeech.skeleton.check_ted_frame`) on the clip and refuses mirrored
or mis-oriented motion with a :class:`~cospeech.errors.UserError`.  With
``frame="body"`` the clip's own measured body axes (shoulders, spine→neck,
nose) serve as the torso frame instead of the nominal TED axes.

Closed form (derived from the URDF chain, see :mod:`.nao.model`)
-----------------------------------------------------------------
With R_b = Ry(pitch)·Rz(roll) (torso ← bicep) and R_f = R_b·Rx(yaw)·Rz(elbow)
(torso ← forearm), the URDF gives

* upper-arm direction ``u`` = R_b·x̂ = (cos roll·cos pitch, sin roll,
  −cos roll·sin pitch): the bicep's long axis, which is the ElbowYaw axis;
* forearm direction ``f`` = R_f·x̂: the elbow→wrist line (the wrist lies on
  the forearm's x axis), which is the WristYaw axis.

Hence ``pitch = atan2(−u_z, u_x)``, ``roll = atan2(u_y, hypot(u_x, u_z))``
(= asin(u_y); cos roll > 0 within the roll limits), and with
``f′ = Rz(−roll)·Ry(−pitch)·f = (cos e, sin e·cos y, sin e·sin y)``:
left arm (ElbowRoll ≤ 0) ``ElbowRoll = −atan2(|f′_yz|, f′_x)``,
``ElbowYaw = atan2(−f′_z, −f′_y)``; right arm (ElbowRoll ≥ 0) ``ElbowRoll =
+atan2(|f′_yz|, f′_x)``, ``ElbowYaw = atan2(f′_z, f′_y)`` — the form quoted in
the issue, checked against URDF forward kinematics in
``tests/test_robot_urdf.py`` (acos/asin are replaced by atan2 for accuracy
near 0° and 180°).

The human's shoulder→elbow direction is matched to the bicep *axis*, not
to the line between NAO's shoulder and elbow joint centres: the elbow
joint sits 15 mm sideways of that axis (ElbowOffsetY), so the centre line is
8.13° off it, and matching it would turn a straight human arm into an
elbow bent 8° *outwards* — unreachable with NAO's one-sided ElbowRoll, so
ElbowYaw would flip to ±180°.  Matched to the axis, straight maps to
straight.  :meth:`.NaoArmModel.arm_directions` returns exactly these axes.

Singular poses
--------------
* Straight (or fully folded) elbow: sin e → 0 and ElbowYaw is undefined.
* Upper arm along the shoulder axis (±y, pointing sideways): cos roll → 0
  and ShoulderPitch is undefined (only reachable beyond the roll limits).
  Straight up or down is *not* singular for NAO: pitch = ∓90°.

There the angle is blended towards its previous value,
``a_t = a_{t−1} + w_t · wrap(raw_t − a_{t−1})`` with ``w_t = min(1, s_t/s₀)²``,
s_t = sin of the elbow angle (resp. cos roll) and s₀ = sin 15° (resp.
sin 10°): exact (``w = 1``) for well-defined poses, holding as the angle
loses meaning, and never jumping.  The forearm direction is still
reproduced exactly in a held pose, because the elbow is computed in the
bicep frame of the *held* pitch.  Without history (first frame of a clip
and no ``prev``) the hold starts from the best-defined frame of the clip,
or from NAO's Stand posture if no frame defines the angle.

Filtering (:func:`retarget`)
----------------------------
1. clamp to the joint limits (pitch and yaw clamp *with hysteresis*: an
   unreachable angle behind the back stays on the limit it came from
   instead of flipping between −119.5° and +119.5°);
2. Savitzky–Golay, order 2, window 5 (1/3 s), per joint, ``mode="interp"``:
   the ends are the values of a quadratic fitted to the first/last 5
   frames, so a ramp that reaches the end of a window stays a ramp
   ("mirror"/"nearest" force a zero slope at the ends and flatten motion
   at every window boundary; "constant"/"wrap" invent data);
3. clamp again (the filter may overshoot a limit by a little);
4. velocity limit: each step is clipped to ``margin × URDF velocity / fps``
   (rad per frame), ``margin = 0.7`` (:data:`VELOCITY_MARGIN`).  The URDF
   velocities (8.27 rad/s for pitch/yaw, 7.19 rad/s for the roll joints)
   are no-load motor speeds; under the arm's own load the speed–torque
   curve gives less, ALMotion's keyframe interpolation between the 15 Hz
   samples may exceed the straight-line speed, and a command that asks for
   the maximum leaves no headroom to catch up after a delay.  70 % (5.8 and
   5.0 rad/s, i.e. 22° and 19° per frame) keeps that headroom and still
   lets smooth gestures through: on the tests' synthetic motion near the
   mean pose it changes ~3 % of frames, mostly ElbowYaw close to a straight
   elbow, plus glitches and flips at unreachable poses.  The limiter
   delays rather than drops motion (it slews towards the target).

Every step is vectorised over frames except the two recurrences (singular
blending and the velocity limiter), which loop only over the frames that
need them.  Output is always finite and inside the limits.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from .. import FPS
from .. import skeleton as sk
from ..errors import UserError
from ..io import NAO_ARM_JOINTS, Trajectory
from .nao.model import NAO, WRAPPED_JOINTS, NaoArmModel

#: Maps a TED-frame vector to NAO's torso frame: ``v_nao = TED_TO_NAO @ v_ted``.
TED_TO_NAO: np.ndarray = np.array([[0.0, 0.0, -1.0],
                                   [1.0, 0.0, 0.0],
                                   [0.0, -1.0, 0.0]])

#: Fraction of the URDF (no-load) joint speeds that commands may use.
VELOCITY_MARGIN: float = 0.7
#: Savitzky–Golay filter: polynomial order, window (frames) and edge mode.
SG_ORDER, SG_WINDOW, SG_MODE = 2, 5, "interp"
#: Singular-pose thresholds: below this sine of the elbow angle ElbowYaw is
#: blended towards its previous value (15°); below this cosine between the
#: upper arm and the shoulder axis, ShoulderPitch is (10°).
SINGULAR_ELBOW_SIN: float = math.sin(math.radians(15.0))
SINGULAR_SHOULDER_SIN: float = math.sin(math.radians(10.0))

#: Dirvec bones used: [left upper arm, left forearm, right upper arm, right forearm].
ARM_BONES: tuple[int, ...] = sk.ARM_BONES
#: Dirvec bones that fix the body frame: spine→neck, neck→shoulders, neck→nose.
FRAME_BONES: tuple[int, ...] = (sk.BONE["spine", "neck"], sk.BONE["neck", "left_shoulder"],
                                sk.BONE["neck", "right_shoulder"], sk.BONE["neck", "nose"])
_BONES = np.array(ARM_BONES + FRAME_BONES)
#: the 126-float columns of those bones, in order (one take instead of reshape + gather)
_COLUMNS = (3 * _BONES[:, None] + np.arange(3)).reshape(-1)
_MEAN = sk.MEAN_DIR_VEC.reshape(sk.N_BONES, 3).astype(np.float64)
_MEAN_UNIT = _MEAN / np.linalg.norm(_MEAN, axis=-1, keepdims=True)
_TWO_PI = 2.0 * math.pi
_FRAME_LENGTHS = sk.LENGTHS[list(FRAME_BONES)]
#: The subject's left, up and forward in the TED frame.
_TED_AXES = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
_SIDE = np.array([-1.0, 1.0])


def _wrap(a):
    """Angles (rad) wrapped to [−π, π)."""
    return (np.asarray(a) + math.pi) % _TWO_PI - math.pi


# ----------------------------------------------------------------------------
# Input: sanitising and the frame
# ----------------------------------------------------------------------------

def _as_frames(dirvec) -> np.ndarray:
    a = np.asarray(dirvec)
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[1] != sk.DIM:
        raise UserError(f"dirvec must be (T, {sk.DIM}), got shape {np.shape(dirvec)}")
    if len(a) == 0:
        raise UserError("dirvec has no frames")
    if a.dtype.kind not in "fiu":
        raise UserError(f"dirvec must be numeric, got {a.dtype}")
    return a


def _used_bones(dirvec) -> np.ndarray:
    """The bones this module needs, (T, 8, 3) unit float64, gaps filled.

    A bone vector that is invalid in some frame (non-finite, norm ≤ 1e-6,
    or too large to square, ≳ 1e154) is taken from the nearest earlier
    frame where it was valid, else the nearest later one, else the TED mean
    pose; then everything is renormalised.
    """
    a = _as_frames(dirvec)
    v = a.take(_COLUMNS, axis=1).astype(np.float64, copy=False).reshape(len(a), len(_BONES), 3)
    with np.errstate(invalid="ignore", over="ignore"):
        n = np.sqrt((v * v).sum(axis=-1))
    valid = np.isfinite(n) & (n > 1e-6)
    if valid.all():
        return v / n[..., None]
    T = len(v)
    t = np.arange(T)[:, None]
    last = np.maximum.accumulate(np.where(valid, t, -1), axis=0)
    nxt = np.minimum.accumulate(np.where(valid, t, T)[::-1], axis=0)[::-1]
    src = np.where(last >= 0, last, np.where(nxt < T, nxt, -1))
    bone = np.broadcast_to(np.arange(len(_BONES)), src.shape)
    filled = v[np.maximum(src, 0), bone]
    filled = np.where((src >= 0)[..., None], filled, _MEAN_UNIT[_BONES][None])
    nf = np.where(src >= 0, n[np.maximum(src, 0), bone], 1.0)
    return filled / nf[..., None]


def torso_rotation(bones: np.ndarray, frame: str = "ted", *, check: bool = True,
                   tol_deg: float = 35.0) -> np.ndarray:
    """3×3 matrix taking the data's vectors to NAO's torso frame (x fwd, y left, z up).

    ``bones`` is the (T, 8, 3) output of :func:`_used_bones`.  The clip's
    mean spine, neck, shoulder and nose positions (skeleton bone lengths)
    go through the skeleton's handedness check
    :func:`cospeech.skeleton.body_frame` and the same test as
    :func:`cospeech.skeleton.check_ted_frame` (which would rebuild all 43
    joints and costs ~10× more): :class:`UserError` for mirrored data
    (left-handed coordinates or swapped left/right) and for data whose
    left/up/forward axes are more than ``tol_deg`` off the TED frame.
    ``frame="ted"`` then returns the exact :data:`TED_TO_NAO`;
    ``frame="body"`` the measured body axes (rows: forward, left, up), i.e.
    arm directions relative to the subject's own clip-averaged torso.

    ``check=False`` skips the test for motion whose frame is already known
    (e.g. windows of an utterance checked as a whole, or model output):
    the handedness cue is the nose, and a short window of noisy motion can
    fail it.  With ``frame="body"``, mirrored data always raise.
    """
    if frame not in ("ted", "body"):
        raise UserError(f"frame must be 'ted' or 'body', got {frame!r}")
    if not check and frame == "ted":
        return TED_TO_NAO
    v = bones[:, len(ARM_BONES):].mean(axis=0)  # spine→neck, neck→L/R shoulder, neck→nose
    v = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12) * _FRAME_LENGTHS[:, None]
    neck = v[0]
    body = sk.body_frame(left_shoulder=neck + v[1], right_shoulder=neck + v[2], neck=neck,
                         spine=np.zeros(3), nose=neck + v[3])
    if not body.right_handed:
        raise UserError("motion is mirrored (left-handed coordinates or swapped left/right)")
    got = np.stack([body.left, body.up, body.forward])
    cos = (got * _TED_AXES).sum(axis=1)
    if check and cos.min() < math.cos(math.radians(tol_deg)):
        ang = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        i = int(np.argmax(ang))
        name = ("left", "up", "forward")[i]
        raise UserError(f"motion is not in the TED frame: subject's {name} is "
                        f"{np.round(got[i], 2).tolist()}, expected {_TED_AXES[i].tolist()} "
                        f"({ang[i]:.0f}° off)")
    if frame == "ted":
        return TED_TO_NAO
    return np.stack([body.forward, body.left, body.up])


# ----------------------------------------------------------------------------
# Closed form
# ----------------------------------------------------------------------------

def _hold_blend(raw: np.ndarray, w: np.ndarray, prev, default: np.ndarray) -> np.ndarray:
    """``a_t = wrap(a_{t−1} + w_t·wrap(raw_t − a_{t−1}))``, angles in rad.

    ``raw`` and ``w`` are (T, K) (weights in [0, 1]).  ``a_{−1}`` is
    ``prev`` (K,) when given, else the angle of the best-defined frame
    (largest ``w``), else ``default``.  Frames with ``w = 1`` are exact and
    restart the recurrence, so the Python loop only visits frames where
    some ``w < 1``.
    """
    sing = w < 1.0
    rows = np.flatnonzero(sing.any(axis=1))
    if len(rows) == 0:
        return raw
    if prev is None:
        best = np.argmax(w, axis=0)
        k = np.arange(raw.shape[1])
        init = np.where(w[best, k] > 0, raw[best, k], default).tolist()
    else:
        init = [float(x) for x in prev]
    outl = raw.tolist()
    wl, singl = w.tolist(), sing.tolist()
    pi, two_pi = math.pi, _TWO_PI
    for t in rows.tolist():
        prev_row = outl[t - 1] if t > 0 else init
        row, wt, st = outl[t], wl[t], singl[t]
        for k in range(len(row)):
            if st[k]:
                p = prev_row[k]
                d = (row[k] - p + pi) % two_pi - pi
                row[k] = (p + wt[k] * d + pi) % two_pi - pi
    return np.asarray(outl)


def angles_from_directions(upper, fore, *, prev=None, model: NaoArmModel = NAO) -> np.ndarray:
    """Joint angles from arm directions in NAO's torso frame.

    ``upper`` and ``fore`` are (T, 2, 3) finite vectors: for [left, right]
    arm the upper-arm (shoulder→elbow, matched to the bicep axis) and
    forearm (elbow→wrist) directions, any length (zero is treated as
    singular), x forward, y left, z up.  ``prev`` (8,), optional, is the
    pose just before frame 0 (rad), used to continue held angles across
    windows.  Returns (T, 8) radians in :data:`~cospeech.io.NAO_ARM_JOINTS`
    order, unclamped: pitch and yaw in [−π, π), roll from the closed form
    (see module docstring).
    """
    u = np.asarray(upper, dtype=np.float64)
    f = np.asarray(fore, dtype=np.float64)
    T = len(u)
    ux, uy, uz = u[..., 0], u[..., 1], u[..., 2]
    c = np.hypot(ux, uz)  # |u| cos(roll) >= 0
    nu = np.hypot(c, uy)
    roll = np.arctan2(uy, c)  # (T, 2)
    pitch = np.arctan2(-uz, ux)
    prev = None if prev is None else np.asarray(prev, dtype=np.float64).reshape(8)
    w = np.minimum(1.0, c / (np.maximum(nu, 1e-300) * SINGULAR_SHOULDER_SIN))
    if w.min() < 1.0:
        pitch = _hold_blend(pitch, w * w, None if prev is None else prev[[0, 4]], model.stand[[0, 4]])

    # f' = Rz(-roll) Ry(-pitch) f
    cp, sp, cr, sr = np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    fx0, fy0, fz0 = f[..., 0], f[..., 1], f[..., 2]
    gx = cp * fx0 - sp * fz0
    fz = sp * fx0 + cp * fz0
    fx = cr * gx + sr * fy0
    fy = cr * fy0 - sr * gx
    s = np.hypot(fy, fz)
    bend = np.arctan2(s, fx)  # elbow angle in [0, π]
    side = _SIDE  # left ElbowRoll <= 0, right >= 0
    yaw = np.arctan2(side * fz, side * fy)
    w = np.minimum(1.0, s / (np.maximum(np.hypot(s, fx), 1e-300) * SINGULAR_ELBOW_SIN))
    if w.min() < 1.0:
        yaw = _hold_blend(yaw, w * w, None if prev is None else prev[[2, 6]], model.stand[[2, 6]])

    out = np.empty((T, 2, 4))
    out[..., 0], out[..., 1], out[..., 2], out[..., 3] = pitch, roll, yaw, side * bend
    return out.reshape(T, 8)


def arm_directions(dirvec, *, frame: str = "ted", check: bool = True) -> np.ndarray:
    """Arm directions of TED-frame dirvecs (T, 126) in NAO's torso frame.

    Returns (T, 2, 2, 3) unit vectors: [left, right] × [upper arm
    (shoulder→elbow), forearm (elbow→wrist)], x forward, y left, z up.  Invalid bone vectors (NaN,
    zero) are filled (see :func:`_used_bones`); the frame is checked by
    :func:`torso_rotation`.
    """
    bones = _used_bones(dirvec)
    rot = torso_rotation(bones, frame, check=check)
    arms = bones[:, :4] @ rot.T  # (T, 4, 3): L upper, L fore, R upper, R fore
    return arms.reshape(len(arms), 2, 2, 3)


def arm_angles(dirvec, *, frame: str = "ted", check: bool = True, prev=None,
               model: NaoArmModel = NAO) -> np.ndarray:
    """Unfiltered NAO arm angles (T, 8) in radians from TED-frame dirvecs (T, 126).

    One row per input frame (15 Hz in the toolkit), joint order
    :data:`~cospeech.io.NAO_ARM_JOINTS`.  Singular poses are blended (module
    docstring), but nothing is smoothed, clamped or speed-limited.
    """
    d = arm_directions(dirvec, frame=frame, check=check)
    return angles_from_directions(d[:, :, 0], d[:, :, 1], prev=prev, model=model)


# ----------------------------------------------------------------------------
# Filtering
# ----------------------------------------------------------------------------

def clamp_angles(angles, *, prev=None, model: NaoArmModel = NAO) -> np.ndarray:
    """Clamp (T, 8) angles (rad) to the joint limits.

    Roll joints are clipped.  ShoulderPitch and ElbowYaw are angles on the
    circle whose unreachable arc (beyond ±119.5°) straddles ±180°; an
    out-of-range run is held at the limit nearest to the last in-range
    value before it (or ``prev``; for a run at the start without ``prev``,
    the limit nearest on the circle), so crossing ±180° inside the
    unreachable arc does not flip the command from one limit to the other.
    """
    a = np.array(angles, dtype=np.float64)
    lo, hi = model.lower, model.upper
    if ((a >= lo) & (a <= hi)).all():
        return a
    out = np.minimum(np.maximum(a, lo), hi)
    wj = list(WRAPPED_JOINTS)
    x = _wrap(a[:, wj])
    lo_w, hi_w = lo[wj], hi[wj]
    bad = (x < lo_w) | (x > hi_w)
    if bad.any():
        T = len(x)
        t = np.arange(T)[:, None]
        # reference value for each run: last good value before it / prev / circle
        last_good = np.maximum.accumulate(np.where(~bad, t, -1), axis=0)
        ref = x[np.maximum(last_good, 0), np.arange(len(wj))]
        d_hi, d_lo = np.abs(ref - hi_w), np.abs(ref - lo_w)
        if prev is not None:
            pv = np.asarray(prev, dtype=np.float64).reshape(8)[wj]
            start_hi = np.abs(pv - hi_w) <= np.abs(pv - lo_w)
        else:  # a run at the very start: the limit nearest on the circle
            start_hi = (x[0] - hi_w) % _TWO_PI <= (lo_w - x[0]) % _TWO_PI
        choose_hi = np.where(last_good >= 0, d_hi <= d_lo, start_hi)
        x = np.where(bad, np.where(choose_hi, hi_w, lo_w), x)
    out[:, wj] = x
    return out


@lru_cache(maxsize=64)
def _sg_matrix(T: int, window: int) -> np.ndarray:
    """(T, T) matrix ``A`` with ``A @ x == savgol_filter(x, window, 2, axis=0, mode="interp")``."""
    m = window // 2
    j = np.arange(-m, m + 1, dtype=np.float64)
    V = np.vander(j, SG_ORDER + 1, increasing=True)  # (window, order+1)
    H = V @ np.linalg.pinv(V)  # hat matrix: least-squares polynomial fit, evaluated at each tap
    A = np.zeros((T, T))
    for t in range(m, T - m):
        A[t, t - m:t + m + 1] = H[m]
    A[:m, :window] = H[:m]  # "interp": the first/last outputs come from the end windows' fits
    A[T - m:, T - window:] = H[m + 1:]
    A.setflags(write=False)
    return A


def smooth_angles(angles) -> np.ndarray:
    """Savitzky–Golay (order 2, window 5 frames, ``mode="interp"``) per joint.

    Identical to ``scipy.signal.savgol_filter(angles, 5, 2, axis=0,
    mode="interp")``; short clips (the usual 34-frame window) use a cached
    matrix, which is ~50× faster.  Clips shorter than 5 frames use the
    longest odd window that fits (3); clips of 1–2 frames are returned
    unchanged.
    """
    a = np.asarray(angles, dtype=np.float64)
    win = min(SG_WINDOW, len(a) if len(a) % 2 else len(a) - 1)
    if win <= SG_ORDER:
        return a.copy()
    if len(a) <= 256:
        return _sg_matrix(len(a), win) @ a
    from scipy.signal import savgol_filter

    return savgol_filter(a, win, SG_ORDER, axis=0, mode=SG_MODE)


def rate_limit(angles, *, fps: float = FPS, margin: float = VELOCITY_MARGIN, prev=None,
               model: NaoArmModel = NAO) -> np.ndarray:
    """Limit joint speed: |Δangle| ≤ margin × velocity / fps per frame.

    ``angles`` (T, 8) rad at ``fps`` Hz; velocities from the URDF (rad/s).
    Frame 0 is limited relative to ``prev`` (8,) if given, else kept.  Each
    output lies between the previous output and the target, so clamped
    input stays clamped.
    """
    a = np.asarray(angles, dtype=np.float64)
    step = model.velocity * (margin / float(fps))
    fast = np.abs(a[1:] - a[:-1]) > step
    if prev is None and not fast.any():
        return a
    out = a.copy()
    if prev is not None:
        p = np.asarray(prev, dtype=np.float64).reshape(8)
        out[0] = np.minimum(np.maximum(a[0], p - step), p + step)
        if len(a) > 1:
            fast[0] |= out[0] != a[0]
    if len(a) < 2 or not fast.any():
        return out
    t0 = int(np.flatnonzero(fast.any(axis=1))[0]) + 1
    o, stp = out.tolist(), step.tolist()
    al = a.tolist()
    for t in range(t0, len(a)):
        p, row, tgt = o[t - 1], o[t], al[t]
        for k in range(8):
            lo_, hi_ = p[k] - stp[k], p[k] + stp[k]
            v = tgt[k]
            row[k] = lo_ if v < lo_ else hi_ if v > hi_ else v
    return np.asarray(o)


def retarget(dirvec, *, fps: float = FPS, smooth: bool = True, clamp: bool = True,
             limit_velocity: bool = True, velocity_margin: float = VELOCITY_MARGIN,
             frame: str = "ted", check: bool = True, prev=None, t0: float = 0.0,
             model: NaoArmModel = NAO) -> Trajectory:
    """Retarget TED-frame dirvecs (T, 126) to a NAO arm :class:`~cospeech.io.Trajectory`.

    ``fps``: frame rate of the input (15 Hz in the toolkit); the output has
    one keyframe per input frame at ``t0 + k / fps`` seconds.  Angles are
    radians in :data:`~cospeech.io.NAO_ARM_JOINTS` order.  Steps: closed
    form with singular-pose blending (:func:`arm_angles`), then if
    ``clamp``: limit clamp with hysteresis; if ``smooth``: Savitzky–Golay
    (2, 5); if ``clamp``: clip again; if ``limit_velocity``: per-frame step
    ≤ ``velocity_margin`` × URDF speed (rad/s) / fps.  Without ``clamp``,
    pitch and yaw are unwrapped in time (continuous, may exceed ±π).
    ``prev`` (8,) rad is the pose commanded just before this clip (e.g. the
    last frame of the previous window): it continues held singular angles,
    clamp hysteresis and the velocity limit across windows.

    ``frame``/``check``: see :func:`torso_rotation` (``check=False`` for
    windows of motion whose frame was verified once, e.g. model output).

    Raises :class:`UserError` for a wrong shape, an empty clip, or motion
    that is mirrored / not in the TED frame.  NaN or zero bone vectors are
    filled from neighbouring frames.  The result is always finite.
    """
    fps = float(fps)
    if not (math.isfinite(fps) and fps > 0):
        raise UserError(f"fps must be a positive number, got {fps}")
    if not (0 < velocity_margin <= 1):
        raise UserError(f"velocity_margin must be in (0, 1], got {velocity_margin}")
    if prev is not None:
        prev = np.asarray(prev, dtype=np.float64).reshape(-1)
        if prev.shape != (8,) or not np.all(np.isfinite(prev)):
            raise UserError("prev must be 8 finite joint angles")
        prev = np.minimum(np.maximum(prev, model.lower), model.upper)
    a = arm_angles(dirvec, frame=frame, check=check, prev=prev, model=model)
    if clamp:
        a = clamp_angles(a, prev=prev, model=model)
    else:
        wj = list(WRAPPED_JOINTS)
        a[:, wj] = np.unwrap(a[:, wj], axis=0)
    if smooth:
        a = smooth_angles(a)
    if clamp:
        a = np.minimum(np.maximum(a, model.lower), model.upper)  # np.clip's dispatch costs more here
    if limit_velocity:
        a = rate_limit(a, fps=fps, margin=velocity_margin, prev=prev, model=model)
    if not np.all(np.isfinite(a)):  # cannot happen for finite input; keep the promise anyway
        a = np.where(np.isfinite(a), a, model.stand)
    times = float(t0) + np.arange(len(a)) / fps
    # finite angles and strictly increasing times by construction: skip the constructor's checks
    return Trajectory.trusted(a, times, fps)
