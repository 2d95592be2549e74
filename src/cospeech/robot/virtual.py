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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import FPS
from ..errors import UserError
from ..io import NAO_ARM_JOINTS, Trajectory, save_trajectory
from .nao import LIMIT_TOL, REST_POSE, REST_SPEED, _qi, move_duration, normalize_url
from .nao_model import NAO_JOINTS

DEFAULT_LISTEN = "tcp://127.0.0.1:9559"

#: Every joint the virtual robot knows: name -> (lower rad, upper rad, velocity rad/s), from the URDF.
JOINTS: dict[str, tuple[float, float, float]] = {
    n: (float(j["lower"]), float(j["upper"]), float(j["velocity"])) for n, j in NAO_JOINTS["joints"].items()}
_ARM = ("ShoulderPitch", "ShoulderRoll", "ElbowYaw", "ElbowRoll", "WristYaw", "Hand")
#: NAOqi chain names accepted wherever joint names are.
CHAINS: dict[str, tuple[str, ...]] = {
    "Head": ("HeadYaw", "HeadPitch"),
    "LArm": tuple("L" + j for j in _ARM),
    "RArm": tuple("R" + j for j in _ARM),
    "Body": tuple(JOINTS),
}
#: Arm angles of the postures ALRobotPosture knows (rad), from qibullet's NAO postures.
POSTURES: dict[str, dict[str, float]] = {k: dict(v) for k, v in NAO_JOINTS["postures_rad_qibullet"].items()
                                         if k != "source"}
#: Pose when the virtual robot starts: arms at the rest pose, every other joint 0.
INITIAL_POSE: dict[str, float] = {n: 0.0 for n in JOINTS} | dict(zip(NAO_ARM_JOINTS, REST_POSE.tolist()))


class CommandRejected(ValueError):
    """A command the virtual NAO refuses (unknown joint, out of limits, too fast, ...)."""


# ----------------------------------------------------------------------------
# Tasks and sounds
# ----------------------------------------------------------------------------

@dataclass
class _Item:
    """One motion task (``joints`` non-empty) or one sound (``joints`` empty).

    ``times[j]``/``targets[j]``: keyframe times relative to the start (s) and
    absolute angles (rad) of joint ``joints[j]``.  ``start_pose``: angle of
    each joint when the task started.  Times on the monotonic clock.
    """

    id: int
    kind: str
    joints: tuple[str, ...]
    times: list[np.ndarray]
    targets: list[np.ndarray]
    received: float
    duration: float
    promise: object = None
    on_done: object = None
    detail: dict = field(default_factory=dict)
    start: float | None = None
    end: float | None = None
    state: str = "queued"  # queued | running | done | killed | stopped
    start_pose: dict = field(default_factory=dict)

    def value(self, joint: str, t: float) -> float:
        """Commanded angle of ``joint`` at monotonic time ``t`` (linear between keyframes)."""
        j = self.joints.index(joint)
        tt = min(t, self.end if self.end is not None else t) - self.start
        xs = np.concatenate([[0.0], self.times[j]])
        ys = np.concatenate([[self.start_pose[joint]], self.targets[j]])
        return float(np.interp(tt, xs, ys))

    def to_json(self, epoch: float) -> dict:
        rel = (lambda t: None if t is None else round(t - epoch, 6))
        d = {"id": self.id, "kind": self.kind, "state": self.state, "joints": list(self.joints),
             "received": rel(self.received), "start": rel(self.start), "end": rel(self.end),
             "duration": round(self.duration, 6), **self.detail}
        if self.joints:
            d["times"] = [np.round(t, 6).tolist() for t in self.times]
            d["angles"] = [np.round(a, 6).tolist() for a in self.targets]
            d["start_pose"] = {k: round(v, 6) for k, v in self.start_pose.items()}
        return d


def _jsonable(x):
    """qi arguments -> strict JSON (non-finite floats become strings)."""
    if isinstance(x, bool) or x is None or isinstance(x, str):
        return x
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else str(float(x))
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_jsonable(v) for v in x]
    return repr(x)


def _is_number(x) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)


# ----------------------------------------------------------------------------
# The robot
# ----------------------------------------------------------------------------

