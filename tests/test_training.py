"""The shared training loop: data order, exact resume after a SIGKILL, the prior recipe, `cospeech train`."""

import dataclasses
import json
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

import cospeech.cli
from cospeech import checkpoint
from cospeech.config import build_config
from cospeech.data import CorpusWriter
from cospeech.errors import UserError
from cospeech.training import EpochBatchSampler, read_scalars, train
from cospeech.diffusion import schedule_of
from cospeech.training.recipes.prior import prior_loss, prior_recipe

TINY = ["denoiser.width=32", "denoiser.depth=1", "denoiser.heads=2", "denoiser.ff_mult=2",
        "audio.channels=8", "audio.out_dim=8", "train.batch_size=8"]


def smooth_clip(T, seed):
    """A smooth random unit-dirvec motion (T, 126) near the mean pose, and matching 16 kHz audio."""
    from scipy.ndimage import gaussian_filter1d
    from cospeech import skeleton
    rng = np.random.default_rng(seed)
    noise = gaussian_filter1d(rng.normal(0, 1, (T + 40, 126)), 4.0, axis=0)[20:20 + T]
    dirvec = skeleton.normalize_vectors(skeleton.MEAN_DIR_VEC[None] + 0.3 * noise / noise.std())
    n = round(T / 15 * 16000)
    audio = 0.2 * np.sin(np.arange(n) * 2 * np.pi * (120 + 40 * seed) / 16000) * rng.uniform(0.2, 1, n)
    return dirvec.astype(np.float32), audio.astype(np.float32)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    """4 prior clips of 120 frames (36 windows) and one test clip."""
    path = tmp_path_factory.mktemp("train") / "corpus"
    with CorpusWriter(path) as w:
        for k in range(5):
            dirvec, audio = smooth_clip(120, k)
            w.add(speaker=f"spk{k % 2}", domain="mocap", split="prior" if k < 4 else "test",
                  dirvec=dirvec, audio=audio)
    return path


def tiny_cfg(*more):
    return build_config(preset_name="tiny", overrides=[*TINY, *more])


# ----------------------------------------------------------------------------- data order

def test_sampler_is_deterministic_sharded_and_resumable():
    s = EpochBatchSampler(23, batch_size=4, seed=7)
    s.set_epoch(0)
    e0 = list(s)
    assert len(e0) == s.batches_per_epoch == 6 and sorted(sum(e0, [])) == list(range(23))
    s.set_epoch(1)
    assert list(s) != e0
    s.set_epoch(0, start_batch=4)
    assert list(s) == e0[4:] and len(s) == 2
    shards = [EpochBatchSampler(23, batch_size=3, seed=7, rank=r, world_size=2) for r in range(2)]
    for sh in shards:
        sh.set_epoch(3)
    got = [sum(list(sh), []) for sh in shards]
    assert len(got[0]) == len(got[1]) == 12 and set(got[0] + got[1]) == set(range(23))
    assert EpochBatchSampler(23, batch_size=4, seed=7, drop_last=True).batches_per_epoch == 5


# ----------------------------------------------------------------------------- exact resume

KILL_SCRIPT = textwrap.dedent("""
    import os, signal, sys
    import torch
    torch.set_num_threads(1)  # the same reduction order as the reference run
    from cospeech.config import build_config
    from cospeech.training import train
    from cospeech.training.recipes.prior import prior_recipe
    corpus, run, kill_at, *overrides = sys.argv[1:]
    cfg = build_config(preset_name="tiny", overrides=overrides)
    def on_step(info):
        if info.step == int(kill_at):
            os.kill(os.getpid(), signal.SIGKILL)   # no cleanup, no atexit: a real kill
    train(prior_recipe(cfg, corpus), cfg=cfg, run_dir=run, device="cpu", progress=False,
          checkpoint_every=3, log_every=1, on_step=on_step)
""")




