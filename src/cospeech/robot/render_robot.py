"""Draw NAO's arms from a joint trajectory, beside the human stick figure.

Kinematics.  :func:`robot_points` runs forward kinematics with the URDF
link offsets of ``cospeech/assets/nao_joints.json``
(:meth:`cospeech.robot.nao.model.NaoArmModel.forward_kinematics`): per arm,
torso ←ShoulderPitch (axis y, at (0, ±0.098, 0.100) m)← ShoulderRoll (z) ←
ElbowYaw (x, at (0.105, ±0.015, 0) m) ← ElbowRoll (z) ← wrist (0.05595 m
along the forearm) ← hand (0.05775, 0, −0.0123) m.  Frame: NAO's torso
link, x forward, y left, z up, metres; all joints 0 = both arms straight
forward; positive ShoulderPitch lowers the arm (+π/2 = hanging down, −π/2
= raised straight up); positive LShoulderRoll (negative RShoulderRoll)
opens the arm sideways.

Drawing.  Each frame shows a cell per figure (the human from
:mod:`cospeech.render`, then NAO), each with a front view (the viewer faces
the robot: horizontal = its left, +y, on the viewer's right; vertical = up,
+z) and a side view from the robot's right (horizontal = forward, +x;
vertical = up), the same conventions and colours as the human panels (left
arm blue, right arm red, the far arm fainter in the side view).  The arm
segments are exact FK; the torso, neck and head outline is schematic
(shoulder line and neck height from the URDF, waist and head size drawn to
scale by eye).  Axis limits are fixed (the arms' whole reach), so the robot
never jitters and clips compare directly.

Time.  The trajectory (``times`` in seconds, from the utterance start) is
resampled linearly onto the 15 Hz grid; the human dirvecs (15 Hz, frame 0 at
t = 0) and the audio (t = 0 at its first sample) are aligned to the same
clock; samples before a track starts hold its first value (silence for the
audio) and after it ends its last.

Encoding reuses :mod:`cospeech.render` (MP4 H.264 + AAC through the bundled
ffmpeg, GIF through Pillow, atomic writes).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .. import FPS, SAMPLE_RATE
from ..render.canvas import (COLOURS, DPI, FAR_ALPHA, FOOTER_PX, TITLE_PX, Layout, StickFigureCanvas,
                             StickPanel, as_motion_list, axis_limits, project)
from ..render.video import check_audio, check_video_path, iter_frames, write_video
from ..errors import UserError
from ..io import NAO_ARM_JOINTS, Trajectory
from .nao.model import NAO

#: Schematic torso outline in the torso frame (y, z), metres: shoulders, waist.
TORSO_OUTLINE = np.array([[0.098, 0.100], [0.060, -0.085], [-0.060, -0.085], [-0.098, 0.100]])
#: The same seen from the side (x, z), metres.
SIDE_OUTLINE = np.array([[0.045, 0.100], [0.035, -0.085], [-0.045, -0.085], [-0.050, 0.100]])
#: Neck joint (HeadYaw origin, URDF) and schematic head circle (centre height, radius), metres.
NECK_Z = 0.1265
HEAD_CENTRE_Z, HEAD_R = NECK_Z + 0.062, 0.058
#: Half side of every robot panel (m), and the panel centre (horizontal, vertical).
ROBOT_HALF = 0.37
ROBOT_CENTRE = {"front": (0.0, 0.08), "side": (0.02, 0.08)}
ROBOT_LINE_WIDTHS = {"upper": 5.0, "fore": 4.0, "hand": 2.4}


def robot_points(angles) -> np.ndarray:
    """Arm points (..., 2, 4, 3), metres, torso frame, for joint angles (..., 8) in radians.

    For [left, right] arm: [shoulder, elbow, wrist, hand] centres.
    """
    a = np.asarray(angles, dtype=np.float64)
    if a.shape[-1] != len(NAO_ARM_JOINTS):
        raise UserError(f"angles must have a last axis of {len(NAO_ARM_JOINTS)} (NAO_ARM_JOINTS), got {a.shape}")
    return NAO.forward_kinematics(a)


def project_robot(points: np.ndarray, view: str) -> np.ndarray:
    """Torso-frame points (..., 3) -> panel coordinates (..., 2): front (y, z), side (x, z)."""
    p = np.asarray(points, dtype=np.float64)
    if view == "front":
        return np.stack([p[..., 1], p[..., 2]], axis=-1)
    if view == "side":
        return np.stack([p[..., 0], p[..., 2]], axis=-1)
    raise ValueError(f"unknown view {view!r} (front or side)")


def resample_trajectory(traj: Trajectory, t_start: float, n_frames: int, fps: float = FPS) -> np.ndarray:
    """Angles (n_frames, 8) at t = t_start + k / fps (linear; ends held)."""
    t = t_start + np.arange(n_frames) / fps
    return np.stack([np.interp(t, traj.times, traj.angles[:, j]) for j in range(traj.angles.shape[1])], axis=1)


class _RobotPanel:
    """Artists of one view of NAO; :meth:`update` moves them to a frame's arm points."""

    def __init__(self, ax, view: str):
        from matplotlib.collections import LineCollection
        from matplotlib.lines import Line2D
        from matplotlib.patches import Circle, Polygon

        self.view = view
        grey = COLOURS["torso"]
        outline = TORSO_OUTLINE if view == "front" else SIDE_OUTLINE
        body = [ax.add_patch(Polygon(outline, closed=True, facecolor="#e9e6e0", edgecolor=grey, linewidth=2.0,
                                     zorder=1.5)),
                ax.add_line(Line2D([0.0, 0.0], [0.100, NECK_Z], color=grey, linewidth=3.0, zorder=1.6)),
                ax.add_patch(Circle((0.0, HEAD_CENTRE_Z), HEAD_R, facecolor="#f3efe8", edgecolor=grey,
                                    linewidth=1.6, zorder=1.6))]
        if view == "front":  # the shoulder line (ShoulderOffsetY)
            body.append(ax.add_line(Line2D([-0.098, 0.098], [0.100, 0.100], color=grey, linewidth=3.0,
                                           zorder=1.7)))
        self.arms = {}
        for side in ("left", "right"):
            far = view == "side" and side == "left"
            z = 1.0 if far else 2.3
            alpha = FAR_ALPHA if far else 1.0
            colour = COLOURS[f"{side}_arm"]
            lc = LineCollection([], colors=[colour, colour, COLOURS[f"{side}_fingers"]],
                                linewidths=[ROBOT_LINE_WIDTHS[k] for k in ("upper", "fore", "hand")],
                                alpha=alpha, capstyle="round", joinstyle="round", zorder=z)
            ax.add_collection(lc)
            joints = Line2D([], [], linestyle="none", marker="o", markersize=5.0, color="#222222",
                            alpha=alpha, zorder=z + 0.05)
            ax.add_line(joints)
            self.arms[side] = (lc, joints)
        # the body is redrawn every frame too, so that the far arm (side view) passes behind it
        self.artists = sorted(body + [a for pair in self.arms.values() for a in pair], key=lambda a: a.get_zorder())
        for a in self.artists:
            a.set_animated(True)

    def update(self, pts2d: np.ndarray) -> None:
        """``pts2d``: (2, 4, 2) projected [left, right] × [shoulder, elbow, wrist, hand]."""
        for i, side in enumerate(("left", "right")):
            p = pts2d[i]
            lc, joints = self.arms[side]
            lc.set_segments([p[0:2], p[1:3], p[2:4]])
            joints.set_data(p[:3, 0], p[:3, 1])


