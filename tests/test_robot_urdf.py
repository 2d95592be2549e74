"""Retargeting validated against the real NAO model: the URDF in the qibullet wheel.

The URDF is parsed here with xml.etree (visual/collision meshes are
encrypted in the wheel and ignored); forward kinematics is computed from
the joint origins (xyz, rpy) and axes, independently of the package's own
closed forms.  Frames: NAO torso (x forward, y left, z up) and the TED
dirvec frame (x = subject's left, y = down, z = backward).
"""

import hashlib
import json
import math
import xml.etree.ElementTree as ET
from importlib import resources

import numpy as np
import pytest
import qibullet  # test extra: the wheel must be installed, not skipped
from scipy.ndimage import gaussian_filter1d

from cospeech import skeleton as sk
from cospeech.io import NAO_ARM_JOINTS
from cospeech.robot import NAO, VELOCITY_MARGIN, arm_angles, retarget
from conftest import smooth_dirvec

URDF_PATH = resources.files("qibullet").joinpath("robot_data/nao.urdf")
ARM_LINKS = {  # arm -> (shoulder link, elbow link, wrist link, hand link); frames at the joint centres
    "L": ("LShoulder", "LElbow", "l_wrist", "l_gripper"),
    "R": ("RShoulder", "RElbow", "r_wrist", "r_gripper"),
}


# ----------------------------------------------------------------------------
# A small URDF forward-kinematics engine
# ----------------------------------------------------------------------------

def _floats(text, n=3):
    v = [float(x) for x in (text or "").split()]
    return v if v else [0.0] * n


class Urdf:
    def __init__(self, text: str):
        root = ET.fromstring(text)
        self.joints = {}
        self.parent_of = {}  # child link -> joint name
        for j in root.findall("joint"):
            o, a, lim = j.find("origin"), j.find("axis"), j.find("limit")
            d = {
                "type": j.get("type"),
                "parent": j.find("parent").get("link"),
                "child": j.find("child").get("link"),
                "xyz": np.array(_floats(o.get("xyz") if o is not None else None)),
                "rpy": np.array(_floats(o.get("rpy") if o is not None else None)),
                "axis": np.array(_floats(a.get("xyz") if a is not None else "1 0 0")),
            }
            if lim is not None:
                d.update({k: float(lim.get(k)) for k in ("lower", "upper", "velocity", "effort") if lim.get(k)})
            self.joints[j.get("name")] = d
            self.parent_of[d["child"]] = j.get("name")

    def chain(self, link: str, base: str = "torso") -> list[str]:
        out = []
        while link != base:
            jn = self.parent_of[link]
            out.append(jn)
            link = self.joints[jn]["parent"]
        return out[::-1]

    @staticmethod
    def _rpy(r, p, y):
        def rx(a): return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
        def ry(a): return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
        def rz(a): return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
        return rz(y) @ ry(p) @ rx(r)  # URDF: fixed-axis roll, pitch, yaw

    @staticmethod
    def _axis_angle(axis, q):
        """(T, 3, 3) rotations by angles q (T,) about a unit axis (Rodrigues)."""
        k = axis / np.linalg.norm(axis)
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        q = np.asarray(q, dtype=np.float64)[:, None, None]
        return np.eye(3) + np.sin(q) * K + (1 - np.cos(q)) * (K @ K)

    def link_poses(self, link: str, q: dict, T: int):
        """Rotation (T, 3, 3) and position (T, 3) of ``link`` in the torso frame."""
        R = np.broadcast_to(np.eye(3), (T, 3, 3)).copy()
        p = np.zeros((T, 3))
        for jn in self.chain(link):
            j = self.joints[jn]
            p = p + R @ j["xyz"]
            R = R @ self._rpy(*j["rpy"])
            if j["type"] in ("revolute", "continuous"):
                R = R @ self._axis_angle(j["axis"], q.get(jn, np.zeros(T)))
            elif j["type"] != "fixed":
                raise NotImplementedError(j["type"])
        return R, p

    def arm_axes(self, angles: np.ndarray) -> np.ndarray:
        """(T, 8) joint angles -> (T, 2, 2, 3) unit [upper arm, forearm] directions, torso frame.

        Upper arm = the ElbowYaw joint axis (the bicep's long axis), forearm =
        the WristYaw joint axis; both read from the URDF, in world coordinates.
        """
        T = len(angles)
        q = {n: angles[:, i] for i, n in enumerate(NAO_ARM_JOINTS)}
        out = []
        for arm in "LR":
            axes = []
            for jn in (f"{arm}ElbowYaw", f"{arm}WristYaw"):
                R, _ = self.link_poses(self.joints[jn]["child"], q, T)
                axes.append(R @ self.joints[jn]["axis"])
            out.append(np.stack(axes, 1))
        return np.stack(out, 1)

    def arm_points(self, angles: np.ndarray) -> np.ndarray:
        """(T, 8) joint angles -> (T, 2, 4, 3) shoulder/elbow/wrist/hand centres, torso frame."""
        T = len(angles)
        q = {n: angles[:, i] for i, n in enumerate(NAO_ARM_JOINTS)}
        return np.stack([np.stack([self.link_poses(l, q, T)[1] for l in ARM_LINKS[arm]], 1)
                         for arm in ("L", "R")], 1)


