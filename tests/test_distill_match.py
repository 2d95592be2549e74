"""The distributional stage of a distillation (issue #20): the energy score, the teacher's DDPM-500
pool, the differentiable chain, and the stage inside ``train distill`` (resume, frozen teacher)."""

import math

import pytest
import torch
from safetensors.torch import load_file

from cospeech import checkpoint
from cospeech.config import DistillConfig, build_config
from cospeech.diffusion import (as_eps_model, composite_guidance, ddpm_sample, distilled_chain, distilled_sample,
                                linear_schedule)
from cospeech.errors import UserError
from cospeech.models import PersonalizedDenoiser
from cospeech.models.denoiser import parameterization_of
from cospeech.skeleton import ARM_COLUMNS
from cospeech.training.recipes.distill_match import (arm_speed, build_pool, energy_score, match_features, match_recipe,
                                                     posture_score, speed_score, style_score, teacher_ddpm)
from cospeech.training.runs import RunOptions, distill_stages, train_distill
from test_distill import QUICK, env  # noqa: F401  (the module's teacher and corpus)

pytestmark = pytest.mark.usefixtures("one_thread")
#: the stage's first form: the proper score on the teacher's pool windows (the defaults are the shipped recipe's)
MATCH = [*QUICK, "distill.match_steps=3", "distill.match_pool=6", "distill.match_batch=3", "distill.match_samples=2",
         "distill.match_rollout=false", "distill.match_repel=1", "distill.match_speed=0"]


def test_energy_score_golden_value():
    y = torch.tensor([[[0.0, 0.0], [3.0, 4.0]]])  # m = 2 samples in 2-D
    z = torch.tensor([[0.0, 4.0]])
    # (1/m) Σ ‖y_j − z‖ = (4 + 3) / 2; the spread term: 1/(2·2·1) · (5 + 5)
    assert math.isclose(float(energy_score(y, z)), 3.5 - 2.5, abs_tol=1e-6)
    with pytest.raises(ValueError, match="m >= 2"):
        energy_score(y[:, :1], z)


def test_energy_score_prefers_the_target_spread_over_a_shrunk_or_widened_one():
    """Proper: samples of the target law score best; shrunk ones (what a few-step ODE gives) score
    worse.  Without the spread term the shrunk law would win."""
    g = torch.Generator().manual_seed(0)
    z = torch.randn(4000, 8, generator=g)
    score = {}
    for scale in (0.5, 1.0, 1.5):
        y = scale * torch.randn(4000, 4, 8, generator=g)
        score[scale] = float(energy_score(y, z))
        score[f"attract {scale}"] = float((y - z[:, None]).norm(dim=-1).mean())
    assert score[1.0] < score[0.5] - 0.05 and score[1.0] < score[1.5] - 0.05, score
    assert score["attract 0.5"] < score["attract 1.0"]  # the distance term alone favours shrinking


def test_a_smaller_spread_weight_moves_the_best_scale_to_its_1d_value():
    """ρ < 1 (distill.match_repel): for a 1-D Gaussian of s.d. 1 the minimising s.d. is ρ/√(2 − ρ²):
    0.79 at ρ = 0.88, where the proper score (ρ = 1) is minimised at 1."""
    g = torch.Generator().manual_seed(0)
    z = torch.randn(200000, 1, generator=g)
    u = torch.randn(200000, 8, 1, generator=g)
    scales = torch.linspace(0.5, 1.3, 17)
    best = {rho: float(scales[int(torch.stack([energy_score(s * u, z, rho) for s in scales]).argmin())])
            for rho in (1.0, 0.88)}
    assert best[1.0] == pytest.approx(1.0, abs=0.051) and best[0.88] == pytest.approx(0.79, abs=0.051), best


def test_match_features_are_pose_and_scaled_velocity():
    x = torch.randn(2, 34, 126, generator=torch.Generator().manual_seed(1))
    w = torch.linspace(0.5, 2.0, 126)
    f = match_features(x, w, 3.0, "window")
    assert f.shape == (2, 1, 34 * 126 + 33 * 126)
    xw = x * w.sqrt()
    torch.testing.assert_close(f[:, 0, :34 * 126], xw.flatten(1))
    torch.testing.assert_close(f[:, 0, 34 * 126:], (3.0 * (xw[:, 1:] - xw[:, :-1])).flatten(1))
    bones = match_features(x, w, 3.0, "bones")
    assert bones.shape == (2, 42, 34 * 3 + 33 * 3)
    k = 7  # bone 7 is columns 21..23
    torch.testing.assert_close(bones[:, k, :102], xw[:, :, 21:24].flatten(1))
    torch.testing.assert_close(bones[:, k, 102:], (3.0 * (xw[:, 1:, 21:24] - xw[:, :-1, 21:24])).flatten(1))
    # the same numbers, regrouped
    torch.testing.assert_close(bones.pow(2).sum(), f.pow(2).sum())
    with pytest.raises(ValueError, match="unknown match space"):
        match_features(x, w, 3.0, "frames")


