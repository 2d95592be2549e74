"""The stick-figure canvas: 43-joint motion drawn as a grid of front and side panels.

Input motions are dirvecs (T, 126) in the TED frame (x = subject's left,
y = down, z = backward).  They are turned into joint positions (T, 43, 3)
with :func:`cospeech.skeleton.dirvec_to_positions` and drawn in two panels
per motion:

* **front** — the viewer faces the subject: horizontal = +x (the subject's
  left appears on the viewer's right), vertical = up (−y);
* **side** — seen from the subject's right: horizontal = forward (−z, the
  subject faces right), vertical = up (−y).  The far (left) arm is drawn
  fainter.

Several motions are laid out as a grid of labelled cells (:class:`Layout`;
the paper's Fig. 1: real / ours / wrong / prior); shorter motions hold
their last frame.  Axis limits are fixed over the whole clip and shared by
every panel, so nothing jitters and motions are comparable.  Colours: the
subject's left arm blue, right arm red, torso dark grey; finger bones are
thinner lines in the arm's colour with dots at the tips; the head is a
circle (radius from the rest pose) around the face joints, with dots for
the eyes and nose, so head turns and nods stay visible.

:class:`StickFigureCanvas` draws frames as (H, W, 3) uint8 images;
:mod:`cospeech.render.video` writes them to MP4 / GIF.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import UserError
from ..skeleton import DIM, JOINT, JOINT_NAMES, MEAN_DIR_VEC, PAIRS, dirvec_to_positions, normalize_vectors


PANEL_PX = 320  # side of one square panel, pixels (a multiple of 16 for H.264)
LABEL_PX = 32  # strip above each cell for its label
TITLE_PX = 40  # strip above the grid for the title
FOOTER_PX = 28  # strip below the grid for time and colour key
DPI = 100

COLOURS = {
    "torso": "#3a3a3a",
    "head": "#3a3a3a",
    "left_arm": "#1f63c6",
    "left_fingers": "#3d8fe8",
    "right_arm": "#d0312d",
    "right_fingers": "#ee6a5f",
}
LINE_WIDTHS = {"torso": 3.2, "head": 2.0, "left_arm": 2.8, "right_arm": 2.8,
               "left_fingers": 1.1, "right_fingers": 1.1}
#: Stacking order (back to front) per view.  The head circle (z = 1.5) hides
#: the head bones but not the face dots; the side view looks from the
#: subject's right, so the left arm goes behind the head and torso there.
ZORDER = {
    "front": {"head": 1.2, "torso": 2.0, "left_arm": 2.2, "right_arm": 2.3,
              "left_fingers": 2.4, "right_fingers": 2.5},
    "side": {"left_arm": 1.0, "left_fingers": 1.1, "head": 1.2, "torso": 2.0,
             "right_arm": 2.3, "right_fingers": 2.5},
}
HEAD_Z, MARKER_Z, FACE_Z = 1.5, 3.0, 3.5
FAR_ALPHA = 0.5  # opacity of the subject's left arm in the side view


# ----------------------------------------------------------------------------
# Skeleton groups and projections
# ----------------------------------------------------------------------------

def _bone_group(child: str) -> str:
    """Which drawing group the bone ending at joint ``child`` belongs to."""
    if child in ("neck", "left_shoulder", "right_shoulder"):
        return "torso"
    if child in ("nose", "left_eye", "right_eye", "left_ear", "right_ear"):
        return "head"
    side = "left" if child.startswith("left_") else "right"
    if child.endswith(("_elbow", "_wrist")):
        return f"{side}_arm"
    return f"{side}_fingers"


BONE_GROUPS: dict[str, np.ndarray] = {}
for _b, _c in enumerate(PAIRS[:, 1]):
    BONE_GROUPS.setdefault(_bone_group(JOINT_NAMES[_c]), []).append(_b)
BONE_GROUPS = {g: np.array(b, dtype=np.int64) for g, b in BONE_GROUPS.items()}

MAJOR_JOINTS = np.array([JOINT[n] for n in (
    "spine", "neck", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist")], dtype=np.int64)
FINGER_TIPS = {side: np.array([JOINT[f"{side}_{f}3"] for f in ("thumb", "index", "middle", "ring", "pinky")],
                              dtype=np.int64) for side in ("left", "right")}
FACE_JOINTS = np.array([JOINT[n] for n in ("nose", "left_eye", "right_eye")], dtype=np.int64)
HEAD_JOINTS = np.array([JOINT[n] for n in ("nose", "left_eye", "right_eye", "left_ear", "right_ear")],
                       dtype=np.int64)


def _head_radius() -> float:
    """Radius of the head circle (skeleton units): half the rest ear-to-ear distance, +10%."""
    rest = dirvec_to_positions(normalize_vectors(MEAN_DIR_VEC[None]))[0]
    return 0.55 * float(np.linalg.norm(rest[JOINT["left_ear"]] - rest[JOINT["right_ear"]]))


HEAD_RADIUS = _head_radius()


def project(positions: np.ndarray, view: str) -> np.ndarray:
    """Project TED-frame positions (..., 3) to image-plane (..., 2) for ``view``.

    ``front``: (x, −y) — the subject's left on the viewer's right, up is up.
    ``side``: (−z, −y) — forward to the right, up is up.
    """
    p = np.asarray(positions, dtype=np.float64)
    if view == "front":
        return np.stack([p[..., 0], -p[..., 1]], axis=-1)
    if view == "side":
        return np.stack([-p[..., 2], -p[..., 1]], axis=-1)
    raise ValueError(f"unknown view {view!r} (front or side)")


def as_motion_list(motions) -> list[np.ndarray]:
    """Accept one (T, 126) array or a list of them; check shapes and values."""
    if isinstance(motions, np.ndarray) and motions.ndim == 2:
        motions = [motions]
    if isinstance(motions, np.ndarray) and motions.ndim == 1:
        motions = [motions[None]]
    motions = list(motions)
    if not motions:
        raise UserError("nothing to render: no motions given")
    out = []
    for i, m in enumerate(motions):
        m = np.asarray(m)
        if m.ndim != 2 or m.shape[1] != DIM or len(m) == 0:
            raise UserError(f"motion {i} must be (T, {DIM}) with T >= 1, got shape {m.shape}")
        if not np.all(np.isfinite(m)):
            raise UserError(f"motion {i} contains NaN or infinite values")
        out.append(m)
    return out


def motions_to_positions(motions: list[np.ndarray]) -> np.ndarray:
    """Dirvec motions (each (T_i, 126)) -> positions (M, T_max, 43, 3).

    Shorter motions are padded by holding their last frame.
    """
    pos = [dirvec_to_positions(m) for m in motions]
    t_max = max(len(p) for p in pos)
    return np.stack([np.concatenate([p, np.repeat(p[-1:], t_max - len(p), axis=0)]) for p in pos])


# ----------------------------------------------------------------------------
# Layout
# ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Layout:
    """Pixel layout of the grid: ``n`` cells of [front | side] panels."""

    n: int
    has_title: bool

    @property
    def cols(self) -> int:
        return math.ceil(math.sqrt(self.n))

    @property
    def rows(self) -> int:
        return math.ceil(self.n / self.cols)

    @property
    def cell_w(self) -> int:
        return 2 * PANEL_PX

    @property
    def cell_h(self) -> int:
        return LABEL_PX + PANEL_PX

    @property
    def top(self) -> int:
        return TITLE_PX if self.has_title else 0

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels, both multiples of 16."""
        w = self.cols * self.cell_w
        h = self.top + self.rows * self.cell_h + FOOTER_PX
        return w, h + (-h) % 16

    def panel_rect(self, i: int, view: str) -> tuple[float, float, float, float]:
        """Matplotlib axes rect (left, bottom, width, height; figure fractions)."""
        w, h = self.size
        r, c = divmod(i, self.cols)
        x0 = c * self.cell_w + (PANEL_PX if view == "side" else 0)
        y_top = self.top + r * self.cell_h + LABEL_PX
        return x0 / w, 1 - (y_top + PANEL_PX) / h, PANEL_PX / w, PANEL_PX / h

    def label_xy(self, i: int) -> tuple[float, float]:
        """Figure-fraction centre of cell ``i``'s label strip."""
        w, h = self.size
        r, c = divmod(i, self.cols)
        return (c + 0.5) * self.cell_w / w, 1 - (self.top + r * self.cell_h + LABEL_PX / 2) / h


