"""`cospeech generate` and its Python API (cospeech.generation.load_generator)."""

import json

import numpy as np
import pytest

from cospeech import checkpoint
from cospeech.audio import load_audio, save_wav
from cospeech.config import DEFAULT_ETA, DEFAULT_SAMPLER, DEFAULT_SMOOTH
from cospeech.enrollment import enroll_style
from cospeech.errors import UserError
from cospeech.generation import generate, load_generator
from cospeech.io import load_motion, save_motion
from cospeech.style import load_style, save_style
from conftest import smooth_dirvec
from test_style import cli, make_run

N = 50_000  # samples at 16 kHz -> floor(50000 * 15 / 16000) = 46 frames, 2 windows
#: few steps, deterministic (the API calls the tests compare with take no η)
FAST = ["--sampler", "ddim", "--steps", "2", "--eta", "0", "--quiet"]


@pytest.fixture(autouse=True)
def cpu_without_bf16_units(monkeypatch):
    """``--precision auto`` (the CLI's default) picks bf16 on a CPU with bf16 units; these tests compare
    the CLI bit for bit with fp32 API calls, so they run as on a CPU without them, whatever this one has."""
    import cospeech.generation.window as W
    monkeypatch.setattr(W, "cpu_flags", lambda path="/proc/cpuinfo": set())


