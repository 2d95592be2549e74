"""Reports of the NAOqi player: per-window timing and the utterance summary.

Holds :class:`WindowTiming` (one window's production, send, slack, margin
and lag, seconds) and :class:`PlayReport` (an utterance's windows and
totals).  Re-exported by :mod:`cospeech.robot.nao`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field


@dataclass
class WindowTiming:
    """Timing of one window, seconds.

    ``start_s``/``end_s``: utterance time of its first/last keyframe.
    ``produce_s``: wall time inside the window iterator; ``generate_s`` /
    ``retarget_s``: the split the window reported (None if it did not).
    ``sent_s``: when its command left, relative to t0 (motion/speech start;
    window 0 is sent at ≈0).  ``dropped``: keyframes left out to catch up
    with the speech after a late window (:func:`resync_window`).  ``needed_s``: when the robot starts it
    (relative to t0: the previous window's end).  ``slack_s = needed_s −
    sent_s`` (< 0: the robot waited, a gap).  ``margin_s``: the paper's
    latency margin, :data:`WINDOW_S` − (generate + retarget), or − produce
    when the split is unknown.  ``done_s``: when the robot reported it
    finished (client clock, relative to t0, taken in the future's callback);
    ``lag_s = done_s − (end_s − start_of_utterance)``, the delay of the
    motion versus the speech clock (includes the reply's network trip).
    """

    index: int
    frames: int
    start_s: float
    end_s: float
    produce_s: float
    generate_s: float | None
    retarget_s: float | None
    sent_s: float
    needed_s: float
    slack_s: float
    margin_s: float
    done_s: float | None = None
    lag_s: float | None = None
    dropped: int = 0

    def line(self) -> str:
        gen = "" if self.generate_s is None else f" gen {self.generate_s * 1e3:7.1f} ms"
        ret = "" if self.retarget_s is None else f" retarget {self.retarget_s * 1e3:6.2f} ms"
        lag = "" if self.lag_s is None else f" lag {self.lag_s * 1e3:+6.1f} ms"
        lag += f" dropped {self.dropped}" if self.dropped else ""
        return (f"window {self.index:3d} [{self.start_s:6.2f}, {self.end_s:6.2f}] s {self.frames:3d} frames:"
                f" produce {self.produce_s * 1e3:7.1f} ms{gen}{ret} | sent t0{self.sent_s:+7.3f} s"
                f" slack {self.slack_s:+6.3f} s margin {self.margin_s:+6.3f} s{lag}")


@dataclass
class PlayReport:
    """What one utterance did: per-window timing and totals (seconds)."""

    url: str
    windows: list[WindowTiming] = field(default_factory=list)
    first_window_s: float = float("nan")   # producing window 0
    prepare_s: float = float("nan")        # blocking part of the get-ready move (connect excluded)
    blend_s: float | None = None           # window 0 blended in from a pose reached ahead (get_ready)
    time_to_first_motion_s: float = float("nan")  # play() call -> t0
    motion_s: float = float("nan")         # t0 -> last window done
    speech: str = "none"
    aborted: bool = False
    error: str | None = None

    @property
    def gaps(self) -> int:
        """Windows that reached the robot after it needed them (the robot idled)."""
        return sum(1 for w in self.windows[1:] if w.slack_s < 0)

    @property
    def min_margin_s(self) -> float:
        return min((w.margin_s for w in self.windows), default=float("nan"))

    @property
    def first_send_s(self) -> float:
        """play() call -> window 0's command sent (s): with the speech ready at the call, the delay
        between the speech audio being ready and the first window leaving for the robot."""
        if not self.windows:
            return float("nan")
        return self.time_to_first_motion_s + self.windows[0].sent_s

    def to_dict(self) -> dict:
        d = asdict(self)
        d.update(gaps=self.gaps, min_margin_s=self.min_margin_s, first_send_s=self.first_send_s)
        return d

    def summary(self) -> str:
        state = "aborted" if self.aborted else "done"
        blend = "" if self.blend_s is None else f", blend-in {self.blend_s:.2f} s"
        return (f"{state}: {len(self.windows)} windows, first window sent {self.first_send_s:.3f} s after the call "
                f"(window 0 {self.first_window_s:.3f} s, get-ready {self.prepare_s:.3f} s{blend}), "
                f"motion {self.motion_s:.2f} s, gaps {self.gaps}, min margin {self.min_margin_s:+.3f} s")
