"""Audio encoder, denoiser, adapter, personalised denoiser and the models import graph."""

import ast
import copy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from cospeech.config import preset
from cospeech.models import (AudioEncoder, Denoiser, PersonalizedDenoiser, StyleAdapter, StyleModulation,
                             build_adapter, build_denoiser, build_style_encoder, freeze_prior)
from cospeech.timebase import AUDIO_WINDOW, WINDOW

TINY = preset("tiny")


def make_prior(cfg=TINY, seed=0):
    torch.manual_seed(seed)
    return Denoiser(cfg=cfg.denoiser, audio_cfg=cfg.audio).eval()


def make_adapter(cfg=TINY, seed=1):
    torch.manual_seed(seed)
    return StyleAdapter(style_dim=cfg.style.embed_dim, hidden=cfg.adapter.hidden,
                        width=cfg.denoiser.width, depth=cfg.denoiser.depth)


def perturb(module, scale=0.05, seed=2):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(scale * torch.randn(p.shape, generator=g))


def inputs(b=3, seed=3):
    g = torch.Generator().manual_seed(seed)
    return dict(x=torch.randn(b, WINDOW, 126, generator=g), t=torch.randint(0, 500, (b,), generator=g),
                audio=0.1 * torch.randn(b, AUDIO_WINDOW, generator=g), seed=0.1 * torch.randn(b, 4, 126, generator=g),
                style=torch.randn(b, 256, generator=g))


@pytest.fixture(scope="module")
def paper_prior():
    return make_prior(preset("paper"))


# --- audio encoder ---------------------------------------------------------------------------

def test_audio_encoder_window_is_exactly_34_frames_natively():
    enc = AudioEncoder(channels=32, out_dim=32).eval()
    audio = torch.randn(2, AUDIO_WINDOW)
    assert enc.net(audio[:, None]).shape == (2, 32, 34)  # no pooling needed for a window
    assert enc(audio).shape == (2, 34, 32)


@pytest.mark.parametrize("n", [1, 4, 10, 34, 60])
def test_audio_encoder_aligns_any_frame_count(n):
    enc = AudioEncoder(channels=16, out_dim=8).eval()
    audio = torch.randn(2, round(n / 15 * 16000))
    assert enc(audio, n).shape == (2, n, 8)
    assert enc(torch.randn(1, AUDIO_WINDOW), n).shape == (1, n, 8)


def test_audio_encoder_is_batch_independent():
    enc = AudioEncoder(channels=32, out_dim=32).train()
    audio = torch.randn(4, AUDIO_WINDOW)
    torch.testing.assert_close(enc(audio)[:1], enc(audio[:1]), rtol=1e-5, atol=1e-6)


# --- denoiser ----------------------------------------------------------------------------------

def test_tiny_denoiser_shapes_and_precomputed_audio():
    d, inp = make_prior(), inputs()
    with torch.no_grad():
        eps = d(inp["x"], inp["t"], audio=inp["audio"], seed=inp["seed"])
        feat = d.encode_audio(inp["audio"])
        assert feat.shape == (3, 34, TINY.audio.out_dim)
        assert eps.shape == (3, 34, 126)
        assert torch.equal(eps, d(inp["x"], inp["t"], audio_feat=feat, seed=inp["seed"]))
        assert d(inp["x"], 7, audio_feat=feat).shape == (3, 34, 126)  # scalar t, no seed
        assert d(inp["x"], torch.tensor(7.5), audio_feat=feat).shape == (3, 34, 126)  # continuous t


def test_context_layout():
    d = make_prior()
    feat, seed = torch.randn(2, 34, d.audio_dim), torch.randn(2, 4, 126)
    ctx = d.build_context(feat, seed)
    assert ctx.shape == (2, 34, 126 + 1 + d.audio_dim) == (2, 34, d.context_dim)
    assert torch.equal(ctx[:, :4, :126], seed) and not ctx[:, 4:, :127].any()
    assert torch.equal(ctx[:, :, 126], torch.tensor([1.0] * 4 + [0.0] * 30).expand(2, -1))
    assert torch.equal(ctx[:, :, 127:], feat)
    assert d.null_context.shape == (34, d.context_dim)
    with pytest.raises(ValueError):
        d.build_context(feat, torch.randn(2, 34, 126))  # a whole window is not a seed


