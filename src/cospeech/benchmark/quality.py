"""Quality of fast samplers against the 500-step DDPM reference, on trained models (paper §V metrics).

Needs trained runs: a personalized model (ours), an FGD autoencoder and a
human-space SRA judge, in the layout of ``cospeech evaluate --models-dir``
(``DIR/model``, ``DIR/fgd``, ``DIR/judge``: what ``cospeech demo`` writes),
and a corpus with validation people (split ``val``: settings are chosen
from these rows, so they never score the test split).  The people and the
condition are laid out like the evaluation's "ours" on the ``mocap`` test
speakers (:mod:`cospeech.eval.runner`), on the ``mocap`` validation people: each one's enrollment (144 frames) gives
s_i, their evaluation speech (capped at ``seconds`` per speaker) is
generated with s_i and the model's guidance (g_a, g_s), and the windows
are scored.  Every sampler setting generates for the same speech with the
same seeds (common random numbers), DDPM-500 first.

Row per setting: ``sampler, steps, precision, eta`` (DDIM's η; 0 for the others), ``fgd`` (against the real evaluation
windows; latent units, lower is better), ``fgd_to_ddpm`` (Fréchet distance
between this setting's and DDPM-500's generated windows: how far the fast
sampler drifts from the reference), ``sra`` (fraction of generated windows
the judge assigns to their own speaker; chance = 1/|C|), ``speed`` (mean
‖Δx‖ per frame of the dirvecs), ``beat`` (beat consistency in [0, 1]),
``s_per_window``, ``seeds``, ``windows`` (scored windows per seed); all
means over seeds.  :func:`real_reference` gives the same statistics for
the real motion (SRA = the judge's ceiling).  Also per row: ``amplitude``
and ``arm_amplitude`` (:func:`~cospeech.eval.metrics.gesture_amplitude`:
how far the motion moves within a window, all 126 / the 12 arm
coordinates; unlike speed, not raised by frame-to-frame jitter), ``jitter``
(:func:`~cospeech.eval.metrics.jitter_share`: the share of the motion's
power above 2 Hz), ``trace`` (the right forearm's direction over the
first 6 s of the first person's speech, seed 0, for ``figures/traces.png``)
and, for every row but the reference, ``bar`` (:func:`bar_check`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import DEFAULT_SMOOTH, DiffusionConfig
from ..errors import UserError
from ..timebase import STRIDE


def resolve_models(path: Path):
    """:class:`~cospeech.eval.protocol.EvalModels` for ``--model PATH``.

    ``PATH`` is a models directory (has ``model/``) or a personalized run
    whose FGD and judge runs sit beside it (``PATH/../fgd``, ``PATH/../judge``).
    """
    from ..eval.protocol import EvalModels

    path = Path(path)
    if (path / "model").is_dir():
        models = EvalModels.from_dir(path)
    elif (path / "model.safetensors").is_file():
        models = EvalModels.from_dir(path.parent)
        models.model = path
    else:
        raise UserError(f"--model {path}: neither a models directory (with model/, fgd/, judge/ runs, as "
                        "cospeech demo writes) nor a run directory (model.safetensors)")
    missing = [n for n in ("model", "fgd", "judge") if getattr(models, n) is None]
    if missing:
        raise UserError(f"--model {path}: no {', '.join(f'{n}/' for n in missing)} run found; the quality "
                        "section needs a personalized model, an FGD autoencoder and a human-space judge")
    return models


@dataclass
class QualityContext:
    """Loaded inputs of the quality section: network, scorers, test set, styles, real latents."""

    net: object
    fgd: object
    space: object
    test_set: object
    styles: np.ndarray
    real_latents: np.ndarray
    g_a: float
    g_s: float
    seconds: float
    train_steps: int = 500


def prepare(model: Path, data: Path, *, seconds: float) -> QualityContext:
    """Load and check everything the quality section needs (fast; before any measurement)."""
    from ..data.corpus import Corpus
    from ..eval.conditions import Space, enroll_styles, load_net
    from ..eval.operating_point import VAL_DOMAIN, VAL_SPLIT
    from ..eval.protocol import build_test_set
    from ..eval.scorers import FGDScorer, Judge

    models = resolve_models(model)
    corpus = Corpus(data)
    # settings are chosen from these rows, so they score validation people, never the test split
    n = len(corpus.speakers(split=VAL_SPLIT, domain=VAL_DOMAIN))
    if n < 2:
        raise UserError(f"--data {data}: {n} {VAL_DOMAIN} speaker(s) in split {VAL_SPLIT!r} (the validation "
                        "people); SRA needs at least 2")
    ts = build_test_set(corpus, VAL_DOMAIN, split=VAL_SPLIT, max_eval_seconds=seconds)
    net = load_net(models.model, ("personalized",), "--model")
    fgd = FGDScorer(models.fgd)
    judge = Judge(models.judge, space="human")
    diff = net.info.config.diffusion if net.info is not None else DiffusionConfig()
    real = np.concatenate([p.eval_windows(STRIDE) for p in ts.people])
    return QualityContext(net=net, fgd=fgd, space=Space(judge, ts, stride=STRIDE), test_set=ts,
                          styles=enroll_styles(net, ts), real_latents=fgd.latents(real),
                          g_a=diff.g_a, g_s=diff.g_s, seconds=float(seconds), train_steps=diff.steps)


def _generate(ctx: QualityContext, sampler: str, steps: int | None, seed: int, precision: str = "fp32",
              eta: float = 0.0):
    """Per person: generated sequences for their evaluation speech; and (seconds, windows) of generation."""
    from ..eval.conditions import generate_for
    from ..eval.protocol import EvalConfig

    cfg = EvalConfig(seeds=(seed,), sampler=sampler, steps=steps, max_eval_seconds=ctx.seconds, precision=precision,
                     eta=eta)
    seqs, secs, wins = [], 0.0, 0
    for i, p in enumerate(ctx.test_set.people):
        # no person's jitter: every sampler gets the same fixed DEFAULT_SMOOTH, so that the smoothing
        # (which matched smoothing would tune to each sampler's own jitter) does not hide their differences
        s, dt, nw = generate_for(ctx.net, p.eval_audio, style=ctx.styles[i], g_a=ctx.g_a, g_s=ctx.g_s, cfg=cfg,
                                 seed=seed)
        seqs.append(s)
        secs, wins = secs + dt, wins + nw
    return seqs, secs, wins


MOTION_KEYS = ("speed", "amplitude", "arm_amplitude", "jitter", "beat")
#: frames of the trace every row keeps for ``figures/traces.png`` (6 s at 15 fps)
TRACE_FRAMES = 90


def _trace(x: np.ndarray) -> list[list[float]]:
    """The right forearm's direction (elbow -> wrist; x, y, z) over the first :data:`TRACE_FRAMES` frames."""
    from ..skeleton import ARM_COLUMNS
    return np.asarray(x[:TRACE_FRAMES])[:, ARM_COLUMNS[9:12]].astype(float).round(5).tolist()


