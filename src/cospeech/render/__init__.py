"""Stick-figure rendering of 43-joint motion to MP4, GIF and PNG.

Input motions are dirvecs (T, 126) in the TED frame at ``fps`` frames per
second (15 inside the toolkit), one array or a list of them (drawn as a
labelled grid).

* :mod:`.canvas` — :class:`~.canvas.StickFigureCanvas`: the figure (front
  and side panel per motion, fixed axis limits, colours);
* :mod:`.video` — :func:`~.video.write_video`: frames to MP4 (H.264 + AAC)
  or GIF, atomically.

:func:`render_video`, :func:`render_frame`, :func:`save_frame_png` and
:func:`save_png` are the public entry points; writers are atomic
(:func:`cospeech.io.atomic_path`): a failed render leaves no output file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import UserError
from ..io import atomic_path
from .canvas import (COLOURS, PANEL_PX, Layout, StickFigureCanvas, as_motion_list, axis_limits,
                     motions_to_positions, project)
from .video import VIDEO_SUFFIXES, check_video_path, iter_frames, write_video


def _check_labels(labels, n: int) -> list[str] | None:
    if labels is None:
        return None
    labels = [str(s) for s in labels]
    if len(labels) != n:
        raise UserError(f"{len(labels)} labels for {n} motions")
    return labels


def render_frame(motions, t: int = 0, *, labels: list[str] | None = None, title: str | None = None,
                 fps: float = 15.0) -> np.ndarray:
    """Render frame ``t`` of one or several dirvec motions to an RGB image.

    ``motions``: a (T, 126) array or a list of them (TED frame, unit
    vectors; renormalised).  Returns (H, W, 3) uint8; the axis limits are
    those of the whole clip, exactly as in :func:`render_video`.
    """
    motions = as_motion_list(motions)
    canvas = StickFigureCanvas(motions_to_positions(motions), labels=_check_labels(labels, len(motions)),
                               title=title, fps=fps)
    return canvas.frame(t)


def save_frame_png(motions, out, t: int = 0, **kwargs) -> Path:
    """Write :func:`render_frame` (same arguments) to a PNG file atomically."""
    return save_png(render_frame(motions, t, **kwargs), out)


def save_png(img: np.ndarray, out) -> Path:
    """Write an (H, W, 3) uint8 image to ``out`` (must end in .png), atomically."""
    from PIL import Image

    out = Path(out)
    if out.suffix.lower() != ".png":
        raise UserError(f"{out.name}: a frame is saved as .png")
    with atomic_path(out) as tmp:
        Image.fromarray(img).save(tmp, format="PNG")
    return out


def render_video(motions, out, *, labels: list[str] | None = None, fps: float = 15,
                 audio: np.ndarray | None = None, sr: int = 16000, title: str | None = None,
                 progress: bool = True) -> Path:
    """Render dirvec motions to ``out`` (``.mp4`` or ``.gif``); returns the path.

    ``motions``: a (T, 126) array or a list of (T_i, 126) arrays at ``fps``
    Hz, drawn as a labelled grid (shorter ones hold their last frame).
    ``audio``: optional samples (N,) or (N, channels) at ``sr`` Hz, muxed
    into the MP4 as AAC, trimmed or zero-padded to the video's duration
    (a GIF has no sound; audio is ignored there).  A tqdm progress bar goes
    to stderr when ``progress``.  The file appears only when complete.
    """
    out = check_video_path(out)
    if not (np.isfinite(fps) and fps > 0):
        raise UserError(f"fps must be positive, got {fps}")
    motions = as_motion_list(motions)
    labels = _check_labels(labels, len(motions))
    canvas = StickFigureCanvas(motions_to_positions(motions), labels=labels, title=title, fps=fps)
    return write_video(out, iter_frames(canvas, progress), size=canvas.layout.size, n_frames=canvas.n_frames,
                       fps=fps, audio=audio, sr=sr)


__all__ = ["COLOURS", "PANEL_PX", "VIDEO_SUFFIXES", "Layout", "StickFigureCanvas", "axis_limits",
           "motions_to_positions", "project", "render_frame", "render_video", "save_frame_png", "save_png",
           "write_video"]
