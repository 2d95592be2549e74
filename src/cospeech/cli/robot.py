"""``cospeech robot``: NAO playback over NAOqi, a virtual NAO, robot rendering, the deployment loop.

    cospeech robot virtual --listen tcp://127.0.0.1:9559 --record rec/ --render
    cospeech robot play --url tcp://127.0.0.1:9559 --audio speech.wav --traj traj.json
    cospeech robot play --url tcp://nao.local:9559 --text "Hello there" --model run/ --style me.style.npz
    cospeech robot render traj.json --out nao.mp4 --motion human.npz --audio speech.wav
    cospeech robot deploy --url tcp://127.0.0.1:9559 --model run/ --llm-url http://127.0.0.1:8000/v1

Speech for ``play``/``deploy``: ``--audio WAV`` is played by ``ALAudioPlayer``
from ``--robot-audio PATH`` (where the robot sees the file; default: the same
absolute path, right for a virtual NAO on this machine — for a real robot
copy it first, e.g. ``scp speech.wav nao@HOST:/home/nao/``).  ``--text`` is
synthesised with the offline TTS (``--voice``) and that WAV is played the
same way, so the gestures match the speech; ``--robot-tts`` lets the robot
say the text with its own voice instead (``ALTextToSpeech``).

Gestures: ``--traj`` plays a precomputed trajectory (cut into 30-frame
windows); ``--model RUN [--style STYLE.npz]`` generates window by window
with :class:`cospeech.generation.WindowStream` (``--style``: a
``NAME.style.npz`` made by ``cospeech enroll`` with that model), retargets each
window and plays it while the next is generated.  NAOqi 2.9 (``tcps://HOST:9503``): ``--user nao`` and the
password in the environment variable named by ``--password-env`` (default
``NAOQI_PASSWORD``).  Exit status: 0 done, 1 the robot refused or failed, 2
bad input, 130 interrupted (the arms are at rest in every case).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import tempfile
from pathlib import Path

import numpy as np

from ..config import ddim_eta_options
from ..errors import UserError
from .common import (add_g_s_max_t_arg, add_sampling_args, add_smooth_arg, g_s_max_t_from_args, output_path,
                     sampling_from_args, smooth_from_args)
from .generate import PRECISIONS

DESCRIPTION = ("NAO robot: play trajectories with speech over NAOqi (qi), serve a validating virtual NAO, "
               "render NAO's arms beside the human motion, run the text -> speech -> gestures -> robot loop.")


def register(subparsers) -> None:
    p = subparsers.add_parser("robot", help="NAO: play over NAOqi, virtual NAO, render, deployment loop",
                              description=DESCRIPTION)
    sub = p.add_subparsers(dest="robot_command", metavar="ACTION", parser_class=type(p))
    sub.required = True

    v = sub.add_parser("virtual", help="serve a virtual NAO that validates and records every command",
                       description="A real qi service (ALMotion, ALAudioPlayer, ALTextToSpeech, ALRobotPosture "
                                   "subsets) that refuses unknown joints, out-of-limit angles, too-fast motion, "
                                   "non-increasing times and motion without stiffness. Stop with Ctrl-C.")
    v.add_argument("--listen", default="tcp://127.0.0.1:9559", help="URL to serve (port 0: any free port)")
    v.add_argument("--record", default=None, metavar="DIR",
                   help="on exit, write commands.json and trajectory.json (io format) here")
    v.add_argument("--render", action="store_true", help="with --record: also render robot.mp4")
    v.set_defaults(func=run_virtual)

    pl = sub.add_parser("play", help="play gestures with speech on a NAO (or virtual NAO)",
                        description="Wake the arms, stream the gesture windows with the speech, rest the arms.")
    _add_robot_args(pl)
    speech = pl.add_mutually_exclusive_group(required=True)
    speech.add_argument("--audio", default=None, metavar="WAV", help="speech audio file")
    speech.add_argument("--text", default=None, help="text to speak (offline TTS, or --robot-tts)")
    gest = pl.add_mutually_exclusive_group()
    gest.add_argument("--traj", default=None, metavar="TRAJ.json", help="precomputed trajectory")
    gest.add_argument("--model", default=None, metavar="RUN",
                      help="checkpoint, run directory or shipped model name to generate with (default, without "
                           "--traj: the shipped model)")
    _add_generation_args(pl)
    _add_speech_args(pl)
    pl.add_argument("--frames", type=int, default=30, help="keyframes per streamed window of --traj (default 30)")
    pl.add_argument("--report", default=None, metavar="OUT.json", help="write the per-window timing here")
    pl.set_defaults(func=run_play)

    r = sub.add_parser("render", help="render a NAO trajectory (beside the human motion) to MP4/GIF",
                       description="NAO's arms by forward kinematics from the URDF offsets, front and side view.")
    r.add_argument("traj", metavar="TRAJ.json", help="robot trajectory (io format)")
    r.add_argument("--out", required=True, help="output video, .mp4 or .gif (or .png for one frame)")
    r.add_argument("--motion", default=None, metavar="HUMAN.npz", help="human motion drawn beside the robot")
    r.add_argument("--audio", default=None, metavar="WAV", help="sound track (default: audio in --motion)")
    r.add_argument("--frame", type=int, default=0, help="with a .png output: the frame to draw")
    r.add_argument("--title", default=None)
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=run_render)

    d = sub.add_parser("deploy", help="conversation loop: (LLM) -> offline TTS -> gestures -> robot",
                       description="One turn per --text, or per line of standard input. Prints the latency "
                                   "equation per window: margin = 2.27 s - (generation + retarget).")
    d.add_argument("--url", default=None, help="robot URL (omit with --dry-run)")
    d.add_argument("--dry-run", action="store_true", help="no robot: generate, retarget and time only")
    d.add_argument("--model", default=None, metavar="RUN",
                   help="checkpoint, run directory or shipped model name (default: the shipped model)")
    d.add_argument("--text", default=None, help="one user turn (default: read turns from stdin)")
    d.add_argument("--llm-url", default=None, help="OpenAI-compatible base URL, e.g. http://127.0.0.1:8000/v1")
    d.add_argument("--llm-model", default="default", help="model name sent to the LLM endpoint")
    d.add_argument("--llm-key-env", default="OPENAI_API_KEY", metavar="VAR",
                   help="environment variable holding the LLM API key (optional)")
    d.add_argument("--system", default=None, help="LLM system prompt")
    d.add_argument("--robot-audio-dir", default=None, metavar="DIR",
                   help="where the robot sees the synthesised WAVs (default: the local folder)")
    d.add_argument("--report", default=None, metavar="OUT.json", help="write every turn's timing here")
    _add_generation_args(d)
    _add_speech_args(d, robot_audio=False)
    _add_auth_args(d)
    d.set_defaults(func=run_deploy)


def _add_auth_args(p) -> None:
    p.add_argument("--user", default=None, help="NAOqi 2.9 user (tcps://HOST:9503), e.g. nao")
    p.add_argument("--password-env", default="NAOQI_PASSWORD", metavar="VAR",
                   help="environment variable holding the NAOqi password (with --user)")
    p.add_argument("--timeout", type=float, default=10.0, help="connection timeout, seconds")


def _add_robot_args(p) -> None:
    p.add_argument("--url", required=True, help="tcp://HOST:9559 (or tcps://HOST:9503 with --user)")
    _add_auth_args(p)


def _add_generation_args(p) -> None:
    p.add_argument("--style", default=None, metavar="NAME.style.npz",
                   help="style file (cospeech enroll) of the --model's personalized checkpoint")
    add_sampling_args(p)
    add_smooth_arg(p)
    p.add_argument("--precision", choices=PRECISIONS, default="auto",
                   help="auto (bf16 where the CPU has AVX512-BF16/AMX units, else fp32), fp32, bf16 or int8 "
                        "(dynamically quantized Linear layers, CPU)")
    p.add_argument("--compile", action="store_true",
                   help="torch.compile the denoiser: the first window waits for the compiler, later ones are faster")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--g-a", type=float, default=None, help="audio guidance scale (default: the model's config)")
    p.add_argument("--g-s", type=float, default=None, help="style guidance scale (default: the model's config)")
    add_g_s_max_t_arg(p)
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads for generation (default 1: beside the qi I/O threads, more threads "
                        "spin-wait; measured 10x slower windows with 2 threads on a busy 2-core machine)")


def _add_speech_args(p, robot_audio: bool = True) -> None:
    p.add_argument("--voice", default="en-us", help="offline TTS voice (cospeech.tts.list_voices)")
    p.add_argument("--robot-tts", action="store_true",
                   help="with text: the robot speaks with ALTextToSpeech instead of playing the offline TTS")
    if robot_audio:
        p.add_argument("--robot-audio", default=None, metavar="PATH",
                       help="path of the speech WAV on the robot (default: the local absolute path)")
        p.add_argument("--tts-wav", default=None, metavar="OUT.wav", help="keep the synthesised speech here")


# ----------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------

@contextlib.contextmanager
def _sigterm_as_interrupt():
    """Within the block, SIGTERM raises KeyboardInterrupt, so a terminated player still rests the arms.

    Main thread only (elsewhere a no-op); the previous handler is restored afterwards.
    """
    def handler(signum, frame):
        raise KeyboardInterrupt
    try:
        old = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _credentials(args) -> tuple[str | None, str | None]:
    if args.user is None:
        return None, None
    token = os.environ.get(args.password_env)
    if not token:
        raise UserError(f"--user needs the NAOqi password in the environment variable {args.password_env}")
    return args.user, token


def _err(args, msg: str) -> None:
    print(f"cospeech robot {args.robot_command}: error: {msg}", file=sys.stderr)


def _log(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _source_factory(args):
    """``() -> WindowStream`` for ``--model RUN [--style NAME.style.npz]`` (the checkpoint is loaded once).

    The run is loaded by :func:`cospeech.generation.load_generator`: a
    ``personalized`` checkpoint runs its personalised denoiser with the
    style (checked against the checkpoint's fingerprint); a ``prior`` or
    ``lora`` checkpoint runs without a style (a style is refused).  Guidance
    (g_a, g_s, g_s_max_t) and the noise schedule default to the checkpoint's config.
    """
    import torch

    from ..generation import load_generator, resolve_precision
    from ..pretrained import resolve

    if getattr(args, "threads", None) is not None:
        if args.threads < 1:
            raise UserError(f"--threads must be >= 1, got {args.threads}")
        torch.set_num_threads(args.threads)
    args.model = resolve(args.model)
    sampler, steps, eta = sampling_from_args(args)  # no --sampler: the run's own (a distilled run's: distilled)
    steps = None if sampler == "ddpm" else steps
    gen = load_generator(args.model, args.style or None, device=args.device, g_a=args.g_a, g_s=args.g_s,
                         sampler=sampler, steps=steps, seed=args.seed,
                         precision=resolve_precision(args.precision), compile=args.compile,
                         sampler_options=ddim_eta_options(eta, sampler), **g_s_max_t_from_args(args),
                         **smooth_from_args(args))
    gen.stream()  # validate the options before anything moves
    return gen.stream


def _speech(args, tmpdir: str) -> tuple[np.ndarray | None, str | None, str | None]:
    """(16 kHz samples for gesture generation, robot-side WAV path or None, text for ALTextToSpeech or None)."""
    from ..audio import load_audio, save_wav

    if args.audio is not None:
        samples = load_audio(args.audio)
        return samples, args.robot_audio or str(Path(args.audio).resolve()), None
    from .. import tts

    samples, sr = tts.speak(args.text, args.voice)
    if args.robot_tts:
        return samples, None, args.text
    wav = Path(args.tts_wav) if args.tts_wav else Path(tmpdir) / "speech.wav"
    if args.tts_wav:
        output_path(args.tts_wav, ".wav")
    save_wav(wav, samples, sr)
    return samples, args.robot_audio or str(wav.resolve()), None


# ----------------------------------------------------------------------------
# actions
# ----------------------------------------------------------------------------

def run_virtual(args) -> int:
    from ..robot.virtual import serve

    if args.render and not args.record:
        raise UserError("--render needs --record DIR")

    def ready(url):
        print(f"virtual NAO listening on {url}", flush=True)

    with _sigterm_as_interrupt():
        robot = serve(args.listen, record=args.record, render=args.render, ready=ready)
    if args.record:
        n = sum(1 for e in robot.events())
        _log(f"recorded {n} calls to {args.record}")
    return 0


def _precheck_model(args) -> None:
    """Refuse a missing --model / --style before the robot moves (no torch import: that comes later,
    while the arms get ready)."""
    from ..pretrained import resolve

    model = resolve(args.model)
    if not Path(model).exists():
        raise UserError(f"--model: no such checkpoint or run directory: {model}")
    if args.style and not Path(args.style).is_file():
        raise UserError(f"--style: no such file: {args.style}")


def run_play(args) -> int:
    from ..io import load_trajectory
    from ..robot.nao import NaoPlayer, RobotError, check_windows, split_trajectory

    if args.style and args.traj:
        raise UserError("--style needs a model to generate with, not --traj")
    if args.report:
        output_path(args.report, ".json")
    if args.text is not None:
        from ..tts import resolve_voice

        resolve_voice(args.voice)  # a bad voice is refused before the robot moves
    user, token = _credentials(args)
    with _sigterm_as_interrupt(), tempfile.TemporaryDirectory(prefix="cospeech-play-") as tmp:
        if args.traj is not None:
            # refuse a bad file before the robot moves at all
            windows = check_windows(split_trajectory(load_trajectory(args.traj), args.frames))
            ready = windows[0].angles[0]
        else:
            from ..robot.deploy import gesture_windows, ready_pose, warm_up

            _precheck_model(args)
            ready = ready_pose()
        try:
            with NaoPlayer(args.url, user=user, token=token, timeout=args.timeout, log=_log) as player:
                # The arms head for the ready pose while the model loads and warms up and the speech is
                # synthesised, so window 0 leaves as soon as it exists (an error on the way: arms to rest).
                player.get_ready(ready)
                if args.traj is None:
                    factory = _source_factory(args)
                    _log(f"warm-up window: {warm_up(factory):.2f} s")
                samples, robot_audio, say = _speech(args, tmp)
                if args.traj is None:
                    windows = gesture_windows(samples, factory())
                report = player.play(windows, audio=robot_audio, text=say)  # the speech is ready from here
        except RobotError as e:
            _err(args, str(e))
            return 1
    _log(report.summary())
    if args.report:
        from ..io import atomic_write

        with atomic_write(Path(args.report), "w") as f:
            json.dump(report.to_dict(), f, indent=1)
    return 0


def run_render(args) -> int:
    from ..io import load_trajectory
    from ..robot.render_robot import render_trajectory, save_trajectory_frame_png
    from .render import load_motions, read_wav

    out = output_path(args.out, ".mp4", ".gif", ".png")
    traj = load_trajectory(args.traj)
    human, sound = None, None
    if args.motion is not None:
        motions, sound = load_motions([args.motion])
        human = motions[0]
    if args.audio is not None:
        sound = read_wav(args.audio)
    if out.suffix.lower() == ".png":
        save_trajectory_frame_png(traj, out, args.frame, human=human, title=args.title)
    else:
        audio, sr = sound if sound is not None else (None, 16000)
        render_trajectory(traj, out, human=human, audio=audio, sr=sr, title=args.title, progress=not args.quiet)
    print(out)
    return 0


def run_deploy(args) -> int:
    from ..robot.deploy import Deployment, OpenAIChat, ready_pose, warm_up
    from ..robot.nao import NaoPlayer, RobotError

    if args.dry_run == (args.url is not None):
        raise UserError("give --url ROBOT or --dry-run (one of them)")
    if args.report:
        output_path(args.report, ".json")
    user, token = _credentials(args)
    factory = _source_factory(args)
    llm = None
    if args.llm_url:
        kwargs = {} if args.system is None else {"system": args.system}
        llm = OpenAIChat(args.llm_url, args.llm_model, api_key=os.environ.get(args.llm_key_env) or None, **kwargs)
    _log(f"warm-up window: {warm_up(factory):.2f} s")
    turns = [args.text] if args.text is not None else (line.strip() for line in sys.stdin)
    reports = []
    player = None
    try:
        with _sigterm_as_interrupt():
            if not args.dry_run:
                player = NaoPlayer(args.url, user=user, token=token, timeout=args.timeout, log=_log)
            with Deployment(factory, player=player, llm=llm, voice=args.voice, ready=ready_pose(),
                            speech="robot-tts" if args.robot_tts else "audio",
                            robot_audio_dir=args.robot_audio_dir, log=_log) as dep:
                for text in turns:
                    if not text:
                        continue
                    r = dep.respond(text=text)
                    print(r.reply_text, flush=True)
                    reports.append(r.to_dict())
    except RobotError as e:
        _err(args, str(e))
        return 1
    finally:
        if player is not None:
            player.close()
    if args.report:
        from ..io import atomic_write

        with atomic_write(Path(args.report), "w") as f:
            json.dump(reports, f, indent=1)
    return 0
