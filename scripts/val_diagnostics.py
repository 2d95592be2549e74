"""Two diagnostics of the shipped models on the validation people of several worlds (issue #18).

    .venv/bin/python scripts/val_diagnostics.py OUT.json WORLD [WORLD ...] [--seeds 2]

WORLD: worlds made with ``cospeech world make --preset demo --seed N``; only their ``val`` mocap
people are read (held out of every training split; never the test split).  For the real motion, the
shipped prior (audio guidance alone) and "ours" (the shipped personalized model at its g_a, g_s),
with the default sampler:

* **speech coupling**: :func:`~cospeech.eval.metrics.speech_motion_coupling` on the arm coordinates,
  the pooled r, the within-person ``r_within`` and the pause / speech speed ratio;
* **per-person tracking**: across the people, the correlation of ours' per-person arm amplitude,
  speed and jitter share with the same people's real ones (does a livelier person get livelier
  motion?) -- beside the same correlation of each person's enrollment clip (what an enrollment-based
  method can know of them), also pooled over all the worlds' people -- and of the arm posture: the slope of ours' per-person mean pose on the real one about
  the people's average (1 = the posture carries over, 0 = everyone gets the same) and the rms
  posture error against the rms spread of the real postures;
* **robot space**: the NAO-space SRA of ours as generated, and with each person's generated mean
  pose replaced by that person's real mean pose (the posture alone moved, the movement kept); and
  the real motion with its movement scaled ×0.6 / ×0.8 about its mean pose.  The gap between
  the first two is the share of the robot judge's misses that comes from the posture.

The model card (``scripts/model_card.py``) prints OUT as its "Diagnostics" section.
"""
import argparse
import json
import sys
from pathlib import Path

import numpy as np

from cospeech import pretrained
from cospeech.benchmark.curves import ValidationBench
from cospeech.config import DEFAULT_SAMPLER
from cospeech.eval.conditions import Space, enroll_styles, generate_for, load_net
from cospeech.eval.metrics import gesture_amplitude, jitter_share, mean_speed, speech_motion_coupling
from cospeech.eval.protocol import EvalConfig
from cospeech.eval.scorers import Judge
from cospeech.skeleton import ARM_COLUMNS

#: factors of the real motion's movement about its mean pose, for the robot judge's sensitivity
SCALES = (0.6, 0.8)


def coupling(seqs, audios) -> dict:
    c = speech_motion_coupling(seqs, audios, ARM_COLUMNS)
    return {k: c[k] for k in ("r", "r_within", "pause_ratio")}


def posed_like(per_person, real_per_person):
    """Each person's sequences with their mean pose replaced by the person's real mean pose."""
    out = []
    for seqs, real in zip(per_person, real_per_person):
        pose = np.mean([m.mean(0) for m in real], axis=0)
        out.append([s - s.mean(0) + pose for s in seqs])
    return out


def person_stats(seqs) -> dict:
    """Per-person kinematics of a person's sequences: arm amplitude, speed, jitter share, arm mean pose."""
    return {"amp": float(np.mean([gesture_amplitude(x, ARM_COLUMNS) for x in seqs])),
            "speed": float(np.mean([mean_speed(x) for x in seqs])),
            "jitter": float(np.mean([jitter_share(x) for x in seqs])),
            "pose": np.mean([x[:, ARM_COLUMNS].mean(0) for x in seqs], axis=0)}


def tracking(real: list[dict], ours: list[dict]) -> dict:
    """Across people: corr of ours' per-person amp / speed / jitter with the real ones, posture slope and error."""
    out = {f"{k}_corr": float(np.corrcoef([r[k] for r in real], [o[k] for o in ours])[0, 1])
           for k in ("amp", "speed", "jitter")}
    p, q = np.array([r["pose"] for r in real]), np.array([o["pose"] for o in ours])
    mu = p.mean(0)
    a, b = p - mu, q - mu
    out.update(pose_slope=float((a * b).sum() / (a * a).sum()), pose_error=float(np.sqrt(((q - p) ** 2).sum(1).mean())),
               pose_spread=float(np.sqrt((a * a).sum(1).mean())))
    return out


