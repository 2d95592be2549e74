import json

import numpy as np
import pytest

from cospeech import io
from cospeech.errors import UserError
from conftest import smooth_dirvec


def test_motion_round_trip(tmp_path):
    dv = smooth_dirvec(40)
    p = io.save_motion(tmp_path / "m.npz", dv, fps=15, audio=np.zeros(10, np.float32))
    m = io.load_motion(p)
    assert m.dirvec.dtype == np.float32 and np.array_equal(m.dirvec, dv)
    assert m.fps == 15 and m.extra["audio"].shape == (10,)
    assert m.seconds == pytest.approx(40 / 15)
    assert [f.name for f in tmp_path.iterdir()] == ["m.npz"]  # no temp files left


@pytest.mark.parametrize("make,msg", [
    (lambda p: p.write_bytes(b"not a zip"), "not a readable"),
    (lambda p: np.savez(p, other=np.zeros(3)), "no 'dirvec'"),
    (lambda p: np.savez(p, dirvec=np.zeros((5, 126), np.float32)), "not unit vectors"),
    (lambda p: np.savez(p, dirvec=np.full((5, 126), np.nan, np.float32)), "NaN"),
    (lambda p: np.savez(p, dirvec=np.zeros((5, 120), np.float32)), r"\(T, 126\)"),
])
def test_bad_motion_files(tmp_path, make, msg):
    p = tmp_path / "bad.npz"
    make(p)
    with pytest.raises(UserError, match=msg):
        io.load_motion(p)


def test_missing_motion(tmp_path):
    with pytest.raises(UserError, match="no such"):
        io.load_motion(tmp_path / "nope.npz")


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with io.atomic_write(target) as f:
            f.write(b"partial")
            raise RuntimeError("boom")
    assert target.read_bytes() == b"old"
    assert [f.name for f in tmp_path.iterdir()] == ["out.bin"]
    with pytest.raises(UserError, match="does not exist"):
        with io.atomic_write(tmp_path / "nodir" / "x"):
            pass


def test_trajectory_round_trip(tmp_path):
    T = 20
    ang = np.random.default_rng(0).uniform(-1, 1, (T, 8))
    traj = io.Trajectory(angles=ang, times=np.arange(T) / 15)
    p = io.save_trajectory(tmp_path / "t.json", traj)
    d = json.loads(p.read_text())
    assert d["joints"] == list(io.NAO_ARM_JOINTS) and d["fps"] == 15 and len(d["angles"]) == T
    back = io.load_trajectory(p)
    assert np.allclose(back.angles, ang, atol=1e-6) and np.allclose(back.times, traj.times)


@pytest.mark.parametrize("content,msg", [
    ("{", "not JSON"),
    ("[]", "JSON object"),
    ('{"joints": [], "fps": 15}', "missing keys"),
    ('{"joints": ["a"], "fps": 15, "times": [0, 0], "angles": [[1], [2]]}', "increase"),
    ('{"joints": ["a"], "fps": 15, "times": [0], "angles": [[NaN]]}', "NaN"),
    ('{"joints": ["a", "b"], "fps": 15, "times": [0], "angles": [[1]]}', r"\(T, 2\)"),
])
def test_bad_trajectories(tmp_path, content, msg):
    p = tmp_path / "t.json"
    p.write_text(content)
    with pytest.raises(UserError, match=msg):
        io.load_trajectory(p)


def test_outputs_get_normal_permissions(tmp_path):
    import os
    p = io.save_motion(tmp_path / "m.npz", smooth_dirvec(5))
    mask = os.umask(0)
    os.umask(mask)
    assert (p.stat().st_mode & 0o777) == (0o666 & ~mask)
