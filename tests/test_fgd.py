"""FGD motion autoencoder (models.motion_ae), its recipe (`cospeech train fgd`) and FGDScorer."""

import numpy as np
import pytest
import torch
from scipy.ndimage import gaussian_filter1d

import cospeech.cli
from cospeech import checkpoint, skeleton
from cospeech.config import build_config
from cospeech.data import CorpusWriter
from cospeech.data.windows import WindowDataset
from cospeech.errors import UserError
from cospeech.eval.scorers import FGDScorer
from cospeech.models.motion_ae import LATENT, MotionAutoencoder, build_motion_ae
from cospeech.training import train
from cospeech.training.recipes.fgd import (CachedWindows, fgd_config, fgd_recipe, parse_splits,
                                           reconstruction_error, window_source)

SMALL_AE = {"enc_channels": [8, 16, 16], "dec_channels": [4, 16], "hidden": 32}


def clip(T, key):
    rng = np.random.default_rng(key)
    noise = gaussian_filter1d(rng.normal(0, 1, (T + 40, 126)), 3.0, axis=0)[20:20 + T]
    d = skeleton.normalize_vectors(skeleton.MEAN_DIR_VEC[None] + 0.3 * noise / noise.std())
    return d.astype(np.float32), np.zeros(round(T / 15 * 16000), np.float32)


pytestmark = pytest.mark.usefixtures("one_thread")  # see conftest.one_thread


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    path = tmp_path_factory.mktemp("fgd") / "corpus"
    with CorpusWriter(path) as w:
        for k in range(3):
            w.add(speaker=f"p{k}", domain="mocap", split="prior", dirvec=(c := clip(120, [k, 0]))[0], audio=c[1])
            w.add(speaker=f"v{k}", domain="video", split="encoder", dirvec=(c := clip(80, [k, 1]))[0], audio=c[1])
            w.add(speaker=f"t{k}", domain="mocap", split="test", dirvec=(c := clip(200, [k, 2]))[0], audio=c[1])
    return path


def test_autoencoder_shapes_and_arch_roundtrip():
    m = MotionAutoencoder()
    x = torch.randn(5, 34, 126)
    recon, z = m(x)
    assert recon.shape == (5, 34, 126) and z.shape == (5, LATENT) == m.encode(x).shape
    assert m.decode(z).shape == (5, 34, 126)
    m2 = build_motion_ae(m.arch())
    assert m2.arch() == m.arch() and set(m2.state_dict()) == set(m.state_dict())
    with pytest.raises(ValueError):
        m.encode(torch.randn(2, 30, 126))
    with pytest.raises(ValueError):
        m.decode(torch.randn(2, 64))


def test_eval_encode_is_per_window():
    torch.manual_seed(0)
    m = build_motion_ae(SMALL_AE)
    m(torch.randn(16, 34, 126))  # update BN running stats
    m.eval()
    x = torch.randn(6, 34, 126)
    with torch.no_grad():
        assert torch.allclose(m.encode(x)[:2], m.encode(x[:2]), atol=1e-5)


def test_parse_splits():
    assert parse_splits(None) == ("encoder", "prior")
    assert parse_splits("prior, encoder") == ("prior", "encoder")
    assert parse_splits(["prior", "encoder,prior"]) == ("prior", "encoder")
    with pytest.raises(UserError):
        parse_splits(",")


def test_cached_windows_match_the_corpus_windows(corpus):
    base = WindowDataset(corpus, split=["encoder", "prior"], with_audio=False)
    cached = window_source(base)
    assert isinstance(cached, CachedWindows) and len(cached) == len(base)
    for i in (0, len(base) // 2, len(base) - 1):
        assert torch.equal(cached[i]["motion"], base[i]["motion"])
        assert cached[i]["speaker"] == base[i]["speaker"]
    assert window_source(base, max_frames=10) is base


def test_recipe_trains_on_held_in_real_motion_and_reconstruction_improves(corpus, tmp_path):
    cfg = fgd_config(build_config(preset_name="tiny", overrides=["train.batch_size=8", "train.lr=2e-3"]), epochs=6)
    recipe = fgd_recipe(cfg, corpus, arch=SMALL_AE)
    held_in = WindowDataset(corpus, split=["encoder", "prior"], with_audio=False)
    assert len(recipe.dataset) == len(held_in) and recipe.kind == "fgd"
    before = reconstruction_error(recipe.model, recipe.dataset)["l1"]
    res = train(recipe, cfg=cfg, run_dir=tmp_path / "run", progress=False)
    after = reconstruction_error(recipe.model, recipe.dataset)["l1"]
    assert after < 0.95 * before
    from cospeech.training import read_scalars
    losses = [r["loss"] for r in read_scalars(res.run_dir)]
    assert losses[-1] < losses[0]
    model, info = checkpoint.load(res.run_dir)
    assert isinstance(model, MotionAutoencoder) and info.kind == "fgd"
    assert info.extra["splits"] == ["encoder", "prior"] and info.extra["ae"]["hidden"] == 32


def test_cli_trains_fgd_and_scorer_separates_real_from_noise(corpus, tmp_path):
    run = tmp_path / "fgd"
    sets = [a for s in ("train.batch_size=8",) for a in ("--set", s)]
    assert cospeech.cli.main(["train", "fgd", "--data", str(corpus), "--out", str(run), "--split", "prior",
                              "--epochs", "2", *sets, "--quiet"]) == 0
    info = checkpoint.read_info(run)
    assert info.kind == "fgd" and info.extra["splits"] == ["prior"] and info.config.train.epochs == 2
    scorer = FGDScorer(run)
    assert scorer.latent_dim == LATENT
    test = WindowDataset(corpus, split="test", with_audio=False, stride=4)
    real = np.stack([test[i]["motion"].numpy() for i in range(len(test))]) + skeleton.MEAN_DIR_VEC
    z = scorer.latents(real)
    assert z.shape == (len(real), LATENT) and np.isfinite(z).all()
    rng = np.random.default_rng(0)
    noise = skeleton.normalize_vectors(real + rng.normal(0, 0.5, real.shape)).astype(np.float32)
    a, b = real[0::2], real[1::2]
    assert scorer.fgd(a, b) < scorer.fgd(a, noise[1::2])
    assert scorer.fgd(a, a) == pytest.approx(0.0, abs=1e-6)


def test_scorer_accepts_a_module_and_refuses_other_kinds(tmp_path):
    m = build_motion_ae(SMALL_AE)
    scorer = FGDScorer(m)
    w = np.repeat(skeleton.MEAN_DIR_VEC[None, None], 34, axis=1).repeat(3, axis=0)
    assert scorer.latents(w).shape == (3, LATENT) and not m.training
    cfg = build_config(preset_name="tiny", overrides=["style.hidden=8", "style.mid=8", "style.heads=2",
                                                      "style.embed_dim=8"])
    from cospeech.models.style_encoder import SpeakerClassifier, build_style_encoder
    path = checkpoint.save(tmp_path / "enc.safetensors", SpeakerClassifier(build_style_encoder(cfg.style), 3),
                           kind="encoder", cfg=cfg, extra={"n_speakers": 3})
    with pytest.raises(UserError, match="FGD"):
        FGDScorer(path)
    with pytest.raises(UserError):
        scorer.latents(np.zeros((2, 30, 126)))
