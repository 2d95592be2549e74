"""Shipped models: the manifest, loading by name with a hash check, `--model` defaulting to them."""

import json
import shutil

import numpy as np
import pytest

from cospeech import checkpoint, pretrained
from cospeech.audio import save_wav
from cospeech.errors import UserError
from cospeech.io import load_motion, save_motion
from conftest import smooth_dirvec
from test_generate_cli import speech
from test_style import make_run
from cospeech.cli import main as cli


def ship(tmp_path, monkeypatch, extra=None):
    """A models directory with a personalized model and its prior, as the package would ship them;
    ``extra(root, net, cfg) -> {name: entry}`` adds more files to it.  Returns ``(root, net, cfg)``."""
    root = tmp_path / "models"
    root.mkdir()
    net, cfg = make_run(tmp_path / "run", seed=0)
    shutil.copy(tmp_path / "run" / "model.safetensors", root / "model.safetensors")
    checkpoint.save(root / "prior.safetensors", net.prior, kind="prior", cfg=cfg)
    more = extra(root, net, cfg) if extra is not None else {}
    pretrained.write_manifest(root, {"model": {"file": "model.safetensors", "description": "ours"},
                                     "prior": {"file": "prior.safetensors", "description": "the prior"}, **more},
                              world={"preset": "test"})
    monkeypatch.setenv("COSPEECH_MODELS", str(root))
    monkeypatch.chdir(tmp_path)  # no file named like a shipped model here
    save_motion(tmp_path / "alice.npz", smooth_dirvec(160, seed=1))
    save_wav(tmp_path / "talk.wav", speech(50_000))
    return root, net, cfg


@pytest.fixture()
def shipped(tmp_path, monkeypatch):
    return ship(tmp_path, monkeypatch)[0]


def test_manifest_records_hash_kind_and_size(shipped):
    m = pretrained.manifest()
    assert pretrained.available() == ["model", "prior"]
    e = m["models"]["model"]
    assert e["kind"] == "personalized" and e["sha256"] == pretrained.sha256_of(shipped / "model.safetensors")
    sd, info = checkpoint.load_state(shipped / "model.safetensors")
    assert e["parameters"] == sum(t.numel() for t in sd.values()) and e["fingerprint"] == info.fingerprint
    assert m["world"] == {"preset": "test"}


def test_load_by_name_and_a_path_wins(shipped, tmp_path):
    model, info = checkpoint.load("model")
    assert info.kind == "personalized" and info.path == shipped / "model.safetensors"
    assert checkpoint.read_info("prior").kind == "prior"
    (tmp_path / "prior").mkdir()  # a run directory named like a shipped model: the path wins
    with pytest.raises(UserError, match="without a model.safetensors"):
        checkpoint.read_info("prior")
    with pytest.raises(UserError, match="ships no 'fgd' model"):
        pretrained.path("fgd")
    with pytest.raises(UserError, match="unknown shipped model"):
        pretrained.path("nope")


def test_model_defaults_to_the_shipped_one(shipped, tmp_path, capsys):
    assert cli(["enroll", str(tmp_path / "alice.npz"), "--out", str(tmp_path / "a.style.npz")]) == 0
    assert cli(["generate", "--audio", str(tmp_path / "talk.wav"), "--style", str(tmp_path / "a.style.npz"),
                "--out", str(tmp_path / "m.npz"), "--steps", "2", "--quiet"]) == 0
    rec = json.loads(str(load_motion(tmp_path / "m.npz").extra["generation"]))
    assert rec["model_fingerprint"] == checkpoint.read_info(shipped / "model.safetensors").fingerprint
    # by name, the same motion
    assert cli(["generate", "--audio", str(tmp_path / "talk.wav"), "--style", str(tmp_path / "a.style.npz"),
                "--model", "model", "--out", str(tmp_path / "n.npz"), "--steps", "2", "--quiet"]) == 0
    assert np.array_equal(load_motion(tmp_path / "m.npz").dirvec, load_motion(tmp_path / "n.npz").dirvec)


def test_models_cli_lists_and_verifies(shipped, capsys):
    assert cli(["models", "list"]) == 0
    out = capsys.readouterr().out
    assert "model" in out and "personalized" in out and "prior" in out and "2 models" in out
    assert cli(["models", "list", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == ["model", "prior"] and rows[1]["kind"] == "prior"
    assert cli(["models", "info", "prior"]) == 0
    assert json.loads(capsys.readouterr().out)["kind"] == "prior"
    assert cli(["models", "verify"]) == 0
    assert capsys.readouterr().out.split() == ["model:", "ok", "prior:", "ok"]


def test_a_corrupted_file_is_a_one_line_error(shipped, tmp_path, capsys):
    f = shipped / "model.safetensors"
    data = bytearray(f.read_bytes())
    data[-10] ^= 0xFF
    f.write_bytes(bytes(data))
    for argv in (["models", "verify"],
                 ["enroll", str(tmp_path / "alice.npz"), "--out", str(tmp_path / "b.style.npz")]):
        assert cli(argv) == 2
        err = capsys.readouterr().err.strip()
        assert "does not match its SHA-256" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "b.style.npz").exists()


def test_no_shipped_models(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("COSPEECH_MODELS", str(tmp_path / "none"))
    assert pretrained.available() == []
    assert cli(["models", "list"]) == 0 and "ships no trained models" in capsys.readouterr().out
    assert cli(["enroll", str(tmp_path / "x.npz"), "--out", str(tmp_path / "s.style.npz")]) == 2
    assert "ships no trained model" in capsys.readouterr().err


def test_the_python_api(shipped, tmp_path):
    """GesturePipeline: load by name (default: the shipped model), enroll, generate for text or audio, retarget."""
    from cospeech import GesturePipeline
    from cospeech.io import load_motion

    pipe = GesturePipeline.load(steps=2)
    assert pipe.sampler == "dpm_solver_pp_sde" and pipe.steps == 2 and pipe.g_s == 6.0
    alice = pipe.enroll(tmp_path / "alice.npz")
    out = pipe.generate(text="Hello there, nice to meet you.", style=alice, seed=1)
    assert out.motion.shape[1] == 126 and len(out.motion) == len(out.audio) * 15 // 16000
    again = pipe.generate(text="Hello there, nice to meet you.", style=alice, seed=1)
    assert np.array_equal(out.motion, again.motion)  # seeded
    prior = pipe.generate(text="Hello there, nice to meet you.", style=None, seed=1)
    assert not np.array_equal(out.motion, prior.motion)
    traj = pipe.retarget(out)
    assert traj.angles.shape == (len(out.motion), 8)
    out.save(tmp_path / "m.npz")
    assert np.array_equal(load_motion(tmp_path / "m.npz").dirvec, out.motion)
    wav = pipe.generate(tmp_path / "talk.wav", style=alice)
    assert len(wav.motion) == 50_000 * 15 // 16000
    with pytest.raises(UserError, match="exactly one"):
        pipe.generate(style=alice)