def test_killed_and_resumed_run_is_bit_identical(corpus, tmp_path, one_thread):
    # 36 windows / batch 8 = 5 batches per epoch; 2 epochs = 10 steps.  Checkpoints at
    # 3, 5 (epoch end), 6, 9, 10; the kill at step 8 loses steps 7-8 (mid-epoch 2).
    over = [*TINY, "train.epochs=2", "train.ema=0.9"]  # dropout stays on (0.1): global RNG matters
    cfg = build_config(preset_name="tiny", overrides=over)
    ref = train(prior_recipe(cfg, corpus), cfg=cfg, run_dir=tmp_path / "ref", device="cpu", progress=False,
                checkpoint_every=3, log_every=1)
    assert ref.steps == 10 and ref.epochs_done == 2

    script = tmp_path / "kill.py"
    script.write_text(KILL_SCRIPT)
    proc = subprocess.run([sys.executable, str(script), str(corpus), str(tmp_path / "run"), "8", *over],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    state = torch.load(tmp_path / "run" / "state.pt", weights_only=True)
    assert (state["step"], state["epoch"], state["batch"]) == (6, 1, 1)
    assert len(read_scalars(tmp_path / "run")) == 8  # steps 7, 8 were logged but are lost

    with pytest.raises(UserError, match="already holds a run"):
        train(prior_recipe(cfg, corpus), cfg=cfg, run_dir=tmp_path / "run", device="cpu", progress=False)
    other = build_config(preset_name="tiny", overrides=[*over, "train.lr=1e-3"])
    with pytest.raises(UserError, match="train.lr"):
        train(prior_recipe(other, corpus), cfg=other, run_dir=tmp_path / "run", resume=True, progress=False)

    res = train(prior_recipe(cfg, corpus), cfg=cfg, run_dir=tmp_path / "run", resume=True, device="cpu",
                progress=False, checkpoint_every=3, log_every=1)
    assert res.steps == 10 and res.steps_this_call == 4
    a = torch.load(tmp_path / "ref" / "state.pt", weights_only=True)
    b = torch.load(tmp_path / "run" / "state.pt", weights_only=True)
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    for k in a["ema"]["shadow"]:
        assert torch.equal(a["ema"]["shadow"][k], b["ema"]["shadow"][k]), k
    for pid, st in a["optimizer"]["state"].items():
        assert all(torch.equal(v, b["optimizer"]["state"][pid][n]) for n, v in st.items())
    assert torch.equal(a["rng"][0]["loss"], b["rng"][0]["loss"])
    assert (checkpoint.read_info(tmp_path / "ref").fingerprint
            == checkpoint.read_info(tmp_path / "run").fingerprint)
    la, lb = read_scalars(tmp_path / "ref"), read_scalars(tmp_path / "run")
    assert [r["step"] for r in lb] == list(range(1, 11))
    assert [r["loss"] for r in la] == [r["loss"] for r in lb]
    # resuming a finished run does nothing
    again = train(prior_recipe(cfg, corpus), cfg=cfg, run_dir=tmp_path / "run", resume=True, progress=False)
    assert again.steps_this_call == 0 and again.steps == 10


# ----------------------------------------------------------------------------- prior recipe

def _eval_loss(model, ds, cfg):
    """Loss of ``model`` (eval mode) on every window of ``ds`` with fixed t, noise and drops."""
    from torch.utils.data import default_collate
    batch = default_collate([ds[i] for i in range(len(ds))])
    loss_fn = prior_loss(schedule_of(cfg), null_context_prob=cfg.diffusion.null_context_prob)
    model.eval()
    with torch.no_grad():
        return float(loss_fn(model, batch, torch.Generator().manual_seed(123))[0])


def test_prior_recipe_reduces_loss_and_writes_a_prior(corpus, tmp_path):
    cfg = tiny_cfg("train.epochs=5", "train.lr=3e-3")
    recipe = prior_recipe(cfg, corpus)
    assert len(recipe.dataset) == 36 and recipe.kind == "prior"
    before = _eval_loss(recipe.model, recipe.dataset, cfg)
    res = train(recipe, cfg=cfg, run_dir=tmp_path / "run", device="cpu", progress=False, log_every=5)
    assert res.steps == 25 and res.windows_per_s > 0
    model, info = checkpoint.load(tmp_path / "run")
    after = _eval_loss(model, recipe.dataset, cfg)
    assert after < 0.8 * before, (before, after)
    assert info.kind == "prior" and info.config == cfg and info.state["step"] == 25
    assert info.extra["split"] == "prior" and info.extra["weights"] == "raw"
    logged = read_scalars(tmp_path / "run")
    assert [r["step"] for r in logged] == [5, 10, 15, 20, 25]
    assert {"loss", "grad_norm", "null_frac", "lr", "epoch", "time"} <= set(logged[0])
    run_cfg = json.loads((tmp_path / "run" / "config.json").read_text())
    assert run_cfg["recipe"] == "prior" and run_cfg["config"]["denoiser"]["width"] == 32


def test_frozen_parameters_stay_bit_identical(corpus, tmp_path):
    cfg = tiny_cfg("train.epochs=1")
    recipe = prior_recipe(cfg, corpus)
    frozen = {k: v.clone() for k, v in recipe.model.state_dict().items() if not k.startswith("out_proj")}
    r = dataclasses.replace(recipe, trainable=["out_proj.weight", "out_proj.bias"])
    train(r, cfg=cfg, run_dir=tmp_path / "run", device="cpu", progress=False)
    sd = recipe.model.state_dict()
    assert all(torch.equal(v, sd[k]) for k, v in frozen.items())
    assert not torch.equal(sd["out_proj.bias"], torch.zeros_like(sd["out_proj.bias"]))


def test_prior_recipe_errors(corpus, tmp_path):
    with pytest.raises(UserError, match="no 34-frame windows in split 'nope'"):
        prior_recipe(tiny_cfg(), corpus, split="nope")
    with pytest.raises(UserError, match="unknown device"):
        train(prior_recipe(tiny_cfg(), corpus), cfg=tiny_cfg(), run_dir=tmp_path / "r", device="tpu")
    if not torch.cuda.is_available():
        with pytest.raises(UserError, match="no CUDA device"):
            train(prior_recipe(tiny_cfg(), corpus), cfg=tiny_cfg(), run_dir=tmp_path / "r", device="cuda")


# ----------------------------------------------------------------------------- CLI

def test_cli_train_prior(corpus, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(cospeech.cli, "COMMANDS", ("train",))
    sets = sum((["--set", s] for s in TINY), [])
    run = tmp_path / "run"
    rc = cospeech.cli.main(["train", "prior", "--data", str(corpus), "--out", str(run), "--preset", "tiny",
                            *sets, "--epochs", "1", "--device", "cpu", "--quiet"])
    assert rc == 0
    model, info = checkpoint.load(run)
    assert info.kind == "prior" and info.config.train.epochs == 1 and info.state["step"] == 5
    assert capsys.readouterr().err == ""
    rc = cospeech.cli.main(["train", "prior", "--data", str(corpus), "--out", str(run), *sets, "--epochs", "2",
                            "--resume", "--device", "cpu"])
    assert rc == 0 and checkpoint.read_info(run).state["step"] == 10
    assert "trained prior: 10 steps (5 now" in capsys.readouterr().err
    assert cospeech.cli.main(["train", "prior", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "r2"),
                              "--quiet"]) == 2
    assert "no such corpus directory" in capsys.readouterr().err
    assert cospeech.cli.main(["train", "prior", "--data", str(corpus), "--out", str(run), *sets,
                              "--quiet"]) == 2  # existing run without --resume
    assert "already holds a run" in capsys.readouterr().err


def test_train_is_a_registered_command():
    assert "train" in cospeech.cli.COMMANDS


# ----------------------------------------------------------------------------- the loop, recipe-agnostic

class _Toy(torch.utils.data.Dataset):
    def __len__(self):
        return 10

    def __getitem__(self, i):
        return {"x": torch.full((3,), float(i)), "y": torch.tensor(float(i % 3))}


@pytest.fixture
def toy_kind(monkeypatch):
    monkeypatch.setitem(checkpoint.BUILDERS, "toy", lambda cfg, extra: torch.nn.Linear(3, 1))
    return "toy"


def _toy_recipe(loss_scale=1.0):
    from cospeech.training import Recipe
    torch.manual_seed(0)

    def loss_fn(model, batch, gen):
        jitter = 1 + 0.01 * torch.randn(batch["x"].shape[0], generator=gen)
        return loss_scale * ((model(batch["x"]).squeeze(1) - batch["y"]) ** 2 * jitter).mean(), {}

    return Recipe(name="toy", kind="toy", model=torch.nn.Linear(3, 1), loss_fn=loss_fn, dataset=_Toy())


def test_loop_saves_ema_weights(toy_kind, tmp_path):
    cfg = build_config(preset_name="tiny", overrides=["train.batch_size=4", "train.epochs=2", "train.ema=0.5"])
    recipe = _toy_recipe()
    res = train(recipe, cfg=cfg, run_dir=tmp_path / "run", progress=False, device="cpu")
    assert res.steps == 6  # ceil(10 / 4) = 3 batches per epoch, last one of 2 items
    model, info = checkpoint.load(tmp_path / "run")
    assert info.extra["weights"] == "ema" and info.kind == "toy"
    state = torch.load(tmp_path / "run" / "state.pt", weights_only=True)
    assert torch.equal(model.weight, state["ema"]["shadow"]["weight"])
    assert not torch.equal(model.weight, recipe.model.weight)  # raw weights differ from their average


def test_an_ema_run_keeps_raw_snapshots_beside_its_averaged_ones(toy_kind, tmp_path):
    from cospeech.benchmark.curves import snapshots

    cfg = build_config(preset_name="tiny", overrides=["train.batch_size=4", "train.epochs=2", "train.ema=0.5"])
    recipe = _toy_recipe()
    train(recipe, cfg=cfg, run_dir=tmp_path / "run", progress=False, device="cpu", snapshot_every=3)
    state = torch.load(tmp_path / "run" / "state.pt", weights_only=True)
    (s_ema, ema6), = [(s, p) for s, p in snapshots(tmp_path / "run") if s == 6 and "snapshots" in str(p)]
    raw = snapshots(tmp_path / "run", "raw")
    assert [s for s, _ in raw] == [3, 6]
    raw6, info = checkpoint.load(raw[-1][1])
    assert info.extra["weights"] == "raw" and info.state["step"] == 6
    assert torch.equal(raw6.weight, state["model"]["weight"])  # the raw weights of step 6, not their average
    avg6, info = checkpoint.load(ema6)
    assert info.extra["weights"] == "ema" and torch.equal(avg6.weight, state["ema"]["shadow"]["weight"])
    assert not torch.equal(raw6.weight, avg6.weight)
    # a run without EMA has no raw copies (its snapshots are raw); a bad name is a one-line error
    cfg = build_config(preset_name="tiny", overrides=["train.batch_size=4", "train.epochs=1"])
    train(_toy_recipe(), cfg=cfg, run_dir=tmp_path / "plain", progress=False, device="cpu", snapshot_every=3)
    assert not (tmp_path / "plain" / "snapshots" / "raw").exists()
    with pytest.raises(UserError, match="no raw snapshots"):
        snapshots(tmp_path / "plain", "raw")
    with pytest.raises(UserError, match="'run' or 'raw'"):
        snapshots(tmp_path / "run", "ema")


def test_loop_stops_on_non_finite_loss(toy_kind, tmp_path):
    cfg = build_config(preset_name="tiny", overrides=["train.batch_size=4", "train.epochs=1"])
    with pytest.raises(FloatingPointError, match="non-finite"):
        train(_toy_recipe(float("nan")), cfg=cfg, run_dir=tmp_path / "run", progress=False, device="cpu")
    assert not (tmp_path / "run" / "state.pt").exists()


def test_lr_factor_is_constant_then_falls_linearly():
    from cospeech.training.loop import lr_factor
    assert [lr_factor(s, 10, 0) for s in range(10)] == [1.0] * 10
    assert [lr_factor(s, 10, 4) for s in range(10)] == [1, 1, 1, 1, 1, 1, 1.0, 0.75, 0.5, 0.25]
    assert lr_factor(0, 3, 5) == 3 / 5  # a cooldown longer than the run starts below 1


def test_a_cooldown_run_logs_its_rates_and_a_constant_run_branches_into_it_exactly(toy_kind, tmp_path):
    common = ["train.batch_size=4", "train.epochs=4"]  # 3 batches per epoch: 12 steps
    cd = build_config(preset_name="tiny", overrides=[*common, "train.cooldown_steps=4"])
    train(_toy_recipe(), cfg=cd, run_dir=tmp_path / "cd", progress=False, device="cpu", log_every=1)
    lrs = [r["lr"] for r in read_scalars(tmp_path / "cd")]
    assert lrs == pytest.approx([5e-4] * 9 + [5e-4 * f for f in (0.75, 0.5, 0.25)])
    # a constant-rate run stopped at step 6, resumed with the cooldown: the same weights as the cooldown run
    const = build_config(preset_name="tiny", overrides=common)
    train(_toy_recipe(), cfg=const, run_dir=tmp_path / "br", progress=False, device="cpu", max_steps=6)
    train(_toy_recipe(), cfg=cd, run_dir=tmp_path / "br", resume=True, progress=False, device="cpu")
    a, _ = checkpoint.load(tmp_path / "cd")
    b, _ = checkpoint.load(tmp_path / "br")
    assert torch.equal(a.weight, b.weight) and torch.equal(a.bias, b.bias)
    plain, _ = checkpoint.load(_constant_run(tmp_path, common))
    assert not torch.equal(plain.weight, a.weight)  # the cooldown changed the last steps


def _constant_run(tmp_path, common):
    cfg = build_config(preset_name="tiny", overrides=common)
    train(_toy_recipe(), cfg=cfg, run_dir=tmp_path / "const", progress=False, device="cpu")
    return tmp_path / "const"


def test_a_cooldown_cannot_be_changed_inside_it_or_after_it_started(toy_kind, tmp_path):
    common = ["train.batch_size=4", "train.epochs=4"]
    const = build_config(preset_name="tiny", overrides=common)
    train(_toy_recipe(), cfg=const, run_dir=tmp_path / "late", progress=False, device="cpu", max_steps=10)
    cd = build_config(preset_name="tiny", overrides=[*common, "train.cooldown_steps=4"])
    with pytest.raises(UserError, match="at step 10, after the start of a 4-step cooldown ending at step 12"):
        train(_toy_recipe(), cfg=cd, run_dir=tmp_path / "late", resume=True, progress=False, device="cpu")
    train(_toy_recipe(), cfg=cd, run_dir=tmp_path / "cd", progress=False, device="cpu", max_steps=10)
    other = build_config(preset_name="tiny", overrides=[*common, "train.cooldown_steps=2"])
    with pytest.raises(UserError, match="cools down over its last 4 steps"):
        train(_toy_recipe(), cfg=other, run_dir=tmp_path / "cd", resume=True, progress=False, device="cpu")
    # a run inside its cooldown keeps its length (a longer one would raise the rate again), and finishes it
    with pytest.raises(UserError, match="inside the run's 4-step cooldown to step 10; cannot resume it as a run of 11"):
        train(_toy_recipe(), cfg=cd, run_dir=tmp_path / "cd", resume=True, progress=False, device="cpu", max_steps=11)

    def stop(s):
        if s.step == 9:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(_toy_recipe(), cfg=cd, run_dir=tmp_path / "mid", progress=False, device="cpu", checkpoint_every=1,
              on_step=stop)
    res = train(_toy_recipe(), cfg=cd, run_dir=tmp_path / "mid", resume=True, progress=False, device="cpu")
    assert res.steps == 12 and res.steps_this_call == 3
    with pytest.raises(UserError, match="train.cooldown_steps must be an integer >= 0"):
        build_config(preset_name="tiny", overrides=["train.cooldown_steps=-1"])


def test_a_prior_run_resumes_whatever_the_distill_section_says(corpus, tmp_path):
    # the prior does not read ``distill``: a run saved under older distillation defaults still resumes
    # (the shipped prior's run had match_steps 0 before the match stage became the default); its own keys do not
    cfg = tiny_cfg("train.epochs=2")
    train(prior_recipe(cfg, corpus), cfg=cfg, run_dir=tmp_path / "run", device="cpu", progress=False, max_steps=3)
    state = torch.load(tmp_path / "run" / "state.pt", weights_only=True)
    state["config"]["distill"]["match_steps"] = 123
    torch.save(state, tmp_path / "run" / "state.pt")
    res = train(prior_recipe(cfg, corpus), cfg=cfg, run_dir=tmp_path / "run", resume=True, device="cpu",
                progress=False, max_steps=4)
    assert res.steps == 4
    state["config"]["train"]["lr"] = 1.0
    torch.save(state, tmp_path / "run" / "state.pt")
    with pytest.raises(UserError, match=r"cannot resume with a different config \(train.lr differ\)"):
        train(prior_recipe(cfg, corpus), cfg=cfg, run_dir=tmp_path / "run", resume=True, device="cpu",
              progress=False, max_steps=5)