@pytest.fixture(scope="module")
def urdf():
    return Urdf(URDF_PATH.read_text())


def nao_to_ted(v):
    """NAO torso vector(s) (x fwd, y left, z up) -> TED (x left, y down, z back), per DESIGN §2."""
    v = np.asarray(v)
    return np.stack([v[..., 1], -v[..., 2], -v[..., 0]], axis=-1)


def dirvec_from_arm_axes(axes: np.ndarray) -> np.ndarray:
    """(T, 2, 2, 3) NAO [L, R] x [upper arm, forearm] -> (T, 126) TED dirvecs; other bones = mean pose."""
    T = len(axes)
    mean = sk.normalize_vectors(sk.MEAN_DIR_VEC[None])[0].reshape(42, 3)
    dv = np.tile(mean, (T, 1, 1)).astype(np.float64)
    for arm, side in ((0, "left"), (1, "right")):
        dv[:, sk.BONE[f"{side}_shoulder", f"{side}_elbow"]] = nao_to_ted(axes[:, arm, 0])
        dv[:, sk.BONE[f"{side}_elbow", f"{side}_wrist"]] = nao_to_ted(axes[:, arm, 1])
    return dv.reshape(T, 126)


def smooth_joint_trajectory(T, seed, ranges):
    """Smooth random (T, 8) joint angles, each joint sweeping its (lo, hi) range."""
    rng = np.random.default_rng(seed)
    x = gaussian_filter1d(rng.normal(size=(T + 60, 8)), 6.0, axis=0)[30:30 + T]
    x = (x - x.min(0)) / np.maximum(np.ptp(x, axis=0), 1e-9)  # each joint spans [0, 1]
    lo, hi = np.array(ranges).T
    return lo + x * (hi - lo)


def wrapped_deg(a, b):
    return np.degrees(np.abs((a - b + np.pi) % (2 * np.pi) - np.pi))


# Away from singular poses: elbow bent >= 0.3 rad (17°), upper arm >= 15° from
# the shoulder axis (|roll + 8.1°| <= 75°), pitch/yaw inside their limits.
NONSINGULAR = [(-2.05, 2.05), (-0.30, 1.10), (-2.05, 2.05), (-1.54, -0.30),
               (-2.05, 2.05), (-1.10, 0.30), (-2.05, 2.05), (0.30, 1.54)]


# ----------------------------------------------------------------------------
# (c) the package's numbers are the URDF's
# ----------------------------------------------------------------------------

