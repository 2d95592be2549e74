"""Guidance + step distillation (issue #20): the student, the recipes, the sampler, the run and its loading."""

import json

import numpy as np
import pytest
import torch

import cospeech.cli
from cospeech import checkpoint
from cospeech.audio import save_wav
from cospeech.config import DistillConfig, build_config
from cospeech.data import CorpusWriter
from cospeech.diffusion import (SAMPLERS, composite_guidance, ddim_sample, ddim_step, distilled_sample, linear_schedule,
                                nested_grid, sample)
from cospeech.enrollment import enroll_style
from cospeech.errors import UserError
from cospeech.generation import load_generator
from cospeech.io import save_motion
from cospeech.models import PersonalizedDenoiser, build_personalized
from cospeech.models.student import DistilledModel, GuidedStudent
from cospeech.style import StyleError, save_style
from cospeech.training import train
from cospeech.training.recipes.distill import guidance_recipe, teacher_composite
from cospeech.training.recipes.distill_progressive import progressive_target
from cospeech.training.runs import RunOptions, train_distill
from conftest import smooth_dirvec
from test_recipes import TINY, person_clip

pytestmark = pytest.mark.usefixtures("one_thread")
#: a 4-step start and 2 final steps: one guidance stage and one progressive round (round_2), no match stage
QUICK = [*TINY, "distill.start_steps=4", "distill.steps=2", "distill.match_steps=0"]


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    """A corpus (prior split, 2 speakers x 2 clips) and a personalized teacher on it whose adapter is
    perturbed (so ε2 ≠ ε1), recording the corpus and the split the way a refinement run does."""
    root = tmp_path_factory.mktemp("distill")
    with CorpusWriter(root / "corpus") as w:
        for k in range(2):
            for take in range(2):
                d, a = person_clip(170, k, take)
                w.add(speaker=f"p{k}", domain="mocap", split="prior", dirvec=d, audio=a)
    cfg = build_config(preset_name="tiny", overrides=TINY)
    torch.manual_seed(0)
    m = build_personalized(cfg)
    with torch.no_grad():
        g = torch.Generator().manual_seed(1)
        for p in m.denoiser.adapter.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=g))
    (root / "teacher").mkdir()
    checkpoint.save(root / "teacher" / "model.safetensors", m, kind="personalized", cfg=cfg,
                    extra={"corpus": str(root / "corpus"), "split": ["prior"], "val_speakers": []})
    save_motion(root / "alice.npz", smooth_dirvec(160, seed=1))
    return root


def _inputs(model, b=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(b, 34, 126, generator=g)
    t = torch.randint(0, 500, (b,), generator=g)
    audio = 0.1 * torch.randn(b, 36267, generator=g)
    sd = 0.1 * torch.randn(b, 4, 126, generator=g)
    s = torch.randn(b, model.adapter.style_dim, generator=g)
    return x, t, audio, sd, s


def test_the_heads_identity():
    """ε0 + g_a(ε1 − ε0) + g_s(ε2 − ε1) = ε2 + (g_a − 1)(ε1 − ε0) + (g_s − 1)(ε2 − ε1), the heads' form."""
    g = torch.Generator().manual_seed(0)
    e0, e1, e2 = (torch.randn(5, 7, generator=g, dtype=torch.float64) for _ in range(3))
    for ga, gs in ((3.5, 5.0), (1.0, 0.0), (-2.0, 11.0)):
        torch.testing.assert_close(e0 + ga * (e1 - e0) + gs * (e2 - e1),
                                   e2 + (ga - 1) * (e1 - e0) + (gs - 1) * (e2 - e1), rtol=0, atol=1e-12)


@pytest.mark.parametrize("design", ["heads", "block", "embedding"])
def test_student_starts_as_the_teachers_style_branch(env, design):
    teacher, _ = checkpoint.load(env / "teacher")
    student = GuidedStudent.from_teacher(teacher.denoiser, design=design)
    assert student.design == design
    x, t, audio, sd, s = _inputs(teacher.denoiser)
    with torch.no_grad():
        eps2 = teacher.denoiser(x, t, style=s, audio=audio, seed=sd)
        eps1 = teacher.denoiser(x, t, style=None, audio=audio, seed=sd)
        ours = student(x, t, style=s, audio=audio, seed=sd, g_a=3.5, g_s=5.0)
        ours_null = student(x, t, style=None, audio=audio, seed=sd, g_a=torch.tensor([1.0, 3.0, 5.0]), g_s=0.0)
    assert torch.equal(ours, eps2) and torch.equal(ours_null, eps1)
    assert not torch.equal(eps2, eps1)  # the teacher's style term is not zero: the check can fail
    # copies, not shared weights: training the student leaves the teacher alone
    assert all(p.data_ptr() != q.data_ptr() for p, q in zip(student.prior.parameters(), teacher.prior.parameters()))


def _perturbed_heads_student(env, design="heads"):
    teacher, _ = checkpoint.load(env / "teacher")
    student = GuidedStudent.from_teacher(teacher.denoiser, design=design)
    with torch.no_grad():  # non-zero heads (a trained student's), so the g-dependence is not trivial
        g = torch.Generator().manual_seed(3)
        for p in student.heads.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=g))
    return teacher, student


