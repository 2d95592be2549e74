"""Per-window arm amplitude of students against their teacher's DDPM-500 along streamed chains of the
VALIDATION people (issue #20, the match stage: docs/shipped/distill/match/README.md).

    .venv/bin/python scripts/distill_match_diag.py --teacher T --data WORLD --pool VAL_POOL.safetensors \\
        [--chains 32] --out OUT.json STUDENT [STUDENT ...]

The pool is :func:`cospeech.training.recipes.distill_match.build_pool` on split ``val`` (every chain at
the teacher's own g_a, g_s, no null style; seed 123), made once and cached at ``--pool``.  For each chain
position j (window 0 from the mean pose, window j + 1 seeded with the teacher's own last frames) it
reports the mean per-window temporal s.d. of the arm coordinates: the real window, the teacher's
DDPM-500 sample, and each student's 4-step sample from the same seed frames, audio and style.
"""
import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file
from torch.utils.data import default_collate

from cospeech import checkpoint as ckpt
from cospeech.config import DistillConfig
from cospeech.diffusion import as_eps_model, distilled_sample, schedule_of
from cospeech.models.denoiser import parameterization_of
from cospeech.skeleton import ARM_COLUMNS
from cospeech.training.recipes.distill import _teacher, distill_dataset
from cospeech.training.recipes.distill_match import PoolDataset, build_pool


def amplitude(x: torch.Tensor) -> float:
    """Mean over windows and arm coordinates of the temporal s.d. of ``x: (B, 34, 126)``."""
    return float(x[:, :, torch.from_numpy(ARM_COLUMNS)].std(dim=1).mean())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--teacher", required=True)
    p.add_argument("--data", required=True)
    p.add_argument("--pool", required=True)
    p.add_argument("--chains", type=int, default=32)
    p.add_argument("--out", required=True)
    p.add_argument("students", nargs="+")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    tm, ti = _teacher(a.teacher)
    sched, param = schedule_of(ti.config), parameterization_of(ti.config)
    ds = distill_dataset(a.data, split=("val",), ref_windows=ti.config.refine.ref_windows)
    dc = replace(DistillConfig(), match_default_share=1.0, null_style_prob=0.0)
    if not Path(a.pool).is_file():
        t0 = time.time()
        pool = build_pool(tm, ds, dc, g_a=ti.config.diffusion.g_a, g_s=ti.config.diffusion.g_s, schedule=sched,
                          param=param, size=a.chains * dc.match_chain, seed=123,
                          progress=lambda d, n: print(f"val pool {d}/{n} ({time.time() - t0:.0f} s)", file=sys.stderr))
        save_file({k: v.contiguous() for k, v in pool.items()}, a.pool)
    pool = load_file(a.pool)
    pd = PoolDataset(ds, pool)
    nets = [ckpt.load(s, kinds=("distilled",))[0].denoiser for s in a.students]
    rec = {"teacher": a.teacher, "pool": a.pool, "students": a.students, "positions": []}
    n = len(pd)
    for j in range(dc.match_chain):
        idx = [i for i in range(n) if i % dc.match_chain == j]
        batch = default_collate([pd[i] for i in idx])
        row = {"window": j, "n": len(idx), "real": amplitude(batch["motion"]),
               "teacher_ddpm500": amplitude(batch["target"]), "students": []}
        for net in nets:
            with torch.no_grad():
                cond = net.condition(batch["style"], batch["g_a"].float(), batch["g_s"].float(), len(idx),
                                     null=batch["null"])
                af = net.encode_audio(batch["audio"])
                fn = as_eps_model(lambda x, t: net(x, t, audio_feat=af, seed=batch["seed"], cond=cond), sched, param)
                x_T = torch.randn(len(idx), 34, 126, generator=torch.Generator().manual_seed(0))
                row["students"].append(amplitude(distilled_sample(fn, sched, x_T, steps=4)))
        rec["positions"].append(row)
        print(json.dumps(row), file=sys.stderr)
    Path(a.out).write_text(json.dumps(rec, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
