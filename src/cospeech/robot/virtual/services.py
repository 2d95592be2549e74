"""The qi services of the virtual NAO (ALMotion, ALAudioPlayer, ALTextToSpeech, ALRobotPosture).

Holds the service classes :class:`~cospeech.robot.virtual.robot.VirtualNao`
registers: ``ALMotion``, ``ALAudioPlayer``, ``ALTextToSpeech``,
``ALRobotPosture`` and the ``CospeechVirtualNAO`` introspection service.
Their public methods are what qi registers, with the real NAOqi names and
argument lists.  Used by :mod:`cospeech.robot.virtual.robot`.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ...errors import UserError
from ...io import NAO_ARM_JOINTS
from ..nao.player import REST_POSE, move_duration
from .checks import JOINTS, POSTURES, CommandRejected, _is_number
from .tasks import _Item

if TYPE_CHECKING:
    from .robot import VirtualNao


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
            return self._move_arms("wakeUp", POSTURES["Stand"], self._robot.rest_speed)
        return self._do("wakeUp", {}, fn)

    def rest(self):
        def fn():
            r = self._robot

            def limp():
                with r._lock:
                    r._stiffness.update({j: 0.0 for j in JOINTS})
            r.check_stiff(NAO_ARM_JOINTS, "rest")
            return self._move_arms("rest", dict(zip(NAO_ARM_JOINTS, REST_POSE.tolist())), self._robot.rest_speed, on_done=limp)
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
            from ... import SAMPLE_RATE, tts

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