@pytest.mark.parametrize("design", ["heads", "block"])
def test_heads_student_is_exactly_affine_in_the_scales_with_one_trunk_forward(env, design):
    teacher, student = _perturbed_heads_student(env, design)
    x, t, audio, sd, s = _inputs(teacher.denoiser)
    calls = []
    hook = student.prior.blocks[0].register_forward_hook(lambda *a: calls.append(1))
    with torch.no_grad():
        cond = student.condition(s, 3.5, 5.0, 3)
        main, d_a, d_s = student.components(x, t, cond=cond, audio=audio, seed=sd)
        assert len(calls) == 1  # main, Δa and Δs share ONE trunk forward
        out = student(x, t, style=s, audio=audio, seed=sd, g_a=3.5, g_s=5.0)
        assert len(calls) == 2
        assert torch.equal(out, main + 2.5 * d_a + 4.0 * d_s)  # the very expression, bit for bit
        assert torch.equal(main, student.prior(x, t, audio=audio, seed=sd, style_mod=cond.style_mod))  # W_out LN(h)
        assert d_a.abs().max() > 0 and d_s.abs().max() > 0
        at = lambda ga, gs, style=s: student(x, t, style=style, audio=audio, seed=sd, g_a=ga, g_s=gs)  # noqa: E731
        base = at(1.0, 1.0)
        assert torch.equal(base, main)
        # affine in (g_a, g_s): the output at (g_a, g_s) is base + (g_a − 1)Δa + (g_s − 1)Δs for any scales
        ga, gs = torch.tensor([0.0, 2.0, 7.5]), torch.tensor([-1.0, 3.0, 12.0])
        want = base + (ga - 1).reshape(-1, 1, 1) * d_a + (gs - 1).reshape(-1, 1, 1) * d_s
        torch.testing.assert_close(at(ga, gs), want, rtol=0, atol=1e-5)
        mid = at(0.5 * (ga + 2.0), 0.5 * (gs + 4.0))  # a midpoint in g is the midpoint of the outputs
        torch.testing.assert_close(mid, 0.5 * (at(ga, gs) + at(2.0, 4.0)), rtol=0, atol=1e-5)
        # the null style: main of the s∅ trunk + (g_a − 1)Δa, g_s ignored
        n1, n2 = at(3.0, 0.0, None), at(3.0, 9.0, None)
        assert torch.equal(n1, n2)
        ncond = student.condition(None, 3.0, 0.0, 3)
        nm, nda, _ = student.components(x, t, cond=ncond, audio=audio, seed=sd)
        assert torch.equal(n1, nm + 2.0 * nda + 0.0 * _)
        # per-example null style inside a batch = the null style alone
        mixed = student.condition(s, 3.0, 9.0, 3, null=torch.tensor([True, False, True]))
        mx = student(x, t, audio=audio, seed=sd, cond=mixed)
        torch.testing.assert_close(mx[[0, 2]], n1[[0, 2]], rtol=0, atol=0)
        torch.testing.assert_close(mx[1], at(3.0, 9.0)[1], rtol=0, atol=0)
    hook.remove()