def test_paper_denoiser_forward_batch_3(paper_prior):
    d, inp = paper_prior, inputs()
    assert (d.width, d.depth, d.blocks[0].attn.heads) == (512, 8, 8)
    assert 20e6 < sum(p.numel() for p in d.parameters()) < 35e6
    with torch.inference_mode():
        assert d(inp["x"], inp["t"], audio=inp["audio"], seed=inp["seed"]).shape == (3, 34, 126)


def test_drop_context_uses_null_context():
    d, inp, other = make_prior(), inputs(), inputs(seed=9)
    drop = torch.ones(3, dtype=torch.bool)
    with torch.no_grad():
        cond = d(inp["x"], inp["t"], audio=inp["audio"], seed=inp["seed"])
        dropped = d(inp["x"], inp["t"], audio=inp["audio"], seed=inp["seed"], drop_context=drop)
        dropped_other = d(inp["x"], inp["t"], audio=other["audio"], seed=other["seed"], drop_context=drop)
        dropped_none = d(inp["x"], inp["t"], drop_context=drop)
        mixed = d(inp["x"], inp["t"], audio=inp["audio"], seed=inp["seed"],
                  drop_context=torch.tensor([True, False, True]))
    assert not torch.allclose(cond, dropped)
    assert torch.equal(dropped, dropped_other) and torch.equal(dropped, dropped_none)
    assert torch.equal(mixed[[0, 2]], dropped[[0, 2]]) and torch.equal(mixed[1], cond[1])
    with pytest.raises(ValueError):
        d(inp["x"], inp["t"])  # audio required when not every example is dropped


# --- adapter and personalised denoiser --------------------------------------------------------

def test_adapter_heads_are_zero_and_modulation_shapes():
    a = make_adapter()
    for head in [a.bias_head, *a.gamma_heads, *a.beta_heads]:
        assert not head.weight.any() and not head.bias.any()
    mod = a(torch.randn(5, 256))
    assert isinstance(mod, StyleModulation) and mod.bias.shape == (5, 1, TINY.denoiser.width)
    assert len(mod.gammas) == len(mod.betas) == TINY.denoiser.depth
    assert all(g.shape == (5, 1, TINY.denoiser.width) for g in mod.gammas + mod.betas)


@pytest.mark.parametrize("train_mode", [False, True])
def test_zero_init_personalized_equals_prior_exactly(train_mode):
    prior, inp = make_prior(), inputs()
    model = PersonalizedDenoiser(prior, make_adapter()).train(train_mode)
    with torch.no_grad():
        ref = prior(inp["x"], inp["t"], audio=inp["audio"], seed=inp["seed"])
        out = model(inp["x"], inp["t"], style=inp["style"], audio=inp["audio"], seed=inp["seed"])
        out_null = model(inp["x"], inp["t"], style=None, audio=inp["audio"], seed=inp["seed"])
    assert torch.equal(out, ref) and torch.equal(out_null, ref)


@pytest.mark.parametrize("part", ["bias_head", "gamma_heads", "beta_heads"])
def test_perturbed_adapter_changes_output(part):
    prior, inp = make_prior(), inputs()
    model = PersonalizedDenoiser(prior, make_adapter())
    perturb(getattr(model.adapter, part))
    with torch.no_grad():
        ref = prior(inp["x"], inp["t"], audio=inp["audio"], seed=inp["seed"])
        out = model(inp["x"], inp["t"], style=inp["style"], audio=inp["audio"], seed=inp["seed"])
    assert not torch.allclose(out, ref, atol=1e-4)


def test_null_style_is_substituted():
    model, inp = PersonalizedDenoiser(make_prior(), make_adapter()), inputs()
    perturb(model.adapter)
    null = model.adapter.null_style[None].expand(3, -1)
    drop = torch.tensor([True, False, True])
    mixed = model.adapter.substitute_null(inp["style"], drop)
    assert torch.equal(mixed[[0, 2]], null[[0, 2]]) and torch.equal(mixed[1], inp["style"][1])
    with torch.no_grad():
        kw = dict(audio=inp["audio"], seed=inp["seed"])
        by_none = model(inp["x"], inp["t"], style=None, **kw)
        by_drop = model(inp["x"], inp["t"], style=inp["style"], drop_style=torch.ones(3, dtype=torch.bool), **kw)
        by_null = model(inp["x"], inp["t"], style=null, **kw)
        styled = model(inp["x"], inp["t"], style=inp["style"], **kw)
        shared = model(inp["x"], inp["t"], style=inp["style"][0], **kw)  # (256,) for the whole batch
    assert torch.equal(by_none, by_drop) and torch.equal(by_none, by_null)
    assert not torch.allclose(styled, by_none, atol=1e-4)
    assert shared.shape == (3, 34, 126)


