"""The demo pipeline: every stage of the paper on the synthetic world, cached.

Stages (each reported as it runs):

1. world — synthesise (or reuse) the co-speech world (with the shipped
   models: only its unseen test people, the same people as in the full world
   of that seed);
2. models — the models shipped with the package (:mod:`cospeech.pretrained`,
   no training), or, with settings that train (``--retrain``, ``--quick``):
   the prior, the CE style encoder, the joint refinement (encoder + adapter,
   prior frozen), the FGD autoencoder and the human and robot SRA judges,
   then g_s chosen on the world's validation people (``model``:
   ``cospeech tune-guidance``); each run is cached under ``OUT/<name>/`` with
   a content key (world, recipe, settings, upstream runs), so a second demo
   reuses it;
3. styles — enroll every unseen test speaker (one forward pass each);
4. videos — for one unseen speaker: own-voice and TTS generation, a grid
   real / ours / wrong / prior, and the NAO robot video;
5. evaluation — the paper's protocol (main table, TTS, g_s sweep, robot),
   written as ``metrics.json``, ``report.md``, ``report.html``, ``figures/``.

With ``ablations=True`` (``cospeech demo --ablations``) stage 2 also trains
the runs of the encoder-selection and ablation tables (``encoders/``,
``ablation/``: :func:`train_ablation_runs`) and stage 5 adds both tables.

``OUT/model`` is the personalized run with its tuned g_s, usable as
``--model`` by ``enroll``, ``generate`` and ``robot play``.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .. import FPS, SAMPLE_RATE
from ..config import ddim_eta_options
from ..errors import UserError
from ..data.world import WorldPreset
from .settings import VAL_PEOPLE, DemoSettings

KEY_FILE = "demo_key.json"
#: in a run directory while its training is under way: the cache key it was started for
PENDING_FILE = "demo_pending.json"


def say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _key(*parts) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:16]


def cached_run(out: Path, name: str, key: str, make: Callable[[Path], object], *, what: str = "trained") -> Path:
    """``make(out/name)`` (a training or tuning call) unless a run with ``key`` is there; returns the run.

    A training run (``what="trained"``) that was interrupted is *kept* when it was started for the
    same ``key`` (``PENDING_FILE``): ``make`` trains with ``resume=True`` (the demo's
    :class:`~cospeech.training.runs.RunOptions`), so a killed ``cospeech demo --retrain`` continues from
    each run's last checkpoint instead of starting over.  Anything else in the way is removed.
    """
    run = out / name
    stamp = run / KEY_FILE
    if stamp.is_file() and json.loads(stamp.read_text()).get("key") == key and (run / "model.safetensors").is_file():
        say(f"      {name}: cached ({key})")
        return run
    pending = run / PENDING_FILE
    keep = (what == "trained" and not stamp.is_file() and pending.is_file()
            and json.loads(pending.read_text()).get("key") == key)
    if run.exists() and not keep:
        shutil.rmtree(run)
    if keep:
        say(f"      {name}: resuming the interrupted run ({key})")
    run.parent.mkdir(parents=True, exist_ok=True)
    if what == "trained":
        run.mkdir(exist_ok=True)
        pending.write_text(json.dumps({"key": key}))
    t0 = time.time()
    make(run)
    pending.unlink(missing_ok=True)
    stamp.write_text(json.dumps({"key": key, "seconds": round(time.time() - t0, 1)}))
    say(f"      {name}: {what} in {time.time() - t0:.0f} s")
    return run


def _load() -> float | None:
    try:
        return round(os.getloadavg()[0], 2)
    except (AttributeError, OSError):  # (no load average on this platform)
        return None


def _timing_conditions(load_at_start: float | None) -> dict:
    """What the demo's wall time depends on: torch's threads, the CPUs, and the 1-min load average at
    the start and the end (a load above the threads means other jobs shared the CPUs)."""
    import torch
    return {"torch_threads": torch.get_num_threads(), "cpus": os.cpu_count(), "load_at_start": load_at_start,
            "load_at_end": _load()}


def _flags(options: dict) -> list[str]:
    """Run options as the ``cospeech train`` flags they stand for (``{"max_steps": 700}`` -> ``--max-steps 700``)."""
    return [a for k, v in options.items() for a in (f"--{k.replace('_', '-')}", str(v))]


def _sets(overrides) -> list[str]:
    return [a for o in overrides for a in ("--set", o)]


def build_world(out: Path, s: DemoSettings, seed: int, *, quiet: bool, name: str = "world",
                preset: str | WorldPreset | None = None, stage: str = "[1/5] ") -> tuple[Path, str]:
    """``OUT/<name>``: the world ``preset`` (default: the settings') of ``seed``, reused when its key matches."""
    from ..data.corpus import INDEX
    from ..data.world import make_world

    preset = s.world if preset is None else preset
    world = out / name
    wkey = _key("world", preset if isinstance(preset, str) else preset.__dict__, seed)
    stamp = world / KEY_FILE
    if (world / INDEX).is_file() and stamp.is_file() and json.loads(stamp.read_text())["key"] == wkey:
        say(f"{stage}reusing the world at {world}")
    else:
        if world.exists():
            shutil.rmtree(world)
        say(f"{stage}synthesising the world -> {world}")
        make_world(world, preset=preset, seed=seed, progress=not quiet)
        stamp.write_text(json.dumps({"key": wkey}))
    return world, wkey


def val_worlds(out: Path, s: DemoSettings, seed: int, *, quiet: bool) -> list[tuple[Path, str]]:
    """``OUT/world+<k>``: the ``val`` people (and nobody else) of the world ``seed + k`` for each k of
    ``s.tune_worlds``, with their keys: they join the choice of the operating point."""
    return [build_world(out, s, seed + k, quiet=quiet, name=f"world+{k}", preset=VAL_PEOPLE, stage="  ")
            for k in s.tune_worlds]


def shipped_runs() -> dict[str, Path]:
    """The models shipped with the package, by the names the stages use (hash-checked)."""
    from .. import pretrained

    say("[2/5] using the shipped models (no training; `cospeech models list`)")
    missing = [n for n in ("model", "prior", "fgd", "judge", "judge_robot") if n not in pretrained.available()]
    if missing:
        raise UserError(f"this cospeech ships no {', '.join(missing)} model(s); run `cospeech demo --retrain`")
    return {n: pretrained.path(n) for n in ("model", "prior", "fgd", "judge", "judge_robot")}


def train_models(out: Path, world: Path, wkey: str, s: DemoSettings, *, quiet: bool,
                 seed: int = 0) -> dict[str, Path]:
    from ..config import build_config, sampling_choice
    from ..eval.tuning import tune_guidance
    from ..training import runs as T

    say(f"[2/5] training the models ({s.name} recipe; cached by content)")
    sets = _sets(s.model_overrides)  # cache keys: the ``cospeech train`` options each run stands for
    ep = s.epochs

    def args(name: str) -> list[str]:  # the recipe's length: epochs, then its own extra options
        return ["--epochs", str(ep[name]), *_flags(s.train_args.get(name, {}))]

    def opts(name: str) -> T.RunOptions:
        # resume=True: a run directory left by an interrupted demo with the same key continues (cached_run)
        return T.RunOptions(quiet=quiet, resume=True, **s.train_args.get(name, {}))

    data = str(world)
    cfg = build_config(overrides=list(s.model_overrides))
    runs: dict[str, Path] = {}
    k_prior = _key(wkey, "prior", sets, args("prior"))
    runs["prior"] = cached_run(out, "prior", k_prior, lambda run: T.train_prior(
        cfg, data, str(run), epochs=ep["prior"], opts=opts("prior")))
    k_enc = _key(wkey, "encoder", sets, ep["encoder"])
    runs["encoder"] = cached_run(out, "encoder", k_enc, lambda run: T.train_encoder(
        cfg, data, str(run), epochs=ep["encoder"], opts=opts("encoder")))
    refine_overrides = [*s.model_overrides, *s.refine_overrides]
    k_refined = _key(k_prior, k_enc, "refine", _sets(refine_overrides), args("refine"))
    runs["refined"] = cached_run(out, "refined", k_refined, lambda run: T.train_refine(
        build_config(overrides=refine_overrides), data, str(run), prior=str(runs["prior"]),
        encoder=str(runs["encoder"]),
        epochs=ep["refine"], opts=opts("refine")))
    runs["fgd"] = cached_run(out, "fgd", _key(wkey, "fgd", sets, ep["fgd"]), lambda run: T.train_fgd(
        cfg, data, str(run), epochs=ep["fgd"], opts=opts("fgd")))
    # judges get their own seed, so their weights are independent of the style encoder's
    judge_overrides = [*s.model_overrides, "train.seed=1001"]
    jsets, jcfg = _sets(judge_overrides), build_config(overrides=judge_overrides)
    runs["judge"] = cached_run(out, "judge", _key(wkey, "judge", jsets, ep["judge"]), lambda run: T.train_judge(
        jcfg, data, str(run), space="human", epochs=ep["judge"], opts=opts("judge")))
    runs["judge_robot"] = cached_run(out, "judge_robot", _key(wkey, "judge_robot", jsets, ep["judge_robot"]),
                                     lambda run: T.train_judge(jcfg, data, str(run), space="robot",
                                                               epochs=ep["judge_robot"], opts=opts("judge_robot")))
    # OUT/model: refined with g_s chosen on its held-out identities
    steps, eta = sampling_choice(s.sampler, s.steps if s.sampler != "ddpm" else None, s.eta)
    tune_args = ["--grid", ",".join(f"{g:g}" for g in s.tune_grid), "--seeds", str(s.tune_seeds),
                 "--sampler", s.sampler, "--eta", f"{s.eta:g}", *(("--steps", str(s.steps)) if s.sampler != "ddpm" else ())]
    if s.tune_g_a_grid is not None:  # (only then: the cache keys of runs tuned without it stay as they were)
        tune_args += ["--g-a-grid", ",".join(f"{a:g}" for a in s.tune_g_a_grid)]
    if s.tune_scale_tolerance is not None:
        tune_args += ["--scale-tolerance", f"{s.tune_scale_tolerance:g}"]
    if s.tune_coupling_floor is not None:
        tune_args += ["--coupling-floor", f"{s.tune_coupling_floor:g}"]
    if s.tune_jitter_ceiling is not None:
        tune_args += ["--jitter-ceiling", f"{s.tune_jitter_ceiling:g}"]
    if s.tune_max_eval_seconds is not None:
        tune_args += ["--max-eval-seconds", f"{s.tune_max_eval_seconds:g}"]
    also = val_worlds(out, s, seed, quiet=quiet)
    for _, key in also:
        tune_args += ["--also-data", key]
    k_tune = _key(k_refined, *(json.loads((runs[n] / KEY_FILE).read_text())["key"]
                               for n in ("fgd", "judge", "judge_robot")), "tune", tune_args)
    tick = (lambda m: None) if quiet else (lambda m: say(f"  {m}"))

    def tune(run: Path) -> None:
        res = tune_guidance(str(runs["refined"]), data, str(run), fgd=str(runs["fgd"]), judge=str(runs["judge"]),
                            robot_judge=str(runs["judge_robot"]), grid=s.tune_grid, seeds=s.tune_seeds,
                            sampler=s.sampler, steps=steps, eta=eta, g_a_grid=s.tune_g_a_grid,
                            scale_tolerance=s.tune_scale_tolerance, coupling_floor=s.tune_coupling_floor,
                            jitter_ceiling=s.tune_jitter_ceiling, max_eval_seconds=s.tune_max_eval_seconds,
                            also_data=[str(w) for w, _ in also], say=tick)
        tick(f"{run}: g_a = {res['g_a']:g}, g_s = {res['g_s']:g} (previous {res['previous_g_a']:g}, "
             f"{res['previous_g_s']:g})")

    runs["model"] = cached_run(out, "model", k_tune, tune, what="tune-guidance")
    return runs


def train_ablation_runs(out: Path, world: Path, wkey: str, runs: dict[str, Path], s: DemoSettings, *,
                        quiet: bool) -> None:
    """The runs of the encoder-selection and ablation tables (``--ablations``), cached like the others.

    ``encoders/{tcn,gru}``: CE warm-ups with the other two architectures
    (attention is ``encoder``); ``ablation/frozen_ce``: refinement with E_φ
    frozen; ``ablation/{det,vae}_scratch``: joint refinement from a random
    (deterministic / VAE) E_φ; ``ablation/lora/<speaker>``: per-user LoRA on
    each primary (mocap) test speaker's enrollment motion.  "ours" is ``model``.
    """
    from ..config import build_config
    from ..data.corpus import Corpus
    from ..training import runs as T

    say("[2b/5] training the encoder-selection and ablation runs (--ablations)")
    sets = _sets(s.model_overrides)
    data = str(world)
    cfg = build_config(overrides=list(s.model_overrides))
    ep = s.epochs
    quiet_opts = T.RunOptions(quiet=quiet, resume=True)  # (an interrupted run of the same key continues)
    for kind in ("tcn", "gru"):
        cached_run(out, f"encoders/{kind}", _key(wkey, "encoder", kind, sets, ep["encoder"]),
                   lambda run, kind=kind: T.train_encoder(cfg, data, str(run), kind=kind, epochs=ep["encoder"],
                                                          opts=quiet_opts))
    refine_overrides = [*s.model_overrides, *s.refine_overrides]
    rsets, rcfg = _sets(refine_overrides), build_config(overrides=refine_overrides)
    k_prior, k_enc = (json.loads((runs[n] / KEY_FILE).read_text())["key"] for n in ("prior", "encoder"))
    variants = {"frozen_ce": dict(encoder=str(runs["encoder"]), freeze_encoder=True),
                "det_scratch": dict(encoder="scratch"),
                "vae_scratch": dict(encoder="scratch", variational=True)}
    for name, extra in variants.items():
        cached_run(out, f"ablation/{name}", _key(k_prior, k_enc, "refine", name, rsets, ep["refine"]),
                   lambda run, extra=extra: T.train_refine(rcfg, data, str(run), prior=str(runs["prior"]),
                                                           epochs=ep["refine"], opts=quiet_opts, **extra))
    for spk in Corpus(world).speakers(split="test", domain="mocap"):
        cached_run(out, f"ablation/lora/{spk}", _key(k_prior, "lora", spk, sets, ep["lora"]),
                   lambda run, spk=spk: T.train_lora(cfg, data, str(run), prior=str(runs["prior"]), speaker=spk,
                                                     split="test", epochs=ep["lora"], opts=quiet_opts))


def enroll_speakers(out: Path, world: Path, model: Path) -> dict[str, Path]:
    from ..data.corpus import Corpus
    from ..enrollment import enroll_style
    from ..style import save_style

    say("[3/5] enrolling every unseen test speaker (one forward pass each)")
    corpus = Corpus(world)
    styles_dir = out / "styles"
    styles_dir.mkdir(exist_ok=True)
    styles = {}
    for spk in corpus.speakers(split="test"):
        clip = next(corpus.clips(split="test", speaker=spk))
        style = enroll_style(model, f"{world}::{clip.id}", speaker=spk)
        styles[spk] = save_style(styles_dir / f"{spk}.style.npz", style)
    return styles


def make_videos(out: Path, world: Path, runs: dict[str, Path], styles: dict[str, Path], s: DemoSettings,
                *, quiet: bool) -> dict[str, str]:
    from ..data.corpus import Corpus
    from ..generation import load_generator
    from ..io import save_motion, save_trajectory
    from ..render import render_video
    from ..robot import retarget
    from ..robot.render_robot import render_trajectory
    from ..tts import DEFAULT_TTS_VOICES, speak

    say("[4/5] generating for own-voice and TTS speech, rendering the grid and the robot")
    corpus = Corpus(world)
    vdir = out / "videos"
    vdir.mkdir(exist_ok=True)
    mocap = corpus.speakers(split="test", domain="mocap")
    target, other = mocap[0], mocap[1]
    clips = list(corpus.clips(split="test", speaker=target))
    clip = clips[-1]  # a clip not used for enrollment
    n = min(int(s.video_seconds * FPS), clip.n_frames)
    audio = np.asarray(clip.audio[:int(round(n / FPS * SAMPLE_RATE))])
    real = np.asarray(clip.dirvec[:n])
    kw = dict(sampler=s.sampler, steps=s.steps, seed=0, sampler_options=ddim_eta_options(s.eta, s.sampler))
    ours_gen = load_generator(runs["model"], styles[target], **kw)
    ours = ours_gen.generate(audio)
    wrong = load_generator(runs["model"], styles[other], **kw).generate(audio)
    prior_motion = load_generator(runs["prior"], **kw).generate(audio)
    for name, m in (("real", real), ("ours", ours), ("wrong", wrong), ("prior", prior_motion)):
        save_motion(vdir / f"{target}_{name}.npz", m, fps=FPS, audio=audio, sr=SAMPLE_RATE)
    grid = vdir / f"{target}_grid.mp4"
    render_video([real, ours, wrong, prior_motion], grid,
                 labels=["real", "ours", f"wrong ({other})", "prior"], audio=audio, sr=SAMPLE_RATE,
                 title=f"unseen speaker {target}: same speech", progress=not quiet)
    # TTS speech in one of the paper's five synthetic voices
    tts_audio, _ = speak("Thanks for coming today. Let me show you how this works, step by step.",
                         DEFAULT_TTS_VOICES[0])
    tts_motion = ours_gen.generate(tts_audio)
    save_motion(vdir / f"{target}_tts.npz", tts_motion, fps=FPS, audio=tts_audio, sr=SAMPLE_RATE)
    traj = retarget(ours, check=False)  # generated motion is in the TED frame by construction
    save_trajectory(vdir / f"{target}_ours_nao.json", traj)
    robot = vdir / f"{target}_robot.mp4"
    render_trajectory(traj, robot, human=ours, audio=audio, sr=SAMPLE_RATE, progress=not quiet)
    return {"grid": str(grid), "robot": str(robot), "speaker": target, "wrong_style": other}


def run_demo(out: str | Path, s: DemoSettings, *, seed: int = 0, quiet: bool = False,
             ablations: bool = False) -> dict:
    """Every stage into ``out`` (see the module doc); ``ablations``: also train the encoder-selection
    and ablation runs and add those two tables to the evaluation.  Returns the metrics."""
    from ..data.corpus import Corpus
    from ..eval.protocol import EvalConfig, EvalModels
    from ..eval.report import write_report
    from ..eval.runner import run_evaluation

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0, load_at_start = time.time(), _load()
    world, wkey = build_world(out, s, seed, quiet=quiet)
    if ablations and s.shipped:
        raise UserError("--ablations trains the ablation runs from the demo's own prior and encoder: "
                        "add --retrain (or --quick)")
    runs = shipped_runs() if s.shipped else train_models(out, world, wkey, s, quiet=quiet, seed=seed)
    sections, ablation_s = s.sections, None
    if ablations:
        t_abl = time.time()
        train_ablation_runs(out, world, wkey, runs, s, quiet=quiet)
        sections, ablation_s = sections + ",encoders,ablation", round(time.time() - t_abl, 1)
    styles = enroll_speakers(out, world, runs["model"])
    videos = make_videos(out, world, runs, styles, s, quiet=quiet)
    say(f"[5/5] evaluating ({sections}; {s.seeds} seeds, {s.sampler}-{s.steps}" + (f" η={s.eta:g})" if s.eta else ")"))
    from ..checkpoint import read_info
    from ..eval.protocol import sweep_around
    sweep = s.sweep or sweep_around(read_info(runs["model"]).config.diffusion.g_s)
    cfg = EvalConfig(seeds=tuple(range(s.seeds)), sampler=s.sampler, steps=s.steps, eta=s.eta,
                     max_eval_seconds=s.max_eval_seconds, sweep=sweep)
    models = EvalModels.from_dir(out)
    if s.shipped:
        models = EvalModels(**{k: str(runs[n]) for k, n in (("model", "model"), ("prior", "prior"), ("fgd", "fgd"),
                                                             ("judge", "judge"), ("robot_judge", "judge_robot"))})
    metrics = run_evaluation(models, Corpus(world), seeds=cfg.seeds, only=sections,
                             sampler=s.sampler, steps=s.steps, config=cfg, progress=not quiet, log=say)
    op = read_info(runs["model"]).extra.get("operating_point") or {}
    metrics["demo"] = {"settings": s.name, "seed": seed, "videos": videos, "shipped": s.shipped,
                       "operating_point": {k: op.get(k) for k in ("g_a", "previous_g_a", "g_s", "previous_g_s", "speakers",
                                                                  "curve")},
                       "seconds": round(time.time() - t0, 1), "ablations": ablations,
                       "ablation_training_s": ablation_s, "timing": _timing_conditions(load_at_start)}
    write_report(metrics, out)
    return metrics