def axis_limits(positions: np.ndarray, margin: float = 0.06) -> dict[str, tuple[tuple, tuple]]:
    """Fixed limits per view over all motions and frames, one shared scale.

    ``positions`` is (M, T, 43, 3).  Returns ``{view: ((x0, x1), (y0, y1))}``;
    every panel spans the same length on both axes (equal aspect), centred
    on the extent of its joints and head circle, so panels compare directly
    and never autoscale.
    """
    p = positions.reshape(-1, positions.shape[-2], 3)
    lo, hi = {}, {}
    for v in ("front", "side"):
        joints = project(p, v).reshape(-1, 2)
        head = project(p[:, HEAD_JOINTS].mean(1), v)
        lo[v] = np.minimum(joints.min(0), head.min(0) - HEAD_RADIUS)
        hi[v] = np.maximum(joints.max(0), head.max(0) + HEAD_RADIUS)
    half = 0.5 * max(float((hi[v] - lo[v]).max()) for v in lo) * (1 + 2 * margin)
    out = {}
    for v in lo:
        c = 0.5 * (lo[v] + hi[v])
        out[v] = ((c[0] - half, c[0] + half), (c[1] - half, c[1] + half))
    return out


# ----------------------------------------------------------------------------
# The figure
# ----------------------------------------------------------------------------

