"""cospeech.robot: closed form, singular poses, filtering, safety properties, CLI.

Angles in radians, 15 Hz frames; NAO torso frame x forward, y left, z up;
TED dirvec frame x = subject's left, y = down, z = backward.  FK-based
round trips against the URDF itself are in test_robot_urdf.py.
"""

import json
import math
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import savgol_filter

from cospeech import skeleton as sk
from cospeech.cli import main
from cospeech.errors import UserError
from cospeech.io import NAO_ARM_JOINTS, load_trajectory, save_motion
from cospeech.robot import (NAO, TED_TO_NAO, VELOCITY_MARGIN, angles_from_directions, arm_angles,
                            clamp_angles, rate_limit, retarget, smooth_angles)
from conftest import smooth_dirvec

STEP = VELOCITY_MARGIN * NAO.velocity / 15.0  # rad per frame
MEAN = sk.normalize_vectors(sk.MEAN_DIR_VEC[None])[0].astype(np.float64)
BONES = {"lu": sk.BONE["left_shoulder", "left_elbow"], "lf": sk.BONE["left_elbow", "left_wrist"],
         "ru": sk.BONE["right_shoulder", "right_elbow"], "rf": sk.BONE["right_elbow", "right_wrist"]}


def calm_torso(dv):
    """Put the torso and head bones of (T, 126) dirvecs on the mean pose (the frame check's cues)."""
    v = np.array(dv, dtype=np.float64).reshape(len(dv), 42, 3)
    keep = [0, 1, 2] + list(range(37, 42))
    v[:, keep] = MEAN.reshape(42, 3)[keep]
    return v.reshape(len(dv), 126)


def wdeg(a, b):
    return np.degrees(np.abs((np.asarray(a) - b + np.pi) % (2 * np.pi) - np.pi))


def dirvec_with_arms(arms_nao: np.ndarray) -> np.ndarray:
    """(T, 2, 2, 3) NAO-frame [L, R] x [upper, fore] -> (T, 126) TED dirvecs on the mean pose."""
    T = len(arms_nao)
    dv = np.tile(MEAN.reshape(42, 3), (T, 1, 1))
    ted = arms_nao @ TED_TO_NAO  # row vectors: v_ted = TED_TO_NAO.T @ v_nao
    for (arm, seg), key in zip([(0, 0), (0, 1), (1, 0), (1, 1)], ["lu", "lf", "ru", "rf"]):
        dv[:, BONES[key]] = ted[:, arm, seg]
    return dv.reshape(T, 126)


def assert_safe(a, prev=None):
    a = np.asarray(a)
    assert np.all(np.isfinite(a))
    assert np.all(a >= NAO.lower) and np.all(a <= NAO.upper)
    steps = np.abs(np.diff(a if prev is None else np.vstack([prev, a]), axis=0))
    assert np.all(steps <= STEP + 1e-12)


# ----------------------------------------------------------------------------
# Frames and the closed form
# ----------------------------------------------------------------------------

def test_ted_to_nao_matches_design():
    # (x, y, z)_NAO = (-z, x, -y)_TED
    v = np.array([0.1, 0.2, 0.3])
    assert np.allclose(TED_TO_NAO @ v, [-0.3, 0.1, -0.2])
    assert np.isclose(np.linalg.det(TED_TO_NAO), 1.0)


def test_zero_pose_and_simple_poses():
    fwd, down, up = np.eye(3)[0], -np.eye(3)[2], np.eye(3)[2]
    # zero pose = arms straight forward
    d = NAO.arm_directions(np.zeros((1, 8)))
    a = angles_from_directions(d[:, :, 0], d[:, :, 1])  # straight elbows: yaw undefined -> Stand yaw
    assert np.abs(a[0, [0, 1, 3, 4, 5, 7]]).max() < 1e-12 and np.allclose(a[0, [2, 6]], NAO.stand[[2, 6]])
    a = angles_from_directions(d[:, :, 0], d[:, :, 1], prev=np.zeros(8))  # ... or the previous yaw
    assert np.abs(a).max() < 1e-12
    # upper arm straight down (from the shoulder joint to the elbow joint), forearm forward
    U = np.array([[down, down]])
    F = np.array([[fwd, fwd]])
    a = angles_from_directions(U, F)[0]
    assert np.allclose(a[[0, 4]], math.pi / 2)  # pitch +90° = arm down
    assert np.allclose(a[[1, 5]], 0)
    assert np.allclose(np.abs(a[[3, 7]]), math.pi / 2) and a[3] < 0 < a[7]
    # arm straight up is regular for NAO (pitch -90°)
    a = angles_from_directions(np.array([[up, up]]), np.array([[up + 0.3 * fwd, up + 0.3 * fwd]]))[0]
    assert np.allclose(a[[0, 4]], -math.pi / 2)
    # forearm bent inwards (towards the body) with the arm forward: yaw 0
    d = NAO.arm_directions(np.array([[0, 0, 0, -1.0, 0, 0, 0, 1.0]]))
    assert np.allclose(angles_from_directions(d[:, :, 0], d[:, :, 1]), [[0, 0, 0, -1, 0, 0, 0, 1]])