class VirtualNao:
    """The virtual robot: state, validation, the task scheduler and the qi services.

    ``listen``: a ``tcp://HOST:PORT`` URL (port 0 picks a free port; see
    :attr:`url` after :meth:`start`).  ``speech_voice``: offline voice
    whose durations ``ALTextToSpeech.say`` takes.  Thread-safe; use as a
    context manager or call :meth:`close`.
    """

    def __init__(self, listen: str = DEFAULT_LISTEN, *, speech_voice: str = "en-us"):
        self.listen_url = normalize_url(listen)
        if not self.listen_url.startswith("tcp://"):
            raise UserError("the virtual NAO serves plain tcp:// only (the qi wheel cannot load a TLS certificate)")
        self.speech_voice = speech_voice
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
        from ..io import atomic_write

        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        out = [d / "commands.json"]
        with atomic_write(out[0], "w") as f:
            json.dump(self.log_dict(), f, indent=1, allow_nan=False)
        traj = self.trajectory()
        if traj is not None:
            out.append(save_trajectory(d / "trajectory.json", traj))
            if render:
                from ..audio import load_audio
                from .render_robot import render_trajectory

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

    # -- validation helpers --------------------------------------------------------------
    @staticmethod
    def joint_names(names, what: str) -> list[str]:
        if isinstance(names, str):
            names = [names]
        if not isinstance(names, (list, tuple)) or not names:
            raise CommandRejected(f"{what}: names must be a joint/chain name or a non-empty list of them")
        out = []
        for n in names:
            if not isinstance(n, str):
                raise CommandRejected(f"{what}: joint names must be strings, got {n!r}")
            if n in CHAINS:
                out += CHAINS[n]
            elif n in JOINTS:
                out.append(n)
            else:
                raise CommandRejected(f"{what}: unknown joint {n!r} (known: {', '.join(JOINTS)}; "
                                      f"chains {', '.join(CHAINS)})")
        dup = sorted({n for n in out if out.count(n) > 1})
        if dup:
            raise CommandRejected(f"{what}: joint(s) given twice: {', '.join(dup)}")
        return out

    @staticmethod
    def numbers(values, n: int, what: str) -> list[float]:
        """A number or a list of ``n`` numbers -> ``n`` floats (finite)."""
        vals = [values] * n if _is_number(values) else values
        if not isinstance(vals, (list, tuple)) or len(vals) != n or not all(_is_number(v) for v in vals):
            raise CommandRejected(f"{what}: expected a number or {n} numbers, got {_jsonable(values)!r}")
        vals = [float(v) for v in vals]
        if not all(math.isfinite(v) for v in vals):
            raise CommandRejected(f"{what}: NaN or infinite value in {_jsonable(vals)}")
        return vals

    @staticmethod
    def keyframe_lists(values, n: int, what: str, shared_ok: bool) -> list[list]:
        """angleLists/timeLists -> one list of numbers per joint (not yet checked for finiteness)."""
        if _is_number(values):
            lists = [[values]] * n if shared_ok or n == 1 else None
        elif isinstance(values, (list, tuple)) and values and all(_is_number(v) for v in values):
            if n == 1:
                lists = [list(values)]
            elif len(values) == n and not shared_ok:
                lists = [[v] for v in values]
            else:
                lists = [list(values)] * n if shared_ok else None
        elif isinstance(values, (list, tuple)) and len(values) == n:
            lists = []
            for v in values:
                if _is_number(v):
                    lists.append([v])
                elif isinstance(v, (list, tuple)) and v and all(_is_number(x) for x in v):
                    lists.append(list(v))
                else:
                    lists = None
                    break
        else:
            lists = None
        if lists is None:
            raise CommandRejected(f"{what}: expected one number or list of numbers per joint ({n} joints)")
        return lists

    def check_stiff(self, joints, what: str) -> None:
        limp = [j for j in joints if self._stiffness[j] <= 0.0]
        if limp:
            raise CommandRejected(f"{what}: stiffness is 0 on {', '.join(limp)}; call setStiffnesses "
                                  "(or wakeUp) before moving")

    def check_keyframes(self, joint: str, times: np.ndarray, angles: np.ndarray, start: float, what: str) -> None:
        lo, hi, vmax = JOINTS[joint]
        if not np.all(np.isfinite(times)):
            raise CommandRejected(f"{what}: {joint} has a NaN or infinite time")
        if not np.all(np.isfinite(angles)):
            raise CommandRejected(f"{what}: {joint} has a NaN or infinite angle")
        if times[0] <= 0:
            raise CommandRejected(f"{what}: {joint} first time {times[0]:g} s must be > 0")
        dt = np.diff(times)
        if np.any(dt <= 0):
            i = int(np.flatnonzero(dt <= 0)[0])
            raise CommandRejected(f"{what}: {joint} times must increase strictly "
                                  f"({times[i]:g} then {times[i + 1]:g} s)")
        bad = np.flatnonzero((angles < lo - LIMIT_TOL) | (angles > hi + LIMIT_TOL))
        if len(bad):
            i = int(bad[0])
            raise CommandRejected(f"{what}: {joint} angle {angles[i]:.6f} rad at {times[i]:g} s is outside "
                                  f"its limits [{lo:.6f}, {hi:.6f}]")
        speed = np.abs(np.diff(np.concatenate([[start], angles]))) / np.diff(np.concatenate([[0.0], times]))
        fast = np.flatnonzero(speed > vmax * (1 + 1e-6))
        if len(fast):
            i = int(fast[0])
            raise CommandRejected(f"{what}: {joint} would move at {speed[i]:.3f} rad/s before {times[i]:g} s "
                                  f"(limit {vmax:.3f} rad/s)")

    # -- tasks ---------------------------------------------------------------------------
    def add_task(self, kind: str, joints, times, targets, *, blocking: bool = True, on_done=None,
                 detail: dict | None = None) -> _Item:
        """Queue a validated motion task (lock held by the caller or not: takes it)."""
        qi = _qi()
        with self._cond:
            item = _Item(id=next(self._ids), kind=kind, joints=tuple(joints),
                         times=[np.asarray(t, dtype=np.float64) for t in times],
                         targets=[np.asarray(a, dtype=np.float64) for a in targets],
                         received=time.monotonic(), duration=max(float(t[-1]) for t in times),
                         promise=qi.Promise() if blocking else None, on_done=on_done, detail=detail or {})
            self._items.append(item)
            self._kick = True
            self._cond.notify_all()
        return item

    def add_sound(self, kind: str, duration: float, detail: dict) -> _Item:
        qi = _qi()
        with self._cond:
            now = time.monotonic()
            item = _Item(id=next(self._ids), kind=kind, joints=(), times=[], targets=[], received=now,
                         duration=float(duration), promise=qi.Promise(), detail=detail, start=now,
                         end=now + float(duration), state="running")
            self._items.append(item)
            self._kick = True
            self._cond.notify_all()
        return item

    def kill(self, joints=None, *, kinds=None, sounds: bool = False, queued: bool = False) -> int:
        """Stop running tasks using ``joints`` (all if None); also queued ones if ``queued``; returns the count."""
        now = time.monotonic()
        joints = None if joints is None else set(joints)
        done = []
        with self._cond:
            for it in self._items:
                if it.state not in ("running", "queued") or (bool(it.joints) == sounds):
                    continue
                if joints is not None and not joints & set(it.joints):
                    continue
                if kinds is not None and it.kind not in kinds:
                    continue
                if it.state == "queued" and not queued:
                    continue
                if it.state == "running":
                    it.end = now
                    for j in it.joints:
                        self._last_end[j] = now
                it.state = "stopped" if sounds else "killed"
                done.append(it)
            self._kick = True
            self._cond.notify_all()
        for it in done:
            self._settle(it)
        return len(done)

    def _settle(self, it: _Item, error: str | None = None) -> None:
        """Complete a finished item's future (outside the lock: qi sends the reply)."""
        if it.promise is None:
            return
        p, it.promise = it.promise, None
        with contextlib.suppress(Exception):
            if error is None:
                p.setValue(it.detail.get("result"))
            else:
                p.setError(error)

    def _run(self) -> None:
        """Scheduler: end tasks whose time is up, start postponed ones the instant their joints free up."""
        while True:
            finished = []
            with self._cond:
                if self._stopping:
                    return
                self._kick = False
                now = time.monotonic()
                changed = True
                while changed:
                    changed = False
                    running = sorted((it for it in self._items if it.state == "running" and it.end <= now),
                                     key=lambda it: it.end)
                    for it in running:
                        it.state = "done"
                        for j in it.joints:
                            self._last_end[j] = max(self._last_end[j], it.end)
                        finished.append(it)
                        changed = True
                    busy: set[str] = {j for it in self._items if it.state == "running" for j in it.joints}
                    for it in self._items:
                        if it.state != "queued":
                            continue
                        if busy & set(it.joints):
                            busy |= set(it.joints)  # FIFO: later tasks on these joints wait too
                            continue
                        start = max([it.received] + [self._last_end[j] for j in it.joints])
                        it.start_pose = {j: self._angle_at(j, start) for j in it.joints}
                        it.start, it.end = start, start + it.duration
                        self._check_start(it)
                        it.state = "running"
                        busy |= set(it.joints)
                        changed = True
                ends = [it.end for it in self._items if it.state == "running"]
                timeout = None if not ends else max(0.0, min(ends) - time.monotonic())
            for it in finished:
                if it.on_done is not None:
                    it.on_done()
                self._settle(it)
            with self._cond:
                if finished:
                    self._cond.notify_all()
                if not (self._stopping or self._kick):
                    self._cond.wait(0.5 if timeout is None else min(timeout, 0.5))


