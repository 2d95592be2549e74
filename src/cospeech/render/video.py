"""Video writers: rendered frames to an MP4 (H.264 + AAC) or a GIF, atomically.

:func:`write_video` takes any iterable of (H, W, 3) uint8 frames — from
:class:`cospeech.render.canvas.StickFigureCanvas`,
:class:`cospeech.robot.render_robot.RobotCanvas` or anything else with the
same frame size — and writes them at ``fps`` Hz.  MP4 is H.264/yuv420p
through the ``imageio-ffmpeg`` bundled ffmpeg, with optional AAC audio
(trimmed or zero-padded to the video's duration); GIF is written with
Pillow and has no sound.  The file appears only when complete
(:func:`cospeech.io.atomic_path`).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from ..errors import UserError
from ..io import atomic_path

#: Output suffixes :func:`write_video` understands.
VIDEO_SUFFIXES = (".mp4", ".gif")


def check_video_path(out) -> Path:
    """``out`` as a Path; UserError unless it ends in one of :data:`VIDEO_SUFFIXES`."""
    out = Path(out)
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        raise UserError(f"{out.name}: output must end in {' or '.join(VIDEO_SUFFIXES)}")
    return out


def iter_frames(canvas, progress: bool) -> Iterator[np.ndarray]:
    """Yield ``canvas.frame(t)`` for t < ``canvas.n_frames`` ((H, W, 3) uint8), with a tqdm bar on stderr."""
    from tqdm import tqdm

    for t in tqdm(range(canvas.n_frames), desc="render", unit="frame", file=sys.stderr,
                  disable=not progress, leave=False):
        yield canvas.frame(t)


def check_audio(audio, sr) -> np.ndarray:
    """``audio`` as an array of (N,) or (N, channels) finite samples; UserError if not, or if ``sr`` is bad."""
    a = np.asarray(audio)
    if a.ndim not in (1, 2) or a.size == 0:
        raise UserError(f"audio must be (N,) or (N, channels) samples, got shape {a.shape}")
    if not np.issubdtype(a.dtype, np.number) or not np.all(np.isfinite(a)):
        raise UserError("audio must contain finite numbers")
    if not (isinstance(sr, (int, np.integer)) or float(sr).is_integer()) or int(sr) <= 0:
        raise UserError(f"audio sample rate must be a positive integer, got {sr}")
    return a


def fit_audio(audio: np.ndarray, sr: int, seconds: float) -> np.ndarray:
    """Trim or zero-pad ``audio`` (N, ...) at ``sr`` Hz to ``seconds`` (rounded to a sample); float32."""
    n = int(round(seconds * sr))
    a = np.asarray(audio, dtype=np.float32)[:n]
    if len(a) < n:
        a = np.concatenate([a, np.zeros((n - len(a),) + a.shape[1:], np.float32)])
    return a


def write_video(out, frames: Iterable[np.ndarray], *, size: tuple[int, int], n_frames: int, fps: float,
                audio=None, sr: int = 16000) -> Path:
    """Write ``n_frames`` frames (H, W, 3) uint8 of ``size`` (W, H) to ``out`` (``.mp4`` / ``.gif``) at ``fps`` Hz.

    ``audio``: None or (N,) / (N, channels) samples at ``sr`` Hz starting
    with the first frame; muxed into an MP4 as AAC, fitted to the video's
    duration ``n_frames / fps`` s (ignored for a GIF).  Atomic: an error
    (bad audio, an encoder failure) leaves no file.  Returns ``out``.
    """
    out = check_video_path(out)
    suffix = out.suffix.lower()
    sound = None
    if audio is not None and suffix == ".mp4":
        sound = fit_audio(check_audio(audio, sr), int(sr), n_frames / fps)
    with atomic_path(out) as tmp:
        if suffix == ".mp4":
            _write_mp4(tmp, frames, size, fps, sound, int(sr))
        else:
            _write_gif(tmp, frames, fps)
    return out


def _write_mp4(path: Path, frames, size: tuple[int, int], fps: float, audio, sr: int) -> None:
    """Pipe RGB frames into the bundled ffmpeg: H.264 yuv420p (+ AAC audio).

    ``frames`` yields (H, W, 3) uint8 with (W, H) == ``size``; ``audio`` is
    None or float32 samples already fitted to the video's duration.
    """
    import imageio_ffmpeg
    import soundfile

    w, h = size
    with tempfile.TemporaryDirectory(prefix="cospeech-render-") as td:
        cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-hide_banner", "-loglevel", "error",
               "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}", "-r", f"{fps:g}", "-i", "pipe:0"]
        if audio is not None:
            wav = Path(td) / "audio.wav"
            soundfile.write(wav, audio, sr, subtype="FLOAT")
            cmd += ["-i", str(wav), "-c:a", "aac", "-b:a", "128k"]
        cmd += ["-c:v", "libx264", "-preset", "veryfast", "-crf", "20", "-pix_fmt", "yuv420p",
                "-movflags", "+faststart", "-f", "mp4", str(path)]
        log = Path(td) / "ffmpeg.log"
        n_written = 0
        with open(log, "wb") as err:
            proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=err)
            try:
                for img in frames:
                    proc.stdin.write(img.tobytes())
                    n_written += 1
                proc.stdin.close()
                rc = proc.wait()
            except BaseException:
                proc.kill()
                proc.wait()
                raise
        if rc != 0:
            raise RuntimeError(f"ffmpeg failed (exit {rc}) after {n_written} frames: "
                               f"{log.read_text(errors='replace').strip()[-2000:]}")


def gif_durations(n: int, fps: float) -> list[int]:
    """Per-frame GIF delays in ms (multiples of 10) whose running sum tracks ``k / fps``."""
    cs = np.round(np.arange(n + 1) * 100.0 / fps).astype(np.int64)
    return [int(max(d, 1) * 10) for d in np.diff(cs)]


def _write_gif(path: Path, frames, fps: float) -> None:
    """Quantise every frame to the first frame's palette and write an endless-loop GIF."""
    from PIL import Image

    frames = iter(frames)
    first = Image.fromarray(next(frames)).quantize(colors=255, method=Image.Quantize.MEDIANCUT)
    rest = [Image.fromarray(f).quantize(palette=first, dither=Image.Dither.NONE) for f in frames]
    first.save(path, format="GIF", save_all=True, append_images=rest, loop=0,
               duration=gif_durations(1 + len(rest), fps), optimize=False, disposal=1)


__all__ = ["VIDEO_SUFFIXES", "check_audio", "check_video_path", "fit_audio", "gif_durations", "iter_frames",
           "write_video"]
