"""Learning curves: validation metrics of a run's snapshots against optimizer steps and hours.

A run trained with ``--snapshot-every N`` keeps ``RUN/snapshots/step_*.safetensors``
(:mod:`cospeech.training.loop`).  For each snapshot (and the run's final
model) :func:`snapshot_row` measures, on the validation people only (the
``mocap`` people of split ``val``: held out of every training split, never
the test split):

* ``val_loss`` (priors): the run's own diffusion loss on up to 256 of their
  34-frame windows, with the same timesteps and noise for every snapshot
  and no context drop;
* generation for their evaluation speech (the first ``seconds`` of it) with
  the package's default sampler, ``seeds`` seeds: a prior alone (audio
  guidance only), a personalized run with each person's enrolled style s_i
  and its g_s.  Reported as ratios to the same people's real motion:
  ``arm_amplitude`` and ``speed``, the ``jitter`` share (and the real one),
  the speech–motion correlation ``coupling_r`` (:func:`~cospeech.eval.
  metrics.speech_motion_coupling`, arm speed per 1-s window against speech
  RMS) and the ``pause_ratio``;
* ``fgd`` with an FGD run, ``sra`` with a human-space judge (personalized runs).

``hours`` is the run's wall time at that step (``scalars.jsonl``); multiply
by the threads it trained on for CPU hours.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .. import checkpoint as ckpt
from ..config import DEFAULT_ETA, DEFAULT_SAMPLER, DEFAULT_STEPS
from ..errors import UserError
from ..eval.conditions import Space, enroll_jitters, enroll_styles, fgd_of, generate_for, load_net
from ..eval.metrics import gesture_amplitude, jitter_share, mean_speed, speech_motion_coupling
from ..eval.operating_point import VAL_DOMAIN, VAL_SPLIT
from ..eval.protocol import EvalConfig, build_test_set, windows_of
from ..eval.scorers import FGDScorer, Judge
from ..skeleton import ARM_COLUMNS
from ..training.loop import RAW_SNAPSHOT_DIR, SNAPSHOT_DIR

_STEP = re.compile(r"step_(\d+)\.safetensors$")
#: validation windows for the loss
LOSS_WINDOWS = 256


def snapshots(run: str | Path, weights: str = "run") -> list[tuple[int, Path]]:
    """``[(step, checkpoint)]`` of a run, by step.

    ``weights="run"``: its snapshots as saved (EMA weights for a run with EMA), then its final model
    unless a snapshot of the same step holds the same weights (a final model whose weights were
    replaced, e.g. by the raw weights of an EMA run, is listed after that snapshot).
    ``weights="raw"``: the raw weights an EMA run keeps beside its snapshots (``snapshots/raw``)."""
    run = Path(run)
    if weights not in ("run", "raw"):
        raise UserError(f"snapshot weights must be 'run' or 'raw', got {weights!r}")
    folder = run / SNAPSHOT_DIR / (RAW_SNAPSHOT_DIR if weights == "raw" else "")
    out = [(int(m.group(1)), p) for p in sorted(folder.glob("step_*.safetensors")) if (m := _STEP.search(p.name))]
    if weights == "raw":
        if not out:
            raise UserError(f"{run}: no raw snapshots ({folder}); only a run with train.ema > 0 keeps them")
        return out
    final = run / ckpt.RUN_MODEL
    if final.is_file():
        info = ckpt.read_info(final)
        step = int((info.state or {}).get("step", -1))
        if not any(s == step and ckpt.read_info(p).fingerprint == info.fingerprint for s, p in out):
            out.append((step, final))
    if not out:
        raise UserError(f"{run}: no snapshots and no {ckpt.RUN_MODEL}")
    return sorted(out, key=lambda sp: (sp[0], sp[1] == final))


def step_hours(run: str | Path) -> dict[int, float]:
    """``{step: wall hours since the run started}`` from ``RUN/scalars.jsonl`` (empty without it)."""
    path = Path(run) / "scalars.jsonl"
    out = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            rec = json.loads(line)
            if "time" in rec:
                out[int(rec["step"])] = float(rec["time"]) / 3600
    return out


def _motion_stats(seqs: list[np.ndarray], audios: list[np.ndarray]) -> dict:
    c = speech_motion_coupling(seqs, audios, ARM_COLUMNS)
    return {"arm_amplitude": float(np.mean([gesture_amplitude(s, ARM_COLUMNS) for s in seqs])),
            "speed": float(np.mean([mean_speed(s) for s in seqs])),
            "jitter": float(np.mean([jitter_share(s) for s in seqs])),
            "coupling_r": c["r"], "coupling_r_within": c["r_within"], "pause_ratio": c["pause_ratio"]}


@dataclass
class ValidationBench:
    """The validation people, their real motion's statistics and the fixed loss batch."""

    test_set: object
    audios: list[np.ndarray]
    real: dict
    loss_batch: dict
    fgd: FGDScorer | None = None
    real_latents: np.ndarray | None = None
    judge: Judge | None = None

    @classmethod
    def build(cls, data, *, seconds: float = 12.0, fgd=None, judge=None) -> "ValidationBench":
        from ..data.corpus import Corpus
        from ..data.windows import WindowDataset

        corpus = Corpus(data)
        if len(corpus.speakers(split=VAL_SPLIT, domain=VAL_DOMAIN)) < 2:
            raise UserError(f"{data}: learning curves need >= 2 {VAL_DOMAIN} people in split {VAL_SPLIT!r}")
        ts = build_test_set(corpus, VAL_DOMAIN, split=VAL_SPLIT, max_eval_seconds=seconds)
        audios = [a for p in ts.people for a in p.eval_audio]
        real_seqs = [m for p in ts.people for m in p.eval_motion]
        ds = WindowDataset(corpus, split=VAL_SPLIT, domain=VAL_DOMAIN, with_audio=True)
        idx = np.linspace(0, len(ds) - 1, min(LOSS_WINDOWS, len(ds))).astype(int)
        items = [ds[int(i)] for i in idx]
        batch = {k: torch.stack([torch.as_tensor(it[k]) for it in items]) for k in ("motion", "seed", "audio")}
        bench = cls(test_set=ts, audios=audios, real=_motion_stats(real_seqs, audios), loss_batch=batch)
        if fgd is not None:
            bench.fgd = FGDScorer(fgd)
            bench.real_latents = bench.fgd.latents(windows_of(real_seqs))
        if judge is not None:
            bench.judge = Judge(judge, space="human")
        return bench