def test_roundtrip_all_quadrants_within_limits():
    rng = np.random.default_rng(0)
    q = rng.uniform(NAO.lower, NAO.upper, (5000, 8))
    # keep away from the singular sets (straight elbow, upper arm along the shoulder axis)
    q[:, 3] = np.minimum(q[:, 3], -0.3)
    q[:, 7] = np.maximum(q[:, 7], 0.3)
    q[:, 1] = np.minimum(q[:, 1], 1.1)
    q[:, 5] = np.maximum(q[:, 5], -1.1)
    d = NAO.arm_directions(q)
    assert wdeg(angles_from_directions(d[:, :, 0], d[:, :, 1]), q).max() < 1e-8
    # the same through TED dirvecs (each frame on its own: no history needed)
    assert wdeg(arm_angles(dirvec_with_arms(d)), q).max() < 1e-8


def test_left_right_mirror_symmetry():
    """Mirroring the motion left<->right (y -> -y in NAO) maps L angles to R with roll/yaw negated."""
    rng = np.random.default_rng(1)
    q = rng.uniform(NAO.lower, NAO.upper, (200, 8))
    q[:, 3], q[:, 7] = np.minimum(q[:, 3], -0.3), np.maximum(q[:, 7], 0.3)
    q[:, 1], q[:, 5] = np.minimum(q[:, 1], 1.1), np.maximum(q[:, 5], -1.1)
    d = NAO.arm_directions(q)
    m = d[:, ::-1] * np.array([1, -1, 1])  # swap arms and mirror
    a, b = angles_from_directions(d[:, :, 0], d[:, :, 1]), angles_from_directions(m[:, :, 0], m[:, :, 1])
    assert np.allclose(b[:, :4], a[:, 4:] * [1, -1, -1, -1], atol=1e-9)


def test_frame_check_errors():
    dv = smooth_dirvec(40)
    pos = sk.dirvec_to_positions(dv)
    with pytest.raises(UserError, match="mirrored"):
        retarget(sk.positions_to_dirvec(pos * np.array([-1.0, 1, 1])))
    with pytest.raises(UserError, match="not in the TED frame"):
        retarget(sk.positions_to_dirvec(pos * np.array([1.0, -1, -1])))  # y-up data
    # swapped labels (left arm data in the right arm's slots and vice versa) = mirrored body
    v = dv.reshape(40, 42, 3).copy()
    v[:, [1, 2]] = v[:, [2, 1]]
    with pytest.raises(UserError, match="mirrored"):
        retarget(v.reshape(40, 126))
    # the check agrees with the skeleton's own check_ted_frame on many rotations
    rng = np.random.default_rng(2)
    for _ in range(30):
        ax = rng.normal(size=3)
        ax /= np.linalg.norm(ax)
        ang = rng.uniform(0, 1.2)
        K = np.array([[0, -ax[2], ax[1]], [ax[2], 0, -ax[0]], [-ax[1], ax[0], 0]])
        R = np.eye(3) + math.sin(ang) * K + (1 - math.cos(ang)) * K @ K
        rot = sk.positions_to_dirvec(pos @ R.T)
        try:
            sk.check_ted_frame(rot)
            ok = True
        except UserError:
            ok = False
        try:
            retarget(rot)
            ours = True
        except UserError:
            ours = False
        assert ok == ours
    with pytest.raises(UserError, match=r"\(T, 126\)"):
        retarget(np.zeros((5, 120)))
    with pytest.raises(UserError, match="no frames"):
        retarget(np.zeros((0, 126)))
    with pytest.raises(UserError, match="frame must be"):
        retarget(dv, frame="world")


