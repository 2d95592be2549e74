"""``robot play`` / NaoPlayer / the deployment loop against the virtual NAO over real qi (loopback).

Angles in radians, times in seconds, keyframes at 15 Hz.  The virtual robot
runs in this process; clients run in subprocesses where the brief asks
for a clean exit (no abort at interpreter exit).
"""

from conftest import sigint_default
import http.server
import json
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from cospeech import skeleton as sk
from cospeech.audio import save_wav
from cospeech.errors import UserError
from cospeech.io import NAO_ARM_JOINTS, Trajectory, load_trajectory, save_trajectory
from cospeech.robot.nao import player as nao_mod
from cospeech.robot.deploy import Deployment, OpenAIChat, gesture_windows, latency_summary, ready_pose
from cospeech.robot.nao import REST_POSE, WINDOW_S, NaoPlayer, RobotError, TrajectoryWindow, split_trajectory
from cospeech.robot.virtual import JOINTS, VirtualNao

CLI = "import sys, cospeech.cli as c; c.COMMANDS = ('robot',); sys.exit(c.main(sys.argv[1:]))"
FPS = 15
LOWER = np.array([JOINTS[j][0] for j in NAO_ARM_JOINTS])
UPPER = np.array([JOINTS[j][1] for j in NAO_ARM_JOINTS])
SPEED = np.array([JOINTS[j][2] for j in NAO_ARM_JOINTS])


def gesture_trajectory(seconds: float) -> Trajectory:
    """Smooth in-limit gestures (rad) at 15 Hz, every joint moving, peak speed ~2 rad/s."""
    t = np.arange(int(round(seconds * FPS))) / FPS
    centre = np.array([0.9, 0.35, -1.0, -0.8, 0.9, -0.35, 1.0, 0.8])
    amp = np.array([0.5, 0.25, 0.4, 0.4, 0.5, 0.25, 0.4, 0.4])
    return Trajectory(centre + amp * np.sin(2 * np.pi * 0.6 * t[:, None] + np.arange(8)), t)