@pytest.mark.parametrize("design", ["heads", "block"])
def test_a_heads_student_generates_one_forward_per_step_affine_in_the_scales(env, design):
    from cospeech.generation.window import WindowGenerator
    teacher, student = _perturbed_heads_student(env, design)
    style = torch.randn(student.adapter.style_dim, generator=torch.Generator().manual_seed(5))
    audio = (0.1 * np.random.default_rng(0).normal(size=36267)).astype(np.float32)
    outs = {}
    for ga, gs in ((2.0, 3.0), (3.0, 3.0), (4.0, 3.0)):
        wg = WindowGenerator(student, style=style, sampler="distilled", steps=1, g_a=ga, g_s=gs)
        assert wg.branches == 1
        seed = wg.initial_seed()
        assert wg.net is student  # fp32: the student itself (trunk + heads) is the network of each step
        with torch.no_grad():
            raw = GuidedStudent.net_fn(wg.net, audio_feat=wg.prior.encode_audio(torch.from_numpy(audio)[None]),
                                       seed=seed, cond=wg.style_mod)
            assert raw.branches == 1
            x = torch.randn(1, 34, 126, generator=torch.Generator().manual_seed(1))
            outs[ga] = raw(x, torch.tensor([300]))
    torch.testing.assert_close(outs[3.0], 0.5 * (outs[2.0] + outs[4.0]), rtol=0, atol=1e-5)
    assert not torch.allclose(outs[2.0], outs[4.0])


def test_the_block_students_audio_head_has_a_block_of_its_own_and_round_trips(env, tmp_path):
    teacher, student = _perturbed_heads_student(env, "block")
    assert student.heads.block_a is not student.prior.blocks[-1]
    x, t, audio, sd, s = _inputs(teacher.denoiser)
    with torch.no_grad():
        cond = student.condition(s, 3.0, 3.0, 3)
        main, d_a, d_s = student.components(x, t, cond=cond, audio=audio, seed=sd)
        for p in student.prior.blocks[-1].parameters():  # the trunk's last block moves main and Δs, not Δa
            p.add_(0.1)
        main2, d_a2, d_s2 = student.components(x, t, cond=cond, audio=audio, seed=sd)
    assert torch.equal(d_a, d_a2) and not torch.equal(main, main2) and not torch.equal(d_s, d_s2)
    cfg = checkpoint.read_info(env / "teacher").config
    model = DistilledModel(denoiser=student, encoder=teacher.encoder)
    checkpoint.save(tmp_path / "block.safetensors", model, kind="distilled", cfg=cfg,
                    extra={"student": "block", "teacher_fingerprint": "sha256:0", "steps": 4})
    loaded, _ = checkpoint.load(tmp_path / "block.safetensors")  # rebuilt from the record alone
    assert loaded.denoiser.design == "block"
    with torch.no_grad():
        again = loaded.denoiser(x, t, style=s, audio=audio, seed=sd, g_a=3.0, g_s=3.0)
    torch.testing.assert_close(again, main2 + 2.0 * d_a2 + 2.0 * d_s2, rtol=0, atol=1e-6)


