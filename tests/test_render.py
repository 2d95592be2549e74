"""Stick-figure rendering: MP4/GIF/PNG outputs, layout, orientation, CLI errors."""

from __future__ import annotations

import re
import subprocess

import imageio_ffmpeg
import numpy as np
import pytest
from PIL import Image

from cospeech import cli, render, skeleton
from cospeech.errors import UserError
from cospeech.render.video import gif_durations
from cospeech.io import save_motion
from conftest import smooth_motion

REST = skeleton.normalize_vectors(skeleton.MEAN_DIR_VEC[None]).astype(np.float32)


def ffmpeg_info(path) -> tuple[int, str]:
    """Decode ``path`` fully with the bundled ffmpeg; (return code, stderr)."""
    r = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(path), "-f", "null", "-"],
                       capture_output=True, text=True, timeout=120)
    return r.returncode, r.stderr


def decoded_frames(stderr: str) -> int:
    return int(re.findall(r"frame=\s*(\d+)", stderr)[-1])


@pytest.fixture
def only_my_commands(monkeypatch):
    """Build the CLI from just render/export, independent of other subcommands' state."""
    monkeypatch.setattr(cli, "COMMANDS", ("render", "export"))


# ----------------------------------------------------------------------------
# Library
# ----------------------------------------------------------------------------

def test_mp4_with_audio(tmp_path):
    m = smooth_motion(18)
    sr = 16000
    audio = 0.2 * np.sin(2 * np.pi * 220 * np.arange(3 * sr) / sr).astype(np.float32)  # longer: trimmed
    out = render.render_video(m, tmp_path / "a.mp4", audio=audio, sr=sr, progress=False)
    rc, err = ffmpeg_info(out)
    assert rc == 0, err
    assert decoded_frames(err) == 18
    assert re.search(r"Video: h264.*yuv420p", err) and "Audio: aac" in err
    assert imageio_ffmpeg.count_frames_and_secs(str(out))[0] == 18
    assert [p.name for p in tmp_path.iterdir()] == ["a.mp4"]


def test_mp4_grid_without_audio(tmp_path):
    motions = [smooth_motion(12, seed=i) for i in range(3)] + [smooth_motion(5, seed=9)]
    out = render.render_video(motions, tmp_path / "g.mp4", labels=["real", "ours", "wrong", "prior"],
                              title="speaker 3", progress=False)
    rc, err = ffmpeg_info(out)
    assert rc == 0 and decoded_frames(err) == 12  # the short motion holds its last frame
    assert "Audio:" not in err
    w, h = render.Layout(4, True).size
    assert f"{w}x{h}" in err


def test_gif_frames_and_timing(tmp_path):
    out = render.render_video([smooth_motion(15), smooth_motion(15, 1)], tmp_path / "a.gif",
                              labels=["a", "b"], fps=15, progress=False)
    with Image.open(out) as im:
        assert im.n_frames == 15
        total = 0
        for k in range(im.n_frames):
            im.seek(k)
            total += im.info["duration"]
        assert im.size == render.Layout(2, False).size
    assert total == pytest.approx(1000, abs=10)  # 15 frames at 15 Hz = 1 s


def test_gif_durations_track_the_clock():
    d = gif_durations(45, 15)
    assert all(x % 10 == 0 and x > 0 for x in d)
    assert abs(sum(d) - 3000) <= 10


def test_frame_layout_padding_and_labels():
    short, long_ = smooth_motion(5, 1), smooth_motion(12, 2)
    labels = ["real", "ours", "wrong", "prior"]
    img = render.render_frame([short, long_, long_, short], t=11, labels=labels)
    w, h = render.Layout(4, False).size
    assert img.shape == (h, w, 3) and img.dtype == np.uint8
    assert h % 16 == 0 and w % 16 == 0
    held = np.concatenate([short, np.repeat(short[-1:], 7, axis=0)])
    same = render.render_frame([held, long_, long_, held], t=11, labels=labels)
    np.testing.assert_array_equal(img, same)
    unlabelled = render.render_frame([short, long_, long_, short], t=11)
    assert not np.array_equal(img, unlabelled)


def colour_mask(img: np.ndarray, hex_colour: str, tol: int = 40) -> np.ndarray:
    rgb = np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)])
    return np.abs(img.astype(int) - rgb).sum(-1) < tol


def test_front_view_orientation():
    """Front view: the subject's left arm (blue) on the viewer's right, head above the hands."""
    img = render.render_frame(REST)
    front = img[:, :render.PANEL_PX]
    left = np.argwhere(colour_mask(front, render.COLOURS["left_arm"]))
    right = np.argwhere(colour_mask(front, render.COLOURS["right_arm"]))
    head = np.argwhere(colour_mask(front, "#f3efe8", tol=8))
    assert len(left) > 50 and len(right) > 50 and len(head) > 200
    assert left[:, 1].mean() > right[:, 1].mean()
    assert head[:, 0].mean() < min(left[:, 0].mean(), right[:, 0].mean())


def test_side_view_faces_right():
    """Side view: forearms point forward (−z in the TED frame) = to the right of the elbows."""
    pos = skeleton.dirvec_to_positions(REST)[0]
    side = render.project(pos, "side")
    e, w = skeleton.JOINT["right_elbow"], skeleton.JOINT["right_wrist"]
    assert side[w, 0] > side[e, 0]
    assert side[skeleton.JOINT["nose"], 1] > side[skeleton.JOINT["spine"], 1]
    front = render.project(pos, "front")
    assert front[skeleton.JOINT["left_shoulder"], 0] > front[skeleton.JOINT["right_shoulder"], 0]