def cli(*args, timeout=90):
    return subprocess.run([sys.executable, "-c", CLI, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def assert_clean_exit(returncode, stderr, expected=0):
    assert returncode == expected, stderr
    for bad in ("terminate called", "Aborted", "core dumped", "Traceback"):
        assert bad not in stderr, stderr


@pytest.fixture
def robot():
    with VirtualNao("tcp://127.0.0.1:0") as r:
        yield r


@pytest.fixture
def fast_moves(monkeypatch):
    """Get-ready and rest moves at 4 rad/s instead of 1 and 0.5 (still < the URDF's 7.2), at least 0.2 s
    instead of 0.5: shorter tests.  The 20-s and Ctrl-C tests run the real constants."""
    monkeypatch.setattr(nao_mod, "PREPARE_SPEED", 4.0)
    monkeypatch.setattr(nao_mod, "REST_SPEED", 4.0)
    monkeypatch.setattr(nao_mod, "MIN_MOVE_S", 0.2)


def keyframes(tasks):
    """Absolute keyframe times (s, from the first task's start) and angles (n, 8) of consecutive tasks."""
    t0 = tasks[0]["start"]
    ts = np.concatenate([t["start"] - t0 + np.array(t["times"][0]) for t in tasks])
    angles = np.concatenate([np.array(t["angles"]).T for t in tasks])
    return ts, angles


def check_rest_at_end(robot):
    assert robot.wait_idle(10)
    last = robot.motions()[-1]
    assert last["state"] == "done" and np.allclose(np.array(last["angles"])[:, -1], REST_POSE, atol=1e-6)
    assert np.allclose([robot.pose()[j] for j in NAO_ARM_JOINTS], REST_POSE, atol=1e-9)
    speed = np.abs(np.array(last["angles"])[:, -1] - [last["start_pose"][j] for j in NAO_ARM_JOINTS])
    assert np.all(speed / last["times"][0][-1] <= nao_mod.REST_SPEED * (1 + 1e-4))  # reached slowly (JSON: 6 decimals)
    assert all(robot.stiffnesses()[j] == 0.0 for j in NAO_ARM_JOINTS)  # as the robot was found


@pytest.mark.slow
def test_play_20s_trajectory_with_audio_end_to_end(robot, tmp_path):
    traj = gesture_trajectory(20.0)
    save_trajectory(tmp_path / "t.json", traj)
    traj = load_trajectory(tmp_path / "t.json")  # what the player reads (6 decimals)
    save_wav(tmp_path / "s.wav", 0.1 * np.sin(2 * np.pi * 220 * np.arange(20 * 16000) / 16000))
    r = cli("robot", "play", "--url", robot.url, "--audio", tmp_path / "s.wav", "--traj", tmp_path / "t.json",
            "--report", tmp_path / "rep.json")
    assert_clean_exit(r.returncode, r.stderr)
    assert robot.wait_idle(10)
    events = robot.events()
    assert all(e["ok"] for e in events), [e for e in events if not e["ok"]]
    moves = robot.motions()
    assert len(moves) == 12  # get-ready, 10 windows of 30 keyframes, rest
    windows = moves[1:-1]
    assert [len(w["times"][0]) for w in windows] == [29] + [30] * 9  # keyframe 0 is the get-ready target
    # stiffness before any motion; speech started with window 0
    first_motion = next(i for i, e in enumerate(events) if e["method"] == "angleInterpolation")
    stiff = [i for i, e in enumerate(events) if e["method"] == "setStiffnesses"]
    assert stiff[0] < first_motion and events[stiff[0]]["args"]["stiffnesses"] == [1.0] * 8
    audio = next(d for d in robot.items() if d["kind"] == "audio")
    assert abs(audio["start"] - windows[0]["start"]) < 0.05 and audio["state"] == "done"
    assert np.allclose(np.array(moves[0]["angles"])[:, -1], traj.angles[0], atol=1e-6)
    # no gap: each window was on the robot before the previous one ended and started exactly then
    for a, b in zip(windows, windows[1:]):
        assert b["received"] < a["end"] - 0.5
        assert b["start"] == pytest.approx(a["end"], abs=1e-9)
        assert b["times"][0][0] == pytest.approx(1 / FPS, abs=1e-6)  # continues the last keyframe at 15 Hz
    ts, angles = keyframes(windows)
    assert np.allclose(ts, traj.times[1:], atol=2e-6)  # the utterance's 15 Hz grid, end to end
    assert np.allclose(angles, traj.angles[1:], atol=2e-6)
    # every command inside the URDF limits and speeds (checked here independently of the robot)
    for m in moves:
        a = np.array(m["angles"]).T
        t = np.array(m["times"][0])
        start = np.array([m["start_pose"][j] for j in NAO_ARM_JOINTS])
        assert np.all(a >= LOWER - 1e-6) and np.all(a <= UPPER + 1e-6)
        v = np.abs(np.diff(np.vstack([start, a]), axis=0)) / np.diff(np.concatenate([[0.0], t]))[:, None]
        assert np.all(v <= SPEED) and "violations" not in m
    check_rest_at_end(robot)
    rep = json.loads((tmp_path / "rep.json").read_text())
    assert len(rep["windows"]) == 10 and rep["gaps"] == 0 and not rep["aborted"]
    assert all(w["slack_s"] > 1.5 for w in rep["windows"][1:])
    assert all(w["margin_s"] == pytest.approx(WINDOW_S, abs=0.01) for w in rep["windows"])
    assert "window   9" in r.stderr and "gaps 0" in r.stderr


def test_ctrl_c_mid_play_sends_the_arms_to_rest_and_exits_cleanly(robot, tmp_path):
    save_trajectory(tmp_path / "t.json", gesture_trajectory(12.0))
    save_wav(tmp_path / "s.wav", np.zeros(12 * 16000, np.float32))
    proc = subprocess.Popen([sys.executable, "-c", CLI, "robot", "play", "--url", robot.url, "--audio",
                             str(tmp_path / "s.wav"), "--traj", str(tmp_path / "t.json")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=sigint_default)
    try:
        deadline = time.monotonic() + 20
        while len(robot.motions()) < 3 and time.monotonic() < deadline:  # get-ready, window 0, window 1
            time.sleep(0.02)
        time.sleep(0.3)
        t_int = time.monotonic() - robot.epoch
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert_clean_exit(proc.returncode, err, expected=130)
    assert "interrupted" in err and "arms at rest pose" in err
    check_rest_at_end(robot)
    later = [e for e in robot.events() if e["t"] >= t_int]
    methods = [e["method"] for e in later]
    assert "stopAll" in methods and "killTasksUsingResources" in methods
    assert methods.index("killTasksUsingResources") < len(methods) - 1 - methods[::-1].index("angleInterpolation")
    states = [m["state"] for m in robot.motions()]
    assert "killed" in states and states[-1] == "done"
    assert next(d for d in robot.items() if d["kind"] == "audio")["state"] == "stopped"
    assert not any("violations" in m for m in robot.motions())


def test_an_error_mid_play_sends_the_arms_to_rest_and_closes(robot, fast_moves):
    windows = split_trajectory(gesture_trajectory(3.0), 10)

    def failing():
        yield windows[0]
        yield windows[1]
        raise RuntimeError("generator exploded")

    player = NaoPlayer(robot.url, log=lambda s: None)
    with player, pytest.raises(RuntimeError, match="generator exploded"):
        player.play(failing())
    assert player.session is None  # closed
    check_rest_at_end(robot)


def test_a_command_the_robot_refuses_stops_the_utterance_safely(robot, fast_moves, monkeypatch):
    traj = gesture_trajectory(2.0)
    bad = traj.angles.copy()
    bad[20:, 3] = 0.3  # LElbowRoll must stay <= -0.035 rad: the virtual NAO refuses window 2
    monkeypatch.setattr(nao_mod, "check_window", lambda *a, **k: None)  # let it reach the robot
    lines = []
    with NaoPlayer(robot.url, log=lines.append) as player, pytest.raises(RobotError, match="outside its limits"):
        player.play(split_trajectory(Trajectory(bad, traj.times), 10))
    assert any(not e["ok"] and "LElbowRoll" in e["error"] for e in robot.events())
    check_rest_at_end(robot)
    assert any("stopping" in s for s in lines)


def test_the_player_refuses_bad_windows_before_the_robot_moves(robot, fast_moves):
    t = np.arange(5) / FPS
    nan = np.tile(REST_POSE, (5, 1))
    nan[2, 0] = np.nan
    fast = np.tile(REST_POSE, (5, 1))
    fast[3, 0] -= 1.0  # 15 rad/s
    with NaoPlayer(robot.url, log=lambda s: None) as player:
        for angles, msg in ((nan, "NaN"), (fast, "rad/s")):
            with pytest.raises(UserError, match=msg):
                player.play([TrajectoryWindow(t, angles)])
        assert robot.motions() == [] and robot.events() == []  # refused before anything was sent
        with pytest.raises(UserError, match="not after the previous"):  # window 1 repeats window 0's times
            player.play([TrajectoryWindow(t, np.tile(REST_POSE, (5, 1)))] * 2)
    assert len(robot.motions()) == 3  # get-ready, window 0, rest
    check_rest_at_end(robot)


class _LLMStub(http.server.BaseHTTPRequestHandler):
    requests: list = []

    def do_POST(self):  # noqa: N802
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        type(self).requests.append((self.path, self.headers.get("Authorization"), body))
        data = json.dumps({"choices": [{"message": {"role": "assistant",
                                                    "content": "Sure! I can wave my hands while we talk."}}]})
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.end_headers()
        self.wfile.write(data.encode())

    def log_message(self, *a):
        pass


class PacedSource:
    """A stand-in gesture source: the frames WindowStream would release for the audio so far, after
    ``delay`` s of "generation" per push (arms swinging around the TED mean pose)."""

    def __init__(self, delay):
        self.delay, self.samples, self.out = delay, 0, 0

    def frames(self, n):
        k = self.out + np.arange(n)
        v = np.tile(sk.MEAN_DIR_VEC.astype(np.float64), (n, 1)).reshape(n, 42, 3)
        lu = sk.BONE["left_shoulder", "left_elbow"]
        v[:, lu, 2] -= 0.5 * np.sin(2 * np.pi * 0.5 * k / FPS)  # swing the left upper arm forward/back
        self.out += n
        return sk.normalize_vectors(v.reshape(n, 126)).astype(np.float32)

    def push(self, chunk):
        time.sleep(self.delay)
        self.samples += len(chunk)
        return self.frames(self.samples * FPS // 16000 - self.out)

    def flush(self):
        return self.frames(0)


def test_deployment_loop_llm_tts_gestures_robot(robot, fast_moves):
    _LLMStub.requests = []
    server = http.server.HTTPServer(("127.0.0.1", 0), _LLMStub)
    th = threading.Thread(target=server.serve_forever, daemon=True)
    th.start()
    try:
        llm = OpenAIChat(f"http://127.0.0.1:{server.server_port}/v1", "stub", api_key="k")
        with NaoPlayer(robot.url, log=lambda s: None) as player, \
                Deployment(lambda: PacedSource(0.25), player=player, llm=llm, asr=lambda audio: "Hi robot",
                           ready=ready_pose()) as dep:
            report = dep.respond(audio=np.zeros(16000, np.float32))
    finally:
        server.shutdown()
        server.server_close()
    path, auth, body = _LLMStub.requests[0]
    assert path == "/v1/chat/completions" and auth == "Bearer k"
    assert body["model"] == "stub" and body["messages"][-1] == {"role": "user", "content": "Hi robot"}
    assert report.reply_text.startswith("Sure!") and llm.messages[-1]["role"] == "assistant"
    assert report.asr_s is not None and report.llm_s is not None and report.speech_s > 2.0
    n = len(report.windows)
    assert n >= 2 and report.real_time
    for w in report.windows:
        assert w.generate_s == pytest.approx(0.25, abs=0.15) and w.retarget_s < 0.05
        assert w.margin_s == pytest.approx(WINDOW_S - w.generate_s - w.retarget_s)
    play = report.play
    assert play.gaps == 0 and len(play.windows) == n and all(w.slack_s > 0 for w in play.windows[1:])
    assert sum(w.frames for w in play.windows) == int(report.speech_s * FPS)
    # the arms headed for the ready pose when the turn began; window 0 was blended in from it, with no
    # second get-ready move: get ready, the windows, rest
    assert play.blend_s is not None and len(robot.motions()) == n + 2
    first = robot.motions()[0]
    assert np.allclose(np.array(first["angles"])[:, -1], ready_pose(), atol=1e-9)
    assert next(d for d in robot.items() if d["kind"] == "audio")["state"] == "done"
    assert all(e["ok"] for e in robot.events())
    check_rest_at_end(robot)
    s = latency_summary(report.windows)
    assert s["real_time"] and s["windows"] == n


def test_gesture_windows_time_and_continue_across_windows():
    audio = np.zeros(5 * 16000, np.float32)
    ws = list(gesture_windows(audio, PacedSource(0.0)))
    assert [len(w.times) for w in ws] == [34, 30, 11]  # chunks of 36,267 then 32,000 samples (5 s = 75 frames)
    t = np.concatenate([w.times for w in ws])
    assert np.allclose(t, np.arange(75) / FPS)
    assert all({"generate_s", "retarget_s", "first_frame"} <= set(w.timing) for w in ws)
    with pytest.raises(UserError, match="empty"):
        next(gesture_windows(np.zeros(0), PacedSource(0.0)))
    with pytest.raises(UserError, match="shape"):
        next(gesture_windows(audio, lambda chunk: np.zeros((3, 5))))


@pytest.mark.slow
def test_play_with_a_model_generates_while_it_plays(robot, fast_moves, tmp_path, monkeypatch):
    from cospeech import checkpoint
    from cospeech.config import preset
    from cospeech.models.denoiser import build_denoiser

    import torch

    torch.manual_seed(0)
    ckpt = checkpoint.save(tmp_path / "tiny.safetensors", build_denoiser(preset("tiny")), kind="prior",
                           cfg=preset("tiny"))
    # in this process (torch is loaded already); the subprocess exits are covered by the tests above
    import cospeech.cli as cli_mod

    monkeypatch.setattr(cli_mod, "COMMANDS", ("robot",))
    assert cli_mod.main(["robot", "play", "--url", robot.url, "--text", "Hello there, nice to meet you today.",
                         "--model", str(ckpt), "--sampler", "ddim", "--steps", "2",
                         "--report", str(tmp_path / "rep.json")]) == 0
    rep = json.loads((tmp_path / "rep.json").read_text())
    assert len(rep["windows"]) >= 2 and rep["gaps"] == 0
    # the arms headed for the ready pose before the speech existed; window 0 was blended in from there
    assert rep["blend_s"] is not None and rep["first_send_s"] < rep["first_window_s"] + rep["prepare_s"] + 0.1
    assert np.allclose(np.array(robot.motions()[0]["angles"])[:, -1], ready_pose(), atol=1e-9)
    assert all(w["generate_s"] is not None and w["margin_s"] > 0 for w in rep["windows"])
    assert all(e["ok"] for e in robot.events())
    assert next(d for d in robot.items() if d["kind"] == "audio")["state"] == "done"
    check_rest_at_end(robot)
    # the deployment loop without a robot: per-window latency report
    assert cli_mod.main(["robot", "deploy", "--dry-run", "--model", str(ckpt), "--steps", "2", "--text",
                         "Hello there.", "--report", str(tmp_path / "turns.json")]) == 0
    turn = json.loads((tmp_path / "turns.json").read_text())[0]
    assert turn["reply_text"] == "Hello there." and turn["play"] is None and turn["real_time"] in (True, False)
    assert turn["windows"][0]["margin_s"] == pytest.approx(
        WINDOW_S - turn["windows"][0]["generate_s"] - turn["windows"][0]["retarget_s"])
    # a style needs a personalized model (refused for the prior before anything moves)
    import argparse

    from cospeech.cli.robot import _source_factory
    from cospeech.style import Style, save_style

    save_style(tmp_path / "me.style.npz", Style(np.zeros(256, np.float32), "sha256:" + "0" * 64, {}))
    args = argparse.Namespace(model=str(ckpt), style=str(tmp_path / "me.style.npz"), sampler="ddim", steps=4,
                              precision="fp32", compile=False, eta=0.0,
                              g_a=None, g_s=None, seed=0, device="cpu")
    with pytest.raises(UserError, match="a style needs a personalized model"):
        _source_factory(args)


def test_personalized_checkpoint_streams_with_its_own_style_only(tmp_path):
    import argparse

    import torch

    from cospeech import checkpoint
    from cospeech.cli.robot import _source_factory
    from cospeech.config import preset
    from cospeech.models import build_personalized
    from cospeech.style import Style, StyleError, model_fingerprint, save_style

    torch.manual_seed(0)
    model = build_personalized(preset("tiny"))
    ckpt = checkpoint.save(tmp_path / "p.safetensors", model, kind="personalized", cfg=preset("tiny"))
    s = np.random.default_rng(0).normal(size=256).astype(np.float32)
    save_style(tmp_path / "me.style.npz", Style(s, model_fingerprint(model), {"kind": "enrollment"}))
    save_style(tmp_path / "other.style.npz", Style(s, "sha256:" + "1" * 64, {}))
    args = argparse.Namespace(model=str(ckpt), style=str(tmp_path / "me.style.npz"), sampler="ddim", steps=2,
                              precision="fp32", compile=False, eta=0.0,
                              g_a=None, g_s=None, seed=0, device="cpu")
    stream = _source_factory(args)()
    assert stream.generator.styled and stream.generator.g_s == 6.0  # the config's g_s, composite guidance
    ws = list(gesture_windows(np.zeros(36267, np.float32), stream))  # one 34-frame window
    assert sum(len(w.times) for w in ws) == 36267 * 15 // 16000
    args.eta = 1.0  # DDIM with DDPM's step noise: another window, the same shape
    noisy = list(gesture_windows(np.zeros(36267, np.float32), _source_factory(args)()))
    assert [len(w.times) for w in noisy] == [len(w.times) for w in ws]
    assert not np.allclose(noisy[0].angles, ws[0].angles)
    for sampler, eta in (("ddim", -1.0), ("dpm_solver_pp", 1.0)):
        args.sampler, args.eta = sampler, eta
        with pytest.raises(UserError, match="goes with the ddim sampler"):
            _source_factory(args)
    args.sampler, args.eta = "ddim", 0.0
    args.style = str(tmp_path / "other.style.npz")
    with pytest.raises(StyleError, match="belongs to another model"):
        _source_factory(args)


def test_a_late_window_is_retimed_to_stay_with_the_speech(robot, fast_moves, tmp_path):
    traj = gesture_trajectory(1.6)
    windows = split_trajectory(traj, 6)  # 0.4-s windows

    def slow():
        for k, w in enumerate(windows):
            if k == 2:
                time.sleep(0.9)  # produced from t0 on (window 1 went at once); needed at 0.73 s
            yield w

    wav = save_wav(tmp_path / "s.wav", np.zeros(int(1.6 * 16000), np.float32))
    with NaoPlayer(robot.url, log=lambda s: None) as player:
        rep = player.play(slow(), audio=str(wav))
    late = rep.windows[2]
    assert late.slack_s < -0.1 and 1 <= late.dropped < 6 and rep.gaps >= 1
    assert rep.windows[0].dropped == rep.windows[1].dropped == 0
    assert all(e["ok"] for e in robot.events())
    audio_start = next(d for d in robot.items() if d["kind"] == "audio")["start"]
    w2 = robot.motions()[3]  # get-ready, windows 0, 1, 2, ...
    t_kept = traj.times[12 + late.dropped:18]
    assert np.allclose(w2["start"] + np.array(w2["times"][0]) - audio_start, t_kept, atol=0.04)  # on the speech clock
    assert abs(rep.windows[-1].lag_s) < 0.05  # the rest continues in sync
    check_rest_at_end(robot)


def test_resync_window_drops_past_keyframes_and_respects_speed():
    t = np.arange(10) / FPS
    a = np.tile(REST_POSE, (10, 1))
    rel, ang, dropped = nao_mod.resync_window(t, a, REST_POSE, 0.25)
    assert dropped == 4 and np.allclose(rel, t[4:] - 0.25) and np.all(rel > 0)
    far = a.copy()
    far[:, 0] -= 1.0  # 1 rad away: needs >= 1 / (0.7 * 8.27) = 0.17 s
    rel, ang, dropped = nao_mod.resync_window(t, far, REST_POSE, 0.25)
    assert rel[0] >= 1.0 / (0.7 * 8.26797) and dropped == 7
    assert nao_mod.resync_window(t, a, REST_POSE, 1.0) == (None, None, 10)


def test_cli_play_refuses_a_bad_trajectory_before_connecting(tmp_path, monkeypatch):
    import cospeech.cli as cli_mod

    monkeypatch.setattr(cli_mod, "COMMANDS", ("robot",))
    traj = gesture_trajectory(1.0)
    a = traj.angles.copy()
    a[7, 0] += 1.0  # a 15 rad/s jump
    save_trajectory(tmp_path / "bad.json", Trajectory(a, traj.times))
    assert cli_mod.main(["robot", "play", "--url", "tcp://127.0.0.1:1", "--text", "Hi.",
                         "--traj", str(tmp_path / "bad.json")]) == 2
    # a missing model or style, or an unknown voice: refused before connecting (port 1 would fail)
    for extra in (["--model", str(tmp_path / "nope")], ["--model", "model", "--style", str(tmp_path / "x.npz")],
                  ["--model", "model", "--voice", "xx-nope"]):
        assert cli_mod.main(["robot", "play", "--url", "tcp://127.0.0.1:1", "--text", "Hi.", *extra]) == 2


def test_blend_in_keeps_the_motion_fades_the_offset_and_respects_the_limits():
    traj = gesture_trajectory(2.0)
    t, a = traj.times, traj.angles
    same, d = nao_mod.blend_in(t, a, a[0])
    assert d == pytest.approx(6 / FPS) and np.array_equal(same, a)  # already there: the motion, untouched
    pose = a[0] + np.array([0.3, -0.1, 0.4, 0.0, -0.2, 0.1, -0.3, 0.0])
    out, d = nao_mod.blend_in(t, a, pose)
    k = int(round(d * FPS))
    assert np.allclose(out[0], pose, atol=1e-12) and np.allclose(out[k:], a[k:], atol=1e-12)
    u = t[:k] / d
    assert np.allclose(out[:k], a[:k] + (1 - u * u * (3 - 2 * u))[:, None] * (pose - a[0]), atol=1e-12)
    nao_mod.check_window(TrajectoryWindow(t[1:], out[1:]), out[0], t[0])  # in the limits and the URDF speeds
    # a joint at its limit: the shifted motion would leave it, the convex blend stays inside
    edge = a.copy()
    edge[:, 3] = UPPER[3] - 0.3 + 0.295 * np.minimum(1.0, t / 0.2)  # LElbowRoll rises to 5 mrad under its limit
    pose = np.r_[edge[0, :3], UPPER[3] - 0.1, edge[0, 4:]]  # 0.2 rad above window 0's start
    assert np.any(edge[:6, 3] + 0.2 * (1 - t[:6] / 0.4) > UPPER[3])  # the shifted motion would leave the limit
    out, d = nao_mod.blend_in(t, edge, pose)
    assert np.all(out <= UPPER + 1e-9) and np.all(out >= LOWER - 1e-9) and out[0, 3] == pytest.approx(pose[3])
    k = int(round(d * FPS))
    u = t[:k] / d
    assert np.allclose(out[:k], pose + (u * u * (3 - 2 * u))[:, None] * (edge[:k] - pose), atol=1e-12)  # convex
    # too far to blend in inside the window: the caller makes the blocking move
    short = TrajectoryWindow(t[:3], a[:3])
    assert nao_mod.blend_in(short.times, short.angles, a[0] + 1.0) == (None, None)


def test_get_ready_ahead_then_play_starts_window_0_at_once(robot, fast_moves, tmp_path):
    traj = gesture_trajectory(2.0)
    ready = REST_POSE + np.array([0.2, 0.1, 0.2, 0.1, -0.2, -0.1, -0.2, -0.1])
    wav = save_wav(tmp_path / "s.wav", np.zeros(int(2.0 * 16000), np.float32))
    with NaoPlayer(robot.url, log=lambda s: None) as player:
        duration = player.get_ready(ready)
        assert 0.2 <= duration < 1.0
        time.sleep(duration + 0.1)  # as if the speech took that long to synthesise
        rep = player.play(split_trajectory(traj, 10), audio=str(wav))
    assert rep.blend_s is not None and rep.prepare_s < 0.1 and rep.first_send_s < 0.1
    moves = robot.motions()
    assert np.allclose(np.array(moves[0]["angles"])[:, -1], ready, atol=1e-9)  # the get-ready move
    w0 = np.array(moves[1]["angles"]).T  # window 0 follows it directly, starting from the ready pose
    k = int(round(rep.blend_s * FPS))
    assert np.allclose(w0[k - 1:], traj.angles[k:10], atol=2e-6)  # the gesture itself after the blend
    assert all(e["ok"] for e in robot.events())
    check_rest_at_end(robot)


def test_get_ready_without_play_still_ends_at_rest(robot, fast_moves):
    with NaoPlayer(robot.url, log=lambda s: None) as player:
        player.get_ready(REST_POSE + 0.1 * np.array([1, 1, 1, 1, -1, -1, -1, -1.0]))
        with pytest.raises(UserError, match="outside"):
            player.get_ready(np.full(8, 9.0))
    check_rest_at_end(robot)
