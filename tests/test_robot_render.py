"""NAO arm forward kinematics (URDF offsets) and the robot rendering (pixels of real frames).

Torso frame: x forward, y left, z up, metres; angles in radians; 15 Hz.
"""

import math

import numpy as np
import pytest

import cospeech.cli as cli_mod
from cospeech.errors import UserError
from cospeech.io import Trajectory, save_motion, save_trajectory
from cospeech.robot.nao import REST_POSE
from cospeech.robot.render_robot import (RobotCanvas, project_robot, render_trajectory, render_trajectory_frame,
                                         robot_points)
from conftest import smooth_dirvec

UP = np.array([-math.pi / 2, 0.0, 0.0, -0.0349066, -math.pi / 2, 0.0, 0.0, 0.0349066])   # both arms raised
DOWN = np.array([math.pi / 2, 0.0, 0.0, -0.0349066, math.pi / 2, 0.0, 0.0, 0.0349066])   # both arms hanging


def test_fk_signs_follow_the_urdf():
    zero = robot_points(np.zeros(8))  # (2 arms, [shoulder, elbow, wrist, hand], xyz)
    assert np.allclose(zero[0, 0], [0, 0.098, 0.1]) and np.allclose(zero[1, 0], [0, -0.098, 0.1])
    reach = 0.105 + 0.05595 + 0.05775
    assert zero[0, 3, 0] == pytest.approx(reach) and zero[1, 3, 0] == pytest.approx(reach)  # straight forward
    assert zero[0, 1, 1] == pytest.approx(0.098 + 0.015)  # ElbowOffsetY, outward
    down, up = robot_points(DOWN), robot_points(UP)
    assert np.all(down[:, 2, 2] < 0.1 - 0.15) and np.all(up[:, 2, 2] > 0.1 + 0.15)  # +pitch lowers the arm
    side = np.zeros(8)
    side[1], side[5] = 1.3, -1.3  # LShoulderRoll > 0, RShoulderRoll < 0: both arms open sideways
    s = robot_points(side)
    assert s[0, 2, 1] > 0.2 and s[1, 2, 1] < -0.2
    bent = np.zeros(8)
    bent[3] = -1.5  # LElbowRoll < 0 folds the left forearm inwards (towards -y)
    assert robot_points(bent)[0, 2, 1] < robot_points(np.zeros(8))[0, 2, 1] - 0.04
    assert project_robot(zero, "front").shape == (2, 4, 2)
    with pytest.raises(UserError):
        robot_points(np.zeros(7))


def _panel(img, canvas, cell, view):
    """Pixel crop of one panel (rows top->bottom) and its vertical axis mapping (data z -> row)."""
    x0, y0, w, h = canvas.layout.panel_rect(cell, view)
    W, H = canvas.layout.size
    c0, c1 = int(x0 * W), int((x0 + w) * W)
    r0, r1 = int((1 - y0 - h) * H), int((1 - y0) * H)
    return img[r0:r1, c0:c1]


def _arm_rows(panel, colour):
    """Rows (0 = top) of pixels close to an arm colour."""
    rgb = np.array([int(colour[i:i + 2], 16) for i in (1, 3, 5)])
    close = np.abs(panel.astype(int) - rgb).sum(-1) < 60
    return np.nonzero(close)[0]


def test_frames_show_the_arms_where_the_trajectory_puts_them():
    from cospeech import render as R

    traj = Trajectory(np.stack([UP, DOWN, REST_POSE]), np.arange(3) / 15)
    canvas = RobotCanvas(traj.angles, human_positions=None)
    shoulder_row = None
    rows = {}
    for t, name in enumerate(("up", "down")):
        img = canvas.frame(t)
        for view in ("front", "side"):
            p = _panel(img, canvas, 0, view)
            blue = _arm_rows(p, R.COLOURS["left_arm"])
            red = _arm_rows(p, R.COLOURS["right_arm"])
            assert len(red) > 50, (name, view)
            if view == "front":
                assert len(blue) > 50
                # the robot's left arm is drawn on the viewer's right (as for the human)
                cols_b = np.nonzero(np.abs(p.astype(int) - [0x1F, 0x63, 0xC6]).sum(-1) < 60)[1]
                cols_r = np.nonzero(np.abs(p.astype(int) - [0xD0, 0x31, 0x2D]).sum(-1) < 60)[1]
                assert cols_b.mean() > p.shape[1] / 2 > cols_r.mean()
            rows[name, view] = red.mean()
        shoulder_row = p.shape[0] * (1 - (0.1 - (0.08 - 0.37)) / 0.74)  # z = 0.1 m in the panel
    for view in ("front", "side"):
        assert rows["up", view] < shoulder_row - 20 < shoulder_row + 20 < rows["down", view]


def test_render_mp4_beside_the_human_and_png(tmp_path):
    import imageio_ffmpeg

    human = smooth_dirvec(20)
    angles = np.linspace(DOWN, UP, 12)
    traj = Trajectory(angles, np.arange(12) / 15)
    out = render_trajectory(traj, tmp_path / "nao.mp4", human=human, audio=np.zeros(16000, np.float32),
                            progress=False)
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = next(reader)
    frames = [np.frombuffer(f, np.uint8).reshape(meta["size"][1], meta["size"][0], 3) for f in reader]
    assert len(frames) == 20 and meta["fps"] == 15  # covers the longer (human) track
    w = meta["size"][0]
    for f, arm_up in ((frames[0], False), (frames[11], True)):
        robot = f[:, w // 2:]  # the NAO cell is on the right
        red = np.nonzero(np.abs(robot.astype(int) - [0xD0, 0x31, 0x2D]).sum(-1) < 90)
        assert len(red[0]) > 50
        top = red[0].mean() < f.shape[0] * 0.4
        assert top == arm_up
        human_cell = f[:, : w // 2]
        assert (np.abs(human_cell.astype(int) - [0xD0, 0x31, 0x2D]).sum(-1) < 90).sum() > 50
    img = render_trajectory_frame(traj, 0)
    assert img.shape[1] == 640 and img.shape[0] % 16 == 0
    with pytest.raises(UserError, match="must end in"):
        render_trajectory(traj, tmp_path / "x.avi")


def test_cli_robot_render(tmp_path, monkeypatch):
    monkeypatch.setattr(cli_mod, "COMMANDS", ("robot",))
    traj = Trajectory(np.linspace(REST_POSE, UP, 6), np.arange(6) / 15)
    save_trajectory(tmp_path / "t.json", traj)
    save_motion(tmp_path / "h.npz", smooth_dirvec(6))
    assert cli_mod.main(["robot", "render", str(tmp_path / "t.json"), "--out", str(tmp_path / "f.png"),
                         "--motion", str(tmp_path / "h.npz"), "--frame", "5"]) == 0
    assert (tmp_path / "f.png").stat().st_size > 1000
    assert cli_mod.main(["robot", "render", str(tmp_path / "t.json"), "--out", str(tmp_path / "n.gif"),
                         "--quiet"]) == 0
    assert cli_mod.main(["robot", "render", str(tmp_path / "missing.json"), "--out", str(tmp_path / "n.mp4")]) == 2


def test_robot_package_imports_neither_training_nor_torch():
    import subprocess
    import sys

    code = ("import sys, cospeech.robot.nao, cospeech.robot.virtual, cospeech.robot.deploy, "
            "cospeech.robot.render_robot, cospeech.cli.robot; "
            "bad = [m for m in sys.modules if m.startswith('cospeech.training') or m == 'torch']; "
            "sys.exit(repr(bad) if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