class RobotCanvas:
    """A reusable Agg figure: NAO (and optionally the human) at each 15 Hz frame.

    ``angles`` (F, 8) radians on the frame grid; ``human_positions`` (F, 43, 3)
    TED-frame joints or None.  :meth:`frame` returns (H, W, 3) uint8 (H, W
    multiples of 16); ``t_start`` (s) only labels the clock.
    """

    def __init__(self, angles: np.ndarray, *, human_positions: np.ndarray | None = None,
                 labels: tuple[str, str] = ("human", "NAO"), title: str | None = None, fps: float = FPS,
                 t_start: float = 0.0):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.fps, self.t_start = float(fps), float(t_start)
        self.n_frames = len(angles)
        self.robot2d = {v: project_robot(robot_points(angles), v) for v in ("front", "side")}
        n = 2 if human_positions is not None else 1
        self.layout = Layout(n, title is not None)
        w, h = self.layout.size
        self.fig = Figure(figsize=(w / DPI, h / DPI), dpi=DPI, facecolor="white")
        self.canvas = FigureCanvasAgg(self.fig)
        self.human = None
        names = [labels[1]] if n == 1 else list(labels)
        if human_positions is not None:
            limits = axis_limits(human_positions[None])
            self.human_proj = {v: project(human_positions, v) for v in ("front", "side")}
            self.human = {}
            for view in ("front", "side"):
                ax = self.fig.add_axes(self.layout.panel_rect(0, view))
                StickFigureCanvas.style_axes(ax, view, limits[view])
                self.human[view] = StickPanel(ax, view)
        self.robot = {}
        for view in ("front", "side"):
            ax = self.fig.add_axes(self.layout.panel_rect(n - 1, view))
            cx, cy = ROBOT_CENTRE[view]
            StickFigureCanvas.style_axes(ax, view, ((cx - ROBOT_HALF, cx + ROBOT_HALF),
                                                       (cy - ROBOT_HALF, cy + ROBOT_HALF)))
            self.robot[view] = _RobotPanel(ax, view)
        for i, label in enumerate(names):
            x, y = self.layout.label_xy(i)
            self.fig.text(x, y, label, ha="center", va="center", fontsize=13, fontweight="bold", color="#202020")
        if title is not None:
            self.fig.text(0.5, 1 - 0.5 * TITLE_PX / h, title, ha="center", va="center", fontsize=14)
        self.fig.text(0.01, 0.5 * FOOTER_PX / h, "blue: left arm   red: right arm   (NAO arms: URDF FK)",
                      ha="left", va="center", fontsize=9, color="#555555")
        self.clock = self.fig.text(0.99, 0.5 * FOOTER_PX / h, "", ha="right", va="center", fontsize=9,
                                   color="#333333", family="monospace", animated=True)
        self._background = None

    def frame(self, t: int) -> np.ndarray:
        """Draw frame ``t`` (clamped) and return it as (H, W, 3) uint8."""
        if self._background is None:
            self.canvas.draw()
            self._background = self.canvas.copy_from_bbox(self.fig.bbox)
        t = int(np.clip(t, 0, self.n_frames - 1))
        self.canvas.restore_region(self._background)
        if self.human is not None:
            for view, panel in self.human.items():
                panel.update(self.human_proj[view][t])
                for a in panel.artists:
                    self.fig.draw_artist(a)
        for view, panel in self.robot.items():
            panel.update(self.robot2d[view][t])
            for a in panel.artists:
                self.fig.draw_artist(a)
        self.clock.set_text(f"frame {t:4d}   t = {self.t_start + t / self.fps:6.2f} s")
        self.fig.draw_artist(self.clock)
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()