def test_guided_jump_is_one_ddim_step_of_the_teachers_composite(env):
    from cospeech.diffusion import schedule_of
    from cospeech.training.recipes.distill import guided_jump
    teacher, info = checkpoint.load(env / "teacher")
    sch, den = schedule_of(info.config), teacher.denoiser
    x0, _, audio, sd, s = _inputs(den)
    t = torch.tensor([0, 250, 499])
    noise = torch.randn(x0.shape, generator=torch.Generator().manual_seed(4))
    kw = dict(noise=noise, audio=audio, seed=sd, style=s, null=torch.tensor([False, True, False]),
              g_a=torch.tensor([3.0, 2.0, 4.0]), g_s=torch.tensor([3.0, 5.0, 1.0]))
    assert torch.equal(guided_jump(den, sch, x0, t, 0, **kw), sch.q_sample(x0, t, noise))  # no jump: q's sample
    got = guided_jump(den, sch, x0, t, 40, **kw)
    assert torch.equal(got[2], sch.q_sample(x0, t, noise)[2])  # t = T − 1 has nowhere to jump from
    t_hi = torch.tensor([40, 290, 499])
    x_hi = sch.q_sample(x0, t_hi, noise)
    with torch.no_grad():
        out = teacher_composite(den, x_hi, t_hi, audio=audio, seed=sd, style=s, null=kw["null"], g_a=kw["g_a"],
                                g_s=kw["g_s"])
    param = den.prior.parameterization
    x0_hat, eps = param.to_x0(sch, out, x_hi, t_hi), param.to_eps(sch, out, x_hi, t_hi)
    ab = sch.alpha_bar[t].reshape(-1, 1, 1).float()
    want = ab.sqrt() * x0_hat + (1 - ab).sqrt() * eps  # deterministic DDIM from t + 40 down to t
    torch.testing.assert_close(got[:2], want[:2], rtol=1e-4, atol=1e-4)  # √ᾱ in float32 there, float64 here
    assert not torch.allclose(got[:2], sch.q_sample(x0, t, noise)[:2], atol=1e-3)  # off q's samples: can fail
    for bad, msg in (("distill.trajectory_jump=-1", "trajectory_jump"), ("distill.trajectory_share=1.5",
                                                                         "trajectory_share")):
        with pytest.raises(UserError, match=msg):
            build_config(preset_name="tiny", overrides=[bad])


def test_a_trajectory_share_changes_only_the_inputs_it_draws(env):
    base = guidance_recipe(build_config(preset_name="tiny", overrides=QUICK), None, teacher=env / "teacher")
    traj = guidance_recipe(build_config(preset_name="tiny", overrides=[*QUICK, "distill.trajectory_share=1"]), None,
                           teacher=env / "teacher")
    zero = guidance_recipe(build_config(preset_name="tiny", overrides=[*QUICK, "distill.trajectory_share=0"]), None,
                           teacher=env / "teacher")
    batch = torch.utils.data.default_collate([base.dataset[i] for i in range(0, len(base.dataset), 5)])
    with torch.no_grad():
        lb, sb = base.loss_fn(base.model, batch, torch.Generator().manual_seed(0))
        lz, _ = zero.loss_fn(zero.model, batch, torch.Generator().manual_seed(0))
        lt, st = traj.loss_fn(traj.model, batch, torch.Generator().manual_seed(0))
    assert torch.equal(lb, lz)  # share 0 draws nothing more: the run is the run without the option
    assert not torch.equal(lb, lt) and float(st["g_s_mean"]) == float(sb["g_s_mean"])  # same scales, new x_t


