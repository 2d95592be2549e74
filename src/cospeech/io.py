"""File formats shared by every tool, and atomic writes.

Motion file (``.npz``)
    ``dirvec``: float32 (T, 126) unit direction vectors in the TED frame
    (not mean-subtracted); ``fps``: scalar frame rate (15 inside the
    toolkit).  Optional extra arrays are kept (e.g. ``audio``, ``sr``).

Robot trajectory (``.json``)
    ``{"joints": [8 names], "fps": 15, "times": [T floats, s],
    "angles": [[8 floats], ...]}`` in radians, joint order
    :data:`NAO_ARM_JOINTS`.

Every writer goes through :func:`atomic_write`: data land in a temporary
file in the target directory and are renamed into place, so a crash never
leaves a partial output file.  A whole directory (a report, a tuned run, a
capture session) is built with :func:`atomic_dir` and installed the same way.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import FPS
from .errors import UserError
from .skeleton import DIM

NAO_ARM_JOINTS: tuple[str, ...] = (
    "LShoulderPitch", "LShoulderRoll", "LElbowYaw", "LElbowRoll",
    "RShoulderPitch", "RShoulderRoll", "RElbowYaw", "RElbowRoll",
)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _umask_mode() -> int:
    return 0o666 & ~_umask()


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb"):
    """Open a temp file next to ``path``; rename it onto ``path`` on success."""
    path = Path(path)
    if not path.parent.exists():
        raise UserError(f"output directory does not exist: {path.parent}")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _umask_mode())  # mkstemp makes 0600; outputs get normal permissions
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_path(path: str | os.PathLike):
    """Context manager yielding a temp *path* (for writers that want a filename).

    The temp name keeps ``path``'s suffix so format-sniffing writers (ffmpeg,
    PIL) behave; it is renamed onto ``path`` when the block succeeds.
    """
    path = Path(path)

    @contextlib.contextmanager
    def _cm():
        if not path.parent.exists():
            raise UserError(f"output directory does not exist: {path.parent}")
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix or ".tmp",
                                   dir=path.parent)
        os.close(fd)
        try:
            yield Path(tmp)
            os.chmod(tmp, _umask_mode())
            os.replace(tmp, path)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            raise
    return _cm()


def fsync_dir(path: str | os.PathLike) -> None:
    """fsync a directory, so renames and new entries in it survive a crash."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


