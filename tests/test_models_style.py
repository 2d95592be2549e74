"""Style encoders E_φ, the speaker classifier, enrollment embedding, and LoRA."""

import copy

import pytest
import torch
from dataclasses import replace

from cospeech.config import preset
from cospeech.errors import UserError
from cospeech.models import (AttentionStyleEncoder, Denoiser, GRUStyleEncoder, LoRALinear, SpeakerClassifier,
                             TCNStyleEncoder, apply_lora, build_style_encoder, lora_parameters, lora_state_dict)
from cospeech.enrollment import embed_recording

TINY = preset("tiny")
KINDS = {"attention": AttentionStyleEncoder, "gru": GRUStyleEncoder, "tcn": TCNStyleEncoder}


def encoder(kind="attention", variational=False, cfg=TINY):
    torch.manual_seed(0)
    return build_style_encoder(replace(cfg.style, kind=kind, variational=variational))


@pytest.mark.parametrize("kind", sorted(KINDS))
@pytest.mark.parametrize("variational", [False, True])
def test_encoders_map_windows_to_256(kind, variational):
    enc = encoder(kind, variational)
    assert isinstance(enc, KINDS[kind])
    x = torch.randn(5, 34, 126)
    assert enc(x).shape == (5, 256)
    assert enc.eval()(torch.randn(2, 50, 126)).shape == (2, 256)  # other lengths work too
    with pytest.raises(ValueError):
        enc(torch.randn(5, 34, 125))


def test_paper_attention_encoder():
    enc = encoder(cfg=preset("paper"))
    assert enc.convs[0].conv.out_channels == 512 and enc.convs[1].conv.out_channels == 128
    assert enc.attn.num_heads == 4
    with torch.inference_mode():
        assert enc.eval()(torch.randn(3, 34, 126)).shape == (3, 256)


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_vae_head_kl_and_determinism(kind):
    enc, x = encoder(kind, variational=True), torch.randn(4, 34, 126)
    enc.train()
    e1, e2 = enc.encode(x), enc.encode(x)
    assert e1.logvar.shape == (4, 256) and e1.kl.shape == (4,)
    assert (e1.kl >= 0).all() and torch.isfinite(e1.kl).all()
    assert not torch.equal(e1.s, e2.s)  # reparameterised sample in training
    enc.eval()
    with torch.no_grad():
        a, b = enc.encode(x), enc.encode(x)
    assert torch.equal(a.s, b.s) and torch.equal(a.s, a.mu)


def test_deterministic_head_has_zero_kl():
    enc = encoder().eval()
    e = enc.encode(torch.randn(3, 34, 126))
    assert e.logvar is None and torch.equal(e.s, e.mu) and torch.equal(e.kl, torch.zeros(3))


def test_unknown_kind_is_user_error():
    with pytest.raises(UserError):
        build_style_encoder(replace(TINY.style, kind="lstm"))


def test_speaker_classifier_is_cosine():
    clf = SpeakerClassifier(encoder(), 10)
    s = torch.randn(6, 256)
    logits = clf.logits(s)
    assert logits.shape == (6, 10)
    torch.testing.assert_close(logits, clf.logits(3.0 * s))  # invariant to ‖s‖
    assert logits.abs().max() <= clf.scale + 1e-5
    out, enc = clf(torch.randn(6, 34, 126))
    loss = torch.nn.functional.cross_entropy(out, torch.arange(6)) + enc.kl.mean()
    loss.backward()
    assert clf.weight.grad is not None and clf.encoder.mu_head.weight.grad is not None
    assert SpeakerClassifier(encoder(), 1214).scale == pytest.approx(2 ** 0.5 * torch.log(torch.tensor(1213.0)).item())


def test_embed_recording_is_mean_of_window_embeddings():
    enc = encoder(variational=True).train()
    windows = torch.randn(12, 34, 126)
    s = embed_recording(enc, windows)
    assert s.shape == (256,) and enc.training  # mode restored
    enc.eval()
    with torch.no_grad():
        torch.testing.assert_close(s, enc.encode(windows).mu.mean(0))
    assert torch.equal(s, embed_recording(enc, windows))


# --- LoRA ---------------------------------------------------------------------------------------

def make_prior():
    torch.manual_seed(0)
    return Denoiser(cfg=TINY.denoiser, audio_cfg=TINY.audio).eval()


def test_lora_is_exactly_the_prior_at_init_and_trains_only_factors():
    prior = make_prior()
    model = apply_lora(copy.deepcopy(prior), rank=4).eval()
    x, t, feat = torch.randn(2, 34, 126), torch.tensor([3, 400]), torch.randn(2, 34, TINY.audio.out_dim)
    with torch.no_grad():
        assert torch.equal(model(x, t, audio_feat=feat), prior(x, t, audio_feat=feat))
    params = lora_parameters(model)
    assert len(params) == 2 * 4 * TINY.denoiser.depth
    assert {id(p) for p in model.parameters() if p.requires_grad} == {id(p) for p in params}
    assert isinstance(model.blocks[0].attn.qkv, LoRALinear)
    base_before = {k: v.clone() for k, v in model.state_dict().items() if "lora_" not in k}
    opt = torch.optim.Adam(params, lr=1e-2)
    loss = model.train()(x, t, audio_feat=feat).pow(2).mean()
    loss.backward()
    opt.step()
    after = model.state_dict()
    assert all(torch.equal(v, after[k]) for k, v in base_before.items())
    with torch.no_grad():
        assert not torch.allclose(model.eval()(x, t, audio_feat=feat), prior(x, t, audio_feat=feat))
    sd = lora_state_dict(model)
    assert len(sd) == len(params) and all(k.endswith((".lora_a", ".lora_b")) for k in sd)
    with pytest.raises(ValueError):
        apply_lora(model, rank=4)  # already applied
