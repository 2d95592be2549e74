"""The motion representation shared by every module (paper §IV-A).

TED-Expressive skeleton: 43 joints, 42 (parent, child, bone length) pairs.
A frame is 42 *unit* direction vectors ``child - parent`` flattened to 126
floats.  Models see ``dirvec - MEAN_DIR_VEC`` (no std scaling).

Coordinate frame of the dirvecs (the "TED frame", as the mean vector
shows): x = the subject's left, y = down, z = backward.  It is right-handed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources

import numpy as np

from .errors import UserError

_DATA = json.loads(
    resources.files("cospeech.assets").joinpath("ted_expressive_skeleton.json").read_text()
)

N_JOINTS: int = _DATA["n_joints"]  # 43
N_BONES: int = _DATA["n_dir_vecs"]  # 42
DIM: int = 3 * N_BONES  # 126
#: (parent, child) joint indices of each bone, in dirvec order.
PAIRS: np.ndarray = np.array([(p, c) for p, c, _ in _DATA["dir_vec_pairs"]], dtype=np.int64)
#: Bone lengths (skeleton units, roughly metres·0.5) in dirvec order.
LENGTHS: np.ndarray = np.array([l for _, _, l in _DATA["dir_vec_pairs"]], dtype=np.float64)
JOINT_NAMES: tuple[str, ...] = tuple(_DATA["joint_names"])
#: Mean of the unit dirvecs over TED-Expressive, (126,).
MEAN_DIR_VEC: np.ndarray = np.array(_DATA["mean_dir_vec"], dtype=np.float32)
#: DiffGesture beat-consistency constants (angle pairs between bones, etc.).
BEAT_CONSISTENCY: dict = _DATA["beat_consistency_expressive"]

JOINT = {name: i for i, name in enumerate(JOINT_NAMES)}
#: bone index by (parent name, child name), e.g. BONE["left_shoulder", "left_elbow"] == 3
BONE = {(JOINT_NAMES[p], JOINT_NAMES[c]): b for b, (p, c) in enumerate(PAIRS)}
#: the upper-arm and forearm bones, left then right: all a NAO's arms can show.
ARM_BONES: tuple[int, ...] = tuple(BONE[f"{side}_{a}", f"{side}_{b}"] for side in ("left", "right")
                                   for a, b in (("shoulder", "elbow"), ("elbow", "wrist")))
#: the 12 dirvec coordinates of :data:`ARM_BONES`.
ARM_COLUMNS: np.ndarray = np.array([3 * b + k for b in ARM_BONES for k in range(3)], dtype=np.int64)
PARENT = np.full(N_JOINTS, -1, dtype=np.int64)
PARENT[PAIRS[:, 1]] = PAIRS[:, 0]


def _check_dirvec(dirvec: np.ndarray) -> np.ndarray:
    dirvec = np.asarray(dirvec)
    if dirvec.ndim < 1 or dirvec.shape[-1] != DIM:
        raise UserError(f"dirvec must have a last axis of {DIM}, got shape {dirvec.shape}")
    return dirvec


def normalize_vectors(dirvec: np.ndarray, eps: float = 1e-8) -> np.ndarray:
    """Renormalise every 3-vector of ``dirvec`` (..., 126) to unit length."""
    dirvec = _check_dirvec(dirvec)
    v = dirvec.reshape(*dirvec.shape[:-1], N_BONES, 3).astype(np.float64)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    v = np.where(n > eps, v / np.maximum(n, eps), 0.0)
    return v.reshape(dirvec.shape).astype(dirvec.dtype if dirvec.dtype.kind == "f" else np.float64)


def positions_to_dirvec(positions: np.ndarray) -> np.ndarray:
    """Joint positions (T, 43, 3) -> unit direction vectors (T, 126), float32."""
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[1:] != (N_JOINTS, 3):
        raise UserError(f"positions must be (T, {N_JOINTS}, 3), got {positions.shape}")
    vec = positions[:, PAIRS[:, 1]] - positions[:, PAIRS[:, 0]]
    n = np.linalg.norm(vec, axis=-1, keepdims=True)
    if np.any(n < 1e-9):
        raise UserError("positions contain a zero-length bone (two joints at the same place)")
    return (vec / n).reshape(len(positions), DIM).astype(np.float32)


def dirvec_to_positions(dirvec: np.ndarray, lengths: np.ndarray | None = None) -> np.ndarray:
    """Unit dirvecs (T, 126) -> joint positions (T, 43, 3), float64.

    Joint 0 (spine) is at the origin; child = parent + length * vector, in
    pair order.  Input vectors are renormalised first.
    """
    dirvec = normalize_vectors(np.atleast_2d(_check_dirvec(dirvec)))
    lengths = LENGTHS if lengths is None else np.asarray(lengths, dtype=np.float64)
    v = dirvec.reshape(len(dirvec), N_BONES, 3).astype(np.float64)
    pos = np.zeros((len(dirvec), N_JOINTS, 3))
    for b, (p, c) in enumerate(PAIRS):
        pos[:, c] = pos[:, p] + lengths[b] * v[:, b]
    return pos


def normalize(dirvec: np.ndarray) -> np.ndarray:
    """Unit dirvecs (..., 126) -> model space ``dirvec - MEAN_DIR_VEC``."""
    return (_check_dirvec(dirvec) - MEAN_DIR_VEC).astype(np.float32)


def denormalize(x: np.ndarray) -> np.ndarray:
    """Model space (..., 126) -> dirvecs (add the mean back; not renormalised)."""
    return (_check_dirvec(x) + MEAN_DIR_VEC).astype(np.float32)


# ----------------------------------------------------------------------------
# Handedness / frame check
# ----------------------------------------------------------------------------

@dataclass(frozen=True)
class BodyFrame:
    """The subject's body axes expressed in the data's coordinates.

    ``left``, ``up`` and ``forward`` are orthonormal 3-vectors; ``rotation``
    maps data coordinates to the TED frame (x left, y down, z backward).
    """

    left: np.ndarray
    up: np.ndarray
    forward: np.ndarray
    right_handed: bool

    @property
    def rotation(self) -> np.ndarray:
        ted_rows = np.stack([self.left, -self.up, -self.forward])  # rows: TED axes in data coords
        return ted_rows


def body_frame(*, left_shoulder, right_shoulder, neck, spine, nose=None, forward_hint=None) -> BodyFrame:
    """Find the subject's left, up and forward from a few joint positions.

    Each argument is a (3,) position or (T, 3) track (averaged over time).
    ``left`` = right shoulder -> left shoulder; ``up`` = spine -> neck,
    orthogonalised; ``forward`` = left × up in a right-handed system.  The
    data are right-handed when the nose (or ``forward_hint``) points along
    that forward; mirrored data (left-handed coordinates, or swapped sides)
    are reported with ``right_handed=False``.
    """
    def mean3(a):
        a = np.asarray(a, dtype=np.float64)
        return a.reshape(-1, 3).mean(0)

    left = mean3(left_shoulder) - mean3(right_shoulder)
    up = mean3(neck) - mean3(spine)
    if np.linalg.norm(left) < 1e-9 or np.linalg.norm(up) < 1e-9:
        raise UserError("cannot find the body frame: shoulders or spine/neck coincide")
    left /= np.linalg.norm(left)
    up = up - left * (up @ left)
    if np.linalg.norm(up) < 1e-9:
        raise UserError("cannot find the body frame: spine is parallel to the shoulders")
    up /= np.linalg.norm(up)
    forward = np.cross(left, up)
    if nose is not None:
        face = mean3(nose) - mean3(neck)
    elif forward_hint is not None:
        face = np.asarray(forward_hint, dtype=np.float64)
    else:
        face = forward
    right_handed = bool(face @ forward > 0)
    return BodyFrame(left=left, up=up, forward=forward if right_handed else -forward,
                     right_handed=right_handed)


def frame_of_positions(positions: np.ndarray) -> BodyFrame:
    """Body frame of a (T, 43, 3) position track on this skeleton."""
    p = np.asarray(positions, dtype=np.float64)
    return body_frame(left_shoulder=p[:, JOINT["left_shoulder"]],
                      right_shoulder=p[:, JOINT["right_shoulder"]],
                      neck=p[:, JOINT["neck"]], spine=p[:, JOINT["spine"]],
                      nose=p[:, JOINT["nose"]])


def check_ted_frame(dirvec: np.ndarray, tol_deg: float = 35.0) -> BodyFrame:
    """Verify that dirvecs (T, 126) are in the TED frame; raise UserError if not.

    Checks that the subject's left is +x, up is −y and forward is −z within
    ``tol_deg`` and that the data are not mirrored.  Every source adapter
    calls this on what it converts, so a wrong axis convention fails loudly.
    """
    frame = frame_of_positions(dirvec_to_positions(dirvec))
    expect = {"left": np.array([1.0, 0, 0]), "up": np.array([0, -1.0, 0]),
              "forward": np.array([0, 0, -1.0])}
    if not frame.right_handed:
        raise UserError("motion is mirrored (left-handed coordinates or swapped left/right)")
    for name, want in expect.items():
        got = getattr(frame, name)
        ang = np.degrees(np.arccos(np.clip(got @ want, -1, 1)))
        if ang > tol_deg:
            raise UserError(f"motion is not in the TED frame: subject's {name} is "
                            f"{np.round(got, 2).tolist()}, expected {want.tolist()} ({ang:.0f}° off)")
    return frame