def test_branches_order_and_single_batch():
    """PersonalizedDenoiser.branch_fn: one forward of 3B rows [ε0; ε1; ε2] (branch-major) on the given
    network, audio features computed once; the same predictions as forward() (the training door)."""
    model, inp = PersonalizedDenoiser(make_prior(), make_adapter()), inputs()
    perturb(model.adapter)
    calls = []
    model.prior.audio_encoder.register_forward_hook(lambda *a: calls.append(1))
    kw = dict(audio=inp["audio"], seed=inp["seed"])
    with torch.no_grad():
        af = model.encode_audio(inp["audio"])
        fn = PersonalizedDenoiser.branch_fn(model.prior, audio_feat=af, seed=inp["seed"],
                                            style_mod=model.guidance_modulation(inp["style"], 3))
        x3, t3 = torch.cat([inp["x"]] * 3), inp["t"].repeat(3)
        eps3 = fn(x3, t3)
        for _ in range(3):
            fn(x3, t3)  # further steps reuse the precomputed audio features
        assert len(calls) == 1
        e0 = model(inp["x"], inp["t"], style=None, drop_context=torch.ones(3, dtype=torch.bool), **kw)
        e1 = model(inp["x"], inp["t"], style=None, **kw)
        e2 = model(inp["x"], inp["t"], style=inp["style"], **kw)
        null2 = PersonalizedDenoiser.branch_fn(model.prior, audio_feat=af, seed=inp["seed"],
                                               style_mod=model.guidance_modulation(None, 3))
        two = null2(torch.cat([inp["x"]] * 2), inp["t"].repeat(2))
        bare = PersonalizedDenoiser.branch_fn(model.prior, audio_feat=af, seed=inp["seed"])  # the prior alone
        prior2 = bare(torch.cat([inp["x"]] * 2), inp["t"].repeat(2))
    assert eps3.shape == (9, 34, 126) and fn.branches == 3 and null2.branches == 2 and bare.branches == 2
    for third, ref in zip(eps3.chunk(3), (e0, e1, e2)):
        torch.testing.assert_close(third, ref, rtol=1e-5, atol=1e-5)
    for half, ref in zip(two.chunk(2), (e0, e1)):
        torch.testing.assert_close(half, ref, rtol=1e-5, atol=1e-5)
    assert not torch.allclose(e0, e1) and not torch.allclose(e1, e2)
    assert not torch.allclose(prior2[3:], e1, atol=1e-4)  # the prior without the adapter's null-style modulation
    torch.testing.assert_close(fn(x3, inp["t"]), eps3, rtol=1e-5, atol=1e-5)  # (B,) timesteps broadcast
    with pytest.raises(ValueError):
        fn(inp["x"], inp["t"])


def test_frozen_prior_is_bit_identical_after_refinement_steps():
    prior = make_prior()
    encoder = build_style_encoder(TINY.style)
    model = PersonalizedDenoiser(prior, make_adapter())
    before = {k: v.clone() for k, v in prior.state_dict().items()}
    assert not any(p.requires_grad for p in prior.parameters())
    assert set(map(id, model.trainable_parameters())) == set(map(id, model.adapter.parameters()))
    model.train()
    encoder.train()
    assert not prior.training and not any(m.training for m in prior.modules())
    opt = torch.optim.Adam([*model.trainable_parameters(), *encoder.parameters()], lr=1e-2)
    enc_before = copy.deepcopy(encoder.state_dict())
    for step in range(3):
        inp = inputs(b=4, seed=10 + step)
        s = encoder(inp["x"])
        drop = torch.tensor([True, False, False, False])
        eps = model(inp["x"], inp["t"], style=s, drop_style=drop, audio=inp["audio"], seed=inp["seed"],
                    drop_context=torch.tensor([False, True, False, False]))
        loss = (eps - torch.randn_like(eps)).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        assert all(p.grad is None for p in prior.parameters())
        opt.step()
    after = prior.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert any(not torch.equal(enc_before[k], v) for k, v in encoder.state_dict().items())
    assert any(h.weight.abs().sum() > 0 for h in model.adapter.gamma_heads)


