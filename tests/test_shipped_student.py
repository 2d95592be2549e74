"""A run that ships its distilled student generates with it by default (issue #20).

The shipped ``model`` ships ``student``; a run directory ships ``RUN/student/``.  Without ``--sampler``
(and with ``--sampler distilled``) generation loads the student; any other sampler runs the teacher.
"""

import json
import shutil

import numpy as np
import pytest
import torch

from cospeech import checkpoint, pretrained
from cospeech.audio import load_audio
from cospeech.cli import main as cli
from cospeech.config import MODEL_SAMPLER, DistillConfig, build_config
from cospeech.errors import UserError
from cospeech.generation import generation_checkpoint, load_generator
from cospeech.io import load_motion
from cospeech.models.student import DistilledModel, GuidedStudent
from test_pretrained import ship
from test_style import make_run

pytestmark = pytest.mark.usefixtures("one_thread")


def save_student(path, teacher, cfg, *, fingerprint, steps=2, seed=3):
    """A "heads" student of ``teacher`` with perturbed heads (so it is not the teacher's ε2), saved at ``path``."""
    student = DistilledModel(denoiser=GuidedStudent.from_teacher(teacher.denoiser), encoder=teacher.encoder)
    with torch.no_grad():
        g = torch.Generator().manual_seed(seed)
        for p in student.denoiser.heads.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=g))
    d = cfg.diffusion
    path.parent.mkdir(parents=True, exist_ok=True)
    checkpoint.save(path, student, kind="distilled", cfg=cfg,
                    extra={"teacher_fingerprint": fingerprint, "steps": steps, "student": "heads",
                           "g_a": d.g_a, "g_s": d.g_s})
    return path


@pytest.fixture()
def shipped(tmp_path, monkeypatch):
    """A models directory shipping a personalized model, its prior and its student."""
    def student(root, net, cfg):
        fp = checkpoint.read_info(root / "model.safetensors").fingerprint
        save_student(root / "student.safetensors", net, cfg, fingerprint=fp)
        return {"student": {"file": "student.safetensors", "description": "its student"}}

    root = ship(tmp_path, monkeypatch, student)[0]
    assert cli(["enroll", str(tmp_path / "alice.npz"), "--out", str(tmp_path / "a.style.npz")]) == 0
    return root


def _record(path):
    return json.loads(str(load_motion(path).extra["generation"]))


def test_the_shipped_model_finds_its_student_and_nothing_else_does(shipped, tmp_path):
    assert checkpoint.student_of(checkpoint.read_info("model")) == shipped / "student.safetensors"
    assert checkpoint.student_of(checkpoint.read_info("prior")) is None
    assert checkpoint.student_of(checkpoint.read_info("student")) is None  # a student ships none
    shutil.copy(shipped / "model.safetensors", tmp_path / "lone.safetensors")
    assert checkpoint.student_of(checkpoint.read_info(tmp_path / "lone.safetensors")) is None
    assert generation_checkpoint("model", MODEL_SAMPLER) == shipped / "student.safetensors"
    assert generation_checkpoint("model", "distilled") == shipped / "student.safetensors"
    assert generation_checkpoint("model", "dpm_solver_pp_sde") == "model"


def test_generate_defaults_to_the_student_and_another_sampler_runs_the_teacher(shipped, tmp_path):
    common = ["--audio", str(tmp_path / "talk.wav"), "--style", str(tmp_path / "a.style.npz"), "--quiet",
              "--precision", "fp32"]
    assert cli(["generate", *common, "--out", str(tmp_path / "d.npz")]) == 0
    rec = _record(tmp_path / "d.npz")
    assert (rec["model_kind"], rec["sampler"], rec["steps"]) == ("distilled", "distilled", 2)
    assert rec["model"] == str(shipped / "student.safetensors")
    # the style enrolled with the teacher drives the student: the same motion as the API gives
    want = load_generator("student", tmp_path / "a.style.npz", sampler="distilled").generate(
        load_audio(tmp_path / "talk.wav"))
    assert np.array_equal(load_motion(tmp_path / "d.npz").dirvec, want)
    assert cli(["generate", *common, "--sampler", "distilled", "--out", str(tmp_path / "e.npz")]) == 0
    assert np.array_equal(load_motion(tmp_path / "e.npz").dirvec, want)
    assert cli(["generate", *common, "--sampler", "dpm_solver_pp_sde", "--steps", "2",
                "--out", str(tmp_path / "t.npz")]) == 0
    rec = _record(tmp_path / "t.npz")
    assert (rec["model_kind"], rec["sampler"]) == ("personalized", "dpm_solver_pp_sde")
    assert not np.array_equal(load_motion(tmp_path / "t.npz").dirvec, want)


def test_the_python_api_generates_with_the_student(shipped, tmp_path):
    from cospeech import GesturePipeline

    pipe = GesturePipeline.load()
    assert (pipe.sampler, pipe.steps) == ("distilled", 2) and pipe.student[1].kind == "distilled"
    alice = pipe.enroll(tmp_path / "alice.npz")  # with the run's own E_φ
    audio = load_audio(tmp_path / "talk.wav")
    got = pipe.generate(audio, style=alice).motion
    assert np.array_equal(got, load_generator("student", alice, sampler="distilled").generate(audio))
    teacher = GesturePipeline.load(sampler="ddim", steps=2)
    assert teacher.student is None
    assert not np.array_equal(teacher.generate(audio, style=alice).motion, got)