# ----------------------------------------------------------------------------
# Services (public methods are what qi registers; keep the real NAOqi signatures)
# ----------------------------------------------------------------------------

class _Service:
    name = ""

    def __init__(self, robot: VirtualNao):
        self._robot = robot

    def _do(self, method: str, args: dict, fn):
        return self._robot.record(self.name, method, args, fn)


class _Motion(_Service):
    name = "ALMotion"

    def setStiffnesses(self, names, stiffnesses):  # noqa: N802 - NAOqi API
        def fn():
            r = self._robot
            joints = r.joint_names(names, "setStiffnesses")
            vals = r.numbers(stiffnesses, len(joints), "setStiffnesses")
            if any(not 0.0 <= v <= 1.0 for v in vals):
                raise CommandRejected(f"setStiffnesses: stiffness must be in [0, 1], got {vals}")
            with r._lock:
                r._stiffness.update(zip(joints, vals))
        return self._do("setStiffnesses", {"names": names, "stiffnesses": stiffnesses}, fn)

    def getStiffnesses(self, names):  # noqa: N802 - NAOqi API
        def fn():
            joints = self._robot.joint_names(names, "getStiffnesses")
            with self._robot._lock:
                return [self._robot._stiffness[j] for j in joints]
        return self._do("getStiffnesses", {"names": names}, fn)

    def robotIsWakeUp(self):  # noqa: N802 - NAOqi API
        return self._do("robotIsWakeUp", {}, lambda: any(v > 0 for v in self._robot.stiffnesses().values()))

    def _move_arms(self, kind: str, target: dict, speed: float, on_done=None, result=None) -> _Item:
        r = self._robot
        now = time.monotonic()
        with r._lock:
            joints = list(target)
            start = [r._start_angle(j, now) for j in joints]
        duration = move_duration(start, [target[j] for j in joints], speed)
        return r.add_task(kind, joints, [[duration]] * len(joints), [[target[j]] for j in joints],
                          on_done=on_done, detail={"result": result})

    def wakeUp(self):  # noqa: N802 - NAOqi API
        def fn():
            r = self._robot
            with r._lock:
                r._stiffness.update({j: 1.0 for j in JOINTS})
            return self._move_arms("wakeUp", POSTURES["Stand"], REST_SPEED)
        return self._do("wakeUp", {}, fn)

    def rest(self):
        def fn():
            r = self._robot

            def limp():
                with r._lock:
                    r._stiffness.update({j: 0.0 for j in JOINTS})
            r.check_stiff(NAO_ARM_JOINTS, "rest")
            return self._move_arms("rest", dict(zip(NAO_ARM_JOINTS, REST_POSE.tolist())), REST_SPEED, on_done=limp)
        return self._do("rest", {}, fn)

    def angleInterpolation(self, names, angleLists, timeLists, isAbsolute):  # noqa: N802,N803 - NAOqi API
        def fn():
            r, what = self._robot, "angleInterpolation"
            joints = r.joint_names(names, what)
            angles = r.keyframe_lists(angleLists, len(joints), f"{what} angleLists", shared_ok=False)
            times = r.keyframe_lists(timeLists, len(joints), f"{what} timeLists", shared_ok=True)
            if not isinstance(isAbsolute, bool):
                raise CommandRejected(f"{what}: isAbsolute must be a bool, got {isAbsolute!r}")
            now = time.monotonic()
            with r._lock:
                r.check_stiff(joints, what)
                ts, As = [], []
                for j, a, t in zip(joints, angles, times):
                    if len(a) != len(t):
                        raise CommandRejected(f"{what}: {j} has {len(a)} angles but {len(t)} times")
                    a = np.array([float(x) for x in a])
                    t = np.array([float(x) for x in t])
                    start = r._start_angle(j, now)
                    if not isAbsolute:
                        a = start + a
                    r.check_keyframes(j, t, a, start, what)
                    ts.append(t)
                    As.append(a)
                return r.add_task(what, joints, ts, As)
        return self._do("angleInterpolation", {"names": names, "angleLists": angleLists, "timeLists": timeLists,
                                               "isAbsolute": isAbsolute}, fn)

    def angleInterpolationWithSpeed(self, names, targetAngles, maxSpeedFraction):  # noqa: N802,N803
        def fn():
            r, what = self._robot, "angleInterpolationWithSpeed"
            joints = r.joint_names(names, what)
            target = r.numbers(targetAngles, len(joints), what)
            frac = r.numbers(maxSpeedFraction, 1, what)[0]
            if not 0 < frac <= 1:
                raise CommandRejected(f"{what}: maxSpeedFraction must be in (0, 1], got {frac}")
            now = time.monotonic()
            with r._lock:
                r.check_stiff(joints, what)
                start = [r._start_angle(j, now) for j in joints]
                duration = max(max(abs(b - a) / (frac * JOINTS[j][2]) for j, a, b in zip(joints, start, target)),
                               1e-3)
                for j, a, b in zip(joints, start, target):
                    r.check_keyframes(j, np.array([duration]), np.array([b]), a, what)
                return r.add_task(what, joints, [[duration]] * len(joints), [[b] for b in target])
        return self._do(
            "angleInterpolationWithSpeed",
            {"names": names, "targetAngles": targetAngles, "maxSpeedFraction": maxSpeedFraction}, fn)

    def setAngles(self, names, angles, fractionMaxSpeed):  # noqa: N802,N803 - NAOqi API
        def fn():
            r, what = self._robot, "setAngles"
            joints = r.joint_names(names, what)
            target = r.numbers(angles, len(joints), what)
            frac = r.numbers(fractionMaxSpeed, 1, what)[0]
            if not 0 < frac <= 1:
                raise CommandRejected(f"{what}: fractionMaxSpeed must be in (0, 1], got {frac}")
            with r._lock:
                r.check_stiff(joints, what)
            r.kill(joints, kinds={"setAngles"}, queued=True)  # a new target replaces the previous one
            now = time.monotonic()
            with r._lock:
                start = [r._start_angle(j, now) for j in joints]
                times = [[max(abs(b - a) / (frac * JOINTS[j][2]), 1e-3)] for j, a, b in zip(joints, start, target)]
                for j, a, b, t in zip(joints, start, target, times):
                    r.check_keyframes(j, np.array(t), np.array([b]), a, what)
                r.add_task(what, joints, times, [[b] for b in target], blocking=False)
        return self._do("setAngles", {"names": names, "angles": angles, "fractionMaxSpeed": fractionMaxSpeed}, fn)

    def getAngles(self, names, useSensors):  # noqa: N802,N803 - NAOqi API (no sensors: commanded angles)
        def fn():
            joints = self._robot.joint_names(names, "getAngles")
            pose = self._robot.pose()
            return [pose[j] for j in joints]
        return self._do("getAngles", {"names": names, "useSensors": useSensors}, fn)

    def killTasksUsingResources(self, names):  # noqa: N802 - NAOqi API
        def fn():
            self._robot.kill(self._robot.joint_names(names, "killTasksUsingResources"))
        return self._do("killTasksUsingResources", {"names": names}, fn)

    def killAll(self):  # noqa: N802 - NAOqi API
        return self._do("killAll", {}, lambda: (self._robot.kill(None, queued=True), None)[1])


