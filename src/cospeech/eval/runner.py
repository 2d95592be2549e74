"""Run the whole evaluation (paper §V) and return ``metrics`` (the ``metrics.json`` dict).

:func:`run_evaluation` computes, per generation seed (mean ± s.d. over
seeds is the report's business), with SRA a fraction in [0, 1] and FGD in
the autoencoder's latent units::

    main.<set>     chance; ceiling.sra (real motion; the same every seed: no
                   noise); prior.{sra, fgd}; wrong.{sra, owner, fgd}; ours.{sra, fgd}
    main.tts       chance; ours.sra; wrong.{sra, owner}   (primary set's
                   speakers and prototypes; TTS speech; macro-average over voices;
                   per_voice and voices as extra keys)
    robot          the primary set in NAO joint space (robot judge): chance,
                   ceiling, prior, wrong (+ owner), ours; SRA only
    sweep.<set>.<g_s>   {sra, fgd} for each g_s of the sweep; sweep_prior.<set>.fgd
    ablation.<name>     {sra, fgd} on the primary set (ours: the main model)
    encoders.<name>     nearest-prototype identification accuracy of real
                        evaluation windows of unseen people (primary set), no
                        seeds; encoders_detail.<name>.<set> for every set
    stats.{real, prior, ours}   mean speed (‖Δx‖ / frame), amplitude and
                        arm_amplitude (per-window temporal s.d., all 126 / the
                        12 arm coordinates: :func:`~.metrics.gesture_amplitude`),
                        jitter (share of the power above 2 Hz:
                        :func:`~.metrics.jitter_share`), jerk (‖Δ³x‖), beat consistency, L1 diversity on the
                        primary set (mean over sequences and seeds);
                        ours.latency_s_per_window
    config, version, test_sets (the data split), skipped, elapsed_s

The dict is JSON-ready (lists, floats; a NaN, e.g. SRA of no windows, is None).

Seed loop outermost, so only one seed's generated motion is held at a time.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, replace
from typing import Any

import numpy as np

from .. import FPS, SAMPLE_RATE, __version__
from ..config import DiffusionConfig
from ..errors import UserError
from ..timebase import WINDOW
from .conditions import Space, enroll_jitters, enroll_styles, fgd_of, generate_for, load_models
from .protocol import (ABLATIONS, DEFAULT_SECTIONS, SECTIONS, EvalConfig, EvalModels, build_test_set, sweep_key,
                       windows_of)
from .sra import derangement


def resolve_sections(only: str | Sequence[str] | None, models: EvalModels) -> tuple[str, ...]:
    """The sections to run, in :data:`SECTIONS` order (default: main, tts, sweep, robot, and
    encoders / ablation when their models are given)."""
    if only is None:
        want = set(DEFAULT_SECTIONS) | ({"encoders"} if models.encoders else set()) | (
            {"ablation"} if models.ablation else set())
    else:
        items = [s.strip() for s in (only.split(",") if isinstance(only, str) else only) if s.strip()]
        bad = [s for s in items if s not in SECTIONS]
        if bad or not items:
            raise UserError(f"unknown section(s) {', '.join(bad) or '(none)'}; choose from {', '.join(SECTIONS)}")
        want = set(items)
    return tuple(s for s in SECTIONS if s in want)


def _mean(xs) -> float:
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return float(np.mean(xs)) if xs else float("nan")


class _Stats:
    """Accumulates per-sequence motion statistics of one condition."""

    def __init__(self):
        self.v = {"speed": [], "amplitude": [], "arm_amplitude": [], "jitter": [], "jerk": [], "beat": [],
                  "diversity": [], "speech_r": [], "speech_r_within": [], "pause_ratio": []}
        self.r_ci: list[list[float]] = []  # per added set (seed): the 95 % interval of speech_r
        self.secs = self.wins = 0.0

    def add(self, seqs_per_person, audios_per_person, stride: int) -> None:
        from ..skeleton import ARM_COLUMNS
        from .metrics import (beat_consistency, gesture_amplitude, jerk, jitter_share, l1_diversity, mean_speed,
                              speech_motion_coupling)
        pairs = [(x, a) for seqs, auds in zip(seqs_per_person, audios_per_person) for x, a in zip(seqs, auds)]
        if sum(len(x) // 15 for x, _ in pairs) >= 3:  # the speech drives the motion: arm speed vs speech energy
            c = speech_motion_coupling([x for x, _ in pairs], [a for _, a in pairs], ARM_COLUMNS)
            self.v["speech_r"].append(c["r"])
            self.v["speech_r_within"].append(c["r_within"])
            self.r_ci.append(c["r_ci95"])
            self.v["pause_ratio"].append(c["pause_ratio"])
        for seqs, auds in zip(seqs_per_person, audios_per_person):
            for x, a in zip(seqs, auds):
                self.v["speed"].append(mean_speed(x))
                self.v["amplitude"].append(gesture_amplitude(x))
                self.v["arm_amplitude"].append(gesture_amplitude(x, ARM_COLUMNS))
                self.v["jitter"].append(jitter_share(x))
                self.v["jerk"].append(jerk(x))
                self.v["beat"].append(beat_consistency(x, a))
        w = np.concatenate([windows_of(s, stride) for s in seqs_per_person])
        if len(w) >= 2:
            self.v["diversity"].append(l1_diversity(w))

    def result(self) -> dict:
        out = {k: _mean(v) for k, v in self.v.items()}
        if self.r_ci:  # the first seed's interval: the spread of r over people, which more seeds do not shrink
            out["speech_r_ci95"] = self.r_ci[0]
        if self.wins:
            out["latency_s_per_window"] = self.secs / self.wins
        return out


def _config(cfg: EvalConfig, seeds, sampler, steps) -> EvalConfig:
    over: dict = {}
    if seeds is not None:
        one = isinstance(seeds, (int, np.integer))
        over["seeds"] = tuple(range(int(seeds))) if one else tuple(int(s) for s in seeds)
    if sampler is not None and sampler != cfg.sampler:
        # another sampler: its own default steps and η unless given
        over.update(sampler=sampler, steps=None, eta=None)
    if steps is not None:
        over["steps"] = int(steps)
    return replace(cfg, **over) if over else cfg


class _Evaluation:
    """One evaluation: fixed inputs (test sets, styles, prototypes, real latents) and the metrics being filled."""

    def __init__(self, models: EvalModels, corpus, sections, cfg: EvalConfig, progress: bool, say) -> None:
        self.cfg, self.sections, self.say, self.corpus = cfg, sections, say, corpus
        want = set(sections)
        self.sets, self.skipped = {}, {}
        for d in cfg.domains:  # no special cases: every speaker of the split, per domain
            n = len(corpus.speakers(split=cfg.split, domain=d))
            if n < 2:
                self.skipped[d] = f"{n} speaker(s) in split {cfg.split!r}; SRA needs at least 2 candidates"
                continue
            self.sets[d] = build_test_set(corpus, d, split=cfg.split, max_eval_seconds=cfg.max_eval_seconds)
        P = self.P = cfg.primary
        if P not in self.sets:
            raise UserError(f"{corpus.path}: the primary test set {P!r} is unusable ({self.skipped.get(P)})")
        say("test sets: " + ", ".join(f"{d} ({len(ts.people)} people)" for d, ts in self.sets.items()))
        L = self.L = load_models(models, sections, self.sets[P].names, cfg)
        dcfg = (L.model.info.config.diffusion if L.model is not None and L.model.info is not None
                else DiffusionConfig())
        self.g_a = cfg.g_a if cfg.g_a is not None else dcfg.g_a
        self.g_s = cfg.g_s if cfg.g_s is not None else dcfg.g_s
        self.perms = {d: derangement(len(ts.people), cfg.derangement_seed) for d, ts in self.sets.items()}
        self.human = list(self.sets) if want & {"main", "sweep"} else []
        self.gen_domains = self.human or ([P] if "robot" in want else [])
        self.styles = {d: enroll_styles(L.model, self.sets[d])
                       for d in set(self.gen_domains) | ({P} if "tts" in want else set())}
        # each person's enrollment jitter (the matched smoothing of their generated windows), model-free
        self.jitters = {d: enroll_jitters(ts) for d, ts in self.sets.items()}
        say("prototypes and real-motion embeddings")
        judged = set(self.human) | ({P} if want & {"tts", "ablation"} else set())
        self.spaces = {d: Space(L.judge, self.sets[d], stride=cfg.stride) for d in judged} if L.judge else {}
        self.rspace = Space(L.robot_judge, self.sets[P], stride=cfg.stride) if "robot" in want else None
        fgd_sets = set(self.human) | ({P} if "ablation" in want else set())
        self.real_lat = {d: L.fgd.latents(np.concatenate([p.eval_windows(cfg.stride) for p in self.sets[d].people]))
                         for d in fgd_sets} if L.fgd else {}
        self.tts_audio, self.tts_text = {}, None
        if "tts" in want:
            from ..data.sentences import SentenceGenerator
            from ..tts import speak
            self.tts_text = SentenceGenerator(cfg.tts_text_seed).paragraph(cfg.tts_sentences)
            self.tts_audio = {v: speak(self.tts_text, v)[0] for v in cfg.tts_voices}
            short = [v for v, a in self.tts_audio.items() if len(a) * FPS < WINDOW * SAMPLE_RATE]
            if short:
                raise UserError(f"TTS speech of voice(s) {', '.join(short)} is shorter than one {WINDOW}-frame "
                                "window; use more tts_sentences")
        names = [n for n in ABLATIONS if n in L.ablation] + [n for n in L.ablation if n not in ABLATIONS]
        if "ablation" in want and "ours" not in L.ablation and L.model is not None:
            names.insert(sum(n in L.ablation for n in ABLATIONS[:3]), "ours")  # ours = the main model
        self.abl_names = names
        self.abl_run = [n for n in names if not (n == "ours" and "ours" not in L.ablation and "main" in want)]
        segs = {d: sum(len(p.eval_audio) for p in ts.people) for d, ts in self.sets.items()}
        per_seed = (sum(segs[d] * len(self.conditions(d)) for d in self.gen_domains)
                    + len(self.sets[P].people) * len(self.tts_audio) + segs[P] * len(self.abl_run))
        from tqdm import tqdm
        self.bar = tqdm(total=per_seed * len(cfg.seeds), desc="evaluate", unit="gen", disable=not progress,
                        leave=False)
        self.M = self._skeleton()
        self.stats = {"prior": _Stats(), "ours": _Stats()}

    def conditions(self, d: str) -> list[tuple[str, float | None]]:
        """(name, g_s) generated per seed on test set ``d``: prior, wrong, ours, the other sweep values."""
        want, g_s, robot = set(self.sections), self.g_s, "robot" in self.sections and d == self.P
        c = [("prior", None)]
        if "main" in want or robot:
            c.append(("wrong", g_s))
        if "main" in want or robot or ("sweep" in want and g_s in self.cfg.sweep):
            c.append(("ours", g_s))
        if "sweep" in want:
            c += [(sweep_key(g), float(g)) for g in self.cfg.sweep if g != g_s]
        return c

    def _skeleton(self) -> dict:
        want, n, P, sets = set(self.sections), len(self.cfg.seeds), self.P, self.sets
        M: dict = {}
        if "main" in want:
            M["main"] = {d: {"chance": ts.chance, "ceiling": {"sra": [self.spaces[d].ceiling()] * n},
                             "prior": {"sra": [], "fgd": []}, "wrong": {"sra": [], "owner": [], "fgd": []},
                             "ours": {"sra": [], "fgd": []}} for d, ts in sets.items()}
        if "tts" in want:
            M.setdefault("main", {})["tts"] = {
                "chance": sets[P].chance, "ours": {"sra": []}, "wrong": {"sra": [], "owner": []},
                "voices": list(self.cfg.tts_voices),
                "per_voice": {v: {"ours": [], "wrong": [], "owner": []} for v in self.tts_audio}}
        if "robot" in want:
            M["robot"] = {"chance": sets[P].chance, "ceiling": {"sra": [self.rspace.ceiling()] * n},
                          "prior": {"sra": []}, "wrong": {"sra": [], "owner": []}, "ours": {"sra": []}}
        if "sweep" in want:
            M["sweep"] = {d: {sweep_key(g): {"sra": [], "fgd": []} for g in self.cfg.sweep} for d in sets}
            M["sweep_prior"] = {d: {"fgd": []} for d in sets}
        if "ablation" in want:
            M["ablation"] = {n: {"sra": [], "fgd": []} for n in self.abl_names}
        return M

    def _gen(self, net, audios, style, g_s, seed, jitter):
        return generate_for(net, audios, style=style, g_a=self.g_a, g_s=g_s, cfg=self.cfg, seed=seed,
                            tick=self.bar.update, jitter=jitter)

    def _human_scores(self, d, seqs, owner=None) -> dict:
        r = dict(self.spaces[d].score(self.spaces[d].embed_sequences(seqs), owner)) if d in self.spaces else {}
        if d in self.real_lat:
            r["fgd"] = fgd_of(self.L.fgd, self.real_lat[d], [windows_of(s, self.cfg.stride) for s in seqs])
        return r

    def own_voice(self, seed: int, d: str) -> None:
        """Every condition on test set ``d``'s evaluation speech: main, sweep, robot and stats entries."""
        want, M, ts, perm = set(self.sections), self.M, self.sets[d], self.perms[d]
        for name, gs in self.conditions(d):
            self.bar.set_postfix_str(f"seed {seed} {d} {name}")
            net = self.L.prior if name == "prior" else self.L.model
            owner = perm if name == "wrong" else None
            st = self.styles[d][perm] if name == "wrong" else self.styles[d]
            jt = self.jitters[d][perm] if name == "wrong" else self.jitters[d]  # a style comes with its owner's
            seqs, secs, wins = [], 0.0, 0
            for i, p in enumerate(ts.people):
                prior = name == "prior"
                s, dt, nw = self._gen(net, p.eval_audio, None if prior else st[i], gs or 0.0, seed,
                                      None if prior else float(jt[i]))
                seqs.append(s)
                secs, wins = secs + dt, wins + nw
            r = self._human_scores(d, seqs, owner) if d in self.human else {}
            if "main" in want and name in ("prior", "wrong", "ours"):
                for key, val in r.items():
                    M["main"][d][name][key].append(val)
            if "sweep" in want and name == "prior":
                M["sweep_prior"][d]["fgd"].append(r["fgd"])
            elif "sweep" in want and name != "wrong" and gs in self.cfg.sweep:
                for key in ("sra", "fgd"):
                    M["sweep"][d][sweep_key(gs)][key].append(r[key])
            if self.rspace is not None and d == self.P and name in ("prior", "wrong", "ours"):
                for key, val in self.rspace.score(self.rspace.embed_sequences(seqs), owner).items():
                    M["robot"][name][key].append(val)
            if "main" in want and d == self.P and name in self.stats:
                self.stats[name].add(seqs, [p.eval_audio for p in ts.people], self.cfg.stride)
                if name == "ours":
                    self.stats[name].secs += secs
                    self.stats[name].wins += wins

    def tts(self, seed: int, k: int) -> None:
        """Ours and wrong style on the TTS speech of every voice; macro-average over voices (seed index k)."""
        ts, perm, sp, T = self.sets[self.P], self.perms[self.P], self.spaces[self.P], self.M["main"]["tts"]
        S, J = self.styles[self.P], self.jitters[self.P]
        for v, audio in self.tts_audio.items():
            self.bar.set_postfix_str(f"seed {seed} tts {v}")
            ours = [self._gen(self.L.model, [audio], S[i], self.g_s, seed, float(J[i]))[0]
                    for i in range(len(ts.people))]
            # every person hears the same speech with the same noise, so person i's wrong-style motion
            # (style perm[i]) IS person perm[i]'s ours, bit for bit: reuse it rather than generate it again
            wrong = [ours[j] for j in perm]
            res = {"ours": sp.score(sp.embed_sequences(ours)), "wrong": sp.score(sp.embed_sequences(wrong), perm)}
            pv = T["per_voice"][v]
            pv["ours"].append(res["ours"]["sra"])
            pv["wrong"].append(res["wrong"]["sra"])
            pv["owner"].append(res["wrong"]["owner"])
        pvs = T["per_voice"].values()
        T["ours"]["sra"].append(_mean(x["ours"][k] for x in pvs))
        T["wrong"]["sra"].append(_mean(x["wrong"][k] for x in pvs))
        T["wrong"]["owner"].append(_mean(x["owner"][k] for x in pvs))

    def ablation(self, seed: int) -> None:
        """Each ablation variant on the primary set: its own styles (LoRA: none, its per-user network)."""
        ts, J = self.sets[self.P], self.jitters[self.P]
        for name in self.abl_run:
            self.bar.set_postfix_str(f"seed {seed} ablation {name}")
            v = self.L.ablation.get(name, self.L.model)
            if isinstance(v, dict):  # per-user LoRA: audio guidance only
                seqs = [self._gen(v[p.name], p.eval_audio, None, 0.0, seed, float(J[i]))[0]
                        for i, p in enumerate(ts.people)]
            else:
                if (name, self.P) not in self.styles:
                    self.styles[(name, self.P)] = enroll_styles(v, ts)
                st = self.styles[(name, self.P)]
                seqs = [self._gen(v, p.eval_audio, st[i], self.g_s, seed, float(J[i]))[0]
                        for i, p in enumerate(ts.people)]
            r = self._human_scores(self.P, seqs)
            for key in ("sra", "fgd"):
                self.M["ablation"][name][key].append(r[key])

    def finish(self) -> None:
        """Sections without seeds (encoders, stats) and the copies of ours."""
        M, P, want = self.M, self.P, set(self.sections)
        self.bar.close()
        if "ablation" in want and "ours" in M["ablation"] and "ours" not in self.abl_run:
            M["ablation"]["ours"] = {k: list(M["main"][P]["ours"][k]) for k in ("sra", "fgd")}
        if "encoders" in want:
            self.say("encoder selection: nearest-prototype identification of unseen people")
            M["encoders"], M["encoders_detail"] = {}, {}
            for name, judge in self.L.encoders.items():
                acc = {d: Space(judge, ts, stride=self.cfg.stride).ceiling() for d, ts in self.sets.items()}
                M["encoders"][name] = acc[P]
                M["encoders_detail"][name] = {**acc, "chance": {d: ts.chance for d, ts in self.sets.items()}}
        if "main" in want:
            real, people = _Stats(), self.sets[P].people
            real.add([p.eval_motion for p in people], [p.eval_audio for p in people], self.cfg.stride)
            M["stats"] = {"real": real.result(), "prior": self.stats["prior"].result(),
                          "ours": self.stats["ours"].result(), "test_set": P}

    def config(self) -> dict:
        conf = asdict(self.cfg)
        conf.update(sections=list(self.sections), g_a=self.g_a, g_s=self.g_s, models=self.L.describe(),
                    derangement={d: {"owner_of": {ts.names[i]: ts.names[int(j)] for i, j in enumerate(self.perms[d])},
                                     "seed": self.cfg.derangement_seed} for d, ts in self.sets.items()},
                    tts_text=self.tts_text, corpus=str(self.corpus.path), prior=self.L.prior_source or None,
                    granularity=f"34-frame windows, stride {self.cfg.stride}")
        info = self.L.model.info if self.L.model is not None else None
        op = (info.extra.get("operating_point") if info is not None else None) or None
        if op:  # how the model's g_s was chosen (cospeech tune-guidance)
            conf["operating_point"] = {k: op.get(k) for k in ("g_s", "previous_g_s", "speakers", "curve")}
        return conf