def test_fingers_are_not_sub_pixel():
    img = render.render_frame(REST)
    fingers = colour_mask(img, render.COLOURS["right_fingers"], tol=60)
    assert fingers.sum() > 40


def test_axis_limits_fixed_over_clip():
    """Limits depend on the whole clip, so every frame shares them (no autoscale jitter)."""
    m = smooth_motion(30, amp=0.4)
    pos = render.motions_to_positions([m])
    lim = render.axis_limits(pos)
    for v in ("front", "side"):
        (x0, x1), (y0, y1) = lim[v]
        p = render.project(pos.reshape(-1, 3), v)
        assert x0 < p[:, 0].min() and p[:, 0].max() < x1 and y0 < p[:, 1].min() and p[:, 1].max() < y1
        assert x1 - x0 == pytest.approx(y1 - y0)
    assert lim["front"][0][1] - lim["front"][0][0] == pytest.approx(lim["side"][0][1] - lim["side"][0][0])


def test_png(tmp_path):
    out = render.save_frame_png([REST, smooth_motion(3)], tmp_path / "f.png", t=2, labels=["a", "b"])
    with Image.open(out) as im:
        assert im.format == "PNG" and im.size == render.Layout(2, False).size


def test_bad_inputs_leave_nothing(tmp_path, monkeypatch):
    bad = smooth_motion(6)
    bad[3, 0] = np.nan
    with pytest.raises(UserError):
        render.render_video(bad, tmp_path / "x.mp4", progress=False)
    with pytest.raises(UserError):
        render.render_video(np.zeros((4, 12)), tmp_path / "x.gif", progress=False)
    with pytest.raises(UserError):
        render.render_video(smooth_motion(3), tmp_path / "x.avi", progress=False)
    with pytest.raises(UserError, match="labels"):
        render.render_video([smooth_motion(3)] * 2, tmp_path / "x.gif", labels=["one"], progress=False)
    with pytest.raises(UserError):
        render.render_video(smooth_motion(3), tmp_path / "x.mp4", audio=np.array([np.inf]), progress=False)
    # an encoder failure midway: the temp file is removed, no output appears
    monkeypatch.setattr(imageio_ffmpeg, "get_ffmpeg_exe", lambda: "false")
    with pytest.raises((RuntimeError, OSError)):
        render.render_video(smooth_motion(40), tmp_path / "x.mp4", progress=False)
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------

def test_cli_render_grid_gif_resamples(tmp_path, only_my_commands):
    a = save_motion(tmp_path / "a.npz", smooth_motion(10), fps=15)
    b = save_motion(tmp_path / "b.npz", smooth_motion(39, 1), fps=30)  # 39 frames at 30 Hz -> 20 at 15 Hz
    out = tmp_path / "v.gif"
    assert cli.main(["render", str(a), str(b), "--out", str(out), "--labels", "real,ours", "--quiet"]) == 0
    with Image.open(out) as im:
        assert im.n_frames == 20


def test_cli_render_embedded_audio(tmp_path, only_my_commands):
    sr = 16000
    audio = (0.1 * np.sin(np.arange(sr) / sr * 2 * np.pi * 300)).astype(np.float32)
    a = save_motion(tmp_path / "a.npz", smooth_motion(15), fps=15, audio=audio, sr=np.int32(sr))
    out = tmp_path / "v.mp4"
    assert cli.main(["render", str(a), "--out", str(out), "--quiet"]) == 0
    rc, err = ffmpeg_info(out)
    assert rc == 0 and "Audio: aac" in err and decoded_frames(err) == 15


def test_cli_render_wav_audio(tmp_path, only_my_commands):
    import soundfile
    sr = 22050
    soundfile.write(tmp_path / "s.wav", np.zeros(sr // 2, np.float32), sr)
    a = save_motion(tmp_path / "a.npz", smooth_motion(8), fps=15)
    out = tmp_path / "v.mp4"
    assert cli.main(["render", str(a), "--out", str(out), "--audio", str(tmp_path / "s.wav"), "--quiet"]) == 0
    rc, err = ffmpeg_info(out)
    assert rc == 0 and "Audio: aac" in err


@pytest.mark.parametrize("args, message", [
    (["a.npz", "--out", "v.avi"], "must end in"),
    (["missing.npz", "--out", "v.mp4"], "no such motion file"),
    (["junk.npz", "--out", "v.mp4"], "not a readable"),
    (["a.npz", "b.npz", "--out", "v.gif", "--labels", "real,ours,wrong"], "--labels has 3 label"),
    (["a.npz", "--out", "nodir/v.mp4"], "does not exist"),
    (["a.npz", "--out", "v.mp4", "--audio", "missing.wav"], "no such audio"),
    (["a.npz", "--out", "v.mp4", "--audio", "junk.npz"], "not a readable audio"),
])
def test_cli_render_errors(tmp_path, only_my_commands, monkeypatch, capsys, args, message):
    monkeypatch.chdir(tmp_path)
    save_motion(tmp_path / "a.npz", smooth_motion(4))
    save_motion(tmp_path / "b.npz", smooth_motion(4, 1))
    (tmp_path / "junk.npz").write_bytes(b"garbage, not a zip")
    before = set(tmp_path.iterdir())
    assert cli.main(["render", *args, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert set(tmp_path.iterdir()) == before