def speech(n, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 16000
    return (0.2 * (0.5 + 0.5 * np.sin(2 * np.pi * 3 * t)) * rng.normal(size=n)).astype(np.float32)


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    root = tmp_path_factory.mktemp("gen")
    net, cfg = make_run(root / "run", seed=0)
    make_run(root / "other", seed=9)
    (root / "prior").mkdir()
    checkpoint.save(root / "prior" / "model.safetensors", net.prior, kind="prior", cfg=cfg)
    from cospeech.models.style_encoder import SpeakerClassifier
    checkpoint.save(root / "enc.safetensors", SpeakerClassifier(net.encoder, 3), kind="encoder", cfg=cfg,
                    extra={"n_speakers": 3})
    save_motion(root / "alice.npz", smooth_dirvec(160, seed=1))
    save_style(root / "alice.style.npz", enroll_style(root / "run", root / "alice.npz"))
    save_style(root / "stranger.style.npz", enroll_style(root / "other", root / "alice.npz"))
    save_wav(root / "talk.wav", speech(N))
    return root


def outputs(d):
    return sorted(p.name for p in d.iterdir())


def test_audio_writes_motion_video_and_bvh(env, tmp_path, capsys):
    from cospeech.data.recording import load_recording

    out, video, bvh = tmp_path / "m.npz", tmp_path / "m.mp4", tmp_path / "m.bvh"
    rc = cli(["generate", "--audio", str(env / "talk.wav"), "--style", str(env / "alice.style.npz"),
              "--model", str(env / "run"), "--out", str(out), "--video", str(video), "--bvh", str(bvh),
              "--seed", "3", "--steps", "2", "--quiet"])  # the default sampler, SDE-DPM-Solver++
    assert rc == 0
    m = load_motion(out)  # validates unit vectors
    assert m.dirvec.shape == (N * 15 // 16000, 126) == (46, 126) and m.fps == 15
    audio = load_audio(env / "talk.wav")
    assert int(m.extra["sr"]) == 16000 and np.array_equal(m.extra["audio"], audio)
    rec = json.loads(str(m.extra["generation"]))
    assert rec["guidance"] == "composite" and rec["g_a"] == 1.15 and rec["g_s"] == 6.0 and rec["seed"] == 3
    assert rec["model_fingerprint"] == checkpoint.read_info(env / "run").fingerprint
    assert rec["style"] == str(env / "alice.style.npz") and rec["steps"] == 2
    assert rec["sampler"] == DEFAULT_SAMPLER == "dpm_solver_pp_sde" and rec["eta"] == DEFAULT_ETA[DEFAULT_SAMPLER] == 0
    assert video.stat().st_size > 1000
    np.testing.assert_allclose(load_recording(bvh).dirvec, m.dirvec, atol=1e-4)
    assert outputs(tmp_path) == ["m.bvh", "m.mp4", "m.npz"]
    io = capsys.readouterr()
    assert io.out.split() == [str(out), str(video), str(bvh)]
    assert "dpm_solver_pp_sde 2 steps;" in io.err
    # the API (whose default is the paper's DDPM-500) gives the same motion with the CLI's sampler
    api = load_generator(env / "run", env / "alice.style.npz", sampler="dpm_solver_pp_sde", steps=2,
                         seed=3).generate(audio)
    assert np.array_equal(api, m.dirvec)


def test_eta_adds_ddim_noise_and_is_recorded(env, tmp_path):
    audio = load_audio(env / "talk.wav")
    out = tmp_path / "m.npz"
    assert cli(["generate", "--audio", str(env / "talk.wav"), "--style", str(env / "alice.style.npz"), "--model",
                str(env / "run"), "--out", str(out), *FAST, "--eta", "1"]) == 0
    m = load_motion(out)
    assert json.loads(str(m.extra["generation"]))["eta"] == 1.0
    kw = dict(sampler="ddim", steps=2, seed=0)
    noisy = load_generator(env / "run", env / "alice.style.npz", sampler_options={"eta": 1.0}, **kw).generate(audio)
    assert np.array_equal(noisy, m.dirvec)
    assert not np.allclose(noisy, load_generator(env / "run", env / "alice.style.npz", **kw).generate(audio))


def test_text_uses_the_tts_and_its_length(env, tmp_path):
    from cospeech.tts import speak

    text = "Nice to meet you. I am a robot."
    out = tmp_path / "t.npz"
    assert cli(["generate", "--text", text, "--voice", "en-us+f3", "--style", str(env / "alice.style.npz"),
                "--model", str(env / "run"), "--out", str(out), *FAST]) == 0
    audio, _ = speak(text, "en-us+f3")
    m = load_motion(out)
    assert len(m.dirvec) == len(audio) * 15 // 16000 and np.array_equal(m.extra["audio"], audio)
    rec = json.loads(str(m.extra["generation"]))
    assert rec["text"] == text and rec["voice"] == "en-us+f3"


def test_gs_zero_equals_prior_only_exactly(env, tmp_path):
    base = ["--audio", str(env / "talk.wav"), "--model", str(env / "run"), *FAST]
    style = ["--style", str(env / "alice.style.npz")]
    assert cli(["generate", *base, *style, "--gs", "0", "--out", str(tmp_path / "g0.npz")]) == 0
    assert cli(["generate", *base, "--prior-only", "--out", str(tmp_path / "p.npz")]) == 0
    assert cli(["generate", *base, *style, "--out", str(tmp_path / "g6.npz")]) == 0
    g0, p, g6 = (load_motion(tmp_path / f).dirvec for f in ("g0.npz", "p.npz", "g6.npz"))
    assert np.array_equal(g0, p)
    assert np.abs(g6 - p).max() > 1e-2  # the (perturbed) adapter makes the style matter
    # the shortcut is the mathematics: the 3-branch composite with g_s = 0 gives the same motion
    net, _ = checkpoint.load(env / "run")
    audio = load_audio(env / "talk.wav")
    three = generate(net.denoiser, audio, style=load_style(env / "alice.style.npz").embedding, g_s=0.0,
                     sampler="ddim", steps=2, smooth=DEFAULT_SMOOTH)  # the CLI smooths by default
    np.testing.assert_allclose(three, p, atol=1e-5)


@pytest.mark.parametrize("kind", ["prior", "lora"])
def test_prior_and_lora_checkpoints_generate_without_a_style(env, tmp_path, kind):
    path = env / "prior"
    if kind == "lora":
        from cospeech.config import build_config
        from cospeech.models.denoiser import build_denoiser
        from cospeech.models.lora import apply_lora
        from test_style import SMALL
        path = tmp_path / "lora.safetensors"
        checkpoint.save(path, apply_lora(build_denoiser(build_config(overrides=SMALL)), 2), kind="lora",
                        cfg=build_config(overrides=SMALL), extra={"rank": 2})
    out = tmp_path / "prior.npz"
    assert cli(["generate", "--audio", str(env / "talk.wav"), "--model", str(path),
                "--out", str(out), *FAST]) == 0
    prior, _ = checkpoint.load(path)
    expect = generate(prior, load_audio(env / "talk.wav"), sampler="ddim", steps=2, smooth=DEFAULT_SMOOTH)
    assert np.array_equal(load_motion(out).dirvec, expect)
    record = json.loads(str(load_motion(out).extra["generation"]))
    assert record["guidance"] == "audio" and record["smooth"] == DEFAULT_SMOOTH
    raw = tmp_path / "raw.npz"
    assert cli(["generate", "--audio", str(env / "talk.wav"), "--model", str(path), "--smooth", "0",
                "--out", str(raw), *FAST]) == 0
    assert np.array_equal(load_motion(raw).dirvec, generate(prior, load_audio(env / "talk.wav"), sampler="ddim",
                                                            steps=2))


def test_bad_inputs_exit_2_with_one_line_and_no_outputs(env, tmp_path, capsys):
    (tmp_path / "bad.style.npz").write_bytes(b"garbage")
    save_wav(tmp_path / "tiny.wav", speech(500))
    wav, run, alice = str(env / "talk.wav"), str(env / "run"), str(env / "alice.style.npz")
    out = str(tmp_path / "o.npz")
    cases = [
        (["--audio", wav, "--style", str(env / "stranger.style.npz"), "--model", run], "belongs to another model"),
        (["--audio", wav, "--model", run], "--style is required"),
        (["--audio", wav, "--voice", "en-us", "--style", alice, "--model", run], "--voice applies only"),
        (["--audio", str(tmp_path / "none.wav"), "--style", alice, "--model", run], "no such audio file"),
        (["--audio", str(tmp_path / "tiny.wav"), "--style", alice, "--model", run], "shorter than one motion frame"),
        (["--text", "  ", "--style", alice, "--model", run], "empty text"),
        (["--text", "hi", "--voice", "klingon", "--style", alice, "--model", run], "unknown TTS voice"),
        (["--audio", wav, "--style", str(tmp_path / "bad.style.npz"), "--model", run], "not a readable style"),
        (["--audio", wav, "--style", alice, "--model", str(env / "prior")], "prior alone"),
        (["--audio", wav, "--style", alice, "--model", str(env / "enc.safetensors")], "'encoder' checkpoint"),
        (["--audio", wav, "--style", alice, "--model", str(tmp_path / "norun")], "no such checkpoint"),
        (["--audio", wav, "--style", alice, "--model", run, "--video", str(tmp_path / "v.avi")], ".mp4 or .gif"),
        (["--audio", wav, "--style", alice, "--model", run, "--bvh", str(tmp_path / "nodir" / "x.bvh")],
         "does not exist"),
        (["--audio", wav, "--style", alice, "--model", run, "--sampler", "ddpm", "--steps", "7"], "ddpm runs all"),
        (["--audio", wav, "--style", alice, "--model", run, "--seed", "-1"], "non-negative"),
        (["--audio", wav, "--style", alice, "--model", run, "--eta", "-1"], ">= 0"),
        (["--audio", wav, "--style", alice, "--model", run, "--sampler", "dpm_solver_pp", "--steps", "2",
          "--eta", "1"], "goes with the ddim sampler"),
    ]
    for argv, needle in cases:
        fast = FAST if "--sampler" not in argv else ["--quiet"]
        assert cli(["generate", *fast, *argv, "--out", out]) == 2, needle
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("cospeech generate: error:") and needle in err, (needle, err)
    assert cli(["generate", "--audio", wav, "--style", alice, "--model", run, "--out", str(tmp_path / "o.txt")]) == 2
    with pytest.raises(SystemExit) as e:  # argparse: exactly one speech source
        cli(["generate", "--audio", wav, "--text", "hi", "--model", run, "--out", out])
    assert e.value.code == 2
    assert outputs(tmp_path) == ["bad.style.npz", "tiny.wav"]


def test_a_failing_output_leaves_no_partial_outputs(env, tmp_path, monkeypatch):
    import cospeech.render

    def broken(*a, **k):
        raise UserError("the renderer broke")

    monkeypatch.setattr(cospeech.render, "render_video", broken)
    argv = ["generate", "--audio", str(env / "talk.wav"), "--style", str(env / "alice.style.npz"),
            "--model", str(env / "run"), "--out", str(tmp_path / "m.npz"), "--bvh", str(tmp_path / "m.bvh"),
            "--video", str(tmp_path / "m.mp4"), *FAST]
    assert cli(argv) == 2
    assert outputs(tmp_path) == []  # motion and BVH were written to temporaries, then removed


def test_api_checks_the_style_and_accepts_raw_embeddings(env):
    audio = speech(20_000)
    s = load_style(env / "alice.style.npz")
    a = load_generator(env / "run", s, sampler="ddim", steps=2).generate(audio)
    b = load_generator(env / "run", s.embedding, sampler="ddim", steps=2, reference_jitter=s.jitter).generate(audio)
    assert a.shape == (18, 126) and np.array_equal(a, b)  # a raw embedding with the style's enrolled jitter
    c = load_generator(env / "run", s.embedding, sampler="ddim", steps=2).generate(audio)
    assert not np.array_equal(a, c)  # without it: the fixed σ
    with pytest.raises(UserError, match="another model"):
        load_generator(env / "other", s, sampler="ddim", steps=2).generate(audio)
    net, _ = checkpoint.load(env / "other")
    with pytest.raises(UserError, match="another model"):  # in memory: the weights are hashed
        load_generator(net, s, sampler="ddim", steps=2).generate(audio)


def test_default_sampler_is_sde_dpm_solver_pp_15():
    """The default that keeps DDPM-500's spread (cospeech.config.DEFAULT_SAMPLER), for generate and
    robot play alike; another sampler gets its own defaults.  Without --sampler the choice is the
    model's (MODEL_SAMPLER, resolved from its header: a distilled run's is ``distilled``)."""
    from cospeech.cli import build_parser
    from cospeech.cli.common import model_sampling, sampling_from_args

    def resolved(a):
        sampler, steps, eta = sampling_from_args(a)
        return (*model_sampling(None, sampler, steps), eta)

    args = build_parser().parse_args(["generate", "--audio", "a.wav", "--style", "s.npz", "--model", "m",
                                      "--out", "o.npz"])
    assert (args.sampler, args.steps, args.eta) == (None, None, None)
    assert sampling_from_args(args) == ("model", None, 0.0)
    assert resolved(args) == ("dpm_solver_pp_sde", 15, 0.0)
    robot = build_parser().parse_args(["robot", "play", "--url", "tcp://127.0.0.1:9559", "--model", "m",
                                       "--text", "hi"])
    assert resolved(robot) == ("dpm_solver_pp_sde", 15, 0.0)
    assert args.precision == "auto" and robot.precision == "auto"
    for argv, want in ((["--sampler", "ddpm"], ("ddpm", None, 0.0)), (["--steps", "7"], ("dpm_solver_pp_sde", 7, 0.0)),
                       (["--sampler", "ddim"], ("ddim", 15, 1.0)), (["--sampler", "ddim", "--eta", "0"], ("ddim", 15, 0.0)),
                       (["--sampler", "dpm_solver_pp"], ("dpm_solver_pp", 10, 0.0)),
                       (["--sampler", "distilled"], ("distilled", 4, 0.0))):
        a = build_parser().parse_args(["generate", "--audio", "a.wav", "--model", "m", "--out", "o.npz", *argv])
        assert resolved(a) == want


def test_precision_bf16_is_recorded_and_matches_the_api(env, tmp_path):
    out = tmp_path / "b.npz"
    assert cli(["generate", "--audio", str(env / "talk.wav"), "--style", str(env / "alice.style.npz"),
                "--model", str(env / "run"), "--out", str(out), "--precision", "bf16", "--seed", "1", *FAST]) == 0
    m = load_motion(out)
    assert json.loads(str(m.extra["generation"]))["precision"] == "bf16"
    audio = load_audio(env / "talk.wav")
    api = load_generator(env / "run", env / "alice.style.npz", sampler="ddim", steps=2, seed=1,
                         precision="bf16").generate(audio)
    assert np.array_equal(api, m.dirvec)
    fp32 = load_generator(env / "run", env / "alice.style.npz", sampler="ddim", steps=2, seed=1).generate(audio)
    assert 0 < np.abs(api - fp32).max() < 0.1


def test_auto_precision_is_bf16_only_with_bf16_units(monkeypatch):
    """bf16 only where the CPU has native units (oneDNN's own check also says yes on AVX-512 CPUs without
    them, where bf16 ran 3x slower); the flags decide."""
    import cospeech.generation.window as W
    assert W.bf16_supported({"avx512f", "avx512_bf16"}) and W.bf16_supported({"amx_bf16", "amx_tile"})
    assert not W.bf16_supported({"avx512f", "avx512_vnni", "avx2"}) and not W.bf16_supported(set())
    monkeypatch.setattr(W, "cpu_flags", lambda path="/proc/cpuinfo": {"avx512f"})
    assert W.resolve_precision("auto") == "fp32" and W.resolve_precision("bf16") == "bf16"
    monkeypatch.setattr(W, "cpu_flags", lambda path="/proc/cpuinfo": {"avx512f", "amx_bf16"})
    assert W.resolve_precision("auto") == "bf16"
    with pytest.raises(UserError, match="unknown precision"):
        W.resolve_precision("fp8")
