"""The style-guidance operating point g_s, chosen on held-out validation identities.

The paper fixes g_s = 6 from a sweep over {4, 5, 6, 7} on its test sets.
Here g_s is chosen before any test speaker is looked at, on validation
people: the ``mocap`` people of the corpus's ``val`` split (:data:`VAL_SPLIT`,
held out of every training split: no model saw them), laid out like the
test people (:func:`validation_people`).  A corpus without a ``val`` split
falls back to identities of the held-in ``encoder`` split that refinement
left out (``refine.val_speakers``; who they are is
:func:`cospeech.data.holdout.validation_speakers`, recorded in the run's
``extra["val_speakers"]``); the judges and the FGD autoencoder did see
those, which only makes their recognition easier.

**Validation set.**  For each validation identity (clips in corpus order):
enrollment = frames [0, 144) of the first clip, prototypes = every clip but
the last, evaluation = the last clip (speech and real motion).  With the two
10-s clips of the synthetic world the enrollment lies inside the prototype
clip (there is no room for three disjoint parts); prototype and evaluation
windows stay disjoint.

**Rule** (:func:`choose`): the paper's -- highest SRA while FGD stays at or
below the frozen prior's -- with SRA the mean of the human-space and the
NAO robot-space rate, because the robot is what the toolkit drives.  Ties go
to the smaller g_s (closer to the prior).  When no g_s keeps the FGD, the
one with the lowest FGD.  Without a robot judge, human SRA alone.

**Human scale** (``scale_tolerance`` τ, optional): FGD alone does not see
how *much* the arms move -- on the shipped models' validation people, the
guidance point with the best SRA moved with half the real arm amplitude at
an FGD below the prior's.  With τ, a point is eligible only if its mean arm
amplitude and mean speed both lie within ``[1 − τ, 1 + τ]`` × the
validation people's real motion; if no point is, the rule above applies
unchanged.

**Speech coupling** (``coupling_floor`` κ, optional): style guidance can
wash out how the motion follows the speech (on a prior that does follow it,
the best-SRA point kept half its per-window speed-energy correlation).  With
κ, a point is eligible only if its speech-motion r
(:func:`~.metrics.speech_motion_coupling` of the arm coordinates, pooled over
the people) is at least κ × the real motion's; applied after the human-scale
bound, and again skipped if no point passes.

**Jitter** (``jitter_ceiling`` ν, optional): matched smoothing
(:mod:`cospeech.generation.smoothing`) caps each window's jitter, but more style guidance still adds
frame-to-frame detail -- on the shipped models' validation people, g_s 4 took world 0 to 2.07x the real
jitter share where g_s 3 stayed at 1.86x.  With ν, a point is eligible only if its mean jitter share
(:func:`~.metrics.jitter_share`) is at most ν × the real motion's; applied after the coupling bound, and
again skipped if no point passes.

**Audio guidance** (:func:`choose_pair`): g_a can be chosen with g_s, over a
grid of both (one :func:`guidance_curve` per g_a, each with its own prior
point at that g_a): the same rule over every (g_a, g_s) pair, ties to the
smaller g_s, then the smaller g_a.

**Several worlds** (:func:`choose_across`): seven people of one world are too
few to see what style guidance costs -- on the shipped models' validation
people, the coupling of world 0 stayed flat across g_s 3..7 while worlds 1
and 2 lost half of it above g_s 3.  Every world draws its people from one
population, so the ``val`` people of other worlds are held out just as well;
the rule then admits a point only where it passes in every world and scores
it by the mean over worlds.  Where no point meets a bound in every world,
the points that meet it in the most worlds stay (with the ``val`` people of
five worlds, no point of the shipped models' grid was at human scale in all
five; dropping the bound instead would let one more world remove it).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from .. import FPS
from ..data.holdout import VAL_SPLIT as HELD_IN_SPLIT
from ..errors import UserError
from ..timebase import ENROLL_FRAMES, WINDOW
from ..skeleton import ARM_COLUMNS
from .conditions import Net, Space, enroll_jitters, enroll_styles, fgd_of, generate_for
from .metrics import gesture_amplitude, jitter_share, mean_speed, speech_motion_coupling
from .protocol import EvalConfig, Span, TestSet, build_test_set, person_from_spans, windows_of
from .scorers import FGDScorer, Judge

#: the corpus split of the validation people (held out of every training split)
VAL_SPLIT = "val"
#: their capture domain (the main table's)
VAL_DOMAIN = "mocap"

#: g_s values tried by default (the paper's sweep, widened downwards: small models over-steer sooner)
GRID = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0)


def validation_people(corpus, held_out: Sequence[str] = (), *,
                      max_eval_seconds: float | None = None) -> TestSet:
    """The validation :class:`TestSet`: the ``val``/``mocap`` people, partitioned like the test
    people (:func:`~.protocol.build_test_set`), or, for a corpus without them, ``held_out`` (a run's
    ``extra["val_speakers"]``) by :func:`validation_set`.  Never reads the ``test`` split."""
    if corpus.speakers(split=VAL_SPLIT, domain=VAL_DOMAIN):
        ts = build_test_set(corpus, VAL_DOMAIN, split=VAL_SPLIT, max_eval_seconds=max_eval_seconds)
        if len(ts.people) < 2:
            raise UserError(f"{corpus.path}: guidance validation needs >= 2 people in split {VAL_SPLIT!r}")
        return TestSet("validation", ts.people)
    return validation_set(corpus, held_out, max_eval_seconds=max_eval_seconds)


def validation_set(corpus, speakers: Sequence[str], *, split: str = HELD_IN_SPLIT,
                   max_eval_seconds: float | None = None) -> TestSet:
    """A :class:`TestSet` of ``speakers`` (>= 2, each with >= 2 clips in ``split``)."""
    if len(speakers) < 2:
        raise UserError(f"guidance validation needs >= 2 held-out identities, got {len(speakers)} "
                        "(refine with refine.val_speakers >= 2)")
    cap = None if max_eval_seconds is None else int(math.floor(max_eval_seconds * FPS))
    people = []
    for name in speakers:
        entries = corpus.select(split=split, speaker=name)
        if len(entries) < 2 or entries[0]["n_frames"] < ENROLL_FRAMES:
            raise UserError(f"validation identity {name}: needs >= 2 clips in split {split!r} and a first clip "
                            f"of >= {ENROLL_FRAMES} frames")
        last = entries[-1]
        stop = last["n_frames"] if cap is None else min(last["n_frames"], cap)
        if stop < WINDOW:
            raise UserError(f"validation identity {name}: evaluation clip {last['id']} is under one window")
        people.append(person_from_spans(corpus, name, Span(entries[0]["id"], 0, ENROLL_FRAMES),
                                        [Span(e["id"], 0, e["n_frames"]) for e in entries[:-1]],
                                        [Span(last["id"], 0, stop)]))
    return TestSet("validation", people)


def guidance_curve(net: Net, ts: TestSet, *, fgd: FGDScorer, judge: Judge, robot_judge: Judge | None,
                   grid: Sequence[float] = GRID, cfg: EvalConfig, g_a: float,
                   tick: Callable[[str], None] | None = None) -> dict:
    """Per-seed SRA (human, robot) and FGD of the prior (g_s = 0) and of every g_s of ``grid``.

    Returns ``{"prior": {"sra", "robot_sra", "fgd", "arm_amplitude", "speed", "jitter", "speech_r"}, "points":
    {"<g>": {...}}, "chance": 1/|C|, "real": {"arm_amplitude", "speed", "jitter", "speech_r"}, "g_a": g_a}``, each
    row value a list over ``cfg.seeds`` (``robot_sra`` absent without a robot judge); ``arm_amplitude``
    (dirvec units, :func:`~.metrics.gesture_amplitude` of the arm coordinates) and ``speed`` (dirvec
    units per frame, :func:`~.metrics.mean_speed`) and ``jitter`` (:func:`~.metrics.jitter_share`, the
    rule's optional ceiling) are means over the generated sequences, ``speech_r``
    the pooled per-window speed-energy correlation of the arms (:func:`~.metrics.speech_motion_coupling`),
    ``real`` the same of the validation people's real evaluation motion.
    """
    stride = cfg.stride
    spaces = {"sra": Space(judge, ts, stride=stride)}
    if robot_judge is not None:
        spaces["robot_sra"] = Space(robot_judge, ts, stride=stride)
    real = fgd.latents(np.concatenate([p.eval_windows(stride) for p in ts.people]))
    styles, jitters = enroll_styles(net, ts), enroll_jitters(ts)
    real_seqs = [m for p in ts.people for m in p.eval_motion]
    audios = [a for p in ts.people for a in p.eval_audio]
    out = {"chance": ts.chance, "g_a": float(g_a), "real": _motion_of(real_seqs, audios), "prior": None,
           "points": {}}
    for g in (0.0, *grid):
        row: dict[str, list[float]] = {k: [] for k in (*spaces, "fgd", "arm_amplitude", "speed", "jitter", "speech_r")}
        for seed in cfg.seeds:
            seqs = [generate_for(net, p.eval_audio, style=styles[i] if g else None, g_a=g_a, g_s=g, cfg=cfg,
                                 seed=seed, jitter=float(jitters[i]) if g else None)[0]
                    for i, p in enumerate(ts.people)]
            for k, sp in spaces.items():
                row[k].append(sp.score(sp.embed_sequences(seqs))["sra"])
            row["fgd"].append(fgd_of(fgd, real, [windows_of(s, stride) for s in seqs]))
            for k, v in _motion_of([x for s in seqs for x in s], audios).items():
                row[k].append(v)
        if g:
            out["points"][f"{g:g}"] = row
        else:
            out["prior"] = row
        if tick is not None:
            tick(f"g_s={g:g}: " + ", ".join(f"{k} {np.mean(v):.3g}" for k, v in row.items()))
    return out


def _motion_of(seqs: list[np.ndarray], audios: list[np.ndarray]) -> dict[str, float]:
    """Mean arm amplitude, mean speed, mean jitter share and speech-motion r of (T, 126) dirvec sequences and
    their speech."""
    return {"arm_amplitude": float(np.mean([gesture_amplitude(x, ARM_COLUMNS) for x in seqs])),
            "speed": float(np.mean([mean_speed(x) for x in seqs])),
            "jitter": float(np.mean([jitter_share(x) for x in seqs])),
            "speech_r": float(speech_motion_coupling(seqs, audios, ARM_COLUMNS, intervals=False)["r"])}


def at_human_scale(row: dict, real: dict, tolerance: float) -> bool:
    """Whether a point's mean arm amplitude and speed both lie within [1 − τ, 1 + τ] × real's."""
    return all(abs(float(np.mean(row[k])) / real[k] - 1.0) <= tolerance for k in ("arm_amplitude", "speed"))


def score_of(row: dict) -> float:
    """The rule's SRA of one point: mean over seeds of the mean of human and (if present) robot SRA."""
    keys = [k for k in ("sra", "robot_sra") if k in row]
    return float(np.mean([np.mean(row[k]) for k in keys]))


def follows_speech(row: dict, real: dict, floor: float) -> bool:
    """Whether a point's mean speech-motion r is at least κ × real's."""
    return float(np.mean(row["speech_r"])) >= floor * real["speech_r"]


def under_jitter_ceiling(row: dict, real: dict, ceiling: float) -> bool:
    """Whether a point's mean jitter share is at most ν × real's."""
    if "jitter" not in row or "jitter" not in real:
        raise UserError("these guidance curves record no jitter share (tune-guidance before session 23): "
                        "score them again to use a jitter ceiling")
    return float(np.mean(row["jitter"])) <= ceiling * real["jitter"]


def bounds(*, scale_tolerance: float | None = None, coupling_floor: float | None = None,
           jitter_ceiling: float | None = None) -> dict[str, Callable[[dict, dict], bool]]:
    """The rule's bounds in the order it applies them: ``{"fgd", then "scale", "coupling", "jitter" where
    given: test(row, curve) -> bool}`` for a point's ``row`` of a :func:`guidance_curve` ``curve``."""
    for name, v in (("scale tolerance", scale_tolerance), ("coupling floor", coupling_floor),
                    ("jitter ceiling", jitter_ceiling)):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise UserError(f"{name} must be a number > 0, got {v}")
    tests = {"fgd": lambda r, c: np.mean(r["fgd"]) <= float(np.mean(c["prior"]["fgd"]))}
    if scale_tolerance is not None:
        tests["scale"] = lambda r, c: at_human_scale(r, c["real"], scale_tolerance)
    if coupling_floor is not None:
        tests["coupling"] = lambda r, c: follows_speech(r, c["real"], coupling_floor)
    if jitter_ceiling is not None:
        tests["jitter"] = lambda r, c: under_jitter_ceiling(r, c["real"], jitter_ceiling)
    return tests


def choose(curve: dict, *, scale_tolerance: float | None = None, coupling_floor: float | None = None,
           jitter_ceiling: float | None = None) -> float:
    """The operating point g_s of a :func:`guidance_curve` result (see the module doc's rule)."""
    return choose_pair({curve.get("g_a", 0.0): curve}, scale_tolerance=scale_tolerance,
                       coupling_floor=coupling_floor, jitter_ceiling=jitter_ceiling)[1]


def choose_pair(curves: dict, *, scale_tolerance: float | None = None, coupling_floor: float | None = None,
                jitter_ceiling: float | None = None) -> tuple[float, float]:
    """The operating point (g_a, g_s) of ``{g_a: guidance_curve(..., g_a=g_a)}`` (module doc's rule)."""
    return choose_across([curves], scale_tolerance=scale_tolerance, coupling_floor=coupling_floor,
                         jitter_ceiling=jitter_ceiling)


def choose_across(worlds: Sequence[dict], *, scale_tolerance: float | None = None,
                  coupling_floor: float | None = None, jitter_ceiling: float | None = None) -> tuple[float, float]:
    """The operating point (g_a, g_s) over the validation people of several corpora (module doc's rule).

    ``worlds``: one ``{g_a: guidance_curve(...)}`` per corpus, each with the same (g_a, g_s) grid.  A
    point is eligible only where its FGD is at or below that corpus's prior at its g_a in **every**
    corpus; then the human-scale and the coupling bound each keep the points that meet them in the most
    corpora (every corpus when some point meets them everywhere; a bound no point meets anywhere is
    moot), then the jitter ceiling the same way (the tests: :func:`bounds`); the score is the mean over
    corpora of :func:`score_of`.  No point keeps the FGD everywhere: the one with the lowest mean FGD.  With
    one corpus this is :func:`choose_pair`.
    """
    tests = bounds(scale_tolerance=scale_tolerance, coupling_floor=coupling_floor, jitter_ceiling=jitter_ceiling)
    if not worlds:
        raise UserError("no validation corpus to choose g_s on")
    tables = [{(float(a), float(g)): (row, c) for a, c in curves.items() for g, row in c["points"].items()}
              for curves in worlds]
    if any(set(t) != set(tables[0]) for t in tables[1:]):
        raise UserError("the validation corpora were scored on different (g_a, g_s) grids")
    points = sorted(tables[0])
    if not points:
        raise UserError("no g_s to choose from")

    def everywhere(test) -> Callable[[tuple[float, float]], bool]:
        return lambda k: all(test(*t[k]) for t in tables)

    def in_most_worlds(test, keep: list) -> list:
        # a bound no point meets in every world still ranks the points by how many worlds they meet it in;
        # skipping it instead would let one more world remove the bound altogether
        counts = {k: sum(bool(test(*t[k])) for t in tables) for k in keep}
        best = max(counts.values(), default=0)
        return [k for k in keep if counts[k] == best] if best else keep

    keeps_fgd = everywhere(tests.pop("fgd"))
    keep = [k for k in points if keeps_fgd(k)]
    for test in tests.values():  # the optional bounds, in the rule's order
        keep = in_most_worlds(test, keep)
    if not keep:
        return min(points, key=lambda k: (np.mean([np.mean(t[k][0]["fgd"]) for t in tables]), k[1], k[0]))
    return min(keep, key=lambda k: (-float(np.mean([score_of(t[k][0]) for t in tables])), k[1], k[0]))


#: issue #18's motion bars on "ours", as ratios to the validation people's real motion: (row key, bound,
#: "min" = at least / "max" = at most).  The temporal smoothing σ is chosen against them
#: (:func:`choose_smoothing`; FGD and SRA do not move with σ on those people).
MOTION_BARS = (("arm_amplitude_ratio", 0.75, "min"), ("speed_ratio", 0.75, "min"), ("speed_ratio", 1.25, "max"),
               ("jitter_ratio", 2.0, "max"), ("coupling_r_ratio", 0.7, "min"))


def bar_margin(row: dict, bars: Sequence[tuple[str, float, str]] = MOTION_BARS) -> float:
    """The smallest relative margin of ``row`` (ratios to real) to ``bars``: (value − b) / b for an "at
    least b" bar, (b − value) / b for an "at most b" one; negative when a bar is missed."""
    if not bars:
        raise UserError("no bar to measure a margin to")
    for _, b, how in bars:
        if how not in ("min", "max") or not b > 0:
            raise UserError(f"a bar is (key, bound > 0, 'min' or 'max'), got {how!r} with bound {b}")
    return min((row[k] - b) / b if how == "min" else (b - row[k]) / b for k, b, how in bars)


def choose_smoothing(rows: Sequence[dict], bars: Sequence[tuple[str, float, str]] = MOTION_BARS) -> float:
    """The σ of ``rows`` (``{"smooth": σ, "worlds": {name: ratios of ours}}``) whose smallest margin over
    every bar and every world is largest; a tie goes to the smaller σ (less smoothing)."""
    if not rows:
        raise UserError("no smoothing σ to choose from")
    names = set(rows[0]["worlds"])
    if not names or any(set(r["worlds"]) != names for r in rows):
        raise UserError("every smoothing σ must be measured on the same (non-empty) set of worlds")
    best = max(rows, key=lambda r: (min(bar_margin(w, bars) for w in r["worlds"].values()), -float(r["smooth"])))
    return float(best["smooth"])


#: how far (SRA points, the mean over the worlds) matched smoothing may fall below the fixed σ's
MATCH_SRA_TOLERANCE = 1.0


def choose_jitter_factor(rows: Sequence[dict], fixed: dict, bars: Sequence[tuple[str, float, str]] = MOTION_BARS,
                         sra_tolerance: float = MATCH_SRA_TOLERANCE) -> float | None:
    """c of the matched smoothing (``rows``: ``{"jitter_factor": c, "worlds": {name: ratios of ours, "sra"}}``)
    against the fixed σ (``fixed``: one such row without ``jitter_factor``): the c whose smallest margin over
    every bar and world is largest (a tie goes to the larger c: less smoothing), if that margin beats the fixed
    σ's and its mean SRA over the worlds is at most ``sra_tolerance`` points below the fixed σ's; else None
    (keep the fixed σ)."""
    if not rows:
        raise UserError("no jitter factor to choose from")
    names = set(fixed["worlds"])
    if not names or any(set(r["worlds"]) != names for r in rows):
        raise UserError("every jitter factor must be measured on the fixed σ's (non-empty) set of worlds")

    def margin(r: dict) -> float:
        return min(bar_margin(w, bars) for w in r["worlds"].values())

    def sra(r: dict) -> float:
        return 100.0 * float(np.mean([w["sra"] for w in r["worlds"].values()]))

    best = max(rows, key=lambda r: (margin(r), float(r["jitter_factor"])))
    if margin(best) > margin(fixed) and sra(best) >= sra(fixed) - sra_tolerance:
        return float(best["jitter_factor"])
    return None
