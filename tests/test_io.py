import json
import os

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


# --- atomic_dir ---------------------------------------------------------------------------------

def _tree(root) -> dict:
    """``{relative path: file text}`` of every file under ``root`` (directories implied)."""
    return {str(p.relative_to(root)): p.read_text() for p in sorted(root.rglob("*")) if p.is_file()}


def test_atomic_dir_installs_a_new_directory_whole(tmp_path):
    out = tmp_path / "run"
    with io.atomic_dir(out) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".run.") and tmp.name.endswith(".tmp")
        (tmp / "sub").mkdir()
        (tmp / "sub" / "a.txt").write_text("a")
        (tmp / "b.txt").write_text("b")
        assert not out.exists()  # nothing at the target until the block ends
    assert _tree(out) == {"b.txt": "b", "sub/a.txt": "a"}
    assert [p.name for p in tmp_path.iterdir()] == ["run"]  # no temp directory left
    mask = os.umask(0)
    os.umask(mask)
    assert out.stat().st_mode & 0o777 == 0o777 & ~mask  # a normal new directory, not mkdtemp's 0700


@pytest.mark.parametrize("existing", ["error", "replace", "merge"])
def test_atomic_dir_leaves_nothing_when_the_block_fails(tmp_path, existing):
    out = tmp_path / "run"
    with pytest.raises(RuntimeError, match="boom"):
        with io.atomic_dir(out, existing=existing) as tmp:
            (tmp / "half.txt").write_text("half")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    out.mkdir()
    (out / "keep.txt").write_text("old")
    with pytest.raises(RuntimeError, match="boom"):
        with io.atomic_dir(out, existing=existing) as tmp:
            (tmp / "keep.txt").write_text("new")
            raise RuntimeError("boom")
    assert [p.name for p in tmp_path.iterdir()] == ["run"] and _tree(out) == {"keep.txt": "old"}


def test_atomic_dir_existing_target_error(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "old.txt").write_text("old")
    with pytest.raises(FileExistsError):
        with io.atomic_dir(out, existing="error") as tmp:
            (tmp / "new.txt").write_text("new")
    assert [p.name for p in tmp_path.iterdir()] == ["run"] and _tree(out) == {"old.txt": "old"}


def test_atomic_dir_existing_target_replace(tmp_path):
    out = tmp_path / "run"
    (out / "sub").mkdir(parents=True)
    (out / "sub" / "old.txt").write_text("old")
    (out / "other.txt").write_text("other")
    with io.atomic_dir(out, existing="replace") as tmp:
        (tmp / "new.txt").write_text("new")
        assert _tree(out) == {"other.txt": "other", "sub/old.txt": "old"}  # untouched while building
    assert _tree(out) == {"new.txt": "new"}  # the old directory is gone as a whole
    assert [p.name for p in tmp_path.iterdir()] == ["run"]


def test_atomic_dir_existing_target_merge_swaps_entries_in_order(tmp_path, monkeypatch):
    out = tmp_path / "run"
    (out / "figures").mkdir(parents=True)
    (out / "figures" / "stale.png").write_text("stale")
    (out / "metrics.json").write_text("old")
    (out / "notes.txt").write_text("mine")
    moved = []
    rename, replace = io.os.rename, io.os.replace
    monkeypatch.setattr(io.os, "rename", lambda a, b: (moved.append(io.Path(b).name), rename(a, b))[1])
    monkeypatch.setattr(io.os, "replace", lambda a, b: (moved.append(io.Path(b).name), replace(a, b))[1])
    with io.atomic_dir(out, existing="merge", order=("figures", "report.md", "metrics.json")) as tmp:
        (tmp / "figures").mkdir()
        (tmp / "figures" / "new.png").write_text("new")
        (tmp / "metrics.json").write_text("new")
    # figures/ swapped whole, metrics.json replaced last, the absent report.md skipped, notes.txt kept
    assert _tree(out) == {"figures/new.png": "new", "metrics.json": "new", "notes.txt": "mine"}
    assert [m for m in moved if m in ("figures", "metrics.json")][-2:] == ["figures", "metrics.json"]
    assert [p.name for p in tmp_path.iterdir()] == ["run"] and not [p for p in out.iterdir() if p.name.startswith(".")]


def test_atomic_dir_refuses_a_file_target_and_a_missing_parent(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(UserError, match="not a directory"):
        with io.atomic_dir(tmp_path / "f"):
            pass
    with pytest.raises(UserError, match="does not exist"):
        with io.atomic_dir(tmp_path / "missing" / "run"):
            pass
    with pytest.raises(ValueError):
        with io.atomic_dir(tmp_path / "run", existing="overwrite"):
            pass
    assert [p.name for p in tmp_path.iterdir()] == ["f"]
