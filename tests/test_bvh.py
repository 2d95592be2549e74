"""BVH export/import: exact round trip, channel conventions, robustness."""

from __future__ import annotations

import time
import warnings

import numpy as np
import pytest

from cospeech import cli, skeleton
from cospeech.data import bvh
from cospeech.errors import UserError
from cospeech.io import save_motion
from conftest import smooth_motion as _smooth_motion


def smooth_motion(t: int = 60, seed: int = 0, amp: float = 0.3) -> np.ndarray:
    """A 60-frame smooth motion (the shared helper with this file's defaults)."""
    return _smooth_motion(t, seed, amp)


def rx(a):
    a = np.radians(a)
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def ry(a):
    a = np.radians(a)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def rz(a):
    a = np.radians(a)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


# ----------------------------------------------------------------------------
# Writer
# ----------------------------------------------------------------------------

def test_round_trip_smooth_motion(tmp_path):
    m = smooth_motion(90, seed=3)
    path = bvh.write_bvh(tmp_path / "m.bvh", m, fps=15)
    back = bvh.bvh_to_dirvec(path)
    assert back.shape == m.shape
    assert np.abs(back - m).max() < 1e-4


def test_round_trip_extreme_poses(tmp_path):
    """Bones opposite to the rest pose and along every axis (gimbal lock) stay exact."""
    rest = skeleton.normalize_vectors(skeleton.MEAN_DIR_VEC[None].astype(np.float64))
    axes = [np.tile(s * np.eye(3)[i], (1, skeleton.N_BONES)) for i in range(3) for s in (1, -1)]
    rng = np.random.default_rng(0)
    m = np.concatenate([rest, -rest, *axes, skeleton.normalize_vectors(rng.normal(size=(20, 126)))])
    back = bvh.bvh_to_dirvec(bvh.write_bvh(tmp_path / "x.bvh", m.astype(np.float32)))
    assert np.abs(back - m).max() < 1e-4


def test_export_hierarchy_and_header(tmp_path):
    m = smooth_motion(10)
    path = bvh.write_bvh(tmp_path / "m.bvh", m, fps=30, scale=50.0)
    b = bvh.read_bvh(path)
    # 43 joints + one intermediate per child bone of neck (3), nose (2), wrists (5 + 5)
    assert len(b.names) == 43 + 15
    assert b.names[0] == "spine" and b.parents[0] == -1
    assert b.channels[0] == bvh.ROOT_CHANNELS
    assert all(c == bvh.JOINT_CHANNELS for c in b.channels[1:])
    assert "left_wrist__left_index1" in b.names and "neck__nose" in b.names
    mid = b.index("left_wrist__left_index1")
    assert b.names[b.parents[mid]] == "left_wrist" and np.all(b.offsets[mid] == 0)
    assert b.frames.shape == (10, 6 + 3 * 57)
    assert b.fps == pytest.approx(30, rel=1e-6)
    # Y-up: the neck sits above the spine; offsets are bone length x scale
    neck = b.index("neck")
    assert b.offsets[neck, 1] > 0
    assert np.linalg.norm(b.offsets[neck]) == pytest.approx(skeleton.LENGTHS[0] * 50, rel=1e-5)
    # the subject's left shoulder is at +x, forward is +z (nose in front of the neck)
    pos = bvh.forward_kinematics(b)
    assert pos[0, b.index("left_shoulder"), 0] > pos[0, b.index("right_shoulder"), 0]
    assert pos[0, b.index("nose"), 2] > pos[0, neck, 2]


def test_positions_match_skeleton_fk(tmp_path):
    m = smooth_motion(20, seed=5)
    b = bvh.read_bvh(bvh.write_bvh(tmp_path / "m.bvh", m, scale=100.0))
    got = bvh.forward_kinematics(b)[:, [b.index(n) for n in skeleton.JOINT_NAMES]] @ bvh.TED_TO_BVH
    want = skeleton.dirvec_to_positions(m) * 100.0
    assert np.abs(got - want).max() < 1e-3  # BVH units (~cm); 6 decimals in the file


