"""Diagnostic (issue #20): how well a "heads" student's three terms match the teacher's, on the x_t a
guided 16-step DDIM trajectory of the TEACHER visits vs on x_t noised from data (what stage 1 trains
on), for a batch of training windows.  Prints per level: relative MSE of main (vs ε2), Δa (vs ε1 − ε0),
Δs (vs ε2 − ε1) and of the composite at the run's (g_a, g_s), all in x̂0 units.

    python scripts/distill_diag.py --teacher RUN --student STAGE_OR_SNAPSHOT [--n 32] [--steps 16]
"""
import argparse

import torch

from cospeech import checkpoint as ckpt
from cospeech.diffusion import schedule_of
from cospeech.training.recipes.distill import reference_styles, teacher_branches, teacher_dataset
from cospeech.training.recipes.distill_progressive import _ddim_to, _levels


def rel(a, b):
    return float((a - b).pow(2).mean() / b.pow(2).mean().clamp_min(1e-12))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--teacher", required=True)
    p.add_argument("--student", required=True)
    p.add_argument("--n", type=int, default=32)
    p.add_argument("--steps", type=int, default=16)
    a = p.parse_args()
    torch.set_num_threads(1)
    tm, tinfo = ckpt.load(a.teacher)
    sm, _ = ckpt.load(a.student)
    teacher, student = tm.denoiser.eval(), sm.denoiser
    cfg = tinfo.config
    sched = schedule_of(cfg)
    ds = teacher_dataset(cfg, None, tinfo)
    idx = torch.linspace(0, len(ds) - 1, a.n).long().tolist()
    batch = torch.utils.data.default_collate([ds[i] for i in idx])
    ga, gs = cfg.diffusion.g_a, cfg.diffusion.g_s
    b = a.n
    null = torch.zeros(b, dtype=torch.bool)
    with torch.no_grad():
        s = reference_styles(tm.encoder, batch)
        x0d, audio, seed = batch["motion"], batch["audio"], batch["seed"]
        ts, ab = _levels(sched, a.steps)
        g = torch.Generator().manual_seed(0)
        x = torch.randn(x0d.shape, generator=g)
        cond = student.condition(s, ga, gs, b)
        print(f"{'level':>5} {'t':>4} | trajectory: main   Δa     Δs     comp  | noised data: main   Δa     Δs     comp")
        for j in range(a.steps, 0, -1):
            t = torch.full((b,), int(ts[j]))
            row = []
            for xt in (x, sched.q_sample(x0d, t, torch.randn(x0d.shape, generator=g))):
                e0, e1, e2 = teacher_branches(teacher, xt, t, audio=audio, seed=seed, style=s, null=null)
                comp_t = e0 + ga * (e1 - e0) + gs * (e2 - e1)
                m, da, dsv = student.components(xt, t, cond=cond, audio=audio, seed=seed)
                comp_s = m + (ga - 1) * da + (gs - 1) * dsv
                row.append((rel(m, e2), rel(da, e1 - e0), rel(dsv, e2 - e1), rel(comp_s, comp_t),
                            float((e2 - e1).pow(2).mean()), float((e1 - e0).pow(2).mean())))
                if xt is x:
                    xnext = _ddim_to(x, comp_t, ab[j].expand(b), ab[j - 1].expand(b))
            x = xnext
            (a1, a2, a3, a4, s1, s2), (b1, b2, b3, b4, _, _) = row
            print(f"{j:>5} {int(ts[j]):>4} | {a1:10.3f} {a2:6.3f} {a3:6.3f} {a4:6.3f} | {b1:10.3f} {b2:6.3f} {b3:6.3f} "
                  f"{b4:6.3f}  (E|ε2−ε1|² {s1:.4f}, E|ε1−ε0|² {s2:.4f})")


if __name__ == "__main__":
    main()