def _prepare(traj: Trajectory, human, fps: float):
    """Frame grid shared by robot and human: (angles (F, 8), human positions or None, t_start)."""
    if not isinstance(traj, Trajectory):
        raise UserError(f"expected a Trajectory, got {type(traj).__name__}")
    if tuple(traj.joints) != tuple(NAO_ARM_JOINTS):
        raise UserError(f"trajectory joints must be {', '.join(NAO_ARM_JOINTS)}")
    if not (math.isfinite(fps) and fps > 0):
        raise UserError(f"fps must be positive, got {fps}")
    h = None
    if human is not None:
        h = as_motion_list(human)[0]
    t_start = min(0.0, float(traj.times[0])) if h is not None else float(traj.times[0])
    t_end = float(traj.times[-1])
    if h is not None:
        t_end = max(t_end, (len(h) - 1) / fps)
    n = int(math.floor((t_end - t_start) * fps + 1e-9)) + 1
    angles = resample_trajectory(traj, t_start, n, fps)
    pos = None
    if h is not None:
        from ..skeleton import dirvec_to_positions

        idx = np.clip(np.round((t_start + np.arange(n) / fps) * fps).astype(np.int64), 0, len(h) - 1)
        pos = dirvec_to_positions(h)[idx]
    return angles, pos, t_start


def render_trajectory_frame(traj: Trajectory, t: int = 0, *, human=None, fps: float = FPS,
                            title: str | None = None) -> np.ndarray:
    """Frame ``t`` of :func:`render_trajectory` (same arguments) as (H, W, 3) uint8."""
    angles, pos, t_start = _prepare(traj, human, fps)
    return RobotCanvas(angles, human_positions=pos, title=title, fps=fps, t_start=t_start).frame(t)


def save_trajectory_frame_png(traj: Trajectory, out, t: int = 0, **kwargs) -> Path:
    """Write :func:`render_trajectory_frame` to a PNG atomically."""
    from ..render import save_png

    return save_png(render_trajectory_frame(traj, t, **kwargs), out)


def render_trajectory(traj: Trajectory, out, human=None, audio=None, *, sr: int = SAMPLE_RATE, fps: float = FPS,
                      title: str | None = None, progress: bool = True) -> Path:
    """Render a NAO arm trajectory to ``out`` (``.mp4`` or ``.gif``), beside the human motion if given.

    ``traj``: :class:`~cospeech.io.Trajectory` (radians, times in s from the
    utterance start).  ``human``: (T, 126) TED-frame dirvecs at ``fps`` (frame
    0 at t = 0) or None.  ``audio``: (N,) or (N, C) samples at ``sr`` Hz
    starting at t = 0, muxed into the MP4 (a GIF has no sound).  The video
    covers both tracks at ``fps`` Hz; written atomically; returns ``out``.
    """
    out = check_video_path(out)
    if not out.parent.exists():
        raise UserError(f"output directory does not exist: {out.parent}")
    angles, pos, t_start = _prepare(traj, human, fps)
    canvas = RobotCanvas(angles, human_positions=pos, title=title, fps=fps, t_start=t_start)
    sound = None
    if audio is not None and out.suffix.lower() == ".mp4":
        a = check_audio(audio, sr)
        lead = int(round(-t_start * int(sr)))  # t_start <= 0 when a human track or the speech starts at 0
        if lead > 0:
            a = np.concatenate([np.zeros((lead,) + a.shape[1:], dtype=np.float32), np.asarray(a, np.float32)])
        elif lead < 0:
            a = np.asarray(a)[-lead:]
            if len(a) == 0:
                a = np.zeros(1, dtype=np.float32)
        sound = a  # speech from the video's first frame; write_video fits it to the video's duration
    return write_video(out, iter_frames(canvas, progress), size=canvas.layout.size, n_frames=canvas.n_frames,
                       fps=fps, audio=sound, sr=sr)


__all__ = ["RobotCanvas", "project_robot", "render_trajectory", "render_trajectory_frame", "resample_trajectory",
           "robot_points", "save_trajectory_frame_png"]