def test_write_rejects_bad_input(tmp_path):
    with pytest.raises(UserError):
        bvh.write_bvh(tmp_path / "a.bvh", np.zeros((5, 12)))
    bad = smooth_motion(5)
    bad[2, 7] = np.nan
    with pytest.raises(UserError):
        bvh.write_bvh(tmp_path / "a.bvh", bad)
    with pytest.raises(UserError):
        bvh.write_bvh(tmp_path / "a.bvh", smooth_motion(5), fps=0)
    assert not list(tmp_path.iterdir())


# ----------------------------------------------------------------------------
# Reader: conventions
# ----------------------------------------------------------------------------

HAND_BVH = """HIERARCHY
ROOT r
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation
  JOINT a
  {
    OFFSET 1 0 0
    CHANNELS 3 Yrotation Xrotation Zrotation
    End Site
    {
      OFFSET 0 2 0
    }
  }
  JOINT b {
    OFFSET 0 0 5
    CHANNELS 6 Zrotation Yposition Xposition Zposition Xrotation Yrotation
    End Site
    {
      OFFSET 1 0 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.04
10 20 30 90 90 0   90 90 0   0 7 8 9 0 0
0 0 0 0 0 0   0 0 0   90 -1 -2 -3 0 0
"""


def test_hand_made_channel_orders(tmp_path):
    """XYZ root and YXZ joint: R = R1·R2·R3 in file order, positions replace offsets."""
    path = tmp_path / "hand.bvh"
    path.write_text(HAND_BVH)
    b = bvh.read_bvh(path)
    assert b.names == ["r", "a", "b"]
    assert list(b.parents) == [-1, 0, 0]
    assert b.channels[1] == ("Yrotation", "Xrotation", "Zrotation")
    assert b.fps == pytest.approx(25)
    pos = bvh.forward_kinematics(b, end_sites=True)
    assert pos.shape == (2, 5, 3)
    root = np.array([10.0, 20, 30])
    # by hand: Rx(90)·Ry(90) takes x to -z and then to +y
    np.testing.assert_allclose(pos[0, 0], root, atol=1e-9)
    np.testing.assert_allclose(pos[0, 1], root + [0, 1, 0], atol=1e-9)
    # a's end site: Rx90·Ry90 · Ry90·Rx90 · (0,2,0) = Rx90·Ry90·(2,0,0) = (0,2,0)
    np.testing.assert_allclose(pos[0, 3], root + [0, 3, 0], atol=1e-9)
    # b's position channels (X=8, Y=7, Z=9) replace its OFFSET, rotated by the root
    r_root = rx(90) @ ry(90) @ rz(0)
    np.testing.assert_allclose(pos[0, 2], root + r_root @ [8, 7, 9], atol=1e-9)
    # frame 1: identity root, b rotated Rz(90): its end site (1,0,0) -> (0,1,0)
    np.testing.assert_allclose(pos[1, 2], [-2, -1, -3], atol=1e-9)
    np.testing.assert_allclose(pos[1, 4], [-2, 0, -3], atol=1e-9)
    np.testing.assert_allclose(pos[1, 3], [1, 2, 0], atol=1e-9)


def test_euler_convention_matches_matrices():
    """A random ZXY triple through the reader equals Rz·Rx·Ry applied to the offset."""
    rng = np.random.default_rng(1)
    ang = rng.uniform(-180, 180, size=3)
    text = ("HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n"
            "JOINT c\n{\nOFFSET 1 2 3\nCHANNELS 0\nEnd Site\n{\nOFFSET 0 0 0\n}\n}\n}\n"
            f"MOTION\nFrames: 1\nFrame Time: 0.1\n{ang[0]} {ang[1]} {ang[2]}\n")
    pos = bvh.forward_kinematics(bvh.parse_bvh(text))
    np.testing.assert_allclose(pos[0, 1], rz(ang[0]) @ rx(ang[1]) @ ry(ang[2]) @ [1, 2, 3], atol=1e-9)


# ----------------------------------------------------------------------------
# Reader: robustness
# ----------------------------------------------------------------------------

