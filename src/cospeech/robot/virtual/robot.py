"""A virtual NAO: a real NAOqi (``qi``) peer that validates and records every command.

:class:`VirtualNao` listens on a standalone ``qi.Session`` (default
``tcp://127.0.0.1:9559``) and registers these services, each a subset of the
real NAOqi API with the real names and argument lists:

``ALMotion``
    ``setStiffnesses(names, stiffnesses)``, ``getStiffnesses(names)``,
    ``wakeUp()``, ``rest()``, ``robotIsWakeUp()``,
    ``angleInterpolation(names, angleLists, timeLists, isAbsolute)``,
    ``angleInterpolationWithSpeed(names, targetAngles, maxSpeedFraction)``,
    ``setAngles(names, angles, fractionMaxSpeed)``, ``getAngles(names, useSensors)``,
    ``killTasksUsingResources(names)``, ``killAll()``.  ``wakeUp`` sets every
    stiffness to 1 and moves the arms to ``Stand``; ``rest`` moves the arms to
    :data:`cospeech.robot.nao.REST_POSE` and then sets every stiffness to 0
    (the real ones also stand up / crouch the legs, which are not modelled);
    ``getAngles`` returns the commanded angles (there are no sensors).
``ALAudioPlayer``
    ``loadFile(fileName) -> id``, ``play(id)``, ``playFile(fileName)``,
    ``getFileLength(id) -> s``, ``stopAll()``, ``unloadAllFiles()``.  Files
    are read from *this* machine's file system (as the real service reads the
    robot's); any format libsndfile reads.
``ALTextToSpeech``
    ``say(text)``, ``stopAll()``; the duration is that of the project's
    offline voice (:func:`cospeech.tts.speak`, ``en-us``).
``ALRobotPosture``
    ``goToPosture(postureName, maxSpeedFraction) -> bool``, ``getPosture()``,
    ``getPostureList()``; the arm part of ``Stand`` and ``StandInit``.
``CospeechVirtualNAO`` (not NAOqi: introspection for tests)
    ``log() -> JSON`` (every call and every task), ``trajectory() -> JSON``.

Joints: the 14 of ``cospeech/assets/nao_joints.json`` (head, arms, wrists,
hands; limits and speeds from the NAO URDF) and the chains ``Head``, ``LArm``,
``RArm``, ``Body`` (= all 14; legs are not modelled).  Angles in radians,
times in seconds, speeds in rad/s.

Validation — a refused command raises inside the service method, so the
client's call (or future) fails with ``CommandRejected: <reason>``; nothing
moves.  Every command is checked for: known joint names, no duplicates;
finite numbers of the right count; angles inside the URDF limits (±1e-6 rad);
keyframe times finite, > 0 and strictly increasing; joint speeds between
consecutive keyframes — and from the pose the task will start from —
within the URDF velocity limits; stiffness > 0 on every commanded joint when
the command arrives; stiffness values in [0, 1]; speed fractions in (0, 1].
(The real ALMotion clips silently instead; the virtual robot is strict on
purpose.)

Motion model.  As in ALMotion, each blocking call is a *task* that books its
joints; a task whose joints are busy is *postponed* (FIFO) and starts the
instant the blocking task ends, so back-to-back windows play without a
gap; a command that arrives after the previous task has ended starts on
arrival, and the difference is recorded as a gap.  Between keyframes the
joints move linearly (ALMotion uses Bézier curves; the keyframes are the
same).  The call's future completes when the task ends (killed tasks
complete at the kill).  Records use the system-wide monotonic clock
(``time.monotonic``), so a client on the same machine can compare times.

Recording.  :meth:`VirtualNao.save` writes ``commands.json`` (every call:
receipt time, arguments, accepted or the reason for refusal; every task:
receipt, start, end, state, keyframes), ``trajectory.json`` (the arm
joints it executed, sampled at 15 Hz, io format, time 0 = the first speech
start, else the first motion) and with ``render=True`` ``robot.mp4``
(:func:`cospeech.robot.render_robot.render_trajectory`, with the played
speech when it was a readable file).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import threading
import time
from pathlib import Path

import numpy as np

from ... import FPS
from ...errors import UserError
from ...io import NAO_ARM_JOINTS, Trajectory, save_trajectory
from ..nao.player import REST_SPEED
from ..nao.session import _qi, normalize_url
from .checks import CHAINS, INITIAL_POSE, JOINTS, POSTURES, CommandRejected, _Checks, _jsonable
from .services import _AudioPlayer, _Introspection, _Motion, _RobotPosture, _TextToSpeech
from .tasks import _Item, _Scheduler

DEFAULT_LISTEN = "tcp://127.0.0.1:9559"


class VirtualNao(_Checks, _Scheduler):
    """The virtual robot: state, validation, the task scheduler and the qi services.

    ``listen``: a ``tcp://HOST:PORT`` URL (port 0 picks a free port; see
    :attr:`url` after :meth:`start`).  ``speech_voice``: offline voice
    whose durations ``ALTextToSpeech.say`` takes.  ``rest_speed``: peak
    joint speed (rad/s) of the ``wakeUp``/``rest`` arm moves (default: the
    real player's :data:`~cospeech.robot.nao.REST_SPEED`); the services read
    :attr:`rest_speed` at call time.  Thread-safe; use as a context manager
    or call :meth:`close`.
    """

    def __init__(self, listen: str = DEFAULT_LISTEN, *, speech_voice: str = "en-us",
                 rest_speed: float = REST_SPEED):
        self.listen_url = normalize_url(listen)
        if not self.listen_url.startswith("tcp://"):
            raise UserError("the virtual NAO serves plain tcp:// only (the qi wheel cannot load a TLS certificate)")
        self.speech_voice = speech_voice
        self.rest_speed = float(rest_speed)
        self.epoch = time.monotonic()
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self._ids = itertools.count(1)
        self._items: list[_Item] = []
        self._events: list[dict] = []
        self._stiffness = {n: 0.0 for n in JOINTS}
        self._last_end = {n: -math.inf for n in JOINTS}
        self._posture = "Unknown"
        self._audio_files: dict[int, tuple[str, float]] = {}
        self._stopping = False
        self._kick = False  # set with notify: something changed since the scheduler last looked
        self._thread: threading.Thread | None = None
        self.session = None
        self.url: str | None = None

    # -- life cycle -------------------------------------------------------------------
    def start(self) -> str:
        """Listen and register the services; returns the URL clients connect to."""
        qi = _qi()
        qi.logging.setFilters("-qimessaging.servicedirectory")  # one INFO line per registered service
        self.session = qi.Session()
        try:
            self.session.listenStandalone(self.listen_url)
        except RuntimeError as e:
            self.session.close()
            self.session = None
            raise UserError(f"cannot listen on {self.listen_url}: {str(e).strip().splitlines()[-1]}") from None
        self.url = next((u for u in self.session.endpoints() if u.startswith("tcp://")), self.session.endpoints()[0])
        self._thread = threading.Thread(target=self._run, name="virtual-nao-scheduler", daemon=True)
        self._thread.start()
        for name, svc in (("ALMotion", _Motion(self)), ("ALAudioPlayer", _AudioPlayer(self)),
                          ("ALTextToSpeech", _TextToSpeech(self)), ("ALRobotPosture", _RobotPosture(self)),
                          ("CospeechVirtualNAO", _Introspection(self))):
            self.session.registerService(name, svc)
        return self.url

    def close(self) -> None:
        """Fail every pending call, stop the scheduler and close the session (idempotent)."""
        with self._cond:
            if self._stopping:
                return
            self._stopping = True
            pending = [it for it in self._items if it.state in ("queued", "running")]
            now = time.monotonic()
            for it in pending:
                if it.state == "running":
                    it.end = now
                it.state = "killed"
            self._cond.notify_all()
        for it in pending:
            self._settle(it, error="virtual NAO shut down")
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self.session is not None:
            with contextlib.suppress(Exception):
                self.session.close()
            self.session = None

    def __enter__(self) -> "VirtualNao":
        if self.session is None:
            self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- records ----------------------------------------------------------------------
    def events(self) -> list[dict]:
        """Every service call so far: ``t`` (s since start), service, method, args, ok, error, item."""
        with self._lock:
            return [dict(e) for e in self._events]

    def items(self) -> list[dict]:
        """Every motion task and sound: kind, state, joints, received/start/end (s since start), keyframes."""
        with self._lock:
            return [it.to_json(self.epoch) for it in self._items]

    def motions(self, kind: str = "angleInterpolation") -> list[dict]:
        """The accepted motion tasks of ``kind`` in order of receipt."""
        return [d for d in self.items() if d["kind"] == kind]

    def log_dict(self) -> dict:
        return {"url": self.url, "epoch_monotonic": self.epoch, "events": self.events(), "items": self.items(),
                "stiffness": self.stiffnesses()}

    def stiffnesses(self) -> dict[str, float]:
        with self._lock:
            return dict(self._stiffness)

    def wait_idle(self, timeout: float = 10.0) -> bool:
        """Block until no task or sound is queued or running; False on timeout."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while any(it.state in ("queued", "running") for it in self._items):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.05))
        return True

    def pose(self, t: float | None = None) -> dict[str, float]:
        """Commanded angle of every joint at monotonic time ``t`` (default: now)."""
        t = time.monotonic() if t is None else t
        with self._lock:
            return {n: self._angle_at(n, t) for n in JOINTS}

    def trajectory(self, fps: float = FPS) -> Trajectory | None:
        """The 8 arm joints as executed, sampled at ``fps`` Hz over the motion; None if nothing moved.

        Time 0 is the start of the first sound (the utterance) if one played,
        else the start of the first arm motion; earlier samples have negative
        times.
        """
        with self._lock:
            arm = set(NAO_ARM_JOINTS)
            moves = [it for it in self._items if it.start is not None and arm & set(it.joints)]
            if not moves:
                return None
            sounds = [it.start for it in self._items if not it.joints and it.start is not None]
            t_first = min(it.start for it in moves)
            t_last = max(it.end if it.end is not None else time.monotonic() for it in moves)
            origin = min(sounds) if sounds else t_first
            n = int(math.floor((t_last - t_first) * fps + 1e-9)) + 1
            ts = t_first + np.arange(n) / fps
            angles = np.array([[self._angle_at(j, t) for j in NAO_ARM_JOINTS] for t in ts])
        return Trajectory(angles=angles, times=ts - origin, fps=fps)

    def played_audio(self) -> str | None:
        """Path of the first audio file played (the utterance), if any."""
        with self._lock:
            for it in self._items:
                if it.kind == "audio" and it.start is not None:
                    return it.detail.get("file")
        return None

    def save(self, directory, *, render: bool = False) -> list[Path]:
        """Write ``commands.json``, ``trajectory.json`` (if anything moved), and ``robot.mp4`` if ``render``."""
        from ...io import atomic_write

        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        out = [d / "commands.json"]
        with atomic_write(out[0], "w") as f:
            json.dump(self.log_dict(), f, indent=1, allow_nan=False)
        traj = self.trajectory()
        if traj is not None:
            out.append(save_trajectory(d / "trajectory.json", traj))
            if render:
                from ...audio import load_audio
                from ..render_robot import render_trajectory

                audio = None
                path = self.played_audio()
                if path:
                    with contextlib.suppress(UserError):
                        audio = load_audio(path)
                out.append(render_trajectory(traj, d / "robot.mp4", audio=audio, progress=False))
        return out

    # -- state (hold the lock) ---------------------------------------------------------
    def _angle_at(self, joint: str, t: float) -> float:
        last = None
        for it in self._items:
            if joint in it.joints and it.start is not None and it.start <= t:
                last = it
        return INITIAL_POSE[joint] if last is None else last.value(joint, t)

    def _start_angle(self, joint: str, now: float) -> float:
        """Angle a new task on ``joint`` will start from: the last queued/running target, else the pose now."""
        for it in reversed(self._items):
            if joint in it.joints and it.state in ("queued", "running"):
                return float(it.targets[it.joints.index(joint)][-1])
        return self._angle_at(joint, now)

    def _check_start(self, it: _Item) -> None:
        """A postponed task validated against the previous task's target may start elsewhere (that task
        was killed): record the implied first-segment speed if it breaks the limit."""
        for j, t, a in zip(it.joints, it.times, it.targets):
            speed = abs(float(a[0]) - it.start_pose[j]) / float(t[0])
            if speed > JOINTS[j][2] * (1 + 1e-6):
                it.detail.setdefault("violations", []).append(
                    f"{j} started {speed:.3f} rad/s fast (limit {JOINTS[j][2]:.3f}): the task before it was killed")

    # -- events -------------------------------------------------------------------------
    def record(self, service: str, method: str, args: dict, fn):
        """Run ``fn()`` for a call, record it (accepted or why not), re-raise refusals."""
        t = time.monotonic()
        ev = {"t": round(t - self.epoch, 6), "service": service, "method": method, "args": _jsonable(args)}
        try:
            result = fn()
        except CommandRejected as e:
            ev.update(ok=False, error=str(e))
            with self._lock:
                self._events.append(ev)
            raise
        except Exception as e:  # a bug in the virtual robot: still refuse, with its type
            ev.update(ok=False, error=f"{type(e).__name__}: {e}")
            with self._lock:
                self._events.append(ev)
            raise CommandRejected(f"{service}.{method}: internal error {type(e).__name__}: {e}") from e
        item = result if isinstance(result, _Item) else None
        ev.update(ok=True, error=None, item=item.id if item else None)
        with self._lock:
            self._events.append(ev)
        if item is not None:
            return item.promise.future() if item.promise is not None else None
        return result


def serve(listen: str = DEFAULT_LISTEN, *, record: str | None = None, render: bool = False,
          ready=None, stop: threading.Event | None = None) -> VirtualNao:
    """Run a virtual NAO until ``stop`` is set (or Ctrl-C); then save to ``record`` if given.

    ``ready(url)`` is called once it listens.  Returns the (closed) robot.
    """
    robot = VirtualNao(listen)
    url = robot.start()
    stop = stop or threading.Event()
    try:
        if ready is not None:
            ready(url)
        while not stop.wait(0.1):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        robot.close()
        if record is not None:
            robot.save(record, render=render)
    return robot


__all__ = ["CHAINS", "DEFAULT_LISTEN", "INITIAL_POSE", "JOINTS", "POSTURES", "CommandRejected",
           "VirtualNao", "serve"]