def test_body_frame_is_rotation_invariant():
    """frame="body": arm angles relative to the subject's own torso, whatever the data's yaw."""
    dv = smooth_dirvec(60, seed=4, scale=0.2)
    pos = sk.dirvec_to_positions(dv)
    c, s = math.cos(0.4), math.sin(0.4)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])  # 23° turn about the vertical
    turned = sk.positions_to_dirvec(pos @ R.T)
    a = arm_angles(dv, frame="body")
    b = arm_angles(turned, frame="body")
    assert wdeg(a, b).max() < 1e-3
    assert wdeg(arm_angles(dv), arm_angles(turned)).max() > 5  # the fixed TED frame sees the turn


# ----------------------------------------------------------------------------
# Singular poses
# ----------------------------------------------------------------------------

@pytest.mark.parametrize("noise", [0.0, 1e-3])
@pytest.mark.parametrize("yaw_rate_deg", [0.0, 0.5])
def test_straight_elbow_passage_is_continuous(noise, yaw_rate_deg):
    T = 60
    t = np.arange(T) - 30.0
    q = np.tile(NAO.stand, (T, 1))
    e = -np.abs(np.radians(3.0) * t)  # elbow straightens (exactly 0 at t=30) and bends again
    q[:, 3], q[:, 7] = e, -e
    q[:, 2] = -1.2 + np.radians(yaw_rate_deg) * t
    q[:, 6] = 1.2 - np.radians(yaw_rate_deg) * t
    d = NAO.arm_directions(q) + np.random.default_rng(0).normal(0, noise, (T, 2, 2, 3))
    a = angles_from_directions(d[:, :, 0], d[:, :, 1])
    assert np.all(np.isfinite(a))
    steps = wdeg(a[1:], a[:-1])
    assert steps[:, [2, 6]].max() < 3.0  # ElbowYaw never jumps
    assert steps.max() < 3.5
    far = np.abs(t) >= 12  # elbow bent >= 36°: exact again
    assert wdeg(a[far], q[far]).max() < 0.5
    # full pipeline: smooth, inside the limits, under the speeds
    tr = retarget(dirvec_with_arms(d))
    assert_safe(tr.angles)
    assert wdeg(tr.angles[1:], tr.angles[:-1])[:, [2, 6]].max() < 3.0


def test_straight_elbow_hold_uses_prev_and_defaults():
    fwd = np.array([1.0, 0, 0])
    U = np.tile(fwd, (10, 2, 1))
    a = angles_from_directions(U, U)  # exactly straight everywhere, no history
    assert np.allclose(a[:, [2, 6]], NAO.stand[[2, 6]])  # yaw defaults to the Stand posture
    prev = NAO.stand.copy()
    prev[[2, 6]] = [-0.3, 0.4]
    a = angles_from_directions(U, U, prev=prev)
    assert np.allclose(a[:, [2, 6]], [-0.3, 0.4])  # held from the previous window


def test_shoulder_axis_passage_is_continuous():
    """Upper arm sweeping through the shoulder axis (pitch undefined) while pitch turns slowly."""
    T = 60
    t = np.arange(T) - 30.0
    q = np.tile(NAO.stand, (T, 1))
    q[:, 1] = math.pi / 2 - np.abs(np.radians(3.0) * t)  # upper arm exactly along +y at t=30
    q[:, 5] = -q[:, 1]
    q[:, 0] = 0.5 + np.radians(0.5) * t
    q[:, 4] = 0.5 - np.radians(0.5) * t
    d = NAO.arm_directions(q)
    a = angles_from_directions(d[:, :, 0], d[:, :, 1])
    steps = wdeg(a[1:], a[:-1])
    assert steps.max() < 3.5
    far = np.abs(t) >= 8
    assert wdeg(a[far], q[far]).max() < 0.5
    # a held pitch still points the forearm where the human's points
    pts = NAO.arm_directions(a)
    cos = np.einsum("tak,tak->ta", pts[:, :, 1], d[:, :, 1] / np.linalg.norm(d[:, :, 1], axis=-1, keepdims=True))
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.1