def small_bvh(frames: str, declared: int) -> str:
    return ("HIERARCHY\nROOT r\n{\n\tOFFSET 0 0 0\n\tCHANNELS 3 Xposition Yposition Zposition\n"
            "\tEnd Site\n\t{\n\t\tOFFSET 0 1 0\n\t}\n}\n"
            f"MOTION\nFrames: {declared}\nFrame Time: 0.0333333\n{frames}")


def test_frames_count_larger_than_data_warns_and_uses_lines():
    text = small_bvh("1 2 3\n4 5 6\n", declared=10 ** 9)
    with pytest.warns(UserWarning, match="Frames"):
        b = bvh.parse_bvh(text)
    np.testing.assert_array_equal(b.frames, [[1, 2, 3], [4, 5, 6]])


def test_more_lines_than_declared_uses_declared():
    with pytest.warns(UserWarning, match="first 1"):
        b = bvh.parse_bvh(small_bvh("1 2 3\n4 5 6\n", declared=1))
    assert b.n_frames == 1


def test_stray_trailing_line_and_blank_lines_ignored():
    text = small_bvh("1 2 3\n\n   \n4 5 6   \n\n.0\n\n", declared=2)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        b = bvh.parse_bvh(text)
    np.testing.assert_array_equal(b.frames, [[1, 2, 3], [4, 5, 6]])
    assert any("trailing" in str(w.message) for w in caught)


def test_windows_line_endings_and_bom(tmp_path):
    p = tmp_path / "crlf.bvh"
    p.write_bytes(b"\xef\xbb\xbf" + small_bvh("1 2 3\n", 1).replace("\n", "\r\n").encode())
    assert bvh.read_bvh(p).frames.tolist() == [[1, 2, 3]]


GOOD = small_bvh("1 2 3\n4 5 6\n", 2)


@pytest.mark.parametrize("text, match", [
    (small_bvh("1 2 3\n4 5\n7 8 9\n", 3), "line 15: frame has 2 values"),
    (small_bvh("1 2 3\n4 5 6 7\n", 2), "line 15"),
    (small_bvh("1 nan 3\n", 1), "line 14: non-finite"),
    (small_bvh("1 inf 3\n", 1), "non-finite"),
    (small_bvh("1 1e999 3\n", 1), "non-finite"),
    (small_bvh("1 x 3\n", 1), "line 14"),
    (GOOD.replace("Zposition", "Wposition"), "line 5: unknown channel"),
    (GOOD.replace("CHANNELS 3", "CHANNELS 4"), "CHANNELS says 4"),
    (GOOD.replace("Yposition", "Xposition"), "repeated channel"),
    (GOOD.replace("OFFSET 0 0 0", "OFFSET 0 0"), "OFFSET needs 3"),
    (GOOD.replace("OFFSET 0 0 0", "OFFSET 0 zero 0"), "not numbers"),
    (GOOD.replace("OFFSET 0 0 0", "OFFSET 0 nan 0"), "finite"),
    (GOOD.split("MOTION")[0], "missing MOTION"),
    (GOOD[:GOOD.index("\tEnd Site")], "truncated hierarchy"),
    (GOOD.replace("HIERARCHY", "HIERARCH"), "starts with HIERARCHY"),
    ("", "starts with HIERARCHY"),
    (GOOD.replace("Frame Time: 0.0333333", "Frame Time: -1"), "positive"),
    (GOOD.replace("Frame Time: 0.0333333", "Frame Time: 0"), "positive"),
    (GOOD.replace("Frames: 2", "Frames: -2"), "non-negative integer"),
    (GOOD.replace("Frames: 2", "Frame: 2"), "Frames"),
    (GOOD.replace("MOTION\nFrames: 2\nFrame Time: 0.0333333\n1 2 3\n4 5 6\n", "MOTION\nFrames: 2\n"),
     "Frame Time"),
    (GOOD.replace("}\nMOTION", "}\n}\nMOTION"), "unmatched"),
    (GOOD.replace("ROOT r\n{", "ROOT r\n"), "expected '{'"),
    (GOOD.replace("ROOT r", "JOINT r"), "inside a joint"),
    (GOOD.replace("\tOFFSET 0 0 0\n", ""), "has no OFFSET"),
    (GOOD.replace("\t\tOFFSET 0 1 0\n", "\t\tCHANNELS 1 Xrotation\n"), "inside a joint"),
    (GOOD.replace("CHANNELS 3 Xposition Yposition Zposition", "CHANNELS 0"), "no channels"),
    (GOOD.replace("ROOT r", "FOO r"), "unexpected 'FOO'"),
])
def test_malformed_files_raise_user_error(text, match):
    with pytest.raises(UserError, match=match):
        bvh.parse_bvh(text)


