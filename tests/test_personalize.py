import numpy as np
import pytest
import torch

from cospeech import checkpoint
from cospeech.config import build_config
from cospeech.errors import UserError
from cospeech.enrollment import enroll
from cospeech.models import PersonalizedModel, build_personalized
from conftest import smooth_dirvec

SMALL = ["denoiser.width=32", "denoiser.depth=1", "denoiser.heads=2", "style.hidden=32",
         "style.mid=16", "style.heads=2", "audio.channels=8"]


def test_personalized_checkpoint_round_trip(tmp_path):
    cfg = build_config(overrides=SMALL)
    torch.manual_seed(0)
    m = build_personalized(cfg)
    assert all(not p.requires_grad for p in m.prior.parameters())
    checkpoint.save(tmp_path / "model.safetensors", m, kind="personalized", cfg=cfg)
    m2, info = checkpoint.load(tmp_path)
    assert isinstance(m2, PersonalizedModel) and info.kind == "personalized"
    for (k, a), (_, b) in zip(m.state_dict().items(), m2.state_dict().items()):
        assert torch.equal(a, b), k


def test_enroll_is_one_deterministic_forward():
    cfg = build_config(overrides=SMALL)
    torch.manual_seed(0)
    m = build_personalized(cfg)
    dv = smooth_dirvec(200)
    s = enroll(m, dv)
    assert s.shape == (256,) and s.dtype == np.float32 and np.isfinite(s).all()
    assert np.array_equal(s, enroll(m, dv))
    assert not np.allclose(s, enroll(m, dv, start=40))
    with pytest.raises(UserError, match="144 frames"):
        enroll(m, dv[:100])