# ----------------------------------------------------------------------------
# Filtering
# ----------------------------------------------------------------------------

@pytest.mark.parametrize("T", [3, 4, 5, 6, 34, 100, 257, 400])
def test_smoothing_is_savgol_interp(T):
    x = np.random.default_rng(T).normal(size=(T, 8))
    win = min(5, T if T % 2 else T - 1)
    assert np.allclose(smooth_angles(x), savgol_filter(x, win, 2, axis=0, mode="interp"), atol=1e-12)
    # quadratics pass unchanged, including at the ends
    q = (np.arange(T)[:, None] - 3.0) ** 2 * np.linspace(-0.1, 0.1, 8)
    assert np.allclose(smooth_angles(q), q, atol=1e-12)
    assert np.array_equal(smooth_angles(x[:2]), x[:2])


def test_clamp_hysteresis_on_the_circle():
    hi = NAO.upper[0]
    # pitch walks past +119.5° into the unreachable arc, across ±180°, and back
    path = np.radians([100, 115, 130, 170, 179, -179, -170, -150, -170, 179, 150, 110])
    a = np.tile(NAO.stand, (len(path), 1))
    a[:, 0] = path
    c = clamp_angles(a)
    assert np.all(c[2:11, 0] == hi)  # held at the upper limit all along the unreachable arc
    assert np.isclose(c[-1, 0], np.radians(110))
    # starting inside the arc with no history: the nearest limit on the circle
    a[:, 0] = np.radians(-170)
    assert np.all(clamp_angles(a)[:, 0] == NAO.lower[0])
    prev = NAO.stand.copy()
    prev[0] = 2.0
    assert np.all(clamp_angles(a, prev=prev)[:, 0] == hi)  # continuing from prev at +115°
    # roll joints are clipped
    a[:, 1] = 5.0
    assert np.all(clamp_angles(a)[:, 1] == NAO.upper[1])


def test_rate_limit():
    a = np.tile(NAO.stand, (20, 1))
    a[10:, 0] = NAO.lower[0]  # a jump of 3.53 rad = 9.1 steps
    r = rate_limit(a)
    assert_safe(r)
    assert np.allclose(np.diff(r[:, 0])[9:18], -STEP[0])  # slews at the limit...
    assert r[18, 0] > a[18, 0] and r[19, 0] == a[19, 0]  # ...and arrives on the 10th frame
    assert np.array_equal(r[:, 1:], a[:, 1:])
    prev = NAO.stand + 0.0
    prev[5] = NAO.upper[5]
    r = rate_limit(np.tile(NAO.stand, (5, 1)), prev=prev)
    assert_safe(r, prev=prev)
    smooth = np.tile(NAO.stand, (5, 1))
    assert np.array_equal(rate_limit(smooth), smooth)


def test_margin_is_seventy_percent_of_urdf_speeds():
    assert VELOCITY_MARGIN == 0.7
    tr = retarget(np.tile(MEAN, (30, 1)), velocity_margin=0.5)
    assert_safe(tr.angles)
    with pytest.raises(UserError):
        retarget(np.tile(MEAN, (30, 1)), velocity_margin=1.5)


def test_trajectory_fields():
    tr = retarget(smooth_dirvec(34), t0=1.0)
    assert tr.joints == NAO_ARM_JOINTS and tr.fps == 15 and tr.angles.shape == (34, 8)
    assert np.allclose(tr.times, 1.0 + np.arange(34) / 15)
    # unclamped: pitch and yaw are unwrapped in time, the rest is the closed form itself
    dv = calm_torso(smooth_dirvec(34, seed=8, scale=1.0))
    raw = retarget(dv, smooth=False, clamp=False, limit_velocity=False).angles
    a = arm_angles(dv)
    assert np.allclose(raw, np.unwrap(a, axis=0))
    assert np.allclose(np.cos(raw), np.cos(a)) and np.allclose(np.sin(raw), np.sin(a))


# ----------------------------------------------------------------------------
# Adversarial inputs: never NaN, never outside the limits, never too fast
# ----------------------------------------------------------------------------

def _singular_arms(rng):
    """Exactly singular NAO-frame arm directions."""
    ax = np.vstack([np.eye(3), -np.eye(3)])
    u = ax[rng.integers(6, size=2)]
    f = np.where(rng.random((2, 1)) < 0.5, u, -u) if rng.random() < 0.5 else ax[rng.integers(6, size=2)]
    return np.stack([u, f], axis=1)  # (2, 2, 3)