def _motion_stats(seqs_per_person, audios_per_person) -> dict[str, float]:
    """Means over sequences of :data:`MOTION_KEYS`."""
    from ..eval.metrics import beat_consistency, gesture_amplitude, jitter_share, mean_speed
    from ..skeleton import ARM_COLUMNS

    acc: dict[str, list[float]] = {k: [] for k in MOTION_KEYS}
    for seqs, auds in zip(seqs_per_person, audios_per_person):
        for x, a in zip(seqs, auds):
            acc["speed"].append(mean_speed(x))
            acc["amplitude"].append(gesture_amplitude(x))
            acc["arm_amplitude"].append(gesture_amplitude(x, ARM_COLUMNS))
            acc["jitter"].append(jitter_share(x))
            acc["beat"].append(beat_consistency(x, a))
    return {k: float(np.mean(v)) for k, v in acc.items()}


def real_reference(ctx: QualityContext) -> dict:
    """``{"sra": ceiling, "speed", "amplitude", "arm_amplitude", "jitter", "beat", "speakers", "chance", "trace",
    "trace_speaker"}`` of the real evaluation motion (``trace``: :func:`_trace` of the first person's first
    evaluation segment, ``trace_speaker`` its speaker)."""
    people = ctx.test_set.people
    stats = _motion_stats([p.eval_motion for p in people], [p.eval_audio for p in people])
    return {"sra": ctx.space.ceiling(), **stats, "speakers": len(people), "chance": ctx.test_set.chance,
            "trace": _trace(people[0].eval_motion[0]), "trace_speaker": people[0].name}