def test_stage1_heads_loss_supervises_the_three_terms(env, tmp_path):
    cfg = build_config(preset_name="tiny", overrides=[*QUICK, "distill.delta_norm=none"])
    recipe = guidance_recipe(cfg, None, teacher=env / "teacher")
    assert recipe.model.denoiser.design == "heads" and recipe.extra["student"] == "heads"
    batch = torch.utils.data.default_collate([recipe.dataset[i] for i in range(0, len(recipe.dataset), 5)])
    with torch.no_grad():
        loss, scal = recipe.loss_fn(recipe.model, batch, torch.Generator().manual_seed(0))
    # at init main == ε2 exactly, Δ == 0: the loss is λ_a E(ε1 − ε0)² + λ_s E(ε2 − ε1)² (rel = 1)
    assert float(scal["loss_main"]) == 0.0
    assert float(scal["rel_da"]) == pytest.approx(1.0) and float(scal["rel_ds"]) == pytest.approx(1.0)
    d = checkpoint.read_info(env / "teacher").config.diffusion  # λ = (g − 1)² at the teacher's own scales
    lam_a, lam_s = (d.g_a - 1) ** 2, (d.g_s - 1) ** 2
    assert float(loss) == pytest.approx(lam_a * float(scal["loss_da"]) + lam_s * float(scal["loss_ds"]), rel=1e-5)
    # balanced over examples (the default): another weighting of the same errors
    bal = guidance_recipe(build_config(preset_name="tiny", overrides=QUICK), None, teacher=env / "teacher")
    with torch.no_grad():
        bal_loss, bal_scal = bal.loss_fn(bal.model, batch, torch.Generator().manual_seed(0))
    assert float(bal_scal["loss_da"]) == pytest.approx(float(scal["loss_da"]))  # the same draws, the same MSEs
    assert 0 < float(bal_loss) and float(bal_loss) != pytest.approx(float(loss))
    from cospeech.training.recipes.distill import _balanced_mse
    tg = torch.randn(4, 3, 5) * torch.tensor([100.0, 1.0, 0.01, 1.0])[:, None, None]
    half = _balanced_mse(0.5 * tg, tg, None)  # every example half-fitted: relative error 0.25 each
    m = tg.pow(2).mean(dim=(1, 2))
    torch.testing.assert_close(half, (0.25 * m / (m + 0.01 * m.mean())).mean() * m.mean())
    # the heads' own learning rate: a separate Adam group
    from cospeech.training.loop import _param_groups, _select_trainable
    assert recipe.lr_scale == {"denoiser.heads.": 5.0}  # the default
    fast = guidance_recipe(build_config(preset_name="tiny", overrides=[*QUICK, "distill.head_lr_scale=1"]), None,
                           teacher=env / "teacher")
    assert fast.lr_scale == {}
    fast = recipe
    groups = _param_groups(_select_trainable(fast.model, fast.trainable), 1e-4, fast.lr_scale)
    heads = {id(p) for p in fast.model.denoiser.heads.parameters()}
    assert [g["lr"] for g in groups] == [1e-4, 5e-4] and {id(p) for p in groups[1]["params"]} == heads
    assert not heads & {id(p) for p in groups[0]["params"]}
    # the old design's recipe is still there (its checkpoints load; it trains on the composite)
    old = guidance_recipe(build_config(preset_name="tiny", overrides=[*QUICK, "distill.student=embedding"]), None,
                          teacher=env / "teacher")
    assert old.model.denoiser.design == "embedding" and old.extra["student"] == "embedding"
    with torch.no_grad():
        old_loss, old_scal = old.loss_fn(old.model, batch, torch.Generator().manual_seed(0))
    assert "loss_da" not in old_scal and float(old_loss) > 0
    # a checkpoint of the first run (no extra["student"]) rebuilds as an "embedding" student, with no flags
    extra = {k: v for k, v in old.extra.items() if k != "student"}
    checkpoint.save(tmp_path / "old.safetensors", old.model, kind="distilled", cfg=cfg, extra=extra)
    loaded, _ = checkpoint.load(tmp_path / "old.safetensors")
    assert loaded.denoiser.design == "embedding"
    checkpoint.save(tmp_path / "bad.safetensors", old.model, kind="distilled", cfg=cfg, extra={**extra, "student": "x"})
    with pytest.raises(checkpoint.CheckpointError, match="unknown distilled student design 'x'"):
        checkpoint.load(tmp_path / "bad.safetensors")