def test_unfrozen_and_mismatched():
    prior = make_prior()
    model = PersonalizedDenoiser(prior, make_adapter(), freeze=False)
    assert all(p.requires_grad for p in prior.parameters())
    freeze_prior(model)
    assert not any(p.requires_grad for p in prior.parameters())
    with pytest.raises(ValueError):
        PersonalizedDenoiser(prior, StyleAdapter(width=64, depth=2))


# --- package boundaries -----------------------------------------------------------------------

def imported_modules(source: str, package: list[str]) -> set[str]:
    """Absolute names of every module (and ``from`` member) imported by ``source`` in ``package``."""
    names = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            mod = ".".join(base + ([node.module] if node.module else []))
            names.add(mod)
            names.update(f"{mod}.{a.name}" for a in node.names)
    return names


def is_data(name: str) -> bool:
    return name == "cospeech.data" or name.startswith("cospeech.data.")


def test_import_checker_catches_every_spelling():
    pkg = ["cospeech", "models"]
    for src in ["import cospeech.data", "from cospeech.data import corpus", "from ..data import x",
                "from .. import data", "from ..data.synthetic import world"]:
        assert any(map(is_data, imported_modules(src, pkg))), src
    assert not any(map(is_data, imported_modules("from ..config import DenoiserConfig\nimport torch", pkg)))


def test_models_never_import_data():
    root = Path(__file__).resolve().parents[1] / "src" / "cospeech" / "models"
    files = sorted(root.rglob("*.py"))
    assert files
    for path in files:
        pkg = ["cospeech", *path.relative_to(root.parent).parts[:-1]]  # e.g. cospeech.models
        bad = sorted(filter(is_data, imported_modules(path.read_text(), pkg)))
        assert not bad, (path, bad)


def test_importing_models_does_not_load_data():
    code = "import sys, cospeech.models; print(any(m.startswith('cospeech.data') for m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_builders_follow_config():
    for name in ("tiny", "paper"):
        cfg = preset(name)
        adapter = build_adapter(cfg)
        assert (adapter.width, adapter.depth, adapter.hidden, adapter.style_dim) == (
            cfg.denoiser.width, cfg.denoiser.depth, 128, 256)
    d = build_denoiser(TINY)
    assert (d.width, d.depth, d.audio_dim, d.n_frames, d.seed_frames) == (128, 4, 32, 34, 4)


def test_paper_preset_sizes():
    p = preset("paper")
    assert (p.denoiser.width, p.denoiser.depth, p.denoiser.heads) == (512, 8, 8)
    assert (p.style.hidden, p.style.mid, p.style.heads, p.style.embed_dim) == (512, 128, 4, 256)
    assert p.adapter.hidden == 128 and p.audio.out_dim == 32


def test_paper_prior_trains_one_step_and_samples_one_step(paper_prior):
    """The paper-size prior (512-D, 8 blocks): one optimiser step of its own loss lowers that batch's loss,
    and one DDIM step of guided generation gives a finite window."""
    from cospeech.diffusion import linear_schedule
    from cospeech.generation import WindowGenerator
    from cospeech.training.recipes.prior import prior_loss_from_config

    cfg = preset("paper")
    d = paper_prior
    loss_fn = prior_loss_from_config(cfg)
    g = torch.Generator().manual_seed(0)
    batch = {"motion": 0.3 * torch.randn(2, 34, 126, generator=g), "seed": torch.zeros(2, 4, 126),
             "audio": 0.1 * torch.randn(2, AUDIO_WINDOW, generator=g)}
    d.eval()  # dropout off, so the loss before and after the step is the same function
    opt = torch.optim.Adam(d.parameters(), lr=1e-4)
    before = {k: v.clone() for k, v in d.state_dict().items()}
    loss, _ = loss_fn(d, batch, torch.Generator().manual_seed(1))
    opt.zero_grad()
    loss.backward()
    opt.step()
    assert torch.isfinite(loss) and any(not torch.equal(before[k], v) for k, v in d.state_dict().items())
    with torch.no_grad():
        after, _ = loss_fn(d, batch, torch.Generator().manual_seed(1))
    assert after < loss
    gen = WindowGenerator(d, sampler="ddim", steps=1, schedule=linear_schedule())
    x0, info = gen.window(0, 0.1 * np.random.default_rng(0).normal(size=AUDIO_WINDOW).astype(np.float32),
                          gen.initial_seed())
    assert x0.shape == (1, 34, 126) and bool(torch.isfinite(x0).all()) and info.forwards == 1
    d.load_state_dict(before)  # the fixture is shared by other tests