def test_package_json_matches_urdf(urdf):
    pkg = json.loads(resources.files("cospeech.assets").joinpath("nao_joints.json").read_text())
    assert pkg["joint_order_8dof"] == list(NAO_ARM_JOINTS)
    if qibullet.__version__ == "1.4.6":  # the file the numbers were taken from
        assert hashlib.sha256(URDF_PATH.read_bytes()).hexdigest() == pkg["source"]["sha256"]
    for name, spec in pkg["joints"].items():
        j = urdf.joints[name]
        for key in ("lower", "upper", "velocity", "effort"):
            assert spec[key] == pytest.approx(j[key], abs=1e-12), (name, key)
        assert np.allclose(spec["axis"], j["axis"]) and np.allclose(spec["origin_xyz"], j["xyz"])
        assert np.allclose(spec["origin_rpy"], j["rpy"])
        assert (spec["parent_link"], spec["child_link"]) == (j["parent"], j["child"])
    off = pkg["arm_link_offsets_m"]
    J = urdf.joints
    assert off["ShoulderOffsetY"] == J["LShoulderPitch"]["xyz"][1] == -J["RShoulderPitch"]["xyz"][1]
    assert off["ShoulderOffsetZ"] == J["LShoulderPitch"]["xyz"][2] == J["RShoulderPitch"]["xyz"][2]
    assert off["UpperArmLength"] == J["LElbowYaw"]["xyz"][0] == J["RElbowYaw"]["xyz"][0]
    assert off["ElbowOffsetY"] == J["LElbowYaw"]["xyz"][1] == -J["RElbowYaw"]["xyz"][1]
    assert off["LowerArmLength"] == J["LWristYaw"]["xyz"][0] == J["RWristYaw"]["xyz"][0]
    assert off["HandOffsetX"] == J["LHand"]["xyz"][0] == J["RHand"]["xyz"][0]
    assert off["HandOffsetZ_left"] == -J["LHand"]["xyz"][2]
    assert off["HandOffsetZ_right"] == -J["RHand"]["xyz"][2]
    assert off["NeckOffsetZ"] == J["HeadYaw"]["xyz"][2]
    # the model the code uses
    assert np.array_equal(NAO.lower, [J[n]["lower"] for n in NAO_ARM_JOINTS])
    assert np.array_equal(NAO.upper, [J[n]["upper"] for n in NAO_ARM_JOINTS])
    assert np.array_equal(NAO.velocity, [J[n]["velocity"] for n in NAO_ARM_JOINTS])
    # the chain the closed form assumes: pitch about y, roll about z, yaw about x, elbow roll about z
    for arm in "LR":
        assert urdf.chain(f"{arm}ForeArm") == [f"{arm}ShoulderPitch", f"{arm}ShoulderRoll",
                                               f"{arm}ElbowYaw", f"{arm}ElbowRoll"]
        axes = [tuple(J[f"{arm}{n}"]["axis"]) for n in ("ShoulderPitch", "ShoulderRoll", "ElbowYaw", "ElbowRoll")]
        assert axes == [(0, 1, 0), (0, 0, 1), (1, 0, 0), (0, 0, 1)]
        assert all(not J[f"{arm}{n}"]["rpy"].any() for n in ("ShoulderPitch", "ShoulderRoll", "ElbowYaw",
                                                            "ElbowRoll", "WristYaw"))


def test_package_fk_matches_urdf(urdf):
    q = smooth_joint_trajectory(200, 3, list(zip(NAO.lower, NAO.upper)))
    pts = urdf.arm_points(q)
    assert np.abs(NAO.forward_kinematics(q) - pts).max() < 1e-12
    axes = urdf.arm_axes(q)
    assert np.abs(NAO.arm_directions(q) - axes).max() < 1e-12
    # the forearm axis is the elbow->wrist line; the upper-arm axis is 8.13° off the shoulder->elbow line
    fo = pts[:, :, 2] - pts[:, :, 1]
    assert np.allclose(fo / np.linalg.norm(fo, axis=-1, keepdims=True), axes[:, :, 1], atol=1e-12)
    up = pts[:, :, 1] - pts[:, :, 0]
    cos = np.einsum("tak,tak->ta", up / np.linalg.norm(up, axis=-1, keepdims=True), axes[:, :, 0])
    assert np.allclose(np.degrees(np.arccos(cos)), math.degrees(math.atan2(0.015, 0.105)))
    assert np.allclose(np.abs(NAO.elbow_offset_angle), math.atan2(0.015, 0.105))
    zero = urdf.arm_points(np.zeros((1, 8)))[0]  # zero pose: arms straight forward, horizontal
    assert np.allclose(zero[0, :, 1], [0.098, 0.113, 0.113, 0.113]) and np.allclose(zero[:, :3, 2], 0.1)
    assert np.all(np.diff(zero[:, :, 0], axis=1) >= 0)


