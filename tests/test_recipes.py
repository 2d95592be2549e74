"""Personalization recipes: CE encoder warm-up, joint refinement (prior frozen), per-user LoRA."""

import json

import numpy as np
import pytest
import torch
from scipy.ndimage import gaussian_filter1d

import cospeech.cli
from cospeech import checkpoint, skeleton
from cospeech.config import build_config
from cospeech.data import CorpusWriter
from cospeech.errors import UserError
from cospeech.models.style_encoder import SpeakerClassifier
from cospeech.models import PersonalizedModel
from cospeech.training import train
from cospeech.training.recipes import (ReferenceWindowDataset, enrollment_dataset, lora_config,
                                       prior_dataset, prior_recipe, prototype_identification, refine_config,
                                       refine_recipe, speaker_windows, train_lora_speakers)

TINY = ["denoiser.width=32", "denoiser.depth=1", "denoiser.heads=2", "denoiser.ff_mult=2", "audio.channels=8",
        "audio.out_dim=8", "style.hidden=16", "style.mid=16", "style.heads=2", "style.embed_dim=16",
        "adapter.hidden=16", "train.batch_size=16"]
SETS = [a for s in TINY for a in ("--set", s)]


def person_clip(T, speaker, take):
    """Smooth unit-dirvec motion whose amplitude and tempo depend on the speaker; matching audio."""
    rng = np.random.default_rng([speaker, take])
    sigma, amp = 2.0 + 1.5 * (speaker % 3), 0.15 + 0.12 * (speaker % 4)
    noise = gaussian_filter1d(rng.normal(0, 1, (T + 40, 126)), sigma, axis=0)[20:20 + T]
    dirvec = skeleton.normalize_vectors(skeleton.MEAN_DIR_VEC[None] + amp * noise / noise.std())
    n = round(T / 15 * 16000)
    audio = 0.2 * np.sin(np.arange(n) * 2 * np.pi * (110 + 30 * speaker) / 16000) * rng.uniform(0.2, 1, n)
    return dirvec.astype(np.float32), audio.astype(np.float32)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    """prior: 3 speakers x 2 clips x 180 frames (+ one single-clip speaker); encoder: 4 video speakers;
    test: 3 unseen speakers x 2 clips x 160 frames."""
    path = tmp_path_factory.mktemp("recipes") / "corpus"
    with CorpusWriter(path) as w:
        for k in range(3):
            for take in range(2):
                w.add(speaker=f"p{k}", domain="mocap", split="prior", dirvec=(c := person_clip(180, k, take))[0],
                      audio=c[1])
        w.add(speaker="solo", domain="mocap", split="prior", dirvec=(c := person_clip(200, 7, 0))[0], audio=c[1])
        for k in range(4):
            for take in range(2):
                w.add(speaker=f"v{k}", domain="video", split="encoder",
                      dirvec=(c := person_clip(100, 10 + k, take))[0], audio=c[1])
        for k in range(3):
            for take in range(2):
                w.add(speaker=f"t{k}", domain="mocap", split="test", dirvec=(c := person_clip(160, 20 + k, take))[0],
                      audio=c[1])
    return path


@pytest.fixture(scope="module")
def prior_run(corpus, tmp_path_factory):
    cfg = build_config(preset_name="tiny", overrides=TINY)
    run = tmp_path_factory.mktemp("prior") / "run"
    train(prior_recipe(cfg, corpus), cfg=cfg, run_dir=run, progress=False, max_steps=6)
    return run


@pytest.fixture(scope="module")
def encoder_run(corpus, tmp_path_factory):
    run = tmp_path_factory.mktemp("encoder") / "run"
    assert cospeech.cli.main(["train", "encoder", "--data", str(corpus), "--out", str(run), *SETS,
                              "--epochs", "3", "--quiet"]) == 0
    return run


# ----------------------------------------------------------------------------- encoder warm-up

def test_holdout_windows_are_disjoint_from_training_frames(corpus):
    d = speaker_windows(corpus, val_fraction=0.2)
    assert d.speakers == ["p0", "p1", "p2", "solo", "v0", "v1", "v2", "v3"]
    index = d.base.window_index()
    train_w = {index[i] for i in d.train.indices}
    val_w = {index[i] for i in d.val.indices}
    assert val_w and not train_w & val_w
    for clip, s in val_w:
        assert all(t + 34 <= s for c, t in train_w if c == clip) or all(c != clip for c, _ in train_w)
    labels = d.base.labels()
    assert set(labels[d.train.indices]) == set(range(8))
    assert len(speaker_windows(corpus, val_fraction=0.0).val) == 0
    with pytest.raises(UserError, match="val_fraction"):
        speaker_windows(corpus, val_fraction=1.0)