#: The bar a fast sampler must meet against DDPM-500, both ways: it must *reproduce* the reference, so
#: FGD, mean speed and arm amplitude within 10 % either way and SRA within 3 points either way (a setting
#: 19 points better on SRA than DDPM-500 samples another distribution; faster motion can be jitter).
BAR = {"fgd_rel": 0.10, "sra_points": 3.0, "speed_rel": 0.10, "amplitude_rel": 0.10}


def bar_check(row: dict, ref: dict, bar: dict = BAR) -> dict:
    """How ``row`` compares with the reference row ``ref`` (DDPM-500) and whether it meets ``bar``.

    ``fgd_ratio``, ``speed_ratio`` and ``amplitude_ratio`` (arm amplitude): row / reference;
    ``sra_points``: row − reference in percentage points; ``passes``: each ratio within its
    relative bound either way and SRA within ``sra_points`` either way (a missing value fails).
    """
    def ratio(k):
        return row[k] / ref[k] if row.get(k) is not None and ref.get(k) else None

    fgd, speed, amp = ratio("fgd"), ratio("speed"), ratio("arm_amplitude")
    pts = 100.0 * (row["sra"] - ref["sra"]) if row.get("sra") is not None and ref.get("sra") is not None else None
    ok = (fgd is not None and abs(fgd - 1.0) <= bar["fgd_rel"] and speed is not None
          and abs(speed - 1.0) <= bar["speed_rel"] and amp is not None and abs(amp - 1.0) <= bar["amplitude_rel"]
          and pts is not None and abs(pts) <= bar["sra_points"])
    return {"fgd_ratio": fgd, "sra_points": pts, "speed_ratio": speed, "amplitude_ratio": amp, "passes": bool(ok)}


#: Issue #20's bar for a distilled sampler against its teacher's DDPM-500 (the rows of
#: :func:`cospeech.benchmark.curves.snapshot_row`): arm amplitude, mean speed, FGD and speech-motion r within
#: 10 % either way, SRA within 3 points either way, and a jitter share at most 1.5x the reference's.
DISTILL_BAR = {"arm_amplitude": 0.10, "speed": 0.10, "fgd": 0.10, "coupling_r": 0.10, "sra_points": 3.0,
               "jitter_max": 1.5}


def distill_bar_check(row: dict, ref: dict, bar: dict = DISTILL_BAR) -> dict:
    """``{metric: (value / reference, within the bar)}`` of :data:`DISTILL_BAR`; ``"sra"``: (row − reference
    in points, within); ``"jitter"``: (ratio, at most ``jitter_max``).  Metrics the row lacks are left out."""
    rel = {k: tol for k, tol in bar.items() if k not in ("sra_points", "jitter_max")}
    out = {k: (row[k] / ref[k], abs(row[k] / ref[k] - 1) <= tol) for k, tol in rel.items() if k in row}
    if "sra" in row:
        pts = 100 * (row["sra"] - ref["sra"])
        out["sra"] = (pts, abs(pts) <= bar["sra_points"] + 1e-9)
    out["jitter"] = (row["jitter"] / ref["jitter"], row["jitter"] <= bar["jitter_max"] * ref["jitter"])
    return out


def setting_name(row: dict) -> str:
    """``"ddim-10"``, ``"ddim-20 η=1"``, ``"ddpm-500"`` (+ `` bf16``) of a quality row or setting."""
    eta = row.get("eta") or 0.0
    return (f"{row['sampler']}-{row['steps']}" + (f" η={eta:g}" if eta else "")
            + (f" {row['precision']}" if row.get("precision", "fp32") != "fp32" else ""))