# ----------------------------------------------------------------------------
# (a) joint angles -> URDF FK -> TED dirvecs -> retarget -> the same angles
# ----------------------------------------------------------------------------

@pytest.mark.parametrize("seed", [0, 1, 2])
def test_round_trip_through_urdf_fk(urdf, seed):
    q = smooth_joint_trajectory(400, seed, NONSINGULAR)
    dv = dirvec_from_arm_axes(urdf.arm_axes(q))
    sk.check_ted_frame(dv)  # what we built really is TED-frame motion
    a = arm_angles(dv)
    err = wrapped_deg(a, q)
    assert err.max() < 1.0, err.max(axis=0)
    assert err.max() < 1e-6  # in fact exact


def test_proposed_closed_form_against_urdf_fk(urdf):
    """The closed form quoted in the issue, evaluated literally on URDF FK directions.

    With u = the upper-arm axis it is exact; with u = the line between the
    shoulder and elbow joint centres, roll = asin(u_y) is off by
    atan(15/105) = 8.13° (ElbowOffsetY), which is why the arm axis is matched.
    """
    q = smooth_joint_trajectory(300, 5, NONSINGULAR)
    ax = urdf.arm_axes(q)
    u, f = ax[:, :, 0], ax[:, :, 1]
    roll = np.arcsin(u[..., 1])
    pitch = np.arctan2(-u[..., 2], u[..., 0])
    out = np.empty((len(q), 2, 4))
    for arm, sign in ((0, -1.0), (1, 1.0)):
        def rz(a): return np.stack([np.cos(a), -np.sin(a), 0 * a, np.sin(a), np.cos(a), 0 * a,
                                    0 * a, 0 * a, 1 + 0 * a], -1).reshape(-1, 3, 3)
        def ry(a): return np.stack([np.cos(a), 0 * a, np.sin(a), 0 * a, 1 + 0 * a, 0 * a,
                                    -np.sin(a), 0 * a, np.cos(a)], -1).reshape(-1, 3, 3)
        fp = (rz(-roll[:, arm]) @ ry(-pitch[:, arm]) @ f[:, arm, :, None])[..., 0]
        elbow = sign * np.arccos(np.clip(fp[:, 0], -1, 1))
        yaw = np.arctan2(-fp[:, 2], -fp[:, 1]) if sign < 0 else np.arctan2(fp[:, 2], fp[:, 1])
        out[:, arm] = np.stack([pitch[:, arm], roll[:, arm], yaw, elbow], -1)
    assert wrapped_deg(out.reshape(-1, 8), q).max() < 1e-6
    pts = urdf.arm_points(q)
    c = pts[:, :, 1] - pts[:, :, 0]
    c /= np.linalg.norm(c, axis=-1, keepdims=True)
    delta = np.degrees(np.arcsin(c[..., 1]) - q[:, [1, 5]])
    off = math.degrees(math.atan2(0.015, 0.105))
    assert np.allclose(delta, [off, -off], atol=1e-9)


def test_round_trip_at_the_limits_and_stand_postures(urdf):
    J = NAO_ARM_JOINTS
    with open(resources.files("cospeech.assets").joinpath("nao_joints.json")) as f:
        postures = json.load(f)["postures_rad_qibullet"]
    q = np.array([[postures[p][n] for n in J] for p in ("Stand", "StandInit")])
    a = arm_angles(dirvec_from_arm_axes(urdf.arm_axes(q)))
    assert wrapped_deg(a, q).max() < 1e-6


