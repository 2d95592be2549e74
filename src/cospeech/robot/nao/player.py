"""Play NAO arm trajectories over NAOqi (``qi``), streamed window by window, with speech.

Units and frames: angles in radians in :data:`cospeech.io.NAO_ARM_JOINTS`
order (L/R ShoulderPitch, ShoulderRoll, ElbowYaw, ElbowRoll); times in
seconds; keyframes on the 15 Hz motion grid.  A *window* is a
:class:`TrajectoryWindow` whose ``times`` are measured from the start of
the utterance (the same clock as the speech audio), so consecutive windows
continue each other: window k+1's first time is window k's last time plus
1/15 s.

Protocol (what :class:`NaoPlayer` sends)
----------------------------------------
1. ``ALMotion.getStiffnesses(arms)`` (remembered), ``setStiffnesses(arms, 1.0)``.
2. Speech preload: ``ALAudioPlayer.loadFile(path)`` for a WAV that must exist
   *on the robot* (copy it first, e.g. ``scp speech.wav nao@HOST:/home/nao/``;
   a virtual NAO on this machine reads the local path), or nothing for text.
3. Get-ready move: ``angleInterpolation`` from the current pose to the first
   keyframe at :data:`PREPARE_SPEED` (blocking).  The utterance clock starts
   when it ends (t0).  Or, when the caller started it ahead with
   :meth:`NaoPlayer.get_ready` (e.g. to the generator's mean-pose seed while
   the speech is synthesised): the player only waits for that move to end,
   and window 0 is blended in from the pose reached (:func:`blend_in`, at
   least :data:`BLEND_S`), so t0 follows window 0 at once.
4. At t0: ``ALAudioPlayer.play(id)`` or ``ALTextToSpeech.say(text)`` and window
   0's ``angleInterpolation(names, angleLists, timeLists, True)``, both with
   ``_async=True``.  Window k's keyframe times are sent relative to the end
   of window k−1 (for window 0: relative to its first keyframe, already
   reached), so ALMotion, which *postpones* a task whose joints are busy
   until the running one ends, plays window k+1 exactly after window k.
5. Streaming: window k+1 is taken from the iterator (generated and
   retargeted by the caller) while window k plays, sent as soon as it is
   ready (it waits on the robot), and only then does the player wait for
   window k to finish.  At most ``lookahead`` windows wait on the robot.
   A window that arrives after the robot ran out of motion (production
   slower than real time) is re-timed to the speech clock
   (:func:`resync_window`: keyframes already past are dropped, the first
   kept one is reached within 70 % of the URDF speeds), so the gestures
   stay with the speech; ``resync=False`` plays it late instead.
6. End (and on *any* error, ``KeyboardInterrupt`` included): audio stopped
   (``stopAll``), running arm tasks killed (``killTasksUsingResources``), the
   arms moved to :data:`REST_POSE` at :data:`REST_SPEED`, the stiffnesses
   read in step 1 restored, and the session closed.

Per-window timing (:class:`WindowTiming`) is logged and returned: production
time (time spent inside the iterator; its generation/retarget split if the
window reports it in ``timing``), when it was sent relative to t0, the
slack before the robot needed it, and the paper's margin against the
2.27-s window, ``WINDOW_S − (generation + retarget)``.

Authentication.  NAOqi ≥ 2.9 listens on ``tcps://HOST:9503`` and asks for a
user and a password ("token").  The ``qi`` 3.1.5 wheel exposes
``Session.setClientAuthenticatorFactory``; :func:`connect` installs a factory
whose authenticator answers ``{"user": ..., "token": ...}``.  Plain
``tcp://HOST:9559`` (NAOqi ≤ 2.8, the virtual NAO) needs no credentials.

``qi`` is imported lazily, so this module (and :func:`split_trajectory`)
imports without it.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable, Iterable, Iterator

import numpy as np

from ...errors import UserError
from ...io import NAO_ARM_JOINTS, Trajectory
from .model import NAO_JOINTS
from .report import PlayReport, WindowTiming
from .session import (_POLL_MS, TCP_PORT, TLS_PORT, RobotError, _first_line, _sigint_deferred, connect,
                          normalize_url)
from .session import _Authenticator, _AuthenticatorFactory, _qi  # noqa: F401 - re-exported for tests/virtual
from .windows import (BLEND_S, LIMIT_TOL, RESYNC_SPEED_FRACTION, SEND_LEAD_S, WINDOW_FRAMES, WINDOW_S,
                      TrajectoryWindow, blend_in, check_window, resync_window, split_trajectory)

_logger = logging.getLogger("cospeech.robot")
#: Safe rest pose of the arms (rad, NAO_ARM_JOINTS order): qibullet's NAO ``Stand``
#: posture — arms hanging beside the body, elbows slightly bent, all inside the limits.
REST_POSE: np.ndarray = np.array([NAO_JOINTS["postures_rad_qibullet"]["Stand"][n] for n in NAO_ARM_JOINTS])
#: Peak joint speed (rad/s) of the move to the rest pose: slow (6–7 % of the URDF speeds).
REST_SPEED: float = 0.5
#: Peak joint speed (rad/s) of the get-ready move to the first keyframe.
PREPARE_SPEED: float = 1.0
#: Shortest duration (s) of a rest or get-ready move.
MIN_MOVE_S: float = 0.5


def check_windows(windows: list[TrajectoryWindow]) -> list[TrajectoryWindow]:
    """:func:`check_window` on consecutive windows (each against the previous one's end); returns them."""
    prev = (None, None)
    for w in windows:
        check_window(w, *prev)
        prev = (w.angles[-1], float(w.times[-1]))
    return windows


def move_duration(start, target, speed: float) -> float:
    """Seconds for a straight joint move from ``start`` to ``target`` (rad) at peak ``speed`` rad/s."""
    d = float(np.max(np.abs(np.asarray(target, dtype=np.float64) - np.asarray(start, dtype=np.float64))))
    return max(MIN_MOVE_S, d / speed)



# ----------------------------------------------------------------------------
# The player
# ----------------------------------------------------------------------------

class NaoPlayer:
    """A NAOqi client that plays streamed arm trajectories with speech.

    ``url``: ``tcp://HOST:9559`` or ``tcps://HOST:9503`` (:func:`normalize_url`);
    ``user``/``token``: NAOqi 2.9 credentials.  ``log``: a callable taking one
    line (default: the ``cospeech.robot`` logger at INFO).  ``resync``: re-time
    late windows to the speech clock (see the module doc).  Use as a context
    manager or call :meth:`close`; after :meth:`play` (success or failure) the
    arms are at :data:`REST_POSE` with their stiffness as found.
    """

    joints: tuple[str, ...] = NAO_ARM_JOINTS

    def __init__(self, url: str, *, user: str | None = None, token: str | None = None,
                 timeout: float = 10.0, log: Callable[[str], None] | None = None, resync: bool = True):
        self.url = normalize_url(url)
        self.resync = resync
        self.log = log or _logger.info
        self.session = connect(self.url, user=user, token=token, timeout=timeout)
        self._services: dict[str, object] = {}
        self._futures: list = []          # our angleInterpolation futures still on the robot
        self._speech_future = None
        self._ready = None                # (future, duration) of a get-ready move started ahead
        self._saved_stiffness: list[float] | None = None
        self._closed = False

    # -- plumbing ------------------------------------------------------------------
    def service(self, name: str):
        """The proxy of NAOqi service ``name`` (cached); :class:`RobotError` if the robot lacks it."""
        if name not in self._services:
            try:
                self._services[name] = self.session.service(name)
            except RuntimeError as e:
                raise RobotError(f"{self.url} has no {name} service ({_first_line(e)})") from None
        return self._services[name]

    def _call(self, service: str, method: str, *args):
        """Synchronous call; remote errors become :class:`RobotError`."""
        try:
            return getattr(self.service(service), method)(*args)
        except RuntimeError as e:
            raise RobotError(f"{service}.{method}: {_first_line(e)}") from None

    def _async(self, service: str, method: str, *args):
        """Asynchronous call: a qi future (remote errors surface when it finishes)."""
        try:
            return getattr(self.service(service), method)(*args, _async=True)
        except RuntimeError as e:  # e.g. the connection is gone
            raise RobotError(f"{service}.{method}: {_first_line(e)}") from None

    def _wait(self, fut, what: str, timeout: float | None = None) -> None:
        """Poll ``fut`` (so Ctrl-C gets through) until it finishes; raise on error or timeout."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not fut.isFinished():
            if deadline is not None and time.monotonic() > deadline:
                raise RobotError(f"{what}: no answer within {timeout:g} s")
            fut.wait(_POLL_MS)
            self._check_futures()
        if fut.hasError():
            raise RobotError(f"{what}: {_first_line(fut.error())}")

    def _check_futures(self) -> None:
        for f, what in self._futures:
            if f.isFinished() and f.hasError():
                raise RobotError(f"{what}: {_first_line(f.error())}")
        s = self._speech_future
        if s is not None and s[0].isFinished() and s[0].hasError():
            raise RobotError(f"{s[1]}: {_first_line(s[0].error())}")

    def _interpolation_args(self, times_rel: np.ndarray, angles: np.ndarray):
        names = list(self.joints)
        angle_lists = [angles[:, j].tolist() for j in range(len(names))]
        time_lists = [times_rel.tolist() for _ in names]
        return names, angle_lists, time_lists, True

    def current_angles(self) -> np.ndarray:
        """Commanded arm angles now (rad, NAO_ARM_JOINTS order), ``ALMotion.getAngles(arms, False)``."""
        return np.asarray(self._call("ALMotion", "getAngles", list(self.joints), False), dtype=np.float64)

    # -- arms ------------------------------------------------------------------------
    def wake_arms(self) -> None:
        """Remember the arms' stiffnesses, then set them to 1.0 (required before any motion)."""
        if self._saved_stiffness is None:
            self._saved_stiffness = [float(s) for s in self._call("ALMotion", "getStiffnesses", list(self.joints))]
        self._call("ALMotion", "setStiffnesses", list(self.joints), [1.0] * len(self.joints))

    def _start_move(self, target, speed: float):
        """Send a straight move of the arms to ``target`` (rad) at peak ``speed`` rad/s, checked against the
        limits and URDF speeds from the current pose; returns ``(future, duration s)`` without waiting."""
        target = np.asarray(target, dtype=np.float64).reshape(1, -1)
        start = self.current_angles()
        duration = move_duration(start, target[0], speed)
        check_window(TrajectoryWindow([duration], target), start, 0.0)
        fut = self._async("ALMotion", "angleInterpolation", *self._interpolation_args(np.array([duration]), target))
        return fut, duration

    def move_to(self, target, speed: float, what: str) -> float:
        """Blocking straight move of the arms to ``target`` (rad) at peak ``speed`` rad/s; returns its duration."""
        fut, duration = self._start_move(target, speed)
        self._wait(fut, f"ALMotion.angleInterpolation ({what})", timeout=duration + 10.0)
        return duration

    def get_ready(self, pose, speed: float = PREPARE_SPEED) -> float:
        """Start (do not wait for) the arms' move to ``pose`` (rad); returns its duration (s).

        Call it ahead of :meth:`play`, while the speech is synthesised: play
        then waits only for what is left of this move and blends window 0 in
        from the pose reached, instead of a blocking move after window 0 is
        ready.  The arms are woken first; if :meth:`play` never comes, the
        player's :meth:`close` sends them to rest.
        """
        check_window(TrajectoryWindow([1.0], np.asarray(pose, dtype=np.float64).reshape(1, -1)))  # before waking
        self.wake_arms()
        fut, duration = self._start_move(pose, speed)
        self._futures.append((fut, "ALMotion.angleInterpolation (get ready)"))
        self._ready = (fut, duration)
        return duration

    def rest(self) -> None:
        """Arms to :data:`REST_POSE` slowly (:data:`REST_SPEED`), then their stiffness as found."""
        self.move_to(REST_POSE, REST_SPEED, "rest")
        if self._saved_stiffness is not None:
            self._call("ALMotion", "setStiffnesses", list(self.joints), self._saved_stiffness)
            self._saved_stiffness = None

    def stop(self) -> None:
        """Emergency path: stop speech, kill our arm tasks, go to rest; never raises (logs instead)."""
        with _sigint_deferred():
            if self._speech_future is not None:
                fut, what = self._speech_future
                with contextlib.suppress(Exception):
                    self._call(what.split(".")[0], "stopAll")
                fut.wait(1000)
                self._speech_future = None
            if self._saved_stiffness is None and not self._futures:
                return  # the arms were never woken, so never moved by us
            deadline = time.monotonic() + 3.0
            while True:
                with contextlib.suppress(Exception):
                    self._call("ALMotion", "killTasksUsingResources", list(self.joints))
                pending = [f for f, _ in self._futures if not f.isFinished()]
                if not pending or time.monotonic() > deadline:
                    break
                pending[0].wait(_POLL_MS)
            self._futures.clear()
            self._ready = None
            try:
                self.rest()
                self.log("arms at rest pose")
            except Exception as e:  # the robot is gone or refuses: report, nothing more to do
                self.log(f"could not move the arms to rest: {e}")

    # -- playback ----------------------------------------------------------------------
    def play(self, windows: Iterable[TrajectoryWindow | Trajectory], *, audio: str | None = None,
             text: str | None = None, lookahead: int = 1) -> PlayReport:
        """Play an utterance: the windows from ``windows`` with the speech, then rest.

        ``windows``: an iterable (typically a generator that generates and
        retargets window k+1 while k plays) of :class:`TrajectoryWindow` or
        :class:`~cospeech.io.Trajectory`, times from the utterance start
        (15 Hz), angles in rad.  ``audio``: path of a WAV *on the robot*
        (``ALAudioPlayer``); ``text``: spoken with ``ALTextToSpeech.say``
        (at most one of the two).  Both start with window 0's motion.
        ``lookahead``: windows allowed to wait on the robot behind the one
        playing.  On any exception (``KeyboardInterrupt`` included) the arms
        go to rest first, then it propagates.  Returns a :class:`PlayReport`.
        """
        if audio is not None and text is not None:
            raise UserError("give audio or text for the speech, not both")
        if lookahead < 1:
            raise UserError(f"lookahead must be >= 1, got {lookahead}")
        report = PlayReport(url=self.url, speech="audio" if audio else "text" if text else "none")
        t_call = time.monotonic()
        try:
            self._play(iter(windows), audio, text, lookahead, report, t_call)
        except BaseException as e:
            report.aborted = True
            report.error = "interrupted" if isinstance(e, KeyboardInterrupt) else str(e)
            self.log(f"stopping ({report.error}): arms to rest")
            self.stop()
            raise
        self.rest()
        self.log("arms at rest pose")
        return report

    def _next(self, it: Iterator) -> tuple[TrajectoryWindow | None, float]:
        t = time.monotonic()
        try:
            w = next(it)
        except StopIteration:
            return None, time.monotonic() - t
        if isinstance(w, Trajectory):
            w = TrajectoryWindow.from_trajectory(w)
        elif not isinstance(w, TrajectoryWindow):
            raise UserError(f"windows must be TrajectoryWindow or Trajectory, got {type(w).__name__}")
        return w, time.monotonic() - t

    def _timing(self, k: int, w: TrajectoryWindow, produce: float, sent: float, needed: float) -> WindowTiming:
        gen, ret = w.timing.get("generate_s"), w.timing.get("retarget_s")
        cost = produce if gen is None and ret is None else (gen or 0.0) + (ret or 0.0)
        return WindowTiming(index=k, frames=len(w.times), start_s=float(w.times[0]), end_s=float(w.times[-1]),
                            produce_s=produce, generate_s=gen, retarget_s=ret, sent_s=sent, needed_s=needed,
                            slack_s=needed - sent, margin_s=WINDOW_S - cost)

    def _play(self, it: Iterator, audio, text, lookahead: int, report: PlayReport, t_call: float) -> None:
        w, produce = self._next(it)
        if w is None:
            raise UserError("no trajectory windows to play")
        report.first_window_s = produce
        check_window(w)
        self.wake_arms()
        audio_id = None
        if audio is not None:
            audio_id = self._call("ALAudioPlayer", "loadFile", str(audio))
        elif text is not None:
            self.service("ALTextToSpeech")  # fetch the proxy now, not at t0
        t = time.monotonic()
        start, blended = self._settle(w, report)
        report.prepare_s = time.monotonic() - t

        origin = float(w.times[0])  # utterance time that t0 stands for
        t0 = time.monotonic()
        report.time_to_first_motion_s = t0 - t_call
        if audio_id is not None:
            self._speech_future = (self._async("ALAudioPlayer", "play", audio_id), "ALAudioPlayer.play")
        elif text is not None:
            self._speech_future = (self._async("ALTextToSpeech", "say", str(text)), "ALTextToSpeech.say")
        # robot_end / robot_pose: utterance time at which the robot runs out of motion, and the pose there
        robot_end, robot_pose = origin, start
        body_t, body_a = w.times[1:], blended[1:]  # keyframe 0 is where the arms are (get-ready / blend)
        pending: list = []  # (future or None, WindowTiming, [completion time]) of windows sent, not finished
        k = 0
        while w is not None:
            speech_now = origin + (time.monotonic() - t0) + SEND_LEAD_S
            dropped = 0
            if k and speech_now > robot_end and self.resync:  # late: the arms have been holding still
                rel, ang, dropped = resync_window(body_t, body_a, robot_pose, speech_now)
            else:
                rel, ang = body_t - robot_end, body_a
            fut, done = None, []
            if rel is not None and len(rel):
                check_window(TrajectoryWindow(rel, ang), robot_pose, 0.0)
                fut = self._async("ALMotion", "angleInterpolation", *self._interpolation_args(rel, ang))
                fut.addCallback(lambda _f, box=done: box.append(time.monotonic()))
                self._futures.append((fut, f"ALMotion.angleInterpolation (window {k})"))
            timing = self._timing(k, w, produce, time.monotonic() - t0, robot_end - origin if k else 0.0)
            timing.dropped = dropped
            report.windows.append(timing)
            pending.append((fut, timing, done))
            if k and timing.slack_s < 0:
                self.log(f"window {k} reached the robot {-timing.slack_s:.3f} s late"
                         + (f": {dropped} keyframes dropped to stay with the speech" if self.resync else
                            ": the arms paused"))
            if rel is not None and len(rel):
                robot_end, robot_pose = float(w.times[-1]), ang[-1]  # kept keyframes keep their utterance times
            last_t = float(w.times[-1])
            w, produce = self._next(it)  # window k+1 is produced while window k plays
            k += 1
            if w is None:
                break
            if w.times[0] <= last_t:
                raise UserError(f"window {k} starts at {w.times[0]:.3f} s, not after the previous "
                                f"window's end {last_t:.3f} s")
            body_t, body_a = w.times, w.angles
            while len(pending) > lookahead:  # at most `lookahead` windows wait behind the playing one
                self._finish(*pending.pop(0), t0, origin)
        for entry in pending:
            self._finish(*entry, t0, origin)
        report.motion_s = time.monotonic() - t0
        if self._speech_future is not None:
            fut, what = self._speech_future
            self._wait(fut, what, timeout=None)
            self._speech_future = None
        self._futures.clear()

    def _settle(self, w: TrajectoryWindow, report: PlayReport) -> tuple[np.ndarray, np.ndarray]:
        """Bring the arms to window 0's start: ``(pose at t0, window 0's angles to play from it)``.

        After :meth:`get_ready`: wait for that move to end, then blend window 0
        in from the pose reached (:func:`blend_in`); otherwise (or if no blend
        fits the speed limits) a blocking move to window 0's first keyframe.
        """
        if self._ready is not None:
            fut, duration = self._ready
            self._wait(fut, "ALMotion.angleInterpolation (get ready)", timeout=duration + 10.0)
            self._futures = [(f, what) for f, what in self._futures if f is not fut]
            self._ready = None
            pose = self.current_angles()
            angles, d = blend_in(w.times, w.angles, pose)
            if angles is not None:
                report.blend_s = d
                return pose, angles
        self.move_to(w.angles[0], PREPARE_SPEED, "get ready")
        return w.angles[0], w.angles

    def _finish(self, fut, timing: WindowTiming, done: list, t0: float, origin: float) -> None:
        if fut is not None:
            self._wait(fut, f"ALMotion.angleInterpolation (window {timing.index})")
            timing.done_s = (done[0] if done else time.monotonic()) - t0
            timing.lag_s = timing.done_s - (timing.end_s - origin)
            self._futures = [(f, w) for f, w in self._futures if f is not fut]
        self.log(timing.line())

    # -- life cycle ------------------------------------------------------------------
    def close(self) -> None:
        """Drop every proxy and future, then close the session (idempotent)."""
        if self._closed:
            return
        if self._saved_stiffness is not None:  # woken (get_ready) but never played: arms to rest first
            self.stop()
        self._closed = True
        self._futures.clear()
        self._speech_future = None
        self._services.clear()
        with contextlib.suppress(Exception):
            self.session.close()
        self.session = None

    def __enter__(self) -> "NaoPlayer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def play_trajectory(url: str, traj: Trajectory, *, audio: str | None = None, text: str | None = None,
                    frames: int = WINDOW_FRAMES, log: Callable[[str], None] | None = None,
                    user: str | None = None, token: str | None = None) -> PlayReport:
    """Connect, play a precomputed trajectory in ``frames``-keyframe windows with the speech, rest, close."""
    windows = check_windows(split_trajectory(traj, frames))
    with NaoPlayer(url, user=user, token=token, log=log) as player:
        return player.play(windows, audio=audio, text=text)


__all__ = ["BLEND_S", "LIMIT_TOL", "MIN_MOVE_S", "PREPARE_SPEED", "RESYNC_SPEED_FRACTION", "REST_POSE",
           "REST_SPEED", "SEND_LEAD_S", "TCP_PORT", "TLS_PORT", "WINDOW_FRAMES", "WINDOW_S", "NaoPlayer", "PlayReport",
           "RobotError", "TrajectoryWindow", "WindowTiming", "check_window", "check_windows", "connect",
           "blend_in", "move_duration", "normalize_url", "play_trajectory", "resync_window", "split_trajectory"]
