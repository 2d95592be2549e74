"""The virtual NAO over the real qi protocol (loopback): validation, task timing, speech, CLI recording.

Angles in radians, times in seconds; the virtual robot's records are seconds
since it started (``VirtualNao.epoch``, monotonic clock).
"""

from conftest import sigint_default
import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from cospeech.audio import save_wav
from cospeech.io import NAO_ARM_JOINTS, load_trajectory
from cospeech.robot.nao import player as nao_mod
from cospeech.robot.nao import REST_POSE, connect
from cospeech.robot.virtual import CHAINS, JOINTS, VirtualNao

CLI = "import sys, cospeech.cli as c; c.COMMANDS = ('robot',); sys.exit(c.main(sys.argv[1:]))"


@pytest.fixture
def robot():
    with VirtualNao("tcp://127.0.0.1:0") as r:
        yield r


@pytest.fixture
def client(robot):
    s = connect(robot.url)
    try:
        yield s
    finally:
        s.close()


def refused(call, *args):
    """The call's remote error message (it must fail both synchronously and as a future)."""
    fut = call(*args, _async=True)
    fut.wait(5000)
    assert fut.hasError(), f"accepted: {args}"
    with pytest.raises(RuntimeError) as e:
        call(*args)
    assert "CommandRejected" in str(e.value)
    return fut.error()


def test_every_invalid_command_is_refused_and_recorded(robot, client):
    m = client.service("ALMotion")
    arm = list(NAO_ARM_JOINTS)
    one = lambda v: [[v]] * 8  # noqa: E731
    # stiffness first: motion on limp joints is refused
    assert "stiffness is 0" in refused(m.angleInterpolation, arm, one(0.0), one(1.0), True)
    assert "stiffness must be in [0, 1]" in refused(m.setStiffnesses, arm, 1.5)
    m.setStiffnesses(["LArm", "RArm"], 1.0)
    assert m.getStiffnesses("LArm") == [1.0] * 6
    rest = REST_POSE.tolist()
    cases = {
        "unknown joint": (["LShoulderPitch", "LKnee"], [[0.0], [0.0]], [[1.0], [1.0]]),
        "outside its limits": (["LElbowRoll"], [[0.5]], [[2.0]]),                    # LElbowRoll <= -0.035
        "NaN or infinite angle": (["LShoulderPitch"], [[float("nan")]], [[1.0]]),
        "NaN or infinite time": (["LShoulderPitch"], [[rest[0]]], [[float("inf")]]),
        "increase strictly": (["LShoulderPitch"], [[1.0, 1.1, 1.2]], [[0.5, 0.4, 0.9]]),
        "must be > 0": (["LShoulderPitch"], [[rest[0]]], [[0.0]]),
        "would move at": (["LShoulderPitch"], [[rest[0] - 2.0]], [[0.1]]),            # 20 rad/s > 8.27
        "angles but": (["LShoulderPitch"], [[1.0, 1.1]], [[1.0]]),
        "given twice": (["LShoulderPitch", "LArm"], one(0.0)[:7], one(1.0)[:7]),
    }
    for reason, args in cases.items():
        assert reason in refused(m.angleInterpolation, *args, True), reason
    assert "isAbsolute must be a bool" in refused(m.angleInterpolation, ["LShoulderPitch"], [[1.0]], [[1.0]], 1)
    assert "fractionMaxSpeed" in refused(m.setAngles, "LShoulderPitch", 1.0, 0.0)
    # the valid counterpart of each is accepted, and nothing refused ever moved
    assert robot.motions() == []
    m.angleInterpolation(["LShoulderPitch"], [[rest[0] - 0.2]], [[0.2]], True)
    assert len(robot.motions()) == 1
    ev = robot.events()
    bad = [e for e in ev if not e["ok"]]
    assert len(bad) == 2 * (len(cases) + 4) and all(e["error"] for e in bad)
    assert ev[-1]["method"] == "angleInterpolation" and ev[-1]["ok"]
    assert json.loads(client.service("CospeechVirtualNAO").log())["events"][0]["ok"] is False


def test_chains_names_and_limits_come_from_the_urdf():
    assert JOINTS["LElbowRoll"] == (-1.54462, -0.0349066, 7.19407)
    assert JOINTS["RShoulderRoll"][:2] == (-1.32645, 0.314159)
    assert set(NAO_ARM_JOINTS) <= set(CHAINS["LArm"]) | set(CHAINS["RArm"])
    assert len(CHAINS["Body"]) == 14