class _AudioPlayer(_Service):
    name = "ALAudioPlayer"

    def _length(self, path) -> float:
        import soundfile as sf

        if not isinstance(path, str) or not Path(path).is_file():
            raise CommandRejected(f"no such audio file on the robot: {path!r}")
        try:
            info = sf.info(path)
        except Exception as e:
            raise CommandRejected(f"{path}: not a readable audio file ({e})") from None
        if info.frames <= 0:
            raise CommandRejected(f"{path}: the audio file has no samples")
        return info.frames / info.samplerate

    def loadFile(self, fileName):  # noqa: N802,N803 - NAOqi API
        def fn():
            length = self._length(fileName)
            with self._robot._lock:
                i = len(self._robot._audio_files) + 1
                self._robot._audio_files[i] = (fileName, length)
            return i
        return self._do("loadFile", {"fileName": fileName}, fn)

    def _play(self, path, length):
        return self._robot.add_sound("audio", length, {"file": path})

    def play(self, id):  # noqa: A002 - NAOqi API
        def fn():
            with self._robot._lock:
                entry = self._robot._audio_files.get(id) if _is_number(id) else None
            if entry is None:
                raise CommandRejected(f"play: no loaded file with id {id!r} (call loadFile first)")
            return self._play(*entry)
        return self._do("play", {"id": id}, fn)

    def playFile(self, fileName):  # noqa: N802,N803 - NAOqi API
        return self._do("playFile", {"fileName": fileName}, lambda: self._play(fileName, self._length(fileName)))

    def getFileLength(self, id):  # noqa: N802,A002 - NAOqi API
        def fn():
            with self._robot._lock:
                entry = self._robot._audio_files.get(id) if _is_number(id) else None
            if entry is None:
                raise CommandRejected(f"getFileLength: no loaded file with id {id!r}")
            return float(entry[1])
        return self._do("getFileLength", {"id": id}, fn)

    def stopAll(self):  # noqa: N802 - NAOqi API
        return self._do("stopAll", {}, lambda: (self._robot.kill(None, kinds={"audio"}, sounds=True), None)[1])

    def unloadAllFiles(self):  # noqa: N802 - NAOqi API
        def fn():
            with self._robot._lock:
                self._robot._audio_files.clear()
        return self._do("unloadAllFiles", {}, fn)