def val_loss(net, bench: ValidationBench) -> float | None:
    """The prior's diffusion loss on the fixed validation windows (None for other kinds)."""
    from ..models.denoiser import parameterization_of
    from ..diffusion import schedule_of
    from ..training.recipes.prior import prior_loss

    if net.info is None or net.info.kind != "prior":
        return None
    cfg = net.info.config
    fn = prior_loss(schedule_of(cfg), null_context_prob=0.0, param=parameterization_of(cfg),
                    velocity_weight=cfg.diffusion.velocity_weight)
    gen = torch.Generator().manual_seed(0)
    net.module.eval()
    with torch.no_grad():
        loss, _ = fn(net.module, bench.loss_batch, gen)
    return float(loss)


def snapshot_row(path: Path, bench: ValidationBench, *, seeds: int = 1, g_s: float | None = None,
                 g_a: float | None = None, sampler: str | None = None, steps: int | None = None,
                 smooth: float | str | None = None, first_seed: int = 0, precision: str = "fp32",
                 jitter_factor: float | None = None) -> dict:
    """Every curve metric of one checkpoint (module doc), at seeds ``first_seed .. first_seed + seeds − 1``
    (a later call with the next seeds extends a row: rows of disjoint seeds pool by their ``per_seed``
    lists); ``g_a``/``g_s`` None: the checkpoint's own;
    ``sampler``/``steps`` None: the package default (a ``distilled`` run: its own sampler and steps);
    ``smooth``: the generated windows' temporal smoothing, σ in frames or ``"match"`` (a styled run matched
    to each person's enrollment jitter, at ``jitter_factor`` c; None: the package defaults);
    ``precision``: the forwards' arithmetic (:data:`~cospeech.generation.PRECISIONS`)."""
    info = ckpt.read_info(path)
    kind = info.kind
    net = load_net(str(path), ("prior", "personalized", "distilled"), "snapshot")
    if sampler is None:
        sampler = "distilled" if kind == "distilled" else DEFAULT_SAMPLER
    if steps is None and sampler != "ddpm":
        steps = int(info.extra["steps"]) if kind == "distilled" and sampler == "distilled" else DEFAULT_STEPS[sampler]
    cfg = EvalConfig(seeds=tuple(range(first_seed, first_seed + seeds)), sampler=sampler, steps=steps, eta=DEFAULT_ETA[sampler],
                     precision=precision, **({} if smooth is None else {"smooth": smooth}),
                     **({} if jitter_factor is None else {"jitter_factor": float(jitter_factor)}))
    diff = net.info.config.diffusion
    styled = kind in ("personalized", "distilled")
    gs = (diff.g_s if g_s is None else g_s) if styled else 0.0
    ga = diff.g_a if g_a is None else float(g_a)
    styles = enroll_styles(net, bench.test_set) if styled else None
    jitters = enroll_jitters(bench.test_set)
    row: dict = {"kind": kind, "weights": net.info.extra.get("weights"), "val_loss": val_loss(net, bench),
                 "g_a": ga, "g_s": gs, "sampler": sampler, "steps": cfg.steps, "smooth": cfg.smooth,
                 "jitter_factor": cfg.jitter_factor,
                 "precision": precision, "seeds": list(cfg.seeds)}
    # the judge's prototypes of the validation people: once, not once per seed
    space = Space(bench.judge, bench.test_set, stride=cfg.stride) if bench.judge is not None and styled else None
    per_seed = []
    for seed in cfg.seeds:
        seqs = []
        for i, p in enumerate(bench.test_set.people):
            seqs += generate_for(net, p.eval_audio, style=styles[i] if styled else None, g_a=ga, g_s=gs,
                                 cfg=cfg, seed=seed, jitter=float(jitters[i]) if styled else None)[0]
        st = _motion_stats(seqs, bench.audios)
        if bench.fgd is not None:
            st["fgd"] = fgd_of(bench.fgd, bench.real_latents, [windows_of([s]) for s in seqs])
        if space is not None:
            k, per_person = 0, []
            for p in bench.test_set.people:
                per_person.append(seqs[k:k + len(p.eval_audio)])
                k += len(p.eval_audio)
            st["sra"] = space.score(space.embed_sequences(per_person))["sra"]
        per_seed.append(st)
    for key in per_seed[0]:
        row[key] = float(np.mean([s[key] for s in per_seed]))
    row["per_seed"] = {key: [float(s[key]) for s in per_seed] for key in per_seed[0]}  # the seed spread
    for key in ("arm_amplitude", "speed", "coupling_r", "coupling_r_within", "jitter"):
        row[f"{key}_ratio"] = row[key] / bench.real[key] if bench.real[key] else float("nan")
    return row