def _ramps(speeds: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """Windows (B, 34, 126) whose first arm column moves at ``speeds`` per frame; the non-arm columns move
    at random (the arm speed must ignore them)."""
    x = torch.randn(len(speeds), 34, 126, generator=generator).cumsum(dim=1)
    arm = torch.as_tensor(ARM_COLUMNS)
    x[:, :, arm] = 0.0
    x[:, :, arm[0]] = speeds[:, None] * torch.arange(34.0)
    return x


def test_arm_speed_is_the_per_frame_arm_speed_only():
    g = torch.Generator().manual_seed(3)
    v = torch.tensor([0.1, 0.7])
    s = arm_speed(_ramps(v, g))
    assert s.shape == (2, 33)
    torch.testing.assert_close(s, v[:, None].expand(2, 33), atol=1e-4, rtol=0)


def test_the_speed_score_prefers_a_student_whose_speed_follows_the_condition():
    """distill.match_speed: the targets move fast in half the windows (loud speech) and slowly in the other
    half.  A student that moves at the pooled mix whatever the window scores worse than one that follows
    each window's speed, though both have the same speeds over all windows (what the bone score sees
    of speed, pooled, cannot tell them apart)."""
    g = torch.Generator().manual_seed(0)
    b, m = 64, 4
    fast = (torch.arange(b) % 2).float()
    speed = 0.05 + 0.3 * fast
    z = _ramps(speed, g)
    follows = _ramps(speed.repeat_interleave(m) * (1 + 0.1 * torch.randn(b * m, generator=g)), g)
    mixed = _ramps((0.05 + 0.3 * (torch.rand(b * m, generator=g) < 0.5).float()), g)
    s_follow, s_mixed = speed_score(follows, z, b, m, 1.0), speed_score(mixed, z, b, m, 1.0)
    assert float(s_follow) < 0.5 * float(s_mixed), (float(s_follow), float(s_mixed))
    # unit-free: the same windows scaled by 10 score the same
    torch.testing.assert_close(speed_score(10 * follows, 10 * z, b, m, 1.0), s_follow, rtol=1e-4, atol=1e-5)


class _MeanPoseEncoder(torch.nn.Module):
    """A stand-in E_φ: μ = a window's mean pose (the posture is a person's most visible trait)."""

    def encode(self, x):
        from types import SimpleNamespace
        return SimpleNamespace(mu=x.mean(dim=1))


def test_the_style_score_prefers_streams_of_the_targets_own_people():
    """distill.match_style: each target stream belongs to one of B people (a posture offset).  Student streams
    of the right people score better than the same streams dealt to the wrong people, and the score is a
    function of the mean over the stream's windows (the enrollment's style), so it has a gradient."""
    g = torch.Generator().manual_seed(0)
    b, m, k = 16, 4, 3
    people = 0.5 * torch.randn(b, 126, generator=g)
    zs = [people[:, None] + 0.3 * torch.randn(b, 34, 126, generator=g) for _ in range(k)]
    right = [people.repeat_interleave(m, 0)[:, None] + 0.3 * torch.randn(b * m, 34, 126, generator=g)
             for _ in range(k)]
    wrong = [y.reshape(b, m, 34, 126).roll(1, dims=0).reshape(b * m, 34, 126) for y in right]
    enc = _MeanPoseEncoder()
    s_right, s_wrong = style_score(enc, right, zs, b, m, 1.0), style_score(enc, wrong, zs, b, m, 1.0)
    assert float(s_right) < 0.7 * float(s_wrong), (float(s_right), float(s_wrong))
    y = right[0].clone().requires_grad_(True)
    style_score(enc, [y, *right[1:]], zs, b, m, 1.0).backward()
    assert float(y.grad.abs().sum()) > 0


def test_the_posture_score_prefers_streams_with_the_targets_own_postures():
    """distill.match_posture: a stream's mean ARM pose over its windows.  Streams with each target's arm
    posture score better than the same streams dealt to the wrong targets; non-arm columns do not count."""
    g = torch.Generator().manual_seed(1)
    b, m, k = 16, 4, 2
    arm = torch.as_tensor(ARM_COLUMNS)
    pose = torch.zeros(b, 126)
    pose[:, arm] = torch.randn(b, len(arm), generator=g)
    zs = [pose[:, None] + 0.3 * torch.randn(b, 34, 126, generator=g) for _ in range(k)]
    right = [pose.repeat_interleave(m, 0)[:, None] + 0.3 * torch.randn(b * m, 34, 126, generator=g) for _ in range(k)]
    wrong = [y.reshape(b, m, 34, 126).roll(1, dims=0).reshape(b * m, 34, 126) for y in right]
    s_right, s_wrong = posture_score(right, zs, b, m, 1.0), posture_score(wrong, zs, b, m, 1.0)
    assert float(s_right) < 0.5 * float(s_wrong), (float(s_right), float(s_wrong))
    other = torch.ones(126)
    other[arm] = 0.0  # moving every non-arm column changes nothing
    torch.testing.assert_close(posture_score([y + 5 * other for y in right], zs, b, m, 1.0), s_right)


def test_the_chain_is_the_distilled_sampler_and_carries_gradients():
    sched = linear_schedule()
    a = torch.tensor(0.3, requires_grad=True)

    def model_fn(x, t):
        return a * x + 0.01 * t.double().reshape(-1, 1, 1).to(x)

    x_T = torch.randn(2, 34, 126, generator=torch.Generator().manual_seed(0))
    y = distilled_chain(model_fn, sched, x_T, steps=4)
    with torch.no_grad():
        ref = distilled_sample(model_fn, sched, x_T, steps=4)
    assert torch.equal(y.detach(), ref)
    y.pow(2).mean().backward()
    assert a.grad is not None and float(a.grad.abs()) > 0


def _teacher(env):
    model, info = checkpoint.load(env / "teacher")
    return model, info


def test_teacher_ddpm_is_ddpm500_of_the_composite(env):  # noqa: F811
    model, info = _teacher(env)
    cfg, teacher = info.config, model.denoiser
    sched = linear_schedule()
    param = parameterization_of(cfg)
    g = torch.Generator().manual_seed(3)
    audio, seed = 0.1 * torch.randn(2, 36267, generator=g), 0.1 * torch.randn(2, 4, 126, generator=g)
    s = torch.randn(2, teacher.adapter.style_dim, generator=g)
    ga, gs, null = torch.tensor([2.0, 3.0]), torch.tensor([4.0, 1.0]), torch.tensor([False, True])
    got = teacher_ddpm(teacher, sched, param, audio=audio, seed=seed, style=s, null=null, g_a=ga, g_s=gs,
                       generator=torch.Generator().manual_seed(7))
    # the same sample from the generation path's pieces: branch_fn, composite_guidance, ddpm_sample
    drop = torch.tensor([True] * 4 + [False, True])
    mod = teacher.style_modulation(torch.cat([s] * 3), 6, drop_style=drop)
    fn = as_eps_model(composite_guidance(PersonalizedDenoiser.branch_fn(
        teacher.prior, audio_feat=teacher.encode_audio(audio), seed=seed, style_mod=mod), ga, gs), sched, param)
    g2 = torch.Generator().manual_seed(7)
    x_T = torch.randn((2, 34, 126), generator=g2)
    with torch.no_grad():
        want = ddpm_sample(fn, sched, x_T, generator=g2)
    torch.testing.assert_close(got, want)


def test_the_pool_streams_like_generation_and_is_deterministic(env):  # noqa: F811
    from cospeech.training.recipes.distill import teacher_dataset
    model, info = _teacher(env)
    cfg = build_config(preset_name="tiny", overrides=[*MATCH, "distill.match_chain=2"])
    ds = teacher_dataset(cfg, None, info)
    kw = dict(g_a=3.0, g_s=2.0, schedule=linear_schedule(), param=parameterization_of(cfg), size=5, chunk=2)
    seen = []
    a = build_pool(model, ds, cfg.distill, seed=0, progress=lambda d, n: seen.append((d, n)), **kw)
    b = build_pool(model, ds, cfg.distill, seed=0, **kw)
    c = build_pool(model, ds, cfg.distill, seed=1, **kw)
    assert seen == [(2, 6), (4, 6), (5, 6), (6, 6)]  # 3 chains of 2 windows, 2 chains per call
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert not torch.equal(a["target"], c["target"])
    assert a["target"].shape == (5, 34, 126) and a["seed"].shape == (5, 4, 126)
    assert a["style"].shape == (5, model.denoiser.adapter.style_dim) and torch.isfinite(a["target"]).all()
    wi = ds.window_index()
    for c0 in (0, 2):  # chains: (entries 0, 1), (2, 3), (4, -)
        assert torch.equal(a["seed"][c0], torch.zeros(4, 126))  # window 0 from the mean pose
        assert torch.equal(a["seed"][c0 + 1], a["target"][c0][30:])  # window 1 from the teacher's last frames
        (clip0, t0), (clip1, t1) = wi[int(a["index"][c0])], wi[int(a["index"][c0 + 1])]
        assert clip0 == clip1 and (t0, t1) == (0, 30)
        for key in ("style", "g_a", "g_s", "null"):
            assert torch.equal(a[key][c0], a[key][c0 + 1]), key
    # the pool's seed replaces the real one in the training item
    from cospeech.training.recipes.distill_match import PoolDataset
    item = PoolDataset(ds, a)[1]
    assert torch.equal(item["seed"], a["seed"][1]) and torch.equal(item["target"], a["target"][1])


def test_match_stage_trains_resumes_and_keeps_the_teacher(env, tmp_path):  # noqa: F811
    cfg = build_config(preset_name="tiny", overrides=MATCH)
    assert [n for n, _ in distill_stages(cfg.distill)] == ["guidance", "round_2", "match_2"]
    opts = RunOptions(quiet=True, max_steps=3, checkpoint_every=2)
    before = checkpoint.read_info(env / "teacher").fingerprint
    train_distill(cfg, tmp_path / "a", model=env / "teacher", opts=opts)
    pool = tmp_path / "a" / "match_2_pool.safetensors"
    assert load_file(str(pool))["target"].shape == (6, 34, 126)
    info = checkpoint.read_info(tmp_path / "a")
    assert info.extra["stage"] == "match_2" and info.extra["steps"] == 2 and info.extra["pool"] == 6
    assert [r["stage"] for r in info.extra["stages"]] == ["guidance", "round_2", "match_2"]
    assert checkpoint.read_info(tmp_path / "a" / "round_2").fingerprint != info.fingerprint  # it trained

    # killed inside the match stage, resumed: the same weights, and the pool is read back, not redrawn
    def kill(stage, step):
        if stage == "match_2" and step.step == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_distill(cfg, tmp_path / "b", model=env / "teacher", opts=opts, on_step=kill)
    stamp = (tmp_path / "b" / "match_2_pool.safetensors").stat().st_mtime_ns
    train_distill(cfg, tmp_path / "b", model=env / "teacher", opts=RunOptions(**{**opts.__dict__, "resume": True}))
    assert (tmp_path / "b" / "match_2_pool.safetensors").stat().st_mtime_ns == stamp
    assert checkpoint.read_info(tmp_path / "b").fingerprint == info.fingerprint
    assert checkpoint.read_info(env / "teacher").fingerprint == before

    # a finished distillation takes the match stage on resume (the earlier stages ignore its settings)
    train_distill(build_config(preset_name="tiny", overrides=QUICK), tmp_path / "c", model=env / "teacher", opts=opts)
    train_distill(cfg, tmp_path / "c", model=env / "teacher", opts=RunOptions(**{**opts.__dict__, "resume": True}))
    assert checkpoint.read_info(tmp_path / "c").fingerprint == info.fingerprint
    with pytest.raises(UserError, match="cannot resume with a different config"):  # but the match stage does not
        other = build_config(preset_name="tiny", overrides=[*MATCH, "distill.match_velocity=0.5"])
        train_distill(other, tmp_path / "c", model=env / "teacher",
                      opts=RunOptions(**{**opts.__dict__, "resume": True}))

    # a pool of another size is refused in one line
    bad = build_config(preset_name="tiny", overrides=[*MATCH, "distill.match_pool=4"])
    with pytest.raises(UserError, match="holds 6 targets, not distill.match_pool 4"):
        match_recipe(bad, None, teacher=env / "teacher", parent=tmp_path / "a" / "round_2", pool_path=pool)
    with pytest.raises(UserError, match="a match stage to 3 steps needs a parent for at least as many"):
        match_recipe(cfg, None, teacher=env / "teacher", parent=tmp_path / "a" / "round_2", pool_path=pool, steps=3)


def test_match_stage_teacher_stays_frozen_and_the_student_learns(env, tmp_path):  # noqa: F811
    from cospeech.training import train
    from cospeech.training.recipes.distill import guidance_recipe
    cfg = build_config(preset_name="tiny", overrides=[*MATCH, "train.lr=3e-3", "train.batch_size=3"])
    train(guidance_recipe(cfg, None, teacher=env / "teacher"), cfg=cfg, run_dir=tmp_path / "g", progress=False,
          max_steps=1)
    recipe = match_recipe(cfg, None, teacher=env / "teacher", parent=tmp_path / "g",
                          pool_path=tmp_path / "pool.safetensors")
    teacher = recipe.loss_fn.teacher
    sd = {k: v.clone() for k, v in teacher.state_dict().items()}
    batch = torch.utils.data.default_collate([recipe.dataset[i] for i in range(len(recipe.dataset))])

    def fixed_loss():
        with torch.no_grad():
            return sum(float(recipe.loss_fn(recipe.model, batch, torch.Generator().manual_seed(k))[0])
                       for k in range(4)) / 4

    before = fixed_loss()
    train(recipe, cfg=cfg, run_dir=tmp_path / "m", progress=False, max_steps=25)
    after = fixed_loss()
    assert after < before - 0.05 * abs(before), (before, after)
    for k, v in sd.items():
        assert torch.equal(teacher.state_dict()[k], v), k
    assert all(not p.requires_grad for p in teacher.parameters())


@pytest.mark.parametrize("key,value,msg", [("match_samples", 1, "match_samples must be >= 2"),
                                           ("match_pool", 0, "match_pool must be >= 1"),
                                           ("match_steps", -1, "match_steps must be >= 0"),
                                           ("match_default_share", 1.5, "match_default_share must be in"),
                                           ("match_velocity", float("nan"), "match_velocity must be"),
                                           ("match_space", "frames", "match_space must be bones or window"),
                                           ("match_chain", 0, "match_chain must be >= 1"),
                                           ("match_repel", 0.0, r"match_repel must be in \(0, 1\]"),
                                           ("match_repel", 1.2, r"match_repel must be in \(0, 1\]"),
                                           ("match_speed", -0.5, "match_speed must be a finite number >= 0"),
                                           ("match_speed", float("inf"), "match_speed must be a finite number >= 0"),
                                           ("match_style", -1.0, "match_style must be a finite number >= 0"),
                                           ("match_posture", float("nan"), "match_posture must be a finite number")])
def test_bad_match_settings_are_one_line_errors(key, value, msg):
    with pytest.raises(UserError, match=msg):
        DistillConfig(**{key: value})


def test_with_a_match_stage_any_step_count_below_the_start_is_allowed():
    dc = DistillConfig(match_steps=10, steps=3)
    assert dc.rounds() == [8, 4]  # halve to the fewest steps >= 3, then match to 3
    assert distill_stages(dc) == [("guidance", 16), ("round_8", 8), ("round_4", 4), ("match_3", 3)]
    assert distill_stages(DistillConfig(match_steps=10)) == [("guidance", 16), ("round_8", 8), ("round_4", 4),
                                                             ("match_4", 4)]
    assert DistillConfig(match_steps=10, steps=16).rounds() == []
    with pytest.raises(UserError, match="--steps 32 is more than distill.start_steps 16"):
        DistillConfig(match_steps=10).rounds(32, "--steps")
    with pytest.raises(UserError, match="not distill.start_steps 16 halved"):  # without one, the strict rule
        DistillConfig(steps=3, match_steps=0).rounds()


ROLL = [*MATCH, "distill.match_rollout=true", "distill.match_chain=2", "distill.match_batch=4"]


def test_rollout_streams_each_student_sample_on_its_own_seeds(env, tmp_path, monkeypatch):  # noqa: F811
    """With distill.match_rollout a batch is whole chains; window 0 starts from the mean pose and window 1
    of every student sample is seeded with that sample's own window 0 (frames [30:], no gradient)."""
    from cospeech.training import train
    from cospeech.training.recipes import distill_match
    from cospeech.training.recipes.distill import guidance_recipe
    from cospeech.training.recipes.distill_match import ChainPoolDataset, PoolDataset, match_batch_size
    cfg = build_config(preset_name="tiny", overrides=[*ROLL, "train.batch_size=3"])
    assert match_batch_size(cfg.distill) == 2  # 4 entries = 2 chains of 2
    train(guidance_recipe(cfg, None, teacher=env / "teacher"), cfg=cfg, run_dir=tmp_path / "g", progress=False,
          max_steps=1)
    recipe = match_recipe(cfg, None, teacher=env / "teacher", parent=tmp_path / "g",
                          pool_path=tmp_path / "pool.safetensors")
    ds = recipe.dataset
    assert isinstance(ds, ChainPoolDataset) and len(ds) == 3  # 6 entries
    entries = PoolDataset(ds.entries.base, ds.entries.pool)
    item = ds[1]
    assert item["audio"].shape[0] == 2 and item["target"].shape == (2, 34, 126)
    for j in range(2):
        assert torch.equal(item["audio"][j], torch.as_tensor(entries[2 + j]["audio"]))
        assert torch.equal(item["target"][j], entries[2 + j]["target"])
    assert torch.equal(item["seed"], torch.zeros(4, 126))
    with pytest.raises(IndexError):
        ds[3]

    outs, seeds = [], []
    real_chain = distill_match.distilled_chain
    monkeypatch.setattr(distill_match, "distilled_chain", lambda *a, **k: outs.append(real_chain(*a, **k)) or outs[-1])
    recipe.model.denoiser.register_forward_pre_hook(lambda mod, args, kw: seeds.append(kw["seed"]), with_kwargs=True)
    batch = torch.utils.data.default_collate([ds[0], ds[1]])
    loss, scalars = recipe.loss_fn(recipe.model, batch, torch.Generator().manual_seed(0))
    n = recipe.extra["steps"]
    assert len(outs) == 2 and len(seeds) == 2 * n  # 2 windows x n steps, all m·B = 4 rows at once
    assert outs[0].shape == (4, 34, 126)
    assert all(torch.equal(s, torch.zeros(4, 4, 126)) for s in seeds[:n])
    for s in seeds[n:]:
        assert torch.equal(s, outs[0][:, 30:].detach()) and not s.requires_grad
    assert not torch.equal(seeds[n][0], seeds[n][1])  # each sample its own stream
    loss.backward()
    grads = [p.grad for p in recipe.model.denoiser.parameters() if p.requires_grad and p.grad is not None]
    assert grads and sum(float(g.abs().sum()) for g in grads) > 0  # the chains are trained, seeds aside

    # each extra term (distill.match_speed / _style / _posture = w) adds w x its own score to the same loss
    # (same noises), and only its own score is reported
    with torch.no_grad():
        base, _ = recipe.loss_fn(recipe.model, batch, torch.Generator().manual_seed(5))
    for key, w, name in (("match_speed", 2.0, "speed_score"), ("match_style", 3.0, "style_score"),
                         ("match_posture", 0.5, "posture_score")):
        cfg_w = build_config(preset_name="tiny", overrides=[*ROLL, "train.batch_size=3", f"distill.{key}={w}"])
        with_w = match_recipe(cfg_w, None, teacher=env / "teacher", parent=tmp_path / "g",
                              pool_path=tmp_path / "pool.safetensors")
        with torch.no_grad():
            total, sc = with_w.loss_fn(recipe.model, batch, torch.Generator().manual_seed(5))
        assert name not in scalars and float(sc[name]) > 0, key
        assert not {"speed_score", "style_score", "posture_score"} - {name} & set(sc), key
        torch.testing.assert_close(total, base + w * sc[name], rtol=1e-5, atol=1e-6)


def test_rollout_stage_runs_inside_train_distill(env, tmp_path):  # noqa: F811
    cfg = build_config(preset_name="tiny", overrides=ROLL)
    train_distill(cfg, tmp_path / "r", model=env / "teacher", opts=RunOptions(quiet=True, max_steps=2))
    info = checkpoint.read_info(tmp_path / "r")
    assert info.extra["stage"] == "match_2" and info.config.distill.match_rollout
    assert checkpoint.read_info(tmp_path / "r" / "round_2").fingerprint != info.fingerprint


@pytest.mark.parametrize("kw", [dict(match_rollout=True, match_batch=6, match_chain=4),
                                dict(match_rollout=True, match_pool=2, match_chain=4, match_batch=8)])
def test_rollout_needs_whole_chains(kw):
    with pytest.raises(UserError, match="match_rollout trains whole chains"):
        DistillConfig(**kw)