def adversarial(rng, i):
    T = int(rng.choice([1, 2, 3, 4, 5, 7, 34, 50]))
    kind = i % 11
    dv = np.tile(MEAN, (T, 1))
    v = dv.reshape(T, 42, 3)
    arm = list(BONES.values())
    if kind == 0:  # random unit arm directions, independent per frame (max jerk)
        r = rng.normal(size=(T, 4, 3))
        v[:, arm] = r / np.linalg.norm(r, axis=-1, keepdims=True)
    elif kind == 1:  # zeros (renormalisation must not divide by zero)
        v[:, rng.choice(arm, size=rng.integers(1, 5), replace=False)] = 0.0
        if rng.random() < 0.3:
            v[:] = 0.0
    elif kind == 2:  # NaN / inf in random places
        m = rng.random((T, 42)) < rng.uniform(0.05, 1.0)
        v[m] = rng.choice([np.nan, np.inf, -np.inf])
    elif kind == 3:  # exact singular poses, constant
        dv = dirvec_with_arms(np.tile(_singular_arms(rng), (T, 1, 1, 1)))
    elif kind == 4:  # exact singular poses, changing every frame
        dv = dirvec_with_arms(np.stack([_singular_arms(rng) for _ in range(T)]))
    elif kind == 5:  # extreme: huge, tiny and denormal magnitudes
        r = rng.normal(size=(T, 4, 3)) * 10.0 ** rng.uniform(-300, 300, size=(T, 4, 1))
        v[:, arm] = r
    elif kind == 6:  # alternating between two far-apart poses
        a, b = rng.normal(size=(2, 4, 3))
        v[:, arm] = np.where((np.arange(T) % 2)[:, None, None] == 0, a, b)
    elif kind == 7:  # motion near the mean, large
        dv = smooth_dirvec(T + 5, seed=int(rng.integers(1 << 30)), scale=2.0)[:T].astype(np.float64)
        dv.reshape(T, 42, 3)[:, [0, 1, 2, 37]] = MEAN.reshape(42, 3)[[0, 1, 2, 37]]
    elif kind == 8:  # nearly singular: tiny offsets from the singular sets
        base = np.tile(_singular_arms(rng), (T, 1, 1, 1))
        dv = dirvec_with_arms(base + rng.normal(0, 10.0 ** rng.uniform(-12, -2), base.shape))
    elif kind == 9:  # float32 and integer input
        dv = np.round(dv * 3).astype(np.int64) if rng.random() < 0.5 else dv.astype(np.float32)
    else:  # flipped skeletons: mirrored x, swapped left/right labels, or y-up; must be refused
        pos = sk.dirvec_to_positions(calm_torso(smooth_dirvec(T + 5, seed=i, scale=0.5)[:T]))
        how = rng.integers(3)
        if how == 0:
            dv = sk.positions_to_dirvec(pos * [-1.0, 1, 1])
        elif how == 1:
            dv = sk.positions_to_dirvec(pos * [1.0, -1, -1])
        else:
            v = sk.positions_to_dirvec(pos).reshape(T, 42, 3)
            v[:, [1, 2]] = v[:, [2, 1]]
            dv = v.reshape(T, 126)
    return dv


@pytest.mark.slow
def test_adversarial_property():
    """10,000 random / adversarial motions: 0 NaN, 0 commands outside limits or speeds."""
    rng = np.random.default_rng(123)
    for i in range(10_000):
        dv = adversarial(rng, i)
        prev = None
        if rng.random() < 0.3:
            prev = rng.uniform(NAO.lower, NAO.upper)
        if i % 11 == 10:
            with pytest.raises(UserError, match="mirrored|not in the TED frame"):
                retarget(dv, prev=prev)
            continue
        tr = retarget(dv, prev=prev)
        assert_safe(tr.angles, prev=prev)


def test_adversarial_unfiltered_arm_angles_are_finite():
    rng = np.random.default_rng(7)
    for i in range(2000):
        dv = adversarial(rng, i)
        try:
            a = arm_angles(dv)
        except UserError:
            continue
        assert np.all(np.isfinite(a))
        assert np.all(np.abs(a) <= math.pi + 1e-12)