class StickPanel:
    """Artists of one view (``front`` / ``side``) of one motion on the axes ``ax``; :meth:`update` moves them."""

    def __init__(self, ax, view: str):
        from matplotlib.collections import LineCollection
        from matplotlib.lines import Line2D
        from matplotlib.patches import Circle

        self.view = view
        self.lines = {}
        for g, z in ZORDER[view].items():
            alpha = FAR_ALPHA if (view == "side" and g.startswith("left")) else 1.0
            lc = LineCollection([], colors=COLOURS[g], linewidths=LINE_WIDTHS[g], alpha=alpha,
                                capstyle="round", joinstyle="round", zorder=z)
            ax.add_collection(lc)
            self.lines[g] = lc
        self.head = Circle((0, 0), HEAD_RADIUS, facecolor="#f3efe8", edgecolor=COLOURS["head"],
                           linewidth=1.6, zorder=HEAD_Z)
        ax.add_patch(self.head)
        self.major = Line2D([], [], linestyle="none", marker="o", markersize=4.5,
                            color="#222222", zorder=MARKER_Z)
        self.face = Line2D([], [], linestyle="none", marker="o", markersize=3.0,
                           color="#111111", zorder=FACE_Z)
        self.tips = {s: Line2D([], [], linestyle="none", marker="o", markersize=2.2,
                               color=COLOURS[f"{s}_fingers"], zorder=MARKER_Z,
                               alpha=FAR_ALPHA if (view == "side" and s == "left") else 1.0)
                     for s in ("left", "right")}
        for a in (self.major, self.face, *self.tips.values()):
            ax.add_line(a)
        self.artists = sorted([*self.lines.values(), self.head, self.major, self.face,
                               *self.tips.values()], key=lambda a: a.get_zorder())
        for a in self.artists:
            a.set_animated(True)  # drawn per frame over the cached background

    def update(self, pos2d: np.ndarray) -> None:
        """Move every artist to one frame's projected joints (43, 2)."""
        for g, lc in self.lines.items():
            b = BONE_GROUPS[g]
            lc.set_segments(np.stack([pos2d[PAIRS[b, 0]], pos2d[PAIRS[b, 1]]], axis=1))
        self.head.center = tuple(pos2d[HEAD_JOINTS].mean(0))
        self.major.set_data(pos2d[MAJOR_JOINTS, 0], pos2d[MAJOR_JOINTS, 1])
        self.face.set_data(pos2d[FACE_JOINTS, 0], pos2d[FACE_JOINTS, 1])
        for s, art in self.tips.items():
            art.set_data(pos2d[FINGER_TIPS[s], 0], pos2d[FINGER_TIPS[s], 1])


