"""Latency of the distilled sampler at the paper size (issue #20): one forward per step against the
teacher's three guidance branches, in one run on this CPU.

    .venv/bin/python bench/distill_latency.py [--size paper] [--threads 2] [--repeats 10] [--student-steps 4,3]
                                              [--precisions fp32,int8] [--json OUT.json]

Latency depends only on the shapes, so random weights serve: the size's prior and style adapter
(the teacher) and a :class:`~cospeech.models.student.GuidedStudent` built from them.  Each setting
generates windows of 34 frames (2.27 s of audio) with a style: the teacher with fp32
DDIM-15 (3 branches per forward, 15 forwards) and the shipped default SDE-DPM-Solver++-15, the
student with ``distilled`` at 4 steps (1 branch, 4 forwards; ``--student-steps`` adds other counts,
e.g. 3 = a 12 -> 6 -> 3 progressive schedule).  ``--precisions`` adds the student (and, for a fair
comparison, the teacher's DDIM-15) at other arithmetic, e.g. ``int8`` (dynamically quantized Linear
layers: :class:`~cospeech.generation.WindowGenerator`); the ratios are always to fp32 DDIM-15.
Reported: the median seconds per
window over ``--repeats`` windows (after one warm-up window), and the ratio to DDIM-15.  The
quality of a CPU-trained paper-size student is a different question (not measured here).
"""
import argparse
import json
import statistics
import sys
import time

import numpy as np
import torch

from cospeech.benchmark.settings import machine_info
from cospeech.config import build_config
from cospeech.generation import WindowGenerator
from cospeech.models import PersonalizedDenoiser, build_adapter, build_denoiser
from cospeech.models.student import GuidedStudent
from cospeech.timebase import AUDIO_WINDOW, SEED_FRAMES
from cospeech.skeleton import DIM


def per_window(model, style, sampler, steps, repeats, precision="fp32") -> float:
    gen = WindowGenerator(model, style=style, sampler=sampler, steps=steps, g_a=3.5, g_s=5.0, precision=precision)
    audio = (0.1 * np.random.default_rng(0).normal(size=AUDIO_WINDOW)).astype(np.float32)
    seed = torch.zeros(1, SEED_FRAMES, DIM)
    gen.window(0, audio, seed)  # warm-up
    times = []
    for k in range(repeats):
        t0 = time.perf_counter()
        gen.window(k + 1, audio, seed)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", default="paper")
    p.add_argument("--threads", type=int, default=torch.get_num_threads())
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--student-steps", default="4", help="comma-separated step counts of the student (4 first)")
    p.add_argument("--precisions", default="fp32", help="comma-separated: fp32 first, then e.g. int8")
    p.add_argument("--json", default=None)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    cfg = build_config(preset_name=a.size)
    teacher = PersonalizedDenoiser(build_denoiser(cfg), build_adapter(cfg)).eval()
    student = GuidedStudent.from_teacher(teacher).eval()
    style = np.random.default_rng(1).normal(size=teacher.adapter.style_dim)
    style = style.astype(np.float32)
    rows = {}
    precisions = a.precisions.split(",")
    if precisions[0] != "fp32":
        p.error("--precisions must start with fp32 (the reference)")
    settings = [("teacher ddim-15 (3 branches)", teacher, "ddim", 15, "fp32"),
                ("teacher dpm_solver_pp_sde-15 (3 branches)", teacher, "dpm_solver_pp_sde", 15, "fp32")]
    settings += [(f"teacher ddim-15 (3 branches) {q}", teacher, "ddim", 15, q) for q in precisions[1:]]
    settings += [(f"student distilled-{n} (1 branch)" + ("" if q == "fp32" else f" {q}"), student, "distilled", n, q)
                 for q in precisions for n in (int(x) for x in a.student_steps.split(","))]
    for name, model, sampler, steps, q in settings:
        rows[name] = per_window(model, style, sampler, steps, a.repeats, q)
        print(f"{name:44s} {1000 * rows[name]:8.1f} ms / window", flush=True)
    ref = rows["teacher ddim-15 (3 branches)"]
    speedups = {k: ref / v for k, v in rows.items() if k != "teacher ddim-15 (3 branches)"}
    for k, v in speedups.items():
        print(f"{k} is {v:.1f}x faster than fp32 DDIM-15 ({a.size}, {a.threads} thread(s))")
    speedup = speedups.get("student distilled-4 (1 branch)", next(iter(speedups.values())))
    from cospeech.generation.window import cpu_flags
    simd = sorted(f for f in cpu_flags() if f.startswith(("avx", "amx", "fma")) or "vnni" in f or "bf16" in f)
    out = {"size": a.size, "threads": a.threads, "repeats": a.repeats, "machine": {**machine_info(), "simd_flags": simd},
           "s_per_window": rows, "speedup_vs_ddim15": speedup, "speedups_vs_ddim15": speedups,
           "params": {"teacher": sum(q.numel() for q in teacher.parameters()),
                      "student": sum(q.numel() for q in student.parameters())}}
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