def test_nan_frames_are_filled_from_neighbours():
    dv = calm_torso(smooth_dirvec(20, seed=3))
    clean = arm_angles(dv)
    holed = dv.copy().reshape(20, 42, 3)
    holed[5:8, BONES["lu"]] = np.nan
    a = arm_angles(holed.reshape(20, 126))
    fixed = dv.reshape(20, 42, 3).copy()
    fixed[5:8, BONES["lu"]] = fixed[4, BONES["lu"]]  # forward fill
    assert np.allclose(a, arm_angles(fixed.reshape(20, 126)))
    assert np.allclose(a[:5], clean[:5]) and np.allclose(a[8:], clean[8:])


# ----------------------------------------------------------------------------
# Speed, dependencies, CLI
# ----------------------------------------------------------------------------

def test_window_retarget_is_fast():
    dv = smooth_dirvec(34, seed=9)
    retarget(dv)
    times = []
    for _ in range(50):
        t = time.perf_counter()
        retarget(dv)
        times.append(time.perf_counter() - t)
    assert np.median(times) < 0.01  # measured ~0.3-0.5 ms on 2 shared cores; loose to stay stable


def test_robot_package_imports_no_training_and_no_torch():
    code = ("import sys, cospeech.robot, cospeech.cli.retarget; "
            "bad = [m for m in sys.modules if m.startswith(('cospeech.training', 'torch'))]; "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    src = Path(__import__("cospeech.robot").robot.__file__).parent
    pattern = re.compile(r"^\s*(from\s+(cospeech|\.\.)\.?training\b|import\s+cospeech\.training\b)", re.M)
    for f in src.glob("*.py"):
        assert not pattern.search(f.read_text()), f


def test_cli_retarget(tmp_path, capsys):
    dv = calm_torso(smooth_dirvec(60, seed=5)).astype(np.float32)
    m = save_motion(tmp_path / "m.npz", dv)
    out = tmp_path / "t.json"
    assert main(["retarget", str(m), "--out", str(out)]) == 0
    tr = load_trajectory(out)
    assert tr.angles.shape == (60, 8) and tr.joints == NAO_ARM_JOINTS and tr.fps == 15
    assert np.allclose(tr.angles, retarget(dv).angles, atol=1e-6)  # JSON keeps 6 decimals
    assert np.all(tr.angles >= NAO.lower) and np.all(tr.angles <= NAO.upper)
    assert np.all(np.abs(np.diff(tr.angles, axis=0)) <= STEP + 2e-6)
    d = json.loads(out.read_text())
    assert set(d) == {"joints", "fps", "times", "angles"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.npz", "t.json"]  # no temp files
    # other frame rates are resampled to 15 Hz
    m30 = save_motion(tmp_path / "m30.npz", calm_torso(smooth_dirvec(61, seed=6)).astype(np.float32), fps=30)
    assert main(["retarget", str(m30), "--out", str(tmp_path / "t30.json"), "--no-smooth"]) == 0
    assert len(load_trajectory(tmp_path / "t30.json").angles) == 31


@pytest.mark.parametrize("case", ["missing", "notunit", "mirrored", "suffix", "outdir", "margin"])
def test_cli_retarget_bad_input(tmp_path, capsys, case):
    good = save_motion(tmp_path / "g.npz", smooth_dirvec(20))
    args = [str(good), "--out", str(tmp_path / "t.json")]
    if case == "missing":
        args[0] = str(tmp_path / "nope.npz")
    elif case == "notunit":
        np.savez(tmp_path / "b.npz", dirvec=np.zeros((5, 126), np.float32))
        args[0] = str(tmp_path / "b.npz")
    elif case == "mirrored":
        pos = sk.dirvec_to_positions(smooth_dirvec(20)) * np.array([-1.0, 1, 1])
        args[0] = str(save_motion(tmp_path / "mir.npz", sk.positions_to_dirvec(pos)))
    elif case == "suffix":
        args[2] = str(tmp_path / "t.txt")
    elif case == "outdir":
        args[2] = str(tmp_path / "no" / "t.json")
    elif case == "margin":
        args += ["--velocity-margin", "2"]
    assert main(["retarget", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cospeech retarget: error:") and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "t.json").exists()
