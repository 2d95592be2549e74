"""Skeleton conversion: a mocap BVH skeleton (BEAT, Trinity) onto the 43-joint TED skeleton.

:func:`bvh_to_ted` turns a parsed BVH into 15 Hz unit dirvecs (T, 126)
in the TED frame (x = subject's left, y = down, z = backward):

1. **Joints.**  Forward kinematics gives the world position of the BVH
   joint mapped to each TED joint (:class:`SkeletonMap`).  BEAT/Trinity
   names: ``Spine3`` → spine (TED joint 0, SMPL-X spine3), ``Neck`` → neck,
   ``<Side>Arm`` → shoulder (``<Side>Shoulder`` is the clavicle and is not
   used), ``<Side>ForeArm`` → elbow, ``<Side>Hand`` → wrist,
   ``<Side>Hand<Finger>1..3`` → finger joints 1–3 (``*4`` are fingertips).
2. **Face.**  The skeletons have no nose, eyes or ears: they are
   synthesised as a rigid face template (the TED mean face, relative to the
   neck, scaled by shoulder width) carried by the head: the ``Head``
   joint's global rotation gives its forward/left axes, ``Head → HeadEnd``
   (or the Head's End Site) its up axis.  The clip meta lists them under
   ``synthesised_joints``.
3. **Axes, checked not assumed.**  The body frame is measured from the
   data with :func:`cospeech.skeleton.body_frame` — left from the shoulder
   line, up from hips → neck, forward from the feet (foot → toe) — and the
   handedness check compares ``left × up`` with the toes.  The measured
   axes are snapped to the nearest signed coordinate axes (so a take keeps
   its subject's own lean and turn) when within :data:`SNAP_DEG`;
   otherwise the measured frame itself is used.  A mirrored take (left-
   handed coordinates or swapped Left/Right names) is refused by default
   (``mirrored="error"``); ``"reflect"`` reflects it across the sagittal
   plane (right for a flipped-axis export), ``"swap"`` swaps the Left/Right
   joints (right for mislabelled joints).  The result is verified with
   :func:`cospeech.skeleton.check_ted_frame`.
4. **Time.**  Positions are resampled linearly to 15 Hz at t = k / 15 s
   (as :func:`cospeech.timebase.resample_motion`; for 120 and 60 fps this
   picks every 8th / 4th frame, as BEAT's and TED-Expressive's own
   pipelines do — mocap is clean, and a low-pass would shrink fast
   strokes); forward kinematics runs on the frames used only.  A ``Frame Time`` written with few
   digits (0.008333 s) is read as the nearby whole rate (120 fps).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources

import numpy as np

from ... import FPS
from ...errors import UserError
from ...skeleton import (JOINT, JOINT_NAMES, MEAN_DIR_VEC, body_frame, check_ted_frame,
                        dirvec_to_positions, positions_to_dirvec)
from .kinematics import forward_kinematics
from .reader import BVHMotion

#: Measured body axes within this angle (degrees) of a coordinate axis are snapped to it.
SNAP_DEG = 30.0
#: Synthesised TED joints (no counterpart in BEAT / Trinity BVH files).
FACE_JOINTS = ("nose", "right_eye", "left_eye", "right_ear", "left_ear")
MIRROR_POLICIES = ("error", "reflect", "swap")


@lru_cache(maxsize=1)
def skeleton_facts() -> dict:
    """The packaged ``assets/beat_skeleton.json`` (BEAT / Trinity joint facts)."""
    return json.loads(resources.files("cospeech.assets").joinpath("beat_skeleton.json").read_text())


def _hand_map(side: str) -> dict[str, str]:
    """TED finger joints of one side -> BVH ``<Side>Hand<Finger>1..3`` names."""
    s = side.capitalize()
    return {f"{side}_{f}{k}": f"{s}Hand{f.capitalize()}{k}"
            for f in ("index", "middle", "pinky", "ring", "thumb") for k in (1, 2, 3)}


@dataclass(frozen=True)
class SkeletonMap:
    """How one BVH skeleton maps onto the TED skeleton.

    ``joints``: TED joint name → BVH joint name for every TED joint except
    :data:`FACE_JOINTS`; ``pelvis``: the joint used with the neck for the
    up axis; ``head`` / ``head_end``: the head joint and the joint at the
    top of the head (``None``: the head's End Site); ``feet``: ((left foot,
    left toe), (right foot, right toe)) for the forward axis.
    """

    name: str
    joints: dict[str, str]
    pelvis: str = "Hips"
    head: str = "Head"
    head_end: str | None = "HeadEnd"
    feet: tuple = (("LeftFoot", "LeftToeBase"), ("RightFoot", "RightToeBase"))
    required: tuple[str, ...] = field(init=False)

    def __post_init__(self):
        missing = [n for n in JOINT_NAMES if n not in self.joints and n not in FACE_JOINTS]
        if missing:
            raise ValueError(f"skeleton map {self.name!r} lacks TED joints {missing}")
        req = [*self.joints.values(), self.pelvis, self.head, *(j for pair in self.feet for j in pair)]
        if self.head_end:
            req.append(self.head_end)
        object.__setattr__(self, "required", tuple(dict.fromkeys(req)))


def _standard_map(name: str, head_end: str | None) -> SkeletonMap:
    j = {"spine": "Spine3", "neck": "Neck"}
    for side in ("left", "right"):
        s = side.capitalize()
        j.update({f"{side}_shoulder": f"{s}Arm", f"{side}_elbow": f"{s}ForeArm",
                  f"{side}_wrist": f"{s}Hand"})
        j.update(_hand_map(side))
    return SkeletonMap(name=name, joints=j, head_end=head_end)


#: BEAT (75 joints; HeadEnd above the head): the asset's ``beat_to_ted`` table.
BEAT_MAP = SkeletonMap(name="beat", head_end="HeadEnd",
                       joints={k: v for k, v in skeleton_facts()["beat_to_ted"].items() if v})
#: Trinity / GENEA 2020 (57 joints, same naming, no HeadEnd joint: the Head's End Site).
TRINITY_MAP = _standard_map("trinity", None)

_LR = [(JOINT[n], JOINT["right" + n[4:]]) for n in JOINT_NAMES if n.startswith("left_")]
SWAP_LR = np.arange(len(JOINT_NAMES))
for _l, _r in _LR:
    SWAP_LR[_l], SWAP_LR[_r] = _r, _l


def face_template() -> tuple[np.ndarray, float]:
    """The TED mean face relative to the neck.

    Returns ``(coeffs, shoulder_width)``: coeffs (5, 3) are the neck → face
    joint vectors of :data:`FACE_JOINTS` in body axes (left, up, forward),
    skeleton units; ``shoulder_width`` is the mean pose's left-right
    shoulder distance in the same units (to scale the template).
    """
    pos = dirvec_to_positions(MEAN_DIR_VEC)[0]
    rel = pos[[JOINT[n] for n in FACE_JOINTS]] - pos[JOINT["neck"]]
    coeffs = rel * np.array([1.0, -1.0, -1.0])  # TED (x left, y down, z back) -> (left, up, forward)
    width = float(np.linalg.norm(pos[JOINT["left_shoulder"]] - pos[JOINT["right_shoulder"]]))
    return coeffs, width


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    if np.any(n < 1e-9):
        raise UserError("degenerate skeleton: two joints coincide")
    return v / n


def measure_frame(pos: dict[str, np.ndarray], smap: SkeletonMap):
    """Body frame (:class:`~cospeech.skeleton.BodyFrame`) of positions ``{bvh joint: (T, 3)}``."""
    toes = [pos[t] - pos[f] for f, t in smap.feet]
    hint = np.mean([t.mean(0) for t in toes], axis=0)
    return body_frame(left_shoulder=pos[smap.joints["left_shoulder"]],
                      right_shoulder=pos[smap.joints["right_shoulder"]],
                      neck=pos[smap.joints["neck"]], spine=pos[smap.pelvis], forward_hint=hint)


def _axis_name(v: np.ndarray) -> str:
    i = int(np.argmax(np.abs(v)))
    return ("+" if v[i] > 0 else "-") + "XYZ"[i]


def snap_axes(left, up, forward, snap_deg: float = SNAP_DEG) -> tuple[np.ndarray, str]:
    """Rotation data → TED (3, 3) from body axes; ``"axis-aligned"`` or ``"measured"``.

    ``up`` and ``forward`` snap to the nearest signed coordinate axes when
    both lie within ``snap_deg``; ``left`` is then up × forward.  Axes must
    be right-handed (fix mirrored data first).
    """
    eye = np.eye(3)
    iu = int(np.argmax(np.abs(up)))
    su = eye[iu] * np.sign(up[iu])
    rest = [i for i in range(3) if i != iu]
    jf = rest[int(np.argmax(np.abs(forward[rest])))]
    sf = eye[jf] * np.sign(forward[jf])
    ang = lambda a, b: np.degrees(np.arccos(np.clip(a @ b, -1, 1)))  # noqa: E731
    if ang(up, su) <= snap_deg and ang(forward, sf) <= snap_deg:
        u, f, how = su, sf, "axis-aligned"
    else:
        u = up / np.linalg.norm(up)
        f = forward - u * (forward @ u)
        f, how = f / np.linalg.norm(f), "measured"
    lft = np.cross(u, f)
    return np.stack([lft, -u, -f]), how


def synthesise_face(neck: np.ndarray, head_rot: np.ndarray, head_up: np.ndarray | None,
                    rest_axes: tuple[np.ndarray, np.ndarray, np.ndarray], scale: float) -> np.ndarray:
    """Face joint positions (T, 5, 3) in data coordinates (:data:`FACE_JOINTS` order).

    ``neck`` (T, 3) BVH neck positions; ``head_rot`` (T, 3, 3) the head
    joint's global rotation; ``head_up`` (T, 3) head → head-end vectors or
    None; ``rest_axes`` the (left, up, forward) unit axes of the rest pose;
    ``scale`` data units per skeleton unit.
    """
    l0, u0, f0 = rest_axes
    fwd = head_rot @ f0
    lft = head_rot @ l0
    up = _unit(head_up) if head_up is not None else head_rot @ u0
    fwd = _unit(fwd - up * np.einsum("ti,ti->t", fwd, up)[:, None])
    lft = lft - up * np.einsum("ti,ti->t", lft, up)[:, None]
    lft = _unit(lft - fwd * np.einsum("ti,ti->t", lft, fwd)[:, None])
    coeffs, _ = face_template()
    basis = np.stack([lft, up, fwd], axis=1)  # (T, 3 axes, 3 coords)
    return neck[:, None] + scale * np.einsum("ka,tac->tkc", coeffs, basis)


def _rest_motion(bvh: BVHMotion) -> BVHMotion:
    """The same skeleton with one frame of zero channels (the rest pose)."""
    return _with_frames(bvh, np.zeros((1, bvh.frames.shape[1])))


def _positions(bvh: BVHMotion, smap: SkeletonMap):
    """FK of the joints the map needs: ({name: (T, 3)}, head rotation, head-up vectors)."""
    names = list(smap.required)
    pos, rot = forward_kinematics(bvh, joints=names, rotations=True,
                                  end_sites=smap.head_end is None)
    out = {n: pos[:, i] for i, n in enumerate(names)}
    head_rot = rot[:, names.index(smap.head)]
    if smap.head_end:
        head_up = out[smap.head_end] - out[smap.head]
    else:
        head = bvh.index(smap.head)
        ends = [k for k, p in enumerate(bvh.end_site_parents) if p == head]
        order = [k for k, p in enumerate(bvh.end_site_parents) if p in {bvh.index(n) for n in names}]
        head_up = pos[:, len(names) + order.index(ends[0])] - out[smap.head] if ends else None
    return out, head_rot, head_up


def bvh_to_positions(bvh: BVHMotion, smap: SkeletonMap, *, mirrored: str = "error",
                     snap_deg: float = SNAP_DEG) -> tuple[np.ndarray, dict]:
    """TED-skeleton positions (T, 43, 3) in the TED frame at the BVH's own rate.

    Units are the BVH's (BEAT: cm).  Returns ``(positions, meta)``; meta
    records the detected axes, orientation mode, mirroring and the
    synthesised joints.  Raises :class:`UserError` for missing joints, an
    empty file, or mirrored input under ``mirrored="error"``.
    """
    if mirrored not in MIRROR_POLICIES:
        raise UserError(f"mirrored must be one of {', '.join(MIRROR_POLICIES)}, got {mirrored!r}")
    missing = [n for n in smap.required if n not in bvh.names]
    if missing:
        raise UserError(f"not a {smap.name} skeleton: BVH lacks joints {', '.join(missing[:6])}"
                        f"{' ...' if len(missing) > 6 else ''}")
    if bvh.n_frames < 1:
        raise UserError("BVH has no frames")
    with np.errstate(all="ignore"):
        pos, head_rot, head_up = _positions(bvh, smap)
        rest, _, _ = _positions(_rest_motion(bvh), smap)
    if not all(np.all(np.isfinite(v)) for v in (*pos.values(), *rest.values())):
        raise UserError("joint positions are not finite (OFFSET or channel values too large)")
    rest_frame = measure_frame(rest, smap)
    frame = measure_frame(pos, smap)
    if rest_frame.right_handed != frame.right_handed:
        raise UserError("rest pose and motion disagree in handedness (feet turned backwards?)")
    rl = rest[smap.joints["left_shoulder"]][0] - rest[smap.joints["right_shoulder"]][0]
    _, width = face_template()
    scale = float(np.linalg.norm(rl)) / width
    face = synthesise_face(pos[smap.joints["neck"]], head_rot, head_up,
                           (rest_frame.left, rest_frame.up, rest_frame.forward), scale)
    p = np.empty((bvh.n_frames, len(JOINT_NAMES), 3))
    for name, bvh_name in smap.joints.items():
        p[:, JOINT[name]] = pos[bvh_name]
    p[:, [JOINT[n] for n in FACE_JOINTS]] = face
    p -= p[:, :1].mean(axis=0, keepdims=True)  # centre on the mean spine position
    meta = {"skeleton": smap.name, "mirrored_input": not frame.right_handed, "mirror_fix": None,
            "synthesised_joints": list(FACE_JOINTS), "source_fps": nominal_fps(bvh.frame_time),
            "source_frames": bvh.n_frames}
    left, up, fwd = frame.left, frame.up, frame.forward
    if not frame.right_handed:
        if mirrored == "error":
            raise UserError("mirrored input: the subject's left (from the Left/Right joint names) and "
                            "the feet's forward are left-handed, i.e. left/right swapped or one axis "
                            "flipped; convert with mirrored='reflect' (flipped axis) or 'swap' "
                            "(mislabelled sides) if you know which")
        meta["mirror_fix"] = mirrored
        if mirrored == "swap":
            p = p[:, SWAP_LR]
            left = -left
        else:
            n = np.eye(3)[int(np.argmax(np.abs(left)))] if _close_to_axis(left, snap_deg) else left
            p = p - 2.0 * np.einsum("tjc,c->tj", p, n)[..., None] * n
            left = left - 2.0 * (left @ n) * n
            up = up - 2.0 * (up @ n) * n
            fwd = fwd - 2.0 * (fwd @ n) * n
    rot, how = snap_axes(left, up, fwd, snap_deg)
    meta.update(orientation=how, axes={"left": _axis_name(rot[0]), "up": _axis_name(-rot[1]),
                                       "forward": _axis_name(-rot[2])})
    return p @ rot.T, meta


def _close_to_axis(v: np.ndarray, deg: float) -> bool:
    return bool(np.max(np.abs(v)) / np.linalg.norm(v) >= np.cos(np.radians(deg)))


def nominal_fps(frame_time: float) -> float:
    """Frame rate of a BVH ``Frame Time`` (s), snapped to a whole number within 0.1 %."""
    fps = 1.0 / frame_time
    whole = round(fps)
    return float(whole) if whole > 0 and abs(fps - whole) <= 1e-3 * fps else fps


def bvh_to_ted(bvh: BVHMotion, smap: SkeletonMap, *, mirrored: str = "error",
                  fps: float = FPS, snap_deg: float = SNAP_DEG) -> tuple[np.ndarray, dict]:
    """Unit dirvecs (T', 126) float32 at ``fps`` in the TED frame, and clip meta.

    T' = number of ``1/fps`` steps inside the take.  See the module
    docstring for the mapping, axis and mirroring rules.  Raises
    :class:`UserError` when the result fails the TED frame check.
    """
    if bvh.n_frames < 2:
        raise UserError(f"BVH has {bvh.n_frames} frame(s); need at least 2")
    i0, i1, w = time_grid(bvh.n_frames, nominal_fps(bvh.frame_time), fps)
    # FK only on the source frames the 15 Hz grid touches (every 8th at 120 fps)
    used = np.unique(np.concatenate([i0, i1]))
    sub = _with_frames(bvh, bvh.frames[used]) if len(used) > 1 else bvh
    pos, meta = bvh_to_positions(sub, smap, mirrored=mirrored, snap_deg=snap_deg)
    if len(used) > 1:
        i0, i1 = np.searchsorted(used, i0), np.searchsorted(used, i1)
    pos = (1.0 - w)[:, None, None] * pos[i0] + w[:, None, None] * pos[i1]
    meta["source_frames"] = bvh.n_frames
    dirvec = positions_to_dirvec(pos)
    check_ted_frame(dirvec)
    return dirvec, meta


def time_grid(n_frames: int, fps_in: float, fps_out: float = FPS):
    """Linear-interpolation grid from ``n_frames`` at ``fps_in`` to ``fps_out``.

    Output frame k sits at t = k / fps_out for every t inside the input
    span [0, (n_frames − 1) / fps_in], as in
    :func:`cospeech.timebase.resample_motion`.  Returns (i0, i1, w): output
    = (1 − w)·x[i0] + w·x[i1].
    """
    n_out = int(np.floor((n_frames - 1) / fps_in * fps_out + 1e-9)) + 1
    pos = np.clip(np.arange(n_out) / fps_out * fps_in, 0, n_frames - 1)
    i0 = np.floor(pos + 1e-9).astype(np.int64)
    i0 = np.minimum(i0, n_frames - 1)
    w = np.clip(pos - i0, 0.0, 1.0)
    w[w < 1e-9] = 0.0
    return i0, np.minimum(i0 + 1, n_frames - 1), w


def _with_frames(bvh: BVHMotion, frames: np.ndarray) -> BVHMotion:
    """The same skeleton with other frame data (same channels)."""
    return BVHMotion(names=bvh.names, parents=bvh.parents, offsets=bvh.offsets, channels=bvh.channels,
                     frame_time=bvh.frame_time, frames=frames,
                     end_site_parents=bvh.end_site_parents, end_site_offsets=bvh.end_site_offsets)