def test_guidance_distillation_learns_the_composite_and_keeps_the_teacher_bit_identical(env, tmp_path):
    cfg = build_config(preset_name="tiny", overrides=[*QUICK, "train.lr=3e-3"])
    recipe = guidance_recipe(cfg, None, teacher=env / "teacher")
    teacher = recipe.loss_fn.teacher
    assert isinstance(teacher, PersonalizedDenoiser)
    before_sd = {k: v.clone() for k, v in teacher.state_dict().items()}
    enc_sd = {k: v.clone() for k, v in recipe.model.encoder.state_dict().items()}
    batch = torch.utils.data.default_collate([recipe.dataset[i] for i in range(0, len(recipe.dataset), 5)])

    def fixed_loss():
        with torch.no_grad():
            return float(np.mean([recipe.loss_fn(recipe.model, batch, torch.Generator().manual_seed(k))[0]
                                  for k in range(3)]))

    # the loss compares the student with the teacher's composite at the drawn scales
    x, t, audio, sd, s = _inputs(teacher, b=2)
    ga, gs, null = torch.tensor([2.0, 4.0]), torch.tensor([0.5, 7.0]), torch.tensor([False, True])
    with torch.no_grad():
        e = [teacher(x, t, style=st, audio=audio, seed=sd, drop_context=torch.tensor([dc, dc]))
             for st, dc in ((None, True), (None, False), (s, False))]
        e[2][1] = e[1][1]  # the null-style example: ε2 = ε1
        want = e[0] + ga[:, None, None] * (e[1] - e[0]) + gs[:, None, None] * (e[2] - e[1])
        got = teacher_composite(teacher, x, t, audio=audio, seed=sd, style=s, null=null, g_a=ga, g_s=gs)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)

    before = fixed_loss()
    train(recipe, cfg=cfg, run_dir=tmp_path / "g", progress=False, max_steps=40)
    after = fixed_loss()
    assert after < 0.6 * before, (before, after)
    for k, v in before_sd.items():  # teacher (prior + adapter) bit-identical and never trainable
        assert torch.equal(teacher.state_dict()[k], v), k
    assert all(not p.requires_grad for p in teacher.parameters())
    for k, v in enc_sd.items():  # E_φ is the teacher's, unchanged
        assert torch.equal(recipe.model.encoder.state_dict()[k], v), k
    assert checkpoint.read_info(env / "teacher").fingerprint == checkpoint.fingerprint(
        checkpoint.load_state(env / "teacher")[0])


def test_progressive_target_makes_one_step_land_on_the_teachers_two():
    sched = linear_schedule()
    g = torch.Generator().manual_seed(0)
    x_t = torch.randn(4, 34, 126, generator=g, dtype=torch.float64)
    grid2 = nested_grid(500, 8)  # the 2n grid of a round to n = 4 steps
    for k, clean in ((2, False), (1, True)):  # levels 2k -> 2k-1 -> 2k-2 of 8 (k = 1 ends at clean data)
        t, t1 = grid2[::-1][2 * k - 1], grid2[::-1][2 * k - 2]
        ab = lambda tt: float(sched.alpha_bar[tt])  # noqa: E731
        ab_pp = 1.0 if clean else ab(grid2[::-1][2 * k - 3])
        x0a, x0b = torch.randn_like(x_t), torch.randn_like(x_t)  # the teacher's two x̂0 (any values)
        x1 = ddim_step(x_t, x0a, ab(t), ab(t1))
        x2 = ddim_step(x1, x0b, ab(t1), ab_pp)
        tilde = progressive_target(x_t, x2, torch.full((4,), ab(t), dtype=torch.float64),
                                   torch.full((4,), ab_pp, dtype=torch.float64))
        torch.testing.assert_close(ddim_step(x_t, tilde, ab(t), ab_pp), x2, rtol=0, atol=1e-10)
        if clean:
            assert torch.equal(tilde, x2)


def test_distilled_sampler_is_deterministic_counts_its_forwards_and_nests():
    sched = linear_schedule()
    assert nested_grid(500, 4) == [499, 374, 249, 124]
    for n in (4, 8, 16):  # level 2k of the 2n grid is level k of the n grid
        assert nested_grid(500, 2 * n)[::-1][1::2] == nested_grid(500, n)[::-1]
    assert SAMPLERS["distilled"] is distilled_sample
    calls = []

    def model_fn(x, t):
        calls.append(int(t[0]))
        return 0.3 * x + 0.01 * t.double().reshape(-1, 1, 1).to(x)

    x_T = torch.randn(2, 34, 126, generator=torch.Generator().manual_seed(0))
    a = sample("distilled", model_fn, sched, x_T, steps=4)
    assert calls == [499, 374, 249, 124]
    b = distilled_sample(model_fn, sched, x_T, steps=4)
    assert torch.equal(a, b)  # no noise: the same x_T gives the same window
    # = DDIM η 0 on the trailing grid (the same step written as α_s x̂0 + (σ_s/σ_t)(x − α_t x̂0))
    torch.testing.assert_close(a, ddim_sample(model_fn, sched, x_T, steps=4, eta=0.0), rtol=1e-5, atol=1e-4)
    assert len(calls) == 12