#: What :func:`atomic_dir` does when its target already exists.
EXISTING = ("error", "replace", "merge")


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike, *, existing: str = "error", order: Sequence[str] | None = None,
               prefix: str | None = None) -> Iterator[Path]:
    """Build a directory under a temporary name beside ``path``; install it at ``path`` when the block succeeds.

    ``with atomic_dir(out) as tmp: (tmp / "a.json").write_text(...)``.  The
    temporary directory (``<prefix>XXXXXXXX.tmp`` in ``path``'s parent;
    ``prefix`` defaults to ``.<name>.``) gets the normal permissions of a new
    directory (umask), is fsynced and then installed:

    * ``path`` absent: renamed to ``path`` (one atomic rename);
    * ``existing="error"``: a :class:`FileExistsError` when ``path`` exists;
    * ``existing="replace"``: the old ``path`` is renamed aside, the new one
      renamed in, then the old one removed (``path`` is never missing for
      longer than between two renames, never partial);
    * ``existing="merge"``: each top-level entry of the new directory (in
      ``order`` if given, else sorted by name) replaces the entry of the same
      name in ``path`` by rename — a directory is swapped whole — and other
      entries of ``path`` are left alone; list last the entry whose
      presence marks a complete result.

    If the block or the install raises, the temporary directory is removed
    and ``path`` is as it was (for "merge": the entries swapped before the
    error stay swapped).  The parent directory must exist (UserError).
    """
    path = Path(path)
    if existing not in EXISTING:
        raise ValueError(f"existing must be one of {EXISTING}, got {existing!r}")
    if not path.parent.is_dir():
        raise UserError(f"output directory does not exist: {path.parent}")
    if path.exists() and not path.is_dir():
        raise UserError(f"{path} exists and is not a directory")
    tmp = Path(tempfile.mkdtemp(prefix=prefix or f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes 0700
        yield tmp
        fsync_dir(tmp)
        _install_dir(tmp, path, existing, order)
        fsync_dir(path.parent)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _install_dir(tmp: Path, path: Path, existing: str, order: Sequence[str] | None) -> None:
    """Move the finished ``tmp`` to ``path`` by :func:`atomic_dir`'s rule for ``existing``."""
    if not path.exists():
        os.rename(tmp, path)
        return
    if existing == "error":
        raise FileExistsError(path)
    if existing == "replace":
        old = Path(tempfile.mkdtemp(prefix=f".{path.name}.old.", dir=path.parent))
        try:
            os.rename(path, old / path.name)
            try:
                os.rename(tmp, path)
            except BaseException:
                os.rename(old / path.name, path)  # put the old one back
                raise
        finally:
            shutil.rmtree(old, ignore_errors=True)
        return
    for name in (order if order is not None else sorted(os.listdir(tmp))):
        src, dst = tmp / name, path / name
        if not os.path.lexists(src):
            continue
        if src.is_dir() and not src.is_symlink():
            old = None
            if os.path.lexists(dst):
                old = Path(tempfile.mkdtemp(prefix=f".{name}.old.", dir=path))
                os.rename(dst, old / name)
            os.rename(src, dst)
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(src, dst)


# ----------------------------------------------------------------------------
# Motion files
# ----------------------------------------------------------------------------

@dataclass
class Motion:
    """A motion clip: ``dirvec`` (T, 126) unit vectors at ``fps`` Hz."""

    dirvec: np.ndarray
    fps: float = FPS
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        self.dirvec = validate_dirvec(self.dirvec)
        if not (math.isfinite(self.fps) and self.fps > 0):
            raise UserError(f"fps must be a positive number, got {self.fps}")

    @property
    def seconds(self) -> float:
        return len(self.dirvec) / self.fps


def validate_dirvec(dirvec, *, what: str = "dirvec", tol: float = 1e-3) -> np.ndarray:
    """Check a (T, 126) array of finite unit vectors; return it as float32."""
    a = np.asarray(dirvec)
    if a.ndim != 2 or a.shape[1] != DIM:
        raise UserError(f"{what} must be (T, {DIM}), got shape {a.shape}")
    if len(a) == 0:
        raise UserError(f"{what} has no frames")
    if not np.issubdtype(a.dtype, np.floating):
        raise UserError(f"{what} must be floating point, got {a.dtype}")
    if not np.all(np.isfinite(a)):
        raise UserError(f"{what} contains NaN or infinite values")
    norms = np.linalg.norm(a.reshape(len(a), -1, 3).astype(np.float64), axis=-1)
    bad = np.abs(norms - 1.0) > tol
    if bad.any():
        t, b = np.argwhere(bad)[0]
        raise UserError(f"{what} is not unit vectors (frame {t}, bone {b}: norm {norms[t, b]:.3f}); "
                        "is it mean-subtracted?")
    return a.astype(np.float32, copy=False)


def save_motion(path, dirvec, fps: float = FPS, **extra) -> Path:
    """Write a motion ``.npz`` atomically; returns the path."""
    m = Motion(dirvec, float(fps))
    path = Path(path)
    if path.suffix != ".npz":
        raise UserError(f"motion files end in .npz, got {path.name}")
    with atomic_write(path) as f:
        np.savez(f, dirvec=m.dirvec, fps=np.float32(m.fps), **extra)
    return path


def load_motion(path) -> Motion:
    """Read and validate a motion ``.npz``."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"no such motion file: {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as e:  # zipfile / pickle / format errors
        raise UserError(f"{path}: not a readable .npz motion file ({type(e).__name__}: {e})") from None
    if "dirvec" not in data:
        raise UserError(f"{path}: no 'dirvec' array (has: {', '.join(data) or 'nothing'})")
    fps = float(data.pop("fps", FPS))
    dirvec = validate_dirvec(data.pop("dirvec"), what=f"{path.name}: dirvec")
    return Motion(dirvec, fps, extra=data)


# ----------------------------------------------------------------------------
# Robot trajectories
# ----------------------------------------------------------------------------

@dataclass
class Trajectory:
    """NAO arm trajectory: ``angles`` (T, 8) radians at ``times`` (T,) seconds."""

    angles: np.ndarray
    times: np.ndarray
    fps: float = FPS
    joints: tuple[str, ...] = NAO_ARM_JOINTS

    def __post_init__(self):
        self.angles = np.asarray(self.angles, dtype=np.float64)
        self.times = np.asarray(self.times, dtype=np.float64)
        self.joints = tuple(self.joints)
        if self.angles.ndim != 2 or self.angles.shape[1] != len(self.joints):
            raise UserError(f"angles must be (T, {len(self.joints)}), got {self.angles.shape}")
        if self.times.shape != (len(self.angles),):
            raise UserError("times and angles disagree in length")
        if not (np.all(np.isfinite(self.angles)) and np.all(np.isfinite(self.times))):
            raise UserError("trajectory contains NaN or infinite values")
        if len(self.times) > 1 and np.any(np.diff(self.times) <= 0):
            raise UserError("trajectory times must increase strictly")

    @classmethod
    def trusted(cls, angles: np.ndarray, times: np.ndarray, fps: float = FPS,
                joints: tuple[str, ...] = NAO_ARM_JOINTS) -> "Trajectory":
        """A trajectory from values the caller guarantees valid (float64 (T, 8) finite angles, strictly
        increasing times): no checks, for the per-window deployment path."""
        t = cls.__new__(cls)
        t.angles, t.times, t.fps, t.joints = angles, times, fps, joints
        return t

    def to_json(self) -> dict:
        return {"joints": list(self.joints), "fps": self.fps,
                "times": [round(float(t), 6) for t in self.times],
                "angles": [[round(float(a), 6) for a in row] for row in self.angles]}


def save_trajectory(path, traj: Trajectory) -> Path:
    path = Path(path)
    with atomic_write(path, "w") as f:
        json.dump(traj.to_json(), f)
    return path


def load_trajectory(path) -> Trajectory:
    path = Path(path)
    try:
        d = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise UserError(f"no such trajectory file: {path}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise UserError(f"{path}: not JSON ({e})") from None
    if not isinstance(d, dict):
        raise UserError(f"{path}: expected a JSON object")
    missing = {"joints", "fps", "times", "angles"} - set(d)
    if missing:
        raise UserError(f"{path}: missing keys {sorted(missing)}")
    try:
        return Trajectory(angles=d["angles"], times=d["times"], fps=float(d["fps"]), joints=d["joints"])
    except (TypeError, ValueError) as e:
        if isinstance(e, UserError):
            raise UserError(f"{path}: {e}") from None
        raise UserError(f"{path}: malformed trajectory ({e})") from None