def learning_curve(run: str | Path, bench: ValidationBench, *, seeds: int = 1, g_s: float | None = None,
                   g_a: float | None = None, weights: str = "run",
                   say: Callable[[str], None] = lambda m: None) -> list[dict]:
    """One :func:`snapshot_row` per snapshot of ``run`` (``weights``: see :func:`snapshots`), with
    ``step`` and ``hours``."""
    hours = step_hours(run)
    rows = []
    for step, path in snapshots(run, weights):
        row = {"step": step, "hours": hours.get(step), **snapshot_row(path, bench, seeds=seeds, g_s=g_s, g_a=g_a)}
        rows.append(row)
        say(f"{Path(run).name} step {step}: " + ", ".join(
            f"{k} {row[k]:.3g}" for k in ("val_loss", "arm_amplitude_ratio", "speed_ratio", "jitter", "fgd", "sra")
            if row.get(k) is not None))
    return rows


#: the panels of :func:`plot_curves`: (key, label, reference line)
PANELS = (("val_loss", "validation loss", None), ("arm_amplitude_ratio", "arm amplitude / real", 1.0),
          ("speed_ratio", "speed / real", 1.0), ("jitter", "jitter share", "real"),
          ("coupling_r_ratio", "speech–motion r / real", 1.0), ("fgd", "FGD", None), ("sra", "SRA", None))


def plot_curves(curves: dict[str, list[dict]], real: dict, path: str | Path) -> Path:
    """One panel per metric of :data:`PANELS`, one line per run, against optimizer steps."""
    from .figures import _pyplot, _save

    plt = _pyplot()
    panels = [p for p in PANELS if any(r.get(p[0]) is not None for rows in curves.values() for r in rows)]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.0 * len(panels), 3.0), squeeze=False)
    for ax, (key, label, ref) in zip(axes[0], panels):
        for name, rows in curves.items():
            pts = [(r["step"], r[key]) for r in rows if r.get(key) is not None]
            if pts:
                ax.plot(*zip(*pts), "o-", ms=3, label=name)
        if ref == "real":
            ax.axhline(real["jitter"], color="k", ls=":", lw=1, label="real")
        elif ref is not None:
            ax.axhline(ref, color="k", ls=":", lw=1)
        ax.set(xlabel="optimizer steps", title=label)
        ax.legend(fontsize=7)
    fig.suptitle("learning curves on the validation people (split val, mocap)", fontsize=9)
    path = Path(path)
    _save(fig, path)
    return path
