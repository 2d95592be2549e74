"""Self-describing checkpoints: round trip, run directories, and every kind of bad file."""

import json

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from cospeech import __version__, checkpoint
from cospeech.checkpoint import CheckpointError
from cospeech.config import build_config
from cospeech.errors import UserError
from cospeech.models import Denoiser, build_denoiser
from cospeech.skeleton import MEAN_DIR_VEC

TINY = ["denoiser.width=32", "denoiser.depth=1", "denoiser.heads=2", "denoiser.ff_mult=2",
        "audio.channels=8", "audio.out_dim=8"]


@pytest.fixture
def cfg():
    return build_config(preset_name="tiny", overrides=TINY)


@pytest.fixture
def model(cfg):
    torch.manual_seed(0)
    return build_denoiser(cfg).eval()


def _outputs(m):
    g = torch.Generator().manual_seed(1)
    x = torch.randn(2, 34, 126, generator=g)
    audio = torch.randn(2, 36267, generator=g) * 0.1
    seed = torch.randn(2, 4, 126, generator=g)
    with torch.no_grad():
        return m(x, torch.tensor([3, 400]), audio=audio, seed=seed, drop_context=torch.tensor([False, True]))


def test_round_trip_same_outputs(tmp_path, cfg, model):
    path = checkpoint.save(tmp_path / "prior.safetensors", model, kind="prior", cfg=cfg,
                           extra={"note": "x"}, state={"epoch": 2, "step": 17})
    loaded, info = checkpoint.load(path)
    assert isinstance(loaded, Denoiser) and not loaded.training
    assert torch.equal(_outputs(model), _outputs(loaded))
    for k, v in model.state_dict().items():
        assert torch.equal(v, loaded.state_dict()[k])
    assert info.kind == "prior" and info.config == cfg and info.cospeech_version == __version__
    assert info.state == {"epoch": 2, "step": 17} and info.extra == {"note": "x"}
    np.testing.assert_array_equal(info.mean_dir_vec, MEAN_DIR_VEC)
    assert info.fingerprint == checkpoint.fingerprint(model.state_dict())
    assert info.fingerprint.startswith("sha256:") and len(info.fingerprint) == 7 + 64
    assert checkpoint.read_info(path).fingerprint == info.fingerprint
    # the header is plain JSON in the safetensors metadata, readable by any tool
    from safetensors import safe_open
    with safe_open(str(path), "pt") as f:
        header = json.loads(f.metadata()["cospeech"])
    assert header["format"] == "cospeech-checkpoint" and header["config"] == json.loads(json.dumps(cfg.to_dict()))
    assert len(header["normalizer"]["mean_dir_vec"]) == 126


def test_fingerprint_tracks_values(model):
    sd = model.state_dict()
    fp = checkpoint.fingerprint(sd)
    assert checkpoint.fingerprint({k: v.clone() for k, v in reversed(list(sd.items()))}) == fp
    changed = {k: v.clone() for k, v in sd.items()}
    changed["out_proj.bias"][0] += 1e-6
    assert checkpoint.fingerprint(changed) != fp


def test_paper_config_and_custom_mean_survive(tmp_path):
    cfg = build_config(preset_name="paper", overrides=["denoiser.depth=1", "denoiser.width=64"])
    torch.manual_seed(0)
    m = build_denoiser(cfg)
    mean = MEAN_DIR_VEC + 0.5
    path = checkpoint.save(tmp_path / "p.safetensors", m, kind="prior", cfg=cfg, mean_dir_vec=mean)
    loaded, info = checkpoint.load(path)
    assert info.config == cfg and info.config.preset == "paper" and loaded.width == 64
    np.testing.assert_allclose(info.mean_dir_vec, mean)


def test_save_refuses_bad_arguments(tmp_path, cfg, model):
    with pytest.raises(UserError, match="end in .safetensors"):
        checkpoint.save(tmp_path / "m.pt", model, kind="prior", cfg=cfg)
    with pytest.raises(UserError, match="unknown checkpoint kind"):
        checkpoint.save(tmp_path / "m.safetensors", model, kind="nope", cfg=cfg)
    with pytest.raises(TypeError, match="JSON"):
        checkpoint.save(tmp_path / "m.safetensors", model, kind="prior", cfg=cfg, extra={"a": object()})
    with pytest.raises(UserError, match="does not exist"):
        checkpoint.save(tmp_path / "nodir" / "m.safetensors", model, kind="prior", cfg=cfg)
    assert list(tmp_path.iterdir()) == []  # nothing half-written


def _rewrite(path, out, *, header=None, tensors=None):
    """Copy a checkpoint with a modified header dict and/or tensors."""
    from safetensors import safe_open
    with safe_open(str(path), "pt") as f:
        meta = json.loads(f.metadata()["cospeech"])
    if header:
        meta.update(header)
    save_file(tensors if tensors is not None else load_file(str(path)), str(out),
              metadata={"cospeech": json.dumps(meta)})
    return out


def test_bad_checkpoints(tmp_path, cfg, model):
    good = checkpoint.save(tmp_path / "good.safetensors", model, kind="prior", cfg=cfg)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        checkpoint.load(tmp_path / "missing.safetensors")
    with pytest.raises(CheckpointError, match="directory without a model.safetensors"):
        checkpoint.load(tmp_path)
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="not a safetensors checkpoint"):
        checkpoint.load(junk)
    plain = tmp_path / "plain.safetensors"
    save_file({"w": torch.zeros(2)}, str(plain))
    with pytest.raises(CheckpointError, match="not a cospeech checkpoint"):
        checkpoint.load(plain)
    with pytest.raises(CheckpointError, match="unknown checkpoint format version 99"):
        checkpoint.load(_rewrite(good, tmp_path / "v.safetensors", header={"version": 99}))
    with pytest.raises(CheckpointError, match="unknown checkpoint kind 'telepathy'"):
        checkpoint.load(_rewrite(good, tmp_path / "k.safetensors", header={"kind": "telepathy"}))
    wide = cfg.to_dict()
    wide["denoiser"]["width"] = 64
    with pytest.raises(CheckpointError, match="shape mismatch"):
        checkpoint.load(_rewrite(good, tmp_path / "w.safetensors", header={"config": wide}))
    bad_cfg = cfg.to_dict()
    bad_cfg["denoiser"]["colour"] = "red"
    with pytest.raises(CheckpointError, match="config does not fit"):
        checkpoint.load(_rewrite(good, tmp_path / "c.safetensors", header={"config": bad_cfg}))
    sd = load_file(str(good))
    del sd["out_proj.bias"]
    bad = _rewrite(good, tmp_path / "m.safetensors", tensors=sd,
                   header={"fingerprint": checkpoint.fingerprint(sd)})
    with pytest.raises(CheckpointError, match="missing out_proj.bias"):
        checkpoint.load(bad)
    sd = load_file(str(good))
    sd["out_proj.bias"] = sd["out_proj.bias"] + 1
    with pytest.raises(CheckpointError, match="fingerprint"):
        checkpoint.load(_rewrite(good, tmp_path / "f.safetensors", tensors=sd))
    loaded, _ = checkpoint.load(tmp_path / "f.safetensors", verify=False)  # explicit opt-out
    assert torch.equal(loaded.out_proj.bias, sd["out_proj.bias"])
    assert issubclass(CheckpointError, UserError)