def sampler_quality(ctx: QualityContext, settings: list[tuple[str, int | None, str, str]], *, seeds: int,
                    say: Callable[[str], None], etas: tuple[float, ...] = (0.0,)) -> list[dict]:
    """One row per (sampler, steps, precision, η) (see the module doc), DDPM-500 fp32 first, every
    setting on the same seeds.  The backend does not change the numbers (compiled = eager up to
    float rounding), so each (sampler, steps, precision) is scored once, eagerly.  ``etas``: DDIM's
    η values (each DDIM setting is scored once per η; the other samplers have none)."""
    from ..eval.metrics import frechet_distance_of
    from ..eval.protocol import windows_of

    order = [("ddpm", None, "fp32", 0.0)] + list(dict.fromkeys(
        (*s[:3], float(e)) for s in settings if s[0] != "ddpm" for e in (etas if s[0] == "ddim" else (0.0,))))
    audios = [p.eval_audio for p in ctx.test_set.people]
    ref_latents: dict[int, np.ndarray] = {}
    rows = []
    for sampler, steps, precision, eta in order:
        acc: dict[str, list[float]] = {k: [] for k in ("fgd", "fgd_to_ddpm", "sra", *MOTION_KEYS)}
        secs = wins = 0
        trace = None
        for seed in range(seeds):
            seqs, dt, nw = _generate(ctx, sampler, steps, seed, precision, eta)
            secs, wins = secs + dt, wins + nw
            if seed == 0:
                trace = _trace(seqs[0][0])
            w = np.concatenate([windows_of(s, STRIDE) for s in seqs])
            lat = ctx.fgd.latents(w)
            acc["fgd"].append(frechet_distance_of(ctx.real_latents, lat))
            if sampler == "ddpm":
                ref_latents[seed] = lat
            else:
                acc["fgd_to_ddpm"].append(frechet_distance_of(ref_latents[seed], lat))
            acc["sra"].append(ctx.space.score(ctx.space.embed_sequences(seqs))["sra"])
            for k, v in _motion_stats(seqs, audios).items():
                acc[k].append(v)
        row = {"sampler": sampler, "steps": ctx.train_steps if steps is None else int(steps), "precision": precision,
               "eta": eta,
               **{k: (float(np.mean(v)) if v else None) for k, v in acc.items()},
               "s_per_window": secs / max(wins, 1), "seeds": seeds, "windows": int(len(w)),
               "reference": sampler == "ddpm", "trace": trace, "smooth": DEFAULT_SMOOTH}
        row["bar"] = None if row["reference"] else bar_check(row, rows[0])
        say(f"quality {setting_name(row):22s}: FGD {row['fgd']:.3g}, SRA {100 * row['sra']:.1f} %, "
            f"speed {row['speed']:.4f}, amplitude {row['amplitude']:.4f}, jitter {row['jitter']:.3f}, beat {row['beat']:.3f}"
            + ("" if row["bar"] is None else f" ({'meets' if row['bar']['passes'] else 'misses'} the bar)"))
        rows.append(row)
    return rows


def bar_summary(rows: list[dict], bar: dict = BAR) -> dict:
    """``{"bar", "passing": [setting...], "fastest_passing": setting | None}`` over ``rows``' ``bar`` checks.

    A setting is ``{"sampler", "steps", "precision", "eta"}``; the fastest is the one with the fewest steps (the
    cost of a window is steps × one batched forward), ties broken by the measured seconds per window.
    """
    ok = sorted((r for r in rows if (r.get("bar") or {}).get("passes")), key=lambda r: (r["steps"], r["s_per_window"]))
    settings = [{k: r.get(k, 0.0) for k in ("sampler", "steps", "precision", "eta")} for r in ok]
    return {"bar": dict(bar), "passing": settings, "fastest_passing": settings[0] if settings else None}