def test_train_encoder_checkpoint_validation_and_prototypes(corpus, encoder_run):
    model, info = checkpoint.load(encoder_run)
    assert isinstance(model, SpeakerClassifier) and info.kind == "encoder"
    assert info.extra["n_speakers"] == 8 and info.extra["speakers"][0] == "p0" and info.config.train.epochs == 3
    lines = [json.loads(x) for x in (encoder_run / "validation.jsonl").read_text().splitlines()]
    assert [x["epoch"] for x in lines] == [1, 2, 3]
    for x in lines:  # each accuracy is a whole number of the validation windows
        assert abs(x["val_acc"] * x["windows"] - round(x["val_acc"] * x["windows"])) < 1e-6 and x["windows"] > 0
    r = prototype_identification(model, corpus, split="test")
    assert r["speakers"] == 3 and r["chance"] == pytest.approx(1 / 3)
    assert r["windows"] == 3 * 13 and r["segments"] == 3
    assert abs(r["window_acc"] * 39 - round(r["window_acc"] * 39)) < 1e-6  # a count of the 39 windows


def test_encoder_variants_gru_vae(corpus, tmp_path):
    run = tmp_path / "vae"
    assert cospeech.cli.main(["train", "encoder", "--data", str(corpus), "--out", str(run), *SETS, "--kind", "gru",
                              "--variational", "--max-steps", "2", "--quiet"]) == 0
    model, info = checkpoint.load(run)
    assert info.config.style.kind == "gru" and info.config.style.variational
    assert "kl" in json.loads((run / "scalars.jsonl").read_text().splitlines()[-1])


# ----------------------------------------------------------------------------- refinement

def test_reference_windows_come_from_another_recording(corpus):
    ds = ReferenceWindowDataset(prior_dataset(corpus), ref_windows=12)
    assert len(ds) + ds.dropped == len(ds.base)
    torch.manual_seed(0)
    seen = set()
    for i in range(0, len(ds), 7):
        item = ds[i]
        assert item["ref"].shape == (12, 34, 126) and item["ref_clip"].split("-")[0] == item["clip"].split("-")[0]
        if item["speaker_name"] == "solo":  # one clip: same clip, but no overlap with the target window
            assert item["ref_clip"] == item["clip"]
            a, b = item["ref_start"], item["ref_start"] + 144
            assert b <= item["start"] or a >= item["start"] + 34
        else:
            assert item["ref_clip"] != item["clip"]
        seen.add(item["speaker_name"])
        clip = ds.base.corpus.clip(item["ref_clip"])
        expect = np.asarray(clip.motion(item["ref_start"] + 10, item["ref_start"] + 44)) - skeleton.MEAN_DIR_VEC
        np.testing.assert_array_equal(item["ref"][1].numpy(), expect)
    assert "solo" in seen and ds.dropped > 0  # solo's middle windows leave no room for a 144-frame segment