def test_read_errors(tmp_path):
    with pytest.raises(UserError, match="no such BVH"):
        bvh.read_bvh(tmp_path / "missing.bvh")
    p = tmp_path / "bin.bvh"
    p.write_bytes(bytes(range(256)) * 8)
    with pytest.raises(UserError):
        bvh.read_bvh(p)
    p.write_text(GOOD)
    with pytest.raises(UserError, match="not a cospeech BVH export"):
        bvh.bvh_to_dirvec(p)


def test_deep_nesting_does_not_recurse():
    depth = 5000
    parts = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
    for i in range(1, depth):
        parts += [f"JOINT j{i}", "{", "OFFSET 0 1 0", "CHANNELS 0"]
    parts += ["End Site", "{", "OFFSET 0 1 0", "}"] + ["}"] * depth
    parts += ["MOTION", "Frames: 1", "Frame Time: 0.1", "0 0 0"]
    b = bvh.parse_bvh("\n".join(parts))
    pos = bvh.forward_kinematics(b)
    assert pos.shape == (1, depth, 3) and pos[0, -1, 1] == pytest.approx(depth - 1)


def test_fuzzed_files_parse_or_raise_user_error(tmp_path):
    """Truncations and byte mutations of a real export: UserError or success, quickly."""
    text = bvh.write_bvh(tmp_path / "m.bvh", smooth_motion(4)).read_text()
    rng = np.random.default_rng(0)
    junk = ["", "{", "}", "nan", "-", "1e400", "JOINT", "End Site", "\n", "CHANNELS 9", "\x00", "MOTION"]
    t0 = time.perf_counter()
    for i in range(300):
        if i % 3 == 0:
            mutated = text[:rng.integers(0, len(text))]
        else:
            cut = int(rng.integers(0, len(text)))
            mutated = text[:cut] + junk[rng.integers(len(junk))] + text[cut + int(rng.integers(0, 8)):]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                b = bvh.parse_bvh(mutated)
            except UserError:
                continue
        assert np.all(np.isfinite(b.frames))
        bvh.forward_kinematics(b)
    assert time.perf_counter() - t0 < 60


# ----------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------

@pytest.fixture
def only_my_commands(monkeypatch):
    """Build the CLI from just render/export, independent of other subcommands' state."""
    monkeypatch.setattr(cli, "COMMANDS", ("render", "export"))


def test_cli_export(tmp_path, only_my_commands, capsys):
    m = smooth_motion(30, seed=2)
    src = save_motion(tmp_path / "m.npz", m, fps=15)
    out = tmp_path / "m.bvh"
    assert cli.main(["export", str(src), "--out", str(out)]) == 0
    assert np.abs(bvh.bvh_to_dirvec(out) - m).max() < 1e-4
    assert bvh.read_bvh(out).fps == pytest.approx(15, rel=1e-6)


@pytest.mark.parametrize("args", [
    ["missing.npz", "--out", "x.bvh"],
    ["m.npz", "--out", "x.txt"],
    ["m.npz", "--out", "nodir/x.bvh"],
    ["junk.npz", "--out", "x.bvh"],
])
def test_cli_export_errors(tmp_path, only_my_commands, monkeypatch, capsys, args):
    monkeypatch.chdir(tmp_path)
    save_motion(tmp_path / "m.npz", smooth_motion(5))
    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    before = set(tmp_path.iterdir())
    assert cli.main(["export", *args]) == 2
    assert "error" in capsys.readouterr().err
    assert set(tmp_path.iterdir()) == before