class StickFigureCanvas:
    """One reusable matplotlib (Agg) figure that draws frames of a motion grid.

    ``positions`` is (M, T, 43, 3) in the TED frame; ``fps`` only labels the
    time.  :meth:`frame` returns an (H, W, 3) uint8 RGB image; H and W are
    multiples of 16.
    """

    def __init__(self, positions: np.ndarray, *, labels: list[str] | None = None,
                 title: str | None = None, fps: float = 15.0):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.positions = positions
        self.fps = float(fps)
        self.n_frames = positions.shape[1]
        self.layout = Layout(len(positions), title is not None)
        w, h = self.layout.size
        self.fig = Figure(figsize=(w / DPI, h / DPI), dpi=DPI, facecolor="white")
        self.canvas = FigureCanvasAgg(self.fig)
        limits = axis_limits(positions)
        # one projection per view for the whole clip: (M, T, 43, 2)
        self.proj = {v: project(positions, v) for v in ("front", "side")}
        self.panels: list[dict[str, StickPanel]] = []
        for i in range(len(positions)):
            cell = {}
            for view in ("front", "side"):
                ax = self.fig.add_axes(self.layout.panel_rect(i, view))
                self.style_axes(ax, view, limits[view])
                cell[view] = StickPanel(ax, view)
            self.panels.append(cell)
            if labels is not None:
                x, y = self.layout.label_xy(i)
                self.fig.text(x, y, labels[i], ha="center", va="center", fontsize=13,
                              fontweight="bold", color="#202020")
        if title is not None:
            self.fig.text(0.5, 1 - 0.5 * TITLE_PX / h, title, ha="center", va="center", fontsize=14)
        self.fig.text(0.01, 0.5 * FOOTER_PX / h, "blue: subject's left   red: subject's right",
                      ha="left", va="center", fontsize=9, color="#555555")
        self.clock = self.fig.text(0.99, 0.5 * FOOTER_PX / h, "", ha="right", va="center",
                                   fontsize=9, color="#333333", family="monospace", animated=True)
        self._background = None

    @staticmethod
    def style_axes(ax, view: str, limits) -> None:
        """Fix ``ax`` to ``limits`` ``((x0, x1), (y0, y1))`` (skeleton units), equal aspect, no ticks, a caption."""
        (x0, x1), (y0, y1) = limits
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_facecolor("#fbfbfb")
        for s in ax.spines.values():
            s.set_color("#d0d0d0")
        caption = "side (from the right)" if view == "side" else view
        ax.text(0.03, 0.97, caption, transform=ax.transAxes, ha="left", va="top", fontsize=9,
                color="#888888")
        if view == "side":
            ax.text(0.97, 0.03, "forward \u2192", transform=ax.transAxes, ha="right", va="bottom",
                    fontsize=8, color="#aaaaaa")

    def frame(self, t: int) -> np.ndarray:
        """Draw frame ``t`` (clamped to the clip) and return it as (H, W, 3) uint8.

        The static parts (panels, labels, title) are rendered once and
        cached; each frame restores them and draws only the moving artists.
        """
        if self._background is None:
            self.canvas.draw()
            self._background = self.canvas.copy_from_bbox(self.fig.bbox)
        t = int(np.clip(t, 0, self.n_frames - 1))
        self.canvas.restore_region(self._background)
        for i, cell in enumerate(self.panels):
            for view, panel in cell.items():
                panel.update(self.proj[view][i, t])
                for a in panel.artists:
                    self.fig.draw_artist(a)
        self.clock.set_text(f"frame {t:4d}   t = {t / self.fps:6.2f} s")
        self.fig.draw_artist(self.clock)
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()


__all__ = ["COLOURS", "DPI", "FAR_ALPHA", "FOOTER_PX", "LABEL_PX", "PANEL_PX", "TITLE_PX", "Layout",
           "StickFigureCanvas", "StickPanel", "as_motion_list", "axis_limits", "motions_to_positions", "project"]