def test_a_run_directory_ships_its_student_in_student(tmp_path):
    net, cfg = make_run(tmp_path / "run", seed=0)
    info = checkpoint.read_info(tmp_path / "run")
    assert checkpoint.student_of(info) is None
    save_student(tmp_path / "run" / "student" / "model.safetensors", net, cfg, fingerprint=info.fingerprint)
    style = np.random.default_rng(0).standard_normal(256).astype(np.float32)
    gen = load_generator(tmp_path / "run", style, sampler=MODEL_SAMPLER)
    assert gen.info.kind == "distilled" and gen.options["sampler"] == "distilled" and gen.options["steps"] == 2
    assert load_generator(tmp_path / "run", style, sampler="ddpm").info.kind == "personalized"
    # a student of another teacher is refused in one line, not used
    other, ocfg = make_run(tmp_path / "other", seed=5)
    save_student(tmp_path / "run" / "student" / "model.safetensors", other, ocfg,
                 fingerprint=checkpoint.read_info(tmp_path / "other").fingerprint)
    with pytest.raises(UserError, match="is not a student of") as e:
        load_generator(tmp_path / "run", style, sampler=MODEL_SAMPLER)
    assert "\n" not in str(e.value) and "train distill" in str(e.value)


def test_train_distill_refuses_training_settings_it_would_ignore(tmp_path, capsys):
    """A --set train.* that differs from what the stages use (the teacher's) is refused; the same value passes."""
    make_run(tmp_path / "run", seed=0)
    rc = cli(["train", "distill", "--model", str(tmp_path / "run"), "--out", str(tmp_path / "s"),
              "--set", "train.ema=0.99"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "train.ema" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "s").exists()
    same = checkpoint.read_info(tmp_path / "run").config.train.ema
    assert cli(["train", "distill", "--model", str(tmp_path / "run"), "--out", str(tmp_path / "s"),
                "--set", f"train.ema={same}"]) == 2
    assert "no corpus" in capsys.readouterr().err  # past the check: this run records no corpus


def test_train_distill_defaults_are_the_shipped_students_recipe():
    """``cospeech train distill`` without --set trains the shipped student's recipe: the shipped file
    records the very DistillConfig the package defaults to, and the stages it ran."""
    from cospeech.training.runs import distill_stages

    info = checkpoint.read_info(pretrained.ROOT / "student.safetensors")
    assert info.config.distill == DistillConfig()
    assert [s["stage"] for s in info.extra["stages"]] == [name for name, _ in distill_stages(DistillConfig())] \
        == ["guidance", "round_8", "round_4", "match_4"]
    assert [s["optimizer_steps"] for s in info.extra["stages"]] == [500, 350, 350, 500]
    assert info.extra["teacher_fingerprint"] == checkpoint.read_info(pretrained.ROOT / "model.safetensors").fingerprint


def test_a_run_saved_before_a_default_changed_resumes_at_the_value_it_ran_with(tmp_path):
    from cospeech.training.loop import FIRST_DEFAULTS, _check_resumable

    saved = build_config(preset_name="tiny").to_dict()
    for key in FIRST_DEFAULTS:
        del saved["distill"][key.split(".")[1]]  # the run predates the keys: it ran at their first defaults
    with pytest.raises(UserError, match="distill.match_repel"):
        _check_resumable(saved, build_config(preset_name="tiny"), tmp_path)  # today's defaults differ
    first = [f"{k}={str(v).lower()}" for k, v in FIRST_DEFAULTS.items()]
    _check_resumable(saved, build_config(preset_name="tiny", overrides=first), tmp_path)


def test_the_distillation_bar_is_two_sided():
    """benchmark.quality.distill_bar_check: ±10 % on amplitude, speed, FGD and speech r, ±3 SRA points, jitter
    at most 1.5x; a row *better* than the reference by more than the bar fails as a worse one does."""
    from cospeech.benchmark.quality import distill_bar_check

    ref = {"arm_amplitude": 0.10, "speed": 0.50, "fgd": 40.0, "coupling_r": 0.30, "sra": 0.60, "jitter": 0.05}
    near = {"arm_amplitude": 0.109, "speed": 0.46, "fgd": 43.0, "coupling_r": 0.28, "sra": 0.629, "jitter": 0.074}
    got = distill_bar_check(near, ref)
    assert all(ok for _, ok in got.values()) and got["sra"][0] == pytest.approx(2.9)
    for key, value in (("arm_amplitude", 0.089), ("speed", 0.56), ("fgd", 35.0), ("coupling_r", 0.34),
                       ("sra", 0.64), ("sra", 0.565), ("jitter", 0.076)):
        got = distill_bar_check({**near, key: value}, ref)
        assert not got[key][1] and all(ok for k, (_, ok) in got.items() if k != key), (key, value)
    assert distill_bar_check({**near, "jitter": 0.001}, ref)["jitter"][1]  # jitter is one-sided: less is fine