class _TextToSpeech(_Service):
    name = "ALTextToSpeech"

    def say(self, stringToSay):  # noqa: N803 - NAOqi API
        def fn():
            from .. import SAMPLE_RATE, tts

            if not isinstance(stringToSay, str):
                raise CommandRejected(f"say: expected a string, got {stringToSay!r}")
            try:
                audio, sr = tts.speak(stringToSay, self._robot.speech_voice)
            except UserError as e:
                raise CommandRejected(f"say: {e}") from None
            return self._robot.add_sound("speech", len(audio) / (sr or SAMPLE_RATE), {"text": stringToSay})
        return self._do("say", {"stringToSay": stringToSay}, fn)

    def stopAll(self):  # noqa: N802 - NAOqi API
        return self._do("stopAll", {}, lambda: (self._robot.kill(None, kinds={"speech"}, sounds=True), None)[1])


class _RobotPosture(_Service):
    name = "ALRobotPosture"

    def goToPosture(self, postureName, maxSpeedFraction):  # noqa: N802,N803 - NAOqi API
        def fn():
            r = self._robot
            if postureName not in POSTURES:
                raise CommandRejected(f"goToPosture: unknown posture {postureName!r} "
                                      f"(known: {', '.join(POSTURES)})")
            frac = r.numbers(maxSpeedFraction, 1, "goToPosture")[0]
            if not 0 < frac <= 1:
                raise CommandRejected(f"goToPosture: maxSpeedFraction must be in (0, 1], got {frac}")
            target = POSTURES[postureName]
            with r._lock:
                r.check_stiff(list(target), "goToPosture")

            def reached():
                with r._lock:
                    r._posture = postureName
            speed = frac * min(JOINTS[j][2] for j in target)
            return _Motion(r)._move_arms("goToPosture", target, speed, on_done=reached, result=True)
        return self._do("goToPosture", {"postureName": postureName, "maxSpeedFraction": maxSpeedFraction}, fn)

    def getPosture(self):  # noqa: N802 - NAOqi API
        return self._do("getPosture", {}, lambda: self._robot._posture)

    def getPostureList(self):  # noqa: N802 - NAOqi API
        return self._do("getPostureList", {}, lambda: list(POSTURES))


class _Introspection(_Service):
    name = "CospeechVirtualNAO"

    def log(self):
        return json.dumps(self._robot.log_dict(), allow_nan=False)

    def trajectory(self):
        traj = self._robot.trajectory()
        return json.dumps(traj.to_json() if traj is not None else None)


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