def test_rounds_of_a_distillation():
    assert DistillConfig().rounds() == [8, 4]
    assert DistillConfig(start_steps=32).rounds(4) == [16, 8, 4]
    assert DistillConfig(start_steps=4, steps=4).rounds() == []
    with pytest.raises(UserError, match=r"--steps 3 is not distill.start_steps 32 halved .*\(choose from 32, 16, 8, 4, 2, 1\)"):
        DistillConfig(start_steps=32, match_steps=0).rounds(3, "--steps")


def _argv(env, out, *extra):
    return ["train", "distill", "--model", str(env / "teacher"), "--out", str(out), "--quiet",
            *[a for s in QUICK for a in ("--set", s)], "--max-steps", "4", "--checkpoint-every", "2", *extra]


def test_train_distill_resumes_exactly_and_writes_a_manifest(env, tmp_path):
    assert cospeech.cli.main(_argv(env, tmp_path / "a")) == 0
    cfg = build_config(preset_name="tiny", overrides=QUICK)
    opts = RunOptions(quiet=True, max_steps=4, checkpoint_every=2)

    def kill(stage, info):
        if stage == "round_2" and info.step == 3:
            raise KeyboardInterrupt  # a kill after the step-2 checkpoint of the round

    with pytest.raises(KeyboardInterrupt):
        train_distill(cfg, tmp_path / "b", model=env / "teacher", opts=opts, on_step=kill, command="first")
    assert not (tmp_path / "b" / "model.safetensors").exists()
    train_distill(cfg, tmp_path / "b", model=env / "teacher", opts=RunOptions(**{**opts.__dict__, "resume": True}),
                  command="second")
    fa, fb = (checkpoint.read_info(tmp_path / r).fingerprint for r in ("a", "b"))
    assert fa == fb
    for stage in ("guidance", "round_2"):
        assert checkpoint.read_info(tmp_path / "a" / stage).fingerprint == checkpoint.read_info(
            tmp_path / "b" / stage).fingerprint
    log = (tmp_path / "a" / "manifest.log").read_text().splitlines()
    assert log[0].split("] ", 1)[1] == "cospeech " + " ".join(_argv(env, tmp_path / "a"))
    assert log[1].startswith("[done ") and "guidance 4 steps, round_2 4 steps" in log[1]
    blog = (tmp_path / "b" / "manifest.log").read_text()
    assert "] first" in blog and "] second" in blog and blog.count("[done ") == 1