def world_row(world: Path, nets: dict, seeds: int) -> dict:
    bench = ValidationBench.build(world, seconds=12.0)
    ts = bench.test_set
    cfg = EvalConfig(seeds=tuple(range(seeds)))
    robot = Space(Judge(pretrained.path("judge_robot"), space="robot"), ts, stride=cfg.stride)
    real = [list(p.eval_motion) for p in ts.people]
    real_stats = [person_stats(r) for r in real]
    enroll_stats = [person_stats([p.enroll]) for p in ts.people]
    row = {"world": str(world), "people": len(ts.people), "robot_ceiling": robot.ceiling(),
           "real": coupling([m for r in real for m in r], bench.audios),
           # what an enrollment-based method can know: the enrollment clip's own kinematics against the
           # same person's evaluation motion
           "enrollment": tracking(real_stats, enroll_stats),
           "person_stats": {"real": [x | {"pose": None} for x in real_stats],
                            "enrollment": [x | {"pose": None} for x in enroll_stats]}}
    for f in SCALES:
        scaled = [[m.mean(0) + f * (m - m.mean(0)) for m in r] for r in real]
        row[f"robot_real_x{f:g}"] = robot.score(robot.embed_sequences(scaled))["sra"]
    for name, net in nets.items():
        styled = name == "ours"
        d = net.info.config.diffusion
        styles = enroll_styles(net, ts) if styled else None
        per_seed = []
        for seed in cfg.seeds:
            per = [generate_for(net, p.eval_audio, style=styles[i] if styled else None, g_a=d.g_a,
                                g_s=d.g_s if styled else 0.0, cfg=cfg, seed=seed)[0] for i, p in enumerate(ts.people)]
            st = coupling([s for r in per for s in r], bench.audios)
            if styled:
                ours = [person_stats(g) for g in per]
                st.update(tracking(real_stats, ours))
                st.update({f"person_{k}": [x[k] for x in ours] for k in ("amp", "speed", "jitter")})
                st["robot_sra"] = robot.score(robot.embed_sequences(per))["sra"]
                st["robot_sra_real_pose"] = robot.score(robot.embed_sequences(posed_like(per, real)))["sra"]
            per_seed.append(st)
        scalar = [k for k in per_seed[0] if not k.startswith("person_")]
        row[name] = {k: float(np.mean([s[k] for s in per_seed])) for k in scalar}
        row[name]["per_seed"] = {k: [float(s[k]) for s in per_seed] for k in scalar}
        row[name].update({k: np.mean([s[k] for s in per_seed], axis=0).tolist()  # per person, seed means
                          for k in per_seed[0] if k.startswith("person_")})
    return row


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path)
    p.add_argument("worlds", type=Path, nargs="+")
    p.add_argument("--seeds", type=int, default=2)
    a = p.parse_args()
    nets = {"prior": load_net(str(pretrained.path("prior")), ("prior",), "prior"),
            "ours": load_net(str(pretrained.path("model")), ("personalized",), "model")}
    rows = []
    for w in a.worlds:
        r = world_row(w, nets, a.seeds)
        rows.append(r)
        print(f"{w}: r real {r['real']['r']:.2f} / within {r['real']['r_within']:.2f}; ours {r['ours']['r']:.2f} / "
              f"{r['ours']['r_within']:.2f}; prior {r['prior']['r']:.2f} / {r['prior']['r_within']:.2f}; robot SRA "
              f"ours {r['ours']['robot_sra']:.3f}, with the real pose {r['ours']['robot_sra_real_pose']:.3f}, "
              f"ceiling {r['robot_ceiling']:.3f}; per person: amp corr {r['ours']['amp_corr']:.2f}, jitter corr "
              f"{r['ours']['jitter_corr']:.2f}, pose slope {r['ours']['pose_slope']:.2f}, error "
              f"{r['ours']['pose_error']:.3f} vs spread {r['ours']['pose_spread']:.3f}", flush=True)
    real = {k: [x[k] for r in rows for x in r["person_stats"]["real"]] for k in ("amp", "speed", "jitter")}
    pooled = {"people": len(real["speed"]),
              "enrollment": {f"{k}_corr": float(np.corrcoef(real[k], [x[k] for r in rows
                                                                      for x in r["person_stats"]["enrollment"]])[0, 1])
                             for k in real},
              "ours": {f"{k}_corr": float(np.corrcoef(real[k], [v for r in rows for v in r["ours"][f"person_{k}"]])[0, 1])
                       for k in real}}
    print(f"pooled over {pooled['people']} people: speed corr ours {pooled['ours']['speed_corr']:.2f}, enrollment "
          f"clip {pooled['enrollment']['speed_corr']:.2f}", flush=True)
    a.out.write_text(json.dumps({"split": "val", "domain": "mocap", "seeds": a.seeds, "sampler": DEFAULT_SAMPLER,
                                 "rows": rows, "pooled": pooled}, indent=1))
    print(f"-> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