def test_refine_keeps_prior_identical_starts_at_prior_and_learns(corpus, prior_run, encoder_run, tmp_path):
    cfg = refine_config(build_config(preset_name="tiny", overrides=[*TINY, "train.lr=3e-3"]), prior=prior_run,
                        encoder=encoder_run, epochs=4)
    recipe = refine_recipe(cfg, corpus, prior=prior_run, encoder=encoder_run)
    model = recipe.model
    prior_sd, _ = checkpoint.load_state(prior_run)
    batch = torch.utils.data.default_collate([recipe.dataset[i] for i in range(0, len(recipe.dataset), 9)])
    model.eval()
    with torch.no_grad():  # step 0: the personalised network is exactly the prior
        s = model.encoder(batch["ref"][:, 0])
        x, t = torch.randn_like(batch["motion"]), torch.randint(0, 500, (len(s),))
        ours = model.denoiser(x, t, style=s, audio=batch["audio"], seed=batch["seed"])
        ref = model.prior(x, t, audio=batch["audio"], seed=batch["seed"])
    assert torch.equal(ours, ref)

    def fixed_loss():
        model.eval()
        with torch.no_grad():
            g = torch.Generator().manual_seed(1)
            return float(np.mean([recipe.loss_fn(model, batch, g)[0] for _ in range(4)]))

    before = fixed_loss()
    enc_before = {k: v.clone() for k, v in model.encoder.state_dict().items()}
    res = train(recipe, cfg=cfg, run_dir=tmp_path / "refine", progress=False)
    assert res.steps == 4 * -(-len(recipe.dataset) // 16)
    after = fixed_loss()
    assert after < before
    m2, info = checkpoint.load(tmp_path / "refine")
    assert isinstance(m2, PersonalizedModel) and info.kind == "personalized"
    assert info.extra["prior_fingerprint"] == checkpoint.read_info(prior_run).fingerprint
    assert info.extra["encoder_fingerprint"] == checkpoint.read_info(encoder_run).fingerprint
    for k, v in prior_sd.items():  # every prior tensor bit-identical, in memory and on disk
        assert torch.equal(model.prior.state_dict()[k], v) and torch.equal(m2.prior.state_dict()[k], v), k
    assert all(not p.requires_grad for p in model.prior.parameters())
    assert any(not torch.equal(v, model.encoder.state_dict()[k]) for k, v in enc_before.items())


def test_shared_references_equal_first_of_clip_references(corpus, prior_run, encoder_run):
    """share_refs: each target clip's windows use the first one's reference; the loss is exactly the
    unshared loss on a batch whose references were replaced that way, with fewer encoder windows."""
    cfg = refine_config(build_config(preset_name="tiny", overrides=TINY), prior=prior_run, encoder=encoder_run)
    recipe = refine_recipe(cfg, corpus, prior=prior_run, encoder=encoder_run)
    assert cfg.refine.share_refs
    torch.manual_seed(0)
    batch = torch.utils.data.default_collate([recipe.dataset[i] for i in range(0, len(recipe.dataset), 3)])
    first, rep = {}, []
    for i, (c, rc) in enumerate(zip(batch["clip"], batch["ref_clip"])):
        rep.append(first.setdefault(c, i) if rc != c else i)
    assert len(set(rep)) < len(rep)  # the batch has several windows of some clip
    replaced = dict(batch, ref=batch["ref"][torch.tensor(rep)])
    kw = dict(null_context_prob=0.1, null_style_prob=0.1)
    from cospeech.diffusion import schedule_of
    from cospeech.training.recipes.refine import refine_loss
    sched = schedule_of(cfg)
    model = recipe.model.eval()
    with torch.no_grad():
        a, sa = refine_loss(sched, share_refs=True, **kw)(model, batch, torch.Generator().manual_seed(2))
        b, sb = refine_loss(sched, share_refs=False, **kw)(model, replaced, torch.Generator().manual_seed(2))
    torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    assert sa["ref_sets"].item() == len(set(rep)) and sb["ref_sets"].item() == len(rep)


def test_style_noise_is_relative_to_each_embedding_and_changes_the_loss(corpus, prior_run, encoder_run):
    from cospeech.errors import UserError
    from cospeech.diffusion import schedule_of
    from cospeech.training.recipes.refine import perturb_style, refine_loss

    s = torch.randn(64, 256) * torch.logspace(-2, 2, 64)[:, None]
    noisy = perturb_style(s, 0.3, torch.Generator().manual_seed(0))
    rel = (noisy - s).pow(2).mean(dim=1).sqrt() / s.pow(2).mean(dim=1).sqrt()
    assert torch.allclose(rel, torch.full_like(rel, 0.3), rtol=0.15)  # the same relative size at every scale
    cfg = refine_config(build_config(preset_name="tiny", overrides=TINY), prior=prior_run, encoder=encoder_run)
    assert cfg.refine.style_noise == 0.0
    recipe = refine_recipe(cfg, corpus, prior=prior_run, encoder=encoder_run)
    model = recipe.model.eval()
    with torch.no_grad():
        for p in model.denoiser.adapter.parameters():  # a zero adapter ignores s altogether
            p.add_(0.05 * torch.randn(p.shape, generator=torch.Generator().manual_seed(3)))
    torch.manual_seed(0)
    batch = torch.utils.data.default_collate([recipe.dataset[i] for i in range(8)])
    sched, kw = schedule_of(cfg), dict(null_context_prob=0.0, null_style_prob=0.0)
    with torch.no_grad():
        base, _ = refine_loss(sched, **kw)(model, batch, torch.Generator().manual_seed(2))
        zero, _ = refine_loss(sched, style_noise=0.0, **kw)(model, batch, torch.Generator().manual_seed(2))
        noisy, _ = refine_loss(sched, style_noise=0.5, **kw)(model, batch, torch.Generator().manual_seed(2))
    assert torch.equal(base, zero) and not torch.equal(base, noisy)
    with pytest.raises(UserError, match="refine.style_noise"):
        refine_loss(sched, style_noise=-1.0, **kw)


def test_arm_weight_puts_weight_on_the_four_arm_bones_only():
    from cospeech.errors import UserError
    from cospeech.skeleton import BONE
    from cospeech.diffusion import schedule_of
    from cospeech.training.recipes.refine import arm_feature_weight, refine_loss

    w = arm_feature_weight(4.0)
    assert w.shape == (126,) and w.mean().item() == pytest.approx(1.0)
    arm = [BONE[p] for p in (("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
                             ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"))]
    heavy = torch.nonzero(w > 1.5).flatten().tolist()
    assert heavy == sorted(3 * b + k for b in arm for k in range(3))
    assert torch.allclose(w[heavy], 4 * w[w < 1.5][0].expand(12))
    with pytest.raises(UserError, match="refine.arm_weight"):
        refine_loss(schedule_of(build_config(preset_name="tiny")), null_context_prob=0.1,
                    null_style_prob=0.1, arm_weight=0.0)


def test_refine_velocity_weight_defaults_to_the_priors_and_adds_the_frame_difference_term(corpus, prior_run,
                                                                                            encoder_run):
    from cospeech.diffusion import schedule_of
    from cospeech.models.denoiser import parameterization_of
    from cospeech.training.recipes.refine import refine_loss, refine_velocity_weight

    cfg = refine_config(build_config(preset_name="tiny", overrides=TINY), prior=prior_run, encoder=encoder_run)
    assert cfg.refine.velocity_weight is None
    assert refine_velocity_weight(cfg) == cfg.diffusion.velocity_weight == 0.0  # the prior's own objective
    own = refine_config(build_config(preset_name="tiny", overrides=[*TINY, "refine.velocity_weight=2.5"]),
                        prior=prior_run, encoder=encoder_run)
    assert refine_velocity_weight(own) == 2.5 and own.diffusion.velocity_weight == 0.0  # the prior's stays
    with pytest.raises(UserError, match="refine.velocity_weight"):
        build_config(preset_name="tiny", overrides=["refine.velocity_weight=-1"])
    recipe = refine_recipe(cfg, corpus, prior=prior_run, encoder=encoder_run)
    model = recipe.model.eval()
    torch.manual_seed(0)
    batch = torch.utils.data.default_collate([recipe.dataset[i] for i in range(8)])
    sched, param = schedule_of(cfg), parameterization_of(cfg)
    kw = dict(null_context_prob=0.0, null_style_prob=0.0, param=param)
    with torch.no_grad():
        l0, _ = refine_loss(sched, velocity_weight=0.0, **kw)(model, batch, torch.Generator().manual_seed(2))
        l1, _ = refine_loss(sched, velocity_weight=1.0, **kw)(model, batch, torch.Generator().manual_seed(2))
        l3, _ = refine_loss(sched, velocity_weight=3.0, **kw)(model, batch, torch.Generator().manual_seed(2))
    assert l1 > l0  # the untrained adapter's x̂0 does not move like the target
    torch.testing.assert_close(l3 - l0, 3 * (l1 - l0), rtol=1e-4, atol=1e-7)  # linear in λ_v, same draws
    own_recipe = refine_recipe(own, corpus, prior=prior_run, encoder=encoder_run)
    with torch.no_grad():
        lo, _ = own_recipe.loss_fn(model, batch, torch.Generator().manual_seed(2))
        lr, _ = refine_loss(sched, velocity_weight=2.5, arm_weight=own.refine.arm_weight,
                            style_noise=own.refine.style_noise, share_refs=own.refine.share_refs,
                            null_context_prob=own.diffusion.null_context_prob,
                            null_style_prob=own.adapter.null_style_prob, kl_weight=own.refine.kl_weight,
                            param=param)(model, batch, torch.Generator().manual_seed(2))
    torch.testing.assert_close(lo, lr)  # the recipe passes refine.velocity_weight through


def test_refine_ablations_frozen_encoder_and_scratch_vae(corpus, prior_run, encoder_run, tmp_path):
    run = tmp_path / "frozen"
    assert cospeech.cli.main(["train", "refine", "--prior", str(prior_run), "--encoder", str(encoder_run),
                              "--data", str(corpus), "--out", str(run), *SETS, "--freeze-encoder",
                              "--max-steps", "2", "--quiet"]) == 0
    m, _ = checkpoint.load(run)
    enc, _ = checkpoint.load(encoder_run)
    for k, v in enc.encoder.state_dict().items():
        assert torch.equal(m.encoder.state_dict()[k], v), k
    run = tmp_path / "vae"
    assert cospeech.cli.main(["train", "refine", "--prior", str(prior_run), "--encoder", "scratch", "--variational",
                              "--data", str(corpus), "--out", str(run), *SETS, "--max-steps", "2", "--quiet"]) == 0
    m, info = checkpoint.load(run)
    assert info.config.style.variational and info.extra["encoder"] == "scratch"
    assert "kl" in json.loads((run / "scalars.jsonl").read_text().splitlines()[-1])
    assert cospeech.cli.main(["train", "refine", "--prior", str(prior_run), "--encoder", "scratch",
                              "--freeze-encoder", "--data", str(corpus), "--out", str(tmp_path / "x")]) == 2
    assert cospeech.cli.main(["train", "refine", "--prior", str(encoder_run), "--encoder", "scratch",
                              "--data", str(corpus), "--out", str(tmp_path / "y")]) == 2


# ----------------------------------------------------------------------------- per-user LoRA

def test_lora_enrollment_data_and_training(corpus, prior_run, tmp_path):
    ds = enrollment_dataset(corpus, speaker="t1", frames=144)
    assert len(ds) == 12 and {ds[i]["clip"] for i in range(12)} == {"t1-00000"}
    assert [ds[i]["start"] for i in range(12)] == list(range(0, 120, 10))
    assert len(enrollment_dataset(corpus, speaker="t1", frames=160 + 44)) == 13 + 2
    with pytest.raises(UserError, match="no speaker"):
        enrollment_dataset(corpus, speaker="nobody")
    run = tmp_path / "lora"
    assert cospeech.cli.main(["train", "lora", "--prior", str(prior_run), "--data", str(corpus), "--speaker", "t1",
                              "--out", str(run), *SETS, "--rank", "2", "--epochs", "3", "--quiet"]) == 0
    m, info = checkpoint.load(run)
    assert info.kind == "lora" and info.extra["rank"] == 2 and info.config.train.epochs == 3
    assert info.state["step"] == 3  # 12 windows = one batch per epoch
    prior_sd, _ = checkpoint.load_state(prior_run)
    sd = m.state_dict()
    for k, v in prior_sd.items():
        key = k if k in sd else k.replace(".weight", ".base.weight").replace(".bias", ".base.bias")
        assert torch.equal(sd[key], v), k
    assert any(float(v.abs().max()) > 0 for k, v in sd.items() if k.endswith("lora_b"))

    cfg = lora_config(build_config(preset_name="tiny", overrides=[*TINY, "lora.epochs=1", "lora.rank=1"]),
                      prior=prior_run)
    res = train_lora_speakers(cfg, corpus, prior=prior_run, speakers=["t0", "t2"], out=tmp_path / "many")
    assert set(res) == {"t0", "t2"}
    assert checkpoint.read_info(tmp_path / "many" / "t2").extra["speaker"] == "t2"


def test_refine_on_one_capture_domain_keeps_only_its_clips(corpus, prior_run, encoder_run):
    cfg = refine_config(build_config(preset_name="tiny", overrides=TINY), prior=prior_run, encoder=encoder_run,
                        epochs=1)
    every = refine_recipe(cfg, corpus, prior=prior_run, encoder=encoder_run)
    mocap = refine_recipe(cfg, corpus, prior=prior_run, encoder=encoder_run, domain="mocap")
    domain_of = {c.id: c.domain for c in mocap.dataset.base.corpus.clips()}
    # (the fixture's video clips are too short for a reference segment: their windows are dropped later)
    assert {domain_of[c] for c, _ in every.dataset.base.window_index()} == {"mocap", "video"}
    assert {domain_of[c] for c, _ in mocap.dataset.base.window_index()} == {"mocap"}
    assert mocap.dataset.base.window_index() == [w for w in every.dataset.base.window_index()
                                                 if domain_of[w[0]] == "mocap"]
    refs = {mocap.dataset[i]["ref_clip"] for i in range(len(mocap.dataset))}
    assert {domain_of[c] for c in refs} == {"mocap"}  # the references too
    assert mocap.extra["domain"] == "mocap" and every.extra["domain"] is None
    with pytest.raises(UserError, match="no 34-frame windows in split 'prior', 'encoder' of domain 'quest'"):
        refine_recipe(cfg, corpus, prior=prior_run, encoder=encoder_run, domain="quest")