@pytest.fixture(scope="module")
def distilled(env, tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "student"
    assert cospeech.cli.main(_argv(env, out)) == 0
    return out


def test_checkpoint_loads_and_generates_with_its_own_sampler(env, distilled, tmp_path):
    model, info = checkpoint.load(distilled)
    tinfo = checkpoint.read_info(env / "teacher")
    assert isinstance(model, DistilledModel) and isinstance(model.denoiser, GuidedStudent)
    assert info.kind == "distilled" and info.extra["steps"] == 2 and info.extra["student"] == "heads"
    assert model.denoiser.design == "heads"
    assert info.extra["teacher_fingerprint"] == tinfo.fingerprint
    assert (info.extra["g_a"], info.extra["g_s"]) == (tinfo.config.diffusion.g_a, tinfo.config.diffusion.g_s)
    assert [s["stage"] for s in info.extra["stages"]] == ["guidance", "round_2"]
    style = enroll_style(env / "teacher", env / "alice.npz")  # the teacher's style works with its student
    gen = load_generator(distilled, style)
    assert (gen.options["sampler"], gen.options["steps"]) == ("distilled", 2)
    audio = (0.1 * np.random.default_rng(0).normal(size=40_000)).astype(np.float32)
    motion, ginfo = gen.generate(audio, return_info=True)
    assert motion.shape == (37, 126) and ginfo["forwards"] == [2, 2] and ginfo["branches"] == 1
    again = load_generator(distilled, style).generate(audio)
    assert np.array_equal(motion, again)
    other = load_generator(distilled, style, sampler="ddim", steps=3, g_s=2.0).generate(audio)
    assert not np.allclose(other, motion)
    # a style of another model is refused
    from test_style import make_run
    make_run(tmp_path / "other")
    with pytest.raises(StyleError):
        load_generator(distilled, enroll_style(tmp_path / "other", env / "alice.npz"))
    # the CLI without --sampler: the run's own sampler, one forward per step
    save_wav(tmp_path / "s.wav", audio)
    save_style(tmp_path / "a.style.npz", style)
    assert cospeech.cli.main(["generate", "--audio", str(tmp_path / "s.wav"), "--model", str(distilled),
                              "--style", str(tmp_path / "a.style.npz"), "--out", str(tmp_path / "m.npz"),
                              "--quiet", "--precision", "fp32"]) == 0
    rec = json.loads(str(np.load(tmp_path / "m.npz")["generation"]))
    assert (rec["sampler"], rec["steps"], rec["model_kind"]) == ("distilled", 2, "distilled")
    assert np.load(tmp_path / "m.npz")["dirvec"].shape == (37, 126)
    from cospeech import GesturePipeline  # the Python API too
    pipe = GesturePipeline.load(str(distilled))
    assert (pipe.sampler, pipe.steps) == ("distilled", 2)
    assert np.array_equal(pipe.generate(audio, style=style).motion, motion)


@pytest.mark.parametrize("case", ["steps3", "missing", "prior", "epochs"])
def test_bad_input_is_one_line_and_writes_nothing(env, tmp_path, capsys, case):
    out = tmp_path / "out"
    argv = _argv(env, out)
    if case == "steps3":
        argv += ["--steps", "3"]
        want = "--steps 3 is not distill.start_steps 4 halved"
    elif case == "missing":
        argv[argv.index("--model") + 1] = str(tmp_path / "nothing")
        want = "no such checkpoint"
    elif case == "prior":
        m, _ = checkpoint.load(env / "teacher")
        checkpoint.save(tmp_path / "prior.safetensors", m.prior, kind="prior", cfg=build_config(overrides=TINY))
        argv[argv.index("--model") + 1] = str(tmp_path / "prior.safetensors")
        want = "distillation needs a personalized run"
    else:
        argv += ["--epochs", "2"]
        want = "optimizer steps per stage"
    assert cospeech.cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and want in err[0], err
    assert not out.exists()


def test_runs_started_before_the_distill_section_existed_still_resume(tmp_path):
    from cospeech.training.loop import _check_resumable
    cfg = build_config(preset_name="tiny")
    saved = cfg.to_dict()
    del saved["distill"]
    _check_resumable(saved, cfg, tmp_path)  # a new section is not a change
    changed = build_config(preset_name="tiny", overrides=["distill.lr=3e-4"])
    with pytest.raises(UserError, match="distill.lr"):
        _check_resumable(cfg.to_dict(), changed, tmp_path)
    longer = build_config(preset_name="tiny", overrides=["distill.round_steps=7", "distill.guidance_steps=9"])
    _check_resumable(cfg.to_dict(), longer, tmp_path)  # how long, not what: like train.epochs


def test_runs_started_before_a_key_existed_resume_only_at_its_default(tmp_path):
    from cospeech.training.loop import _check_resumable
    cfg = build_config(preset_name="tiny")
    saved = cfg.to_dict()
    del saved["distill"]["match_repel"]  # the run predates the key: it ran with its first default, 1
    _check_resumable(saved, build_config(preset_name="tiny", overrides=["distill.match_repel=1"]), tmp_path)
    changed = build_config(preset_name="tiny", overrides=["distill.match_repel=0.9"])
    with pytest.raises(UserError, match="distill.match_repel"):
        _check_resumable(saved, changed, tmp_path)