def run_evaluation(models: EvalModels, corpus: Any, *, seeds: int | Sequence[int] | None = None,
                   only: str | Sequence[str] | None = None, sampler: str | None = None,
                   steps: int | None = None, config: EvalConfig | None = None, progress: bool = False,
                   log: Callable[[str], None] | None = None) -> dict:
    """Evaluate ``models`` on the test speakers of ``corpus`` -> the metrics dict (see the module doc).

    ``corpus``: a :class:`~cospeech.data.corpus.Corpus` or its path.
    ``seeds``: a count (seeds 0..n−1) or the seeds; ``sampler``/``steps``
    override ``config``'s.  ``only``: sections (see :data:`SECTIONS`).
    ``progress``: a bar over generation calls on stderr; ``log(message)``
    receives stage messages (default: stderr when ``progress``).
    """
    from ..data.corpus import Corpus
    from .report import jsonable

    t_start = time.time()
    cfg = _config(config or EvalConfig(), seeds, sampler, steps)
    sections = resolve_sections(only, models)
    corpus = corpus if isinstance(corpus, Corpus) else Corpus(corpus)
    say = log or ((lambda m: print(f"[evaluate] {m}", file=sys.stderr, flush=True)) if progress else (lambda m: None))
    ev = _Evaluation(models, corpus, sections, cfg, progress, say)
    for k, seed in enumerate(cfg.seeds):
        for d in ev.gen_domains:
            ev.own_voice(seed, d)
        if ev.tts_audio:
            ev.tts(seed, k)
        ev.ablation(seed)
    ev.finish()
    M = ev.M
    M.update(config=ev.config(), version=__version__, skipped=ev.skipped, elapsed_s=round(time.time() - t_start, 3),
             test_sets={d: ts.describe(cfg.stride) for d, ts in ev.sets.items()})
    say(f"done in {M['elapsed_s']:.1f} s")
    return jsonable(M)