# ----------------------------------------------------------------------------
# (b) retargeted human motion lands inside the limits and under the speeds
# ----------------------------------------------------------------------------

def assert_safe(traj, fps=15.0):
    a = traj.angles
    assert np.all(np.isfinite(a))
    assert np.all(a >= NAO.lower - 1e-12) and np.all(a <= NAO.upper + 1e-12)
    if len(a) > 1:
        speed = np.abs(np.diff(a, axis=0)) * fps
        assert np.all(speed <= VELOCITY_MARGIN * NAO.velocity + 1e-9)
        assert np.all(speed <= NAO.velocity)


def test_mean_pose_retargets_inside_limits(urdf):
    dv = np.repeat(sk.normalize_vectors(sk.MEAN_DIR_VEC[None]), 34, axis=0)
    traj = retarget(dv)
    assert_safe(traj)
    assert np.allclose(traj.angles, traj.angles[0])  # constant input -> constant command
    # the commanded pose points the robot's upper arms where the mean pose's point (roll/pitch not clamped)
    u = urdf.arm_axes(traj.angles[:1])[0, :, 0]
    mean = sk.normalize_vectors(sk.MEAN_DIR_VEC[None])[0].reshape(42, 3)
    for arm, side in ((0, "left"), (1, "right")):
        want = nao_to_ted(u[arm])
        got = mean[sk.BONE[f"{side}_shoulder", f"{side}_elbow"]]
        assert math.degrees(math.acos(np.clip(want @ got, -1, 1))) < 1.0


TORSO_HEAD = [sk.BONE["spine", "neck"], sk.BONE["neck", "left_shoulder"], sk.BONE["neck", "right_shoulder"]] + \
    list(range(sk.BONE["neck", "nose"], 42))


def human_like(T, seed, scale):
    """Smooth random motion near the mean pose; torso and head move 10x less than the limbs."""
    dv = smooth_dirvec(T, seed=seed, scale=scale).reshape(T, 42, 3)
    calm = smooth_dirvec(T, seed=seed + 100, scale=0.1 * scale).reshape(T, 42, 3)
    dv[:, TORSO_HEAD] = calm[:, TORSO_HEAD]
    return dv.reshape(T, 126)


@pytest.mark.parametrize("seed,scale", [(0, 0.3), (1, 0.3), (2, 0.6), (3, 1.0)])
def test_human_motion_inside_limits_and_speeds(seed, scale):
    dv = human_like(300, seed, scale)
    traj = retarget(dv)
    assert_safe(traj)
    assert np.array_equal(retarget(dv, check=False).angles, traj.angles)
    # streaming: 34-frame windows, each continuing from the last command of the previous
    prev, rows = None, []
    for s in range(0, 300, 34):
        w = retarget(dv[s:s + 34], prev=prev)
        assert_safe(w)
        if prev is not None:
            step = np.abs(w.angles[0] - prev) * 15
            assert np.all(step <= VELOCITY_MARGIN * NAO.velocity + 1e-9)
        prev = w.angles[-1]
        rows.append(w.angles)
    assert_safe(type(traj)(angles=np.concatenate(rows), times=np.arange(300) / 15))


def test_retargeted_motion_reproduces_reachable_directions(urdf):
    """Human motion that NAO can reach -> URDF FK of the command points the same way."""
    q = smooth_joint_trajectory(150, 7, NONSINGULAR)
    q = np.clip(q, NAO.lower + 0.05, NAO.upper - 0.05)
    dv = dirvec_from_arm_axes(urdf.arm_axes(q))
    traj = retarget(dv, smooth=False, limit_velocity=False)
    got = nao_to_ted(urdf.arm_axes(traj.angles))
    want = dv.reshape(-1, 42, 3)
    for arm, side in ((0, "left"), (1, "right")):
        bones = (sk.BONE[f"{side}_shoulder", f"{side}_elbow"], sk.BONE[f"{side}_elbow", f"{side}_wrist"])
        for seg, bone in enumerate(bones):
            cos = np.einsum("ti,ti->t", got[:, arm, seg], want[:, bone])
            assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 1e-4