def test_busy_joints_postpone_the_next_task_to_the_instant_the_first_ends(robot, client):
    m = client.service("ALMotion")
    m.setStiffnesses("Body", 1.0)
    j = ["LShoulderPitch", "RShoulderPitch"]
    a0 = REST_POSE[[0, 4]].tolist()
    a0 = np.array(a0)  # compare as arrays; send Python floats (qi refuses numpy scalars)
    lo, hi = (a0 - 0.3).tolist(), a0.tolist()
    f1 = m.angleInterpolation(j, [[lo[0]], [lo[1]]], [[0.3], [0.3]], True, _async=True)
    f2 = m.angleInterpolation(j, [[hi[0]], [hi[1]]], [[0.2], [0.2]], True, _async=True)
    time.sleep(0.15)
    mid = m.getAngles(j, False)
    assert np.allclose(mid, a0 - 0.15, atol=0.03)  # linear between keyframes
    assert f1.wait(3000) and not f1.hasError() and f2.wait(3000) is not None and not f2.hasError()
    t1, t2 = robot.motions()
    assert t2["received"] < t1["end"] and t2["start"] == pytest.approx(t1["end"], abs=1e-9)
    assert t1["end"] - t1["start"] == pytest.approx(0.3, abs=1e-6)
    assert np.allclose(m.getAngles(j, False), a0, atol=1e-9)
    # killing: the running task stops where it is; killAll drops queued ones too
    far = (a0 - 1.0).tolist()
    f3 = m.angleInterpolation(j, [[far[0]], [far[1]]], [[2.0], [2.0]], True, _async=True)
    time.sleep(0.2)
    m.killTasksUsingResources(["LArm"])
    assert f3.wait(2000) and not f3.hasError()
    assert robot.motions()[-1]["state"] == "killed" and robot.wait_idle(1.0)


def test_rest_wakeup_posture_and_speech(robot, client, tmp_path, monkeypatch):
    robot.rest_speed = 4.0  # quicker wakeUp/rest moves (0.5 rad/s on the real path)
    monkeypatch.setattr(nao_mod, "MIN_MOVE_S", 0.1)
    m, post = client.service("ALMotion"), client.service("ALRobotPosture")
    assert not m.robotIsWakeUp()
    m.wakeUp()
    assert m.robotIsWakeUp()
    assert "unknown posture" in refused(post.goToPosture, "Sit", 0.5)
    assert post.goToPosture("StandInit", 0.8) is True and post.getPosture() == "StandInit"
    m.rest()
    assert np.allclose(m.getAngles(list(NAO_ARM_JOINTS), False), REST_POSE, atol=1e-9)
    assert m.getStiffnesses("Body") == [0.0] * 14
    player, tts = client.service("ALAudioPlayer"), client.service("ALTextToSpeech")
    assert "no such audio file" in refused(player.loadFile, str(tmp_path / "missing.wav"))
    wav = save_wav(tmp_path / "a.wav", np.zeros(4000, np.float32))
    i = player.loadFile(str(wav))
    assert player.getFileLength(i) == pytest.approx(0.25)
    t = time.monotonic()
    player.play(i)
    assert time.monotonic() - t == pytest.approx(0.25, abs=0.1)
    f = tts.say("Hello there, robot.", _async=True)
    time.sleep(0.1)
    tts.stopAll()
    assert f.wait(2000) and not f.hasError()
    kinds = {d["kind"]: d["state"] for d in robot.items()}
    assert kinds["audio"] == "done" and kinds["speech"] == "stopped"


def test_credentials_go_through_the_qi_authenticator(robot, monkeypatch):
    sent = []
    original = nao_mod._Authenticator.initialAuthData
    monkeypatch.setattr(nao_mod._Authenticator, "initialAuthData",
                        lambda self: sent.append(original(self)) or original(self))
    s = connect(robot.url, user="nao", token="secret")
    try:
        assert s.service("ALMotion").getStiffnesses("LArm") == [0.0] * 6
    finally:
        s.close()
    assert sent == [{"user": "nao", "token": "secret"}]
    from cospeech.errors import UserError
    with pytest.raises(UserError, match="both a user"):
        connect(robot.url, user="nao")
    with pytest.raises(UserError, match="cannot connect"):
        connect("tcp://127.0.0.1:1", timeout=2.0)
    assert nao_mod.normalize_url("nao.local") == "tcp://nao.local:9559"
    assert nao_mod.normalize_url("tcps://10.0.0.5") == "tcps://10.0.0.5:9503"


def test_cli_virtual_records_and_renders_what_it_received(tmp_path):
    rec = tmp_path / "rec"
    proc = subprocess.Popen([sys.executable, "-c", CLI, "robot", "virtual", "--listen", "tcp://127.0.0.1:0",
                             "--record", str(rec), "--render"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=sigint_default)
    try:
        line = proc.stdout.readline()
        assert "listening on tcp://127.0.0.1:" in line, proc.stderr.read()
        url = line.split()[-1]
        s = connect(url)
        m = s.service("ALMotion")
        m.setStiffnesses(list(NAO_ARM_JOINTS), 1.0)
        t = np.arange(1, 16) / 15
        lift = np.zeros(8)
        lift[[0, 4]] = 0.6  # both ShoulderPitch: raise the arms forward and back
        target = REST_POSE - lift * np.sin(math.pi * t[:, None] / t[-1])
        m.angleInterpolation(list(NAO_ARM_JOINTS), [target[:, j].tolist() for j in range(8)],
                             [t.tolist()] * 8, True)
        with pytest.raises(RuntimeError):
            m.angleInterpolation("LShoulderPitch", 9.0, 1.0, True)
        s.close()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    log = json.loads((rec / "commands.json").read_text())
    assert [e["ok"] for e in log["events"] if e["method"] == "angleInterpolation"] == [True, False]
    traj = load_trajectory(rec / "trajectory.json")
    assert traj.fps == 15 and len(traj.times) == 16
    assert np.allclose(traj.angles[-1], target[-1], atol=1e-6)
    assert (rec / "robot.mp4").stat().st_size > 1000
    assert os.access(rec / "robot.mp4", os.R_OK)
